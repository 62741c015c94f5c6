"""Gymnasium adapter over :class:`envs.task.ExplorationTask`, for users of other RL libraries."""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .maps import GridMap
from .task import EMBEDDED_MAPS, ExplorationTask, TaskConfig
from .viewer import FrameWindow, task_caption

# the picture of render(): belief value -> colour (0 free, 1 occupied, -1 unknown = the last row)
BELIEF_COLOURS = np.array([[255, 255, 255], [0, 0, 0], [128, 128, 128]], dtype=np.uint8)
ROBOT_COLOUR = np.array([230, 30, 30], dtype=np.uint8)
PATH_COLOUR = np.array([242, 142, 142], dtype=np.uint8)  # the robot's red, halfway to white
CANDIDATE_COLOUR = np.array([40, 90, 255], dtype=np.uint8)


class ExplorationGymEnv(gym.Env):
    """The same episodes as :class:`envs.torchrl_env.ExplorationEnv`, as a ``gymnasium.Env``.

    Observations are the dict of :class:`envs.task.ExplorationTask`; the action is a
    ``Discrete(K + 1)`` (``K`` = stop); ``info`` holds path length, step length, entropy,
    explored rate, the stop reason and the action mask. Seed with ``reset(seed=...)``.

    Rendering (``render_mode``): ``"rgb_array"``: ``render()`` returns the ``(h, w, 3)`` uint8
    picture of the current map, one pixel per cell: belief free white, unknown grey, occupied
    black, the cells the robot drove through light red, the candidates blue, the robot red.
    ``"human"``: the same picture in a live matplotlib window (``envs.viewer``), redrawn at every
    ``reset`` and ``step`` as gymnasium's convention is (``render()`` returns None), at most
    ``metadata["render_fps"]`` frames a second; headless, matplotlib draws off-screen (Agg).
    ``close()`` closes the window.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        maps: GridMap | str | Sequence[GridMap | str] = EMBEDDED_MAPS / "train",
        config: TaskConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}")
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
                "unexplored_cells": spaces.Box(0.0, float(h * w), shape=(1,), dtype=np.float32),
                "candidate_true_gain": spaces.Box(0.0, float(self.task.sensor.max_gain), shape=(k,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Discrete(k + 1)
        self.render_mode = render_mode
        self.window: FrameWindow | None = None  # render_mode="human": opened at the first frame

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
        if self.render_mode == "human":
            self.render()
        return obs, self._info({"action_mask": obs["action_mask"]})

    def step(self, action):
        obs, reward, terminated, truncated, info = self.task.step(action, self.np_random)  # the task checks the action
        info["action_mask"] = obs["action_mask"]
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The picture of the class docstring: returned (``"rgb_array"``) or shown in the live
        window (``"human"``, returns None)."""
        if self.render_mode is None:
            return None
        frame = self.frame()
        if self.render_mode == "rgb_array":
            return frame
        if self.window is None:
            self.window = FrameWindow("lags_rl/Exploration-v0", fps=self.metadata["render_fps"])
        self.window.show(frame, task_caption(self.task))
        return None

    def frame(self) -> np.ndarray:
        """``(h, w, 3)`` uint8, one pixel per cell: belief (free white, unknown grey, occupied
        black), the driven path light red, candidates blue, the robot red."""
        world = self.task.world
        if world is None:
            raise RuntimeError("call reset() before render()")
        rgb = BELIEF_COLOURS[world.belief.array.astype(np.int64)]  # -1 indexes the last row (grey)
        cells = world.robots[0].driven_cells()
        rgb[cells[:, 0], cells[:, 1]] = PATH_COLOUR
        pts = self.task.candidates.points
        rgb[pts[:, 0], pts[:, 1]] = CANDIDATE_COLOUR
        rgb[world.position] = ROBOT_COLOUR
        return rgb

    def close(self) -> None:
        """Close the live window (``render_mode="human"``), if one is open."""
        if self.window is not None:
            self.window.close()
            self.window = None
        super().close()


ENV_ID = "lags_rl/Exploration-v0"
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="envs.gym_env:ExplorationGymEnv")
