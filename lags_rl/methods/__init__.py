"""Exploration methods (policies over the simulator), registered by name in ``METHODS``."""

from .base import METHODS, EpisodeResult, EpisodeSettings, Explorer, make_method, register_method
from .lags import FixedOmegaLags, GSMethod, LagsMethod
from .ls import LocalStrategy
from .mi import MaxMI
from .nf import NearestFrontier, nearest_frontier
from .oracle import Oracle, PlainOracle
from .oracle_team import TeamOracle
from .team import (
    AssignedFrontiers,
    CoordinatedFrontiers,
    TeamExplorer,
    TeamLags,
    TeamNearestFrontier,
    is_team_method,
)
from .team_learned import PointerMethod, TeamLearned

__all__ = [
    "METHODS",
    "EpisodeResult",
    "EpisodeSettings",
    "Explorer",
    "FixedOmegaLags",
    "GSMethod",
    "LagsMethod",
    "LocalStrategy",
    "MaxMI",
    "NearestFrontier",
    "Oracle",
    "PlainOracle",
    "AssignedFrontiers",
    "CoordinatedFrontiers",
    "TeamExplorer",
    "TeamLags",
    "TeamNearestFrontier",
    "TeamOracle",
    "is_team_method",
    "make_method",
    "nearest_frontier",
    "register_method",
]
