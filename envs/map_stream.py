"""An endless, reproducible stream of generated training maps (:mod:`envs.map_styles`: house,
dungeon and cave), its config section and its seeds.

Seeds. Map ``i`` of the stream of run seed ``s`` and lane ``(worker, start)`` is drawn from
``numpy.random.default_rng(SeedSequence(s, spawn_key=(STREAM_TAG, worker, start, i)))``
(:func:`stream_seed`): a pure function of (s, lane, i); an episode draws its ``i`` from its own
generator (:meth:`MapStream.next_map`), so the env's seed decides its maps. Map sets written to disk
(``python -m envs.maps generate``, the evaluation sets) use ``default_rng([seed, i])`` and
evaluation episodes ``default_rng([seed, crc32(map), episode, ...])``: seed sequences without a
spawn key, whose entropy words can never equal a stream's (see :func:`stream_seed`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .map_styles import DEFAULT_MAX_ASPECT, DEFAULT_SIZE_RANGE, DEFAULT_STYLES, MIN_SIDE, STYLES, draw_map
from .maps import GridMap

__all__ = ["STREAM_TAG", "MapStreamConfig", "MapStream", "stream_seed", "stream_map"]

# the first spawn-key word of every training-stream seed ("stream" in hex-speak); nothing else
# in the project uses a spawn key, so no other seed sequence starts its key with it
STREAM_TAG = 0x57BEA3
INDEX_RANGE = 2**62  # an episode's map index is drawn uniformly from [0, INDEX_RANGE)


@dataclass
class MapStreamConfig:
    """A generated map every training episode (``envs.map_stream``); ``share`` 0 turns it off."""

    share: float = 0.0  # share of training episodes on a freshly generated map (0: off, only maps; 1: every episode, then maps must be [])
    size_range: tuple[int, int] = DEFAULT_SIZE_RANGE  # height and width, each drawn uniformly from [lo, hi] cells
    max_aspect: float = DEFAULT_MAX_ASPECT  # the longer side is at most this times the shorter (redrawn otherwise)
    styles: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_STYLES))  # relative weight of each generator style (house, dungeon, cave)

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"share: must be in [0, 1], got {self.share!r}")
        try:
            lo, hi = (int(v) for v in self.size_range)
            ok = tuple(self.size_range) == (lo, hi) and MIN_SIDE <= lo <= hi
        except (TypeError, ValueError):
            ok = False
        if not ok:
            shown = list(self.size_range) if isinstance(self.size_range, (list, tuple)) else self.size_range
            raise ValueError(f"size_range: expected [lo, hi] with {MIN_SIDE} <= lo <= hi, got {shown!r}")
        self.size_range = (lo, hi)
        if not self.max_aspect >= 1.0:
            raise ValueError(f"max_aspect: must be >= 1, got {self.max_aspect!r}")
        if not isinstance(self.styles, dict) or not self.styles:
            raise ValueError(f"styles: expected a mapping of style to weight, got {self.styles!r}")
        for name, weight in self.styles.items():
            if name not in STYLES:
                raise ValueError(f"styles: unknown style {name!r} (known: {', '.join(STYLES)})")
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight >= 0:
                raise ValueError(f"styles.{name}: the weight must be a number >= 0, got {weight!r}")
        if not sum(self.styles.values()) > 0:
            raise ValueError(f"styles: at least one weight must be > 0, got {self.styles!r}")

    @property
    def enabled(self) -> bool:
        return self.share > 0

    @property
    def max_shape(self) -> tuple[int, int]:
        """The largest (height, width) the stream can draw."""
        return (self.size_range[1], self.size_range[1])


# ----------------------------------------------------------------------------- seeds
def stream_seed(seed: int, lane: Sequence[int], index: int) -> np.random.SeedSequence:
    """The seed sequence of map ``index`` of the stream (``seed``, ``lane``).

    ``SeedSequence(seed, spawn_key=(STREAM_TAG, *lane, index))``. Disjoint from every evaluation
    seed by construction: the words numpy hashes are the entropy's, and when there is a spawn key
    (only here) the entropy padded to 4 words and then the key; so a stream's words are at least
    6 long with ``STREAM_TAG`` at position 4 (``seed`` < 2**32), while map sets on disk hash
    ``[seed, i]`` (2 words), training episodes one word and evaluation episodes at most 5 words
    (``[seed, crc32(map), episode, robots, crc32(method)]``)."""
    if int(seed) < 0 or any(int(v) < 0 for v in lane) or int(index) < 0:
        raise ValueError(f"stream seed, lane and index must be >= 0, got {seed}, {tuple(lane)}, {index}")
    return np.random.SeedSequence(int(seed), spawn_key=(STREAM_TAG, *(int(v) for v in lane), int(index)))


class MapStream:
    """An endless stream of generated maps: map ``i`` is a pure function of (seed, lane, i).

    ``next_map(rng)`` returns map ``i`` for an index ``i`` drawn uniformly from
    ``[0, 2**62)`` with the episode's generator ``rng``: a fresh map every episode (a repeat
    is a 2**-62 chance), and the env's seed decides its maps, as it decides everything else of
    an episode (``reset(seed=s)`` twice gives the same episode). ``map_at(i)`` gives any map. A
    collector worker gets its own lane (its index and the frame count the run started at), so
    no two workers, and no resumed run, draw from the same maps even where their episode seeds
    meet. Pickles as its settings (what a collector worker receives)."""

    def __init__(self, config: MapStreamConfig, seed: int = 0, lane: Sequence[int] = ()) -> None:
        self.config = config
        self.seed = int(seed)
        self.lane = tuple(int(v) for v in lane)
        self.drawn = 0  # maps handed out by next_map
        stream_seed(self.seed, self.lane, 0)  # bad seeds fail here, not at the first episode

    @property
    def share(self) -> float:
        return self.config.share

    @property
    def max_shape(self) -> tuple[int, int]:
        return self.config.max_shape

    def draw(self, index: int) -> tuple[np.ndarray, str, dict[str, Any]]:
        """Map ``index`` as :func:`envs.map_styles.draw_map` returns it: (occupancy, style, parameters)."""
        return _draw(self.config, self.seed, self.lane, index)

    def map_at(self, index: int) -> GridMap:
        return stream_map(self.config, self.seed, self.lane, index)

    def next_map(self, rng: np.random.Generator) -> GridMap:
        """A fresh map: map ``i`` for ``i`` drawn from ``rng``."""
        self.drawn += 1
        return self.map_at(int(rng.integers(INDEX_RANGE)))

    def __repr__(self) -> str:
        return f"MapStream(seed={self.seed}, lane={self.lane}, share={self.share})"


def stream_map(config: MapStreamConfig, seed: int, lane: tuple[int, ...], index: int) -> GridMap:
    """Map ``index`` of the stream (``seed``, ``lane``) as a GridMap named after its style, size,
    seed, lane and index."""
    occ, style, _ = _draw(config, seed, lane, index)
    tag = "_".join(str(v) for v in lane)
    name = f"stream_{style}_{occ.shape[0]}x{occ.shape[1]}_s{seed}" + (f"_l{tag}" if tag else "") + f"_{index}"
    return GridMap.from_array(occ, name=name)


def _draw(config: MapStreamConfig, seed: int, lane: tuple[int, ...], index: int) -> tuple[np.ndarray, str, dict[str, Any]]:
    rng = np.random.default_rng(stream_seed(seed, lane, index))
    return draw_map(rng, config.styles, config.size_range, config.max_aspect)
