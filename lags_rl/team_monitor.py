"""What a team training run (``model.kind=candidate``, :mod:`lags_rl.team_env`) writes to TensorBoard.

Every update: each loss term, the total, the entropy, the learning rate, the gradient norm,
frames/s (a frame is one team decision), and the share of robot decisions that chose stop,
"continue" and a candidate. Every finished episode (``episode/...``): the team return (the sum of
the robots' returns), the mean robot return, the makespan (the team's elapsed time, info
``elapsed``), the total path of all robots, the explored rate at the end, whether every robot
stopped (``stopped``) and the team decisions (``steps``). Every ``image_every`` updates: the batch's last belief with every robot's cell and current target.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase

from envs.multi_robot import ROBOT_COLOURS

from .monitor import RunLogger
from .team_env import team_key

TERMINAL = 1  # envs.task.STOP_REASONS.index("terminal")


def team_episode_stats(batch: TensorDictBase) -> dict[str, torch.Tensor]:
    """Per finished episode of a team batch ``[T]``: the values listed in the module docstring."""
    done = batch.get(("next", "done")).reshape(-1)
    if not done.any():
        return {}
    nxt = batch.get("next")
    returns = nxt.get(team_key("episode_reward")).reshape(len(done), -1)[done].float()

    def info(name: str) -> torch.Tensor:  # a team value: every robot holds the same, take robot 0's
        return nxt.get(team_key("info", name)).reshape(len(done), -1)[done, 0].float()

    return {
        "team_return": returns.sum(-1),
        "robot_return": returns.mean(-1),
        "makespan": info("elapsed"),
        "total_path": info("path_length"),
        "explored_rate": info("explored_rate"),
        "stopped": (info("stop_reason") == TERMINAL).float(),
        "steps": nxt.get("step_count").reshape(len(done), -1)[done, 0].float(),
    }


class TeamRunLogger(RunLogger):
    """:class:`lags_rl.monitor.RunLogger` for team batches (the config, hparams and the writer are
    the same; the per-update scalars and the picture are the team's)."""

    def log_update(self, counters: dict[str, int], stats: dict[str, float], batch: TensorDictBase,
                   episodes: dict[str, torch.Tensor]) -> None:
        step = counters["frames"]
        for name, value in stats.items():
            self.logger.log_scalar(f"train/{name}", value, step=step)
        action = batch.get(team_key("action")).reshape(-1)
        k = batch.get(team_key("action_mask")).shape[-1] - 2  # K candidates, then stop and continue
        self.logger.log_scalar("policy/stop_rate", float((action == k).float().mean()), step=step)
        self.logger.log_scalar("policy/continue_rate", float((action == k + 1).float().mean()), step=step)
        self.logger.log_scalar("policy/candidate_rate", float((action < k).float().mean()), step=step)
        self.logger.log_scalar("progress/updates", counters["updates"], step=step)
        self.logger.log_scalar("progress/episodes", counters["episodes"], step=step)
        for name, values in episodes.items():
            for value in values.tolist():
                self.logger.log_scalar(f"episode/{name}", value, step=step)

    def log_rollout_image(self, counters: dict[str, int], batch: TensorDictBase, size: int = 480) -> None:
        """The batch's last shared belief (free white, unknown grey, wall black) cropped to the map,
        every robot's cell filled in its colour (:data:`envs.multi_robot.ROBOT_COLOURS`) and its
        current target orange; upscaled by an integer factor to about ``size`` pixels."""
        image = batch.get(team_key("observation", "image"))
        last = image.reshape(-1, *image.shape[-4:])[-1]  # (N, C, H, W): every robot's view, same belief
        belief = last[0, 0].numpy()
        inside = np.argwhere(belief < 1.0)
        h, w = np.minimum(inside.max(axis=0) + 2, belief.shape) if len(inside) else belief.shape
        rgb = np.repeat((255 * (1.0 - belief[:h, :w, None])).astype(np.uint8), 3, axis=2)
        positions = batch.get(team_key("observation", "position")).reshape(-1, last.shape[0], 2)[-1].numpy()
        if last.shape[1] > 3:  # plane 4: the teammates' targets; over all robots, every robot's target
            targets = np.argwhere(last[:, 4, :h, :w].amax(0).numpy() > 0)
            rgb[targets[:, 0], targets[:, 1]] = (255, 200, 0)
        for i, (r, c) in enumerate(positions):
            rgb[r, c] = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        scale = max(1, round(size / max(h, w)))
        picture = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
        self.writer.add_image("rollout/team_belief_robots_targets", picture, counters["frames"], dataformats="HWC")
