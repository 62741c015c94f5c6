"""Local strategy (LS, Chen et al.; paper section 6.4) with frontier rescue.

Each decision samples ``n_points`` action points with a scrambled Sobol sequence in the
robot's vicinity (the safe known-free cells within ``window`` cells, default the sensor
radius) and goes to the one with the highest exact MI gain. At a "dead end" — no sampled
point gains more than ``min_gain`` — frontier rescue sends the robot to the nearest frontier
(its path counts in the path length like any other move); with no frontier left it stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs import ExplorationWorld
from envs.candidates.domain import near_robot, safe_cells
from envs.candidates.sobol import sobol_draws

from .base import Explorer, register_method
from .nf import nearest_frontier


@register_method("ls")
@dataclass
class LocalStrategy(Explorer):
    n_points: int = 40
    window: float | None = None
    min_gain: int = 3
    min_clearance: int = 1

    def sample(self, world: ExplorationWorld, rng: np.random.Generator) -> np.ndarray:
        """Up to ``n_points`` distinct safe cells near the robot, from Sobol points in its window."""
        window = self.window if self.window is not None else world.sensor.radius
        cells = safe_cells(world, self.min_clearance)
        near = cells[near_robot(world, cells, window)]
        if len(near) <= self.n_points:
            return near
        # one balanced power-of-two draw (64 = 2^6 points for 40); we use the first n_points
        unit = next(sobol_draws(self.n_points, rng))[: self.n_points]
        r, c = world.position
        points = (r, c) + (2 * unit - 1) * window  # the square around the robot
        # each Sobol point snaps to the nearest safe cell of the window
        d2 = ((points[:, None, :] - near[None, :, :]) ** 2).sum(axis=-1)
        return near[np.unique(d2.argmin(axis=1))]

    def decide(self, world: ExplorationWorld, rng: np.random.Generator) -> tuple[int, int] | None:
        points = self.sample(world, rng)
        if len(points):
            gain = world.mi_gain(points)
            if gain.max() > self.min_gain:
                return tuple(int(x) for x in points[int(np.argmax(gain))])
        return nearest_frontier(world)  # frontier rescue
