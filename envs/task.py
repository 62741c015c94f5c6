"""The exploration task as an episodic decision problem, independent of any RL library.

:class:`ExplorationTask` owns the episode logic (maps, starts, candidates, observation, reward,
termination) in numpy; :class:`envs.torchrl_env.ExplorationEnv` and
:class:`envs.gym_env.ExplorationGymEnv` are thin adapters over it, so both behave identically.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import time

import numpy as np

from .candidates import CandidateSet, make_candidate_source
from .maps import GridMap, MapError, load_map
from .resources import data_path
from .sensor import FREE, OCCUPIED, UNKNOWN, BeamSensor
from .world import ExplorationWorld

STOP_REASONS = ("", "terminal", "no_candidates", "max_steps")
CANDIDATE_PLANES = ("binary", "gain")
# "gain" plane: a candidate shows as GAIN_PLANE_FLOOR + (1 - floor) * min(MI / G_max, 1), so a
# candidate is always visible and its brightness says how much one scan there would reveal
GAIN_PLANE_FLOOR = 0.25
# the maps this project generated itself (maps/train, maps/test), the default for training
EMBEDDED_MAPS = data_path("maps")


@dataclass
class TaskConfig:
    """Settings of an exploration episode (defaults: paper Table 2 where it gives a value)."""

    max_candidates: int = 25  # K: candidates per decision (20 global + 5 local in the paper)
    max_steps: int = 60  # decisions before the episode is truncated
    candidate_source: str = "frontier"  # where candidates come from: bo (the paper's), dense or frontier
    candidate_options: dict[str, Any] = field(default_factory=dict)  # options of the candidate source
    sensor_radius: float = 20.0  # range of the beam sensor, in cells
    sensor_beams: int = 720  # beams of the sensor (0.5 degree apart)
    rho: float = 0.95  # explored rate above which stopping is a success (eq. 12)
    stop_success_reward: float = 1.0  # terminal reward for stopping above rho (eq. 12)
    stop_failure_reward: float = -0.2  # terminal reward for stopping below rho (eq. 12)
    path_weight: float = 0.1  # lambda of the path-length cost in the reward
    invalid_action_penalty: float = 0.1  # reward lost by choosing an empty candidate slot
    start: tuple[int, int] | None = None  # fixed start cell; None = random every episode
    image_size: tuple[int, int] | None = None  # pad the image to this (H, W); None = largest map
    trace_cells: bool = False  # record the world's trace at every path cell (for evaluation)
    candidate_plane: str = "binary"  # image plane 3: "binary" (1 at each candidate) or "gain" (its MI gain)

    def __post_init__(self) -> None:
        if self.candidate_plane not in CANDIDATE_PLANES:
            raise ValueError(f"candidate_plane: expected one of {', '.join(CANDIDATE_PLANES)}, got {self.candidate_plane!r}")
        if self.max_candidates < 1:
            raise ValueError(f"max_candidates: must be >= 1, got {self.max_candidates}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps: must be >= 1, got {self.max_steps}")
        if self.image_size is not None:
            self.image_size = tuple(int(x) for x in self.image_size)


def resolve_maps(maps: GridMap | str | Sequence[GridMap | str]) -> list[GridMap]:
    """GridMaps from maps, paths (files or folders of PNGs) or a mix."""
    from .maps import find_maps

    items = [maps] if isinstance(maps, (GridMap, str)) or hasattr(maps, "__fspath__") else list(maps)
    out: list[GridMap] = []
    for item in items:
        if isinstance(item, GridMap):
            out.append(item)
        else:
            out.extend(load_map(p) for p in find_maps([item]))
    if not out:
        raise MapError("no maps given")
    return out


# belief -> occupancy probability (paper section 4.1: unknown cells have p = 0.5)
_BELIEF_TO_PROBABILITY = np.zeros(3, dtype=np.float32)
_BELIEF_TO_PROBABILITY[UNKNOWN] = 0.5
_BELIEF_TO_PROBABILITY[FREE] = 0.0
_BELIEF_TO_PROBABILITY[OCCUPIED] = 1.0


class ExplorationTask:
    """One robot exploring maps drawn at random; a decision picks a candidate or stops.

    Observation (numpy dict; K = ``max_candidates``):

    * ``image`` (3, H, W) float32: occupancy probability of the belief (free 0, unknown 0.5,
      occupied 1; padding counts as occupied), the robot's cell, the valid candidates' cells —
      the paper's combined image (section 5.2), padded to ``image_size``. With
      ``candidate_plane="gain"`` a candidate's pixel is ``0.25 + 0.75 * min(MI / G_max, 1)``
      instead of 1, so the network also sees what each candidate would reveal.
    * ``position`` (2,) int64: the robot's cell.
    * ``candidate_points`` (K, 2) int64, ``candidate_mi`` (K,) exact MI gain in cells,
      ``candidate_distance`` (K,) path length in cells, ``candidate_clearance`` (K,) distance to
      the nearest known obstacle, ``candidate_is_local`` (K,) bool, ``candidate_mask`` (K,) bool
      (valid slot). Empty slots are zero.
    * ``action_mask`` (K + 1,) bool: the valid candidates, then the stop action (always valid).
    * ``explored_rate`` (1,) float32.

    Action: an integer in [0, K]; ``i < K`` drives to candidate ``i``, ``K`` stops. Choosing an
    empty slot wastes the step: the robot stays and gets ``-invalid_action_penalty``.

    Reward of a decision ``t`` that moved the robot a path length ``L_t`` and lowered the map
    entropy from ``H_{t-1}`` to ``H_t`` (eq. 4, one bit per unknown cell):

        r_t = (H_{t-1} - H_t) / G_max - path_weight * L_t / R

    with ``G_max`` the most cells one scan can reveal (``sensor.max_gain``) and ``R`` the sensor
    radius, so both terms are about 1 for one full new scan / one sensor radius of driving.
    The stop action adds the terminal reward of eq. 12: ``+1`` if the explored rate is above
    ``rho`` (0.95), else ``-0.2``, and ends the episode (terminated). The episode also ends,
    terminated without a terminal reward, when no reachable candidate is left, and is truncated
    after ``max_steps`` decisions.
    """

    def __init__(self, maps: GridMap | str | Sequence[GridMap | str], config: TaskConfig | None = None) -> None:
        self.config = config if config is not None else TaskConfig()
        self.maps = resolve_maps(maps)
        self.sensor = BeamSensor(self.config.sensor_radius, self.config.sensor_beams)
        self.candidate_source = make_candidate_source(self.config.candidate_source, **self.config.candidate_options)
        if self.config.image_size is not None:
            self.image_size = tuple(int(x) for x in self.config.image_size)
        else:
            self.image_size = (max(m.height for m in self.maps), max(m.width for m in self.maps))
        for m in self.maps:
            if m.height > self.image_size[0] or m.width > self.image_size[1]:
                raise MapError(f"{m.source or m.name}: {m.height}x{m.width} map is larger than image_size {self.image_size}")
        self.world: ExplorationWorld | None = None
        self.candidates = CandidateSet.empty()
        self.steps = 0
        self.stop_reason = ""
        self.sampling_s = 0.0

    @property
    def n_actions(self) -> int:
        return self.config.max_candidates + 1

    # ----------------------------------------------------------------- episode
    def reset(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Start an episode on a random map from a random (or the configured) start cell."""
        grid_map = self.maps[int(rng.integers(len(self.maps)))]
        start = self.config.start if self.config.start is not None else grid_map.random_start(rng)
        self.world = ExplorationWorld(grid_map, start=start, sensor=self.sensor, trace_cells=self.config.trace_cells)
        self.steps = 0
        self.stop_reason = ""
        self.sampling_s = 0.0  # wall time spent proposing candidates this episode
        self._refresh_candidates(rng)
        return self.observation()

    def step(self, action: int, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Apply one decision; returns (observation, reward, terminated, truncated, info)."""
        world, cfg = self._require_world(), self.config
        action = int(action)
        if not 0 <= action <= cfg.max_candidates:
            raise ValueError(f"action {action} is outside [0, {cfg.max_candidates}]")
        self.steps += 1
        reward, terminated, moved = 0.0, False, 0.0
        if action == cfg.max_candidates:
            success = world.explored_rate > cfg.rho
            reward = cfg.stop_success_reward if success else cfg.stop_failure_reward
            terminated, self.stop_reason = True, "terminal"
        elif action >= len(self.candidates):
            reward = -cfg.invalid_action_penalty
        else:
            entropy_before = world.entropy
            moved = world.move_to(tuple(self.candidates.points[action]))
            reward = (entropy_before - world.entropy) / self.sensor.max_gain
            reward -= cfg.path_weight * moved / self.sensor.radius
            self._refresh_candidates(rng)
        if not terminated and len(self.candidates) == 0:
            terminated, self.stop_reason = True, "no_candidates"
        truncated = not terminated and self.steps >= cfg.max_steps
        if truncated:
            self.stop_reason = "max_steps"
        info = {
            "path_length": world.path_length,
            "step_length": moved,
            "entropy": world.entropy,
            "explored_rate": world.explored_rate,
            "stop_reason": self.stop_reason,
        }
        return self.observation(), float(reward), terminated, truncated, info

    def _require_world(self) -> ExplorationWorld:
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        return self.world

    def _refresh_candidates(self, rng: np.random.Generator) -> None:
        tic = time.perf_counter()
        candidates = self.candidate_source(self._require_world(), rng)
        self.sampling_s += time.perf_counter() - tic
        k = self.config.max_candidates
        if len(candidates) > k:
            candidates = CandidateSet(candidates.points[:k], candidates.is_local[:k], candidates.mi[:k])
        self.candidates = candidates

    # ----------------------------------------------------------------- observation
    def observation(self) -> dict[str, np.ndarray]:
        world, k = self._require_world(), self.config.max_candidates
        h, w = world.map.shape
        cand = self.candidates
        n = len(cand)
        image = np.zeros((3,) + self.image_size, dtype=np.float32)
        image[0].fill(1.0)
        image[0, :h, :w] = _BELIEF_TO_PROBABILITY[world.belief.array]
        r, c = world.position
        image[1, r, c] = 1.0
        if self.config.candidate_plane == "gain":
            share = np.minimum(cand.mi / self.sensor.max_gain, 1.0)
            image[2, cand.points[:, 0], cand.points[:, 1]] = GAIN_PLANE_FLOOR + (1.0 - GAIN_PLANE_FLOOR) * share
        else:
            image[2, cand.points[:, 0], cand.points[:, 1]] = 1.0
        points = np.zeros((k, 2), dtype=np.int64)
        points[:n] = cand.points
        mi = np.zeros(k, dtype=np.float32)
        mi[:n] = cand.mi
        distance = np.zeros(k, dtype=np.float32)
        clearance = np.zeros(k, dtype=np.float32)
        if n:
            distance[:n] = world.distances()[cand.points[:, 0], cand.points[:, 1]]
            clearance[:n] = world.clearance_at(cand.points)
        is_local = np.zeros(k, dtype=bool)
        is_local[:n] = cand.is_local
        mask = np.zeros(k, dtype=bool)
        mask[:n] = True
        return {
            "image": image,
            "position": np.array([r, c], dtype=np.int64),
            "candidate_points": points,
            "candidate_mi": mi,
            "candidate_distance": distance,
            "candidate_clearance": clearance,
            "candidate_is_local": is_local,
            "candidate_mask": mask,
            "action_mask": np.append(mask, True),
            "explored_rate": np.array([world.explored_rate], dtype=np.float32),
        }
