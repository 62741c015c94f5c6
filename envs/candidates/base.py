"""Candidate action points: the small set of cells a policy chooses its next target from."""

from __future__ import annotations

from dataclasses import dataclass, is_dataclass, replace
from typing import Callable, Protocol

import numpy as np

from ..world import ExplorationWorld


@dataclass(frozen=True)
class CandidateSet:
    """Candidate target cells of one decision.

    ``points`` are (K, 2) int rows/cols, global candidates first and then local ones; ``is_local``
    marks the local ones; ``mi`` holds the exact MI gain of each point (``world.mi_gain``).
    """

    points: np.ndarray
    is_local: np.ndarray
    mi: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.points)
        if self.points.shape != (k, 2) or self.is_local.shape != (k,) or self.mi.shape != (k,):
            raise ValueError(
                f"CandidateSet: inconsistent shapes points={self.points.shape}, "
                f"is_local={self.is_local.shape}, mi={self.mi.shape}"
            )

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def empty(cls) -> "CandidateSet":
        return cls(np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64))


class CandidateSource(Protocol):
    """Anything that proposes candidates for one robot (default robot 0) in a world state;
    ``rng`` drives any random choice."""

    def __call__(self, world: ExplorationWorld, rng: np.random.Generator, robot: int = 0) -> CandidateSet: ...


CANDIDATE_SOURCES: dict[str, Callable[..., CandidateSource]] = {}


def register_source(name: str):
    """Class decorator: make a candidate source constructible by name (``make_candidate_source``)."""

    def decorate(factory):
        CANDIDATE_SOURCES[name] = factory
        return factory

    return decorate


def make_candidate_source(name: str, **options) -> CandidateSource:
    """Build a registered candidate source by name, e.g. ``make_candidate_source("frontier")``."""
    try:
        factory = CANDIDATE_SOURCES[name]
    except KeyError:
        known = ", ".join(sorted(CANDIDATE_SOURCES))
        raise ValueError(f"unknown candidate source {name!r} (known: {known})") from None
    return factory(**options)


def sample_candidates(world: ExplorationWorld, source: str = "frontier", seed: int = 0, **options) -> CandidateSet:
    """Candidates for the world's current state from the named source, seeded."""
    return make_candidate_source(source, **options)(world, np.random.default_rng(seed))


def without_clearance(source: CandidateSource) -> CandidateSource | None:
    """The same source with ``min_clearance=0`` (candidates on any known-free reachable cell), or
    None if it has no clearance filter to drop (e.g. frontier candidates)."""
    if not is_dataclass(source) or getattr(source, "min_clearance", 0) <= 0:
        return None
    return replace(source, min_clearance=0)


def offer(source: CandidateSource, fallback: CandidateSource | None, world: ExplorationWorld,
          rng: np.random.Generator, robot: int = 0) -> CandidateSet:
    """``source``'s candidates for ``robot``; if there are none, ``fallback``'s (the same source
    :func:`without_clearance`, or None for no fallback)."""
    candidates = source(world, rng, robot=robot)
    if not len(candidates) and fallback is not None:
        candidates = fallback(world, rng, robot=robot)
    return candidates
