"""Nearest frontier (NF, paper section 6.4): drive to the closest reachable frontier cell."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs import ExplorationWorld

from .base import Explorer, register_method


def nearest_frontier(world: ExplorationWorld, robot: int = 0) -> tuple[int, int] | None:
    """The reachable frontier cell with the smallest path distance (ties: row-major first),
    or None when no frontier is reachable (exploration is over)."""
    cells = world.frontiers()
    if len(cells) == 0:
        return None
    distance = world.distances(robot)[cells[:, 0], cells[:, 1]]
    distance[distance == 0] = np.inf  # standing on a frontier: its scan is already done
    if not np.isfinite(distance).any():
        return None
    return tuple(int(x) for x in cells[int(np.argmin(distance))])


def explore_until(world: ExplorationWorld, explored_rate: float, max_moves: int = 10_000) -> int:
    """Move by nearest frontier until the explored rate reaches the target; returns the moves."""
    moves = 0
    while world.explored_rate < explored_rate and moves < max_moves:
        target = nearest_frontier(world)
        if target is None:
            break
        world.move_to(target)
        moves += 1
    return moves


@register_method("nf")
@dataclass
class NearestFrontier(Explorer):
    """Go to the nearest reachable frontier cell; stop when none is left."""

    def decide(self, world: ExplorationWorld, rng: np.random.Generator) -> tuple[int, int] | None:
        return nearest_frontier(world)
