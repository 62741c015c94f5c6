"""The exact MI surface (every safe cell evaluated) and the candidate source built on it.

This is the "ground truth" of paper Fig. 3b, the reference the BO sampler is measured
against, and what the MI baseline needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..world import ExplorationWorld
from .base import CandidateSet, register_source
from .domain import near_robot, safe_cells, spaced_global_and_local


def mi_surface(world: ExplorationWorld, min_clearance: int = 1, robot: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) safe cells (reachable by ``robot``) and their exact MI gains (eq. 5), one batched
    ``mi_gain`` call."""
    cells = safe_cells(world, min_clearance, robot)
    return cells, world.mi_gain(cells) if len(cells) else np.zeros(0, dtype=np.int64)


def surface_image(world: ExplorationWorld, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(H, W) float image of per-cell values, NaN where no value is given."""
    image = np.full(world.map.shape, np.nan)
    image[cells[:, 0], cells[:, 1]] = values
    return image


@register_source("dense")
@dataclass(frozen=True)
class DenseSource:
    """Candidates from the exact MI surface: the best spaced cells globally, then locally."""

    n_global: int = 20
    n_local: int = 5
    local_window: float | None = None
    min_clearance: int = 1
    min_spacing: float = 5.0

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator | None = None, robot: int = 0) -> CandidateSet:
        cells, mi = mi_surface(world, self.min_clearance, robot)
        if len(cells) == 0:
            return CandidateSet.empty()
        g, loc = spaced_global_and_local(cells, mi.astype(np.float64), near_robot(world, cells, self.local_window, robot),
                                         self.n_global, self.n_local, self.min_spacing)
        idx = np.concatenate([g, loc])
        is_local = np.r_[np.zeros(len(g), bool), np.ones(len(loc), bool)]
        keep = mi[idx] > 0
        return CandidateSet(cells[idx][keep], is_local[keep], mi[idx][keep])
