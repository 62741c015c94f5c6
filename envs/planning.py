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
    """The CSR pattern of an H x W grid with 8 edge slots per cell (one per move).

    A slot whose move leaves the grid points back at its own cell; it only ever gets weight
    inf. Keeping one fixed pattern per shape means a new belief only changes the weights.
    """

    shape: tuple[int, int]
    indptr: np.ndarray  # (H * W + 1,) int32: 0, 8, 16, ...
    indices: np.ndarray  # (H * W * 8,) int32: target cell of each slot


@cache
def grid_graph(shape: tuple[int, int]) -> GridGraph:
    """The fixed 8-slot CSR pattern of an H x W grid, built once per shape."""
    h, w = shape
    rows, cols = np.divmod(np.arange(h * w), w)
    targets = np.empty((h * w, len(MOVES)), dtype=np.int32)
    for k, (d_row, d_col) in enumerate(MOVES):
        r2, c2 = rows + d_row, cols + d_col
        inside = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        targets[:, k] = np.where(inside, r2 * w + c2, rows * w + cols)
    indptr = np.arange(0, h * w * len(MOVES) + 1, len(MOVES), dtype=np.int32)
    return GridGraph((h, w), indptr, targets.reshape(-1))


_MOVE_COST = np.where(np.abs(MOVES).sum(axis=1) == 2, SQRT2, 1.0)


def allowed_moves(free: np.ndarray) -> np.ndarray:
    """(H, W, 8) bool: the move from each cell is allowed (both ends free, no corner cut)."""
    h, w = free.shape
    padded = np.pad(free, 1, constant_values=False)
    out = np.empty((h, w, len(MOVES)), dtype=bool)
    for k, (d_row, d_col) in enumerate(MOVES):
        ok = free & padded[1 + d_row : 1 + d_row + h, 1 + d_col : 1 + d_col + w]
        if d_row and d_col:  # the two cells the diagonal passes between
            ok &= padded[1 : 1 + h, 1 + d_col : 1 + d_col + w] & padded[1 + d_row : 1 + d_row + h, 1 : 1 + w]
        out[:, :, k] = ok
    return out


def free_space_graph(free: np.ndarray) -> csr_matrix:
    """Sparse graph of the moves allowed between the cells of a boolean free-space grid.

    The sparsity pattern is the full grid's (:func:`grid_graph`); a move that is not allowed
    gets weight inf, which Dijkstra never relaxes. This is faster than building a new pattern.
    """
    graph = grid_graph(free.shape)
    weights = np.where(allowed_moves(free), _MOVE_COST, np.inf).reshape(-1)
    n = free.size
    return csr_matrix((weights, graph.indices, graph.indptr), shape=(n, n))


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


def clearance_at(occupied: np.ndarray, points: np.ndarray) -> np.ndarray:
    """:func:`clearance` at a few (N, 2) cells only, without transforming the whole grid."""
    points = np.asarray(points, dtype=np.int64).reshape(-1, 2)
    h, w = occupied.shape
    rows, cols = points[:, 0], points[:, 1]
    # the nearest cell outside the grid
    best = np.minimum.reduce([rows + 1, cols + 1, h - rows, w - cols]).astype(np.float64) ** 2
    obstacles = np.argwhere(occupied)
    for lo in range(0, len(obstacles), 4096):  # bounded memory: N x 4096 distances at a time
        block = obstacles[lo : lo + 4096]
        d2 = (rows[:, None] - block[None, :, 0]) ** 2 + (cols[:, None] - block[None, :, 1]) ** 2
        best = np.minimum(best, d2.min(axis=1))
    return np.sqrt(best)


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
    flat = np.flatnonzero(labels)  # np.nonzero's row-major order, faster than a 2-D nonzero
    rows, cols = np.divmod(flat, labels.shape[1])
    lab = labels.reshape(-1)[flat] - 1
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
