"""The beam sensor against brute-force per-beam ray marching (tests/reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import brute_force_gain, brute_force_scan, march_beam

from envs.sensor import OCCUPIED, BeamSensor, beam_cells, pad_grid

SENSORS = [(20, 720), (5, 90), (7.5, 100), (3, 16), (6, 8)]


def scan_cells(sensor: BeamSensor, walls: np.ndarray, origin: tuple[int, int]) -> set[tuple[int, int]]:
    """Cells the production sensor reveals on a wall grid, as a set of interior cells."""
    p = sensor.pad
    grid = pad_grid(walls.astype(np.int8), p, OCCUPIED)
    width = grid.shape[1]
    flat = (origin[0] + p) * width + origin[1] + p
    visible = sensor.visibility(grid.reshape(-1), width, [flat])[0]
    rows, cols = np.divmod(flat + sensor.reveal_offsets(width)[visible], width)
    h, w = walls.shape
    return {(r - p, c - p) for r, c in zip(rows.tolist(), cols.tolist()) if p <= r < p + h and p <= c < p + w}


@pytest.mark.parametrize("radius,beams", SENSORS)
def test_beam_cells_match_grid_walk(radius, beams):
    for k in range(beams):
        angle = (k + 0.5) * 2 * math.pi / beams
        assert beam_cells(angle, radius) == march_beam((0, 0), angle, radius), k


@pytest.mark.parametrize("radius,beams", SENSORS)
def test_scan_matches_brute_force_on_random_maps(radius, beams):
    rng = np.random.default_rng(int(radius * 100 + beams))
    sensor = BeamSensor(radius, beams)
    for _ in range(6):
        h, w = (int(x) for x in rng.integers(4, 45, size=2))
        walls = rng.random((h, w)) < rng.uniform(0.0, 0.45)
        origin = (int(rng.integers(h)), int(rng.integers(w)))
        walls[origin] = False
        assert scan_cells(sensor, walls, origin) == brute_force_scan(walls, origin, radius, beams)


def test_scan_in_open_space_is_the_disc():
    sensor = BeamSensor(20, 720)
    walls = np.zeros((60, 60), dtype=bool)
    seen = scan_cells(sensor, walls, (30, 30))
    disc = {(r, c) for r in range(60) for c in range(60) if (r - 30) ** 2 + (c - 30) ** 2 <= 400}
    assert seen == disc
    assert sensor.max_gain == len(disc) == 1257


def test_wall_is_revealed_and_hides_what_is_behind():
    walls = np.zeros((9, 21), dtype=bool)
    walls[:, 12] = True  # a wall across the room
    seen = scan_cells(BeamSensor(8, 360), walls, (4, 6))
    assert (4, 12) in seen  # the wall cell itself
    assert not any(c > 12 for _, c in seen)  # nothing behind it
    assert (4, 11) in seen


def test_outside_the_map_is_wall():
    walls = np.zeros((1, 5), dtype=bool)  # a one-cell-wide corridor
    assert scan_cells(BeamSensor(10, 720), walls, (0, 0)) == {(0, c) for c in range(5)}


def test_gain_hand_counted_on_tiny_maps():
    sensor = BeamSensor(2, 64)
    # 1 x 5 corridor: unknown everywhere but the robot's cell; radius 2 reaches two cells right
    belief = np.full((1, 5), -1, dtype=np.int8)
    belief[0, 0] = 0
    assert gain_at(sensor, belief, [(0, 0)]) == [2]
    # a known wall at column 1 stops every beam: nothing unknown beyond it
    belief[0, 1] = 1
    assert gain_at(sensor, belief, [(0, 0)]) == [0]
    # 3 x 3 all unknown, radius 2 from the centre reveals all 8 neighbours
    belief = np.full((3, 3), -1, dtype=np.int8)
    assert gain_at(sensor, belief, [(1, 1)]) == [9]
    belief[1, 1] = 0
    # from the corner, radius 2 covers (0,0) (0,1) (0,2) (1,0) (1,1) (2,0); (1,1) is known free
    assert gain_at(sensor, belief, [(1, 1), (0, 0)]) == [8, 5]


def gain_at(sensor: BeamSensor, belief: np.ndarray, points) -> list[int]:
    p = sensor.pad
    grid = pad_grid(belief, p, OCCUPIED)
    width = grid.shape[1]
    flat = [(r + p) * width + c + p for r, c in points]
    return sensor.gain(grid.reshape(-1), width, np.array(flat)).tolist()


@pytest.mark.parametrize("radius,beams", [(20, 720), (6, 90), (4.5, 40)])
def test_gain_matches_brute_force_over_random_beliefs(radius, beams):
    rng = np.random.default_rng(beams)
    sensor = BeamSensor(radius, beams, chunk=7)  # small chunks exercise the batching
    h, w = 30, 41
    belief = rng.choice(np.array([-1, 0, 1], dtype=np.int8), size=(h, w), p=[0.55, 0.3, 0.15])
    points = np.stack([rng.integers(h, size=40), rng.integers(w, size=40)], axis=1)
    got = gain_at(sensor, belief, points.tolist())
    expected = [brute_force_gain(belief, (int(r), int(c)), radius, beams) for r, c in points]
    assert got == expected


def test_batch_gain_equals_one_by_one():
    rng = np.random.default_rng(5)
    sensor = BeamSensor(20, 720)
    belief = rng.choice(np.array([-1, 0, 1], dtype=np.int8), size=(50, 70), p=[0.6, 0.3, 0.1])
    points = [(int(r), int(c)) for r, c in zip(rng.integers(50, size=130), rng.integers(70, size=130))]
    batch = gain_at(sensor, belief, points)
    assert batch == [gain_at(sensor, belief, [p])[0] for p in points]


def test_sensor_rejects_bad_parameters():
    with pytest.raises(ValueError, match="radius"):
        BeamSensor(0, 720)
    with pytest.raises(ValueError, match="beams"):
        BeamSensor(20, 0)
