"""LAGS, GS and the fixed-weight ablation as evaluation methods (paper sections 5 and 6.4).

``lags`` and ``gs`` load a checkpoint written by ``python -m lags_rl.train`` (its config says
which candidates and which scoring it was trained with) and act deterministically: omega is
the mean of the policy's Beta, stop the mode of its Bernoulli (:mod:`lags_rl.rollout`). They run
on any map size: a map larger than the network's image (``env.image_size``, 96x96 for the
shipped policies) is seen downsampled to fit (see :class:`envs.task.ExplorationTask`).
``lags-fixed`` needs no network: a constant omega (``--omega``, default 0.5), no learned stop,
BO candidates and the LAGS scoring, the ablation that shows what the learned weighting buys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from envs import BeamSensor, GridMap
from envs.resources import data_path

from ..checkpoint import CheckpointError, config_of, load_checkpoint, load_weights
from ..config import TrainConfig, load_config
from ..gain_model import GainModelError, load_gain_model, predict_gain
from ..models import make_agent
from ..rollout import run_policy_episode
from ..team_env import GROUP, team_key
from .base import ONE_ROBOT, Cell, EpisodeResult, EpisodeSettings, register_method

SHIPPED = data_path("checkpoints")


@register_method("lags")
@dataclass
class LagsMethod:
    """A trained LAGS policy (default: the shipped ``checkpoints/lags.pt``).

    ``learned_stop=False`` (``--methods lags:learned_stop=false``) keeps the learned omega but
    ignores the learned stop, to separate what the two heads contribute.
    """

    team_sizes = ONE_ROBOT
    checkpoint: str = str(SHIPPED / "lags.pt")
    learned_stop: bool = True
    _policy: Any = field(default=None, init=False, repr=False)
    _config: TrainConfig | None = field(default=None, init=False, repr=False)

    @classmethod
    def from_policy(cls, policy, config: TrainConfig, learned_stop: bool = True) -> "LagsMethod":
        """The method for a policy in memory (the periodic evaluation of a training run)."""
        method = cls(checkpoint="", learned_stop=learned_stop)
        method._policy, method._config = policy, config
        return method

    def load(self) -> None:
        """Build the network the checkpoint's config describes and load its weights; a checkpoint
        of another kind (a ``model.kind=candidate`` one; for ``lags`` a GS one, trained with
        ``scoring.use_local=false``, and for ``gs`` a LAGS one), or whose weights do not fit, is
        one :class:`CheckpointError` line naming the file and the mismatch."""
        state = load_checkpoint(self.checkpoint)
        config = config_of(state)
        if config.model.kind != "lags":
            raise CheckpointError(f"{self.checkpoint}: {self.name} needs a model.kind=lags checkpoint (the "
                                  f"(omega, stop) network of Table 3), this one is model.kind={config.model.kind} "
                                  f"(run it with lags-pointer or mr-learned)")
        # lags and gs are one network (model.kind=lags); the stored scoring.use_local says which was trained
        trained = "lags" if config.scoring.use_local else "gs"
        if self.name in ("lags", "gs") and trained != self.name:
            raise CheckpointError(f"{self.checkpoint} is a {trained.upper()} checkpoint (scoring.use_local="
                                  f"{str(config.scoring.use_local).lower()}); use --methods {trained}")
        if config.env.image_size is None:
            raise CheckpointError(f"{self.checkpoint}: its config has no env.image_size, so the network's size is unknown")
        image_size = tuple(config.env.image_size)
        agent, _ = make_agent(image_size, config.model.hidden, group=GROUP)
        load_weights(agent, state["model"], self.checkpoint,
                     f"the network of its config (model.hidden={config.model.hidden}, env.image_size={list(image_size)})")
        agent.eval()
        self._config = config
        self._policy = agent.get_policy_operator()

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        if self._policy is None:
            self.load()
        return run_policy_episode(self._policy, self._config, grid_map, start, settings, rng,
                                  learned_stop=self.learned_stop)


@register_method("gs")
@dataclass
class GSMethod(LagsMethod):
    """The GS baseline (frontier candidates, global score only), trained by the same code."""

    checkpoint: str = str(SHIPPED / "gs.pt")


class OmegaSchedule:
    """A policy stand-in: omega = ``early`` until the explored rate reaches ``switch_at``, then
    ``late``; never stops (``early == late``: a constant weight). It reads the privileged explored
    rate, so it is an ablation only."""

    def __init__(self, early: float, late: float, switch_at: float) -> None:
        self.early, self.late, self.switch_at = early, late, switch_at

    def __call__(self, td):
        explored = float(td.get(team_key("observation", "explored_rate")).reshape(-1)[0])
        omega = self.early if explored < self.switch_at else self.late
        td.set(("action", "omega"), torch.tensor([omega], dtype=torch.float32))
        td.set(("action", "stop"), torch.zeros(1))
        return td


class LearnedGainView:
    """Before ``policy`` and the decision rule see the group observation, its ``candidate_mi``
    becomes the learned gain of each candidate (:func:`lags_rl.gain_model.predict_gain`, from the
    belief plane of the image at full resolution)."""

    def __init__(self, net, max_gain: float, policy) -> None:
        self.net, self.max_gain, self.policy = net, max_gain, policy

    def __call__(self, td):
        mi_key = team_key("observation", "candidate_mi")
        mi = td.get(mi_key)
        mask = td.get(team_key("observation", "candidate_mask"))[0].bool()
        points = td.get(team_key("observation", "candidate_points"))[0][mask]
        belief = td.get(team_key("observation", "image"))[0, 0]
        gain = mi.clone()
        gain[0, mask] = predict_gain(self.net, belief, points, mi[0, mask], self.max_gain)
        td.set(mi_key, gain)
        return self.policy(td)


@register_method("lags-fixed")
@dataclass
class FixedOmegaLags:
    """LAGS scoring with a constant omega and no learned stop (no network).

    ``late_omega`` makes it a two-phase schedule (``lags-fixed:omega=0:late_omega=0.5:switch_at=0.8``:
    omega 0 until 80 % explored, then 0.5), to probe whether a state-dependent weight could beat
    the best constant one. ``clearance_fallback=false`` runs the task without its narrow-corridor
    fallback (:class:`envs.task.TaskConfig`), as the paper's rule. ``gain_model=PATH`` makes the
    rule read each candidate's learned gain (:mod:`lags_rl.gain_model`, fitted for its sensor)
    where eq. 10-11 read its MI.
    """

    team_sizes = ONE_ROBOT  # with more robots: team.TeamLags, with this omega
    omega: float = 0.5
    source: str = "bo"
    late_omega: float | None = None
    switch_at: float = 0.5
    clearance_fallback: bool = True
    gain_model: str | None = None
    _gain: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.gain_model is not None:
            try:
                self._gain = load_gain_model(self.gain_model)
            except GainModelError as exc:
                raise ValueError(f"lags-fixed: gain_model: {exc}") from None
        checked = ("omega", "switch_at") + (("late_omega",) if self.late_omega is not None else ())
        for name in checked:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"lags-fixed: {name} must be in [0, 1], got {value!r}")

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        overrides = [f"env.candidate_source={self.source}", f"env.clearance_fallback={str(self.clearance_fallback).lower()}"]
        late = self.omega if self.late_omega is None else self.late_omega
        policy = OmegaSchedule(self.omega, late, self.switch_at)
        if self._gain is not None:
            net, info = self._gain
            if (settings.sensor_radius, settings.sensor_beams) != (info.sensor_radius, info.sensor_beams):
                raise ValueError(f"lags-fixed: gain_model: {self.gain_model} was fitted for a sensor of "
                                 f"{info.sensor_radius:g} cells and {info.sensor_beams} beams, not {settings.sensor_radius:g} "
                                 f"and {settings.sensor_beams}")
            overrides.append(f"env.image_size=[{grid_map.height},{grid_map.width}]")  # the belief at full resolution
            policy = LearnedGainView(net, float(BeamSensor(info.sensor_radius, info.sensor_beams).max_gain), policy)
        config = load_config(None, overrides)
        return run_policy_episode(policy, config, grid_map, start, settings, rng, learned_stop=False)
