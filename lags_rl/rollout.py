"""One deterministic episode of a trained policy: what the evaluation and the periodic
in-training evaluation both run. :func:`drive_episode` is the loop of every learned method (the
(omega, stop) network here, the candidate pointer on the group env in
:mod:`lags_rl.methods.team_learned`); :func:`run_policy_episode` is the (omega, stop) one.

The episode's task is the policy's training task (``config.env``: candidates, image plane,
reward) with the evaluation's sensor, step limit and success rate (``settings``), the given
start, and the policy's own image size (``config.env.image_size``, which its network was built
for): a map larger than it is seen downsampled to fit (:class:`envs.task.ExplorationTask`), so a
trained policy runs on any map size. Without an image size (a policy stand-in that reads no
image) the image is the map's size. The config passed in is not changed.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.envs.utils import step_mdp

from envs import GridMap

from .config import TrainConfig, episode_on_map
from .episode import Cell, EpisodeResult, EpisodeSettings
from .lags_head import STOP, decision_head
from .team_env import make_team_env


def episode_config(config: TrainConfig, grid_map: GridMap, start: Cell, settings: EpisodeSettings) -> TrainConfig:
    """A copy of ``config`` whose task runs one evaluation episode on ``grid_map``."""
    image_size = tuple(config.env.image_size or (grid_map.height, grid_map.width))
    task = dataclasses.replace(
        config.env,
        max_steps=settings.max_steps,
        sensor_radius=settings.sensor_radius,
        sensor_beams=settings.sensor_beams,
        rho=settings.rho,
        image_size=image_size,  # the network's: a larger map is downsampled, not the image grown
        start=tuple(start),
        trace_cells=True,
    )
    return episode_on_map(config, task, grid_map.name)


def run_policy_episode(
    policy,
    config: TrainConfig,
    grid_map: GridMap,
    start: Cell,
    settings: EpisodeSettings,
    rng: np.random.Generator,
    learned_stop: bool = True,
) -> EpisodeResult:
    """One deterministic episode of ``policy`` (omega: the Beta's mean, stop: the Bernoulli's mode;
    see :mod:`lags_rl.models`) on the group env with one robot, the decision rule of ``config``
    (:class:`lags_rl.lags_head.LagsDecision`) picking the candidate.

    ``learned_stop=False`` ignores the policy's stop action: the episode then ends when no
    candidate is left (or at the step limit), as for the baselines.
    """
    config = episode_config(config, grid_map, start, settings)
    env = make_team_env([grid_map], config, seed=int(rng.integers(2**31)))
    decide = decision_head(config)

    def act(td):
        td = policy(td)
        if not learned_stop:
            td.set(STOP, torch.zeros_like(td.get(STOP)))
        return decide(td)

    try:
        steps, decide_s = drive_episode(env, act, InteractionType.DETERMINISTIC)
        task = env.base_env._env.task
    finally:
        env.close()
    decide_s += task.sampling_s  # a decision includes proposing its candidates
    return EpisodeResult.from_world(task.world, steps, task.stop_reason or "max_steps", decide_s, settings.rho)


def drive_episode(env, act, interaction: InteractionType) -> tuple[int, float]:
    """One episode of the torchrl ``env`` from its reset, without gradients and with the policy's
    ``interaction`` type (deterministic: the mean or mode of each head): ``act(td)`` returns the
    tensordict with the decision's action set. Returns the decisions and the seconds ``act`` took."""
    decide_s, steps = 0.0, 0
    with torch.no_grad(), set_interaction_type(interaction):
        td = env.reset()
        while True:
            tic = time.perf_counter()
            td = act(td)
            decide_s += time.perf_counter() - tic
            td = env.step(td)
            steps += 1
            if bool(td.get(("next", "done")).any()):
                return steps, decide_s
            td = step_mdp(td)
