"""
# Multi-robot exploration

N robots with a range sensor map one unknown 2D grid together: they share one belief (perfect
communication), and at every decision each robot picks one of its candidate cells, keeps its
current target, or stops. This module is a thin PettingZoo ``ParallelEnv`` adapter over the
team task :class:`envs.task.ExplorationTask` (``TaskConfig(robots=N)``): the sensor, belief,
planner, candidates, observation and reward are the task's; this module only names the agents,
declares the spaces and draws the pictures.

| Import               | `from envs.multi_robot import MultiRobotExplorationEnv` (also `envs.MultiRobotExplorationEnv`, `envs.multi_robot.parallel_env(...)`, AEC: `envs.multi_robot.env(...)`) |
|----------------------|--------------------------------------------------------------------|
| Actions              | Discrete                                                           |
| Parallel API         | Yes                                                                |
| Manual Control       | No                                                                 |
| Agents               | `agents = ['robot_0', 'robot_1', ..., 'robot_{N-1}']`              |
| Agents               | N = `TaskConfig.robots`, 1 to 8                                    |
| Action Shape         | `Discrete(K + 2)` (`Discrete(K + 1)` with one robot), K = `TaskConfig.max_candidates` |
| Action Values        | `0..K-1` drive to that candidate, `K` stop, `K + 1` keep the current target |
| Observation Shape    | `Dict` per robot (table below); `image` is (5, H, W) ((3, H, W) with one robot) |
| Observation Values   | image in [0, 1]; cells in [0, H-1] x [0, W-1] (-1, -1: no target); masks 0/1 |
| State Shape          | (3, H, W) float32                                                  |
| State Values         | [0, 1]                                                             |

(H, W) is ``TaskConfig.image_size``, or the largest of the maps; cells (positions, candidates,
targets) are in map coordinates, bounded by the largest map where a map is larger than the image
(it is then seen downsampled in the image and the state: ``envs.task.ExplorationTask``).

```python
from envs import TaskConfig
from envs.multi_robot import MultiRobotExplorationEnv

env = MultiRobotExplorationEnv("maps/train", TaskConfig(robots=4, candidate_source="frontier"),
                               render_mode="rgb_array")
observations, infos = env.reset(seed=0)
while env.agents:
    actions = {a: env.action_space(a).sample(mask=observations[a]["action_mask"]) for a in env.agents}
    observations, rewards, terminations, truncations, infos = env.step(actions)
frame = env.render()  # (H * s, W * s, 3) uint8
```

### Observations

One ``gymnasium.spaces.Dict`` per robot, the robot's own view (K = ``max_candidates``, N robots):

| key | shape, dtype | meaning |
|---|---|---|
| `image` | (5, H, W) float32 | belief as occupancy probability (free 0, unknown 0.5, occupied 1; padding 1), this robot's cell, its valid candidates (1, or its MI share with `candidate_plane="gain"`), the teammates' cells, the teammates' current targets. With one robot only the first three planes. |
| `position` | (2,) int64 | the robot's cell (row, col) |
| `candidate_points` | (K, 2) int64 | candidate cells; empty slots are zero |
| `candidate_mi` | (K,) float32 | exact MI gain (cells a scan there would reveal) |
| `candidate_distance` | (K,) float32 | shortest path length from this robot, in cells |
| `candidate_clearance` | (K,) float32 | distance to the nearest known obstacle |
| `candidate_is_local` | (K,) bool (`MultiBinary`) | proposed by the local round of the sampler |
| `candidate_mask` | (K,) bool (`MultiBinary`) | the slot holds a candidate |
| `candidate_near_teammate` | (K,) bool (`MultiBinary`) | within `teammate_radius` of a teammate's current target (N > 1 only) |
| `candidate_teammate_distance` | (K,) float32 | shortest path length to the candidate of any teammate that has not stopped, in cells; inf where none reaches it; empty slots zero (N > 1 only) |
| `teammate_positions` | (N-1, 2) int64 | the other robots' cells, in robot order (N > 1 only) |
| `teammate_targets` | (N-1, 2) int64 | their current targets, (-1, -1) for none (N > 1 only) |
| `explored_rate` | (1,) float32 | known-free cells of the explored component over its size |
| `unexplored_cells` | (1,) float32 | cells of that component not yet known free (the true area still to explore) |
| `candidate_true_gain` | (K,) float32 | cells of that component, not yet known free, that a scan at the candidate reveals on the true map (for a privileged teacher; a policy must not read it) |
| `action_mask` | (K + 2,) int8 (`MultiBinary`) | valid actions: the filled candidate slots (minus those near a teammate's target with `mask_teammate_targets=True`), stop (always), continue (while the robot has a target). A stopped robot: stop only. |

### Actions

``Discrete(K + 2)``: ``i < K`` sends the robot to candidate ``i``; ``K`` stops it for the rest of
the episode; ``K + 1`` keeps its current target (valid while it has one). An empty slot or
"continue" without a target wastes the decision: the robot stays and gets
``-invalid_action_penalty``. Anything else is refused with a one-line ``ValueError`` naming the
agent, the value and the actions allowed: an integer outside ``[0, K + 1]``, a float (even
``2.0``), a bool, a string; integers of any numpy / torch integer dtype are accepted. (A
candidate masked by ``mask_teammate_targets=True`` is still driven to if chosen: that part of
the mask is advice.) ``step`` needs an action for every
robot that has not stopped; a stopped robot's action may be omitted and is ignored.

### Time model

All robots move at the same speed, one cell per unit of time (a diagonal step costs its length),
scanning at every cell into the one shared belief (perfect communication). At each decision every
robot that has not stopped picks a target; then all advance along their shortest paths at once
until the first one arrives; then every robot decides again (a robot on its way may keep its
target). A robot that stops stays where it is. With one robot this is the single-robot task: the
robot drives all the way to its target (the episode equals the Gymnasium adapter's
``ExplorationGymEnv`` for the same seed and actions).

### Rewards

Robot i, which drove a path length ``L_i`` during a decision in which the team lowered the map
entropy from ``H_{t-1}`` to ``H_t`` (one bit per unknown cell), gets

    r_i = (H_{t-1} - H_t) / G_max - path_weight * L_i / R

(``G_max``: the most cells one scan can reveal; ``R``: the sensor radius). A robot that has stopped
gets 0. When the last robot stops, every robot also gets the terminal reward: ``+1`` if the
explored rate is above ``rho`` (0.95), else ``-0.2``.

### Termination and truncation

Team episodes: every robot stays in ``agents`` until the episode ends, then all leave at once
(``terminations`` and ``truncations`` always hold every agent, with the same value). The episode
is *terminated* when every robot has stopped, or when no robot has a candidate or a target left;
it is *truncated* after ``max_steps`` team decisions. After that, call ``reset()``.

### Infos

The same numeric keys for every robot at every step, the reset included (so that torchrl can
build its specs from the reset):

| key | meaning |
|---|---|
| `explored_rate` | the team's explored rate |
| `entropy` | unknown cells of the shared belief |
| `path_length` | total path of all robots, in cells |
| `step_length` | path driven by all robots in the last decision (0 at reset) |
| `elapsed` | team time (unit speed: the time the robots have been moving) |
| `robot_path_length` | this robot's own path |
| `robot_step_length` | this robot's path in the last decision |
| `stopped` | this robot has stopped (bool) |
| `stop_reason` | index into `envs.task.STOP_REASONS`: 0 running, 1 terminal (all stopped), 2 no candidates, 3 max steps, 4 rho passed (`end_at_rho`) |

### State

``state()`` (``state_space``: ``Box(0, 1, (3, H, W), float32)``), for a centralised critic: the
belief as occupancy probability (plane 0 of every robot's image), a plane with every robot's
cell, a plane with every robot's current target.

### Render

``render_mode="rgb_array"``: ``render()`` returns an ``(h * s, w * s, 3)`` uint8 image of the
current map (``h x w``) upscaled ``s = render_scale`` times without smoothing (default: the smallest factor making the
longer side of ``image_size``, or of the largest map if that is larger, at least 512 pixels).
Free cells white, unknown grey, occupied black; each robot has a colour of :data:`ROBOT_COLOURS` (8, in robot order): the cells it drove
through in a light tint, its cell filled in full colour (with a black outline when ``s >= 3``),
its current target as an outline in its colour (when ``s >= 3``).

``render_mode="human"``: the same picture in a live matplotlib window (``envs.viewer``), redrawn
at every ``reset`` and ``step`` (and ``render()``, which then returns None), at most
``metadata["render_fps"]`` frames a second, with a caption line (decision, explored rate, path,
stopped robots); ``close()`` closes it. Without a display matplotlib draws off-screen (Agg), so
it also runs headless. ``pettingzoo.test.render_test`` passes over both modes.

### Seeding

``reset(seed=s)`` draws the episode (map, starts, candidates) from ``np.random.default_rng(s)``,
the generator the Gymnasium adapter's ``np_random`` is, so the same seed gives the same episode
as ``ExplorationTask`` driven with ``np.random.default_rng(s)``; ``reset()`` without a seed goes
on with the same generator.

### Arguments

``MultiRobotExplorationEnv(maps=EMBEDDED_MAPS / "train", config=None, render_mode=None, *,
render_scale=None)``: ``maps`` (a map, a path to a PNG or a folder of them, or a list; one is
drawn per episode; an ``envs.map_stream.MapStream`` among them draws a fresh generated map for
its share of the episodes, docs/maps.md), ``config`` (``envs.task.TaskConfig``; ``robots`` sets N, the other settings
are those of the single-robot task plus ``starts``, ``start_spread``, ``allow_shared_starts``,
``teammate_radius`` and ``mask_teammate_targets``), ``render_mode`` (``None``,
``"human"`` or ``"rgb_array"``), ``render_scale`` (an integer >= 1).

### Version History

* v0: Initial version.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .maps import GridMap
from .task import EMBEDDED_MAPS, STOP_REASONS, ExplorationTask, TaskConfig
from .viewer import FrameWindow, task_caption

# one colour per robot (RGB, ColorBrewer Set1 without its grey, plus cyan): distinct from the
# belief's white, grey and black
ROBOT_COLOURS = np.array(
    [
        [228, 26, 28],  # red
        [55, 126, 184],  # blue
        [77, 175, 74],  # green
        [152, 78, 163],  # purple
        [255, 127, 0],  # orange
        [166, 86, 40],  # brown
        [247, 129, 191],  # pink
        [23, 190, 207],  # cyan
    ],
    dtype=np.uint8,
)
# belief value -> colour: 0 free white, 1 occupied black, -1 unknown grey (index -1 = last row)
_BELIEF_COLOURS = np.array([[255, 255, 255], [0, 0, 0], [128, 128, 128]], dtype=np.uint8)
_OUTLINE = np.array([0, 0, 0], dtype=np.uint8)
RENDER_SIDE = 512  # the default render_scale makes the longer image side at least this many pixels
INFO_KEYS = ("explored_rate", "entropy", "path_length", "step_length", "elapsed", "robot_path_length",
             "robot_step_length", "stopped", "stop_reason")


def path_tint(colour: np.ndarray) -> np.ndarray:
    """The light tint of a robot colour that marks the cells it drove through."""
    return ((colour.astype(np.int64) + 255) // 2).astype(np.uint8)


def robot_observation_space(task: ExplorationTask) -> spaces.Dict:
    """The space of one robot's observation of ``task`` (the keys of ``task.observation``)."""
    k, n = task.config.max_candidates, task.n_robots
    image_h, image_w = task.image_size
    h, w = task.grid_extent  # cells: a map larger than the image is downsampled into it
    last = np.array([h - 1, w - 1], dtype=np.int64)
    longest = float(h * w) * np.sqrt(2.0)  # no path is longer than visiting every cell
    entries: dict[str, spaces.Space] = {
        "image": spaces.Box(0.0, 1.0, shape=(3 if n == 1 else 5, image_h, image_w), dtype=np.float32),
        "position": spaces.Box(np.zeros(2, dtype=np.int64), last, dtype=np.int64),
        "candidate_points": spaces.Box(np.zeros((k, 2), dtype=np.int64), np.broadcast_to(last, (k, 2)).copy(),
                                       dtype=np.int64),
        "candidate_mi": spaces.Box(0.0, float(task.sensor.max_gain), shape=(k,), dtype=np.float32),
        "candidate_distance": spaces.Box(0.0, longest, shape=(k,), dtype=np.float32),
        "candidate_clearance": spaces.Box(0.0, float(max(h, w)), shape=(k,), dtype=np.float32),
        "candidate_is_local": spaces.MultiBinary(k),
        "candidate_mask": spaces.MultiBinary(k),
        "action_mask": spaces.MultiBinary(task.n_actions),
        "explored_rate": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
        "unexplored_cells": spaces.Box(0.0, float(h * w), shape=(1,), dtype=np.float32),
        "candidate_true_gain": spaces.Box(0.0, float(task.sensor.max_gain), shape=(k,), dtype=np.float32),
    }
    if n > 1:
        mates = np.broadcast_to(last, (n - 1, 2)).copy()
        entries["candidate_near_teammate"] = spaces.MultiBinary(k)
        entries["candidate_teammate_distance"] = spaces.Box(0.0, np.inf, shape=(k,), dtype=np.float32)
        entries["teammate_positions"] = spaces.Box(np.zeros((n - 1, 2), dtype=np.int64), mates, dtype=np.int64)
        entries["teammate_targets"] = spaces.Box(np.full((n - 1, 2), -1, dtype=np.int64), mates, dtype=np.int64)
    return spaces.Dict(entries)


class MultiRobotExplorationEnv(ParallelEnv):
    """N robots exploring one map as a PettingZoo ``ParallelEnv``; see the module docstring."""

    metadata = {"render_modes": ["human", "rgb_array"], "name": "lags_multi_robot_exploration_v0", "is_parallelizable": True,
                "render_fps": 4}

    def __init__(
        self,
        maps: GridMap | str | Sequence[GridMap | str] = EMBEDDED_MAPS / "train",
        config: TaskConfig | None = None,
        render_mode: str | None = None,
        *,
        render_scale: int | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.task = ExplorationTask(maps, config)
        h, w = self.task.image_size
        if render_scale is None:  # the render shows the map itself, which may be larger than the image
            render_scale = max(1, -(-RENDER_SIDE // max(self.task.grid_extent)))
        if not isinstance(render_scale, (int, np.integer)) or render_scale < 1:
            raise ValueError(f"render_scale: expected an integer >= 1, got {render_scale!r}")
        self.render_mode = render_mode
        self.render_scale = int(render_scale)
        self.possible_agents = [f"robot_{i}" for i in range(self.task.n_robots)]
        self.agents: list[str] = []
        # one space object per agent, built once (PettingZoo requires the same object every call)
        self.observation_spaces = {agent: robot_observation_space(self.task) for agent in self.possible_agents}
        self.action_spaces = {agent: spaces.Discrete(self.task.n_actions) for agent in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, shape=(3, h, w), dtype=np.float32)
        self.np_random: np.random.Generator | None = None
        self._observations: list[dict[str, np.ndarray]] | None = None  # the task's, of the last reset / step
        self._robot_paths = [0.0] * self.task.n_robots  # each robot's path before the last step
        self.window: FrameWindow | None = None  # render_mode="human": opened at the first frame

    @property
    def config(self) -> TaskConfig:
        return self.task.config

    def observation_space(self, agent: str) -> spaces.Dict:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    # ----------------------------------------------------------------- episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode (``options`` is accepted and unused); returns (observations, infos)."""
        if seed is not None or self.np_random is None:
            self.np_random = np.random.default_rng(seed)
        self._observations = self.task.reset_team(self.np_random)
        self._robot_paths = [0.0] * self.task.n_robots
        self.agents = list(self.possible_agents)
        if self.render_mode == "human":
            self.render()
        return self._agent_observations(), self._infos(0.0)

    def step(self, actions: dict[str, Any]):
        """One team decision; ``actions`` maps each robot that has not stopped to its action."""
        if not self.agents:
            raise RuntimeError("the episode is over (or never started): call reset()")
        unknown = sorted(set(actions) - set(self.possible_agents), key=str)
        if unknown:
            raise ValueError(f"step: unknown agent(s) {unknown}; the agents are {self.possible_agents}")
        team = []
        for i, agent in enumerate(self.possible_agents):
            if agent in actions:  # a float, a bool, out of range ...: a one-line error (a stopped robot's too)
                team.append(self.task.check_action(actions[agent], agent))
            elif self.task.stopped[i]:
                team.append(self.task.stop_action)  # ignored by the task
            else:
                raise ValueError(f"step: no action for {agent} (it has not stopped)")
        self._robot_paths = [robot.path_length for robot in self.task.world.robots]
        self._observations, rewards, terminated, truncated, info = self.task.step_team(team, self.np_random)
        observations = self._agent_observations()
        infos = self._infos(info["step_length"])
        reward = dict(zip(self.possible_agents, rewards))
        terminations = dict.fromkeys(self.possible_agents, bool(terminated))
        truncations = dict.fromkeys(self.possible_agents, bool(truncated))
        if terminated or truncated:
            self.agents = []  # team episode: everybody leaves at once
        if self.render_mode == "human":
            self.render()
        return observations, reward, terminations, truncations, infos

    def _agent_observations(self) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for agent, obs in zip(self.possible_agents, self._observations):
            obs = dict(obs)
            obs["action_mask"] = obs["action_mask"].astype(np.int8)  # the PettingZoo / gymnasium mask dtype
            out[agent] = obs
        return out

    def _infos(self, step_length: float) -> dict[str, dict[str, Any]]:
        task, world = self.task, self.task.world
        team = {
            "explored_rate": float(world.explored_rate),
            "entropy": float(world.entropy),
            "path_length": float(world.path_length),
            "step_length": float(step_length),
            "elapsed": float(world.elapsed),
        }
        reason = float(STOP_REASONS.index(task.stop_reason))
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            robot = world.robots[i]
            infos[agent] = {
                **team,
                "robot_path_length": float(robot.path_length),
                "robot_step_length": float(robot.path_length - self._robot_paths[i]),
                "stopped": bool(task.stopped[i]),
                "stop_reason": reason,
            }
        return infos

    def _require_episode(self) -> list[dict[str, np.ndarray]]:
        if self._observations is None:
            raise RuntimeError("call reset() first")
        return self._observations

    # ----------------------------------------------------------------- state and render
    def state(self) -> np.ndarray:
        """(3, H, W) float32: belief (occupancy probability), every robot's cell, every current target."""
        observations = self._require_episode()
        state = np.zeros(self.state_space.shape, dtype=np.float32)
        state[0] = observations[0]["image"][0]
        f = self.task.image_factor  # cell (r, c) is pixel (r // f, c // f) of a downsampled map
        for robot in self.task.world.robots:
            state[1][robot.position[0] // f, robot.position[1] // f] = 1.0
        for target in self.task.targets:
            if target is not None:
                state[2][target[0] // f, target[1] // f] = 1.0
        return state

    def render(self) -> np.ndarray | None:
        """The belief with every robot's path, cell and target (module docstring): returned as an
        RGB array (``"rgb_array"``), or drawn into the live window (``"human"``, returns None)."""
        if self.render_mode is None:
            return None
        frame = self.frame()
        if self.render_mode == "rgb_array":
            return frame
        if self.window is None:
            self.window = FrameWindow(self.metadata["name"], fps=self.metadata["render_fps"])
        self.window.show(frame, task_caption(self.task))
        return None

    def frame(self) -> np.ndarray:
        """``(h * s, w * s, 3)`` uint8: the picture of ``render()`` (module docstring)."""
        self._require_episode()
        world, s = self.task.world, self.render_scale
        rgb = _BELIEF_COLOURS[world.belief.array.astype(np.int64)]
        for i, robot in enumerate(world.robots):
            cells = robot.driven_cells()
            rgb[cells[:, 0], cells[:, 1]] = path_tint(ROBOT_COLOURS[i])
        big = np.repeat(np.repeat(rgb, s, axis=0), s, axis=1)
        for i, (robot, target) in enumerate(zip(world.robots, self.task.targets)):
            colour = ROBOT_COLOURS[i]
            if target is not None and s >= 3:
                _outline(big, target, s, colour)
            r, c = robot.position
            big[r * s : (r + 1) * s, c * s : (c + 1) * s] = colour
            if s >= 3:
                _outline(big, robot.position, s, _OUTLINE)
        return big

    def close(self) -> None:
        """Close the live window (``render_mode="human"``), if one is open."""
        if self.window is not None:
            self.window.close()
            self.window = None


def _outline(image: np.ndarray, cell: tuple[int, int], s: int, colour: np.ndarray) -> None:
    """A one-pixel square around the ``s x s`` block of ``cell``."""
    r, c = cell[0] * s, cell[1] * s
    image[r, c : c + s] = colour
    image[r + s - 1, c : c + s] = colour
    image[r : r + s, c] = colour
    image[r : r + s, c + s - 1] = colour


def parallel_env(**kwargs) -> MultiRobotExplorationEnv:
    """The ParallelEnv, as PettingZoo's own env modules name it."""
    return MultiRobotExplorationEnv(**kwargs)


def env(**kwargs):
    """The same env through PettingZoo's AEC API (``pettingzoo.utils.parallel_to_aec``)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(MultiRobotExplorationEnv(**kwargs))
