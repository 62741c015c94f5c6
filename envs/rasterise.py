"""Rasterising a polygon (metres) to a grid of cells: a cell is inside when at least a given share
of it is, counted by an even-odd scanline fill of pixel centres at 1 cm or finer (the HouseExpo
JSON loader, ``GridMap.from_houseexpo_json``), and the polygon's area."""

from __future__ import annotations

import math

import numpy as np

_MAX_PIXELS = 30_000_000  # supersampled canvas cap (coarser than 1 cm only for huge houses)


def grid_shape(verts: np.ndarray, mpc: float) -> tuple[float, float]:
    """(ny, nx) cells of the polygon's bounding box at ``mpc`` metres per cell (inf on overflow)."""
    with np.errstate(over="ignore"):
        extent = (verts.max(axis=0) - verts.min(axis=0)).tolist()
    nx, ny = (max(1, math.ceil(e / mpc - 1e-9)) if math.isfinite(e / mpc) else math.inf for e in extent)
    return ny, nx


def rasterise(verts: np.ndarray, mpc: float, free_fraction: float) -> np.ndarray:
    """Bool (ny, nx) grid: True where >= free_fraction of the cell lies inside the polygon."""
    lo = verts.min(axis=0)
    ny, nx = grid_shape(verts, mpc)
    sub = max(1, math.ceil(mpc / 0.01 - 1e-9))  # subsamples per cell side: pixels <= 1 cm
    sub = max(1, min(sub, math.isqrt(_MAX_PIXELS // (nx * ny))))
    pix = (verts - lo) / (mpc / sub)  # polygon in pixel units, pixel i spans [i, i+1)
    counts = np.zeros((ny, nx), dtype=np.int32)
    band = max(1, 2048 // sub)  # cell rows per chunk, bounds the scanline matrix
    for r0 in range(0, ny, band):
        r1 = min(ny, r0 + band)
        inside = fill_polygon(pix, r0 * sub, r1 * sub, nx * sub)
        counts[r0:r1] = inside.reshape(r1 - r0, sub, nx, sub).sum(axis=(1, 3), dtype=np.int32)
    return counts >= free_fraction * sub * sub - 1e-6


def fill_polygon(pts: np.ndarray, row0: int, row1: int, cols: int) -> np.ndarray:
    """Even-odd scanline fill of pixel rows [row0, row1): True where the pixel centre is inside."""
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    rows = row1 - row0
    yc = np.arange(row0, row1)[:, None] + 0.5
    crosses = (y0 <= yc) != (y1 <= yc)  # half-open rule: each vertex counted once
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = x0 + (yc - y0) * (x1 - x0) / (y1 - y0)
    xs = np.sort(np.where(crosses, xs, np.inf), axis=1)
    k = xs.shape[1] // 2
    starts, stops = xs[:, 0:2 * k:2], xs[:, 1:2 * k:2]
    valid = np.isfinite(starts) & np.isfinite(stops)
    row_idx = np.broadcast_to(np.arange(rows)[:, None], starts.shape)[valid]
    first = np.clip(np.ceil(starts[valid] - 0.5), 0, cols).astype(np.intp)  # centre >= start
    last = np.clip(np.ceil(stops[valid] - 0.5), 0, cols).astype(np.intp)  # centre < stop
    diff = np.zeros((rows, cols + 1), dtype=np.int16)
    np.add.at(diff, (row_idx, first), 1)
    np.add.at(diff, (row_idx, last), -1)
    return np.cumsum(diff[:, :cols], axis=1, dtype=np.int16) > 0


def polygon_area(verts: np.ndarray) -> float:
    """The area enclosed by an (N, 2) polygon (the shoelace formula)."""
    x, y = np.asarray(verts, dtype=float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
