"""One evaluation episode's settings and results (paper section 6.1 metrics).

:class:`EpisodeSettings` is what every method of one evaluation shares (sensor, decision cap,
the explored rate whose path length is reported); :class:`EpisodeResult` is what one episode of
one method gives. Both are used by the methods, the policy rollout and the evaluation.

Team episodes (several robots on one map, :mod:`lags_rl.methods.team`) fill the team fields
of :class:`EpisodeResult` too: the robot count, the makespan (the team's elapsed time, robots
moving at one cell per unit of time, see :meth:`envs.ExplorationWorld.advance`) at the end and
when the explored rate first reached 0.95 and 0.99, and every robot's path and driven cells.
For one robot the makespan is the path length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs import BeamSensor, ExplorationWorld
from envs.task import TaskConfig

Cell = tuple[int, int]
STOP_REASONS = ("terminal", "no_candidates", "max_steps")
# the keys metrics() adds for teams (a single-robot evaluation leaves them out of its records)
TEAM_METRICS = ("robots", "makespan", "makespan_to_95", "makespan_to_99", "robot_path_lengths")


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
    # team fields; left at their defaults they describe one robot (filled from the fields above)
    robots: int = 1
    makespan: float | None = None  # the team's elapsed time at the end (one robot: its path length)
    makespan_to_95: float | None = None  # elapsed time when the explored rate first reached 0.95
    makespan_to_99: float | None = None  # ... and 0.99 (None: never)
    robot_path_lengths: list[float] = field(default_factory=list)  # every robot's own path
    robot_cells: list[np.ndarray] = field(default_factory=list)  # every robot's driven cells (robot 0's = driven_cells)
    robot_targets: list[list[Cell]] = field(default_factory=list)  # every robot's targets (robot 0's = targets)
    time_trace: list[tuple[float, float]] = field(default_factory=list)  # (elapsed time, explored rate)

    def __post_init__(self) -> None:
        if self.robots == 1:  # a single-robot result: time is path length
            if self.makespan is None:
                self.makespan = float(self.path_length)
            if not self.time_trace:
                self.time_trace = list(self.trace)
            if self.makespan_to_95 is None and self.time_trace:
                self.makespan_to_95 = path_length_to(self.time_trace, 0.95)
            if self.makespan_to_99 is None and self.time_trace:
                self.makespan_to_99 = path_length_to(self.time_trace, 0.99)
            if not self.robot_path_lengths:
                self.robot_path_lengths = [float(self.path_length)]
            if not self.robot_cells:
                self.robot_cells = [self.driven_cells]
            if not self.robot_targets:
                self.robot_targets = [list(self.targets)]

    @classmethod
    def from_world(cls, world: ExplorationWorld, steps: int, stop_reason: str, decide_s: float, rho: float) -> "EpisodeResult":
        """The result of an episode that ran on ``world`` (robot 0's targets and driven cells, the
        world's trace; the team fields from every robot and the world's time trace)."""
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
            robots=len(world.robots),
            makespan=float(world.elapsed),
            makespan_to_95=path_length_to(world.time_trace, 0.95),
            makespan_to_99=path_length_to(world.time_trace, 0.99),
            robot_path_lengths=[float(r.path_length) for r in world.robots],
            robot_cells=[r.driven_cells() for r in world.robots],
            robot_targets=[list(r.targets) for r in world.robots],
            time_trace=list(world.time_trace),
        )

    def metrics(self) -> dict[str, Any]:
        """The JSON-ready scalar part (targets, traces and driven cells are kept for figures),
        with the team's (:data:`TEAM_METRICS`) after the single-robot ones."""
        return {
            "path_length": self.path_length,
            "explored_rate": self.explored_rate,
            "entropy_reduction": self.entropy_reduction,
            "efficiency": self.efficiency,
            "path_length_to_95": self.path_length_to_95,
            "steps": self.steps,
            "stop_reason": self.stop_reason,
            "decision_ms": self.decision_ms,
            "robots": self.robots,
            "makespan": self.makespan,
            "makespan_to_95": self.makespan_to_95,
            "makespan_to_99": self.makespan_to_99,
            "robot_path_lengths": [float(v) for v in self.robot_path_lengths],
        }


def path_length_to(trace: list[tuple[float, float]], rate: float) -> float | None:
    """The first path length (or time, of a time trace) of a trace at which the explored rate
    reached ``rate``."""
    for length, explored in trace:
        if explored >= rate:
            return float(length)
    return None
