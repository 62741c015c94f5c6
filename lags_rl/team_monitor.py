"""What a team training run (``model.kind=candidate``, :mod:`lags_rl.team_env`) writes to TensorBoard.

Every update: each loss term, the total, the entropy, the learning rate, the gradient norm,
frames/s (a frame is one team decision), and the share of robot decisions that chose stop,
"continue" and a candidate. Every finished episode (``episode/...``): the team return (the sum of
the robots' returns), the mean robot return, the makespan (the team's elapsed time, info
``elapsed``), the total path of all robots, the explored rate at the end, whether every robot
stopped (``stopped``) and the team decisions (``steps``). Every ``image_every`` updates: the
batch's last belief with every robot's driven path, cell and current target in its colour.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from envs.multi_robot import ROBOT_COLOURS

from .monitor import RunLogger, belief_rgb, driven_path, last_episode_start, upscaled_with_paths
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
        k = self.config.env.max_candidates  # K candidates, then stop and (teams) continue
        self.logger.log_scalar("policy/stop_rate", float((action == k).float().mean()), step=step)
        self.logger.log_scalar("policy/continue_rate", float((action == k + 1).float().mean()), step=step)
        self.logger.log_scalar("policy/candidate_rate", float((action < k).float().mean()), step=step)
        self.log_progress(counters, episodes)

    def log_rollout_image(self, counters: dict[str, int], batch: TensorDictBase, size: int = 480) -> None:
        """The batch's last shared belief (free white, unknown grey, wall black) cropped to the map,
        and in each robot's colour (:data:`envs.multi_robot.ROBOT_COLOURS`) the path it drove in
        the last episode (:func:`lags_rl.monitor.driven_path`), its cell, and a square around its
        current target; upscaled by an integer factor to about ``size`` pixels."""
        image = batch.get(team_key("observation", "image"))
        images = image.reshape(-1, *image.shape[-4:])  # (T, N, C, H, W): every robot sees the same belief
        first = last_episode_start(batch)
        rgb = belief_rgb(images[-1, 0, 0].numpy())
        robots = images.shape[1]
        positions = batch.get(team_key("observation", "position")).reshape(-1, robots, 2).numpy()[first:]
        colours = [ROBOT_COLOURS[i % len(ROBOT_COLOURS)] for i in range(robots)]
        paths = [(driven_path(images[first:, 0, 0].numpy(), positions[:, i]), colours[i]) for i in range(robots)]
        boxes = []
        if robots > 1:  # robot i's target is in a teammate's teammate_targets (robot 0's, or robot 1's for robot 0)
            mates = batch.get(team_key("observation", "teammate_targets")).reshape(-1, robots, robots - 1, 2)[-1].numpy()
            for i in range(robots):
                target = mates[1, 0] if i == 0 else mates[0, i - 1]
                if (target >= 0).all():
                    boxes.append((tuple(target), colours[i]))
        for (r, c), colour in zip(positions[-1], colours):
            rgb[r, c] = colour
        picture = upscaled_with_paths(rgb, paths, size, boxes)
        self.writer.add_image("rollout/team_belief_robots_targets", picture, counters["frames"], dataformats="HWC")
