"""The shared test kit: hand-made maps and the repo's map folders, as plain functions and constants.

tests/ is not a package; conftest.py puts this folder on ``sys.path``, so a test file does
``from kit import corridor, two_rooms, TEST_MAPS``. Plain functions rather than fixtures because
several tests build maps at collection time (in ``pytest.mark.parametrize``) and with
per-file sizes. Every builder returns a fresh :class:`envs.GridMap` (maps cache truth scans, so
tests do not share map objects); a file that uses one size throughout binds it once, e.g.
``corridor_map = functools.partial(corridor, length=28)``.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from envs import GridMap

REPO = Path(__file__).resolve().parents[1]
MAPS = REPO / "maps"
TEST_MAPS_DIR = MAPS / "test"  # the three generated test maps: 60x80, 77x93, 95x95
TEST_MAPS = sorted(TEST_MAPS_DIR.glob("*.png"))
TRAIN_MAPS_DIR = MAPS / "train"
TRAIN_MAP = TRAIN_MAPS_DIR / "gen_60x80_s0_0.png"  # one 60x80 training map
HOUSEEXPO = REPO.parent / "shared" / "maps" / "houseexpo"  # optional, beside the repo


def run_together(*commands: list[str], timeout: float = 300) -> list[subprocess.CompletedProcess]:
    """Each command in its own process, all started at once (a CLI run spends most of its time
    importing torch: the two cores take two); their results, output as text, in the commands' order."""
    procs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for args in commands]
    outputs = [proc.communicate(timeout=timeout) for proc in procs]
    return [subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
            for proc, (out, err) in zip(procs, outputs)]


def room(rows: int, cols: int, name: str = "room") -> GridMap:
    """A free ``rows x cols`` room inside a one-cell wall: a ``(rows + 2) x (cols + 2)`` map.

    The free cells are rows ``1..rows`` and columns ``1..cols``.
    """
    if rows < 1 or cols < 1:
        raise ValueError(f"room needs at least one free cell, got {rows} x {cols}")
    occ = np.ones((rows + 2, cols + 2), dtype=bool)
    occ[1:-1, 1:-1] = False
    return GridMap.from_array(occ, name=name)


def corridor(length: int = 58, width: int = 3, name: str = "corridor") -> GridMap:
    """A straight corridor ``width`` rows high and ``length`` columns long inside a one-cell wall.

    The default is the 5 x 60 map (free rows 1..3, columns 1..58) of the oracle and method tests.
    """
    return room(width, length, name=name)


def two_rooms(
    rows: int,
    cols: int,
    *,
    wall: int = 1,
    door: int = 3,
    closet: int = 0,
    name: str = "two_rooms",
) -> GridMap:
    """Two free ``rows x cols`` rooms side by side in a one-cell outer wall, joined by a door.

    The rooms are split by a wall ``wall`` columns thick (left room: columns ``1..cols``, wall
    from column ``cols + 1``); the door is a ``door``-row opening through the whole wall, centred
    (its first row is ``1 + (rows - door) // 2``). ``closet > 0`` adds an isolated
    ``closet x closet`` room right of the second room behind one wall cell, its top row at 2: a
    second connected component that is never reachable.
    Map size: ``(rows + 2) x (2 * cols + wall + 2)``, plus ``closet + 1`` columns with a closet.
    """
    if not 1 <= door <= rows:
        raise ValueError(f"door must be 1..{rows} rows high, got {door}")
    if closet and closet + 2 > rows + 1:
        raise ValueError(f"a {closet}-cell closet does not fit beside {rows}-row rooms")
    width = 2 * cols + wall + 2 + (closet + 1 if closet else 0)
    occ = np.ones((rows + 2, width), dtype=bool)
    right = cols + 1 + wall  # first column of the right room
    occ[1 : rows + 1, 1 : cols + 1] = False
    occ[1 : rows + 1, right : right + cols] = False
    top = 1 + (rows - door) // 2
    occ[top : top + door, cols + 1 : right] = False
    if closet:
        left = right + cols + 1
        occ[2 : 2 + closet, left : left + closet] = False
    return GridMap.from_array(occ, name=name)


def write_training_maps(folder: Path, names: tuple[str, ...] = ("a", "b")) -> Path:
    """The training tests' maps: ``folder/maps/<name>.png`` for each name, all one 20 x 30 map of
    two rooms (13 and 14 columns wide, rows 1..18) joined by a 4-row door at column 14; returns
    ``folder/maps``."""
    occ = np.ones((20, 30), dtype=bool)
    occ[1:19, 1:14] = False
    occ[1:19, 15:29] = False
    occ[8:12, 14] = False
    for name in names:
        GridMap.from_array(occ, name=name).to_png(Path(folder) / "maps" / f"{name}.png")
    return Path(folder) / "maps"


def random_walls(rng: np.random.Generator, shape: tuple[int, int], density: float) -> np.ndarray:
    """A random wall grid with one guaranteed free cell in the middle."""
    walls = rng.random(shape) < density
    walls[shape[0] // 2, shape[1] // 2] = False
    return walls


def first_batch(config):
    """The first batch a collector of ``config`` delivers, with a fresh learner's policy (the
    config's seed: the same weights and batch every call)."""
    from lags_rl.collect import make_collector
    from lags_rl.learner import acting_policy, build_learner

    learner = build_learner(config)
    collector = make_collector(config, acting_policy(learner.agent, config), 0, None, 0, on_loss=lambda: None)
    batch = next(iter(collector))
    collector.shutdown()
    return batch
