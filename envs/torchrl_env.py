"""TorchRL environment over :class:`envs.task.ExplorationTask` (specs, TensorDicts, seeding)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .maps import GridMap
from .task import EMBEDDED_MAPS, STOP_REASONS, ExplorationTask, TaskConfig


class ExplorationEnv(EnvBase):
    """Single-robot exploration as a TorchRL environment.

    Every ``reset`` draws a map from ``maps`` and a start cell (unless ``config.start`` fixes
    it); the action (key ``"action"``, an integer in ``[0, K]``) picks one of the ``K``
    candidates or, with ``K``, stops. The observation keys, the reward and the termination rules
    are those of :class:`envs.task.ExplorationTask` (see its docstring); the step output also
    carries ``path_length``, ``entropy``, ``efficiency`` and ``stop_reason`` (index into
    ``envs.task.STOP_REASONS``: none, terminal, no_candidates, max_steps, rho).

    Example::

        env = ExplorationEnv("maps/train", TaskConfig(max_steps=100), seed=0)
        rollout = env.rollout(50)
    """

    batch_locked = True

    def __init__(
        self,
        maps: GridMap | str | Sequence[GridMap | str] = EMBEDDED_MAPS / "train",
        config: TaskConfig | None = None,
        *,
        seed: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.task = ExplorationTask(maps, config)
        self._rng = np.random.default_rng(seed)
        self._make_specs()

    @property
    def config(self) -> TaskConfig:
        return self.task.config

    def _make_specs(self) -> None:
        k = self.task.config.max_candidates
        h, w = self.task.image_size
        max_gain = float(self.task.sensor.max_gain)
        self.observation_spec = Composite(
            image=Bounded(0.0, 1.0, shape=(3, h, w), dtype=torch.float32),
            position=Unbounded(shape=(2,), dtype=torch.int64),
            candidate_points=Unbounded(shape=(k, 2), dtype=torch.int64),
            candidate_mi=Bounded(0.0, max_gain, shape=(k,), dtype=torch.float32),
            candidate_distance=Unbounded(shape=(k,), dtype=torch.float32),
            candidate_clearance=Unbounded(shape=(k,), dtype=torch.float32),
            candidate_is_local=Binary(n=k, shape=(k,), dtype=torch.bool),
            candidate_mask=Binary(n=k, shape=(k,), dtype=torch.bool),
            action_mask=Binary(n=k + 1, shape=(k + 1,), dtype=torch.bool),
            explored_rate=Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32),
            unexplored_cells=Unbounded(shape=(1,), dtype=torch.float32),
            candidate_true_gain=Bounded(0.0, max_gain, shape=(k,), dtype=torch.float32),
            path_length=Unbounded(shape=(1,), dtype=torch.float32),
            entropy=Unbounded(shape=(1,), dtype=torch.float32),
            efficiency=Unbounded(shape=(1,), dtype=torch.float32),
            stop_reason=Categorical(n=len(STOP_REASONS), shape=(1,), dtype=torch.int64),
            shape=(),
        )
        self.action_spec = Categorical(n=k + 1, shape=(), dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        flag = Categorical(n=2, shape=(1,), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())

    def _to_tensordict(self, obs: dict[str, np.ndarray]) -> TensorDict:
        world = self.task.world
        self.last_observation = obs  # what the next action is chosen from
        data = {key: torch.from_numpy(value) for key, value in obs.items()}
        data["path_length"] = torch.tensor([world.path_length], dtype=torch.float32)
        data["entropy"] = torch.tensor([world.entropy], dtype=torch.float32)
        data["efficiency"] = torch.tensor([world.efficiency], dtype=torch.float32)
        data["stop_reason"] = torch.tensor([STOP_REASONS.index(self.task.stop_reason)], dtype=torch.int64)
        return TensorDict(data, batch_size=(), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = self._to_tensordict(self.task.reset(self._rng))
        false = torch.zeros(1, dtype=torch.bool, device=self.device)
        out.set("done", false.clone())
        out.set("terminated", false.clone())
        out.set("truncated", false.clone())
        return out

    def discrete_action(self, tensordict: TensorDictBase) -> int:
        """The task's action (candidate index, or K to stop) for the action in ``tensordict``.

        Subclasses with another action space (e.g. the LAGS weights) translate here. A float, a
        bool or an index out of range is refused with a one-line ``ValueError`` (integer tensors of
        any integer dtype, 0-d or of one element, are taken).
        """
        return self.task.check_action(tensordict.get("action"))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.discrete_action(tensordict)
        obs, reward, terminated, truncated, _ = self.task.step(action, self._rng)
        out = self._to_tensordict(obs)
        out.set("reward", torch.tensor([reward], dtype=torch.float32, device=self.device))
        out.set("terminated", torch.tensor([terminated], device=self.device))
        out.set("truncated", torch.tensor([truncated], device=self.device))
        out.set("done", torch.tensor([terminated or truncated], device=self.device))
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
