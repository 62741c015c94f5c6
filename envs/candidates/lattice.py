"""Exact MI on a coarse lattice with local refinement: dense-quality candidates at a fraction of the cost.

The dense source (:mod:`envs.candidates.dense`) evaluates the exact MI gain (eq. 5) at every
safe cell and picks the best spaced ones. Its candidates are as good as BO's but cost
10-24 ms per decision, almost all of it in ``world.mi_gain``. This source evaluates the same
exact MI at far fewer cells, and never twice for one belief:

1. **Coarse lattice.** The safe cells (:func:`~envs.candidates.domain.safe_cells`) are split
   into ``stride`` x ``stride`` blocks of the map; each block with a safe cell contributes one
   representative, the safe cell nearest to the block's centre (ties: the first in row-major
   order). A block, not a fixed lattice point, so that a corridor one safe cell wide still
   has representatives wherever it runs.
2. **Select** the ``n_global`` global and ``n_local`` local candidates among the evaluated
   cells by exactly the rule of the dense source
   (:func:`~envs.candidates.domain.spaced_global_and_local`).
3. **Refine** (``refine_rounds`` times, hill climbing): evaluate every safe cell within
   Chebyshev distance ``refine_radius`` of each chosen candidate that was not refined yet, and
   select again over all evaluated cells. A chosen cell then moves to a better neighbour if it
   has one, and the spacing rule sees the refined values.

The MI of a cell is only ever the exact ``world.mi_gain`` value, kept per world by
:class:`MIMemo` and reused while it provably cannot have changed:

* ``MI(x)`` reads the belief at ``x + o`` for the sensor's ray-table cells ``o`` only
  (:attr:`envs.sensor.RayTable.cell_offsets`, all within ``reach = max |o|``). After the belief
  changes at cells ``C``, the memo keeps ``MI(x)`` wherever ``dist(x, C) > reach``: those
  values are still exact.
* A scan reveals only cells whose centre is within the sensor radius ``R``, so ``MI(x) = 0``
  exactly wherever no unknown cell lies within distance ``R`` of ``x`` (one Euclidean distance
  transform, no ray march).
* ``MI(x)`` never grows during an episode: the belief only changes by revealing unknown cells,
  and a cell revealed free leaves the beams as they were (unknown cells pass beams too) while
  removing an unknown cell from the count, and a cell revealed occupied stops the beams through
  it (a beam reaches a cell iff no cell before it on the beam is occupied), so the set of
  reached cells can only shrink. So a zero, once found, stays exact for the rest of the episode,
  whatever changes near the cell; most cells of an explored area are zeros. (A change that is
  not a reveal, known back to unknown, clears the memo.)

So the values equal ``world.mi_gain`` at the same cells, whatever the memo holds. The source
draws no random numbers (``rng`` is accepted for the source contract): one world state gives one
candidate set. With a team, the robots of one decision share the memo, so after the first robot
the others pay for their own selection only.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..sensor import UNKNOWN
from ..world import ExplorationWorld
from .base import CandidateSet, register_source
from .domain import near_robot, safe_cells, spaced_global_and_local


class MIMemo:
    """Exact MI gains (eq. 5) of one world's cells, kept across belief changes where they are
    provably unchanged (see the module docstring).

    ``values`` (H, W) int64 holds the MI of each cell for the belief of the last
    :meth:`update`, -1 where it is not known yet.
    """

    def __init__(self, world: ExplorationWorld) -> None:
        self.shape = world.map.shape
        offsets = world.sensor.table.cell_offsets
        self.reach = float(np.sqrt((offsets**2).sum(axis=1).max()))
        self.radius = float(world.sensor.radius)
        self.values = np.full(self.shape, -1, dtype=np.int64)
        self.belief = world.belief.array.copy()
        self.version = -1  # no zero mask yet
        self.evaluated = 0  # exact MI evaluations run (ray marches), for diagnostics and tests

    def update(self, world: ExplorationWorld) -> None:
        """Bring the memo to the world's current belief: forget the values a change can have
        touched, and set the exact zeros (no unknown cell within the sensor radius)."""
        if world.belief.version == self.version:
            return
        belief = world.belief.array
        changed = belief != self.belief
        if changed.any():
            if (self.belief[changed] != UNKNOWN).any():  # not a reveal: nothing known is kept
                self.values[:] = -1
            else:  # a zero stays a zero (MI never grows); other values near a change are stale
                touched = ndimage.distance_transform_edt(~changed) <= self.reach
                self.values[touched & (self.values != 0)] = -1
            self.belief = belief.copy()
        unknown = belief == UNKNOWN
        if unknown.any():
            nothing_to_see = ndimage.distance_transform_edt(~unknown) > self.radius
        else:
            nothing_to_see = np.ones(self.shape, dtype=bool)
        self.values[nothing_to_see] = 0
        self.version = world.belief.version

    def gains(self, world: ExplorationWorld, cells: np.ndarray) -> np.ndarray:
        """(N,) exact MI of the (N, 2) cells for the world's current belief; only cells not in
        the memo are ray-marched (one batched ``world.mi_gain`` call)."""
        self.update(world)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        values = self.values[cells[:, 0], cells[:, 1]]
        missing = np.flatnonzero(values < 0)
        if len(missing):
            flat = np.unique(cells[missing, 0] * self.shape[1] + cells[missing, 1])
            todo = np.stack([flat // self.shape[1], flat % self.shape[1]], axis=1)
            self.values[todo[:, 0], todo[:, 1]] = world.mi_gain(todo)
            self.evaluated += len(todo)
            values = self.values[cells[:, 0], cells[:, 1]]
        return values


_MEMOS: "weakref.WeakKeyDictionary[ExplorationWorld, MIMemo]" = weakref.WeakKeyDictionary()


def mi_memo(world: ExplorationWorld) -> MIMemo:
    """The :class:`MIMemo` of a world (one per world, dropped with it)."""
    memo = _MEMOS.get(world)
    if memo is None:
        memo = _MEMOS[world] = MIMemo(world)
    return memo


def forget_mi_memo(world: ExplorationWorld) -> None:
    """Drop a world's memo (the next call starts cold; benchmarks of a single state use it)."""
    _MEMOS.pop(world, None)


def block_representatives(cells: np.ndarray, stride: int) -> np.ndarray:
    """Indices into the (N, 2) ``cells`` of one cell per ``stride`` x ``stride`` block of the
    map: the cell nearest to the block's centre, ties to the first cell in ``cells``; sorted."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if stride <= 1 or len(cells) == 0:
        return np.arange(len(cells))
    block = cells // stride
    centre = block * stride + (stride - 1) / 2.0
    off_centre = ((cells - centre) ** 2).sum(axis=1)
    key = block[:, 0] * (int(block[:, 1].max()) + 1) + block[:, 1]
    order = np.lexsort((np.arange(len(cells)), off_centre, key))  # by block, then nearest the centre
    _, first = np.unique(key[order], return_index=True)
    return np.sort(order[first])


@register_source("lattice")
@dataclass(frozen=True)
class LatticeSource:
    """Candidates from the exact MI on a coarse lattice of the safe cells, refined around the
    chosen ones (see the module docstring); the selection rule is the dense source's.

    Args:
        stride: block size of the coarse lattice in cells (1: every safe cell, the dense source).
        refine_rounds: hill-climbing rounds around the chosen candidates (0: lattice only).
        refine_radius: Chebyshev radius of the neighbourhood evaluated around a chosen cell.
        n_global, n_local, local_window, min_clearance, min_spacing: as for the dense source.
    """

    stride: int = 3
    refine_rounds: int = 1
    refine_radius: int = 1
    n_global: int = 20
    n_local: int = 5
    local_window: float | None = None
    min_clearance: int = 1
    min_spacing: float = 5.0

    def __post_init__(self) -> None:
        for name in ("stride", "refine_radius"):
            if not isinstance(getattr(self, name), (int, np.integer)) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if not isinstance(self.refine_rounds, (int, np.integer)) or self.refine_rounds < 0:
            raise ValueError(f"refine_rounds must be an integer >= 0, got {self.refine_rounds!r}")

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator | None = None, robot: int = 0) -> CandidateSet:
        cells = safe_cells(world, self.min_clearance, robot)
        if len(cells) == 0:
            return CandidateSet.empty()
        memo = mi_memo(world)
        index = np.full(world.map.shape, -1, dtype=np.int64)  # cell -> position in ``cells``
        index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
        evaluated = np.zeros(len(cells), dtype=bool)
        mi = np.zeros(len(cells), dtype=np.int64)
        near = near_robot(world, cells, self.local_window, robot)

        def evaluate(idx: np.ndarray) -> None:
            idx = idx[~evaluated[idx]]
            mi[idx] = memo.gains(world, cells[idx])
            evaluated[idx] = True

        def select() -> tuple[np.ndarray, int]:
            pool = np.flatnonzero(evaluated)
            pool_near = np.flatnonzero(evaluated[near])  # positions in ``near`` of evaluated cells
            local_of = np.full(len(cells), -1, dtype=np.int64)
            local_of[pool] = np.arange(len(pool))
            g, loc = spaced_global_and_local(cells[pool], mi[pool].astype(np.float64), local_of[near[pool_near]],
                                             self.n_global, self.n_local, self.min_spacing)
            return np.concatenate([pool[g], pool[loc]]), len(g)

        evaluate(block_representatives(cells, self.stride))
        chosen, n_global = select()
        refined = np.zeros(len(cells), dtype=bool)
        steps = np.arange(-self.refine_radius, self.refine_radius + 1)
        window = np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(-1, 2)
        for _ in range(self.refine_rounds):
            centres = chosen[~refined[chosen]]
            if not len(centres):
                break
            refined[centres] = True
            around = (cells[centres][:, None, :] + window[None, :, :]).reshape(-1, 2)
            h, w = world.map.shape
            around = around[(around[:, 0] >= 0) & (around[:, 0] < h) & (around[:, 1] >= 0) & (around[:, 1] < w)]
            idx = index[around[:, 0], around[:, 1]]
            evaluate(np.unique(idx[idx >= 0]))
            chosen, n_global = select()
        is_local = np.r_[np.zeros(n_global, bool), np.ones(len(chosen) - n_global, bool)]
        keep = mi[chosen] > 0
        return CandidateSet(cells[chosen][keep], is_local[keep], mi[chosen][keep])
