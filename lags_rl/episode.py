"""One evaluation episode's settings and results (paper section 6.1 metrics).

:class:`EpisodeSettings` is what every method of one evaluation shares (sensor, decision cap,
the explored rate whose path length is reported); :class:`EpisodeResult` is what one episode of
one method gives. Both are used by the methods, the policy rollout and the evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs import BeamSensor, ExplorationWorld
from envs.task import TaskConfig

Cell = tuple[int, int]
STOP_REASONS = ("terminal", "no_candidates", "max_steps")


@dataclass(frozen=True)
class EpisodeSettings:
    """What every method of one evaluation shares."""

    sensor_radius: float = TaskConfig.sensor_radius  # the sensor of every method (default: the task's)
    sensor_beams: int = TaskConfig.sensor_beams
    # the evaluation's cap on decisions, large so that every method runs until it stops (a separate
    # setting from the training episode length TaskConfig.max_steps; a learned policy gets this one)
    max_steps: int = 500
    rho: float = TaskConfig.rho  # the explored rate whose path length is reported (path_length_to_95)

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
    driven_cells: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))  # (N, 2) from the start

    @classmethod
    def from_world(cls, world: ExplorationWorld, steps: int, stop_reason: str, decide_s: float, rho: float) -> "EpisodeResult":
        """The result of an episode that ran on ``world`` (robot 0's targets and driven cells, the
        world's trace)."""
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
            driven_cells=world.robots[0].driven_cells(),
        )

    def metrics(self) -> dict[str, Any]:
        """The JSON-ready scalar part (targets, trace and driven cells are kept for figures)."""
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
