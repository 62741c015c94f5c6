"""Frontier candidates: one representative cell per frontier cluster (the GS / NF style source)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..world import ExplorationWorld
from .base import CandidateSet, register_source


@register_source("frontier")
@dataclass(frozen=True)
class FrontierSource:
    """Representatives of the reachable frontier clusters, nearest (by path) first.

    Args:
        max_candidates: keep at most this many (the nearest ones).
        min_cluster_size: ignore clusters with fewer frontier cells (noise at wall corners).
    """

    max_candidates: int = 25
    min_cluster_size: int = 1

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator | None = None, robot: int = 0) -> CandidateSet:
        clusters = world.frontier_clusters()
        points = clusters.representatives[clusters.sizes >= self.min_cluster_size]
        if len(points) == 0:
            return CandidateSet.empty()
        distance = world.distances(robot)[points[:, 0], points[:, 1]]
        reachable = np.isfinite(distance)
        points, distance = points[reachable], distance[reachable]
        order = np.lexsort((points[:, 1], points[:, 0], distance))[: self.max_candidates]
        points = points[order]
        return CandidateSet(points, np.zeros(len(points), dtype=bool), world.mi_gain(points))
