"""Beam range sensor (paper section 6.2): 360 degrees in 0.5 degree steps, radius 20 cells.

Geometry
--------
Cell ``(r, c)`` is the unit square ``[r, r+1] x [c, c+1]``; the robot sits at the centre of its
cell. Beam ``k`` of ``B`` leaves at angle ``(k + 0.5) * 360 / B`` degrees (the half-step offset
keeps the default 720 beams off the grid's corners; a beam that does pass exactly through a
corner crosses the diagonal cell only, not the two cells touching the corner). A beam
is the segment of length ``radius`` from the robot's cell centre. It crosses cells in order and
stops at the first wall cell it crosses (everything outside the grid is wall). It *reveals*
every cell it crosses up to and including that wall cell, except cells whose centre lies
farther than ``radius`` from the robot's cell centre (out of range).

Ray table
---------
All beams start in the robot's cell and many share their first cells, so the beams are stored
once, as a trie: a node is one cell of one or more beams, its parent the cell before it. The
nodes are numbered level by level (depth 0, 1, 2, ...). A node is reached by a beam iff no
ancestor is a wall, so reachability is one vectorised step per level:
``reached[level] = reached[parent] & ~wall[parent]``. The ``N`` scans of a batch are packed as
the bits of ``uint64`` words, so each level costs ``nodes_in_level * N / 64`` word operations,
and no Python loop runs over beams, cells or scans (only over the ~30 levels).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

UNKNOWN = -1
FREE = 0
OCCUPIED = 1

_ALL_ONES = np.uint64(0xFFFF_FFFF_FFFF_FFFF)


def beam_cells(angle: float, radius: float) -> list[tuple[int, int]]:
    """Cells ``(d_row, d_col)`` crossed by the segment of length ``radius`` from cell (0, 0).

    The segment starts at the cell centre in direction ``(sin angle, cos angle)``. Exact slab
    test against every cell of the bounding box, ordered by entry distance; cells only touched
    at a point, or only at the segment's end, are not crossed.
    """
    d_row, d_col = np.sin(angle), np.cos(angle)
    span = int(np.ceil(radius)) + 1
    rows, cols = np.meshgrid(np.arange(-span, span + 1), np.arange(-span, span + 1), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    t_enter = np.full(rows.shape, -np.inf)
    t_exit = np.full(rows.shape, np.inf)
    for centre, direction in ((rows, d_row), (cols, d_col)):
        lo, hi = centre - 0.5, centre + 0.5
        if abs(direction) < 1e-15:  # parallel to this axis: inside the slab or never
            t_exit = np.where((lo > 0) | (hi < 0), -np.inf, t_exit)
            continue
        t_a, t_b = lo / direction, hi / direction
        t_enter = np.maximum(t_enter, np.minimum(t_a, t_b))
        t_exit = np.minimum(t_exit, np.maximum(t_a, t_b))
    start = np.maximum(t_enter, 0.0)
    stop = np.minimum(t_exit, radius)
    crossed = stop - start > 1e-9
    order = np.argsort(start[crossed], kind="stable")
    return list(zip(rows[crossed][order].tolist(), cols[crossed][order].tolist()))


@dataclass(frozen=True, eq=False)
class RayTable:
    """The beams of a sensor as a level-ordered trie over the cells they cross."""

    cell_offsets: np.ndarray  # (C, 2) int: every cell some beam crosses, (d_row, d_col)
    node_cell: np.ndarray  # (M,) int: the cell (index into cell_offsets) of each trie node
    node_parent: np.ndarray  # (M,) int: parent node (-1 for the root, the robot's cell)
    level_bounds: np.ndarray  # (L + 1,) int: nodes of depth d are level_bounds[d]:level_bounds[d+1]
    reveal_cells: np.ndarray  # (R,) int: the in-range cells, sorted (indices into cell_offsets)
    reveal_nodes: np.ndarray  # (K,) int: nodes of in-range cells, grouped by cell in that order
    reveal_starts: np.ndarray  # (R,) int: start of each cell's group in reveal_nodes

    @property
    def n_nodes(self) -> int:
        return len(self.node_cell)

    @cached_property
    def levels(self) -> list[tuple[slice, np.ndarray]]:
        """(nodes of depth d, their parents) for d = 1, 2, ...: the steps of a ray march."""
        b = self.level_bounds
        return [(slice(lo, hi), self.node_parent[lo:hi]) for lo, hi in zip(b[1:-1], b[2:])]

    @cached_property
    def node_parent_or_root(self) -> np.ndarray:
        return np.maximum(self.node_parent, 0)


@cache
def build_ray_table(radius: float, beams: int) -> RayTable:
    """Insert every beam's cell sequence into a trie and number its nodes level by level."""
    children: list[dict[tuple[int, int], int]] = [{}]
    node_cells: list[tuple[int, int]] = [(0, 0)]
    node_parent: list[int] = [-1]
    node_depth: list[int] = [0]
    for k in range(beams):
        sequence = beam_cells((k + 0.5) * 2.0 * np.pi / beams, radius)
        assert sequence[0] == (0, 0), "a beam starts in the robot's cell"
        node = 0
        for cell in sequence[1:]:
            child = children[node].get(cell)
            if child is None:
                child = len(node_cells)
                children[node][cell] = child
                children.append({})
                node_cells.append(cell)
                node_parent.append(node)
                node_depth.append(node_depth[node] + 1)
            node = child
    depth = np.array(node_depth)
    order = np.argsort(depth, kind="stable")  # level order; parents precede children
    new_index = np.empty_like(order)
    new_index[order] = np.arange(len(order))
    parent = np.array(node_parent)[order]
    parent = np.where(parent >= 0, new_index[np.maximum(parent, 0)], -1)
    offsets = np.array(node_cells, dtype=np.int64)[order]

    cell_offsets, node_cell = np.unique(offsets, axis=0, return_inverse=True)
    node_cell = node_cell.reshape(-1)
    in_range = (cell_offsets**2).sum(axis=1) <= radius**2
    candidates = np.flatnonzero(in_range[node_cell])
    reveal_nodes = candidates[np.argsort(node_cell[candidates], kind="stable")]
    grouped = node_cell[reveal_nodes]
    reveal_starts = np.flatnonzero(np.r_[True, grouped[1:] != grouped[:-1]])
    return RayTable(
        cell_offsets=cell_offsets,
        node_cell=node_cell,
        node_parent=parent,
        level_bounds=np.searchsorted(depth[order], np.arange(depth.max() + 2)),
        reveal_cells=grouped[reveal_starts],
        reveal_nodes=reveal_nodes,
        reveal_starts=reveal_starts,
    )


def _pack_columns(flags: np.ndarray, words: int) -> np.ndarray:
    """(N, K) bool -> (K, words) uint64, scan ``i`` at bit ``i`` (zero-padded to 64 * words)."""
    padded = np.zeros((flags.shape[1], words * 64), dtype=bool)
    padded[:, : flags.shape[0]] = flags.T
    return np.packbits(padded, axis=1).view(np.uint64)


def _unpack_columns(bits: np.ndarray, n: int) -> np.ndarray:
    """Inverse of :func:`_pack_columns`: (K, words) uint64 -> (n, K) bool."""
    return np.unpackbits(bits.view(np.uint8), axis=1, count=n).T.astype(bool)


@dataclass(frozen=True)
class BeamSensor:
    """A 360-degree beam sensor: ``beams`` rays of length ``radius`` cells.

    The sensor works on *padded* grids: :attr:`pad` cells of wall (or known-occupied) on every
    side (:func:`pad_grid`), so every ray stays inside the array. Positions are flat indices
    into the C-ordered padded grid.
    """

    radius: float = 20.0
    beams: int = 720
    chunk: int = 1024  # scans per vectorised batch (bounds the memory of a batch)

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ValueError(f"BeamSensor: radius must be > 0, got {self.radius}")
        if self.beams < 1:
            raise ValueError(f"BeamSensor: beams must be >= 1, got {self.beams}")

    @property
    def table(self) -> RayTable:
        return build_ray_table(float(self.radius), int(self.beams))

    @property
    def pad(self) -> int:
        """Border a padded grid needs so that every ray stays inside it."""
        return int(np.ceil(self.radius)) + 2

    @cached_property
    def max_gain(self) -> int:
        """The most cells one scan can reveal (every in-range cell some beam crosses)."""
        return len(self.table.reveal_cells)

    def reveal_offsets(self, padded_width: int) -> np.ndarray:
        """Flat offsets, in a padded grid of that width, of the cells a scan can reveal."""
        cells = self.table.cell_offsets[self.table.reveal_cells]
        return cells[:, 0] * padded_width + cells[:, 1]

    def _cell_flat_offsets(self, padded_width: int) -> np.ndarray:
        return _flat_offsets(self.table, padded_width)

    def _revealed(self, walls: np.ndarray) -> np.ndarray:
        """(N, C) wall flags per crossed cell -> (N, R) bool: in-range cell revealed by scan i."""
        if len(walls) == 1:
            return self._revealed_one(walls[0])[None, :]
        return _unpack_columns(self._revealed_bits(walls), len(walls))

    def _revealed_one(self, walls: np.ndarray) -> np.ndarray:
        """One scan with plain booleans: for a single scan, packing bits costs more than it saves."""
        table = self.table
        passable = ~walls[table.node_cell]
        through = np.empty_like(passable)
        through[0] = passable[0]
        for nodes, parents in table.levels:
            np.logical_and(through[parents], passable[nodes], out=through[nodes])
        reached = through[table.node_parent_or_root]
        reached[0] = True
        return np.logical_or.reduceat(reached[table.reveal_nodes], table.reveal_starts)

    def _revealed_bits(self, walls: np.ndarray) -> np.ndarray:
        """(N, C) wall flags -> (R, words) uint64: bit i of a cell's words = revealed by scan i."""
        table = self.table
        words = -(-walls.shape[0] // 64)
        passable = ~_pack_columns(walls, words)[table.node_cell]  # (M, words)
        if words == 1:  # one word per node: 1-D fancy indexing is about twice as fast
            passable = passable[:, 0]
        # through[n]: scans whose beam reaches node n and goes on past it (n is no wall)
        through = np.empty_like(passable)
        through[0] = passable[0]
        for nodes, parents in table.levels:
            np.bitwise_and(through[parents], passable[nodes], out=through[nodes])
        reached = through[table.node_parent_or_root]
        reached[0] = _ALL_ONES  # every scan reaches the robot's own cell
        revealed = np.bitwise_or.reduceat(reached[table.reveal_nodes], table.reveal_starts, axis=0)
        return revealed.reshape(len(table.reveal_cells), words)

    def visibility(self, walls_flat: np.ndarray, padded_width: int, origins: np.ndarray) -> np.ndarray:
        """(N, R) bool: which of the :meth:`reveal_offsets` cells a scan from each origin reveals.

        ``walls_flat`` is a flattened padded grid whose truthy entries stop beams.
        """
        origins = np.asarray(origins, dtype=np.int64).reshape(-1)
        out = np.zeros((len(origins), self.max_gain), dtype=bool)
        offsets = self._cell_flat_offsets(padded_width)
        for lo in range(0, len(origins), self.chunk):
            batch = origins[lo : lo + self.chunk]
            walls = walls_flat[batch[:, None] + offsets[None, :]].astype(bool)
            out[lo : lo + len(batch)] = self._revealed(walls)
        return out

    def gain(self, belief_flat: np.ndarray, padded_width: int, origins: np.ndarray) -> np.ndarray:
        """MI gain (paper eq. 5) of a scan from each origin over a flattened padded belief.

        Beams pass through unknown cells and stop at cells known to be occupied. The gain is the
        number of distinct unknown cells the scan would reveal (each unknown cell is one bit,
        eq. 4), so ``H(m) - H(m | x)`` with a scan that finds only free space beyond.
        """
        origins = np.asarray(origins, dtype=np.int64).reshape(-1)
        out = np.zeros(len(origins), dtype=np.int64)
        offsets = self._cell_flat_offsets(padded_width)
        reveal = self.table.reveal_cells
        for lo in range(0, len(origins), self.chunk):
            batch = origins[lo : lo + self.chunk]
            values = belief_flat[batch[:, None] + offsets[None, :]]
            revealed = self._revealed(values == OCCUPIED)
            out[lo : lo + len(batch)] = np.count_nonzero(revealed & (values[:, reveal] == UNKNOWN), axis=1)
        return out


@cache
def _flat_offsets(table: RayTable, padded_width: int) -> np.ndarray:
    """Flat offsets of every cell of the table in a padded grid of that width (memoised)."""
    cells = table.cell_offsets
    return cells[:, 0] * padded_width + cells[:, 1]


def pad_grid(grid: np.ndarray, pad: int, value: int) -> np.ndarray:
    """Copy of ``grid`` with ``pad`` cells of ``value`` on every side."""
    return np.pad(grid, pad, mode="constant", constant_values=value)
