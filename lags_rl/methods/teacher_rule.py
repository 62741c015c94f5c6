"""``teacher``: the rule a candidate-pointer training run imitates (``teacher.rule``), run as a
method on that run's task: the candidates, turns and sensor of its config, every robot acting by
:class:`lags_rl.teacher.TeacherRule` (``--methods teacher:rule=coordinated`` with ``--robots 4``).
It is what DAgger labels, so a student's results can be read beside its teacher's on the same
episodes. It stops where the true explored rate passes rho, which no explorer can know: like
``oracle`` it is a reference, and its path at the stop is its path to rho.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from envs import GridMap
from envs.resources import data_path

from ..config import TEACHER_RULES, ConfigError, load_config
from ..teacher import TeacherRule
from ..team_env import team_key
from .base import ANY_TEAM, Cell, EpisodeResult, EpisodeSettings, register_method
from .team_learned import TeamLearned

DEFAULT_CONFIG = str(data_path("configs") / "multi_robot_team.yaml")  # the shipped team's task: lattice candidates, turns


@register_method("teacher")
@dataclass
class TeacherMethod:
    """A training run's teacher as a policy (``teacher:rule=lags-fixed|true-gain|coordinated:config=PATH``):
    the rule on the candidates of the run config ``config`` (default: ``configs/multi_robot_team.yaml``),
    a team taking it in the policy's turns (``model.turn_order`` is set for it, as a team's teacher
    needs). With one robot ``rule=lags-fixed`` is ``lags-fixed:omega=0`` on those candidates up
    to rho."""

    rule: str = "lags-fixed"
    config: str = DEFAULT_CONFIG
    team = True
    team_sizes = ANY_TEAM
    _method: TeamLearned | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.rule not in TEACHER_RULES[1:]:
            raise ValueError(f"teacher: rule must be one of {', '.join(TEACHER_RULES[1:])}, got {self.rule!r}")
        try:
            config = load_config(self.config, [])
        except (ConfigError, OSError) as exc:
            raise ValueError(f"teacher: config: {exc}") from None
        if config.model.kind != "candidate":
            raise ValueError(f"teacher: config: {self.config} trains model.kind={config.model.kind}; the teacher "
                             f"labels the candidate pointer (model.kind=candidate)")
        env = dataclasses.replace(config.env, robots=max(2, config.env.robots))  # its task as a team's (any size runs)
        model = dataclasses.replace(config.model, turn_order=True)
        config = dataclasses.replace(config, env=env, model=model)
        rule = TeacherRule(config, self.rule)

        def act(td):
            td.set(team_key("action"), rule(td.get(team_key("observation")), td.get("step_count")))
            return td

        self._method = TeamLearned.from_policy(act, config)

    def run(self, grid_map: GridMap, starts: Sequence[Cell], settings: EpisodeSettings,
            rng: np.random.Generator) -> EpisodeResult:
        return self._method.run(grid_map, starts, settings, rng)
