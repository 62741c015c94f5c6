"""The exploration env with the LAGS action: the policy outputs (omega, stop), the env picks.

:class:`LagsEnv` is :class:`envs.ExplorationEnv` whose action is the composite
``("action", "omega")`` in (0, 1) and ``("action", "stop")`` in {0, 1}; it turns them into a
candidate index with the decision rule of :mod:`lags_rl.agent` (a deterministic step after the
policy's sampling). :func:`make_env` adds the transforms a recurrent policy needs.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TensorDictPrimer, TransformedEnv

from envs import ExplorationEnv, GridMap, TaskConfig

from .agent import LagsScoring, select_action
from .config import TrainConfig
from .models import RECURRENT_KEYS


class LagsEnv(ExplorationEnv):
    """ExplorationEnv driven by (omega, stop); see :func:`lags_rl.agent.select_action`.

    The step output carries ``selected`` (the chosen index, K = stop).
    """

    def __init__(
        self,
        maps: GridMap | str | Sequence[GridMap | str],
        config: TaskConfig | None = None,
        scoring: LagsScoring | None = None,
        *,
        seed: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__(maps, config, seed=seed, device=device)
        self.scoring = scoring if scoring is not None else LagsScoring()
        self.selected = -1
        self.full_action_spec = Composite(
            action=Composite(
                omega=Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32),
                stop=Binary(n=1, shape=(1,), dtype=torch.float32),
            )
        )
        self.observation_spec["selected"] = Unbounded(shape=(1,), dtype=torch.int64)

    def discrete_action(self, tensordict: TensorDictBase) -> int:
        omega = float(tensordict.get(("action", "omega")).detach().reshape(-1)[0])
        stop = bool(tensordict.get(("action", "stop")).detach().reshape(-1)[0] > 0.5)
        self.selected = select_action(self.last_observation, omega, stop, float(self.task.sensor.max_gain), self.scoring)
        return self.selected

    def _to_tensordict(self, obs):
        out = super()._to_tensordict(obs)
        out.set("selected", torch.tensor([self.selected], dtype=torch.int64))
        return out

    def _reset(self, tensordict=None, **kwargs):
        self.selected = -1
        return super()._reset(tensordict, **kwargs)


def recurrent_primer(hidden: int) -> TensorDictPrimer:
    """Zero LSTM states in the env's specs, so collectors carry them from step to step."""
    spec = {key: Unbounded(shape=(1, hidden), dtype=torch.float32) for key in RECURRENT_KEYS}
    return TensorDictPrimer(spec, expand_specs=False)


def make_env(
    maps: GridMap | str | Sequence[GridMap | str],
    config: TrainConfig,
    seed: int | None = None,
) -> TransformedEnv:
    """LagsEnv on ``maps`` with the config's task (``config.env``) and decision rule
    (``config.scoring``), plus InitTracker, StepCounter, RewardSum and the LSTM primer.

    Importable and picklable as ``functools.partial(make_env, ...)`` for collector workers.
    """
    base = LagsEnv(maps, config.env, config.scoring, seed=seed)
    return TransformedEnv(base, Compose(InitTracker(), StepCounter(), RewardSum(), recurrent_primer(config.model.hidden)))
