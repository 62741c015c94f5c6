"""The team exploration env for torchrl: :class:`envs.multi_robot.MultiRobotExplorationEnv` in a
``torchrl.envs.PettingZooWrapper``: one env for every team size, one robot being a team of one.

All robots form one group ``"robot"``: every per-robot tensor has the robot dimension first after
the batch dimensions, ``[..., N, ...]``. Keys (K = ``env.max_candidates``):

* ``("robot", "observation", <key>)``: each robot's observation (``image`` (N, 5, H, W),
  ``candidate_*`` including ``candidate_near_teammate``, ``position``, ``teammate_*``,
  ``explored_rate``; see :mod:`envs.multi_robot`);
* ``("robot", "action_mask")`` (N, K + 2) bool, ``("robot", "action")`` (N,) int64;
* ``("robot", "reward")``, ``("robot", "done" | "terminated" | "truncated")`` (N, 1) and the same
  three at the root (the team's episode, which ends for every robot at once);
* ``("robot", "info", <key>)`` (N,) float: ``explored_rate``, ``path_length`` (the team's total),
  ``elapsed`` (the team's time: the makespan), ``robot_path_length``, ``stop_reason``, ...;
* added by the transforms: ``("robot", "episode_reward")`` (N, 1), each robot's return so far
  (RewardSum), and ``step_count`` (1,) team decisions (StepCounter).

The shapes a policy reads do not depend on N: with one robot, :class:`TeamOfOne` adds the two
teammate planes (empty), the ``candidate_near_teammate`` flags (none) and the "continue" slot of
the action mask (masked: a robot alone always reaches its target before it decides again), so one
network runs with 1..8 robots.

Every robot stays in the group until the episode ends (the team task's absorbing stop): the group
never changes size. The same ``seed`` gives the same episodes (the PettingZoo env's own seeding).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Unbounded
from torchrl.envs import (Compose, InitTracker, PettingZooWrapper, RewardSum, StepCounter, TensorDictPrimer, Transform,
                          TransformedEnv)

from envs import BeamSensor, GridMap
from envs.multi_robot import MultiRobotExplorationEnv

from .config import TrainConfig, turn_radius
from .models import RECURRENT_KEYS, CriticSettings, make_candidate_agent

GROUP = "robot"
IMAGE_PLANES = 5  # belief, own cell, candidates, teammates' cells, teammates' targets (envs.multi_robot)


def team_key(*names: str) -> tuple[str, ...]:
    """A key of the robot group, e.g. ``team_key("observation", "image")``."""
    return (GROUP, *names)


class TeamOfOne(Transform):
    """The observation layout of a team for a group of one robot: the image gets the two
    teammate planes (zero: no teammate), ``candidate_near_teammate`` is all zero,
    ``candidate_teammate_distance`` inf on every candidate (no teammate reaches it), and the action
    mask gets the "continue" slot (K + 1), never valid alone: the single-robot task drives to the
    target before the next decision, so there is nothing to keep. The env's actions stay those of
    the single-robot task (K candidates and stop: ``envs.task.ExplorationTask.check_action``
    refuses K + 1 with one robot), so a policy that respects the mask acts alike at every size."""

    IMAGE, MASK = team_key("observation", "image"), team_key("action_mask")
    NEAR, MI = team_key("observation", "candidate_near_teammate"), team_key("observation", "candidate_mi")
    MATE_DISTANCE = team_key("observation", "candidate_teammate_distance")
    CANDIDATES = team_key("observation", "candidate_mask")

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        image = tensordict.get(self.IMAGE)
        planes = image.new_zeros(*image.shape[:-3], IMAGE_PLANES - image.shape[-3], *image.shape[-2:])
        tensordict.set(self.IMAGE, torch.cat([image, planes], -3))
        tensordict.set(self.NEAR, torch.zeros(tensordict.get(self.MI).shape, dtype=torch.int8))
        filled = tensordict.get(self.CANDIDATES).bool()
        tensordict.set(self.MATE_DISTANCE, torch.where(filled, torch.inf, 0.0).to(torch.float32))
        mask = tensordict.get(self.MASK)
        tensordict.set(self.MASK, torch.cat([mask, mask.new_zeros(*mask.shape[:-1], 1)], -1))
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, spec):
        image = spec[self.IMAGE]
        spec[self.IMAGE] = Bounded(0.0, 1.0, shape=(*image.shape[:-3], IMAGE_PLANES, *image.shape[-2:]),
                                   dtype=image.dtype, device=image.device)
        spec[self.NEAR] = spec[team_key("observation", "candidate_is_local")].clone()  # as with a team: int8 flags
        distance = spec[team_key("observation", "candidate_distance")]
        spec[self.MATE_DISTANCE] = Bounded(0.0, torch.inf, shape=distance.shape, dtype=distance.dtype,
                                           device=distance.device)
        mask = spec[self.MASK]
        spec[self.MASK] = Categorical(2, shape=(*mask.shape[:-1], mask.shape[-1] + 1), dtype=mask.dtype,
                                      device=mask.device)
        return spec


class RobotGroupWrapper(PettingZooWrapper):
    """torchrl's ``PettingZooWrapper`` for :class:`~envs.multi_robot.MultiRobotExplorationEnv`,
    whose reset and step fill the group's tensors key by key from the robots' stacked arrays.

    The stock wrapper encodes each robot's observation through a spec it indexes anew at every step
    (``observation_spec[group, "observation"][i]``), most of the 2.3 ms that a 4.5 ms step spent
    around the task's own (docs/benchmarks.md). The output is the same
    tensor for tensor (``tests/test_team_train.py`` steps both side by side); it holds for what this
    env is: parallel, one group, no robot leaving it before the episode ends, the action mask in the
    observation.

    Its first reset after construction (or ``set_seed(s)``) draws the seed's first episode, as
    :class:`envs.ExplorationEnv` does: the stock wrapper resets with the seed once while it builds
    its specs (and again in ``set_seed``), so its first collected episode would be the seed's
    second. Here that reset is replayed: the next reset passes the seed to the PettingZoo env again
    (``default_rng(seed)`` anew), later resets go on with it."""

    _replay_seed: int | None = None

    def _init_env(self):
        out = super()._init_env()
        self._replay_seed = self.seed
        if (not self.parallel or list(self.group_map) != [GROUP] or self.use_mask or self.return_state
                or not self.done_on_any):
            raise ValueError("RobotGroupWrapper wraps the team env only: parallel, one group 'robot', "
                             "use_mask=False, return_state=False, done_on_any")
        self._robots = list(self.group_map[GROUP])
        self._observation_dtypes = {key: spec.dtype for key, spec in self.observation_spec[GROUP, "observation"].items()}
        self._info_dtypes = ({key: spec.dtype for key, spec in self.observation_spec[GROUP, "info"].items()}
                             if (GROUP, "info") in self.observation_spec.keys(True) else {})
        return out

    def _fill(self, out: TensorDictBase, observations: dict, infos: dict) -> None:
        """Set the group's action mask, observations and infos in ``out`` (a structural copy of the
        cached zero output) as new tensors made from the robots' stacked arrays: no zero tensor is
        cloned to be overwritten, so no output shares a tensor with the cache or another output."""
        group = out.get(GROUP)
        acting = set(self._env.agents)  # as the stock wrapper: a robot out of the episode gets an all-true mask
        mask = torch.from_numpy(np.stack([np.asarray(observations[r]["action_mask"], bool) if r in acting else
                                          np.ones(len(observations[r]["action_mask"]), bool) for r in self._robots]))
        group.set("action_mask", mask)
        self.input_spec["full_action_spec", GROUP, "action"].update_mask(mask.clone())
        observation = group.get("observation")
        for key, dtype in self._observation_dtypes.items():
            observation.set(key, torch.from_numpy(np.stack([observations[r][key] for r in self._robots])).to(dtype))
        if self._info_dtypes:
            info = group.get("info")
            for key, dtype in self._info_dtypes.items():
                info.set(key, torch.as_tensor(np.array([infos[r][key] for r in self._robots]), dtype=dtype))

    def _set_seed(self, seed: int | None) -> None:
        self.seed = self._replay_seed = seed

    def _reset_parallel(self, **kwargs):
        seed, self._replay_seed = self._replay_seed, None
        if seed is not None and kwargs.get("seed") is None:
            kwargs["seed"] = seed
        return super()._reset_parallel(**kwargs)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None:
            reset = tensordict.get("_reset", None)
            if reset is not None and not reset.all():
                raise RuntimeError(f"{type(self).__name__}._reset without a reset signal for the whole team: {reset}")
        observations, infos = self._reset_parallel(**kwargs)
        out = self.cached_reset_output_zero.clone()  # the done flags stay its (fresh) zeros
        self._fill(out, observations, infos)
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        observations, rewards, terminations, truncations, infos = self._env.step(
            {robot: actions[i] for i, robot in enumerate(self._robots)})
        out = self.cached_step_output_zero.clone(False)  # its structure: every tensor is set anew below
        self._fill(out, observations, infos)
        group = out.get(GROUP)
        terminated = torch.tensor([[bool(terminations[r])] for r in self._robots])
        truncated = torch.tensor([[bool(truncations[r])] for r in self._robots])
        done = terminated | truncated
        group.set("reward", torch.tensor([[float(rewards[r])] for r in self._robots]))
        group.set("terminated", terminated)
        group.set("truncated", truncated)
        group.set("done", done)
        # the team's flags: any robot's, as the stock wrapper's _aggregate_done for a parallel env
        out.set("done", done.any(0))
        out.set("terminated", terminated.any(0))
        out.set("truncated", truncated.any(0))
        return out


class RobotZeroReward(Transform):
    """Robot 0's reward ``("robot", "reward")[..., 0, :]`` also at the root key ``"reward"``: the
    return the single-robot (omega, stop) network's recurrent GAE reads (a team of one)."""

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set("reward", next_tensordict.get(team_key("reward"))[..., 0, :])
        return next_tensordict

    def transform_reward_spec(self, spec):
        spec["reward"] = Unbounded(shape=(*spec.shape, 1), dtype=torch.float32, device=spec.device)
        return spec


def recurrent_primer(hidden: int) -> TensorDictPrimer:
    """Zero LSTM states in the env's specs, so collectors carry them from step to step."""
    spec = {key: Unbounded(shape=(1, hidden), dtype=torch.float32) for key in RECURRENT_KEYS}
    return TensorDictPrimer(spec, expand_specs=False, reset_key="_reset")  # the team's episode, not a robot's


def make_team_env(
    maps: GridMap | str | Sequence[GridMap | str],
    config: TrainConfig,
    seed: int | None = None,
) -> TransformedEnv:
    """The team task of ``config.env`` on ``maps`` as a torchrl env (group ``"robot"``), with
    :class:`TeamOfOne` for one robot, StepCounter (team decisions) and RewardSum (each robot's
    return).

    Its first episode is the seed's first (:class:`RobotGroupWrapper`): one robot gets the episodes
    of the single-robot env of the same seed. With ``model.kind=lags`` (the (omega, stop) network
    of Table 3, a single robot: one robot is a team of one) the env also has what that network
    needs: robot 0's reward at the root (:class:`RobotZeroReward`), InitTracker and the LSTM's
    zero states (:func:`recurrent_primer`).

    Importable and picklable as ``functools.partial(make_team_env, ...)`` for collector workers.
    """
    lags = config.model.kind == "lags"
    if lags and config.env.robots != 1:
        raise ValueError(f"model.kind=lags is the single-robot network of the paper: env.robots must be 1, "
                         f"got {config.env.robots} (use model.kind=candidate for a team)")
    base = RobotGroupWrapper(
        env=MultiRobotExplorationEnv(maps, config.env),
        use_mask=False,  # every robot acts until the episode ends (team task)
        categorical_actions=True,
        return_state=False,  # decentralised critic (lags_rl.models.make_candidate_agent)
        seed=seed,
    )
    alone = [TeamOfOne()] if config.env.robots == 1 else []
    recurrent = [RobotZeroReward(), InitTracker(), recurrent_primer(config.model.hidden)] if lags else []
    return TransformedEnv(base, Compose(*alone, StepCounter(), RewardSum(), *recurrent))


def make_team_agent(config: TrainConfig):
    """The shared-parameter candidate-pointer actor-critic for ``config`` (``model.kind=candidate``)
    on this env's keys: 5 image planes, K + 2 actions and the teammate flags at every team size
    (the team size is not a network setting); features normalised by the config's sensor."""
    env = config.env
    return make_candidate_agent(IMAGE_PLANES, config.model.hidden,
                                max_gain=float(BeamSensor(env.sensor_radius, env.sensor_beams).max_gain),
                                radius=float(env.sensor_radius), group=GROUP, n_extra=2, teammates=True,
                                stop_bias=config.model.stop_bias, critic=critic_settings(config),
                                scoring=config.scoring,
                                turn_radius=turn_radius(config),
                                centralised_critic=config.model.centralised_critic,
                                candidate_attention=config.model.candidate_attention,
                                teammate_distance=config.model.teammate_distance)


def critic_settings(config: TrainConfig) -> CriticSettings:
    """What the run's critic reads and how (``config.model``'s critic settings)."""
    model = config.model
    return CriticSettings(privileged=model.privileged_critic, area=model.privileged_area, width=model.critic_hidden,
                          detached=model.critic_detached)
