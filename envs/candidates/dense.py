"""The exact MI surface (every safe cell evaluated) and the candidate source built on it.

This is the "ground truth" of paper Fig. 3b, the reference the BO sampler is measured
against, and what the MI baseline needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..world import ExplorationWorld
from .base import CandidateSet, register_source
from .domain import safe_cells, select_spaced


def mi_surface(world: ExplorationWorld, min_clearance: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) safe cells and their exact MI gains (eq. 5), one batched ``mi_gain`` call."""
    cells = safe_cells(world, min_clearance)
    return cells, world.mi_gain(cells) if len(cells) else np.zeros(0, dtype=np.int64)


def surface_image(world: ExplorationWorld, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(H, W) float image of per-cell values, NaN where no value is given."""
    image = np.full(world.map.shape, np.nan)
    image[cells[:, 0], cells[:, 1]] = values
    return image


def spaced_global_and_local(
    world: ExplorationWorld,
    cells: np.ndarray,
    scores: np.ndarray,
    n_global: int,
    n_local: int,
    min_spacing: float,
    local_window: float | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the ``n_global`` best-scored spaced cells, then of ``n_local`` more within
    ``local_window`` (default: the sensor radius) of the robot, spaced among themselves and
    distinct from the global ones."""
    chosen_global = select_spaced(cells, scores, n_global, min_spacing)
    window = local_window if local_window is not None else world.sensor.radius
    near = np.flatnonzero(((cells - world.position) ** 2).sum(axis=1) <= window**2)
    local = select_spaced(cells[near], scores[near], n_local, min_spacing, taken=cells[chosen_global], taken_spacing=1.0)
    chosen_local = near[local]
    return chosen_global, chosen_local


@register_source("dense")
@dataclass(frozen=True)
class DenseSource:
    """Candidates from the exact MI surface: the best spaced cells globally, then locally."""

    n_global: int = 20
    n_local: int = 5
    local_window: float | None = None
    min_clearance: int = 1
    min_spacing: float = 5.0

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator | None = None) -> CandidateSet:
        cells, mi = mi_surface(world, self.min_clearance)
        if len(cells) == 0:
            return CandidateSet.empty()
        g, loc = spaced_global_and_local(world, cells, mi.astype(np.float64), self.n_global, self.n_local,
                                         self.min_spacing, self.local_window)
        idx = np.concatenate([g, loc])
        is_local = np.r_[np.zeros(len(g), bool), np.ones(len(loc), bool)]
        keep = mi[idx] > 0
        return CandidateSet(cells[idx][keep], is_local[keep], mi[idx][keep])
