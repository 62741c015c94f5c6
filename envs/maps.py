"""Occupancy-grid maps: the :class:`GridMap` container, loaders and a small CLI.

Convention: ``occupied[r, c]`` is True for a wall (or outside); rows are y, columns x.
PNG maps are 8-bit greyscale, one pixel per cell, pixel < 128 = wall, >= 128 = free;
written as 0 = wall, 255 = free. Everything outside the grid counts as wall.

Size limit: the loaders (and ``generate``) refuse a map of more than :data:`MAX_MAP_CELLS` cells
(2048 x 2048) with a one-line :class:`MapError`, checked from the PNG header or the JSON
polygon's extent before anything map-sized is allocated. Raise it with the environment variable
``LAGS_MAX_MAP_CELLS`` or the ``max_cells`` keyword of :func:`load_map` and the loaders (0 = no
limit).

CLI::

    python -m envs.maps generate --size 60x80 --count 3 --seed 0 --out maps/train
    python -m envs.maps info maps/train maps/test/gen_95x95_s3_0.png
    python -m envs.maps houseexpo ../shared/maps/houseexpo/source_json --out runs/houseexpo/train \
        --meters-per-cell 0.1,0.15,0.2 --exclude ../shared/maps/houseexpo/index.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import warnings
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError
from scipy import ndimage

from .atomic import atomic_path, write_json_atomic
from .rasterise import grid_shape, polygon_area, rasterise

__all__ = ["MAX_MAP_CELLS", "MapError", "GridMap", "load_map", "find_maps", "map_cell_limit", "main"]

_FOUR = ndimage.generate_binary_structure(2, 1)  # 4-connectivity
WALL_THRESHOLD = 128  # pixel < 128 = wall
MANIFEST = "manifest.json"
MAX_MAP_CELLS = 2048 * 2048  # the largest map (H * W cells) the loaders accept by default
MAX_MAP_CELLS_ENV = "LAGS_MAX_MAP_CELLS"  # environment variable that overrides it


class MapError(ValueError):
    """Bad map input; the message names the file (or map name) and the problem."""


@dataclass(frozen=True, eq=False)
class GridMap:
    """A validated, read-only 2-D occupancy grid (True = wall)."""

    occupied: np.ndarray
    name: str
    source: str | None = None

    def __post_init__(self) -> None:
        label = self.source or self.name
        try:
            arr = np.asarray(self.occupied)
        except (TypeError, ValueError) as exc:
            raise MapError(f"{label}: map is not an array ({_one_line(exc)})") from None
        if arr.ndim != 2:
            raise MapError(f"{label}: map must be a 2-D array, got shape {arr.shape}")
        if arr.size == 0:
            raise MapError(f"{label}: map is empty (shape {arr.shape})")
        occ = np.array(arr, dtype=bool, copy=True)
        occ.flags.writeable = False
        object.__setattr__(self, "occupied", occ)
        if not (~occ).any():
            raise MapError(f"{label}: map has no free cell")
        if self._largest_size == 1:
            raise MapError(f"{label}: free space is a single cell; nothing to explore")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_array(cls, occupied: Any, name: str = "array", source: str | None = None) -> GridMap:
        """Validate ``occupied`` (2-D, truthy = wall) and wrap it (the array is copied)."""
        return cls(occupied=occupied, name=name, source=source)

    @classmethod
    def from_png(cls, path: str | os.PathLike[str], max_cells: int | None = None) -> GridMap:
        """Load a PNG (any mode, converted to 8-bit grey): pixel < 128 = wall, one pixel per cell.
        A map above the size limit (:func:`map_cell_limit`) is refused before its pixels are read."""
        path = _existing_file(path)
        limit = map_cell_limit(max_cells)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                img = Image.open(path)
        except Image.DecompressionBombError:
            raise MapError(f"{path}: image of more than {2 * Image.MAX_IMAGE_PIXELS:,} pixels, which PIL refuses as a "
                           f"possible decompression bomb whatever the map size limit") from None
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
            raise MapError(f"{path}: not a readable image ({_one_line(exc)})") from None
        with img:
            _check_cells(path, img.height, img.width, limit)
            try:
                img.load()
                grey = img if img.mode == "L" else img.convert("L")
                pixels = np.asarray(grey, dtype=np.uint8)
            except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
                raise MapError(f"{path}: not a readable image ({_one_line(exc)})") from None
        return cls.from_array(pixels < WALL_THRESHOLD, name=path.stem, source=str(path))

    @classmethod
    def from_houseexpo_json(
        cls,
        path: str | os.PathLike[str],
        meters_per_cell: float = 0.15,
        free_fraction: float = 0.75,
        border: int = 1,
        max_cells: int | None = None,
    ) -> GridMap:
        """Rasterise a HouseExpo JSON house (``verts`` polygon in metres) to a grid.

        The polygon is sampled at <= 1 cm (pixel centres), area-averaged to
        ``meters_per_cell``; a cell is free iff >= ``free_fraction`` of it is inside. The
        largest 4-connected free component is kept and ``border`` wall cells are added
        around. Rows are y (row 0 = smallest y), columns x. A house whose grid would be above
        the size limit (:func:`map_cell_limit`) is refused before the grid is allocated.
        """
        path = _existing_file(path)
        if not meters_per_cell > 0 or not 0 < free_fraction <= 1 or int(border) != border or border < 0:
            raise MapError(
                f"{path}: bad rasterisation parameters (meters_per_cell={meters_per_cell}, "
                f"free_fraction={free_fraction}, border={border})"
            )
        limit = map_cell_limit(max_cells)
        verts = _read_verts(path)
        rows, cols = grid_shape(verts, float(meters_per_cell))
        _check_cells(path, rows + 2 * border, cols + 2 * border, limit, f" at {meters_per_cell} m per cell")
        free = rasterise(verts, float(meters_per_cell), float(free_fraction))
        labels, n = ndimage.label(free, structure=_FOUR)
        if n == 0:
            raise MapError(f"{path}: map has no free cell at {meters_per_cell} m per cell")
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        occupied = labels != int(np.argmax(sizes))
        occupied = np.pad(occupied, int(border), constant_values=True)
        return cls.from_array(occupied, name=path.stem, source=str(path))

    # ------------------------------------------------------------------ basic properties
    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (int(self.occupied.shape[0]), int(self.occupied.shape[1]))

    @property
    def height(self) -> int:
        return self.shape[0]

    @property
    def width(self) -> int:
        return self.shape[1]

    @cached_property
    def free(self) -> np.ndarray:
        """Read-only bool array, True = free."""
        return _readonly(~self.occupied)

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    @property
    def label(self) -> str:
        """What error messages call this map: its source path, else its name."""
        return self.source or self.name

    def __repr__(self) -> str:
        return f"GridMap(name={self.name!r}, shape={self.shape}, n_free={self.n_free}, source={self.source!r})"

    # ------------------------------------------------------------------ components
    @cached_property
    def _labels(self) -> tuple[np.ndarray, int]:
        labels, n = ndimage.label(~self.occupied, structure=_FOUR)
        return _readonly(labels), int(n)

    @cached_property
    def _largest_label(self) -> int:
        labels, n = self._labels
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        sizes[0] = 0
        return int(np.argmax(sizes))

    @property
    def _largest_size(self) -> int:
        return int(np.count_nonzero(self._labels[0] == self._largest_label))

    @cached_property
    def _largest_mask(self) -> np.ndarray:
        return _readonly(self._labels[0] == self._largest_label)

    @cached_property
    def _largest_flat(self) -> np.ndarray:
        return np.flatnonzero(self._largest_mask)

    def components(self) -> tuple[np.ndarray, int]:
        """4-connected labels of the free cells (0 = wall, 1..n) and their number n."""
        return self._labels

    def largest_component(self) -> np.ndarray:
        """Bool mask of the largest 4-connected free component (ties: lowest label)."""
        return self._largest_mask

    def component_of(self, cell: Sequence[int]) -> np.ndarray:
        """Bool mask of the 4-connected free component containing ``cell`` (must be free)."""
        r, c = self.check_start(cell)
        labels = self._labels[0]
        return labels == labels[r, c]

    def random_start(self, rng: np.random.Generator) -> tuple[int, int]:
        """A cell drawn uniformly from the largest free component."""
        flat = int(self._largest_flat[rng.integers(len(self._largest_flat))])
        r, c = divmod(flat, self.width)
        return int(r), int(c)

    def check_start(self, start: Sequence[int]) -> tuple[int, int]:
        """Return ``start`` as (row, col) ints; MapError if outside the map or inside a wall."""
        try:
            r, c = (int(v) for v in start)
            if any(int(v) != v for v in start):
                raise ValueError
        except (TypeError, ValueError):
            raise MapError(f"{self.label}: start {start!r} is not a (row, col) pair of integers") from None
        if not (0 <= r < self.height and 0 <= c < self.width):
            raise MapError(f"{self.label}: start ({r}, {c}) is outside the {self.height}x{self.width} map")
        if self.occupied[r, c]:
            raise MapError(f"{self.label}: start ({r}, {c}) is inside a wall")
        return r, c

    # ------------------------------------------------------------------ output
    def to_png(self, path: str | os.PathLike[str]) -> None:
        """Write as 8-bit greyscale PNG (0 = wall, 255 = free), atomically."""
        pixels = np.where(self.occupied, 0, 255).astype(np.uint8)
        with atomic_path(path) as tmp:
            Image.fromarray(pixels).save(tmp, format="PNG")

    def summary(self) -> dict[str, Any]:
        """Size, free cells and component statistics (JSON-able)."""
        labels, n = self._labels
        return {
            "name": self.name,
            "height": self.height,
            "width": self.width,
            "free_cells": self.n_free,
            "free_fraction": round(self.n_free / (self.height * self.width), 4),
            "components": n,
            "largest_component": self._largest_size,
        }


# ---------------------------------------------------------------------- loaders
def load_map(path: str | os.PathLike[str], max_cells: int | None = None) -> GridMap:
    """Load a map file: ``.png`` via :meth:`GridMap.from_png`, ``.json`` as HouseExpo; either is
    refused (MapError) above ``max_cells`` cells (default :func:`map_cell_limit`)."""
    path = _existing_file(path)
    suffix = path.suffix.lower()
    if suffix == ".png":
        return GridMap.from_png(path, max_cells=max_cells)
    if suffix == ".json":
        return GridMap.from_houseexpo_json(path, max_cells=max_cells)
    raise MapError(f"{path}: unsupported map format {path.suffix!r} (expected .png or .json)")


def find_maps(paths: Iterable[str | os.PathLike[str]] | str | os.PathLike[str]) -> list[Path]:
    """Expand files and folders (a folder gives its ``*.png``, sorted) into a list of map files."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    found: list[Path] = []
    for item in paths:
        p = Path(item)
        if p.is_dir():
            pngs = sorted(q for q in p.glob("*.png") if q.is_file())
            if not pngs:
                raise MapError(f"{p}: folder has no .png maps")
            found.extend(pngs)
        elif p.is_file():
            found.append(p)
        else:
            raise MapError(f"{p}: no such file or folder")
    if not found:
        raise MapError("no map paths given")
    return found


def map_cell_limit(max_cells: int | None = None) -> int:
    """The map size limit in cells: ``max_cells`` if given, else ``$LAGS_MAX_MAP_CELLS`` if set,
    else :data:`MAX_MAP_CELLS`; 0 = no limit."""
    if max_cells is None:
        text = os.environ.get(MAX_MAP_CELLS_ENV, "").strip()
        if not text:
            return MAX_MAP_CELLS
        try:
            max_cells = int(text.replace("_", ""))
        except ValueError:
            raise MapError(f"{MAX_MAP_CELLS_ENV}={text!r}: not an integer number of cells") from None
        source = MAX_MAP_CELLS_ENV
    else:
        source = "max_cells"
    if int(max_cells) != max_cells or max_cells < 0:
        raise MapError(f"{source}={max_cells!r}: the map size limit must be a number of cells >= 0 (0 = no limit)")
    return int(max_cells)


def _check_cells(path: Path, height: float, width: float, limit: int, detail: str = "") -> None:
    """MapError (one line: the file, its size, the limit and how to raise it) above ``limit``."""
    if limit and height * width > limit:
        size = f"{height}x{width} cells ({height * width:,})" if math.isfinite(height * width) else "unbounded size"
        raise MapError(f"{path}: map of {size}{detail} is above the size limit of {limit:,} cells; "
                       f"raise it with {MAX_MAP_CELLS_ENV}=N (or max_cells=N) if the machine can take it")


def _existing_file(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if not path.exists():
        raise MapError(f"{path}: no such file")
    if not path.is_file():
        raise MapError(f"{path}: not a file")
    return path


def _read_verts(path: Path) -> np.ndarray:
    """The (N, 2) float ``verts`` polygon of a HouseExpo JSON file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: not valid JSON ({_one_line(exc)})") from None
    if not isinstance(data, dict) or "verts" not in data:
        raise MapError(f"{path}: no 'verts' polygon in the HouseExpo JSON")
    try:
        verts = np.asarray(data["verts"], dtype=float)
    except (TypeError, ValueError):
        verts = np.empty((0,))
    if verts.ndim != 2 or verts.shape[1] != 2 or len(verts) < 3 or not np.isfinite(verts).all():
        raise MapError(f"{path}: 'verts' is not a list of at least 3 [x, y] points")
    return verts


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


# ---------------------------------------------------------------------- CLI
def _parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like HxW (e.g. 60x80), got {text!r}") from None
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return h, w


def _load_manifest(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: not valid JSON ({_one_line(exc)})") from None
    if not isinstance(data, dict) or not isinstance(data.get("maps", []), list):
        raise MapError(f"{path}: not a map manifest (expected an object with a 'maps' list)")
    return data


def _map_folder(out: Path) -> dict[str, Any]:
    """Make the output folder of a map command and read its manifest (a bad one fails here,
    before any map is written)."""
    out.mkdir(parents=True, exist_ok=True)
    return _load_manifest(out / MANIFEST)


def _write_manifest(out: Path, manifest: dict[str, Any], entries: list[dict[str, Any]], convention: str) -> None:
    """The folder's manifest with ``entries`` added (replacing earlier entries of the same files),
    written atomically."""
    new_files = {e["file"] for e in entries}
    kept = [e for e in manifest.get("maps", []) if e.get("file") not in new_files]
    maps = sorted(kept + entries, key=lambda e: str(e.get("file")))
    write_json_atomic(out / MANIFEST, {"convention": convention, "maps": maps})
    print(f"updated {out / MANIFEST} ({len(maps)} maps)")


def _cmd_generate(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from envs.map_styles import draw_map  # noqa: PLC0415
    from envs.mapgen import FloorPlanParams, generate_floor_plan  # noqa: PLC0415

    height, width = args.size
    if args.count < 1:
        raise MapError(f"--count must be >= 1, got {args.count}")
    if (limit := map_cell_limit()) and height * width > limit:
        raise MapError(f"--size {height}x{width}: {height * width:,} cells is above the map size limit of {limit:,} "
                       f"cells; raise it with {MAX_MAP_CELLS_ENV}=N if the machine can take it")
    params = FloorPlanParams()
    out = Path(args.out)
    manifest = _map_folder(out)
    command = "python -m envs.maps " + shlex.join(argv)
    entries: list[dict[str, Any]] = []
    for i in range(args.count):
        rng = np.random.default_rng([args.seed, i])
        if args.generator == "floorplan":
            occ, generator, drawn = generate_floor_plan(height, width, rng, params), "envs.mapgen.generate_floor_plan", \
                params.as_dict()
            style = {}
        else:  # the training stream's distribution at this size (all its styles, or one)
            occ, name, drawn = draw_map(rng, size=(height, width),
                                        style=None if args.generator == "stream" else args.generator)
            generator, style = "envs.map_styles.draw_map", {"style": name}
        fname = f"{args.prefix}_{height}x{width}_s{args.seed}_{i}.png"
        gmap = GridMap.from_array(occ, name=Path(fname).stem, source=str(out / fname))
        gmap.to_png(out / fname)
        info = gmap.summary()
        entries.append({
            "file": fname,
            "size": [height, width],
            "seed": args.seed,
            "index": i,
            "rng": f"numpy.random.default_rng([{args.seed}, {i}])",
            "generator": generator,
            **style,
            "params": drawn,
            "free_cells": info["free_cells"],
            "free_fraction": info["free_fraction"],
            "components": info["components"],
            "command": command,
        })
        print(f"wrote {out / fname}  {height}x{width}  free={info['free_cells']} ({info['free_fraction']:.1%})")
    _write_manifest(out, manifest, entries, "8-bit greyscale PNG, one pixel per cell; 0 = wall, 255 = free; "
                                            "free cells form one 4-connected component")
    return 0


def _excluded_ids(paths: Sequence[str]) -> set[str]:
    """House ids named by ``--exclude``: a folder gives the stems of its PNGs (any depth), a
    ``.json`` file the ``id`` of each record of its ``maps`` list (an index such as the HouseExpo
    sample's), any other file its whitespace-separated words (such as ``bad_json_files.txt``)."""
    out: set[str] = set()
    for item in paths:
        p = Path(item)
        if p.is_dir():
            out.update(q.stem for q in p.rglob("*.png"))
        elif p.suffix.lower() == ".json":
            records = _load_manifest(p).get("maps", [])
            out.update(str(r["id"]) for r in records if isinstance(r, dict) and "id" in r)
        elif p.is_file():
            out.update(Path(w).stem for w in p.read_text(encoding="utf-8").split())
        else:
            raise MapError(f"--exclude {p}: no such file or folder")
    return out


def _parse_fold(text: str) -> tuple[int, int]:
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a fold looks like K/N (e.g. 0/4), got {text!r}") from None
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f"a fold K/N needs 0 <= K < N, got {text!r}")
    return k, n


def house_fold(house_id: str, folds: int) -> int:
    """The fold (0..folds-1) of a house: crc32 of its id, so a split never depends on which other
    houses are present."""
    return zlib.crc32(house_id.encode("utf-8")) % folds


def _cmd_houseexpo(args: argparse.Namespace, argv: Sequence[str]) -> int:
    try:
        scales = [float(v) for v in args.meters_per_cell.split(",")]
    except ValueError:
        scales = []
    if not scales or min(scales) <= 0:
        raise MapError(f"--meters-per-cell: positive numbers separated by commas, got {args.meters_per_cell!r}")
    if not 1 <= args.min_side <= args.max_side:
        raise MapError(f"--min-side/--max-side: need 1 <= min <= max, got {args.min_side} and {args.max_side}")
    if args.skip_fold and not args.fold:
        raise MapError("--skip-fold needs --fold K/N (which fold to leave out)")
    sources = sorted({q for item in args.sources for q in (sorted(Path(item).glob("*.json")) if Path(item).is_dir()
                                                              else [_existing_file(item)])})
    if not sources:
        raise MapError(f"{' '.join(args.sources)}: no HouseExpo .json houses")
    excluded = _excluded_ids(args.exclude)
    out = Path(args.out)
    manifest = _map_folder(out)
    command = "python -m envs.maps " + shlex.join(argv)
    entries: list[dict[str, Any]] = []
    skipped = {"excluded": 0, "other fold": 0, "small": 0, "size": 0}
    for path in sources:
        house = path.stem
        if house in excluded:
            skipped["excluded"] += 1
            continue
        if args.fold and (house_fold(house, args.fold[1]) == args.fold[0]) == args.skip_fold:
            skipped["other fold"] += 1
            continue
        if polygon_area(_read_verts(path)) < args.min_area:
            skipped["small"] += 1
            continue
        for scale in scales:
            gmap = GridMap.from_houseexpo_json(path, meters_per_cell=scale)
            if not (args.min_side <= min(gmap.shape) and max(gmap.shape) <= args.max_side):
                skipped["size"] += 1
                continue
            fname = f"{house}_{round(scale * 1000)}mm.png"
            gmap.to_png(out / fname)
            info = gmap.summary()
            entries.append({"file": fname, "house": house, "source": str(path), "meters_per_cell": scale,
                            "size": list(gmap.shape), "free_cells": info["free_cells"],
                            "free_fraction": info["free_fraction"], "command": command})
            print(f"wrote {out / fname}  {gmap.shape[0]}x{gmap.shape[1]}  free={info['free_cells']}")
    _write_manifest(out, manifest, entries, "8-bit greyscale PNG, one pixel per cell; 0 = wall, 255 = free; "
                                            "rasterised from HouseExpo JSON houses by GridMap.from_houseexpo_json")
    print(f"wrote {len(entries)} maps of {len({e['house'] for e in entries})} houses to {out}; skipped houses: "
          f"{skipped['excluded']} excluded, {skipped['other fold']} in the other fold, {skipped['small']} below "
          f"{args.min_area:g} m2; {skipped['size']} (house, scale) "
          f"pairs outside {args.min_side}-{args.max_side} cells a side")
    return 0


def _cmd_info(args: argparse.Namespace, argv: Sequence[str]) -> int:
    for path in find_maps(args.paths):
        s = load_map(path).summary()
        print(
            f"{path}: {s['height']}x{s['width']}  free={s['free_cells']} ({s['free_fraction']:.1%})  "
            f"components={s['components']}  largest={s['largest_component']}"
        )
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m envs.maps", description="Occupancy-grid map tools.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    gen = sub.add_parser("generate", help="write procedural floor plans as PNG + manifest.json")
    gen.add_argument("--size", type=_parse_size, required=True, help="HxW in cells, e.g. 60x80")
    gen.add_argument("--count", type=int, default=1, help="number of maps (default 1)")
    gen.add_argument("--seed", type=int, default=0, help="map i uses default_rng([seed, i])")
    gen.add_argument("--out", required=True, help="output folder (manifest.json is updated there)")
    gen.add_argument("--prefix", default="gen", help="file name prefix (default 'gen')")
    gen.add_argument("--generator", choices=("floorplan", "stream", "house", "dungeon", "cave"), default="floorplan",
                     help="floorplan: envs.mapgen's fixed parameters (the maps/ folders); stream: the training "
                          "stream's styles and parameter ranges at this size (envs.map_styles); house, dungeon, cave: "
                          "one of its styles (default floorplan)")
    gen.set_defaults(func=_cmd_generate)
    house = sub.add_parser("houseexpo", help="rasterise HouseExpo JSON houses to PNG + manifest.json (training maps)")
    house.add_argument("sources", nargs="+", help="HouseExpo .json files and/or folders of them")
    house.add_argument("--out", required=True, help="output folder (manifest.json is updated there)")
    house.add_argument("--meters-per-cell", default="0.15",
                       help="scales, comma-separated: each house is written once per scale (default 0.15)")
    house.add_argument("--exclude", nargs="*", default=[],
                       help="house ids to leave out: folders of PNGs (their names), index .json files (their maps' "
                            "ids) or text files of ids, e.g. the evaluation maps' index and bad_json_files.txt")
    house.add_argument("--fold", type=_parse_fold, default=None,
                       help="K/N: only the houses of fold K of N (crc32 of the id mod N); with --skip-fold all the others")
    house.add_argument("--skip-fold", action="store_true", help="with --fold: every house except fold K's")
    house.add_argument("--min-area", type=float, default=20.0,
                       help="skip a house whose polygon covers less (square metres; default 20: a room, not a house)")
    house.add_argument("--min-side", type=int, default=40, help="skip a (house, scale) with a side below this (default 40)")
    house.add_argument("--max-side", type=int, default=160, help="skip a (house, scale) with a side above this (default 160)")
    house.set_defaults(func=_cmd_houseexpo)
    info = sub.add_parser("info", help="print size, free cells and components of maps")
    info.add_argument("paths", nargs="+", help="map files (.png/.json) and/or folders of .png")
    info.set_defaults(func=_cmd_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (1 on a map error, with a one-line message)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args, argv))
    except (MapError, ValueError, OSError) as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
