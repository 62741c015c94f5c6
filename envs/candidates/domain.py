"""Where candidates may lie, and how a few of them are picked from a scored set."""

from __future__ import annotations

import numpy as np

from ..sensor import FREE
from ..world import ExplorationWorld


def safe_cells(world: ExplorationWorld, min_clearance: int = 1, robot: int = 0) -> np.ndarray:
    """(N, 2) cells a candidate may be: known free, reachable from the robot, and safe.

    Safe means at least ``min_clearance`` free cells between the cell and the nearest known
    obstacle (or the map edge), i.e. a Euclidean clearance of at least ``min_clearance + 1``.
    The robot's own cell is excluded (going there moves nothing).
    """
    ok = (world.belief.array == FREE) & np.isfinite(world.distances(robot))
    if min_clearance > 0:
        ok &= world.clearance() >= min_clearance + 1
    r, c = world.robots[robot].position
    ok[r, c] = False
    return np.argwhere(ok)


def near_robot(world: ExplorationWorld, cells: np.ndarray, window: float | None = None, robot: int = 0) -> np.ndarray:
    """Indices of the ``cells`` within ``window`` (Euclidean, inclusive; default: the sensor
    radius) of the robot's cell, in the order of ``cells``."""
    window = window if window is not None else world.sensor.radius
    r, c = world.robots[robot].position
    return np.flatnonzero(((cells - (r, c)) ** 2).sum(axis=1) <= window**2)


def spaced_global_and_local(
    cells: np.ndarray,
    scores: np.ndarray,
    near: np.ndarray,
    n_global: int,
    n_local: int,
    min_spacing: float,
    local_scores: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``cells`` of the global and of the local candidates.

    Global: the ``n_global`` best-scored cells, pairwise at least ``min_spacing`` apart.
    Local: the ``n_local`` best of the cells ``cells[near]`` (the local window, e.g. from
    :func:`near_robot`), scored by ``local_scores`` (one per ``near`` entry; default
    ``scores[near]``), at least ``min_spacing`` from each other and at least one cell from
    every global one (distinct from them but free to lie close, so that the robot always has
    nearby choices). Both by :func:`select_spaced`, so ties go to the earlier cell.
    """
    near = np.asarray(near, dtype=np.int64)
    chosen_global = select_spaced(cells, scores, n_global, min_spacing)
    local_scores = np.asarray(scores)[near] if local_scores is None else local_scores
    local = select_spaced(cells[near], local_scores, n_local, min_spacing, taken=cells[chosen_global],
                          taken_spacing=1.0)
    return chosen_global, near[local]


def select_spaced(
    cells: np.ndarray,
    scores: np.ndarray,
    k: int,
    min_spacing: float,
    taken: np.ndarray | None = None,
    taken_spacing: float | None = None,
) -> np.ndarray:
    """Indices of up to ``k`` cells with the highest scores, pairwise at least ``min_spacing``
    apart (greedy non-maximum suppression), and at least ``taken_spacing`` (default:
    ``min_spacing``) from every ``taken`` cell.

    Ties are broken by position in ``cells``, so the choice is deterministic.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    spacing2 = float(min_spacing) ** 2
    taken2 = spacing2 if taken_spacing is None else float(taken_spacing) ** 2
    taken = np.zeros((0, 2)) if taken is None else np.asarray(taken, dtype=np.float64).reshape(-1, 2)
    # Greedy NMS only ever looks at a prefix of the ranking: try the best few hundred cells
    # first and fall back to the whole ranking only if they run out before k picks.
    prefix = min(len(scores), max(256, 64 * k))
    while True:
        if prefix < len(scores):
            threshold = np.partition(scores, len(scores) - prefix)[len(scores) - prefix]
            top = np.flatnonzero(scores >= threshold)  # ties at the threshold included: a true prefix
            order = top[np.lexsort((top, -scores[top]))]  # by score, ties by position
        else:
            order = np.lexsort((np.arange(len(scores)), -scores))
        chosen = _greedy_spaced(cells[order], k, spacing2, taken, taken2)
        if len(chosen) == k or prefix >= len(scores):
            return order[chosen]
        prefix = len(scores)


def _greedy_spaced(ranked: np.ndarray, k: int, spacing2: float, taken: np.ndarray, taken2: float) -> np.ndarray:
    """Positions in ``ranked`` (best first) picked by greedy non-maximum suppression."""
    alive = np.ones(len(ranked), dtype=bool)
    for t in taken:  # a few dozen cells at most
        alive &= ((ranked - t) ** 2).sum(axis=1) >= taken2
    chosen: list[int] = []
    for _ in range(k):  # one vectorised suppression per pick
        if not alive.any():
            break
        best = int(np.argmax(alive))  # the highest-ranked cell still alive
        chosen.append(best)
        alive &= ((ranked - ranked[best]) ** 2).sum(axis=1) >= spacing2
        alive[best] = False
    return np.array(chosen, dtype=np.int64)
