"""Brute-force references the simulator is tested against (slow, obviously correct)."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import lil_matrix
from scipy.sparse.csgraph import dijkstra


def march_beam(origin: tuple[int, int], angle: float, radius: float) -> list[tuple[int, int]]:
    """Cells crossed by one beam, by an Amanatides-Woo grid walk (independent of the slab test).

    Cell (r, c) is the square [r, r+1] x [c, c+1]; the beam starts at the centre of ``origin``
    in direction (sin angle, cos angle) and is ``radius`` long.
    """
    r0, c0 = origin
    dr, dc = math.sin(angle), math.cos(angle)
    row, col = r0, c0
    step_r = 1 if dr > 0 else -1
    step_c = 1 if dc > 0 else -1
    t_max_r = (0.5 / abs(dr)) if dr != 0 else math.inf
    t_max_c = (0.5 / abs(dc)) if dc != 0 else math.inf
    t_delta_r = (1.0 / abs(dr)) if dr != 0 else math.inf
    t_delta_c = (1.0 / abs(dc)) if dc != 0 else math.inf
    cells = [(row, col)]
    while True:
        if abs(t_max_r - t_max_c) < 1e-9:  # through a corner: the diagonal cell, not its sides
            t, row, col = t_max_r, row + step_r, col + step_c
            t_max_r += t_delta_r
            t_max_c += t_delta_c
        elif t_max_r < t_max_c:
            t, row = t_max_r, row + step_r
            t_max_r += t_delta_r
        else:
            t, col = t_max_c, col + step_c
            t_max_c += t_delta_c
        if t >= radius - 1e-9:
            return cells
        cells.append((row, col))


def brute_force_scan(
    walls: np.ndarray, origin: tuple[int, int], radius: float, beams: int
) -> set[tuple[int, int]]:
    """Cells revealed by a scan: walk every beam, stop at the first wall (outside = wall)."""
    h, w = walls.shape
    seen: set[tuple[int, int]] = set()
    for k in range(beams):
        for r, c in march_beam(origin, (k + 0.5) * 2 * math.pi / beams, radius):
            inside = 0 <= r < h and 0 <= c < w
            if (r - origin[0]) ** 2 + (c - origin[1]) ** 2 <= radius**2:
                if inside:
                    seen.add((r, c))
            if not inside or walls[r, c]:
                break
    return seen


def brute_force_gain(belief: np.ndarray, origin: tuple[int, int], radius: float, beams: int) -> int:
    """MI gain by walking every beam over the belief: pass unknown, stop at occupied."""
    revealed = brute_force_scan(belief == 1, origin, radius, beams)
    return sum(1 for r, c in revealed if belief[r, c] == -1)


def reference_distances(free: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Dijkstra on an explicitly built 8-connected graph without corner cutting."""
    h, w = free.shape
    graph = lil_matrix((h * w, h * w))
    for r in range(h):
        for c in range(w):
            if not free[r, c]:
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    r2, c2 = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= r2 < h and 0 <= c2 < w) or not free[r2, c2]:
                        continue
                    if dr and dc and not (free[r, c2] and free[r2, c]):
                        continue  # would cut a corner
                    graph[r * w + c, r2 * w + c2] = math.hypot(dr, dc)
    return dijkstra(graph.tocsr(), indices=source[0] * w + source[1]).reshape(h, w)
