"""Generated maps in three styles, each a function of a random generator (the training map
stream, :mod:`envs.map_stream`, draws one per episode; ``python -m envs.maps generate
--generator stream`` writes sets of them).

* ``house``: the BSP floor plans of :mod:`envs.mapgen` with every knob drawn from a wide range
  (room count and size through ``min_room`` / ``max_room`` / ``room_scale`` / ``split_prob``,
  door and corridor widths, extra doors that make loops, removed corner rooms and margins that
  make L-, U- and T-shaped outlines, wall stubs, pillars), plus cut-off diagonal corners, a
  lattice of columns in open halls and scattered clutter.
* ``dungeon``: rectangular rooms in solid rock joined by L-shaped corridors along a minimum
  spanning tree of the room centres (:func:`scipy.sparse.csgraph.minimum_spanning_tree`) plus
  a few extra corridors (loops).
* ``cave``: cellular-automaton caves (random fill, then the 4-5 rule: a cell becomes wall when
  5 or more of its 3 x 3 block are wall), drawn on a coarse grid and upsampled for wide caves.

Every map has wall on its outermost cells, one 4-connected free component (the rest is
filled) and no diagonal gap between two wall cells that a beam could slip through
(:func:`close_diagonal_gaps`). Everything is array operations; Python loops run only over
rooms, corridors and features (tens), never over cells.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse.csgraph import minimum_spanning_tree

from .mapgen import FloorPlanParams, generate_floor_plan, keep_largest

__all__ = ["STYLES", "RANGES", "FEATURES", "MIN_SIDE", "DEFAULT_STYLES", "draw_map", "draw_params", "draw_size",
           "close_diagonal_gaps", "house", "dungeon", "cave"]

STYLES = ("house", "dungeon", "cave")
DEFAULT_STYLES = {"house": 0.7, "dungeon": 0.15, "cave": 0.15}  # the stream's default weights
DEFAULT_SIZE_RANGE = (40, 160)  # the stream's default sides in cells
DEFAULT_MAX_ASPECT = 2.0
_FOUR = ndimage.generate_binary_structure(2, 1)
_BLOCK = np.ones((3, 3), dtype=np.int16)

# The ranges every drawn parameter lies in (inclusive; an int range draws integers). A house's
# door_max is door_min + door_extra, its max_room 2 * min_room + 1 + max_room_extra.
RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "house": {
        "min_room": (8, 16), "max_room_extra": (0, 60), "room_scale": (1.0, 2.0), "split_prob": (0.05, 0.6),
        "door_min": (3, 5), "door_extra": (0, 3), "extra_door_prob": (0.0, 0.7),
        "corridor_prob": (0.0, 0.9), "corridor_width_min": (3, 6), "corridor_width_extra": (0, 3),
        "corridor_min_length": (20, 40), "corridor_door_prob": (0.5, 1.0), "margin_share": (0.0, 0.3),
        "remove_rooms": (0, 4), "remove_prob": (0.3, 1.0), "remove_max_share": (0.1, 0.35),
        "stubs": (0, 10), "stub_length_max": (3, 10), "pillars": (0, 12), "pillar_size_max": (1, 4),
        "chamfers": (1, 2), "chamfer_share": (0.15, 0.4), "column_spacing": (7, 12),
        "clutter": (1, 15), "clutter_size_max": (1, 3),
    },
    "dungeon": {
        "rooms": (5, 20), "room_min": (6, 10), "room_extra": (4, 20), "gap": (2, 5),
        "corridor_width": (2, 5), "loops": (0.0, 0.5), "column_spacing": (7, 12),
    },
    "cave": {
        "scale": (2, 4), "fill": (0.42, 0.52), "iterations": (2, 5),
    },
}
# The share of maps of a style with a feature at all (its knobs are drawn from RANGES either way)
FEATURES: dict[str, dict[str, float]] = {
    "house": {"chamfers": 0.3, "columns": 0.15, "clutter": 0.4},
    "dungeon": {"columns": 0.2},
    "cave": {},
}


MIN_SIDE = 24  # the smallest side a style draws (a house there still gets two rooms: min_room is capped)


# ----------------------------------------------------------------------------- drawing
def _uniform(rng: np.random.Generator, bounds: tuple[float, float], integer: bool) -> Any:
    lo, hi = bounds
    return int(rng.integers(lo, hi + 1)) if integer else float(rng.uniform(lo, hi))


def draw_params(style: str, rng: np.random.Generator) -> dict[str, Any]:
    """Every parameter of ``style`` drawn uniformly from its range in :data:`RANGES`; then each
    feature of :data:`FEATURES` kept with its share (else its count is 0: ``columns`` is 0 or 1)."""
    out = {}
    for name, bounds in RANGES[style].items():
        out[name] = _uniform(rng, bounds, isinstance(bounds[0], int) and isinstance(bounds[1], int))
    for name, share in FEATURES[style].items():
        on = bool(rng.random() < share)
        out[name] = (out[name] if on else 0) if name in out else int(on)
    return out


def draw_size(rng: np.random.Generator, size_range: tuple[int, int], max_aspect: float) -> tuple[int, int]:
    """(height, width), each uniform in ``size_range``, redrawn until the aspect ratio fits."""
    lo, hi = size_range
    for _ in range(100):
        h, w = (int(v) for v in rng.integers(lo, hi + 1, size=2))
        if max(h, w) <= max_aspect * min(h, w):
            return h, w
    return h, h  # only reached with a tiny max_aspect and a wide range: a square fits always


def draw_map(rng: np.random.Generator, styles: dict[str, float] | None = None,
             size_range: tuple[int, int] = DEFAULT_SIZE_RANGE, max_aspect: float = DEFAULT_MAX_ASPECT,
             size: tuple[int, int] | None = None, style: str | None = None) -> tuple[np.ndarray, str, dict[str, Any]]:
    """(occupancy (True = wall), style, parameters): the style (unless given) by its weight in
    ``styles`` (default :data:`DEFAULT_STYLES`), the size (unless given) from ``size_range``, the
    parameters from :data:`RANGES`, then the map, all from ``rng``."""
    if style is None:
        styles = DEFAULT_STYLES if styles is None else styles
        names = [s for s in STYLES if styles.get(s, 0) > 0]
        weights = np.array([styles[s] for s in names], dtype=float)
        style = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    elif style not in STYLES:
        raise ValueError(f"style: unknown {style!r} (known: {', '.join(STYLES)})")
    h, w = size if size is not None else draw_size(rng, size_range, max_aspect)
    if min(h, w) < MIN_SIDE:
        raise ValueError(f"map size {h}x{w} too small for the stream (minimum {MIN_SIDE} per side)")
    params = draw_params(style, rng)
    occ = _BUILDERS[style](int(h), int(w), rng, params)
    return occ, style, params


# ----------------------------------------------------------------------------- shared steps
def close_diagonal_gaps(occ: np.ndarray) -> np.ndarray:
    """Fill one free cell of every 2 x 2 block whose walls touch only at a corner (a beam could
    pass between them): the upper free cell of the block. Repeated until none is left (filling
    can create a new one; every pass fills a cell, so it ends, in practice after 1-3 passes)."""
    occ = occ.copy()
    while True:
        a, b, c, d = occ[:-1, :-1], occ[:-1, 1:], occ[1:, :-1], occ[1:, 1:]
        main = a & d & ~b & ~c  # walls on the main diagonal: fill b (upper right)
        anti = b & c & ~a & ~d  # walls on the anti-diagonal: fill a (upper left)
        if not (main.any() or anti.any()):
            break
        occ[:-1, 1:] |= main
        occ[:-1, :-1] |= anti
    return occ


def _walled(occ: np.ndarray) -> np.ndarray:
    occ[[0, -1], :] = True
    occ[:, [0, -1]] = True
    return occ


def _finish(occ: np.ndarray) -> np.ndarray:
    return keep_largest(close_diagonal_gaps(_walled(occ)))


def _try(occ: np.ndarray, changed: np.ndarray, keep: float = 0.97) -> np.ndarray:
    """``changed`` if its free space is still one component, or its largest component keeps at
    least ``keep`` of ``occ``'s free cells (the rest filled); else ``occ``."""
    labels, n = ndimage.label(~changed, structure=_FOUR)
    if n <= 1:
        return changed
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    if sizes.max() >= keep * np.count_nonzero(~occ):
        return labels != int(np.argmax(sizes))
    return occ


def _columns(occ: np.ndarray, rng: np.random.Generator, spacing: int) -> np.ndarray:
    """A lattice of 1 x 1 or 2 x 2 columns every ``spacing`` cells wherever the column keeps 3
    free cells to any wall: in halls and wide corridors (cannot disconnect: each column stands
    alone in free space, 4 or more cells from the next)."""
    size = int(rng.integers(1, 3))
    r0, c0 = (int(v) for v in rng.integers(0, spacing, size=2))
    rows, cols = np.ogrid[: occ.shape[0], : occ.shape[1]]
    seeds = ((rows % spacing) == r0) & ((cols % spacing) == c0)
    room = ndimage.distance_transform_cdt(~occ, metric="chessboard") >= 4 + size  # 3 cells clear around
    seeds &= room
    if size == 2:  # grow each seed one cell down and one right (still 3 + free cells from any wall)
        seeds[1:, :] |= seeds[:-1, :].copy()
        seeds[:, 1:] |= seeds[:, :-1].copy()
    return occ | seeds


# ----------------------------------------------------------------------------- house
def house(height: int, width: int, rng: np.random.Generator, p: dict[str, Any]) -> np.ndarray:
    """A floor plan of :func:`envs.mapgen.generate_floor_plan` with the drawn knobs, then
    diagonal corners cut off, columns in halls, clutter."""
    door_max = p["door_min"] + p["door_extra"]
    # > 1: fewer, larger rooms on a large map (a whole house at a finer resolution, as HouseExpo
    # draws a house to fit its canvas); at most side / 70, so maps up to 70 cells keep the drawn size
    scale = min(p["room_scale"], max(1.0, min(height, width) / 70))
    min_room = min(max(round(scale * p["min_room"]), door_max + 2), min(height, width) - 2, (max(height, width) - 3) // 2)
    door_max = min(door_max, min_room - 2)
    params = FloorPlanParams(
        min_room=min_room, max_room=2 * min_room + 1 + round(scale * p["max_room_extra"]), split_prob=p["split_prob"],
        door_min=min(p["door_min"], door_max), door_max=door_max, extra_door_prob=p["extra_door_prob"],
        corridor_prob=p["corridor_prob"],
        corridor_width=(p["corridor_width_min"], p["corridor_width_min"] + p["corridor_width_extra"]),
        corridor_min_length=p["corridor_min_length"], corridor_door_prob=p["corridor_door_prob"],
        margin_share=p["margin_share"], remove_rooms=p["remove_rooms"], remove_prob=p["remove_prob"],
        remove_max_share=p["remove_max_share"], stubs=p["stubs"], stub_length=(2, p["stub_length_max"]),
        pillars=p["pillars"], pillar_size=(1, p["pillar_size_max"]),
    )
    occ = generate_floor_plan(height, width, rng, params)
    for _ in range(p["chamfers"]):
        occ = _try(occ, occ | _corner_triangle(occ, rng, p["chamfer_share"]), keep=0.9)
    if p["columns"]:
        occ = _columns(occ, rng, p["column_spacing"])
    if p["clutter"]:
        occ = _try(occ, occ | _clutter(occ, rng, p["clutter"], p["clutter_size_max"]))
    return _finish(occ)


def _corner_triangle(occ: np.ndarray, rng: np.random.Generator, share: float) -> np.ndarray:
    """A right triangle cut off one corner of the free space's bounding box, legs ``share`` of
    its sides (at least 4 cells): a diagonal outer wall."""
    rows, cols = np.nonzero(~occ)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    a, b = max(4.0, share * (r1 - r0)), max(4.0, share * (c1 - c0))
    rr, cc = np.ogrid[: occ.shape[0], : occ.shape[1]]
    corner = int(rng.integers(4))
    dr = (rr - r0 + 0.5) if corner in (0, 1) else (r1 - rr - 0.5)
    dc = (cc - c0 + 0.5) if corner in (0, 2) else (c1 - cc - 0.5)
    return (dr / a + dc / b) < 1.0


def _clutter(occ: np.ndarray, rng: np.random.Generator, count: int, size_max: int) -> np.ndarray:
    """``count`` square blocks (furniture) of 1..size_max cells at random free cells with 2 free
    cells around them."""
    sizes = rng.integers(1, size_max + 1, size=count)
    clear = ndimage.distance_transform_cdt(~occ, metric="chessboard")
    out = np.zeros_like(occ)
    free = np.flatnonzero(clear.ravel() >= 3 + size_max)
    if len(free) == 0:
        return out
    picks = free[rng.integers(len(free), size=count)]
    for flat, s in zip(picks.tolist(), sizes.tolist()):
        r, c = divmod(flat, occ.shape[1])
        out[r:r + s, c:c + s] = True
    return out


# ----------------------------------------------------------------------------- dungeon
def dungeon(height: int, width: int, rng: np.random.Generator, p: dict[str, Any]) -> np.ndarray:
    """Rooms in rock, joined by L-shaped corridors along the minimum spanning tree of their
    centres plus ``loops`` x rooms extra corridors between near rooms; maybe hall columns."""
    occ = np.ones((height, width), dtype=bool)
    taken = np.zeros_like(occ)
    gap, side_max = p["gap"], p["room_min"] + p["room_extra"]
    rooms: list[tuple[int, int, int, int]] = []
    for _ in range(6 * p["rooms"]):
        if len(rooms) == p["rooms"]:
            break
        rh, rw = (int(min(v, s - 2)) for v, s in zip(rng.integers(p["room_min"], side_max + 1, size=2), (height, width)))
        r0, c0 = int(rng.integers(1, height - rh)), int(rng.integers(1, width - rw))
        if taken[max(r0 - gap, 0):r0 + rh + gap, max(c0 - gap, 0):c0 + rw + gap].any():
            continue
        taken[r0:r0 + rh, c0:c0 + rw] = True
        rooms.append((r0, c0, rh, rw))
    for r0, c0, rh, rw in rooms:
        occ[r0:r0 + rh, c0:c0 + rw] = False
    centres = np.array([(r0 + rh // 2, c0 + rw // 2) for r0, c0, rh, rw in rooms], dtype=float)
    if len(rooms) > 1:
        dist = np.abs(centres[:, None, :] - centres[None, :, :]).sum(axis=-1)  # L-corridor lengths
        tree = minimum_spanning_tree(dist).tocoo()
        edges = list(zip(tree.row.tolist(), tree.col.tolist()))
        extra = int(round(p["loops"] * len(rooms)))
        if extra:
            upper = np.triu(np.ones_like(dist, dtype=bool), 1)
            upper[tree.row, tree.col] = upper[tree.col, tree.row] = False
            i, j = np.nonzero(upper)
            order = np.argsort(dist[i, j], kind="stable")[: 2 * extra]  # among the shorter links
            pick = rng.permutation(order)[:extra]
            edges += list(zip(i[pick].tolist(), j[pick].tolist()))
        cw = p["corridor_width"]
        for a, b in edges:
            _carve_l(occ, centres[a].astype(int), centres[b].astype(int), cw, bool(rng.integers(2)))
    occ = _walled(occ)
    if p["columns"]:
        occ = _columns(occ, rng, p["column_spacing"])
    return _finish(occ)


def _carve_l(occ: np.ndarray, a: np.ndarray, b: np.ndarray, width: int, rows_first: bool) -> None:
    """A corridor ``width`` cells wide from cell ``a`` to cell ``b``: along one axis, then the other."""
    h, w = occ.shape
    lo = -(width // 2)
    corner = (b[0], a[1]) if rows_first else (a[0], b[1])
    for (r_a, c_a), (r_b, c_b) in ((a, corner), (corner, b)):
        r0, r1 = min(r_a, r_b) + lo, max(r_a, r_b) + lo + width
        c0, c1 = min(c_a, c_b) + lo, max(c_a, c_b) + lo + width
        occ[max(r0, 1):min(r1, h - 1), max(c0, 1):min(c1, w - 1)] = False


# ----------------------------------------------------------------------------- cave
def cave(height: int, width: int, rng: np.random.Generator, p: dict[str, Any]) -> np.ndarray:
    """A cellular-automaton cave: random fill on a grid ``scale`` times coarser, ``iterations``
    of the 4-5 rule, upsampled and smoothed once at full size. Redrawn with less fill (up to 4
    times) while the largest cave holds under 30 % of the map."""
    f = p["scale"]
    hs, ws = -(-height // f), -(-width // f)
    fill = p["fill"]
    for _ in range(4):
        wall = rng.random((hs, ws)) < fill
        for _ in range(p["iterations"]):
            wall = _majority(_walled(wall))
        occ = np.repeat(np.repeat(wall, f, axis=0), f, axis=1)[:height, :width]
        if f > 1:
            occ = _majority(_walled(occ))
        occ = _finish(occ)
        if np.count_nonzero(~occ) >= 0.3 * height * width:
            break
        fill -= 0.04
    return occ


def _majority(wall: np.ndarray) -> np.ndarray:
    """The 4-5 rule: wall where 5 or more of the 3 x 3 block (outside counts as wall) are wall."""
    return ndimage.correlate(wall.astype(np.int16), _BLOCK, mode="constant", cval=1) >= 5


_BUILDERS = {"house": house, "dungeon": dungeon, "cave": cave}
