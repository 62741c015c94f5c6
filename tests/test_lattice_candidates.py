"""The lattice candidate source against independent references: ``world.mi_gain`` for every MI
value it reports or keeps, the dense source, and a brute-force reading of its documented rule."""

from __future__ import annotations

import numpy as np
import pytest

from envs import BeamSensor, ExplorationWorld, GridMap, TaskConfig
from envs.candidates import DenseSource, LatticeSource, MIMemo, mi_memo, sample_candidates
from envs.candidates.domain import near_robot, safe_cells, spaced_global_and_local
from envs.candidates.lattice import block_representatives


def nearest_frontier_step(world: ExplorationWorld) -> None:
    cells = world.frontiers()
    d = world.distances()[cells[:, 0], cells[:, 1]]
    d[d == 0] = np.inf
    world.move_to(tuple(cells[int(np.argmin(d))]))


@pytest.fixture
def mid_world(test_maps_dir) -> ExplorationWorld:
    """The 77x93 test map after nearest-frontier moves up to ~35 % explored (a fresh world per
    test, so no memo is shared between tests)."""
    world = ExplorationWorld(GridMap.from_png(test_maps_dir / "gen_77x93_s2_0.png"), seed=3, sensor=BeamSensor())
    while world.explored_rate < 0.35:
        nearest_frontier_step(world)
    return world


def reference_selection(world, cells, evaluated_idx, source):
    """The dense rule (spaced global, then local) over the given cells, MI from world.mi_gain."""
    pool = np.unique(evaluated_idx)
    mi = world.mi_gain(cells[pool]).astype(np.float64)
    near_all = near_robot(world, cells, source.local_window)
    near = np.flatnonzero(np.isin(pool, near_all))
    g, loc = spaced_global_and_local(cells[pool], mi, near, source.n_global, source.n_local, source.min_spacing)
    return pool[g], pool[loc]


def window_around(cells, chosen, radius):
    """Indices into ``cells`` of every cell within Chebyshev ``radius`` of a chosen one."""
    d = np.abs(cells[:, None, :] - cells[chosen][None, :, :]).max(axis=2)
    return np.flatnonzero((d <= radius).any(axis=1))


def test_memo_values_equal_mi_gain_through_an_episode(mid_world):
    """Every value the memo holds, kept across belief changes or set by the zero rule, is the
    exact MI of that cell for the current belief."""
    world, source = mid_world, LatticeSource()
    h, w = world.map.shape
    every_cell = np.argwhere(np.ones((h, w), dtype=bool))
    kept_some = False
    for _ in range(6):
        cands = source(world)
        np.testing.assert_array_equal(cands.mi, world.mi_gain(cands.points))
        memo = mi_memo(world)
        known = memo.values.reshape(-1) >= 0
        np.testing.assert_array_equal(memo.values.reshape(-1)[known], world.mi_gain(every_cell[known]))
        before = memo.values.copy()
        nearest_frontier_step(world)
        memo.update(world)
        kept_some |= bool(((before > 0) & (memo.values == before)).any())  # a positive value survived a move
    assert kept_some  # the incremental path was exercised, not only recomputation


def test_zero_rule_marks_cells_with_nothing_unknown_in_range(mid_world):
    while mid_world.explored_rate < 0.8:
        nearest_frontier_step(mid_world)
    memo = MIMemo(mid_world)
    memo.update(mid_world)
    zeros = np.argwhere(memo.values == 0)
    assert len(zeros) > 100  # the explored part far from any unknown cell
    assert not mid_world.mi_gain(zeros).any()
    unknown = np.argwhere(mid_world.belief.array == -1)
    far = np.sqrt(((zeros[:, None, :] - unknown[None, :, :]) ** 2).sum(-1)).min(axis=1)
    assert (far > mid_world.sensor.radius).all()  # and only there


def test_a_belief_change_that_is_no_reveal_clears_the_memo(mid_world):
    LatticeSource()(mid_world)
    memo = mi_memo(mid_world)
    assert (memo.values >= 0).any()
    r, c = np.argwhere(mid_world.belief.array == 0)[0]
    mid_world.belief.padded[r + mid_world.belief.pad, c + mid_world.belief.pad] = -1  # known back to unknown
    mid_world.belief.version += 1
    memo.update(mid_world)
    assert not (memo.values > 0).any()


def test_stride_one_without_refinement_is_the_dense_source(mid_world):
    dense = DenseSource()(mid_world)
    lattice = LatticeSource(stride=1, refine_rounds=0)(mid_world)
    np.testing.assert_array_equal(lattice.points, dense.points)
    np.testing.assert_array_equal(lattice.is_local, dense.is_local)
    np.testing.assert_array_equal(lattice.mi, dense.mi)


def test_block_representatives_brute_force():
    rng = np.random.default_rng(0)
    cells = np.unique(rng.integers(0, 23, size=(150, 2)), axis=0)
    rng.shuffle(cells)
    for stride in (2, 3, 4):
        expected = []
        for block in {tuple(b) for b in (cells // stride).tolist()}:
            members = [i for i in range(len(cells)) if tuple(cells[i] // stride) == block]
            centre = np.array(block) * stride + (stride - 1) / 2
            off = [((cells[i] - centre) ** 2).sum() for i in members]
            expected.append(members[int(np.argmin(off))])  # argmin: the first of equals
        np.testing.assert_array_equal(block_representatives(cells, stride), np.sort(expected))
    np.testing.assert_array_equal(block_representatives(cells, 1), np.arange(len(cells)))


def test_without_refinement_the_rule_runs_on_the_block_representatives(mid_world):
    source = LatticeSource(refine_rounds=0)
    cells = safe_cells(mid_world, source.min_clearance)
    g, loc = reference_selection(mid_world, cells, block_representatives(cells, source.stride), source)
    expected = cells[np.concatenate([g, loc])]
    expected_mi = mid_world.mi_gain(expected)
    cands = source(mid_world)
    np.testing.assert_array_equal(cands.points, expected[expected_mi > 0])
    np.testing.assert_array_equal(cands.is_local, np.r_[np.zeros(len(g), bool), np.ones(len(loc), bool)][expected_mi > 0])


def test_one_refinement_round_adds_the_neighbourhoods_of_the_chosen_cells(mid_world):
    source = LatticeSource(refine_rounds=1, refine_radius=1)
    cells = safe_cells(mid_world, source.min_clearance)
    reps = block_representatives(cells, source.stride)
    g0, l0 = reference_selection(mid_world, cells, reps, source)
    pool = np.concatenate([reps, window_around(cells, np.concatenate([g0, l0]), 1)])
    g, loc = reference_selection(mid_world, cells, pool, source)
    expected = cells[np.concatenate([g, loc])]
    keep = mid_world.mi_gain(expected) > 0
    cands = source(mid_world)
    np.testing.assert_array_equal(cands.points, expected[keep])
    # and the refinement found better global candidates than the lattice alone
    assert cands.mi[~cands.is_local].sum() >= mid_world.mi_gain(cells[g0]).sum()


def test_candidates_follow_the_selection_rules(mid_world):
    source = LatticeSource()
    cands = source(mid_world)
    g, loc = cands.points[~cands.is_local], cands.points[cands.is_local]
    assert len(g) == 20 and 0 < len(loc) <= 5
    assert not cands.is_local[: len(g)].any() and cands.is_local[len(g):].all()  # global first
    safe = {tuple(c) for c in safe_cells(mid_world, source.min_clearance).tolist()}
    assert all(tuple(p) in safe for p in cands.points.tolist())
    for group in (g, loc):
        d = np.sqrt(((group[:, None] - group[None]) ** 2).sum(-1))
        assert (d[np.triu_indices(len(group), 1)] >= source.min_spacing).all()
    assert (np.sqrt(((loc[:, None] - g[None]) ** 2).sum(-1)) >= 1).all()  # distinct from the global ones
    r, c = mid_world.position
    assert (((loc - (r, c)) ** 2).sum(axis=1) <= mid_world.sensor.radius**2).all()
    assert (cands.mi > 0).all()


def test_same_state_same_candidates_whatever_the_memo_or_seed(mid_world, test_maps_dir):
    warm = LatticeSource()
    first = warm(mid_world, np.random.default_rng(0))
    evaluated = mi_memo(mid_world).evaluated
    again = warm(mid_world, np.random.default_rng(123))
    assert mi_memo(mid_world).evaluated == evaluated  # nothing was ray-marched twice
    twin = ExplorationWorld(mid_world.map, start=mid_world.robots[0].start, sensor=BeamSensor())
    for target in mid_world.robots[0].targets:
        twin.move_to(target)
    fresh = LatticeSource()(twin, np.random.default_rng(7))  # a new world: an empty memo
    for other in (again, fresh):
        np.testing.assert_array_equal(other.points, first.points)
        np.testing.assert_array_equal(other.mi, first.mi)
        np.testing.assert_array_equal(other.is_local, first.is_local)


def test_team_robots_share_the_memo(test_maps_dir):
    m = GridMap.from_png(test_maps_dir / "gen_95x95_s3_0.png")
    starts = [m.random_start(np.random.default_rng(k)) for k in range(3)]
    world = ExplorationWorld(m, starts=starts, sensor=BeamSensor())
    source = LatticeSource()
    per_robot = [source(world, None, robot=i) for i in range(3)]
    for i, cands in enumerate(per_robot):
        np.testing.assert_array_equal(cands.mi, world.mi_gain(cands.points))
        r, c = world.robots[i].position
        local = cands.points[cands.is_local]
        assert (((local - (r, c)) ** 2).sum(axis=1) <= world.sensor.radius**2).all()


def test_fully_known_world_gives_no_candidates():
    occ = np.ones((12, 12), dtype=bool)
    occ[1:11, 1:11] = False
    world = ExplorationWorld(GridMap.from_array(occ, name="box"), start=(5, 5), sensor=BeamSensor(20, 720))
    assert len(sample_candidates(world, "lattice", seed=0)) == 0


@pytest.mark.parametrize("options, key", [({"stride": 0}, "stride"), ({"refine_rounds": -1}, "refine_rounds"),
                                          ({"refine_radius": 1.5}, "refine_radius")])
def test_bad_options_are_one_line_errors(options, key):
    with pytest.raises(ValueError, match=f"candidate_options: lattice: {key}"):
        TaskConfig(candidate_source="lattice", candidate_options=options)


def test_benchmark_episode_times_every_decision_of_the_omega_zero_rule(test_maps_dir):
    from lags_rl.bench import omega_zero_episode

    m = GridMap.from_png(test_maps_dir / "gen_60x80_s1_0.png")
    timed = omega_zero_episode(m, "lattice", seed=0, max_steps=4)
    # one call at the reset and one after each of the 4 decisions (the task proposes anew after every move)
    assert len(timed.wall_ms) == len(timed.cpu_ms) == 5
    assert all(w > 0 for w in timed.wall_ms) and all(c >= 0 for c in timed.cpu_ms)
    assert all(0 <= own <= cpu for own, cpu in zip(timed.own_cpu_ms, timed.cpu_ms))
