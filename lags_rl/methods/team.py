"""Team methods: several robots exploring one map with one shared belief (issue 10, section 3).

A team method has ``team = True`` and ``run(grid_map, starts, settings, rng) -> EpisodeResult``
with one start cell per robot. The explorers among them (:class:`TeamExplorer`) drive an
:class:`envs.ExplorationWorld` through the team time model of :mod:`envs.task`: at every
decision each robot gets a target (a robot on its way may keep its own, or get none and wait),
then every robot advances along its shortest path at one cell per unit of time until the first
one arrives (:meth:`envs.ExplorationWorld.advance`), then every robot is decided for again. The
episode ends when no robot has a target left (``no_candidates``) or after
``settings.max_steps`` team decisions (``max_steps``). Two robots never get the same target
cell from one decision in any method but ``mr-nf``.

* ``mr-nf`` — every robot to its own nearest reachable frontier cell, re-chosen at every
  decision, no coordination (the naive team). With one robot it is ``nf`` step for step.
* ``mr-coordinated`` — Burgard et al. 2005 (:class:`CoordinatedFrontiers`).
* ``mr-assign`` — optimal assignment of robots to frontier clusters by path cost
  (:class:`AssignedFrontiers`, ``scipy.optimize.linear_sum_assignment``).
* ``mr-lags`` — every robot runs the LAGS decision rule on its own candidates, teammates'
  targets discounted (:class:`TeamLags`).
* ``mr-oracle`` — known map, the lower reference: the oracle's viewpoints split among the
  robots, one tour each (:class:`TeamOracle`); not an explorer.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import dijkstra

from envs import ExplorationWorld, GridMap
from envs.candidates import make_candidate_source
from envs.planning import free_space_graph
from envs.task import TaskConfig
from envs.world import truth_visibility

from ..agent import LagsScoring, fused_scores
from .base import Cell, EpisodeResult, EpisodeSettings, register_method
from .nf import nearest_frontier
from .oracle import MAX_CELLS, Oracle, nearest_neighbour_order, open_path_length, or_opt, tour_cells, two_opt

__all__ = ["AssignedFrontiers", "CoordinatedFrontiers", "TeamExplorer", "TeamLags", "TeamNearestFrontier",
           "TeamOracle", "as_starts", "is_team_method"]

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


@register_method("mr-nf")
@dataclass
class TeamNearestFrontier(TeamExplorer):
    """Every robot to its own nearest reachable frontier cell, re-chosen at every decision;
    robots may share a target (no coordination)."""

    def decide(self, world: ExplorationWorld, targets: Targets, rng: np.random.Generator) -> Targets:
        return [nearest_frontier(world, i) for i in range(len(world.robots))]


@register_method("mr-coordinated")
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
            raise ValueError(f"mr-coordinated: beta must be >= 0 and radius > 0, got {self.beta}, {self.radius}")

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


@register_method("mr-assign")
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


@register_method("mr-lags")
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
    candidates differ only through the random draws).
    """

    omega: float = 0.0
    source: str = "bo"
    teammate_penalty: float = 2.0
    teammate_radius: float | None = None
    _source: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.omega <= 1.0:
            raise ValueError(f"mr-lags: omega must be in [0, 1], got {self.omega!r}")
        if self.teammate_penalty < 0:
            raise ValueError(f"mr-lags: teammate_penalty must be >= 0, got {self.teammate_penalty}")
        self._source = make_candidate_source(self.source)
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
            cand = self._source(world, rng, robot=i)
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


# ---------------------------------------------------------------------- the team oracle
@register_method("mr-oracle")
@dataclass
class TeamOracle:
    """Known-map lower reference for a team: the single-robot oracle's viewpoints (its tours
    from robot 0's start for 0.95, 0.99 and 1.0 coverage, :class:`~lags_rl.methods.oracle.Oracle`)
    split among the robots, one open tour each from its own start, scanning at the starts and
    the viewpoints only (as the oracle does).

    A split: k-medoids of the viewpoints on true path distances (``restarts`` seedings drawn from
    ``rng``, plus "all to robot 0 in the oracle's order"), the groups given to the robots so that
    the longest nearest-neighbour + 2-opt + Or-opt tour is shortest, then single viewpoints moved
    from the longest tour to the cheapest place in another while that shortens the longest. The
    split with the shortest longest tour wins. Robots move at unit speed, so the makespan is the
    longest tour; ``makespan_to_95`` / ``_99`` are the first times the merged coverage reaches the
    rate (the shortest over the splits of the tours of that coverage and above), the reported
    episode is the 1.0 split (its total path, per-robot tours and driven cells).
    """

    team = True
    restarts: int = 6
    rebalance_rounds: int = 200
    max_cells: int = MAX_CELLS  # the oracle's budget (OracleBudgetError above it; 0 = no limit)

    def run(self, grid_map: GridMap, starts: Sequence[Cell], settings: EpisodeSettings,
            rng: np.random.Generator | None = None) -> EpisodeResult:
        tic = time.perf_counter()
        rng = rng if rng is not None else np.random.default_rng(0)
        starts = [grid_map.check_start(s) for s in as_starts(starts)]
        sensor = settings.sensor()
        levels = sorted({0.95, 0.99, 1.0, float(settings.rho)})
        tours = Oracle(max_cells=self.max_cells).tours(grid_map, starts[0], sensor, levels, method=self.name)
        plans = {c: _TeamPlan(grid_map, sensor, starts, tours[c].viewpoints) for c in levels}
        for c in levels:
            plans[c].split(rng, self.restarts, self.rebalance_rounds)

        def first_time(rate: float) -> tuple[float, float] | None:  # (time, total path)
            found = [plans[c].time_to(rate) for c in levels if c >= rate - 1e-9]
            found = [f for f in found if f is not None]
            return min(found) if found else None

        full = plans[1.0]
        at_rho, at_95, at_99 = first_time(settings.rho), first_time(0.95), first_time(0.99)
        steps = sum(len(t) for t in full.tours)
        cells = [tour_cells(grid_map, s, full.viewpoints[t]) for s, t in zip(starts, full.tours)]
        targets = [[(int(r), int(c)) for r, c in full.viewpoints[t]] for t in full.tours]
        lengths = full.lengths()
        total = float(sum(lengths))
        elapsed_ms = 1e3 * (time.perf_counter() - tic)
        return EpisodeResult(
            path_length=total,
            explored_rate=full.coverage,
            entropy_reduction=float(full.revealed),
            efficiency=full.revealed / total if total > 0 else 0.0,
            path_length_to_95=at_rho[1] if at_rho is not None else None,
            steps=steps,
            stop_reason="terminal",
            decision_ms=elapsed_ms / max(steps, 1),
            targets=targets[0],
            trace=[(p, e) for _, p, e in full.trace()],
            driven_cells=cells[0],
            robots=len(starts),
            makespan=float(max(lengths)),
            makespan_to_95=at_95[0] if at_95 is not None else None,
            makespan_to_99=at_99[0] if at_99 is not None else None,
            robot_path_lengths=[float(v) for v in lengths],
            robot_cells=cells,
            robot_targets=targets,
            time_trace=[(t, e) for t, _, e in full.trace()],
        )


class _TeamPlan:
    """The viewpoints of one oracle tour, their true-map distances and coverage, and a split of
    them among the robots (``tours``: per robot, viewpoint indices in visiting order)."""

    def __init__(self, grid_map: GridMap, sensor, starts: list[Cell], viewpoints: np.ndarray) -> None:
        self.starts = starts
        self.n = len(starts)
        self.viewpoints = np.asarray(viewpoints, dtype=np.int64).reshape(-1, 2)
        k = len(self.viewpoints)
        points = np.concatenate([np.array(starts, dtype=np.int64), self.viewpoints])  # starts, then viewpoints
        w = grid_map.width
        flat = points[:, 0] * w + points[:, 1]
        unique, inverse = np.unique(flat, return_inverse=True)
        rows = dijkstra(free_space_graph(np.asarray(grid_map.free)), directed=True, indices=unique)
        dist = rows[inverse][:, flat]
        self.dist = np.minimum(dist, dist.T)  # (n + k, n + k); robots 0..n-1, viewpoint v at n + v
        # what each scan sees: component cells (for the explored rate) and map cells (entropy)
        vis = truth_visibility(grid_map, sensor)
        component = np.zeros(grid_map.shape, dtype=bool)
        for s in starts:
            component |= grid_map.component_of(s)
        h = grid_map.height
        pad = vis.pad
        counted = np.zeros(vis.truth.shape, dtype=bool)
        counted[pad : pad + h, pad : pad + w] = component
        interior = np.zeros(vis.truth.shape, dtype=bool)
        interior[pad : pad + h, pad : pad + w] = True
        origins = vis.flat_index(points)
        seen = origins[:, None] + vis.offsets[None, :]
        visible = vis.visible(origins)
        self.n_free = int(component.sum())
        self.sees = [s[v & counted.reshape(-1)[s]] for s, v in zip(seen, visible)]
        self.reveals = [s[v & interior.reshape(-1)[s]] for s, v in zip(seen, visible)]
        self.tours: list[list[int]] = [list(range(k))] + [[] for _ in range(self.n - 1)]

    # ------------------------------------------------------------------ lengths and orders
    def _matrix(self, robot: int, tour: list[int]) -> np.ndarray:
        index = [robot] + [self.n + v for v in tour]
        return self.dist[np.ix_(index, index)]

    def length(self, robot: int, tour: list[int]) -> float:
        return open_path_length(np.arange(1, len(tour) + 1), self._matrix(robot, tour)) if tour else 0.0

    def lengths(self) -> list[float]:
        return [self.length(i, t) for i, t in enumerate(self.tours)]

    def order(self, robot: int, group: list[int]) -> list[int]:
        """Nearest neighbour from the robot's start, then 2-opt and Or-opt."""
        if len(group) < 2:
            return list(group)
        m = self._matrix(robot, group)
        o = or_opt(two_opt(nearest_neighbour_order(m), m), m)
        return [group[i - 1] for i in o]

    # ------------------------------------------------------------------ splitting
    def split(self, rng: np.random.Generator, restarts: int, rounds: int) -> None:
        k = len(self.viewpoints)
        if self.n == 1 or k == 0:
            return  # the oracle's own tour (robot 0, the oracle's order)
        candidates = [[list(range(k))] + [[] for _ in range(self.n - 1)]]
        vv = self.dist[self.n :, self.n :]
        for _ in range(restarts):
            groups = _k_medoids(vv, min(self.n, k), rng)
            candidates.append(self._give(groups))
        best, best_key = None, None
        for tours in candidates:
            tours = [self.order(i, t) if i or t != list(range(k)) else t for i, t in enumerate(tours)]
            tours = self._rebalance(tours, rounds)
            lengths = [self.length(i, t) for i, t in enumerate(tours)]
            key = (max(lengths), sum(lengths))
            if best_key is None or key < best_key:
                best, best_key = tours, key
        self.tours = best

    def _give(self, groups: list[list[int]]) -> list[list[int]]:
        """Groups to robots: the assignment with the shortest longest tour (all of them for up to
        six robots, else the least total)."""
        groups = groups + [[] for _ in range(self.n - len(groups))]
        cost = np.array([[self.length(i, self.order(i, g)) for g in groups] for i in range(self.n)])
        if self.n <= 6:
            perm = min(itertools.permutations(range(self.n)),
                       key=lambda p: (max(cost[i, p[i]] for i in range(self.n)), sum(cost[i, p[i]] for i in range(self.n))))
        else:
            _, perm = linear_sum_assignment(cost)
        return [list(groups[perm[i]]) for i in range(self.n)]

    def _rebalance(self, tours: list[list[int]], rounds: int) -> list[list[int]]:
        """Move one viewpoint at a time from the longest tour to its cheapest place in another
        tour while that shortens the longest (then re-order both tours)."""
        tours = [list(t) for t in tours]
        lengths = [self.length(i, t) for i, t in enumerate(tours)]
        for _ in range(rounds):
            worst = int(np.argmax(lengths))
            best = None
            for p, v in enumerate(tours[worst]):
                rest = tours[worst][:p] + tours[worst][p + 1 :]
                shorter = self.length(worst, rest)
                for j in range(self.n):
                    if j == worst:
                        continue
                    place, added = self._cheapest_insertion(j, tours[j], v)
                    new_max = max(shorter, lengths[j] + added, max((lengths[m] for m in range(self.n)
                                                                    if m not in (worst, j)), default=0.0))
                    if new_max < lengths[worst] - 1e-9 and (best is None or new_max < best[0] - 1e-9):
                        best = (new_max, p, j, place)
            if best is None:
                break
            _, p, j, place = best
            v = tours[worst].pop(p)
            tours[j].insert(place, v)
            tours[worst], tours[j] = self.order(worst, tours[worst]), self.order(j, tours[j])
            for i in (worst, j):
                lengths[i] = self.length(i, tours[i])
        return tours

    def _cheapest_insertion(self, robot: int, tour: list[int], v: int) -> tuple[int, float]:
        """(position, added length) of the cheapest place for viewpoint v in an open tour."""
        path = np.array([robot] + [self.n + u for u in tour])
        x, d = self.n + v, self.dist
        added = np.append(d[path[:-1], x] + d[x, path[1:]] - d[path[:-1], path[1:]], d[path[-1], x])  # last: open end
        i = int(np.argmin(added))
        return i, float(added[i])

    # ------------------------------------------------------------------ coverage over time
    def trace(self) -> list[tuple[float, float, float]]:
        """(time, total path, explored rate): the start scans at time 0, then each viewpoint's
        scan when its robot arrives (robots at unit speed from time 0, each stops at its end)."""
        events = []
        for i, tour in enumerate(self.tours):
            m = self._matrix(i, tour)
            t = np.cumsum(m[np.arange(len(tour)), np.arange(1, len(tour) + 1)]) if tour else np.zeros(0)
            events += [(float(time_), i, v) for time_, v in zip(t, tour)]
        events.sort()
        lengths = self.lengths()
        covered = np.unique(np.concatenate([self.sees[i] for i in range(self.n)]))
        out = [(0.0, 0.0, len(covered) / self.n_free)]
        for t, _, v in events:
            covered = np.union1d(covered, self.sees[self.n + v])
            out.append((t, float(sum(min(t, L) for L in lengths)), len(covered) / self.n_free))
        return out

    def time_to(self, rate: float) -> tuple[float, float] | None:
        """(time, total path) when the explored rate first reaches ``rate``, or None."""
        for t, total, explored in self.trace():
            if explored >= rate - 1e-12:
                return (t, total)
        return None

    @property
    def coverage(self) -> float:
        return self.trace()[-1][2]

    @property
    def revealed(self) -> int:
        """Distinct map cells revealed by every scan of the split (the starts' and viewpoints')."""
        used = list(range(self.n)) + [self.n + v for t in self.tours for v in t]
        return len(np.unique(np.concatenate([self.reveals[i] for i in used])))


def _k_medoids(dist: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 30) -> list[list[int]]:
    """Groups of the points (by index) around k medoids on the distance matrix: k-means++
    seeding from ``rng``, then alternate nearest-medoid groups and each group's medoid."""
    n = len(dist)
    medoids = [int(rng.integers(n))]
    while len(medoids) < k:
        d = dist[:, medoids].min(axis=1)
        weights = np.where(np.isfinite(d), d, 0.0) ** 2
        if weights.sum() <= 0:
            rest = [i for i in range(n) if i not in medoids]
            medoids.append(int(rng.choice(rest)))
        else:
            medoids.append(int(rng.choice(n, p=weights / weights.sum())))
    for _ in range(iterations):
        label = np.argmin(dist[:, medoids], axis=1)
        new = []
        for g in range(k):
            members = np.flatnonzero(label == g)
            if not len(members):
                new.append(medoids[g])
                continue
            new.append(int(members[np.argmin(dist[np.ix_(members, members)].sum(axis=1))]))
        if new == medoids:
            break
        medoids = new
    label = np.argmin(dist[:, medoids], axis=1)
    return [np.flatnonzero(label == g).tolist() for g in range(k)]

