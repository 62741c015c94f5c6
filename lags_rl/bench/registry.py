"""The benchmark registry (:data:`BENCHMARKS`, :func:`benchmark`) and the timing helpers every group uses."""

from __future__ import annotations

import statistics
import time
from typing import Callable

from envs import BeamSensor, ExplorationWorld, GridMap
from lags_rl.methods.nf import explore_until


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


def mid_exploration_world(grid_map: GridMap, sensor: BeamSensor, seed: int = 0, rate: float = 0.3) -> ExplorationWorld:
    """A world explored by nearest frontier up to ``rate`` from a seeded random start."""
    world = ExplorationWorld(grid_map, sensor=sensor, seed=seed)
    explore_until(world, rate)
    return world
