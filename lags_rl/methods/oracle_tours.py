"""Orders of an open tour from a fixed start (the oracle's tour heuristics): nearest neighbour,
best-improvement 2-opt and Or-opt over a distance matrix, the path length, and the cells a tour
drives on the true map. Used by the oracle (:mod:`.oracle`) and the team oracle (:mod:`.oracle_team`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.csgraph import dijkstra

from envs import GridMap
from envs.planning import DistanceField, free_space_graph

from .base import Cell

EPS = 1e-9  # a move must shorten a tour by more than this


def nearest_neighbour_order(dist: np.ndarray) -> np.ndarray:
    """Visiting order of points 1..K by nearest neighbour from point 0 (ties: lowest index).

    ``dist`` is the (K + 1, K + 1) distance matrix with the start at index 0. Returns the
    (K,) indices (0 excluded).
    """
    n = len(dist)
    visited = np.zeros(n, dtype=bool)
    visited[0] = True
    order = np.empty(n - 1, dtype=np.int64)
    current = 0
    for k in range(n - 1):
        row = np.where(visited, np.inf, dist[current])
        current = int(np.argmin(row))
        visited[current] = True
        order[k] = current
    return order


def open_path_length(order: np.ndarray, dist: np.ndarray) -> float:
    """Length of the open path 0 -> order[0] -> ... -> order[-1] under ``dist``."""
    path = np.concatenate(([0], np.asarray(order, dtype=np.int64)))
    return float(dist[path[:-1], path[1:]].sum())


def tour_cells(grid_map: GridMap, start: Cell, viewpoints: np.ndarray) -> np.ndarray:
    """(N, 2) cells of a tour driven on the true map: shortest paths start -> v1 -> ... -> vK,
    the graph of :func:`~envs.planning.distance_field`. Each leg's Dijkstra stops at a distance
    ``limit`` (twice the octile distance, doubled until the target is reached), so a short leg
    costs a small search rather than the whole map."""
    graph = free_space_graph(np.asarray(grid_map.free))
    h, w = grid_map.shape
    stops = np.concatenate([np.array([start], dtype=np.int64), np.asarray(viewpoints, dtype=np.int64).reshape(-1, 2)])
    legs = [stops[:1]]
    for (r, c), target in zip(stops[:-1].tolist(), stops[1:].tolist()):
        dr, dc = abs(target[0] - r), abs(target[1] - c)
        limit = 2.0 * (max(dr, dc) + (math.sqrt(2.0) - 1.0) * min(dr, dc)) + 2.0
        while True:
            dist, pred = dijkstra(graph, directed=True, indices=r * w + c, return_predecessors=True, limit=limit)
            if np.isfinite(dist[target[0] * w + target[1]]) or limit >= 4.0 * h * w:
                break
            limit *= 2.0
        legs.append(DistanceField((r, c), dist.reshape(h, w), pred).path_to(tuple(target))[1:])
    return np.concatenate(legs)


def two_opt(order: np.ndarray, dist: np.ndarray, max_rounds: int = 50) -> np.ndarray:
    """Best-improvement 2-opt of an open path from the fixed point 0 (``dist`` symmetric).

    Path ``p = [0, order...]``. Reversing ``p[i..j]`` (1 <= i < j <= K) replaces the edges
    ``(p[i-1], p[i])`` and ``(p[j], p[j+1])`` by ``(p[i-1], p[j])`` and ``(p[i], p[j+1])``; at
    ``j = K`` the path's open end has no second edge. Each round evaluates every (i, j) at once
    with numpy and applies the best move; it stops when no move shortens the path by more than
    1e-9 or after ``max_rounds`` rounds. Never returns a longer path.
    """
    path = np.concatenate(([0], np.asarray(order, dtype=np.int64)))
    k = len(path) - 1
    if k < 2:
        return path[1:].copy()
    i, j = np.triu_indices(k + 1, 1)  # 0 <= i < j <= K
    keep = i >= 1
    i, j = i[keep], j[keep]
    has_next = j < k
    j_next = np.minimum(j + 1, k)
    for _ in range(max_rounds):
        a, b, c = path[i - 1], path[i], path[j]
        e = path[j_next]
        delta = dist[a, c] - dist[a, b] + np.where(has_next, dist[b, e] - dist[c, e], 0.0)
        best = int(np.argmin(delta))
        if not delta[best] < -EPS:
            break
        lo, hi = int(i[best]), int(j[best])
        path[lo : hi + 1] = path[lo : hi + 1][::-1].copy()
    return path[1:].copy()


def or_opt(order: np.ndarray, dist: np.ndarray, max_rounds: int = 50, max_segment: int = 3) -> np.ndarray:
    """Best-improvement Or-opt of an open path from the fixed point 0: move a run of up to
    ``max_segment`` consecutive points, as it is or reversed, between two other consecutive
    points (or to the open end). Each round evaluates every (run, place) pair at once with
    numpy and applies the best move; stops when none saves more than 1e-9. Never longer."""
    path = np.concatenate(([0], np.asarray(order, dtype=np.int64)))
    k = len(path) - 1
    t = np.arange(k + 1)  # insert after path[t] (t = k: at the open end)
    for _ in range(max_rounds):
        best_delta, best_move = -EPS, None
        for size in range(1, min(max_segment, k - 1) + 1):
            i = np.arange(1, k - size + 2)  # run path[i : i + size]
            first, last = path[i], path[i + size - 1]
            before = path[i - 1]
            has_after = i + size <= k
            after = path[np.minimum(i + size, k)]
            removed = dist[before, first] + np.where(has_after, dist[last, after] - dist[before, after], 0.0)
            here = path[t]
            there = path[np.minimum(t + 1, k)]
            open_end = t == k
            inside = (t[None, :] >= i[:, None] - 1) & (t[None, :] <= i[:, None] + size - 1)
            for flipped in (False, True) if size > 1 else (False,):
                a, b = (last, first) if flipped else (first, last)
                added = dist[here[None, :], a[:, None]] + np.where(
                    open_end[None, :], 0.0, dist[b[:, None], there[None, :]] - dist[here, there][None, :]
                )
                delta = np.where(inside, np.inf, added - removed[:, None])
                flat = int(np.argmin(delta))
                if delta.flat[flat] < best_delta:
                    r, c = divmod(flat, k + 1)
                    best_delta, best_move = float(delta.flat[flat]), (int(i[r]), size, int(t[c]), flipped)
        if best_move is None:
            break
        start, size, after, flipped = best_move
        run = path[start : start + size][::-1] if flipped else path[start : start + size]
        if after < start:
            path = np.concatenate((path[: after + 1], run, path[after + 1 : start], path[start + size :]))
        else:
            path = np.concatenate((path[:start], path[start + size : after + 1], run, path[after + 1 :]))
    return path[1:].copy()


def cheapest_update(
    rows: list[np.ndarray], position: np.ndarray, cost: np.ndarray, at: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each column's cheapest row and its value (first row on ties), as ``np.argmin`` over
    ``rows`` would give, after row ``at`` was replaced by the new rows ``at`` and ``at + 1``:
    a column keeps its old row (shifted past the new one) unless a new row is as cheap and
    earlier, or cheaper; only the columns whose cheapest row was replaced are searched again."""
    shifted = np.where(position > at, position + 1, position)
    values = np.stack([cost, rows[at], rows[at + 1]])
    index = np.stack([shifted, np.full_like(shifted, at), np.full_like(shifted, at + 1)])
    cheapest = values.min(axis=0)
    new_position = np.where(values == cheapest, index, len(rows)).min(axis=0)
    stale = np.flatnonzero(position == at)
    if len(stale):
        sub = np.stack([r[stale] for r in rows])
        first = np.argmin(sub, axis=0)
        new_position[stale] = first
        cheapest[stale] = sub[first, np.arange(len(stale))]
    return new_position, cheapest
