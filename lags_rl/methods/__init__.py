"""Exploration methods (policies over the simulator), registered by name in ``METHODS``, each
running the team sizes it declares (``team_sizes``; :func:`method_class`)."""

from .base import (
    ANY_TEAM,
    DEPRECATED,
    METHODS,
    ONE_ROBOT,
    TEAM_VARIANTS,
    EpisodeResult,
    EpisodeSettings,
    Explorer,
    describe_sizes,
    is_legacy_team_name,
    make_method,
    method_class,
    register_method,
    team_sizes,
)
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
from .teacher_rule import TeacherMethod

__all__ = [
    "ANY_TEAM",
    "DEPRECATED",
    "METHODS",
    "ONE_ROBOT",
    "TEAM_VARIANTS",
    "describe_sizes",
    "is_legacy_team_name",
    "method_class",
    "team_sizes",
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
    "PointerMethod",
    "TeacherMethod",
    "TeamLearned",
    "TeamOracle",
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
