"""The oracle's set-cover problem on one map, start and sensor: candidate viewpoints, what each one
sees of the start's free component on the true map (a sparse coverage matrix), the true free-space
graph, and the plain greedy cover (:mod:`.oracle`, steps 1 and 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from envs import BeamSensor, GridMap
from envs.planning import free_space_graph
from envs.world import TruthVisibility, truth_visibility

from .base import Cell
from .oracle_tours import EPS


@dataclass
class CoverProblem:
    """Everything a tour needs on one map, start and sensor (built once, shared by coverages)."""

    start: Cell
    n_free: int  # free cells of the start's component
    candidates: np.ndarray  # (N, 2) candidate viewpoints: subgrid cells, then the extra cells
    cover: csr_matrix  # (N, n_free) 1.0 where candidate n sees component cell f
    cover_t: csr_matrix  # its transpose (n_free, N)
    start_cover: np.ndarray  # (n_free,) bool: seen by the start scan
    revealed_cells: list[np.ndarray]  # per origin (start first, then candidates): revealed map cells
    graph: csr_matrix  # true free-space graph (as in distance_field)
    width: int  # map width, for flat cell indices

    def cells_of(self, candidate: int) -> np.ndarray:
        """Component cells a candidate sees."""
        lo, hi = self.cover.indptr[candidate], self.cover.indptr[candidate + 1]
        return self.cover.indices[lo:hi]

    def seen_by(self, cells: np.ndarray) -> np.ndarray:
        """(N,) how many of the given (distinct) component cells each candidate sees."""
        indptr = self.cover_t.indptr
        starts, stops = indptr[cells], indptr[np.asarray(cells) + 1]
        sizes = stops - starts
        total = int(sizes.sum())
        if total == 0:
            return np.zeros(len(self.candidates), dtype=np.int64)
        # gather the concatenated index ranges starts[i]:stops[i] without a Python loop
        offsets = np.repeat(starts - np.cumsum(sizes) + sizes, sizes) + np.arange(total)
        return np.bincount(self.cover_t.indices[offsets], minlength=len(self.candidates))


def _scan_rows(vis: TruthVisibility, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, R) padded flat indices of the reveal offsets around each cell, and which of them a
    scan from that cell reveals on the true map (cached per cell, shared with the worlds)."""
    origins = vis.flat_index(cells)
    return origins[:, None] + vis.offsets[None, :], vis.visible(origins)


def build_problem(
    grid_map: GridMap,
    start: Cell,
    sensor: BeamSensor,
    stride: int = 3,
    extra_cells: np.ndarray | None = None,
    visibility: TruthVisibility | None = None,
) -> CoverProblem:
    """Candidates, their coverage of the start's component, and the true free-space graph.

    Candidates, in index order: the component's cells on the stride subgrid (row-major), then
    ``extra_cells`` (component cells only, row-major, not already candidates), then every
    component cell that neither the start nor an earlier candidate sees.
    """
    if stride < 1:
        raise ValueError(f"oracle: stride must be >= 1, got {stride}")
    start = grid_map.check_start(start)
    h, w = grid_map.shape
    vis = visibility if visibility is not None else truth_visibility(grid_map, sensor)
    pad = vis.pad

    component = grid_map.component_of(start)
    comp_cells = np.argwhere(component)  # row-major
    n_free = len(comp_cells)
    # padded flat index -> component cell index (-1 elsewhere); interior mask for entropy
    lookup = np.full(len(vis.truth_flat), -1, dtype=np.int64)
    lookup[vis.flat_index(comp_cells)] = np.arange(n_free)
    interior = np.zeros(vis.truth.shape, dtype=bool)
    interior[pad : pad + h, pad : pad + w] = True
    interior_flat = interior.reshape(-1)

    chosen = (comp_cells[:, 0] % stride == 0) & (comp_cells[:, 1] % stride == 0)
    first = comp_cells[chosen]
    if extra_cells is not None and len(extra_cells):
        wanted = np.zeros((h, w), dtype=bool)
        extra_cells = np.asarray(extra_cells, dtype=np.int64).reshape(-1, 2)
        wanted[extra_cells[:, 0], extra_cells[:, 1]] = True
        more = wanted[comp_cells[:, 0], comp_cells[:, 1]] & ~chosen
        first = np.concatenate([first, comp_cells[more]])
    origins = np.concatenate([np.array([start], dtype=np.int64), first])
    flat, visible = _scan_rows(vis, origins)

    seen = np.zeros(n_free, dtype=bool)
    index = lookup[flat]
    seen[index[visible & (index >= 0)]] = True
    unseen = comp_cells[~seen]  # cells nobody sees yet: each sees itself
    if len(unseen):
        flat_x, visible_x = _scan_rows(vis, unseen)
        flat = np.concatenate([flat, flat_x])
        visible = np.concatenate([visible, visible_x])
        index = lookup[flat]

    hits = visible & (index >= 0)
    rows, cols = np.nonzero(hits[1:])
    candidates = np.concatenate([first, unseen]).astype(np.int64)
    cover = csr_matrix(
        (np.ones(len(rows), dtype=np.float32), (rows, index[1:][rows, cols])), shape=(len(candidates), n_free)
    )
    start_cover = np.zeros(n_free, dtype=bool)
    start_cover[index[0][hits[0]]] = True
    revealed_cells = [f[v & interior_flat[f]] for f, v in zip(flat, visible)]
    return CoverProblem(
        start=start,
        n_free=n_free,
        candidates=candidates,
        cover=cover,
        cover_t=cover.T.tocsr(),
        start_cover=start_cover,
        revealed_cells=revealed_cells,
        graph=free_space_graph(np.asarray(grid_map.free)),
        width=w,
    )


def needed_cells(coverage: float, n_free: int) -> int:
    """Component cells a tour of that coverage must see."""
    return n_free if coverage >= 1.0 - EPS else math.ceil(coverage * n_free - EPS)


def greedy_cover(problem: CoverProblem, coverage: float) -> list[int]:
    """Plain greedy set cover: candidate indices in pick order, most new cells first (ties:
    lowest index), until ``coverage`` is reached or no candidate adds anything."""
    need = needed_cells(coverage, problem.n_free)
    covered = problem.start_cover.copy()
    n_covered = int(covered.sum())
    gains = problem.seen_by(np.flatnonzero(~covered))
    chosen: list[int] = []
    while n_covered < need:
        best = int(np.argmax(gains))
        if gains[best] < 0.5:
            break  # nothing more can be covered
        new = problem.cells_of(best)
        new = new[~covered[new]]
        covered[new] = True
        n_covered += len(new)
        gains -= problem.seen_by(new)
        chosen.append(best)
    return chosen
