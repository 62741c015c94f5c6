"""Benchmarks of the hot paths: ``python -m lags_rl.bench [--quick] [--out FILE.json]``.

Each benchmark group returns records ``{"name", "map", "median_ms", "runs", ...}``; the command
prints them as a table and writes ``{"machine": ..., "<group>": [records]}`` as JSON. Groups
register themselves in :data:`BENCHMARKS`, so later parts of the stack add theirs (candidate
sampling, evaluation, training) without touching the runner.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from envs import BeamSensor, ExplorationWorld, GridMap, find_maps
from envs.planning import distance_field
from envs.task import EMBEDDED_MAPS, TaskConfig

Record = dict[str, object]
BENCHMARKS: dict[str, Callable[[list[GridMap], bool], list[Record]]] = {}


def benchmark(name: str):
    """Register a benchmark group under ``name`` (its JSON key)."""

    def decorate(fn):
        BENCHMARKS[name] = fn
        return fn

    return decorate


def time_ms(fn: Callable[[], object], runs: int, warmup: int = 1, setup: Callable[[], object] | None = None) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``runs`` calls (``setup`` untimed)."""
    for _ in range(warmup):
        if setup:
            setup()
        fn()
    samples = []
    for _ in range(runs):
        if setup:
            setup()
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return statistics.median(samples)


def mid_exploration_world(grid_map: GridMap, sensor: BeamSensor, moves: int = 3, seed: int = 0) -> ExplorationWorld:
    """A world after a few nearest-frontier moves (a typical state: part known, part not)."""
    world = ExplorationWorld(grid_map, sensor=sensor, seed=seed)
    for _ in range(moves):
        cells = world.frontiers()
        if len(cells) == 0:
            break
        d = world.distances()[cells[:, 0], cells[:, 1]]
        d[d == 0] = np.inf
        if not np.isfinite(d).any():
            break
        world.move_to(tuple(cells[int(np.argmin(d))]))
    return world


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


def machine_info() -> dict[str, object]:
    return {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count()}


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON through a temporary file in the same folder, then rename over the target."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs (a smoke check, noisier numbers)")
    parser.add_argument("--out", type=Path, help="write the results as JSON to this file")
    parser.add_argument("--maps", nargs="+", default=[str(EMBEDDED_MAPS / "test")], help="map files or folders")
    parser.add_argument("--only", help=f"comma-separated groups (default: all of {', '.join(BENCHMARKS)})")
    args = parser.parse_args(argv)
    groups = args.only.split(",") if args.only else list(BENCHMARKS)
    unknown = [g for g in groups if g not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark group(s) {', '.join(unknown)} (known: {', '.join(BENCHMARKS)})")
    try:
        maps = [GridMap.from_png(p) for p in find_maps(args.maps)]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    result: dict[str, object] = {"machine": machine_info(), "quick": args.quick}
    for group in groups:
        records = BENCHMARKS[group](maps, args.quick)
        result[group] = records
        for r in records:
            extra = f"  ({r['points_per_s']} points/s)" if "points_per_s" in r else ""
            print(f"{group:10s} {r['name']:16s} {r['map']:18s} {r['median_ms']:9.3f} ms  x{r['runs']}{extra}")
    if args.out:
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
