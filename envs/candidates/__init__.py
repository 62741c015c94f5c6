"""Candidate sources: which cells a policy may choose as its next target."""

from .base import (
    CANDIDATE_SOURCES,
    CandidateSet,
    CandidateSource,
    make_candidate_source,
    offer,
    register_source,
    sample_candidates,
    without_clearance,
)
from .bo import BORun, BOSource
from .dense import DenseSource, mi_surface
from .frontier import FrontierSource
from .lattice import LatticeSource, MIMemo, mi_memo

__all__ = [
    "BORun",
    "BOSource",
    "DenseSource",
    "mi_surface",
    "CANDIDATE_SOURCES",
    "CandidateSet",
    "CandidateSource",
    "FrontierSource",
    "LatticeSource",
    "MIMemo",
    "mi_memo",
    "make_candidate_source",
    "offer",
    "register_source",
    "sample_candidates",
    "without_clearance",
]
