"""GPR + BO candidate sampling (paper section 4) against direct solves and the exact surface."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import Matern

from envs import BeamSensor, ExplorationWorld, GridMap, TaskConfig
from envs.candidates import BOSource, DenseSource, FrontierSource, make_candidate_source, mi_surface, sample_candidates
from envs.candidates.domain import near_robot, safe_cells, select_spaced, spaced_global_and_local
from envs.candidates.sobol import sobol_draws
from envs.candidates.gp import IncrementalGP, log_marginal_likelihood, matern
from envs.task import ExplorationTask


def direct_posterior(x, y, domain, length_scale, noise, y_mean, y_std):
    """Eq. 6-7 by a plain linear solve with the full matrices (standardised targets)."""
    def k(a, b):
        d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
        return matern(d, length_scale, 2.5)

    z = (y - y_mean) / y_std
    gram = k(x, x) + noise * np.eye(len(x))
    cross = k(domain, x)
    mean = cross @ np.linalg.solve(gram, z)
    var = 1.0 - np.einsum("ij,ji->i", cross, np.linalg.solve(gram, cross.T))
    return y_mean + y_std * mean, y_std * np.sqrt(np.maximum(var, 0))


def test_matern_equals_scikit_learn():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 30, (7, 2)), rng.uniform(0, 30, (5, 2))
    for nu in (0.5, 1.5, 2.5):
        d = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1))
        np.testing.assert_allclose(matern(d, 6.0, nu), Matern(length_scale=6.0, nu=nu)(a, b), rtol=1e-10)
    with pytest.raises(ValueError, match="nu"):
        matern(np.ones(3), 1.0, 2.0)


def test_gp_matches_direct_solve_and_scikit_learn():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 40, (25, 2))
    y = np.sin(x[:, 0] / 6) * 50 + x[:, 1]
    domain = rng.uniform(0, 40, (60, 2))
    gp = IncrementalGP(domain, length_scale=7.0, noise=1e-3, capacity=40)
    gp.fit(x[:15], y[:15])
    for xi, yi in zip(x[15:], y[15:]):  # the rest one by one (rank-one updates)
        gp.add(xi, yi)
    mean, std = direct_posterior(x, y, domain, 7.0, 1e-3, y[:15].mean(), y[:15].std())
    np.testing.assert_allclose(gp.mean, mean, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(gp.std, std, rtol=1e-6, atol=1e-7)
    # scikit-learn with the same fixed kernel and the same standardisation
    z = (y - y[:15].mean()) / y[:15].std()
    sk = GaussianProcessRegressor(Matern(7.0, nu=2.5), alpha=1e-3, optimizer=None).fit(x, z)
    sk_mean, sk_std = sk.predict(domain, return_std=True)
    np.testing.assert_allclose(gp.mean, y[:15].mean() + y[:15].std() * sk_mean, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(gp.std, y[:15].std() * sk_std, rtol=1e-5, atol=1e-6)


def test_pending_inputs_give_the_same_posterior():
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 20, (12, 2)), rng.uniform(0, 100, 12)
    domain = rng.uniform(0, 20, (30, 2))
    one, batch = IncrementalGP(domain, 4.0), IncrementalGP(domain, 4.0)
    one.fit(x[:5], y[:5])
    batch.fit(x[:5], y[:5])
    for xi, yi in zip(x[5:], y[5:]):
        one.add(xi, yi)
    for xi in x[5:]:
        batch.add_input(xi)
    np.testing.assert_allclose(batch.std, one.std)  # the variance does not wait for targets
    batch.set_targets(y[5:])
    np.testing.assert_allclose(batch.mean, one.mean)
    sub = one.restrict(np.arange(0, 30, 3))
    np.testing.assert_allclose(sub.mean, one.mean[::3])
    with pytest.raises(ValueError, match="targets"):
        one.set_targets([1.0])


def test_log_marginal_likelihood_equals_scikit_learn():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 20, (20, 2)), rng.normal(size=20)
    sk = GaussianProcessRegressor(Matern(5.0, nu=2.5), alpha=1e-4, optimizer=None).fit(x, y)
    assert log_marginal_likelihood(x, y, 5.0, 2.5, 1e-4) == pytest.approx(sk.log_marginal_likelihood_value_, rel=1e-8)


def test_select_spaced_by_hand():
    cells = np.array([[0, 0], [0, 1], [0, 5], [3, 4], [10, 10]])
    scores = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    assert select_spaced(cells, scores, 5, 2.0).tolist() == [0, 2, 3, 4]  # (0,1) too close to (0,0)
    assert select_spaced(cells, scores, 2, 2.0).tolist() == [0, 2]
    assert select_spaced(cells, scores, 5, 0.0).tolist() == [0, 1, 2, 3, 4]
    assert select_spaced(cells, scores, 5, 2.0, taken=np.array([[0, 4]])).tolist() == [0, 3, 4]
    assert select_spaced(cells, scores, 5, 2.0, taken=np.array([[0, 5]]), taken_spacing=1).tolist() == [0, 3, 4]
    assert select_spaced(cells, scores, 5, 2.0, taken=np.array([[0, 4]]), taken_spacing=1).tolist() == [0, 2, 3, 4]


# --------------------------------------------------------------------------- on maps
@pytest.fixture(scope="module")
def mid_world(test_maps_dir) -> ExplorationWorld:
    """The 77x93 test map after a few nearest-frontier moves (explored ~0.3-0.6)."""
    m = GridMap.from_png(test_maps_dir / "gen_77x93_s2_0.png")
    world = ExplorationWorld(m, seed=3, sensor=BeamSensor())
    while world.explored_rate < 0.35:
        cells = world.frontiers()
        d = world.distances()[cells[:, 0], cells[:, 1]]
        d[d == 0] = np.inf
        world.move_to(tuple(cells[int(np.argmin(d))]))
    return world


def test_bo_candidates_are_free_reachable_safe_and_spaced(mid_world):
    source = BOSource()
    cands = source(mid_world, np.random.default_rng(0))
    g, loc = cands.points[~cands.is_local], cands.points[cands.is_local]
    assert 0 < len(g) <= 20 and len(loc) <= 5
    assert not cands.is_local[: len(g)].any() and cands.is_local[len(g) :].all()  # global first
    belief, dist, clear = mid_world.belief.array, mid_world.distances(), mid_world.clearance()
    pts = cands.points
    assert (belief[pts[:, 0], pts[:, 1]] == 0).all()
    assert np.isfinite(dist[pts[:, 0], pts[:, 1]]).all()
    assert (clear[pts[:, 0], pts[:, 1]] >= source.min_clearance + 1).all()
    for group in (g, loc):  # spaced within each group; locals only distinct from globals
        pair = np.sqrt(((group[:, None] - group[None]) ** 2).sum(-1)) + np.eye(len(group)) * 1e9
        assert len(group) < 2 or pair.min() >= source.min_spacing
    assert len(np.unique(pts, axis=0)) == len(pts)
    assert (np.sqrt(((loc - mid_world.position) ** 2).sum(-1)) <= mid_world.sensor.radius).all()
    np.testing.assert_array_equal(cands.mi, mid_world.mi_gain(pts))
    assert (cands.mi > 0).all()


def test_bo_counts_follow_the_config(mid_world):
    cands = BOSource(n_initial=10, n_bo=5, n_global=7, n_local_bo=4, n_local=2)(mid_world, np.random.default_rng(0))
    assert (~cands.is_local).sum() <= 7 and cands.is_local.sum() <= 2
    run = BOSource(n_initial=10, n_bo=5, n_local_bo=4).run(mid_world, np.random.default_rng(0))
    assert len(run.initial) == 10 and len(run.bo) == 5 and len(run.local) == 4
    samples = np.concatenate([run.initial, run.bo, run.local])
    assert len(np.unique(samples, axis=0)) == len(samples)  # never the same cell twice
    np.testing.assert_array_equal(run.bo_mi, mid_world.mi_gain(run.bo))


def test_bo_picks_the_argmax_of_the_acquisition(mid_world):
    source = BOSource(n_initial=12, n_bo=8, n_local_bo=0, length_scale=8.0, converge_std=0.0)
    run = source.run(mid_world, np.random.default_rng(5))
    x = run.initial.astype(float)
    y = run.initial_mi
    domain = run.domain.astype(float)
    index = {tuple(c): i for i, c in enumerate(run.domain.tolist())}
    sampled = np.zeros(len(domain), dtype=bool)
    sampled[[index[tuple(c)] for c in run.initial.tolist()]] = True
    for cell, value in zip(run.bo.tolist(), run.bo_mi):
        mean, std = direct_posterior(x, y, domain, 8.0, source.noise, run.initial_mi.mean(), run.initial_mi.std())
        acquisition = np.where(sampled, -np.inf, mean + source.kappa * std)
        picked = index[tuple(cell)]
        assert acquisition[picked] == pytest.approx(acquisition.max(), rel=1e-9, abs=1e-9)
        sampled[picked] = True
        x, y = np.vstack([x, cell]), np.append(y, value)


def test_batched_bo_evaluates_as_many_points(mid_world):
    run = BOSource(n_bo=12, batch_size=5, converge_std=0.0).run(mid_world, np.random.default_rng(0))
    assert len(run.bo) == 12
    np.testing.assert_array_equal(run.bo_mi, mid_world.mi_gain(run.bo))


def test_seeded_runs_are_identical_and_seeds_differ(mid_world):
    a = sample_candidates(mid_world, "bo", seed=4)
    b = sample_candidates(mid_world, "bo", seed=4)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.mi, b.mi)
    run_a = BOSource().run(mid_world, np.random.default_rng(4))
    run_c = BOSource().run(mid_world, np.random.default_rng(9))
    assert not np.array_equal(run_a.initial, run_c.initial)


def test_bo_recall_against_the_dense_surface(mid_world):
    """The BO global candidates carry most of the MI of the best spaced cells of the exact surface."""
    source = BOSource()
    run = source.run(mid_world, np.random.default_rng(0))
    chosen = select_spaced(run.domain, run.mean_global, 20, source.min_spacing)
    cells, mi = mi_surface(mid_world)
    best = select_spaced(cells, mi.astype(float), 20, source.min_spacing)
    recall = mid_world.mi_gain(run.domain[chosen]).mean() / mi[best].mean()
    assert recall >= 0.9


def test_dense_source_takes_the_best_spaced_cells(mid_world):
    cells, mi = mi_surface(mid_world)
    np.testing.assert_array_equal(cells, safe_cells(mid_world, 1))
    np.testing.assert_array_equal(mi, mid_world.mi_gain(cells))
    cands = DenseSource()(mid_world)
    g = cands.points[~cands.is_local]
    expected = cells[select_spaced(cells, mi.astype(float), 20, 5.0)]
    expected = expected[mid_world.mi_gain(expected) > 0]
    np.testing.assert_array_equal(g, expected)
    assert cands.is_local.sum() <= 5


def fully_known_world() -> ExplorationWorld:
    occ = np.ones((12, 12), dtype=bool)
    occ[1:11, 1:11] = False
    return ExplorationWorld(GridMap.from_array(occ, name="box"), start=(5, 5), sensor=BeamSensor(20, 720))


@pytest.mark.parametrize("source", ["bo", "dense", "frontier"])
def test_no_unknown_cells_means_no_candidates(source):
    world = fully_known_world()
    assert world.explored_rate == 1.0
    assert len(sample_candidates(world, source, seed=0)) == 0


def test_env_with_bo_candidates_ends_when_nothing_is_left(test_maps_dir):
    task = ExplorationTask(
        [fully_known_world().map], TaskConfig(candidate_source="bo", start=(5, 5), max_steps=5)
    )
    obs = task.reset(np.random.default_rng(0))
    assert not obs["candidate_mask"].any()
    _, _, terminated, truncated, info = task.step(0, np.random.default_rng(0))
    assert terminated and not truncated and info["stop_reason"] == "no_candidates"
    task = ExplorationTask([test_maps_dir / "gen_60x80_s1_0.png"], TaskConfig(candidate_source="bo", max_steps=3))
    obs = task.reset(np.random.default_rng(1))
    assert obs["candidate_mask"].sum() >= 10 and obs["candidate_is_local"].any()


def test_frontier_source_is_nearest_first(mid_world):
    cands = FrontierSource(max_candidates=6)(mid_world, None)
    d = mid_world.distances()[cands.points[:, 0], cands.points[:, 1]]
    assert len(cands) == 6 and (np.diff(d) >= 0).all()


def brute_force_spaced(cells, scores, k, spacing, taken=(), taken_spacing=None):
    """select_spaced by the definition: walk the whole ranking (score, then position), keep a
    cell if it is far enough from every kept one and from every taken one."""
    taken_spacing = spacing if taken_spacing is None else taken_spacing
    kept = []
    for i in sorted(range(len(cells)), key=lambda i: (-float(scores[i]), i)):
        if len(kept) == k:
            break
        far = all(((cells[i] - cells[j]) ** 2).sum() >= spacing**2 for j in kept)
        if far and all(((cells[i] - np.asarray(t)) ** 2).sum() >= taken_spacing**2 for t in taken):
            kept.append(i)
    return kept


def test_select_spaced_prefix_shortcut_equals_the_full_ranking():
    rng = np.random.default_rng(8)
    cells = rng.integers(0, 60, (3000, 2))
    for scores in (rng.random(3000), rng.integers(0, 4, 3000).astype(float)):  # distinct and tied
        for spacing in (0.0, 3.0, 9.0):
            fast = select_spaced(cells, scores, 20, spacing)
            assert fast.tolist() == brute_force_spaced(cells, scores, 20, spacing)


def test_spaced_global_and_local_equals_brute_force():
    rng = np.random.default_rng(11)
    for trial in range(24):
        cells = rng.integers(0, 40, (rng.integers(1, 400), 2))  # repeated cells included
        tied = trial % 2 == 1
        scores = rng.integers(0, 3, len(cells)).astype(float) if tied else rng.random(len(cells))
        centre, radius = rng.integers(0, 40, 2), rng.uniform(0, 15)
        near = np.flatnonzero(((cells - centre) ** 2).sum(1) <= radius**2)
        local_scores = None if trial % 3 == 0 else rng.integers(0, 3, len(near)).astype(float)
        n_global, n_local, spacing = int(rng.integers(0, 25)), int(rng.integers(0, 8)), float(rng.choice([0, 2, 5]))
        g, loc = spaced_global_and_local(cells, scores, near, n_global, n_local, spacing, local_scores=local_scores)
        want_g = brute_force_spaced(cells, scores, n_global, spacing)
        ranked = scores[near] if local_scores is None else local_scores
        want_loc = near[brute_force_spaced(cells[near], ranked, n_local, spacing, taken=cells[want_g], taken_spacing=1.0)]
        assert g.tolist() == want_g and loc.tolist() == want_loc.tolist(), trial
        assert set(loc.tolist()) <= set(near.tolist()) and not set(loc.tolist()) & set(g.tolist())


def test_near_robot_equals_brute_force(mid_world):
    cells = safe_cells(mid_world, 1)
    r, c = mid_world.position
    for window in (None, 0.0, 3.0, 7.5):
        radius = mid_world.sensor.radius if window is None else window
        want = [i for i, (a, b) in enumerate(cells) if (a - r) ** 2 + (b - c) ** 2 <= radius**2]
        assert near_robot(mid_world, cells, window).tolist() == want


def test_bo_and_dense_candidates_are_the_shared_spacing_of_their_scores(mid_world):
    source = BOSource()
    run = source.run(mid_world, np.random.default_rng(2))
    g, loc = spaced_global_and_local(run.domain, run.mean_global, run.local_domain, source.n_global,
                                     source.n_local, source.min_spacing, local_scores=run.mean_local)
    points = run.domain[np.concatenate([g, loc])]
    keep = mid_world.mi_gain(points) > 0
    np.testing.assert_array_equal(run.candidates.points, points[keep])
    np.testing.assert_array_equal(run.candidates.is_local, (np.arange(len(points)) >= len(g))[keep])
    cells, mi = mi_surface(mid_world)
    g, loc = spaced_global_and_local(cells, mi.astype(float), near_robot(mid_world, cells), 20, 5, 5.0)
    points = cells[np.concatenate([g, loc])]
    np.testing.assert_array_equal(DenseSource()(mid_world).points, points[mid_world.mi_gain(points) > 0])


def test_lattice_kernel_equals_the_matern_kernel():
    from envs.candidates.gp import LatticeMaternKernel, MaternKernel

    rng = np.random.default_rng(9)
    a, b = rng.integers(0, 30, (10, 2)), rng.integers(0, 30, (7, 2))
    np.testing.assert_allclose(LatticeMaternKernel(6.0, 2.5, (30, 30))(a, b), MaternKernel(6.0, 2.5)(a, b), rtol=1e-12)


def test_sobol_seeding_on_a_domain_the_first_draw_cannot_cover():
    """A tight cluster plus one far cell: most Sobol points land on few cells, so the seeding
    needs several power-of-two draws (this once raised scipy's balance error)."""
    cluster = np.array([(r, c) for r in range(7) for c in range(7)])  # 49 cells in a corner
    domain = np.vstack([cluster, [[90, 90]]])
    source = BOSource()
    picked = source._sobol_cells(None, domain, np.random.default_rng(0))
    assert len(picked) == source.n_initial == len(set(picked.tolist()))
    assert np.array_equal(picked, source._sobol_cells(None, domain, np.random.default_rng(0)))
    small = source._sobol_cells(None, domain[:10], np.random.default_rng(1))  # fewer cells than n
    assert sorted(small.tolist()) == list(range(10))


def test_sobol_draws_are_balanced_power_of_two_prefixes_of_one_sequence():
    from scipy.stats import qmc

    draws = sobol_draws(40, np.random.default_rng(3))
    parts = [next(draws) for _ in range(4)]
    assert [len(p) for p in parts] == [64, 64, 128, 256]  # 2^6 first, then doubling the total
    points = np.concatenate(parts)
    assert points.shape == (512, 2) and ((points >= 0) & (points < 1)).all()
    whole = qmc.Sobol(d=2, scramble=True, seed=np.random.default_rng(3)).random_base2(9)
    np.testing.assert_array_equal(points, whole)  # the same points, in the same order
    for n, first in ((0, 2), (1, 2), (2, 2), (3, 4), (64, 64), (65, 128)):
        assert len(next(sobol_draws(n, np.random.default_rng(0)))) == first
    assert [len(p) for p in sobol_draws(3, np.random.default_rng(0), max_log2=4)] == [4, 4, 8, 16]


def test_sobol_draws_are_seeded_and_take_the_scrambling_from_rng_at_once():
    a, b = next(sobol_draws(40, np.random.default_rng(5))), next(sobol_draws(40, np.random.default_rng(5)))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, next(sobol_draws(40, np.random.default_rng(6))))
    rng = np.random.default_rng(7)
    first = sobol_draws(40, rng)  # nothing drawn yet, but the scrambling is fixed now
    second = next(sobol_draws(40, rng))  # a later call on the same generator scrambles anew
    np.testing.assert_array_equal(next(first), next(sobol_draws(40, np.random.default_rng(7))))
    assert not np.array_equal(second, next(sobol_draws(40, np.random.default_rng(7))))


def test_sobol_cells_of_bo_and_ls_lie_in_their_domains_and_follow_the_seed(mid_world):
    rng = np.random.default_rng(12)
    domain = np.unique(rng.integers(0, 50, (300, 2)), axis=0)
    source = BOSource()
    picked = source._sobol_cells(None, domain, np.random.default_rng(0))
    assert len(picked) == source.n_initial == len(np.unique(picked))
    assert ((picked >= 0) & (picked < len(domain))).all()
    np.testing.assert_array_equal(picked, source._sobol_cells(None, domain, np.random.default_rng(0)))
    assert not np.array_equal(picked, source._sobol_cells(None, domain, np.random.default_rng(1)))

    from lags_rl.methods.ls import LocalStrategy

    ls = LocalStrategy()
    cells = safe_cells(mid_world, ls.min_clearance)
    window = {tuple(x) for x in cells[near_robot(mid_world, cells)].tolist()}
    assert len(window) > ls.n_points  # so LS samples rather than returning the whole window
    a = ls.sample(mid_world, np.random.default_rng(0))
    assert 0 < len(a) <= ls.n_points and {tuple(x) for x in a.tolist()} <= window
    assert len(np.unique(a, axis=0)) == len(a)
    np.testing.assert_array_equal(a, ls.sample(mid_world, np.random.default_rng(0)))
    assert not np.array_equal(a, ls.sample(mid_world, np.random.default_rng(1)))


def narrow_corridor_rooms() -> GridMap:
    """Two 15 x 15 rooms joined by a corridor 2 cells wide and 30 long (rows 8-9): no corridor
    cell has the clearance of a safe cell (2), and a 6-cell sensor cannot see across it."""
    occ = np.ones((17, 62), dtype=bool)
    occ[1:16, 1:16] = False
    occ[8:10, 16:46] = False
    occ[1:16, 46:61] = False
    return GridMap.from_array(occ, name="narrow_corridor")


def drive_greedily(task: ExplorationTask) -> dict:
    """Always the first candidate (the best MI gain of the lattice's global ones) until the end."""
    rng = np.random.default_rng(0)
    task.reset(rng)
    for _ in range(200):
        _, _, terminated, truncated, info = task.step(0, rng)
        if terminated or truncated:
            return info
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("source", ["lattice", "bo"])
def test_candidates_without_clearance_take_the_robot_through_a_narrow_corridor(source):
    from envs.candidates import without_clearance

    grid = narrow_corridor_rooms()
    base = dict(candidate_source=source, start=(8, 8), sensor_radius=6, sensor_beams=360, max_steps=200)
    strict = drive_greedily(ExplorationTask([grid], TaskConfig(**base, clearance_fallback=False)))
    assert strict["stop_reason"] == "no_candidates" and strict["explored_rate"] < 0.6  # the right room unseen
    relaxed = drive_greedily(ExplorationTask([grid], TaskConfig(**base)))
    assert relaxed["explored_rate"] > 0.95
    assert relaxed["path_length"] > 45  # it drove to the right room
    # the fallback is the same source without its clearance filter, and only where there is one
    assert without_clearance(make_candidate_source(source)).min_clearance == 0
    assert without_clearance(make_candidate_source(source, min_clearance=0)) is None
    assert without_clearance(FrontierSource()) is None


@pytest.mark.parametrize("name, robots, options", [("mi", 1, {}), ("lags-fixed", 1, {"source": "lattice"}),
                                                   ("lags-fixed", 2, {"source": "lattice"})])
def test_rules_look_next_to_obstacles_before_they_give_up(name, robots, options):
    """mi, lags-fixed and its team rule: ``clearance_fallback=false`` ends in the left room and the
    corridor, the default explores the right room too."""
    from lags_rl.methods import EpisodeSettings, make_method

    settings = EpisodeSettings(sensor_radius=6, sensor_beams=360, max_steps=200)
    starts = (8, 8) if robots == 1 else [(8, 8), (6, 6)]

    def run(**extra):
        method = make_method(name, robots, **options, **extra)
        return method.run(narrow_corridor_rooms(), starts, settings, np.random.default_rng(0))

    strict, relaxed = run(clearance_fallback=False), run()
    assert strict.explored_rate < 0.6
    assert relaxed.explored_rate > 0.95 and relaxed.path_length_to_95 is not None
