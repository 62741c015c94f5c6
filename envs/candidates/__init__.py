"""Candidate sources: which cells a policy may choose as its next target."""

from .base import (
    CANDIDATE_SOURCES,
    CandidateSet,
    CandidateSource,
    make_candidate_source,
    register_source,
    sample_candidates,
)
from .frontier import FrontierSource

__all__ = [
    "CANDIDATE_SOURCES",
    "CandidateSet",
    "CandidateSource",
    "FrontierSource",
    "make_candidate_source",
    "register_source",
    "sample_candidates",
]
