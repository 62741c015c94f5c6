"""The observation image's pieces: the belief as occupancy probabilities, and the downsampled
global view of a map larger than the image (see :class:`envs.task.ExplorationTask`)."""

from __future__ import annotations

import numpy as np

from .sensor import FREE, OCCUPIED, UNKNOWN

# belief -> occupancy probability (paper section 4.1: unknown cells have p = 0.5)
BELIEF_TO_PROBABILITY = np.zeros(3, dtype=np.float32)
BELIEF_TO_PROBABILITY[UNKNOWN] = 0.5
BELIEF_TO_PROBABILITY[FREE] = 0.0
BELIEF_TO_PROBABILITY[OCCUPIED] = 1.0

# "gain" plane: a candidate shows as GAIN_PLANE_FLOOR + (1 - floor) * min(MI / G_max, 1), so a
# candidate is always visible and its brightness says how much one scan there would reveal
GAIN_PLANE_FLOOR = 0.25


def image_factor(map_shape: tuple[int, int], image_size: tuple[int, int]) -> int:
    """The one integer reduction that fits a ``map_shape`` map into an ``image_size`` image:
    1 if it fits (the map is only padded), else ``ceil(max(H / h, W / w))``, the same on both
    axes so the aspect ratio (and the shape of rooms) is kept."""
    (height, width), (h, w) = map_shape, image_size
    return max(1, -(-height // h), -(-width // w))


def block_max(plane: np.ndarray, f: int) -> np.ndarray:
    """(H, W) -> (ceil(H / f), ceil(W / f)): the maximum of every f x f block of ``plane``
    (values >= 0; a block at the lower or right edge covers only the cells it holds). ``f = 1``
    returns ``plane`` itself."""
    if f == 1:
        return plane
    height, width = plane.shape
    rows, cols = -(-height // f), -(-width // f)
    padded = np.zeros((rows * f, cols * f), dtype=plane.dtype)  # 0 cannot win a max over values >= 0
    padded[:height, :width] = plane
    return padded.reshape(rows, f, cols, f).max(axis=(1, 3))


def mark(plane: np.ndarray, pixels: np.ndarray, values) -> None:
    """``plane[pixel] = max(plane[pixel], value)`` for every (row, col) of ``pixels`` (several
    cells may share a pixel of a downsampled image: the largest value shows)."""
    np.maximum.at(plane, (pixels[:, 0], pixels[:, 1]), values)
