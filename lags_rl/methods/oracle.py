"""Oracle: a known-map reference tour (not an explorer).

It answers, on the TRUE map: how short can an open tour from the start be whose scans (at the
start and at the tour's viewpoints only, not along the paths between them) see a target share
of the start's 4-connected free component (the denominator of ``ExplorationWorld.explored_rate``)?
The evaluation compares every explorer's path length to it.

1. Candidate viewpoints: the component's cells on the ``stride x stride`` subgrid (rows and
   columns divisible by ``stride``), plus every component cell that neither the start nor a
   subgrid cell sees (it sees itself, so full coverage is always reachable). One vectorised
   :meth:`BeamSensor.visibility` call gives what each one sees on the true map, kept as a sparse
   (candidates x component cells) coverage matrix.
2. Constructions, all deterministic:

   * the plain pipeline: greedy set cover (most newly covered cells first, ties: lowest index,
     until ``ceil(coverage * n_free)`` cells are seen or nothing more can be), nearest-neighbour
     order from the start, best-improvement 2-opt (open path, start fixed);
   * cost-aware insertion: add the candidate with the most new cells per unit of cheapest
     insertion cost into the current tour (plus an offset ``lam``), one tour per ``lam``.

   Distances are true-map shortest paths (multi-source Dijkstra on
   :func:`~envs.planning.free_space_graph`, the graph of :func:`~envs.planning.distance_field`).
3. Local search on each construction (every move strictly shortens the tour): 2-opt, Or-opt,
   dropping redundant viewpoints, merging two consecutive viewpoints into one candidate and
   relocating a viewpoint to a cheaper candidate, all while keeping the target coverage
   (vectorised over the candidates). The shortest tour is then refined once more with every
   cell near its viewpoints as an extra candidate.
4. :meth:`Oracle.tours` computes several coverages on one problem and lets a lower coverage use
   the prefix of a higher-coverage tour when that is shorter, so the 0.95 tour is never longer
   than the 1.0 tour.

Cost: one Dijkstra over the whole map per point a construction or a move visits (hundreds to
thousands of them), so the time grows with the square of the start component's free cells. A
budget keeps it bounded: ``max_cells`` (default :data:`MAX_CELLS`, :data:`PLAIN_MAX_CELLS` for
``oracle-plain``; ``--methods oracle:max_cells=N``, 0 = no limit) refuses a larger component
at once with :class:`OracleBudgetError`, one line naming the map, its size and the option.

The set-cover problem (step 1 and the greedy cover) is :mod:`.oracle_problem`, the tour orders
(nearest neighbour, 2-opt, Or-opt) :mod:`.oracle_tours`; this module holds the solver and the method.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import dijkstra

from envs import BeamSensor, GridMap
from envs.world import truth_visibility

from .base import ONE_ROBOT, Cell, EpisodeResult, EpisodeSettings, register_method
from .oracle_problem import CoverProblem, build_problem, greedy_cover, needed_cells
from .oracle_tours import EPS, cheapest_update, nearest_neighbour_order, open_path_length, or_opt, tour_cells, two_opt
_DIJKSTRA_BATCH = 32  # sources per Dijkstra call (bounds its (sources x H x W) output)


@dataclass
class Tour:
    """One oracle tour from the start (the start itself is not among the viewpoints)."""

    viewpoints: np.ndarray  # (K, 2) int, in visiting order
    length: float  # true-map shortest-path length start -> v1 -> ... -> vK (open, no return)
    coverage: float  # share of the start component's free cells seen by the scans at start + viewpoints
    trace: list[tuple[float, float]]  # (cumulative length, coverage), from (0.0, start scan coverage)
    nn_length: float = math.nan  # nearest-neighbour order of the same viewpoints, before 2-opt
    revealed: int = 0  # distinct map cells (free or wall) revealed by all scans (H0 - H after them)
    candidate_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)


# ---------------------------------------------------------------------- the budget
MAX_CELLS = 50_000  # default budget of ``oracle``: free cells in the start's component
PLAIN_MAX_CELLS = 160_000  # default budget of ``oracle-plain`` (cheaper: no local search)


class OracleBudgetError(ValueError):
    """The start's free component is larger than the oracle's ``max_cells`` budget."""


def check_budget(grid_map: GridMap, start: Cell, max_cells: int, method: str) -> int:
    """The size of the start's free component; OracleBudgetError (one line naming the map, the
    size, the budget and how to raise it) when it is above ``max_cells`` (0 = no limit). The
    oracle's time grows with the square of that size (docs/limits.md)."""
    n = int(np.count_nonzero(grid_map.component_of(start)))
    if max_cells < 0:
        raise ValueError(f"{method}: max_cells must be >= 0 (0 = no limit), got {max_cells}")
    if max_cells and n > max_cells:
        raise OracleBudgetError(
            f"{grid_map.label}: the start's free component has {n:,} cells, above the {method} budget of "
            f"max_cells={max_cells:,} (its time grows with the square of the cells); raise it with "
            f"--methods {method}:max_cells={n} (0 = no limit)"
        )
    return n


class _Solver:
    """Tours over one problem: true-map distance rows (cached per point) and local search.

    A tour is a list of candidate indices in visiting order; the start is implicit in front.
    ``count[f]`` is how many of the tour's scans (start included) see component cell ``f``.
    """

    def __init__(self, problem: CoverProblem, two_opt_rounds: int) -> None:
        self.p = problem
        self.two_opt_rounds = two_opt_rounds
        w = problem.width
        self.cand_flat = problem.candidates[:, 0] * w + problem.candidates[:, 1]
        self.start_flat = problem.start[0] * w + problem.start[1]
        self._rows: dict[int, np.ndarray] = {}  # candidate index (-1 = start) -> (N + 1,) distances
        self.ensure_rows([-1])

    # ------------------------------------------------------------------ distances
    def ensure_rows(self, keys) -> None:
        """Distances from each point to every candidate and (last entry) to the start. Only
        these rows are kept, not whole distance fields (memory ~ points x candidates); the
        Dijkstra runs for up to ``_DIJKSTRA_BATCH`` sources at a time."""
        missing = sorted({int(k) for k in keys} - self._rows.keys())
        flats = np.array([self.start_flat if k < 0 else int(self.cand_flat[k]) for k in missing], dtype=np.int64)
        for lo in range(0, len(missing), _DIJKSTRA_BATCH):
            fields = dijkstra(self.p.graph, directed=True, indices=flats[lo : lo + _DIJKSTRA_BATCH])
            for k, row in zip(missing[lo : lo + _DIJKSTRA_BATCH], fields.reshape(-1, fields.shape[-1])):
                self._rows[k] = np.concatenate([row[self.cand_flat], row[[self.start_flat]]])  # [-1] = start

    def row(self, key: int) -> np.ndarray:
        self.ensure_rows([key])
        return self._rows[key]

    def matrix(self, tour: list[int]) -> np.ndarray:
        """(K + 1, K + 1) distances between the start (index 0) and the tour's points."""
        keys = [-1] + list(tour)
        self.ensure_rows(keys)
        m = np.array([self._rows[k][keys] for k in keys])  # row[-1] is the start's column
        return np.minimum(m, m.T)  # the graph is symmetric; make it exactly so

    def length(self, tour: list[int]) -> float:
        return open_path_length(np.arange(1, len(tour) + 1), self.matrix(tour))

    # ------------------------------------------------------------------ coverage
    def counts(self, tour: list[int]) -> np.ndarray:
        count = self.p.start_cover.astype(np.int64)
        for k in tour:
            count[self.p.cells_of(k)] += 1
        return count

    # ------------------------------------------------------------------ constructions
    def nn_two_opt(self, chosen: list[int]) -> tuple[list[int], float]:
        """Nearest-neighbour order from the start, then 2-opt; returns (tour, NN length)."""
        dist = self.matrix(chosen)
        nn = nearest_neighbour_order(dist)
        order = two_opt(nn, dist, self.two_opt_rounds)
        return [chosen[i - 1] for i in order], open_path_length(nn, dist)

    def insertion_greedy(self, need: int, lam: float) -> list[int]:
        """Cost-aware greedy: add the candidate with the most new cells per unit of cheapest
        insertion cost (+ ``lam``) into the current open tour, at that cheapest position."""
        p = self.p
        covered = p.start_cover.copy()
        n_covered = int(covered.sum())
        gains = p.seen_by(np.flatnonzero(~covered))
        tour: list[int] = []
        # insert[i] (i < K): cost of visiting each candidate between tour points i and i + 1;
        # insert[K]: after the last point. position / cost: each candidate's cheapest row (first
        # on ties). Inserting a point replaces one row by two, so both are updated in O(N).
        insert = [self._rows[-1][:-1]]
        position = np.zeros(len(p.candidates), dtype=np.int64)
        cost = insert[0]
        while n_covered < need:
            useful = gains > 0.5
            if not useful.any():
                break
            score = np.where(useful, gains / (np.maximum(cost, 0.0) + lam), -np.inf)
            best = int(np.argmax(score))
            at = int(position[best])  # insert after tour point `at` (0 = start)
            points = [-1] + tour
            new_row = self.row(best)[:-1]
            before = self._rows[points[at]]
            rows = [(before[:-1] + new_row) - before[best]]
            if at < len(tour):  # between two points: the edge best -> next point
                rows.append((new_row + self._rows[points[at + 1]][:-1]) - self._rows[best][points[at + 1]])
            else:  # appended at the open end
                rows.append(new_row)
            tour.insert(at, best)
            insert[at : at + 1] = rows
            position, cost = cheapest_update(insert, position, cost, at)
            new = p.cells_of(best)
            new = new[~covered[new]]
            covered[new] = True
            n_covered += len(new)
            gains -= p.seen_by(new)
        return tour

    # ------------------------------------------------------------------ local search
    def improve(self, tour: list[int], need: int, rounds: int = 20) -> list[int]:
        """Rounds of 2-opt, Or-opt, dropping, merging and relocating viewpoints, all keeping the
        target coverage, until a round changes nothing. No move lengthens the tour; each one
        shortens it or drops a viewpoint."""
        tour = list(tour)
        count = self.counts(tour)
        for _ in range(rounds):
            changed = False
            dist = self.matrix(tour)
            order = two_opt(np.arange(1, len(tour) + 1), dist, self.two_opt_rounds)
            order = or_opt(order, dist, self.two_opt_rounds)
            if not np.array_equal(order, np.arange(1, len(tour) + 1)):
                tour = [tour[i - 1] for i in order]
                changed = True
            changed |= self._prune(tour, count, need)
            changed |= self._merge(tour, count, need)
            changed |= self._relocate(tour, count, need)
            if not changed:
                break
        return tour

    def _neighbours(self, tour: list[int], i: int) -> tuple[int, int | None]:
        return (tour[i - 1] if i > 0 else -1), (tour[i + 1] if i + 1 < len(tour) else None)

    def _prune(self, tour: list[int], count: np.ndarray, need: int) -> bool:
        """Remove, one at a time, the viewpoint whose removal saves most and keeps the target
        (also when it saves nothing: fewer viewpoints, same length)."""
        changed = False
        while tour:
            total = int((count > 0).sum())
            target = min(need, total)
            best, best_saving = -1, -EPS  # a removal never lengthens the tour (triangle inequality)
            for i, v in enumerate(tour):
                lost = int((count[self.p.cells_of(v)] == 1).sum())
                if total - lost < target:
                    continue
                a, b = self._neighbours(tour, i)
                ra = self._rows[a]
                saving = ra[v] if b is None else ra[v] + self._rows[b][v] - ra[b]
                if saving > best_saving:
                    best, best_saving = i, saving
            if best < 0:
                break
            count[self.p.cells_of(tour.pop(best))] -= 1
            changed = True
        return changed

    def _merge(self, tour: list[int], count: np.ndarray, need: int) -> bool:
        """Replace two consecutive viewpoints by one cheaper candidate that keeps the target."""
        return self._replace(tour, count, need, span=2)

    def _relocate(self, tour: list[int], count: np.ndarray, need: int) -> bool:
        """Replace each viewpoint by a cheaper candidate that keeps the target."""
        return self._replace(tour, count, need, span=1)

    def _replace(self, tour: list[int], count: np.ndarray, need: int, span: int) -> bool:
        """Replace each run of ``span`` consecutive viewpoints by the one candidate cheapest to
        visit between the run's outer neighbours whose scan keeps the target coverage.

        Feasibility is vectorised over all candidates: with ``base[x]`` = cells nobody sees that
        ``x`` sees, a replacement ``x`` sees ``base[x] + seen_by(lost)[x]`` new cells, where
        ``lost`` are the cells only the run saw."""
        p = self.p
        changed = False
        uncovered = np.flatnonzero(count == 0)
        base = p.seen_by(uncovered)
        n_covered = p.n_free - len(uncovered)
        i = 0
        while i + span <= len(tour):
            group = tour[i : i + span]
            for v in group:
                count[p.cells_of(v)] -= 1
            cells = np.concatenate([p.cells_of(v) for v in group])
            lost = np.unique(cells[count[cells] == 0])
            n_others = n_covered - len(lost)
            target = min(need, n_covered)
            a = tour[i - 1] if i > 0 else -1
            b = tour[i + span] if i + span < len(tour) else None
            cost = self._rows[a][:-1] + (0.0 if b is None else self._rows[b][:-1])
            if n_others < target:
                cost = np.where(n_others + base + p.seen_by(lost) >= target, cost, np.inf)
            cost[tour] = np.inf  # a viewpoint already on the tour: that is a removal (_prune)
            x = int(np.argmin(cost))
            current = self._rows[a][group[0]] + (0.0 if b is None else self._rows[b][group[-1]])
            current += sum(self._rows[g][h] for g, h in itertools.pairwise(group))
            if cost[x] < current - EPS:
                tour[i : i + span] = [x]
                self.ensure_rows([x])
                count[p.cells_of(x)] += 1
                changed = True
                uncovered = np.flatnonzero(count == 0)
                base = p.seen_by(uncovered)
                n_covered = p.n_free - len(uncovered)
            else:
                for v in group:
                    count[p.cells_of(v)] += 1
            i += 1
        return changed

    # ------------------------------------------------------------------ output
    def make_tour(self, tour: list[int], nn_length: float) -> Tour:
        p = self.p
        dist = self.matrix(tour)
        covered = p.start_cover.copy()
        trace = [(0.0, float(covered.sum()) / p.n_free)]
        travelled = 0.0
        for step, k in enumerate(tour, start=1):
            travelled += float(dist[step - 1, step])
            covered[p.cells_of(k)] = True
            trace.append((travelled, float(covered.sum()) / p.n_free))
        index = np.array(tour, dtype=np.int64)
        return Tour(
            viewpoints=p.candidates[index].reshape(-1, 2),
            length=open_path_length(np.arange(1, len(tour) + 1), dist),
            coverage=trace[-1][1],
            trace=trace,
            nn_length=nn_length,
            revealed=_revealed(p, index),
            candidate_index=index,
        )


def _revealed(problem: CoverProblem, index: np.ndarray) -> int:
    """Distinct map cells revealed by the scans at the start and at the given candidates."""
    scans = [problem.revealed_cells[0]] + [problem.revealed_cells[1 + int(k)] for k in index]
    return len(np.unique(np.concatenate(scans)))


def _prefix(solver: _Solver, tour: Tour, coverage: float) -> Tour | None:
    """The shortest prefix of ``tour`` (made by ``solver``) whose scans reach ``coverage``."""
    n_free = solver.p.n_free
    need = needed_cells(coverage, n_free)
    for k, (_, rate) in enumerate(tour.trace):
        if round(rate * n_free) >= need:
            return solver.make_tour(list(tour.candidate_index[:k]), nn_length=math.nan)
    return None


def _finish(solver: _Solver, tour: list[int]) -> Tour:
    """The tour, or nearest neighbour + 2-opt over its viewpoints if that is shorter; the
    nearest-neighbour length is kept, so ``length <= nn_length`` always."""
    again, nn_length = solver.nn_two_opt(tour)
    if solver.length(again) < solver.length(tour) - EPS:
        tour = again
    return solver.make_tour(tour, nn_length)


def _solve(solver: _Solver, coverage: float, lambdas, local_search: bool) -> Tour:
    """The shortest of several constructions for one coverage, each improved by local search:

    * the plain pipeline: greedy set cover -> nearest neighbour -> 2-opt;
    * cost-aware insertion greedy, one per ``lam`` in ``lambdas`` (cells).
    """
    need = needed_cells(coverage, solver.p.n_free)
    tours = [solver.nn_two_opt(greedy_cover(solver.p, coverage))[0]]
    tours += [solver.insertion_greedy(need, float(lam)) for lam in lambdas]
    if local_search:
        tours = [solver.improve(t, need) for t in tours]
    lengths = [solver.length(t) for t in tours]
    return _finish(solver, tours[int(np.argmin(lengths))])


def _window(cells: np.ndarray, half: int, shape: tuple[int, int]) -> np.ndarray:
    """Every cell within Chebyshev distance ``half`` of the given cells, clipped to the map."""
    steps = np.arange(-half, half + 1)
    d_row, d_col = np.meshgrid(steps, steps, indexing="ij")
    near = (cells[:, None, :] + np.stack([d_row.ravel(), d_col.ravel()], axis=1)[None]).reshape(-1, 2)
    inside = (near[:, 0] >= 0) & (near[:, 0] < shape[0]) & (near[:, 1] >= 0) & (near[:, 1] < shape[1])
    return np.unique(near[inside], axis=0)


# ---------------------------------------------------------------------- the method
@register_method("oracle")
@dataclass
class Oracle:
    """Known-map reference: short tours whose scans see a share of the free space.

    Beyond the plain pipeline (greedy cover, nearest neighbour, 2-opt; registered on its own as
    ``oracle-plain``, :class:`PlainOracle`) it also tries cost-aware insertion constructions
    (``lambdas``, in sensor radii), improves every tour by local search (2-opt, Or-opt, dropping,
    merging and relocating viewpoints), and refines the best tours ``refine_rounds`` times on
    every cell near their viewpoints. Tours only get shorter through all of this; the plain
    pipeline's tour is among those compared. (The plain tour's scans alone must see the target
    share, so its 1.0 tour can be longer than a nearest-frontier run, which senses along its
    whole path; the improved one is not, on the repo's test maps.)
    """

    team_sizes = ONE_ROBOT  # with more robots: oracle_team.TeamOracle
    coverages: tuple[float, ...] = (0.95, 1.0)  # tours to compute; 1.0 and 0.95 are reported
    stride: int = 3  # candidate viewpoints: component cells on a stride x stride subgrid
    two_opt_rounds: int = 50  # cap on 2-opt improvement passes
    lambdas: tuple[float, ...] = (0.03, 0.125, 1.0)  # cost-aware greedy offsets, x sensor radius
    local_search: bool = True  # 2-opt / Or-opt / drop / merge / relocate after each construction
    refine_rounds: int = 1  # local search again with every cell near the viewpoints as a candidate
    max_cells: int = MAX_CELLS  # refuse a start component of more free cells (OracleBudgetError); 0 = no limit
    last_tours: dict[float, Tour] = field(default_factory=dict, init=False, repr=False, compare=False)

    def tour(self, grid_map: GridMap, start: Cell, sensor: BeamSensor, coverage: float) -> Tour:
        """One tour for one coverage."""
        return self.tours(grid_map, start, sensor, [coverage])[float(coverage)]

    def tours(self, grid_map: GridMap, start: Cell, sensor: BeamSensor, coverages,
              method: str | None = None) -> dict[float, Tour]:
        """Tours for several coverages on one problem. A coverage also tries the prefix of every
        higher-coverage tour that reaches it and keeps the shorter, so tours never get longer
        as the coverage drops. Above the ``max_cells`` budget: OracleBudgetError naming
        ``method`` (default this method's name)."""
        check_budget(grid_map, start, self.max_cells, method or self.name)
        levels = sorted({float(c) for c in coverages}, reverse=True)
        lams = [float(lam) * float(sensor.radius) for lam in self.lambdas]
        vis = truth_visibility(grid_map, sensor)
        coarse = _Solver(build_problem(grid_map, start, sensor, self.stride, visibility=vis), self.two_opt_rounds)
        found = {c: (_solve(coarse, c, lams, self.local_search), coarse) for c in levels}
        for _ in range(self.refine_rounds if self.local_search and self.stride > 1 else 0):
            cells = np.concatenate([t.viewpoints for t, _ in found.values()]).reshape(-1, 2)
            if not len(cells):
                break
            near = _window(cells, self.stride - 1, grid_map.shape)
            problem = build_problem(grid_map, start, sensor, self.stride, extra_cells=near, visibility=vis)
            fine = _Solver(problem, self.two_opt_rounds)
            index = {cell: k for k, cell in enumerate(map(tuple, problem.candidates.tolist()))}
            better = False
            for c, (old, _) in found.items():
                tour = [index[cell] for cell in map(tuple, old.viewpoints.tolist())]
                new = _finish(fine, fine.improve(tour, needed_cells(c, problem.n_free)))
                if new.length < old.length - EPS:
                    found[c], better = (new, fine), True
            if not better:
                break
        out: dict[float, Tour] = {}
        for c in levels:  # highest coverage first
            best = found[c][0]
            for higher in levels:
                if higher <= c:
                    break
                tour, solver = found[higher]
                prefix = _prefix(solver, tour, c)
                if prefix is not None and prefix.length < best.length - EPS:
                    prefix.nn_length = best.nn_length
                    best = prefix
            out[c] = best
        return out

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng=None) -> EpisodeResult:
        """Tours for ``coverages`` (plus 1.0 and ``settings.rho``); reports the 1.0 tour.
        Deterministic: ``rng`` is accepted for the method interface and ignored."""
        tic = time.perf_counter()
        sensor = settings.sensor()
        levels = {float(c) for c in self.coverages} | {1.0}
        rho = next((c for c in sorted(levels) if abs(c - settings.rho) < 1e-9), float(settings.rho))
        levels.add(rho)
        tours = self.tours(grid_map, start, sensor, levels)
        self.last_tours = tours
        full, at_rho = tours[1.0], tours[rho]
        steps = len(full.viewpoints)
        entropy_reduction = float(full.revealed)
        elapsed_ms = 1e3 * (time.perf_counter() - tic)
        return EpisodeResult(
            path_length=full.length,
            explored_rate=full.coverage,
            entropy_reduction=entropy_reduction,
            efficiency=entropy_reduction / full.length if full.length > 0 else 0.0,
            path_length_to_95=at_rho.length if at_rho.coverage >= settings.rho - EPS else None,
            steps=steps,
            stop_reason="terminal",
            decision_ms=elapsed_ms / max(steps, 1),
            targets=[(int(r), int(c)) for r, c in full.viewpoints],
            trace=list(full.trace),
            driven_cells=tour_cells(grid_map, start, full.viewpoints),
        )


@register_method("oracle-plain")
@dataclass
class PlainOracle(Oracle):
    """Only the plain pipeline: greedy set cover, nearest-neighbour order, 2-opt."""

    lambdas: tuple[float, ...] = ()
    local_search: bool = False
    refine_rounds: int = 0
    max_cells: int = PLAIN_MAX_CELLS
