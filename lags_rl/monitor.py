"""What a training run writes to TensorBoard (``runs/<name>/``).

Every update: each loss term, the total, the entropy, the learning rate, the gradient norm,
frames/s, the omega distribution and the stop rate of the batch. Every finished episode: its
return, path length, explored rate, efficiency, steps and whether it ended by the stop action.
Every ``image_every`` updates: a picture of the batch's last belief with the robot's path and the
candidates. Every ``eval_every`` updates: the deterministic policy on the evaluation maps,
path length to 95 % against nearest frontier from the same starts. Once: the config as text
and hparams.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from envs import find_maps, load_map

from .config import TrainConfig, dump_config, to_dict
from .methods import EpisodeSettings, make_method
from .methods.lags import run_policy_episode


class RunLogger:
    """Thin layer over torchrl's TensorboardLogger (its SummaryWriter for text and images)."""

    def __init__(self, logger, config: TrainConfig) -> None:
        self.logger = logger
        self.writer = logger.experiment
        self.config = config
        self._eval_jobs: list[tuple[Any, tuple[int, int], float | None]] | None = None

    def log_config(self) -> None:
        self.writer.add_text("config", "```yaml\n" + dump_config(self.config) + "\n```", 0)
        flat = {}
        for section, values in to_dict(self.config).items():
            if isinstance(values, dict):
                for key, value in values.items():
                    if isinstance(value, (int, float, str, bool)):
                        flat[f"{section}.{key}"] = value
            else:
                flat[section] = values
        try:
            self.logger.log_hparams(flat)
        except Exception:  # noqa: BLE001 - hparams are a convenience; never stop a run for them
            pass

    def log_update(self, counters: dict[str, int], stats: dict[str, float], batch: TensorDictBase,
                   episodes: dict[str, torch.Tensor]) -> None:
        step = counters["frames"]
        for name, value in stats.items():
            self.logger.log_scalar(f"train/{name}", value, step=step)
        omega = batch.get(("action", "omega")).reshape(-1)
        stop = batch.get(("action", "stop")).reshape(-1)
        self.writer.add_histogram("policy/omega", omega, step)
        self.logger.log_scalar("policy/omega_mean", float(omega.mean()), step=step)
        self.logger.log_scalar("policy/stop_rate", float(stop.float().mean()), step=step)
        self.logger.log_scalar("progress/updates", counters["updates"], step=step)
        self.logger.log_scalar("progress/episodes", counters["episodes"], step=step)
        for name, values in episodes.items():
            for value in values.tolist():
                self.logger.log_scalar(f"episode/{name}", value, step=step)

    def log_rollout_image(self, counters: dict[str, int], batch: TensorDictBase) -> None:
        """The last belief of the batch (free white, unknown grey, wall black), the robot's
        positions over the batch in red, the last candidates in blue."""
        image = batch.get("image")[-1].numpy()
        belief = image[0]
        rgb = np.stack([1.0 - belief] * 3, axis=-1)
        positions = batch.get("position").reshape(-1, 2).numpy()
        done = batch.get(("next", "done")).reshape(-1).numpy()
        last_start = int(np.flatnonzero(done[:-1])[-1] + 1) if done[:-1].any() else 0
        for r, c in positions[last_start:]:
            rgb[r, c] = (0.9, 0.1, 0.1)
        mask = batch.get("candidate_mask")[-1].numpy()
        for r, c in batch.get("candidate_points")[-1].numpy()[mask]:
            rgb[r, c] = (0.1, 0.3, 1.0)
        self.writer.add_image("rollout/belief_path_candidates", rgb, counters["frames"], dataformats="HWC")

    def log_evaluation(self, counters: dict[str, int], agent) -> None:
        """Deterministic episodes on the evaluation maps: path to 95 % relative to NF."""
        from .train import REPO

        settings = EpisodeSettings(max_steps=self.config.env.max_steps)
        if self._eval_jobs is None:  # fixed starts and NF references, computed once
            paths = [p if p.exists() else REPO / p for p in map(__import__("pathlib").Path, self.config.logger.eval_maps)]
            self._eval_jobs = []
            nf = make_method("nf")
            for path in find_maps(paths):
                grid_map = load_map(path)
                for e in range(self.config.logger.eval_episodes):
                    start = grid_map.random_start(np.random.default_rng([self.config.seed, e]))
                    reference = nf.run(grid_map, start, settings, np.random.default_rng(0)).path_length_to_95
                    self._eval_jobs.append((grid_map, start, reference))
        import copy

        policy = agent.get_policy_operator()
        ratios, explored, lengths = [], [], []
        for grid_map, start, reference in self._eval_jobs:
            result = run_policy_episode(policy, copy.deepcopy(self.config), grid_map, start, settings,
                                        np.random.default_rng(0))
            explored.append(result.explored_rate)
            lengths.append(result.path_length)
            if result.path_length_to_95 is not None and reference:
                ratios.append(result.path_length_to_95 / reference)
        step = counters["frames"]
        self.logger.log_scalar("eval/explored_rate", float(np.mean(explored)), step=step)
        self.logger.log_scalar("eval/path_length", float(np.mean(lengths)), step=step)
        self.logger.log_scalar("eval/reached_95", len(ratios) / len(self._eval_jobs), step=step)
        if ratios:
            self.logger.log_scalar("eval/path_to_95_vs_nf", float(np.mean(ratios)), step=step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
