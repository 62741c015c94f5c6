"""Gymnasium adapter over :class:`envs.task.ExplorationTask`, for users of other RL libraries."""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .maps import GridMap
from .task import EMBEDDED_MAPS, ExplorationTask, TaskConfig


class ExplorationGymEnv(gym.Env):
    """The same episodes as :class:`envs.torchrl_env.ExplorationEnv`, as a ``gymnasium.Env``.

    Observations are the dict of :class:`envs.task.ExplorationTask`; the action is a
    ``Discrete(K + 1)`` (``K`` = stop); ``info`` holds path length, step length, entropy,
    explored rate, the stop reason and the action mask. Seed with ``reset(seed=...)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        maps: GridMap | str | Sequence[GridMap | str] = EMBEDDED_MAPS / "train",
        config: TaskConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.task = ExplorationTask(maps, config)
        k = self.task.config.max_candidates
        image_h, image_w = self.task.image_size
        h, w = self.task.grid_extent  # cells: a map larger than the image is downsampled into it
        longest = float(h * w) * np.sqrt(2.0)  # no path is longer than visiting every cell
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0.0, 1.0, shape=(3, image_h, image_w), dtype=np.float32),
                "position": spaces.Box(0, max(h, w), shape=(2,), dtype=np.int64),
                "candidate_points": spaces.Box(0, max(h, w), shape=(k, 2), dtype=np.int64),
                "candidate_mi": spaces.Box(0.0, float(self.task.sensor.max_gain), shape=(k,), dtype=np.float32),
                "candidate_distance": spaces.Box(0.0, longest, shape=(k,), dtype=np.float32),
                "candidate_clearance": spaces.Box(0.0, float(max(h, w)), shape=(k,), dtype=np.float32),
                "candidate_is_local": spaces.MultiBinary(k),
                "candidate_mask": spaces.MultiBinary(k),
                "action_mask": spaces.MultiBinary(k + 1),
                "explored_rate": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Discrete(k + 1)
        self.render_mode = render_mode

    def _info(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        world = self.task.world
        info = {
            "path_length": world.path_length,
            "entropy": world.entropy,
            "explored_rate": world.explored_rate,
            "stop_reason": self.task.stop_reason,
        }
        if extra:
            info.update(extra)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self.task.reset(self.np_random)
        return obs, self._info({"action_mask": obs["action_mask"]})

    def step(self, action):
        obs, reward, terminated, truncated, info = self.task.step(int(action), self.np_random)
        info["action_mask"] = obs["action_mask"]
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """RGB image of the belief (free white, unknown grey, occupied black), robot red,
        candidates blue."""
        if self.render_mode != "rgb_array":
            return None
        world = self.task.world
        palette = np.array([[255, 255, 255], [0, 0, 0], [128, 128, 128]], dtype=np.uint8)
        rgb = palette[world.belief.array.astype(np.int64)]  # -1 indexes the last row (grey)
        pts = self.task.candidates.points
        rgb[pts[:, 0], pts[:, 1]] = (40, 90, 255)
        rgb[world.position] = (230, 30, 30)
        return rgb


ENV_ID = "lags_rl/Exploration-v0"
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="envs.gym_env:ExplorationGymEnv")
