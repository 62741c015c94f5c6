"""Maximum mutual information (MI, paper section 6.4): go where one scan reveals the most."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs import ExplorationWorld
from envs.candidates import mi_surface

from .base import Explorer, register_method


@register_method("mi")
@dataclass
class MaxMI(Explorer):
    """Evaluate the exact MI gain of every reachable, safe cell and go to the best one.

    Stops when no cell gains more than ``min_gain`` unknown cells; with ``clearance_fallback``
    (as the task's candidates) it first looks again among the cells next to obstacles, so rooms
    behind a corridor too narrow for the clearance stay reachable. Ties go to the nearer cell.
    """

    min_gain: int = 3
    min_clearance: int = 1
    clearance_fallback: bool = True

    def decide(self, world: ExplorationWorld, rng: np.random.Generator) -> tuple[int, int] | None:
        cells, gain = mi_surface(world, self.min_clearance)
        if (len(cells) == 0 or gain.max() <= self.min_gain) and self.clearance_fallback and self.min_clearance > 0:
            cells, gain = mi_surface(world, 0)
        if len(cells) == 0 or gain.max() <= self.min_gain:
            return None
        distance = world.distances()[cells[:, 0], cells[:, 1]]
        best = np.lexsort((distance, -gain))[0]
        return tuple(int(x) for x in cells[best])
