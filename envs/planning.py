"""Navigation on the belief map: shortest paths, clearance and frontiers.

The robot moves on known-free cells, 8-connected, without cutting corners (a diagonal step
needs both cells it passes between to be free too); a straight step costs 1, a diagonal
sqrt(2). The paper's A* path lengths are the distances of this graph; we get all of them from
the robot in one Dijkstra call (``scipy.sparse.csgraph.dijkstra``), since candidate scoring needs
the distance to every candidate anyway.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

SQRT2 = float(np.sqrt(2.0))
# (d_row, d_col) of the 8 moves; the first four are straight
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)])


@dataclass(frozen=True)
class GridGraph:
    """Every potential 8-connected edge of an H x W grid, sorted by source cell (CSR order)."""

    shape: tuple[int, int]
    indptr: np.ndarray  # (H * W + 1,) int32 CSR row pointers over ``source``
    source: np.ndarray  # (E,) flat index of the edge's first cell
    target: np.ndarray  # (E,) int32 flat index of its second cell
    corner_a: np.ndarray  # (E,) the two cells a diagonal step passes between (= target if straight)
    corner_b: np.ndarray
    weight: np.ndarray  # (E,) 1 or sqrt(2)


@cache
def grid_graph(shape: tuple[int, int]) -> GridGraph:
    """The edge list of an H x W grid, built once per shape."""
    h, w = shape
    rows, cols = np.divmod(np.arange(h * w), w)
    parts = []
    for d_row, d_col in MOVES:
        r2, c2 = rows + d_row, cols + d_col
        ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        src = np.flatnonzero(ok)
        dst = r2[ok] * w + c2[ok]
        if d_row and d_col:
            a = rows[ok] * w + c2[ok]  # same row, new column
            b = r2[ok] * w + cols[ok]  # new row, same column
            weight = SQRT2
        else:
            a = b = dst
            weight = 1.0
        parts.append((src, dst, a, b, np.full(len(src), weight)))
    src, dst, a, b, weight = (np.concatenate(x) for x in zip(*parts))
    order = np.argsort(src, kind="stable")
    indptr = np.zeros(h * w + 1, dtype=np.int32)
    np.cumsum(np.bincount(src, minlength=h * w), out=indptr[1:])
    return GridGraph(
        (h, w), indptr, src[order], dst[order].astype(np.int32), a[order], b[order], weight[order]
    )


def free_space_graph(free: np.ndarray) -> csr_matrix:
    """Sparse graph of the moves allowed between the cells of a boolean free-space grid.

    The sparsity pattern is the full grid's (built once per shape); a move that is not allowed
    gets weight inf, which Dijkstra never relaxes. This is faster than rebuilding the pattern.
    """
    graph = grid_graph(free.shape)
    flat = free.ravel()
    allowed = flat[graph.source] & flat[graph.target] & flat[graph.corner_a] & flat[graph.corner_b]
    weights = np.where(allowed, graph.weight, np.inf)
    return csr_matrix((weights, graph.target, graph.indptr), shape=(flat.size, flat.size))


@dataclass(frozen=True)
class DistanceField:
    """Shortest path lengths from one source cell to every cell (inf where unreachable)."""

    source: tuple[int, int]
    distances: np.ndarray  # (H, W) float
    predecessors: np.ndarray  # (H * W,) int, -9999 where none

    def path_to(self, target: tuple[int, int]) -> np.ndarray:
        """(K, 2) cells from the source to ``target``, both included.

        Raises ValueError if the target is unreachable.
        """
        h, w = self.distances.shape
        r, c = int(target[0]), int(target[1])
        if not (0 <= r < h and 0 <= c < w) or not np.isfinite(self.distances[r, c]):
            raise ValueError(f"target {(r, c)} is not reachable from {self.source} over known-free cells")
        node, start = r * w + c, self.source[0] * w + self.source[1]
        cells = [node]
        while node != start:  # walks one path, not the grid: at most a few hundred steps
            node = int(self.predecessors[node])
            cells.append(node)
        rows, cols = np.divmod(np.array(cells[::-1]), w)
        return np.stack([rows, cols], axis=1)


def distance_field(free: np.ndarray, source: tuple[int, int]) -> DistanceField:
    """All shortest path lengths from ``source`` over the free cells (one Dijkstra call)."""
    h, w = free.shape
    r, c = int(source[0]), int(source[1])
    if not free[r, c]:
        raise ValueError(f"source {(r, c)} is not a free cell")
    dist, pred = dijkstra(free_space_graph(free), directed=True, indices=r * w + c, return_predecessors=True)
    return DistanceField((r, c), dist.reshape(h, w), pred)


def path_length(path: np.ndarray) -> float:
    """Sum of the step lengths (1 or sqrt(2)) of a cell path."""
    steps = np.abs(np.diff(path, axis=0))
    diagonal = (steps == 1).all(axis=1)
    return float(np.count_nonzero(~diagonal) + SQRT2 * np.count_nonzero(diagonal))


def clearance(occupied: np.ndarray) -> np.ndarray:
    """Euclidean distance (in cells, centre to centre) from every cell to the nearest occupied one.

    Cells outside the grid count as occupied, so a cell on the border has clearance 1.
    """
    padded = np.pad(~occupied, 1, constant_values=False)
    return ndimage.distance_transform_edt(padded)[1:-1, 1:-1]


_FOUR = ndimage.generate_binary_structure(2, 1)
_EIGHT = ndimage.generate_binary_structure(2, 2)


def frontier_mask(belief: np.ndarray, free_value: int = 0, unknown_value: int = -1) -> np.ndarray:
    """Known-free cells with at least one unknown 4-neighbour."""
    unknown = belief == unknown_value
    near_unknown = ndimage.binary_dilation(unknown, structure=_FOUR, border_value=0)
    return (belief == free_value) & near_unknown


@dataclass(frozen=True)
class FrontierClusters:
    """Frontier cells grouped into 8-connected clusters, each with a representative cell."""

    cells: np.ndarray  # (K, 2) frontier cells, row-major order
    labels: np.ndarray  # (K,) cluster index of each cell, 0..J-1
    representatives: np.ndarray  # (J, 2) the cell of each cluster nearest its centroid
    sizes: np.ndarray  # (J,) cells per cluster

    def __len__(self) -> int:
        return len(self.sizes)


def frontier_clusters(mask: np.ndarray) -> FrontierClusters:
    """Cluster a frontier mask (8-connectivity); representative = member nearest the centroid."""
    labels, n = ndimage.label(mask, structure=_EIGHT)
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols] - 1
    if n == 0:
        empty = np.zeros((0, 2), dtype=np.int64)
        return FrontierClusters(empty, np.zeros(0, dtype=np.int64), empty, np.zeros(0, dtype=np.int64))
    sizes = np.bincount(lab, minlength=n)
    centre_r = np.bincount(lab, weights=rows, minlength=n) / sizes
    centre_c = np.bincount(lab, weights=cols, minlength=n) / sizes
    spread = (rows - centre_r[lab]) ** 2 + (cols - centre_c[lab]) ** 2
    order = np.lexsort((spread, lab))  # by cluster, nearest to the centroid first
    first = order[np.searchsorted(lab[order], np.arange(n))]
    cells = np.stack([rows, cols], axis=1)
    return FrontierClusters(cells, lab.astype(np.int64), cells[first], sizes)
