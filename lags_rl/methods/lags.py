"""LAGS, GS and the fixed-weight ablation as evaluation methods (paper sections 5 and 6.4).

``lags`` and ``gs`` load a checkpoint written by ``python -m lags_rl.train`` (its config says
which candidates and which scoring it was trained with) and act deterministically: omega is
the mode of the policy's Beta, stop the mode of its Bernoulli. ``lags-fixed`` needs no network:
a constant omega (``--omega``, default 0.5), no learned stop, BO candidates and the LAGS
scoring — the ablation that shows what the learned weighting buys.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from envs import GridMap

from ..config import TrainConfig, load_config
from .base import Cell, EpisodeResult, EpisodeSettings, register_method

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints"


def config_from_checkpoint(state: dict[str, Any]) -> TrainConfig:
    import tempfile

    import yaml

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        yaml.safe_dump(state["config"], fh)
    try:
        return load_config(fh.name)
    finally:
        Path(fh.name).unlink()


def run_policy_episode(
    policy,
    config: TrainConfig,
    grid_map: GridMap,
    start: Cell,
    settings: EpisodeSettings,
    rng: np.random.Generator,
    learned_stop: bool = True,
) -> EpisodeResult:
    """One deterministic episode of a (omega, stop) policy on a map from a start cell.

    ``learned_stop=False`` ignores the policy's stop action: the episode then ends when no
    candidate is left (or at the step limit), as for the baselines.
    """
    from ..lags_env import make_env

    config.env.max_steps = settings.max_steps
    config.env.sensor_radius, config.env.sensor_beams = settings.sensor_radius, settings.sensor_beams
    config.env.rho = settings.rho
    h, w = config.env.image_size
    if grid_map.height > h or grid_map.width > w:
        config.env.image_size = [max(h, grid_map.height), max(w, grid_map.width)]
    env = make_env([grid_map], config, seed=int(rng.integers(2**31)), start=start)
    env.base_env.task.config.trace_cells = True
    decide_s, steps = 0.0, 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        while True:
            tic = time.perf_counter()
            td = policy(td)
            if not learned_stop:
                td.set(("action", "stop"), torch.zeros_like(td.get(("action", "stop"))))
            decide_s += time.perf_counter() - tic
            td = env.step(td)
            steps += 1
            if td.get(("next", "done")).any():
                break
            td = step_mdp(td)
    task = env.base_env.task
    decide_s += task.sampling_s  # a decision includes proposing its candidates
    return EpisodeResult.from_world(task.world, steps, task.stop_reason or "max_steps", decide_s, settings.rho)


@register_method("lags")
@dataclass
class LagsMethod:
    """A trained LAGS policy (default: the shipped ``checkpoints/lags.pt``).

    ``learned_stop=False`` (``--methods lags:learned_stop=false``) keeps the learned omega but
    ignores the learned stop, to separate what the two heads contribute.
    """

    checkpoint: str = str(SHIPPED / "lags.pt")
    learned_stop: bool = True
    _policy: Any = field(default=None, init=False, repr=False)
    _config: TrainConfig | None = field(default=None, init=False, repr=False)

    def load(self) -> None:
        from ..models import make_agent
        from ..train import load_checkpoint

        state = load_checkpoint(self.checkpoint)
        self._config = config_from_checkpoint(state)
        agent, _ = make_agent(tuple(self._config.env.image_size), self._config.model.hidden)
        agent.load_state_dict(state["model"])
        agent.eval()
        self._policy = agent.get_policy_operator()

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        if self._policy is None:
            self.load()
        import copy

        return run_policy_episode(self._policy, copy.deepcopy(self._config), grid_map, start, settings, rng,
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
        explored = float(td.get("explored_rate").reshape(-1)[0])
        omega = self.early if explored < self.switch_at else self.late
        td.set(("action", "omega"), torch.tensor([omega], dtype=torch.float32))
        td.set(("action", "stop"), torch.zeros(1))
        return td


@register_method("lags-fixed")
@dataclass
class FixedOmegaLags:
    """LAGS scoring with a constant omega and no learned stop (no network).

    ``late_omega`` makes it a two-phase schedule (``lags-fixed:omega=0:late_omega=0.5:switch_at=0.8``:
    omega 0 until 80 % explored, then 0.5), to probe whether a state-dependent weight could beat
    the best constant one.
    """

    omega: float = 0.5
    source: str = "bo"
    late_omega: float | None = None
    switch_at: float = 0.5

    def __post_init__(self) -> None:
        checked = ("omega", "switch_at") + (("late_omega",) if self.late_omega is not None else ())
        for name in checked:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"lags-fixed: {name} must be in [0, 1], got {value!r}")

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        config = load_config(None, [f"sampler.source={self.source}"])
        late = self.omega if self.late_omega is None else self.late_omega
        schedule = OmegaSchedule(self.omega, late, self.switch_at)
        return run_policy_episode(schedule, config, grid_map, start, settings, rng, learned_stop=False)
