"""What an exploration method is, how an episode of one runs, and the method registry.

A method is anything with ``run(grid_map, start, settings, rng) -> EpisodeResult``. Most are
*explorers*: subclasses of :class:`Explorer` that look at the world and return the next
target (or ``None`` to stop); :meth:`Explorer.run` drives them. A method that is not an
explorer (the known-map oracle) overrides ``run`` itself. Methods register by name
(:func:`register_method`) so the evaluation takes new ones without change.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from envs import ExplorationWorld, GridMap

from ..episode import STOP_REASONS, Cell, EpisodeResult, EpisodeSettings, path_length_to

__all__ = ["METHODS", "STOP_REASONS", "Cell", "EpisodeResult", "EpisodeSettings", "Explorer", "make_method",
           "path_length_to", "register_method"]


class Explorer:
    """Base class of methods that pick one target after another on the belief."""

    name = "explorer"

    def reset(self, world: ExplorationWorld, rng: np.random.Generator) -> None:
        """Called once per episode, after the first scan."""

    def decide(self, world: ExplorationWorld, rng: np.random.Generator) -> Cell | None:
        """The next target cell (reachable over known-free cells), or None to stop."""
        raise NotImplementedError

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        world = ExplorationWorld(grid_map, start=start, sensor=settings.sensor(), trace_cells=True)
        self.reset(world, rng)
        decide_s, steps, stop_reason = 0.0, 0, "max_steps"
        while steps < settings.max_steps:
            tic = time.perf_counter()
            target = self.decide(world, rng)
            decide_s += time.perf_counter() - tic
            steps += 1
            if target is None:
                stop_reason = self.stop_reason(world)
                break
            world.move_to(target)
        return EpisodeResult.from_world(world, steps, stop_reason, decide_s, settings.rho)

    def stop_reason(self, world: ExplorationWorld) -> str:
        """Why a ``None`` decision ended the episode: heuristics run out of candidates."""
        return "no_candidates"


METHODS: dict[str, Callable[..., Any]] = {}


def register_method(name: str):
    """Class decorator: make a method constructible by name."""

    def decorate(cls):
        METHODS[name] = cls
        cls.name = name
        return cls

    return decorate


def make_method(name: str, **options):
    """A registered method by name, e.g. ``make_method("nf")``."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r} (known: {', '.join(sorted(METHODS))})")
    return METHODS[name](**options)
