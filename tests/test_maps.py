"""Tests for envs.maps (GridMap, loaders, CLI) and envs.mapgen (floor-plan generator)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from envs.mapgen import FloorPlanParams, generate_floor_plan
from envs.maps import MAX_MAP_CELLS, GridMap, MapError, find_maps, load_map, map_cell_limit
from envs.maps import main as maps_main

REPO = Path(__file__).resolve().parents[1]
HOUSEEXPO = Path(__file__).resolve().parents[2] / "shared" / "maps" / "houseexpo"

# 0/1 = wall, '.' = free.  Two components: a 3x4 room (12 cells) and one isolated cell.
TINY = [
    "#######",
    "#....##",
    "#....#.",
    "#....##",
    "#######",
]


def _grid(rows: list[str]) -> np.ndarray:
    return np.array([[ch == "#" for ch in row] for row in rows])


def _write_png(path: Path, occupied: np.ndarray, wall: int = 0, free: int = 255, mode: str = "L") -> Path:
    pixels = np.where(occupied, wall, free).astype(np.uint8)
    img = Image.fromarray(pixels)
    if mode != "L":
        img = img.convert(mode)
    img.save(path)
    return path


def _n_components(occ: np.ndarray) -> int:
    return int(ndimage.label(~occ)[1])  # default structure = 4-connectivity


# ---------------------------------------------------------------------- PNG loading
def test_from_png_tiny_map(tmp_path: Path) -> None:
    occ = _grid(TINY)
    gm = GridMap.from_png(_write_png(tmp_path / "tiny.png", occ))
    assert gm.shape == (5, 7) and gm.height == 5 and gm.width == 7
    assert gm.occupied.dtype == bool
    np.testing.assert_array_equal(gm.occupied, occ)
    np.testing.assert_array_equal(gm.free, ~occ)
    assert gm.n_free == 13
    assert gm.name == "tiny" and gm.source == str(tmp_path / "tiny.png")
    assert not gm.occupied.flags.writeable
    with pytest.raises(ValueError):
        gm.occupied[0, 0] = False


def test_png_threshold_is_128(tmp_path: Path) -> None:
    pixels = np.full((3, 4), 255, dtype=np.uint8)
    pixels[1, 1], pixels[1, 2] = 127, 128
    pixels[0, :] = 0
    path = tmp_path / "thr.png"
    Image.fromarray(pixels).save(path)
    gm = GridMap.from_png(path)
    assert gm.occupied[1, 1]  # 127 -> wall
    assert not gm.occupied[1, 2]  # 128 -> free
    assert gm.occupied[0].all()


def test_png_rgb_and_palette_accepted(tmp_path: Path) -> None:
    occ = _grid(TINY)
    for mode in ("RGB", "RGBA", "P", "1"):
        gm = GridMap.from_png(_write_png(tmp_path / f"m_{mode}.png", occ, mode=mode))
        np.testing.assert_array_equal(gm.occupied, occ, err_msg=mode)


def test_png_round_trip(tmp_path: Path) -> None:
    occ = generate_floor_plan(30, 40, np.random.default_rng(5))
    gm = GridMap.from_array(occ, name="gen")
    out = tmp_path / "sub" / "rt.png"
    gm.to_png(out)
    with Image.open(out) as img:
        assert img.mode == "L"
        assert set(np.unique(np.asarray(img))) <= {0, 255}
    back = GridMap.from_png(out)
    np.testing.assert_array_equal(back.occupied, occ)
    assert [p.name for p in out.parent.iterdir()] == ["rt.png"]  # no temp file left behind


def test_from_array_copies_and_freezes() -> None:
    arr = _grid(TINY)
    gm = GridMap.from_array(arr.astype(np.uint8), name="t")
    arr[1, 1] = True
    assert not gm.occupied[1, 1]
    assert arr.flags.writeable
    assert not gm.free.flags.writeable


# ---------------------------------------------------------------------- bad inputs
def test_missing_file(tmp_path: Path) -> None:
    for loader in (GridMap.from_png, GridMap.from_houseexpo_json, load_map):
        with pytest.raises(MapError, match=r"nothere\.(png|json): no such file"):
            loader(tmp_path / ("nothere.json" if loader is GridMap.from_houseexpo_json else "nothere.png"))


def test_not_an_image(tmp_path: Path) -> None:
    bad = tmp_path / "notimage.png"
    bad.write_text("hello, I am text")
    with pytest.raises(MapError, match=r"notimage\.png: not a readable image"):
        GridMap.from_png(bad)


def test_truncated_png(tmp_path: Path) -> None:
    good = _write_png(tmp_path / "g.png", generate_floor_plan(40, 40, np.random.default_rng(0)))
    bad = tmp_path / "truncated.png"
    bad.write_bytes(good.read_bytes()[:60])
    with pytest.raises(MapError, match=r"truncated\.png: not a readable image"):
        GridMap.from_png(bad)


def test_non_2d_array() -> None:
    with pytest.raises(MapError, match=r"cube: map must be a 2-D array"):
        GridMap.from_array(np.zeros((3, 3, 3), dtype=bool), name="cube")
    with pytest.raises(MapError, match=r"line: map must be a 2-D array"):
        GridMap.from_array(np.zeros(5, dtype=bool), name="line")
    with pytest.raises(MapError, match=r"ragged: map is not an array"):
        GridMap.from_array([[0, 0], [0]], name="ragged")


def test_no_free_cell(tmp_path: Path) -> None:
    path = _write_png(tmp_path / "allwall.png", np.ones((4, 4), dtype=bool))
    with pytest.raises(MapError, match=r"allwall\.png: map has no free cell"):
        GridMap.from_png(path)


def test_single_free_cell(tmp_path: Path) -> None:
    occ = np.ones((5, 5), dtype=bool)
    occ[2, 2] = False
    occ[0, 4] = False  # another isolated cell: largest component still size 1
    path = _write_png(tmp_path / "onecell.png", occ)
    with pytest.raises(MapError, match=r"onecell\.png: free space is a single cell; nothing to explore"):
        GridMap.from_png(path)
    with pytest.raises(MapError, match=r"src\.png: free space is a single cell"):
        GridMap.from_array(occ, name="n", source="src.png")


def test_bad_json(tmp_path: Path) -> None:
    notjson = tmp_path / "garbage.json"
    notjson.write_text("{not json")
    with pytest.raises(MapError, match=r"garbage\.json: not valid JSON"):
        GridMap.from_houseexpo_json(notjson)
    noverts = tmp_path / "noverts.json"
    noverts.write_text(json.dumps({"id": "x", "bbox": {}}))
    with pytest.raises(MapError, match=r"noverts\.json: no 'verts'"):
        load_map(noverts)
    badverts = tmp_path / "badverts.json"
    badverts.write_text(json.dumps({"verts": [[0, 0], [1, "a"]]}))
    with pytest.raises(MapError, match=r"badverts\.json: 'verts' is not a list"):
        GridMap.from_houseexpo_json(badverts)


def test_unsupported_suffix(tmp_path: Path) -> None:
    path = tmp_path / "map.txt"
    path.write_text("x")
    with pytest.raises(MapError, match=r"map\.txt: unsupported map format"):
        load_map(path)


# ---------------------------------------------------------------------- HouseExpo JSON
def test_houseexpo_json_square(tmp_path: Path) -> None:
    # A 3 m x 1.5 m room at 0.15 m per cell: 20 x 10 free cells (rows = y), 1 wall border.
    path = tmp_path / "room.json"
    path.write_text(json.dumps({"verts": [[1.0, 2.0], [4.0, 2.0], [4.0, 3.5], [1.0, 3.5]]}))
    gm = GridMap.from_houseexpo_json(path, meters_per_cell=0.15, border=1)
    assert gm.shape == (12, 22)
    assert gm.n_free == 200
    assert gm.occupied[0].all() and gm.occupied[-1].all()
    assert gm.occupied[:, 0].all() and gm.occupied[:, -1].all()
    assert gm.name == "room"
    assert GridMap.from_houseexpo_json(path, border=3).shape == (16, 26)


def test_houseexpo_json_keeps_largest_component(tmp_path: Path) -> None:
    # A 3 m x 3 m room and a 1.2 m x 1.5 m room joined by a 5 cm high sliver (1/3 of a
    # 0.15 m cell, below 75 %): two components after rasterising, the big one is kept.
    verts = [[0, 0], [4.5, 0], [4.5, 1.5], [3.3, 1.5], [3.3, 0.05], [3.0, 0.05], [3.0, 3.0], [0, 3.0]]
    path = tmp_path / "two.json"
    path.write_text(json.dumps({"verts": verts}))
    gm = GridMap.from_houseexpo_json(path, meters_per_cell=0.15)
    assert gm.components()[1] == 1
    assert gm.shape == (22, 32)
    assert gm.n_free == 20 * 20  # the 3 m x 3 m room only
    assert gm.free[1:21, 1:21].all()


def _crop_free(free: np.ndarray) -> np.ndarray:
    rows, cols = np.flatnonzero(free.any(axis=1)), np.flatnonzero(free.any(axis=0))
    return free[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]


def _iou_top_left(a: np.ndarray, b: np.ndarray) -> float:
    h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])
    pa, pb = np.zeros((h, w), bool), np.zeros((h, w), bool)
    pa[:a.shape[0], :a.shape[1]] = a
    pb[:b.shape[0], :b.shape[1]] = b
    return float((pa & pb).sum() / (pa | pb).sum())


@pytest.mark.skipif(not (HOUSEEXPO / "index.json").is_file(), reason=f"HouseExpo sample maps not found at {HOUSEEXPO}")
def test_houseexpo_json_matches_shipped_pngs() -> None:
    index = json.loads((HOUSEEXPO / "index.json").read_text())
    assert len(index["maps"]) > 0
    for rec in index["maps"]:
        mine = GridMap.from_houseexpo_json(HOUSEEXPO / "source_json" / f"{rec['id']}.json",
                                           meters_per_cell=rec["metres_per_cell"])
        ref = GridMap.from_png(HOUSEEXPO / rec["png"])
        assert mine.components()[1] == 1
        assert abs(mine.n_free - ref.n_free) <= 0.03 * ref.n_free, rec["id"]
        free = np.rot90(mine.free) if rec["rotated_90"] else mine.free
        a, b = _crop_free(free), _crop_free(ref.free)
        assert abs(a.shape[0] - b.shape[0]) <= 1 and abs(a.shape[1] - b.shape[1]) <= 1, rec["id"]
        assert _iou_top_left(a, b) >= 0.94, rec["id"]


# ---------------------------------------------------------------------- components / starts
def test_components_and_largest() -> None:
    gm = GridMap.from_array(_grid(TINY), name="tiny")
    labels, n = gm.components()
    assert n == 2 and labels[0, 0] == 0
    largest = gm.largest_component()
    assert largest.sum() == 12 and not largest[2, 6]
    assert gm.component_of((2, 6)).sum() == 1
    np.testing.assert_array_equal(gm.component_of((1, 1)), largest)
    with pytest.raises(MapError, match="inside a wall"):
        gm.component_of((0, 0))


def test_components_are_4_connected() -> None:
    gm = GridMap.from_array(_grid(["######", "#..###", "###..#", "######"]), name="diag")
    assert gm.components()[1] == 2  # the two pairs touch only diagonally
    assert gm.largest_component().sum() == 2


def test_random_start_in_largest_component_and_deterministic() -> None:
    gm = GridMap.from_array(_grid(TINY), name="tiny")
    largest = gm.largest_component()
    rng = np.random.default_rng(0)
    starts = [gm.random_start(rng) for _ in range(300)]
    assert all(isinstance(v, int) for s in starts for v in s)
    assert all(largest[r, c] for r, c in starts)
    assert len(set(starts)) == 12  # covers the whole component, never the isolated cell
    again = np.random.default_rng(0)
    assert [gm.random_start(again) for _ in range(300)] == starts


def test_check_start() -> None:
    gm = GridMap.from_array(np.pad(np.zeros((58, 78), bool), 1, constant_values=True), name="box")
    assert gm.check_start((1, 2)) == (1, 2)
    assert gm.check_start(np.array([3, 4])) == (3, 4)
    assert all(type(v) is int for v in gm.check_start(np.array([3, 4])))
    with pytest.raises(MapError, match=r"box: start \(60, 5\) is outside the 60x80 map"):
        gm.check_start((60, 5))
    with pytest.raises(MapError, match=r"box: start \(-1, 5\) is outside the 60x80 map"):
        gm.check_start((-1, 5))
    with pytest.raises(MapError, match=r"box: start \(0, 5\) is inside a wall"):
        gm.check_start((0, 5))
    with pytest.raises(MapError, match="not a \\(row, col\\) pair"):
        gm.check_start((1.5, 2))


# ---------------------------------------------------------------------- generator
@pytest.mark.parametrize("size", [(20, 20), (30, 40), (60, 80), (77, 93), (95, 95)])
def test_generator_properties(size: tuple[int, int]) -> None:
    fractions = []
    for seed in range(12):
        occ = generate_floor_plan(*size, np.random.default_rng([seed, 0]))
        assert occ.shape == size and occ.dtype == bool
        assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
        assert _n_components(occ) == 1, (size, seed)
        fractions.append((~occ).mean())
        GridMap.from_array(occ, name="g")  # passes validation
    assert min(fractions) > 0.4 and max(fractions) < 0.92, fractions
    assert 0.6 <= float(np.median(fractions)) <= 0.85, fractions


def test_generator_deterministic_and_seed_dependent() -> None:
    a = generate_floor_plan(60, 80, np.random.default_rng([7, 0]))
    b = generate_floor_plan(60, 80, np.random.default_rng([7, 0]))
    c = generate_floor_plan(60, 80, np.random.default_rng([8, 0]))
    np.testing.assert_array_equal(a, b)
    assert (a != c).any()


def test_generator_has_rooms_and_doors() -> None:
    occ = generate_floor_plan(95, 95, np.random.default_rng([3, 0]))
    # Closing 7-cell gaps in the walls shuts the doors (<= 5 wide): several rooms remain.
    closed = ndimage.binary_closing(occ, structure=np.ones((1, 7))) | ndimage.binary_closing(occ, structure=np.ones((7, 1)))
    labels, _ = ndimage.label(~closed)
    sizes = np.bincount(labels.ravel())[1:]
    assert (sizes >= 30).sum() >= 5  # rooms of at least 30 cells
    thin = occ[1:-1, 1:-1] & ~occ[1:-1, :-2] & ~occ[1:-1, 2:]
    assert thin.sum() > 50


def test_generator_rejects_tiny_and_bad_params() -> None:
    with pytest.raises(ValueError, match="too small"):
        generate_floor_plan(8, 30, np.random.default_rng(0))
    with pytest.raises(ValueError, match="door_max"):
        generate_floor_plan(30, 30, np.random.default_rng(0), FloorPlanParams(min_room=5, door_max=5))


def test_generator_params_change_output() -> None:
    base = generate_floor_plan(60, 80, np.random.default_rng(1))
    plain = generate_floor_plan(60, 80, np.random.default_rng(1), FloorPlanParams(
        split_prob=0.0, max_room=100, margin_share=0.0, remove_rooms=0, stubs=0, pillars=0))
    # only the compulsory first split, no features: two rooms, one straight wall, one door
    r, c = np.nonzero(plain[1:-1, 1:-1])
    line, length = (r, 78) if len(np.unique(r)) == 1 else (c, 58)
    assert len(np.unique(line)) == 1
    assert length - 5 <= len(line) <= length - 3
    assert _n_components(plain) == 1
    assert (base != plain).any()


# ---------------------------------------------------------------------- find_maps
def test_find_maps(tmp_path: Path) -> None:
    occ = _grid(TINY)
    folder = tmp_path / "maps"
    folder.mkdir()
    for name in ("b.png", "a.png", "c.png"):
        _write_png(folder / name, occ)
    (folder / "notes.txt").write_text("ignored")
    single = _write_png(tmp_path / "single.png", occ)
    assert find_maps([folder]) == [folder / "a.png", folder / "b.png", folder / "c.png"]
    assert find_maps([single, str(folder)]) == [single, folder / "a.png", folder / "b.png", folder / "c.png"]
    assert find_maps(single) == [single]
    with pytest.raises(MapError, match=r"missing\.png: no such file"):
        find_maps([folder, tmp_path / "missing.png"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MapError, match=r"empty: folder has no \.png maps"):
        find_maps([empty])


def test_shipped_maps_load() -> None:
    files = find_maps([REPO / "maps" / "train", REPO / "maps" / "test"])
    shapes = sorted(load_map(f).shape for f in files)
    assert shapes == [(60, 80)] * 4 + [(77, 93), (95, 95)]
    for f in files:
        assert load_map(f).components()[1] == 1


# ---------------------------------------------------------------------- CLI
def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "envs.maps", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_cli_generate_and_info(tmp_path: Path) -> None:
    out = tmp_path / "gen"
    res = _cli("generate", "--size", "30x40", "--count", "2", "--seed", "5", "--out", str(out))
    assert res.returncode == 0, res.stderr
    res2 = _cli("generate", "--size", "25x25", "--count", "1", "--seed", "6", "--out", str(out))
    assert res2.returncode == 0, res2.stderr
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["gen_25x25_s6_0.png", "gen_30x40_s5_0.png", "gen_30x40_s5_1.png"]
    manifest = json.loads((out / "manifest.json").read_text())
    entries = {e["file"]: e for e in manifest["maps"]}
    assert set(entries) == set(names)  # accumulated over both runs
    e = entries["gen_30x40_s5_1.png"]
    assert e["size"] == [30, 40] and e["seed"] == 5 and e["index"] == 1
    assert e["command"].startswith("python -m envs.maps generate --size 30x40 --count 2 --seed 5")
    assert e["params"]["door_min"] == 3
    gm = GridMap.from_png(out / "gen_30x40_s5_1.png")
    assert e["free_cells"] == gm.n_free
    # map i is independent of --count and equals the library call with default_rng([seed, i])
    np.testing.assert_array_equal(gm.occupied, generate_floor_plan(30, 40, np.random.default_rng([5, 1])))

    info = _cli("info", str(out))
    assert info.returncode == 0, info.stderr
    lines = info.stdout.strip().splitlines()
    assert len(lines) == 3 and "30x40" in lines[1] and "components=1" in lines[1]


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.png"
    res = _cli("info", str(missing))
    assert res.returncode != 0
    err = res.stderr.strip().splitlines()
    assert "Traceback" not in res.stderr
    assert err[-1].startswith("error:") and "nope.png" in err[-1] and "no such file" in err[-1]
    bad = tmp_path / "bad.png"
    bad.write_text("x")
    res = _cli("info", str(bad))
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert "bad.png: not a readable image" in res.stderr.strip().splitlines()[-1]
    res = _cli("generate", "--size", "5x5", "--out", str(tmp_path / "o"))
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert "too small" in res.stderr


# ---------------------------------------------------------------------- the map size limit (MAX_MAP_CELLS)
def test_houseexpo_json_spanning_100_km_is_refused_before_allocating(tmp_path: Path) -> None:
    # 100 km at 0.15 m per cell: 666,669 x 666,669 cells, 1.6 TiB of counts before this check
    path = tmp_path / "campus.json"
    path.write_text(json.dumps({"verts": [[0, 0], [100_000, 0], [100_000, 100_000], [0, 100_000]]}))
    for loader in (load_map, GridMap.from_houseexpo_json):
        with pytest.raises(MapError) as info:
            loader(path)
        message = str(info.value)
        assert "\n" not in message and message.startswith(f"{path}: map of 666669x666669 cells")
        assert f"size limit of {MAX_MAP_CELLS:,} cells" in message and "LAGS_MAX_MAP_CELLS=N" in message
    overflow = tmp_path / "overflow.json"  # the extent itself overflows a float
    overflow.write_text(json.dumps({"verts": [[-1e308, 0], [1e308, 0], [1e308, 1e308]]}))
    with pytest.raises(MapError, match=r"overflow\.json: map of unbounded size"):
        load_map(overflow)


def test_png_above_the_size_limit_is_refused_from_its_header(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("LAGS_MAX_MAP_CELLS", raising=False)
    assert MAX_MAP_CELLS == 2048 * 2048 == map_cell_limit()
    big = _write_png(tmp_path / "big.png", np.zeros((2049, 2048), dtype=bool))
    with pytest.raises(MapError, match=r"big\.png: map of 2049x2048 cells \(4,196,352\) is above the size limit "
                                       r"of 4,194,304 cells; raise it with LAGS_MAX_MAP_CELLS=N"):
        load_map(big)
    small = _write_png(tmp_path / "small.png", _grid(TINY))
    with pytest.raises(MapError, match=r"small\.png: map of 5x7 cells \(35\) is above the size limit of 34 cells"):
        GridMap.from_png(small, max_cells=34)
    assert load_map(small, max_cells=35).shape == (5, 7)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 10)  # PIL's own decompression-bomb refusal: one line too
    with pytest.raises(MapError, match=r"small\.png: image of more than 20 pixels, which PIL refuses"):
        load_map(small, max_cells=0)


def test_size_limit_is_raised_by_environment_variable_or_keyword(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "room.json"
    path.write_text(json.dumps({"verts": [[0.0, 0.0], [3.0, 0.0], [3.0, 1.5], [0.0, 1.5]]}))  # 12x22 with border
    with pytest.raises(MapError, match=r"room\.json: map of 12x22 cells \(264\) at 0\.15 m per cell"):
        load_map(path, max_cells=263)
    monkeypatch.setenv("LAGS_MAX_MAP_CELLS", "263")
    assert map_cell_limit() == 263
    with pytest.raises(MapError, match="above the size limit of 263 cells"):
        load_map(path)
    assert load_map(path, max_cells=264).shape == (12, 22)  # the keyword wins over the variable
    monkeypatch.setenv("LAGS_MAX_MAP_CELLS", "10_000")
    assert load_map(path).shape == (12, 22)
    monkeypatch.setenv("LAGS_MAX_MAP_CELLS", "0")  # no limit
    assert map_cell_limit() == 0 and load_map(path).shape == (12, 22)
    for bad in ("lots", "-5", "1.5"):
        monkeypatch.setenv("LAGS_MAX_MAP_CELLS", bad)
        with pytest.raises(MapError, match="LAGS_MAX_MAP_CELLS"):
            load_map(path)


def test_generate_refuses_a_size_above_the_limit(tmp_path: Path, capsys) -> None:
    out = tmp_path / "maps"
    assert maps_main(["generate", "--size", "100000x100000", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --size 100000x100000: 10,000,000,000 cells is above the map size limit")
    assert len(err.splitlines()) == 1 and not out.exists()


# ---------------------------------------------------------------------- HouseExpo training maps (CLI)
def _house(folder: Path, name: str, width_m: float, height_m: float) -> Path:
    path = folder / f"{name}.json"
    path.write_text(json.dumps({"id": name, "verts": [[0, 0], [width_m, 0], [width_m, height_m], [0, height_m]]}))
    return path


def test_houseexpo_command_writes_each_kept_house_at_each_scale_and_leaves_out_the_excluded(tmp_path, capsys) -> None:
    """``python -m envs.maps houseexpo``: one PNG per (house, scale) whose sides fit, each the
    loader's grid at that scale; houses an index names, houses below --min-area and scales whose
    map is too large are left out, and the manifest records what was written."""
    src, out = tmp_path / "json", tmp_path / "out"
    src.mkdir()
    _house(src, "big", 8.0, 6.0)  # 48 m2: 80x60 + border at 0.1 m, 40x30 + border at 0.2 m
    _house(src, "room", 3.0, 3.0)  # 9 m2: below the default 20 m2
    _house(src, "evaluated", 7.0, 7.0)
    (tmp_path / "index.json").write_text(json.dumps({"maps": [{"id": "evaluated", "png": "x/evaluated.png"}]}))
    argv = ["houseexpo", str(src), "--out", str(out), "--meters-per-cell", "0.1,0.2", "--min-side", "20",
            "--max-side", "70", "--exclude", str(tmp_path / "index.json")]
    assert maps_main(argv) == 0
    assert sorted(p.name for p in out.glob("*.png")) == ["big_200mm.png"]  # 0.1 m: 62x82, above --max-side 70
    written = load_map(out / "big_200mm.png")
    np.testing.assert_array_equal(written.occupied, GridMap.from_houseexpo_json(src / "big.json", 0.2).occupied)
    entry, = json.loads((out / "manifest.json").read_text())["maps"]
    assert (entry["house"], entry["meters_per_cell"], entry["size"]) == ("big", 0.2, [32, 42])
    assert "1 excluded" in capsys.readouterr().out
    assert maps_main(argv[:-2] + ["--max-side", "100"]) == 0  # a second run adds to the manifest
    assert sorted(e["file"] for e in json.loads((out / "manifest.json").read_text())["maps"]) == \
        ["big_100mm.png", "big_200mm.png", "evaluated_100mm.png", "evaluated_200mm.png"]


def test_houseexpo_folds_split_the_houses_by_their_ids_alone(tmp_path, capsys) -> None:
    """``--fold K/N`` keeps the houses with crc32(id) % N == K and ``--skip-fold`` all the others:
    the two are disjoint and cover every house, whichever houses are present."""
    import zlib

    from envs.maps import house_fold

    src = tmp_path / "json"
    src.mkdir()
    names = [f"house{i}" for i in range(12)]
    for name in names:
        _house(src, name, 5.0, 5.0)
    kept = {}
    for extra in ([], ["--skip-fold"]):
        out = tmp_path / f"out{len(extra)}"
        assert maps_main(["houseexpo", str(src), "--out", str(out), "--fold", "1/3", "--min-side", "10", *extra]) == 0
        kept[bool(extra)] = {p.name.split("_")[0] for p in out.glob("*.png")}
    assert kept[False] == {n for n in names if zlib.crc32(n.encode()) % 3 == 1} == {n for n in names if house_fold(n, 3) == 1}
    assert kept[False] and kept[True] and not kept[False] & kept[True] and kept[False] | kept[True] == set(names)
    capsys.readouterr()
    assert maps_main(["houseexpo", str(src), "--out", str(tmp_path / "x"), "--skip-fold"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == "error: --skip-fold needs --fold K/N (which fold to leave out)"
    assert maps_main(["houseexpo", str(src), "--out", str(tmp_path / "x"), "--meters-per-cell", "0.1,fine"]) == 1
    assert capsys.readouterr().err.strip() == \
        "error: --meters-per-cell: positive numbers separated by commas, got '0.1,fine'"


def test_polygon_area_by_hand() -> None:
    from envs.rasterise import polygon_area

    assert polygon_area(np.array([[0, 0], [8, 0], [8, 6], [0, 6]])) == 48.0
    assert polygon_area(np.array([[0, 0], [0, 6], [8, 6], [8, 0]])) == 48.0  # either orientation
    # an L: a 4 x 4 square without its 2 x 2 top-right quarter
    assert polygon_area(np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]])) == 12.0
