"""The exploration env with the LAGS action: the policy outputs (omega, stop), the env picks.

:class:`LagsEnv` is :class:`envs.ExplorationEnv` whose action is the composite
``("action", "omega")`` in (0, 1) and ``("action", "stop")`` in {0, 1}; it turns them into a
candidate index with the decision rule of :mod:`lags_rl.agent` (a deterministic step after the
policy's sampling), and records whether omega mattered for that choice (``omega_matters``).
:func:`make_env` adds the transforms a recurrent policy needs.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TensorDictPrimer, TransformedEnv

from envs import ExplorationEnv, GridMap, TaskConfig

from .agent import LagsScoring, omega_changes_choice, select_action
from .config import TrainConfig
from .models import RECURRENT_KEYS


class LagsEnv(ExplorationEnv):
    """ExplorationEnv driven by (omega, stop); see :func:`lags_rl.agent.select_action`.

    The step output carries ``selected`` (the chosen index, K = stop) and ``omega_matters``:
    whether the step's omega could have changed the choice, i.e. not a stop and some omega in
    [0, 1] picks another candidate than another omega does (:func:`lags_rl.agent.omega_changes_choice`,
    exact). Both describe the action of the step that led to the observation: in a collected
    batch they are ``("next", "selected")`` and ``("next", "omega_matters")``; a reset writes
    -1 and False. Where omega does not matter the chosen candidate does not depend on omega, so
    the loss may drop omega's log-probability there (:class:`lags_rl.train.CompositeA2CLoss`).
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
        self.omega_matters = False
        self.full_action_spec = Composite(
            action=Composite(
                omega=Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32),
                stop=Binary(n=1, shape=(1,), dtype=torch.float32),
            )
        )
        self.observation_spec["selected"] = Unbounded(shape=(1,), dtype=torch.int64)
        self.observation_spec["omega_matters"] = Binary(n=1, shape=(1,), dtype=torch.bool)

    def discrete_action(self, tensordict: TensorDictBase) -> int:
        omega = float(tensordict.get(("action", "omega")).detach().reshape(-1)[0])
        stop = bool(tensordict.get(("action", "stop")).detach().reshape(-1)[0] > 0.5)
        max_gain = float(self.task.sensor.max_gain)
        self.selected = select_action(self.last_observation, omega, stop, max_gain, self.scoring)
        self.omega_matters = not stop and omega_changes_choice(self.last_observation, max_gain, self.scoring)
        return self.selected

    def _to_tensordict(self, obs):
        out = super()._to_tensordict(obs)
        out.set("selected", torch.tensor([self.selected], dtype=torch.int64))
        out.set("omega_matters", torch.tensor([self.omega_matters], dtype=torch.bool))
        return out

    def _reset(self, tensordict=None, **kwargs):
        self.selected, self.omega_matters = -1, False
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
