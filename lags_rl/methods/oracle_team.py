"""``mr-oracle``: the known-map lower reference for a team (not an explorer): the single-robot
oracle's viewpoints (:class:`~lags_rl.methods.oracle.Oracle`) split among the robots, one open
tour each from its own start."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import dijkstra

from envs import GridMap
from envs.planning import free_space_graph
from envs.world import truth_visibility

from .base import ANY_TEAM, Cell, EpisodeResult, EpisodeSettings, register_method
from .oracle import MAX_CELLS, Oracle
from .oracle_tours import nearest_neighbour_order, open_path_length, or_opt, tour_cells, two_opt
from .team import as_starts


@register_method("mr-oracle", deprecated="oracle")
@register_method("oracle", team_variant=True)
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
    team_sizes = ANY_TEAM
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

