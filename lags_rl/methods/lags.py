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
    fixed_omega: float | None = None,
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
    env = make_env([grid_map], config, seed=int(rng.integers(2**31)), fixed_omega=fixed_omega, start=start)
    env.base_env.task.config.trace_cells = True
    decide_s, steps = 0.0, 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        while True:
            tic = time.perf_counter()
            if policy is not None:
                td = policy(td)
                if not learned_stop:
                    td.set(("action", "stop"), torch.zeros_like(td.get(("action", "stop"))))
            else:
                td.set(("action", "omega"), torch.tensor([fixed_omega], dtype=torch.float32))
                td.set(("action", "stop"), torch.zeros(1))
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


@register_method("lags-fixed")
@dataclass
class FixedOmegaLags:
    """LAGS scoring with a constant omega and no learned stop (no network)."""

    omega: float = 0.5
    source: str = "bo"

    def __post_init__(self) -> None:
        if not isinstance(self.omega, (int, float)) or not 0.0 <= self.omega <= 1.0:
            raise ValueError(f"lags-fixed: omega must be in [0, 1], got {self.omega!r}")

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        config = load_config(None, [f"sampler.source={self.source}"])
        return run_policy_episode(None, config, grid_map, start, settings, rng, fixed_omega=self.omega)
