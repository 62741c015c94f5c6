"""Oracle (known-map reference tours): geometry by hand, tour bookkeeping, 2-opt, vs nearest frontier."""

from __future__ import annotations

import functools
import itertools
import json
import math

import numpy as np
import pytest
from kit import TEST_MAPS, corridor, room
from kit import two_rooms as _two_rooms

from envs import BeamSensor, ExplorationWorld, GridMap
from envs.planning import distance_field
from lags_rl.methods.base import EpisodeSettings, make_method
from lags_rl.methods.nf import nearest_frontier
from lags_rl.methods.oracle import MAX_CELLS, PLAIN_MAX_CELLS, Oracle, OracleBudgetError, Tour
from lags_rl.methods.oracle_problem import build_problem, greedy_cover
from lags_rl.methods.oracle_tours import (
    cheapest_update,
    nearest_neighbour_order,
    open_path_length,
    or_opt,
    tour_cells,
    two_opt,
)

# corridor(): 5 x 60, walls around a free 3 x 58 corridor (rows 1..3, columns 1..58).
# two_rooms(): two 23 x 24 rooms side by side, joined by a 3-cell door (rows 11..13) in the wall at column 25.
two_rooms = functools.partial(_two_rooms, 23, 24, door=3)


def scanned(grid_map: GridMap, start, sensor: BeamSensor, viewpoints) -> ExplorationWorld:
    """A world after scans at the start and at the viewpoints only (no driving)."""
    world = ExplorationWorld(grid_map, start=start, sensor=sensor)
    if len(viewpoints):
        world.sense(np.asarray(viewpoints).reshape(-1, 2))
    return world


def true_length(grid_map: GridMap, start, viewpoints) -> float:
    """Sum of true-map shortest-path lengths start -> v1 -> ... -> vK, one distance field per leg."""
    points = [tuple(start)] + [tuple(int(x) for x in v) for v in viewpoints]
    free = np.asarray(grid_map.free)
    return float(sum(distance_field(free, a).distances[b] for a, b in itertools.pairwise(points)))


def check_trace(tour: Tour) -> None:
    lengths = [t[0] for t in tour.trace]
    rates = [t[1] for t in tour.trace]
    assert len(tour.trace) == len(tour.viewpoints) + 1
    assert lengths[0] == 0.0
    assert all(b >= a for a, b in itertools.pairwise(lengths))
    assert all(b >= a for a, b in itertools.pairwise(rates))
    assert lengths[-1] == pytest.approx(tour.length)
    assert rates[-1] == pytest.approx(tour.coverage)


# ---------------------------------------------------------------------- geometry by hand
def test_corridor_tour_goes_along_the_corridor():
    grid_map, start, sensor = corridor(), (2, 1), BeamSensor(5)
    tour = Oracle().tour(grid_map, start, sensor, 1.0)
    assert tour.coverage == 1.0
    cols = tour.viewpoints[:, 1]
    assert (np.diff(cols) > 0).all(), "viewpoints in order along the corridor"
    # Lower bound: cell (3, 58) is within radius 5 of a cell centre only from column >= 53 (row 3;
    # rows 1 and 2 need column >= 54), and each step moves at most one column: length >= 53 - 1.
    # Upper bound: drive row 2 to column 54 (53 straight steps; (2, 54) sees (1..3, 50..58)),
    # plus a few diagonal detours of sqrt(2) - 1 each to viewpoints off row 2: <= 56.
    # So: the corridor's 58 cells, minus the start cell and about a sensor radius at the far end.
    assert 52.0 <= tour.length <= 56.0
    check_trace(tour)
    assert all(b[0] > a[0] for a, b in zip(tour.trace, tour.trace[1:]))
    assert tour.trace[0][1] == pytest.approx(scanned(grid_map, start, sensor, []).explored_rate)
    world = scanned(grid_map, start, sensor, tour.viewpoints)
    assert world.explored_rate == 1.0


def test_corridor_with_no_subgrid_candidates_still_reaches_full_coverage():
    # stride 50: every subgrid cell is a wall, so every candidate is an "unseen cell" extra
    grid_map, start, sensor = corridor(), (2, 1), BeamSensor(5)
    problem = build_problem(grid_map, start, sensor, stride=50)
    assert not ((problem.candidates % 50) == 0).all(axis=1).any()
    tour = Oracle(stride=50).tour(grid_map, start, sensor, 1.0)
    assert tour.coverage == 1.0
    assert 52.0 <= tour.length <= 56.0
    assert scanned(grid_map, start, sensor, tour.viewpoints).explored_rate == 1.0


def test_two_rooms_coverages_and_monotone_lengths():
    grid_map, start, sensor = two_rooms(), (12, 5), BeamSensor(8)
    tours = Oracle().tours(grid_map, start, sensor, (0.95, 1.0))
    full, part = tours[1.0], tours[0.95]
    assert full.coverage == 1.0
    assert part.coverage >= 0.95
    assert part.length <= full.length
    assert (full.viewpoints[:, 1] > 25).any(), "the full tour goes through the door"
    for tour in (full, part):
        check_trace(tour)
        world = scanned(grid_map, start, sensor, tour.viewpoints)
        assert world.explored_rate == pytest.approx(tour.coverage)
        assert tour.revealed == world.initial_entropy - world.entropy
        assert tour.length == pytest.approx(true_length(grid_map, start, tour.viewpoints))
    # the single-coverage call gives a tour of the same coverage
    single = Oracle().tour(grid_map, start, sensor, 0.95)
    assert single.coverage >= 0.95


# ---------------------------------------------------------------------- bookkeeping
@pytest.mark.parametrize("path", TEST_MAPS[:1] + TEST_MAPS[-1:], ids=lambda p: p.stem)
def test_length_is_the_sum_of_true_shortest_paths(path):
    grid_map = GridMap.from_png(path)
    start = grid_map.random_start(np.random.default_rng(0))
    sensor = BeamSensor()
    tours = Oracle().tours(grid_map, start, sensor, (0.95, 1.0))
    for tour in tours.values():
        assert len(tour.viewpoints) > 0
        assert tour.length == pytest.approx(true_length(grid_map, start, tour.viewpoints), abs=1e-9)
        assert tour.length <= tour.nn_length + 1e-9 or math.isnan(tour.nn_length)
        check_trace(tour)
        world = scanned(grid_map, start, sensor, tour.viewpoints)
        assert world.explored_rate == pytest.approx(tour.coverage)
        assert len({tuple(v) for v in tour.viewpoints.tolist()}) == len(tour.viewpoints)
    assert tours[1.0].coverage == 1.0 and tours[0.95].coverage >= 0.95


def test_plain_greedy_cover_reaches_the_target():
    grid_map, start, sensor = two_rooms(), (12, 5), BeamSensor(8)
    problem = build_problem(grid_map, start, sensor)
    for coverage in (0.5, 0.95, 1.0):
        chosen = greedy_cover(problem, coverage)
        covered = problem.start_cover.copy()
        for k in chosen:
            covered[problem.cells_of(k)] = True
        assert covered.sum() >= math.ceil(coverage * problem.n_free - 1e-9)
        assert len(set(chosen)) == len(chosen)


def test_start_that_sees_everything_gives_an_empty_tour():
    grid_map = room(5, 5, name="box")
    result = Oracle().run(grid_map, (3, 3), EpisodeSettings(sensor_radius=10), np.random.default_rng(0))
    assert result.path_length == 0.0 and result.steps == 0 and result.targets == []
    assert result.explored_rate == 1.0 and result.efficiency == 0.0
    assert result.path_length_to_95 == 0.0
    assert result.trace == [(0.0, 1.0)]


# ---------------------------------------------------------------------- 2-opt and friends
def metric(points: np.ndarray) -> np.ndarray:
    return np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=-1))


def test_two_opt_never_lengthens_the_nearest_neighbour_tour():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 25))
        dist = metric(rng.random((n + 1, 2)) * 50)
        nn = nearest_neighbour_order(dist)
        assert sorted(nn.tolist()) == list(range(1, n + 1))
        improved = two_opt(nn, dist)
        assert sorted(improved.tolist()) == list(range(1, n + 1))
        assert open_path_length(improved, dist) <= open_path_length(nn, dist) + 1e-9
        shuffled = rng.permutation(np.arange(1, n + 1))
        for helper in (two_opt, or_opt):
            out = helper(shuffled, dist)
            assert sorted(out.tolist()) == list(range(1, n + 1))
            assert open_path_length(out, dist) <= open_path_length(shuffled, dist) + 1e-9


def test_two_opt_uncrosses_points_on_a_line():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    dist = np.abs(x[:, None] - x[None, :])
    out = two_opt(np.array([3, 2, 1, 4]), dist)  # 0 -> 3 -> 2 -> 1 -> 4: length 3 + 1 + 1 + 3
    assert out.tolist() == [1, 2, 3, 4]
    assert open_path_length(out, dist) == 4.0
    assert nearest_neighbour_order(dist).tolist() == [1, 2, 3, 4]


def test_or_opt_moves_a_misplaced_point():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    dist = np.abs(x[:, None] - x[None, :])
    out = or_opt(np.array([1, 2, 4, 5, 3]), dist)
    assert open_path_length(out, dist) == 5.0


def test_real_tours_are_no_longer_than_their_nearest_neighbour_order():
    grid_map, start, sensor = two_rooms(), (12, 5), BeamSensor(8)
    tour = Oracle(lambdas=(), local_search=False).tour(grid_map, start, sensor, 1.0)  # plain pipeline
    assert tour.coverage == 1.0
    assert tour.length <= tour.nn_length + 1e-9
    best = Oracle().tour(grid_map, start, sensor, 1.0)
    assert best.length <= tour.length + 1e-9  # the plain pipeline is among the tours compared


# ---------------------------------------------------------------------- the method
def nf_full_path(grid_map: GridMap, start) -> float:
    world = ExplorationWorld(grid_map, start=start, sensor=BeamSensor())
    while (target := nearest_frontier(world)) is not None:
        world.move_to(target)
    return world.path_length


# the oracle's tours on the test maps (path, path to 95 %) from random_start(default_rng(seed)), as
# published: the faster insertion greedy, distance rows and bounded searches for the driven legs changed none of them
PUBLISHED = {
    ("gen_60x80_s1_0", 0): (205.46803743153546, 176.32590180780454),
    ("gen_60x80_s1_0", 1): (188.12489168102786, 162.81118318204312),
    ("gen_77x93_s2_0", 0): (215.98275605729688, 194.15432893255067),
    ("gen_77x93_s2_0", 1): (229.22539674441623, 196.40916292848974),
    ("gen_95x95_s3_0", 0): (438.6934341759517, 369.7645019878171),
    ("gen_95x95_s3_0", 1): (458.59292911256335, 376.1076477383248),
}


@pytest.mark.parametrize("path", TEST_MAPS, ids=lambda p: p.stem)
def test_oracle_is_shorter_than_nearest_frontier(path):
    assert len(TEST_MAPS) == 3
    grid_map = GridMap.from_png(path)
    oracle = Oracle()
    for seed in (0, 1):
        start = grid_map.random_start(np.random.default_rng(seed))
        result = oracle.run(grid_map, start, EpisodeSettings(), np.random.default_rng(seed))
        assert result.explored_rate == 1.0
        assert result.path_length < nf_full_path(grid_map, start)
        expected = PUBLISHED[(path.stem, seed)]
        assert (result.path_length, result.path_length_to_95) == pytest.approx(expected, rel=1e-12)


def test_run_result_fields():
    grid_map = GridMap.from_png(TEST_MAPS[0])
    start = grid_map.random_start(np.random.default_rng(3))
    settings = EpisodeSettings()
    oracle = make_method("oracle")
    assert isinstance(oracle, Oracle)
    result = oracle.run(grid_map, start, settings, np.random.default_rng(0))
    full, part = oracle.last_tours[1.0], oracle.last_tours[0.95]
    assert result.path_length == full.length and result.explored_rate == 1.0
    assert result.path_length_to_95 == part.length <= result.path_length
    assert result.steps == len(result.targets) == len(full.viewpoints)
    assert result.targets == [tuple(v) for v in full.viewpoints.tolist()]
    assert result.trace == full.trace
    assert result.stop_reason == "terminal" and result.decision_ms > 0
    world = scanned(grid_map, start, settings.sensor(), result.targets)
    assert result.entropy_reduction == world.initial_entropy - world.entropy
    assert result.efficiency == pytest.approx(result.entropy_reduction / result.path_length)
    assert set(result.metrics()) >= {"path_length", "explored_rate", "path_length_to_95"}


def test_rho_not_among_the_coverages_gets_its_own_tour():
    grid_map, start = two_rooms(), (12, 5)
    settings = EpisodeSettings(sensor_radius=8, rho=0.8)
    oracle = Oracle()
    result = oracle.run(grid_map, start, settings, None)
    assert 0.8 in oracle.last_tours and oracle.last_tours[0.8].coverage >= 0.8
    assert result.path_length_to_95 == oracle.last_tours[0.8].length
    assert oracle.last_tours[0.8].length <= oracle.last_tours[0.95].length <= result.path_length


def test_deterministic():
    grid_map = GridMap.from_png(TEST_MAPS[1])
    start = grid_map.random_start(np.random.default_rng(0))
    a = Oracle().run(grid_map, start, EpisodeSettings(), np.random.default_rng(1))
    b = Oracle().run(grid_map, start, EpisodeSettings(), np.random.default_rng(2))
    assert {k: v for k, v in a.metrics().items() if k != "decision_ms"} == {
        k: v for k, v in b.metrics().items() if k != "decision_ms"
    }
    assert a.targets == b.targets and a.trace == b.trace


def test_plain_oracle_is_the_plain_pipeline():
    grid_map, start, sensor = two_rooms(), (12, 5), BeamSensor(8)
    plain = make_method("oracle-plain")
    expected = Oracle(lambdas=(), local_search=False, refine_rounds=0).tour(grid_map, start, sensor, 1.0)
    tour = plain.tour(grid_map, start, sensor, 1.0)
    assert tour.length == expected.length and np.array_equal(tour.viewpoints, expected.viewpoints)
    assert Oracle().tour(grid_map, start, sensor, 1.0).length <= tour.length + 1e-9


# ---------------------------------------------------------------------- cost and budget (max_cells)
def test_cheapest_update_is_the_argmin_of_the_new_rows():
    """The insertion greedy's O(N) update equals np.argmin over all rows, first row on ties."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        n, k = int(rng.integers(1, 40)), int(rng.integers(1, 8))
        rows = [rng.integers(0, 4, n).astype(float) for _ in range(k)]  # few values: many ties
        position = np.argmin(np.stack(rows), axis=0)
        cost = np.stack(rows).min(axis=0)
        at = int(rng.integers(k))
        rows[at : at + 1] = [rng.integers(0, 4, n).astype(float), rng.integers(0, 4, n).astype(float)]
        new_position, new_cost = cheapest_update(rows, position, cost, at)
        assert np.array_equal(new_position, np.argmin(np.stack(rows), axis=0))
        assert np.array_equal(new_cost, np.stack(rows).min(axis=0))


def test_tour_cells_are_the_shortest_paths_of_each_leg():
    # a wall from the top to row 27 between columns 10 and 12: (1, 10) -> (1, 12) is 2 cells apart
    # and about 56 steps long, so the bounded search of a leg must widen several times
    occ = np.zeros((30, 24), dtype=bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[:28, 11] = True
    grid_map = GridMap.from_array(occ, name="fold")
    start, viewpoints = (1, 10), np.array([[1, 12], [20, 20], [28, 1], [1, 1]])
    cells = tour_cells(grid_map, start, viewpoints)
    free = np.asarray(grid_map.free)
    legs = [np.array([start])] + [distance_field(free, tuple(a)).path_to(tuple(b))[1:]
                                  for a, b in itertools.pairwise([start, *map(tuple, viewpoints.tolist())])]
    assert np.array_equal(cells, np.concatenate(legs))
    assert cells[cells[:, 0] == 28].size, "the first leg goes round the wall"


def test_oracle_refuses_a_component_above_its_budget_in_one_line():
    assert Oracle().max_cells == MAX_CELLS == 50_000
    assert make_method("oracle-plain").max_cells == PLAIN_MAX_CELLS == 160_000
    grid_map, settings = room(30, 30, name="hall"), EpisodeSettings(sensor_radius=8)  # 900 free cells
    with pytest.raises(OracleBudgetError) as info:
        Oracle(max_cells=899).run(grid_map, (1, 1), settings, None)
    message = str(info.value)
    assert message == ("hall: the start's free component has 900 cells, above the oracle budget of max_cells=899 "
                       "(its time grows with the square of the cells); raise it with "
                       "--methods oracle:max_cells=900 (0 = no limit)")
    assert "oracle-plain:max_cells=900" in _budget_message(make_method("oracle-plain", max_cells=10), grid_map)
    assert "mr-oracle:max_cells=900" in _budget_message(make_method("mr-oracle", max_cells=10), grid_map)
    for ok in (900, 0):  # at the budget, or no limit
        assert Oracle(max_cells=ok).run(grid_map, (1, 1), settings, None).explored_rate == 1.0
    with pytest.raises(ValueError, match="max_cells must be >= 0"):
        Oracle(max_cells=-1).run(grid_map, (1, 1), settings, None)


def _budget_message(method, grid_map) -> str:
    with pytest.raises(OracleBudgetError) as info:
        method.run(grid_map, (1, 1), EpisodeSettings(sensor_radius=8), np.random.default_rng(0))
    return str(info.value)


def test_evaluate_reports_an_oracle_over_budget_in_one_line_and_runs_the_rest(tmp_path, capsys):
    from lags_rl.evaluate import main

    room(30, 30, name="hall").to_png(tmp_path / "hall.png")
    code = main(["--methods", "nf,oracle:max_cells=100", "--maps", str(tmp_path / "hall.png"), "--episodes", "1",
                 "--seed", "0", "--out", str(tmp_path / "out"), "--no-figures", "--sensor-radius", "8", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 1
    line = next(x for x in err.splitlines() if "OracleBudgetError" in x)
    assert "oracle:max_cells=100 on hall (episode 0)" in line and "above the oracle budget of max_cells=100" in line
    rows = [json.loads(x) for x in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    assert [r["method"] for r in rows] == ["nf"]
