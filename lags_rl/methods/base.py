"""What an exploration method is, how an episode of one runs, and the method registry.

A method is anything with ``run(grid_map, start, settings, rng) -> EpisodeResult``. Most are
*explorers*: subclasses of :class:`Explorer` that look at the world and return the next
target (or ``None`` to stop); :meth:`Explorer.run` drives them. A method that is not an
explorer (the known-map oracle) overrides ``run`` itself. Methods register by name
(:func:`register_method`) so the evaluation takes new ones without change.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from envs import BeamSensor, ExplorationWorld, GridMap

Cell = tuple[int, int]
STOP_REASONS = ("terminal", "no_candidates", "max_steps")


@dataclass(frozen=True)
class EpisodeSettings:
    """What every method of one evaluation shares."""

    sensor_radius: float = 20.0
    sensor_beams: int = 720
    max_steps: int = 500  # decisions before an episode is cut off
    rho: float = 0.95  # the explored rate whose path length is reported (path_length_to_95)

    def sensor(self) -> BeamSensor:
        return BeamSensor(self.sensor_radius, self.sensor_beams)


@dataclass
class EpisodeResult:
    """One episode of one method: the metrics of paper section 6.1 and what they came from."""

    path_length: float
    explored_rate: float
    entropy_reduction: float  # H(m_0) - H(m_T), cells (eq. 4)
    efficiency: float  # entropy reduction / path length (eq. 17)
    path_length_to_95: float | None  # path length when the explored rate first reached rho
    steps: int
    stop_reason: str  # one of STOP_REASONS
    decision_ms: float  # mean wall time per decision
    targets: list[Cell] = field(default_factory=list)
    trace: list[tuple[float, float]] = field(default_factory=list)  # (path length, explored rate)

    @classmethod
    def from_world(cls, world: ExplorationWorld, steps: int, stop_reason: str, decide_s: float, rho: float) -> "EpisodeResult":
        """The result of an episode that ran on ``world`` (robot 0's targets, the world's trace)."""
        return cls(
            path_length=world.path_length,
            explored_rate=world.explored_rate,
            entropy_reduction=world.initial_entropy - world.entropy,
            efficiency=world.efficiency,
            path_length_to_95=path_length_to(world.trace, rho),
            steps=steps,
            stop_reason=stop_reason,
            decision_ms=1e3 * decide_s / max(steps, 1),
            targets=list(world.robots[0].targets),
            trace=list(world.trace),
        )

    def metrics(self) -> dict[str, Any]:
        """The JSON-ready scalar part (targets and trace are kept for figures)."""
        return {
            "path_length": self.path_length,
            "explored_rate": self.explored_rate,
            "entropy_reduction": self.entropy_reduction,
            "efficiency": self.efficiency,
            "path_length_to_95": self.path_length_to_95,
            "steps": self.steps,
            "stop_reason": self.stop_reason,
            "decision_ms": self.decision_ms,
        }


def path_length_to(trace: list[tuple[float, float]], rate: float) -> float | None:
    """The first path length of a trace at which the explored rate reached ``rate``."""
    for length, explored in trace:
        if explored >= rate:
            return float(length)
    return None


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
