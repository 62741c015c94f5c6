"""The team exploration env for torchrl: :class:`envs.multi_robot.MultiRobotExplorationEnv` in a
``torchrl.envs.PettingZooWrapper`` (issue 10, section 4).

All robots form one group ``"robot"``: every per-robot tensor has the robot dimension first after
the batch dimensions, ``[..., N, ...]``. Keys (K = ``env.max_candidates``):

* ``("robot", "observation", <key>)``: each robot's observation (``image``, ``candidate_*``,
  ``position``, ``teammate_*``, ``explored_rate``; see :mod:`envs.multi_robot`);
* ``("robot", "action_mask")`` (N, K + 2) bool, ``("robot", "action")`` (N,) int64;
* ``("robot", "reward")``, ``("robot", "done" | "terminated" | "truncated")`` (N, 1) and the same
  three at the root (the team's episode, which ends for every robot at once);
* ``("robot", "info", <key>)`` (N,) float: ``explored_rate``, ``path_length`` (the team's total),
  ``elapsed`` (the team's time: the makespan), ``robot_path_length``, ``stop_reason``, ...;
* added by the transforms: ``("robot", "episode_reward")`` (N, 1), each robot's return so far
  (RewardSum), and ``step_count`` (1,) team decisions (StepCounter).

Every robot stays in the group until the episode ends (the team task's absorbing stop): the group
never changes size. The same ``seed`` gives the same episodes (the PettingZoo env's own seeding).
"""

from __future__ import annotations

from typing import Sequence

from torchrl.envs import Compose, PettingZooWrapper, RewardSum, StepCounter, TransformedEnv

from envs import BeamSensor, GridMap
from envs.multi_robot import MultiRobotExplorationEnv

from .config import TrainConfig
from .models import make_candidate_agent

GROUP = "robot"


def team_key(*names: str) -> tuple[str, ...]:
    """A key of the robot group, e.g. ``team_key("observation", "image")``."""
    return (GROUP, *names)


def make_team_env(
    maps: GridMap | str | Sequence[GridMap | str],
    config: TrainConfig,
    seed: int | None = None,
) -> TransformedEnv:
    """The team task of ``config.env`` on ``maps`` as a torchrl env (group ``"robot"``), with
    RewardSum (each robot's return) and StepCounter (team decisions).

    Importable and picklable as ``functools.partial(make_team_env, ...)`` for collector workers.
    """
    base = PettingZooWrapper(
        env=MultiRobotExplorationEnv(maps, config.env),
        use_mask=False,  # every robot acts until the episode ends (team task)
        categorical_actions=True,
        return_state=False,  # decentralised critic (lags_rl.models.make_candidate_agent)
        seed=seed,
    )
    return TransformedEnv(base, Compose(StepCounter(), RewardSum()))


def make_team_agent(config: TrainConfig):
    """The shared-parameter candidate-pointer actor-critic for ``config`` (``model.kind=candidate``)
    on this env's keys: 5 image planes, K + 2 actions and the teammate flags with a team, 3 planes
    and K + 1 actions with one robot; features normalised by the config's sensor."""
    env = config.env
    team = env.robots > 1
    return make_candidate_agent(5 if team else 3, config.model.hidden,
                                max_gain=float(BeamSensor(env.sensor_radius, env.sensor_beams).max_gain),
                                radius=float(env.sensor_radius), group=GROUP, n_extra=2 if team else 1,
                                teammates=team, stop_bias=config.model.stop_bias,
                                privileged_critic=config.model.privileged_critic)
