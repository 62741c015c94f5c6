"""Benchmark groups of the simulator, the envs, the candidate sources, the map stream, the
evaluation's episodes and one decision of each learned method."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from envs import BeamSensor, ExplorationWorld, GridMap
from envs.planning import distance_field
from envs.task import TaskConfig
from lags_rl.methods.nf import explore_until

from .registry import Record, benchmark, mid_exploration_world, time_ms


@benchmark("simulator")
def bench_simulator(maps: list[GridMap], quick: bool) -> list[Record]:
    """One scan (cached and cold), mi_gain for 1,000 points, a full distance field."""
    runs = 20 if quick else 200
    sensor = BeamSensor(20, 720)
    sensor.table  # build the ray table outside the timings (once per process)
    out: list[Record] = []
    for m in maps:
        world = mid_exploration_world(m, sensor)
        position = np.array([world.position])
        origin = world.belief.flat_index(position)
        truth = world._visibility
        out.append(
            {"name": "scan", "map": m.name, "runs": runs, "median_ms": time_ms(lambda: world.sense(position), runs),
             "note": "truth visibility cached (every scan after the first from a cell)"}
        )
        out.append(
            {"name": "scan_cold", "map": m.name, "runs": runs,
             "median_ms": time_ms(lambda: sensor.visibility(truth.truth_flat, truth.width, origin), runs),
             "note": "ray march of one scan from scratch"}
        )
        rng = np.random.default_rng(0)
        free = np.argwhere(m.free)
        points = free[rng.integers(len(free), size=1000)]
        gain_ms = time_ms(lambda: world.mi_gain(points), max(3, runs // 10))
        out.append(
            {"name": "mi_gain_1000", "map": m.name, "runs": max(3, runs // 10), "median_ms": gain_ms,
             "points_per_s": round(1000 / gain_ms * 1e3)}
        )
        out.append(
            {"name": "distance_field", "map": m.name, "runs": runs,
             "median_ms": time_ms(lambda: distance_field(m.free, world.position), runs),
             "note": "over the whole free space (a fully explored map, the worst case)"}
        )
    return out


@benchmark("env")
def bench_env(maps: list[GridMap], quick: bool) -> list[Record]:
    """One ExplorationEnv step (frontier candidates) and a 100-step rollout, nearest candidate."""
    import torch

    from envs.torchrl_env import ExplorationEnv

    torch.set_num_threads(1)
    out: list[Record] = []
    steps = 30 if quick else 150

    def nearest(td):
        distance = td["candidate_distance"].clone()
        distance[~td["candidate_mask"]] = float("inf")
        k = distance.numel()
        td["action"] = torch.tensor(int(distance.argmin()) if td["candidate_mask"].any() else k)
        return td

    for m in maps:
        env = ExplorationEnv([m], TaskConfig(max_steps=200), seed=0)
        td = env.reset()
        samples = []
        for _ in range(steps):
            td = nearest(td)
            start = time.perf_counter()
            _, td = env.step_and_maybe_reset(td)
            samples.append((time.perf_counter() - start) * 1e3)
        out.append({"name": "env_step", "map": m.name, "runs": steps, "median_ms": statistics.median(samples)})
        runs = 2 if quick else 5
        rollout_ms = time_ms(lambda: env.rollout(100, policy=nearest, break_when_any_done=False), runs)
        out.append({"name": "rollout_100", "map": m.name, "runs": runs, "median_ms": rollout_ms})
        env.close()
    return out


HOUSEEXPO = Path(__file__).resolve().parents[3] / "shared" / "maps" / "houseexpo"


def candidate_round(world: ExplorationWorld, seed: int) -> dict[str, float]:
    """One BO round, one lattice round (cold: an empty memo) and one dense surface on a world
    state: times and MI recall of the BO and of the lattice global candidates."""
    from envs.candidates import BOSource, LatticeSource, mi_surface
    from envs.candidates.domain import select_spaced
    from envs.candidates.lattice import forget_mi_memo

    source = BOSource()
    start = time.perf_counter()
    run = source.run(world, np.random.default_rng(seed))
    bo_ms = (time.perf_counter() - start) * 1e3
    start = time.perf_counter()
    cells, mi = mi_surface(world, source.min_clearance)
    dense_ms = (time.perf_counter() - start) * 1e3
    chosen = select_spaced(run.domain, run.mean_global, source.n_global, source.min_spacing)
    best = select_spaced(cells, mi.astype(np.float64), source.n_global, source.min_spacing)
    best_mean = float(mi[best].mean()) if len(best) else 0.0
    chosen_mean = float(world.mi_gain(run.domain[chosen]).mean()) if len(chosen) else 0.0
    forget_mi_memo(world)
    start = time.perf_counter()
    lattice = LatticeSource()(world)
    lattice_ms = (time.perf_counter() - start) * 1e3
    lattice_global = lattice.mi[~lattice.is_local]
    lattice_mean = float(lattice_global.mean()) if len(lattice_global) else 0.0
    return {"bo_ms": bo_ms, "dense_ms": dense_ms, "lattice_ms": lattice_ms,
            "recall": chosen_mean / best_mean if best_mean > 0 else 1.0,
            "lattice_recall": lattice_mean / best_mean if best_mean > 0 else 1.0}


@benchmark("multi_robot")
def bench_multi_robot(maps: list[GridMap], quick: bool) -> list[Record]:
    """Team decisions per second: 4 robots on the 95x95 maps (the largest given map if none),
    every robot to its nearest candidate, frontier, BO and lattice candidates, resetting when done."""
    from envs.task import ExplorationTask

    chosen = [m for m in maps if m.shape == (95, 95)] or [max(maps, key=lambda m: m.height * m.width)]
    decisions = 10 if quick else 40
    out: list[Record] = []
    for source in ("frontier", "bo", "lattice"):
        for m in chosen:
            task = ExplorationTask([m], TaskConfig(robots=4, candidate_source=source, max_steps=200))
            rng = np.random.default_rng(0)
            observations = task.reset_team(rng)
            samples = []
            for _ in range(decisions):
                actions = []
                for obs in observations:
                    distance = np.where(obs["candidate_mask"], obs["candidate_distance"], np.inf)
                    actions.append(int(distance.argmin()) if obs["candidate_mask"].any() else task.stop_action)
                start = time.perf_counter()
                observations, _, terminated, truncated, _ = task.step_team(actions, rng)
                samples.append(time.perf_counter() - start)
                if terminated or truncated:
                    observations = task.reset_team(rng)
            ms = 1e3 * statistics.median(samples)
            out.append({"name": f"team_decision_4_robots_{source}", "map": m.name, "runs": decisions,
                        "median_ms": ms, "decisions_per_s": round(1e3 / ms, 1)})
    return out


@benchmark("candidates")
def bench_candidates(maps: list[GridMap], quick: bool) -> list[Record]:
    """GPR/BO candidates vs the dense exact MI surface at mid-exploration states.

    States: nearest frontier from a seeded start up to an explored rate drawn from U(0.3, 0.8).
    ``mi_recall``: mean exact MI of the 20 BO global candidates over that of the best 20 cells of
    the dense surface under the same spacing rule; ``lattice_recall`` the same for the lattice
    source's global candidates (``lattice_ms``: one cold round, without the memo of earlier
    decisions). Maps: the given ones, and each size class of ``../shared/maps/houseexpo`` when
    it is present.
    """
    sensor = BeamSensor(20, 720)
    sets: list[tuple[str, list[GridMap]]] = [(m.name, [m]) for m in maps]
    if HOUSEEXPO.exists():
        for folder in sorted(p for p in HOUSEEXPO.iterdir() if p.is_dir() and p.name != "source_json"):
            pngs = sorted(folder.glob("*.png"))[: 3 if quick else None]
            sets.append((f"houseexpo/{folder.name}", [GridMap.from_png(p) for p in pngs]))
    states = 1 if quick else 3
    out: list[Record] = []
    for label, group in sets:
        rows = []
        for m in group:
            for k in range(states):
                rng = np.random.default_rng([k, m.height, m.width])
                world = mid_exploration_world(m, sensor, seed=k, rate=float(rng.uniform(0.3, 0.8)))
                candidate_round(world, seed=k)  # warm caches (ray table, visibility)
                rows.append(candidate_round(world, seed=k))
        bo = statistics.median(r["bo_ms"] for r in rows)
        dense = statistics.median(r["dense_ms"] for r in rows)
        recall = [r["recall"] for r in rows]
        lattice_recall = [r["lattice_recall"] for r in rows]
        out.append({
            "name": "candidates", "map": label, "runs": len(rows), "median_ms": bo,
            "bo_ms": round(bo, 2), "dense_ms": round(dense, 2), "dense_over_bo": round(dense / bo, 3),
            "mi_recall": round(float(np.mean(recall)), 4), "mi_recall_min": round(float(np.min(recall)), 4),
            "lattice_ms": round(statistics.median(r["lattice_ms"] for r in rows), 2),
            "lattice_recall": round(float(np.mean(lattice_recall)), 4),
            "lattice_recall_min": round(float(np.min(lattice_recall)), 4),
        })
    return out


class TimedSource:
    """A candidate source that records the wall and the CPU time of every call (milliseconds).

    CPU time (``time.thread_time``) is what the call costs without the waits for a core that
    shared cores add to the wall time. ``own_cpu_ms`` leaves out the robot's distance field and
    the clearance map, which the call computes first (every source but frontier needs them, and
    the observation needs the distances of every source's candidates, so a decision pays for
    them whatever the source)."""

    def __init__(self, source) -> None:
        self.source, self.wall_ms, self.cpu_ms, self.own_cpu_ms = source, [], [], []

    def __call__(self, world, rng, robot: int = 0):
        wall, cpu = time.perf_counter(), time.thread_time()
        world.distances(robot)
        world.clearance()
        own = time.thread_time()
        out = self.source(world, rng, robot=robot)
        end = time.thread_time()
        self.cpu_ms.append((end - cpu) * 1e3)
        self.own_cpu_ms.append((end - own) * 1e3)
        self.wall_ms.append((time.perf_counter() - wall) * 1e3)
        return out


CANDIDATE_SOURCE_NAMES = ("bo", "dense", "frontier", "lattice")


def omega_zero_episode(grid_map: GridMap, source: str, seed: int, max_steps: int) -> TimedSource:
    """One episode of the ``lags-fixed:omega=0`` rule on ``source``'s candidates from a seeded
    start; returns the timed source, one record per decision (the states a real run meets,
    with every cache as warm as it is there)."""
    from lags_rl.agent import LagsScoring, select_action
    from envs.task import ExplorationTask

    task = ExplorationTask([grid_map], TaskConfig(candidate_source=source, max_steps=max_steps))
    timed = task.candidate_source = TimedSource(task.candidate_source)
    rng = np.random.default_rng(seed)
    obs, done, scoring = task.reset(rng), False, LagsScoring()
    while not done:
        action = select_action(obs, 0.0, False, float(task.sensor.max_gain), scoring)
        obs, _, terminated, truncated, _ = task.step(action, rng)
        done = terminated or truncated
    return timed


@benchmark("candidate_sources")
def bench_candidate_sources(maps: list[GridMap], quick: bool) -> list[Record]:
    """Milliseconds per decision of each candidate source (bo, dense, frontier, lattice) inside
    whole ``lags-fixed:omega=0`` episodes from seeded starts (median over the decisions of all
    episodes; wall time, CPU time, and CPU time without the distance field every decision needs,
    see :class:`TimedSource`), and one 4-robot ``mr-lags`` team decision with BO and with
    lattice candidates on the 95x95 maps (the largest given map if none): candidates for every
    deciding robot and the rule, median over the decisions of a whole team episode."""
    from lags_rl.methods import EpisodeSettings, make_method

    episodes = 1 if quick else 2
    max_steps = 40 if quick else 200
    out: list[Record] = []
    for m in maps:
        for source in CANDIDATE_SOURCE_NAMES:
            omega_zero_episode(m, source, seed=99, max_steps=3)  # warm caches (ray table, visibility)
            runs = [omega_zero_episode(m, source, seed=k, max_steps=max_steps) for k in range(episodes)]
            wall = [v for r in runs for v in r.wall_ms]
            cpu = [v for r in runs for v in r.cpu_ms]
            own = [v for r in runs for v in r.own_cpu_ms]
            out.append({"name": f"decision_{source}", "map": m.name, "runs": len(wall),
                        "median_ms": statistics.median(wall), "cpu_ms": round(statistics.median(cpu), 3),
                        "own_cpu_ms": round(statistics.median(own), 3),
                        "p90_ms": round(float(np.percentile(wall, 90)), 3)})
    chosen = [m for m in maps if m.shape == (95, 95)] or [max(maps, key=lambda m: m.height * m.width)]
    settings = EpisodeSettings(max_steps=40 if quick else 300)
    for source in ("bo", "lattice"):
        for m in chosen:
            method = make_method("mr-lags", source=source)
            wall, cpu = [], []
            decide = method.decide

            def timed(world, targets, rng):
                tic, cpu_tic = time.perf_counter(), time.thread_time()
                chosen_targets = decide(world, targets, rng)
                cpu.append((time.thread_time() - cpu_tic) * 1e3)
                wall.append((time.perf_counter() - tic) * 1e3)
                return chosen_targets

            method.decide = timed
            rng = np.random.default_rng(0)
            starts = [m.random_start(np.random.default_rng(k)) for k in range(4)]
            method.run(m, starts, settings, rng)
            out.append({"name": f"team_decision_4_robots_mr-lags_{source}", "map": m.name, "runs": len(wall),
                        "median_ms": statistics.median(wall), "cpu_ms": round(statistics.median(cpu), 3),
                        "p90_ms": round(float(np.percentile(wall, 90)), 3)})
    return out


@benchmark("evaluate")
def bench_evaluate(maps: list[GridMap], quick: bool) -> list[Record]:
    """Whole episodes of the baselines (NF, MI, LS, oracle) on every map, as the evaluation runs
    them (:func:`lags_rl.evaluation.run_episode` of its jobs: its starts and random numbers)."""
    from lags_rl.evaluation import make_jobs, run_episode
    from lags_rl.methods import METHODS, EpisodeSettings, make_method

    settings = EpisodeSettings()
    runs = 2 if quick else 5
    out: list[Record] = []
    for name in [m for m in ("nf", "mi", "ls", "oracle") if m in METHODS]:
        method = make_method(name)
        for m in maps:
            jobs = iter(make_jobs([(m.name, m)], [name], runs + 1, seed=0))  # the first one warms up
            ms = time_ms(lambda: run_episode(method, next(jobs), m, settings), runs)
            out.append({"name": f"episode_{name}", "map": m.name, "runs": runs, "median_ms": ms})
    return out


@benchmark("decision")
def bench_decision(maps: list[GridMap], quick: bool) -> list[Record]:
    """One decision of each learned method in its own loop (candidates, network, the drive and
    its scans): whole episodes from seeded starts, wall time over decisions, median over the
    episodes; beside them the fixed rule (``lags-fixed:omega=0``, BO candidates, no network), the
    same rule on lattice candidates reading the MI and the learned gain
    (:mod:`lags_rl.gain_model`, the shipped ``checkpoints/gain_model.pt``), and NF."""
    from envs.resources import data_path
    from lags_rl.methods import EpisodeSettings, make_method

    settings = EpisodeSettings()
    runs = 2 if quick else 5
    lattice = {"omega": 0.0, "source": "lattice"}
    gain_model = str(data_path("checkpoints") / "gain_model.pt")
    methods = {"lags": {}, "lags-pointer": {}, "lags-fixed:omega=0": {"omega": 0.0},
               "lags-fixed:omega=0:source=lattice": lattice,
               "lags-fixed:omega=0:source=lattice:gain_model": {**lattice, "gain_model": gain_model}, "nf": {}}
    out: list[Record] = []
    for label, options in methods.items():
        method = make_method(label.split(":")[0], **options)
        for m in maps:
            per_decision, steps = [], []
            for k in range(runs + 1):
                start_cell = m.random_start(np.random.default_rng(k))
                tic = time.perf_counter()
                result = method.run(m, start_cell, settings, np.random.default_rng(k))
                if k:  # the first episode warms caches (network, ray table)
                    per_decision.append((time.perf_counter() - tic) * 1e3 / max(result.steps, 1))
                    steps.append(result.steps)
            out.append({"name": f"decision_{label}", "map": m.name, "runs": runs,
                        "median_ms": statistics.median(per_decision), "decisions": int(statistics.median(steps))})
    return out


@benchmark("map_stream")
def bench_map_stream(maps: list[GridMap], quick: bool) -> list[Record]:
    """One generated map of the training stream (envs.map_stream) per style at the ends and the
    middle of its default size range (drawing the parameters, building, checking, the GridMap),
    beside one whole nearest-frontier episode to 95 % on a generated 120x160 house (the scale of
    what an episode costs, generation excluded)."""
    from envs.map_stream import MapStreamConfig, stream_map
    from envs.map_styles import STYLES, draw_map

    runs = 10 if quick else 40
    out: list[Record] = []
    for side in (40, 95, 160):
        for style in STYLES:
            config = MapStreamConfig(share=1.0, size_range=(side, side), styles={style: 1.0})
            wall, cpu = [], []
            for index in range(runs):
                tic, cpu_tic = time.perf_counter(), time.process_time()
                stream_map(config, 0, (0, 0), index)
                wall.append((time.perf_counter() - tic) * 1e3)
                cpu.append((time.process_time() - cpu_tic) * 1e3)  # this process's CPU: robust to shared cores
            out.append({"name": f"map_{style}", "map": f"{side}x{side}", "runs": runs,
                        "median_ms": statistics.median(wall), "cpu_ms": round(statistics.median(cpu), 3),
                        "p90_ms": round(float(np.percentile(wall, 90)), 3)})
    episodes = [GridMap.from_array(draw_map(np.random.default_rng([0, k]), size=(120, 160), style="house")[0],
                                   name=f"house{k}")
                for k in range(2 if quick else 4)]
    worlds = iter([ExplorationWorld(m, m.random_start(np.random.default_rng(0)), BeamSensor()) for m in episodes])
    ms = time_ms(lambda: explore_until(next(worlds), 0.95), len(episodes) - 1)
    out.append({"name": "episode_nf", "map": "house 120x160", "runs": len(episodes) - 1, "median_ms": ms})
    return out
