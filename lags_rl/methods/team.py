"""Team rules: several robots exploring one map with one shared belief.

A team method has ``team = True`` and ``run(grid_map, starts, settings, rng) -> EpisodeResult``
with one start cell per robot. The explorers among them (:class:`TeamExplorer`) drive an
:class:`envs.ExplorationWorld` through the team time model of :mod:`envs.task`: at every
decision each robot gets a target (a robot on its way may keep its own, or get none and wait),
then every robot advances along its shortest path at one cell per unit of time until the first
one arrives (:meth:`envs.ExplorationWorld.advance`), then every robot is decided for again. The
episode ends when no robot has a target left (``no_candidates``) or after
``settings.max_steps`` team decisions (``max_steps``). Two robots never get the same target
cell from one decision in any rule but nearest frontier's.

Each rule runs under one name with 1 to 8 robots (the old ``mr-*`` name beside it runs it as it
always did, :data:`lags_rl.methods.DEPRECATED`):

* ``nf`` with more than one robot (old name ``mr-nf``, :class:`TeamNearestFrontier`) — every robot
  to its own nearest reachable frontier cell, re-chosen at every decision, no coordination (the
  naive team). With one robot it is nearest frontier step for step.
* ``coordinated`` (``mr-coordinated``) — Burgard et al. 2005 (:class:`CoordinatedFrontiers`).
* ``assign`` (``mr-assign``) — optimal assignment of robots to frontier clusters by path cost
  (:class:`AssignedFrontiers`, ``scipy.optimize.linear_sum_assignment``).
* ``lags-fixed`` with more than one robot (``mr-lags``, whose omega defaults to 0) — every robot
  runs the LAGS decision rule on its own candidates, teammates' targets discounted
  (:class:`TeamLags`).
* ``oracle`` with more than one robot (``mr-oracle``) — known map, the lower reference: the
  oracle's viewpoints split among the robots, one tour each
  (:class:`~lags_rl.methods.oracle_team.TeamOracle`); not an explorer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from envs import ExplorationWorld, GridMap
from envs.candidates import make_candidate_source, offer, without_clearance
from envs.task import TaskConfig

from ..agent import LagsScoring, fused_scores
from .base import ANY_TEAM, Cell, EpisodeResult, EpisodeSettings, register_method
from .nf import nearest_frontier

__all__ = ["AssignedFrontiers", "CoordinatedFrontiers", "TeamExplorer", "TeamLags", "TeamNearestFrontier",
           "as_starts", "is_team_method"]

Targets = list[Cell | None]


def is_team_method(method: Any) -> bool:
    """Whether a method (class or instance) runs teams: ``run(grid_map, starts, ...)``."""
    return bool(getattr(method, "team", False))


def as_starts(starts: Sequence[Cell] | Cell) -> list[Cell]:
    """A list of start cells; one cell ``(r, c)`` is one robot."""
    items = list(starts)
    if len(items) == 2 and all(isinstance(v, (int, np.integer)) for v in items):
        items = [tuple(items)]
    if not items:
        raise ValueError("a team needs at least one start cell")
    return [(int(c[0]), int(c[1])) for c in items]


def _reachable_frontier(world: ExplorationWorld) -> tuple[np.ndarray, np.ndarray]:
    """Frontier cells (F, 2) and the (N, F) path length from each robot to each, inf where it
    is unreachable or where the robot stands (its scan there is done)."""
    cells = world.frontiers()
    cost = np.array([world.distances(i)[cells[:, 0], cells[:, 1]] for i in range(len(world.robots))]).reshape(
        len(world.robots), len(cells))
    cost[cost == 0] = np.inf
    return cells, cost


class TeamExplorer:
    """Base class of team methods that pick targets on the shared belief, decision by decision.

    Subclasses implement :meth:`decide`. ``hook(world, targets)``, if set on an instance, sees
    the targets of every decision before the robots move (tests record them with it).
    """

    name = "team-explorer"
    team = True
    team_sizes = ANY_TEAM
    hook: Callable[[ExplorationWorld, Targets], None] | None = None

    def reset(self, world: ExplorationWorld, rng: np.random.Generator) -> None:
        """Called once per episode, after the first scans."""

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        """Every robot's target for the next move (``targets``: the current ones, None for a
        robot that arrived or has none); None for a robot that waits."""
        raise NotImplementedError

    def run(self, grid_map: GridMap, starts: Sequence[Cell], settings: EpisodeSettings,
            rng: np.random.Generator) -> EpisodeResult:
        world = ExplorationWorld(grid_map, starts=as_starts(starts), sensor=settings.sensor(), trace_cells=True)
        self.reset(world, rng)
        targets: Targets = [None] * len(world.robots)
        decide_s, steps, stop_reason = 0.0, 0, "max_steps"
        while steps < settings.max_steps:
            tic = time.perf_counter()
            chosen = self.decide(world, list(targets), rng)
            decide_s += time.perf_counter() - tic
            steps += 1
            targets = [None if t is None or tuple(t) == bot.position else (int(t[0]), int(t[1]))
                       for t, bot in zip(chosen, world.robots)]
            if self.hook is not None:
                self.hook(world, list(targets))
            if all(t is None for t in targets):
                stop_reason = "no_candidates"
                break
            world.advance({i: world.path_to(t, i) for i, t in enumerate(targets) if t is not None})
            targets = [None if t == bot.position else t for t, bot in zip(targets, world.robots)]
        return EpisodeResult.from_world(world, steps, stop_reason, decide_s, settings.rho)


@register_method("mr-nf", deprecated="nf")
@register_method("nf", team_variant=True)
@dataclass
class TeamNearestFrontier(TeamExplorer):
    """Every robot to its own nearest reachable frontier cell, re-chosen at every decision;
    robots may share a target (no coordination)."""

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        return [nearest_frontier(world, i) for i in range(len(world.robots))]


@register_method("mr-coordinated", deprecated="coordinated")
@register_method("coordinated")
@dataclass
class CoordinatedFrontiers(TeamExplorer):
    """Coordinated exploration of Burgard et al. (IEEE T-RO 21(3), 2005).

    Targets are the reachable frontier cells, each with utility ``U = 1``. Robots keep their
    target while it is still a frontier cell; each of the others, in turn, takes the pair (robot,
    cell) with the largest ``U(cell) - beta * cost(robot, cell)``, and every frontier cell ``t'``
    within ``radius`` of the chosen cell loses ``P(d) = 1 - d / radius`` of its utility (Burgard's
    linear visibility probability, d Euclidean), kept targets discounting first. An assigned cell
    is nobody else's target.

    Choices (fixed from the method's own terms, not tuned on the evaluation maps): the cost is the
    path length in sensor radii, and ``beta = 1``, so one full utility (an unseen view) is worth one
    sensor radius of driving, on every map size; ``radius`` = the sensor radius (default), the
    range a scan from the target sees. With one robot every utility is 1 and this is the nearest
    frontier.
    """

    beta: float = 1.0  # weight of the cost, per sensor radius of path
    radius: float | None = None  # discount radius in cells (None: the sensor radius)

    def __post_init__(self) -> None:
        if self.beta < 0 or (self.radius is not None and self.radius <= 0):
            raise ValueError(f"coordinated: beta must be >= 0 and radius > 0, got {self.beta}, {self.radius}")

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        cells, cost = _reachable_frontier(world)
        radius = float(self.radius if self.radius is not None else world.sensor.radius)
        if not len(cells):
            return [None] * len(targets)
        utility = np.ones(len(cells))
        index = {cell: k for k, cell in enumerate(map(tuple, cells.tolist()))}
        out: Targets = [None] * len(targets)

        def claim(k: int) -> None:
            d = np.sqrt(((cells - cells[k]) ** 2).sum(axis=1))
            utility[:] -= np.maximum(0.0, 1.0 - d / radius)
            utility[k] = -np.inf  # one robot per target

        for i, t in enumerate(targets):
            if t is not None and t in index and np.isfinite(cost[i, index[t]]):
                out[i] = t
                claim(index[t])
        free = [i for i in range(len(targets)) if out[i] is None]
        scale = self.beta / float(world.sensor.radius)
        while free:
            score = utility[None, :] - scale * cost[free]
            best = int(np.argmax(score))
            r, k = divmod(best, len(cells))
            if not np.isfinite(score[r, k]):
                break
            out[free.pop(r)] = (int(cells[k, 0]), int(cells[k, 1]))
            claim(k)
        return out


@register_method("mr-assign", deprecated="assign")
@register_method("assign")
@dataclass
class AssignedFrontiers(TeamExplorer):
    """Optimal assignment of robots to frontier clusters by path cost, at every decision.

    Round 1: ``scipy.optimize.linear_sum_assignment`` of the robots to the 8-connected frontier
    clusters, the cost of a (robot, cluster) pair the path length to the cluster's representative
    (the member nearest its centroid). With more robots than clusters, further rounds assign the
    robots left over the same way, each cluster now offering the robot its nearest cell that is
    not yet a target, preferring cells at least ``spacing`` (default: the sensor radius) from every
    target already given (a second-best cell of a cluster). A cell is never given twice; a robot
    that reaches no frontier waits.
    """

    spacing: float | None = None  # cells (None: the sensor radius)

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        n = len(targets)
        clusters = world.frontier_clusters()
        out: Targets = [None] * n
        if not len(clusters):
            return out
        spacing = float(self.spacing if self.spacing is not None else world.sensor.radius)
        distance = np.array([world.distances(i) for i in range(n)])  # (N, H, W)
        reps = clusters.representatives
        cost = distance[:, reps[:, 0], reps[:, 1]]
        cost[cost == 0] = np.inf
        picks = self._assign(cost)
        for i, k in picks:
            out[i] = (int(reps[k, 0]), int(reps[k, 1]))
        cells = clusters.cells
        while picks and any(t is None for t in out):
            waiting = [i for i in range(n) if out[i] is None]
            taken = np.array([t for t in out if t is not None])
            free = ~(cells[:, None, :] == taken[None, :, :]).all(axis=-1).any(axis=1)
            far = free & (((cells[:, None, :] - taken[None, :, :]) ** 2).sum(axis=-1) >= spacing**2).all(axis=1)
            d = distance[waiting][:, cells[:, 0], cells[:, 1]]  # (W, F)
            d[(d == 0) | ~free[None, :]] = np.inf
            # per (robot, cluster): its nearest far cell of the cluster, else its nearest free one
            best_cell = np.full((len(waiting), len(clusters)), -1)
            best_cost = np.full((len(waiting), len(clusters)), np.inf)
            for pool in (far, free):
                masked = np.where(pool[None, :], d, np.inf)
                for k in range(len(clusters)):
                    members = np.flatnonzero(clusters.labels == k)
                    sub = masked[:, members]
                    if not sub.size:
                        continue
                    arg = np.argmin(sub, axis=1)
                    value = sub[np.arange(len(waiting)), arg]
                    better = np.isinf(best_cost[:, k]) & np.isfinite(value)
                    best_cell[better, k] = members[arg[better]]
                    best_cost[better, k] = value[better]
            picks = self._assign(best_cost)
            for r, k in picks:
                c = best_cell[r, k]
                out[waiting[r]] = (int(cells[c, 0]), int(cells[c, 1]))
        return out

    @staticmethod
    def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
        """(row, column) pairs of the min-cost assignment over the finite entries of ``cost``."""
        rows = np.flatnonzero(np.isfinite(cost).any(axis=1))
        cols = np.flatnonzero(np.isfinite(cost).any(axis=0))
        if not len(rows) or not len(cols):
            return []
        sub = cost[np.ix_(rows, cols)]
        big = 1e6 + 10.0 * float(sub[np.isfinite(sub)].max())
        r, c = linear_sum_assignment(np.where(np.isfinite(sub), sub, big))
        return [(int(rows[a]), int(cols[b])) for a, b in zip(r, c) if np.isfinite(sub[a, b])]


@register_method("mr-lags", deprecated="lags-fixed:omega=0")
@register_method("lags-fixed", team_variant=True)
@dataclass
class TeamLags(TeamExplorer):
    """Every robot runs the LAGS decision rule (eq. 10-14, :func:`lags_rl.agent.fused_scores`)
    on its own candidates from the task's candidate source (``source``, default BO, at most
    ``TaskConfig.max_candidates``), with a constant ``omega`` (default 0; no network, no stop).

    A robot keeps its target while a scan there would still reveal more than ``I_lt`` (the rule's
    lower gain threshold), else it decides again. Deciding robots go in index order, after the
    ones that keep their targets; a candidate at Euclidean distance ``d`` from a target already
    claimed in this decision scores ``teammate_penalty * (1 - d / teammate_radius)`` less (the
    Burgard discount on the LAGS score; radius default: the sensor radius). The default penalty 2
    is the span of the local score, so a claimed area loses against any candidate away from the
    teammates; a huge penalty removes such candidates unless nothing else is left. A teammate's
    target itself is never chosen (two robots never share a target cell); a robot left without
    candidates waits. With one robot this is the rule of ``lags-fixed`` with the same omega (the
    candidates differ only through the random draws). ``clearance_fallback`` is the task's
    (:class:`envs.task.TaskConfig`): a robot offered nothing gets the source's candidates without
    its clearance filter.
    """

    omega: float = 0.0
    source: str = "bo"
    teammate_penalty: float = 2.0
    teammate_radius: float | None = None
    clearance_fallback: bool = True
    _source: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.omega <= 1.0:
            raise ValueError(f"lags-fixed with a team: omega must be in [0, 1], got {self.omega!r}")
        if self.teammate_penalty < 0:
            raise ValueError(f"lags-fixed with a team: teammate_penalty must be >= 0, got {self.teammate_penalty}")
        self._source = make_candidate_source(self.source)
        self._fallback = without_clearance(self._source) if self.clearance_fallback else None
        self.scoring = LagsScoring()
        self.max_candidates = TaskConfig.max_candidates

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        max_gain = float(world.sensor.max_gain)
        radius = float(self.teammate_radius if self.teammate_radius is not None else world.sensor.radius)
        out: Targets = [None] * len(targets)
        kept = [t for t in targets if t is not None]
        if kept:
            useful = world.mi_gain(np.array(kept)) > self.scoring.gain_low * max_gain
            for i, t in enumerate(targets):
                if t is not None and useful[kept.index(t)]:
                    out[i] = t
        for i in range(len(targets)):
            if out[i] is not None:
                continue
            cand = offer(self._source, self._fallback, world, rng, robot=i)
            points, mi = cand.points[: self.max_candidates], cand.mi[: self.max_candidates]
            if not len(points):
                continue
            distance = world.distances(i)[points[:, 0], points[:, 1]]
            scores = fused_scores(self.omega, np.asarray(mi, dtype=np.float64), np.asarray(distance, dtype=np.float64),
                                  np.asarray(world.clearance_at(points), dtype=np.float64), max_gain, self.scoring)
            claimed = np.array([t for t in out if t is not None]).reshape(-1, 2)
            if len(claimed):
                d = np.sqrt(((points[:, None, :] - claimed[None, :, :]) ** 2).sum(axis=-1)).min(axis=1)
                scores = scores - self.teammate_penalty * np.maximum(0.0, 1.0 - d / radius)
                scores[d == 0] = -np.inf  # a teammate's own target: never two robots on one cell
            k = int(np.argmax(scores))
            if np.isfinite(scores[k]):
                out[i] = (int(points[k, 0]), int(points[k, 1]))
        return out
