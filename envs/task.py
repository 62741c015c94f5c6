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

from .candidates import CANDIDATE_SOURCES, CandidateSet, make_candidate_source, offer, without_clearance
from .map_stream import MapStream
from .maps import GridMap, MapError, load_map
from .resources import data_path
from .image import BELIEF_TO_PROBABILITY, GAIN_PLANE_FLOOR, block_max, image_factor, mark
from .sensor import BeamSensor
from .world import ExplorationWorld

Cell = tuple[int, int]
STOP_REASONS = ("", "terminal", "no_candidates", "max_steps", "rho")
MAX_ROBOTS = 8
CANDIDATE_PLANES = ("binary", "gain")
REWARDS = ("paper", "path", "team")  # TaskConfig.reward: eq. 12's information reward, the metric's path cost, or the team's
# the maps this project generated itself (maps/train, maps/test), the default for training
EMBEDDED_MAPS = data_path("maps")


@dataclass
class TaskConfig:
    """Settings of an exploration episode (defaults: paper Table 2 where it gives a value)."""

    max_candidates: int = 25  # K: candidates per decision (20 global + 5 local in the paper)
    max_steps: int = 60  # decisions before the episode is truncated
    candidate_source: str = "frontier"  # where candidates come from: bo (the paper's), dense, frontier or lattice
    candidate_options: dict[str, Any] = field(default_factory=dict)  # options of the candidate source
    clearance_fallback: bool = True  # a source that offers nothing is asked again without its clearance filter (min_clearance 0): corridors too narrow for it stay reachable
    sensor_radius: float = 20.0  # range of the beam sensor, in cells
    sensor_beams: int = 720  # beams of the sensor (0.5 degree apart)
    rho: float = 0.95  # explored rate above which stopping is a success (eq. 12)
    stop_success_reward: float = 1.0  # terminal reward for stopping above rho (eq. 12)
    stop_failure_reward: float = -0.2  # terminal reward for stopping below rho (eq. 12)
    path_weight: float = 0.1  # lambda of the path-length cost in the reward
    reward: str = "paper"  # "paper": MI gain - path cost (eq. 12); "path": path cost + progress to rho (the metric; see ExplorationTask); "team": one reward for every robot, the team's progress to rho - its time and mean path
    progress_weight: float = 1.0  # reward="path": reward for raising the explored rate from 0 to rho
    team_path_share: float = 0.5  # reward="team": the share of the robots' mean path in a decision's cost, the rest the team's time (dt); 0: the time alone, what the makespan adds up
    end_at_rho: bool = False  # train the way to rho alone: the episode ends (terminated, with stop_success_reward) at the decision the explored rate passes rho, and stop is valid only for a robot with nothing else to do (as an evaluation with the stop ignored); for a policy whose stop is learned apart (lags_rl.fit_stop)
    invalid_action_penalty: float = 0.1  # reward lost by choosing an empty candidate slot
    start: tuple[int, int] | None = None  # fixed start cell; None = random every episode
    image_size: tuple[int, int] | None = None  # the image (H, W): smaller maps padded, larger ones downsampled; None = largest map
    trace_cells: bool = False  # record the world's trace at every path cell (for evaluation)
    candidate_plane: str = "binary"  # image plane 3: "binary" (1 at each candidate) or "gain" (its MI gain)
    robots: int = 1  # robots sharing the map and its belief (1..8)
    starts: list[tuple[int, int]] | None = None  # fixed start cells, one per robot (overrides start)
    start_spread: float | None = 5.0  # random teammate starts lie this close to robot 0's (None: anywhere)
    allow_shared_starts: bool = False  # may two robots start on the same cell
    teammate_radius: float = 10.0  # a candidate this close to a teammate's current target is flagged
    mask_teammate_targets: bool = False  # and, if True, masked out

    def __post_init__(self) -> None:
        if not isinstance(self.robots, int) or not 1 <= self.robots <= MAX_ROBOTS:
            raise ValueError(f"robots: expected 1 to {MAX_ROBOTS}, got {self.robots!r}")
        if self.start is not None and self.robots > 1:
            raise ValueError(f"start: one start cell for {self.robots} robots; give every robot's in starts")
        if self.starts is not None:
            self.starts = [tuple(int(v) for v in cell) for cell in self.starts]
            if len(self.starts) != self.robots:
                raise ValueError(f"starts: {len(self.starts)} start cells for {self.robots} robot(s)")
            if not self.allow_shared_starts and len(set(self.starts)) < len(self.starts):
                raise ValueError(f"starts: two robots share a start cell {self.starts} (allow_shared_starts=True allows it)")
        if self.candidate_plane not in CANDIDATE_PLANES:
            raise ValueError(f"candidate_plane: expected one of {', '.join(CANDIDATE_PLANES)}, got {self.candidate_plane!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward: expected one of {', '.join(REWARDS)}, got {self.reward!r}")
        if self.progress_weight < 0:
            raise ValueError(f"progress_weight: must be >= 0, got {self.progress_weight}")
        if not 0.0 <= self.team_path_share <= 1.0:
            raise ValueError(f"team_path_share: must be in [0, 1], got {self.team_path_share}")
        if self.max_candidates < 1:
            raise ValueError(f"max_candidates: must be >= 1, got {self.max_candidates}")
        if self.candidate_source not in CANDIDATE_SOURCES:
            raise ValueError(f"candidate_source: expected one of {', '.join(sorted(CANDIDATE_SOURCES))}, "
                             f"got {self.candidate_source!r}")
        try:  # bad options fail here, where the settings are read, not inside a worker later
            make_candidate_source(self.candidate_source, **self.candidate_options)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"candidate_options: {self.candidate_source}: {exc}") from None
        if self.sensor_radius <= 0 or self.sensor_beams < 1:
            raise ValueError(f"sensor_radius / sensor_beams: must be > 0 / >= 1, got {self.sensor_radius}, "
                             f"{self.sensor_beams}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps: must be >= 1, got {self.max_steps}")
        if self.image_size is not None:
            self.image_size = tuple(int(x) for x in self.image_size)
            if len(self.image_size) != 2 or min(self.image_size) < 1:
                raise ValueError(f"image_size: expected (height, width) >= 1, got {self.image_size}")


def resolve_maps(maps: GridMap | str | Sequence[GridMap | str]) -> list[GridMap]:
    """GridMaps from maps, paths (files or folders of PNGs) or a mix."""
    fixed, stream = map_sources(maps)
    if stream is not None:
        raise MapError("a map stream cannot be listed as fixed maps")
    return fixed


def map_sources(maps: GridMap | str | MapStream | Sequence[GridMap | str | MapStream]
                ) -> tuple[list[GridMap], MapStream | None]:
    """The fixed maps (from maps, paths to files or folders of PNGs) and the generated-map
    stream (at most one :class:`envs.map_stream.MapStream`) among ``maps``."""
    from .maps import find_maps

    single = isinstance(maps, (GridMap, str, MapStream)) or hasattr(maps, "__fspath__")
    items = [maps] if single else list(maps)
    out: list[GridMap] = []
    streams = [item for item in items if isinstance(item, MapStream)]
    if len(streams) > 1:
        raise MapError(f"at most one map stream, got {len(streams)}")
    for item in items:
        if isinstance(item, GridMap):
            out.append(item)
        elif not isinstance(item, MapStream):
            out.extend(load_map(p) for p in find_maps([item]))
    if not out and not streams:
        raise MapError("no maps given")
    return out, (streams[0] if streams else None)


def team_starts(grid_map: GridMap, robots: int, rng: np.random.Generator, spread: float | None = 5.0,
                first: Cell | None = None) -> list[Cell]:
    """Start cells for a team: robot 0 at ``first`` or else uniformly in the largest free component
    (the single-robot draw, so one robot starts where it always did), each teammate at a distinct
    cell of robot 0's component drawn uniformly within ``spread`` cells of it (everywhere if
    ``spread`` is None or too few cells lie that close). MapError if the component has fewer
    cells than robots."""
    first = grid_map.check_start(first) if first is not None else grid_map.random_start(rng)
    if robots == 1:
        return [first]
    component = np.argwhere(grid_map.component_of(first))
    if len(component) < robots:
        raise MapError(f"{grid_map.label}: {robots} robots need distinct start cells, the free component has "
                       f"{len(component)}")
    others = component[(component != first).any(axis=1)]
    if spread is not None:
        near = others[((others - first) ** 2).sum(axis=1) <= spread**2]
        others = near if len(near) >= robots - 1 else others
    picked = rng.choice(len(others), size=robots - 1, replace=False)
    return [first] + [tuple(int(v) for v in others[i]) for i in picked]


def as_action_index(action: Any) -> int | None:
    """The integer in ``action`` -- a Python or numpy integer, or a one-element array or tensor of
    an integer dtype -- or None for anything else (a float, even 2.0; a bool; a string; several
    values): an action index is never rounded or guessed."""
    if isinstance(action, (bool, np.bool_)):
        return None
    if isinstance(action, (int, np.integer)):
        return int(action)
    if hasattr(action, "detach"):  # a torch tensor, without importing torch here
        action = action.detach().cpu()
    try:
        array = np.asarray(action)
    except (TypeError, ValueError, RuntimeError):
        return None
    if array.dtype.kind not in "iu" or array.size != 1:
        return None
    return int(array.reshape(-1)[0])


def describe_value(value: Any) -> str:
    """A short one-line description of a value and its type, for error messages."""
    if hasattr(value, "detach") and hasattr(value, "dtype"):  # torch
        shape = tuple(value.shape)
        shown = value.detach().cpu().tolist() if value.numel() <= 4 else f"shape {shape}"
        return f"{shown} ({value.dtype} tensor{'' if not shape else f' of shape {shape}'})"
    if isinstance(value, np.generic):
        return f"{value.item()!r} (numpy.{type(value).__name__})"
    if isinstance(value, np.ndarray):
        shown = value.tolist() if value.size <= 4 else f"shape {value.shape}"
        return f"{shown} (numpy array of {value.dtype}, shape {value.shape})"
    text = repr(value)
    return f"{text if len(text) <= 40 else text[:37] + '...'} ({type(value).__name__})"


class ExplorationTask:
    """``robots`` robots (default one) exploring maps drawn at random with one shared belief; at
    every decision each robot picks one of its candidates, or stops. ``maps``: maps, map files,
    folders of PNGs, and at most one :class:`envs.map_stream.MapStream` (a freshly generated map
    for every episode, or for a ``share`` of them beside the fixed maps: :meth:`next_map`).

    Observation of a robot (numpy dict; K = ``max_candidates``):

    * ``image`` (3, H, W) float32: occupancy probability of the belief (free 0, unknown 0.5,
      occupied 1; padding counts as occupied), the robot's cell, its valid candidates' cells —
      the paper's combined image (section 5.2), padded to ``image_size``. With
      ``candidate_plane="gain"`` a candidate's pixel is ``0.25 + 0.75 * min(MI / G_max, 1)``
      instead of 1, so the network also sees what each candidate would reveal. With several
      robots two more planes: the teammates' cells, and their current targets.
    * A map larger than ``image_size`` is seen as a *downsampled global view*: every plane is
      reduced by one integer factor ``f = ceil(max(H / h, W / w))``
      (:func:`envs.image.image_factor`, the same on both axes, so rooms keep their shape), taking
      the **maximum** over each f x f block (:func:`envs.image.block_max`), then padded as above.
      Cell ``(r, c)`` is pixel ``(r // f, c // f)`` (``position`` and ``candidate_points`` stay in
      map cells). Why the maximum: on the belief it reads occupied > unknown > free, so a block
      with any wall shows as a wall (a one-cell wall survives any f), a block with any unknown
      cell as unknown, and only a wholly known-free block as free: the view never shows a wall or
      an unexplored area as free, and its pixels keep the three values a network was trained on
      (a mean would give 0.25 or 0.5 for a free block with a wall in it, which reads as unknown).
      On the robot and candidate planes it keeps the robot and every candidate visible (several
      candidates in one block: the brightest). Why one
      global view and not a crop: the fixed-size networks of Table 3 (``lags``, ``gs``) then run
      on any map without retraining and still see the whole map, which the global score needs. A
      map that fits (``f = 1``) is not resampled, so its image is exactly what it always was.
    * ``position`` (2,) int64: the robot's cell.
    * ``candidate_points`` (K, 2) int64, ``candidate_mi`` (K,) exact MI gain in cells,
      ``candidate_distance`` (K,) path length from this robot in cells, ``candidate_clearance``
      (K,) distance to the nearest known obstacle, ``candidate_is_local`` (K,) bool,
      ``candidate_mask`` (K,) bool (valid slot). Empty slots are zero.
    * with several robots: ``candidate_near_teammate`` (K,) bool (within ``teammate_radius`` of a
      teammate's current target), ``candidate_teammate_distance`` (K,) float32 (the shortest path
      length to the candidate of any teammate that has not stopped, inf where none reaches it),
      ``teammate_positions`` and ``teammate_targets`` (N - 1, 2) int64 (a teammate without a
      target: -1, -1).
    * ``action_mask``: the valid candidates, then the stop action (always valid), then, with
      several robots, "continue to my current target" (valid while the robot has one).
    * ``explored_rate`` (1,) float32 and ``unexplored_cells`` (1,) float32, the free cells still to
      explore: both read the true map, for a privileged critic (a policy must not read them).
    * ``candidate_true_gain`` (K,) float32: what a scan from each candidate would add to the
      explored rate's numerator on the true map (:meth:`ExplorationWorld.true_gain`), for a
      privileged teacher (``teacher.rule=true-gain``; a policy must not read it).

    Action of a robot: an integer; ``i < K`` drives to candidate ``i``, ``K`` stops, and with
    several robots ``K + 1`` keeps its current target. Choosing an empty slot wastes the step: the
    robot stays and gets ``-invalid_action_penalty``.

    Time model (several robots): all robots move at the same speed, one cell per unit of time (a
    diagonal step costs its length), scanning at every cell into the one shared belief (perfect
    communication). At each decision every robot that has not stopped picks a target; then all
    advance along their shortest paths at once until the first one arrives; then every robot
    decides again (a robot on its way may keep its target, unless the team has meanwhile revealed
    everything a scan there would see: then it must choose anew). A robot that stops stays where it
    is for the rest of the episode. With one robot this is the single-robot task: the robot drives
    all the way to its target.

    Reward of a decision ``t`` for robot i, which drove a path length ``L_i`` while the team
    lowered the map entropy from ``H_{t-1}`` to ``H_t`` (eq. 4, one bit per unknown cell):

        r_i = (H_{t-1} - H_t) / G_max - path_weight * L_i / R

    with ``G_max`` the most cells one scan can reveal (``sensor.max_gain``) and ``R`` the sensor
    radius, so both terms are about 1 for one full new scan / one sensor radius of driving. A
    robot that has stopped gets 0. When the last robot stops, the episode ends (terminated) and
    every robot gets the terminal reward of eq. 12: ``+1`` if the explored rate is above ``rho``
    (0.95), else ``-0.2`` (``stop_success_reward``, ``stop_failure_reward``).

    ``reward="path"`` replaces the information term by the evaluation's own metric, the path
    length until the explored rate reaches ``rho``: with ``e`` the explored rate (of the true map:
    a privileged signal, for training only),

        r_i = progress_weight * (min(e_t, rho) - min(e_{t-1}, rho)) / rho - path_weight * L_i / R

    The progress term is a potential difference: over an episode that reaches ``rho`` it sums to
    ``progress_weight`` whatever the route, so (undiscounted) the return ranks episodes by path
    length alone, and after ``rho`` every cell driven only costs: the best stop is right after it.
    ``stop_failure_reward`` must then outweigh the path a policy could save by stopping early.

    ``reward="team"`` gives every robot one reward, the team's: the same progress term, minus the
    time the decision took (``dt``, what the makespan adds up) and the robots' mean path, weighted
    ``1 - s`` and ``s`` (``s = team_path_share``, 0.5 by default), so that one robot (``dt = L``)
    gets exactly the ``"path"`` reward whatever ``s``:

        r = progress_weight * (min(e_t, rho) - min(e_{t-1}, rho)) / rho
            - path_weight * ((1 - s) dt + s sum_i L_i / N) / R

    A robot whose candidate source offers nothing (every safe cell sees nothing new) is offered
    the same source's candidates without its clearance filter (``clearance_fallback``), so rooms
    behind a corridor too narrow for the filter stay reachable. The episode also ends,
    terminated without a terminal reward, when no robot has a candidate or a target left, and
    is truncated after ``max_steps`` decisions. ``end_at_rho`` ends it at the decision that passes
    ``rho`` (reason ``"rho"``, ``stop_success_reward`` for all; stop valid only with nothing else).
    """

    def __init__(self, maps: GridMap | str | MapStream | Sequence[GridMap | str | MapStream],
                 config: TaskConfig | None = None) -> None:
        self.config = config if config is not None else TaskConfig()
        self.maps, self.stream = map_sources(maps)
        self.sensor = BeamSensor(self.config.sensor_radius, self.config.sensor_beams)
        self.candidate_source = make_candidate_source(self.config.candidate_source, **self.config.candidate_options)
        self.fallback_source = without_clearance(self.candidate_source) if self.config.clearance_fallback else None
        shapes = [m.shape for m in self.maps] + ([self.stream.max_shape] if self.stream is not None else [])
        largest = (max(h for h, _ in shapes), max(w for _, w in shapes))
        if self.config.image_size is not None:
            self.image_size = tuple(int(x) for x in self.config.image_size)
        else:
            self.image_size = largest
        # a map larger than the image is downsampled into it (observation), so any size is accepted
        self.grid_extent = (max(self.image_size[0], largest[0]), max(self.image_size[1], largest[1]))
        self.n_robots = self.config.robots
        self.world: ExplorationWorld | None = None
        self.team_candidates = [CandidateSet.empty() for _ in range(self.n_robots)]
        self.targets: list[Cell | None] = [None] * self.n_robots  # each robot's current target
        self._near_teammate = [np.zeros(self.config.max_candidates, dtype=bool) for _ in range(self.n_robots)]
        self.stopped = [False] * self.n_robots
        self.steps = 0
        self.stop_reason = ""
        self.sampling_s = 0.0

    @property
    def n_actions(self) -> int:
        """Actions of one robot: K candidates and stop, and with several robots "continue"."""
        return self.config.max_candidates + (1 if self.n_robots == 1 else 2)

    def allowed_actions(self) -> str:
        """The actions of one robot, in words (for error messages): ``[0, K] (0-(K-1) a candidate
        slot, K stop)``, with several robots also ``K + 1 continue``."""
        k = self.config.max_candidates
        slots = "0 a candidate slot" if k == 1 else f"0-{k - 1} a candidate slot"
        keep = f", {self.continue_action} continue" if self.continue_action is not None else ""
        return f"[0, {self.n_actions - 1}] ({slots}, {self.stop_action} stop{keep})"

    def check_action(self, action: Any, who: str = "") -> int:
        """``action`` as an integer action index, or a one-line ValueError naming it (and ``who``
        chose it) and what is allowed: a float (even 2.0), a bool, a string, several values or an
        index outside ``[0, n_actions)`` are refused; numpy / torch integers of any dtype are taken."""
        index = as_action_index(action)
        of = f" of {who}" if who else ""
        if index is None:
            raise ValueError(f"action {describe_value(action)}{of} is not an action index: expected an integer "
                             f"in {self.allowed_actions()}")
        if not 0 <= index < self.n_actions:
            raise ValueError(f"action {index}{of} is outside {self.allowed_actions()}")
        return index

    @property
    def stop_action(self) -> int:
        return self.config.max_candidates

    @property
    def continue_action(self) -> int | None:
        return self.config.max_candidates + 1 if self.n_robots > 1 else None

    @property
    def image_factor(self) -> int:
        """The reduction ``f`` from the current map to the image (1 when the map fits): map cell
        ``(r, c)`` is image pixel ``(r // f, c // f)``; see :func:`envs.image.image_factor`."""
        return image_factor(self._require_world().map.shape, self.image_size)

    @property
    def candidates(self) -> CandidateSet:
        """Robot 0's candidates (the single-robot view)."""
        return self.team_candidates[0]

    # ----------------------------------------------------------------- episode
    def reset(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Start an episode (see :meth:`reset_team`); returns robot 0's observation."""
        return self.reset_team(rng)[0]

    def next_map(self, rng: np.random.Generator) -> GridMap:
        """The next episode's map, drawn with ``rng``: one of the fixed maps, uniformly, or, with
        a map stream, a fresh generated map (every episode when there are no fixed maps, else
        with probability ``stream.share``)."""
        if self.stream is not None and (not self.maps or rng.random() < self.stream.share):
            return self.stream.next_map(rng)
        return self.maps[int(rng.integers(len(self.maps)))]

    def step(self, action: int, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """One decision of a single robot; returns (observation, reward, terminated, truncated, info)."""
        if self.n_robots != 1:
            raise ValueError(f"step() drives one robot; this task has {self.n_robots}: use step_team()")
        observations, rewards, terminated, truncated, info = self.step_team([action], rng)
        return observations[0], rewards[0], terminated, truncated, info

    def reset_team(self, rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
        """Start an episode on a random map from random (or the configured) start cells; returns
        every robot's observation."""
        cfg = self.config
        grid_map = self.next_map(rng)
        if cfg.starts is not None:
            starts = [grid_map.check_start(s) for s in cfg.starts]
        elif cfg.start is not None and self.n_robots == 1:
            starts = [grid_map.check_start(cfg.start)]
        else:
            starts = team_starts(grid_map, self.n_robots, rng, cfg.start_spread)
        self.world = ExplorationWorld(grid_map, starts=starts, sensor=self.sensor, trace_cells=cfg.trace_cells)
        self.targets = [None] * self.n_robots
        self.stopped = [False] * self.n_robots
        self.steps = 0
        self.stop_reason = ""
        self.sampling_s = 0.0  # wall time spent proposing candidates this episode
        self._refresh_candidates(rng)
        return self.observations()

    def step_team(self, actions: Sequence[int], rng: np.random.Generator
                  ) -> tuple[list[dict[str, np.ndarray]], list[float], bool, bool, dict]:
        """One team decision: every robot's action at once (a stopped robot's is ignored).
        Returns (observations, rewards, terminated, truncated, info), one observation and one
        reward per robot."""
        world, cfg = self._require_world(), self.config
        if len(actions) != self.n_robots:
            raise ValueError(f"step_team: {len(actions)} actions for {self.n_robots} robot(s)")
        rewards = [0.0] * self.n_robots
        paths: dict[int, np.ndarray] = {}
        acting = [i for i in range(self.n_robots) if not self.stopped[i]]
        checked = {i: self.check_action(actions[i], f"robot {i}" if self.n_robots > 1 else "") for i in acting}
        self.steps += 1
        for i in acting:
            action = checked[i]
            if action == self.stop_action:
                self.stopped[i], self.targets[i] = True, None
            elif action == self.continue_action and self.targets[i] is not None:
                paths[i] = world.path_to(self.targets[i], i)
            elif (action == self.continue_action or action >= len(self.team_candidates[i])
                  or (cfg.mask_teammate_targets and self._near_teammate[i][action])):
                rewards[i] = -cfg.invalid_action_penalty  # an empty or masked slot: the robot stays
            else:
                self.targets[i] = tuple(int(v) for v in self.team_candidates[i].points[action])
                paths[i] = world.path_to(self.targets[i], i)
        entropy_before, explored_before, elapsed_before = world.entropy, world.explored_rate, world.elapsed
        moved = world.advance(paths)
        if cfg.reward in ("path", "team"):  # progress towards rho (a potential difference), see the class docstring
            gain = cfg.progress_weight * (min(world.explored_rate, cfg.rho) - min(explored_before, cfg.rho)) / cfg.rho
        else:  # eq. 12: the entropy drop in units of the largest gain of one scan
            gain = (entropy_before - world.entropy) / self.sensor.max_gain
        if cfg.reward == "team":  # one reward for all: progress - ((1 - s) time + s mean path)
            share = cfg.team_path_share
            cost = (1.0 - share) * (world.elapsed - elapsed_before) + share * sum(moved.values()) / self.n_robots
            rewards = [r + gain - cfg.path_weight * cost / self.sensor.radius for r in rewards]  # r: a penalty
        for i in paths:
            if cfg.reward != "team":
                rewards[i] = gain - cfg.path_weight * moved.get(i, 0.0) / self.sensor.radius
            if world.robots[i].position == self.targets[i]:
                self.targets[i] = None  # arrived
            elif world.mi_gain(np.array([self.targets[i]]))[0] == 0:
                self.targets[i] = None  # teammates have revealed all it would see: decide anew
        if paths:
            self._refresh_candidates(rng)
        terminated = all(self.stopped)
        if terminated:
            self.stop_reason = "terminal"
            success = world.explored_rate > cfg.rho
            terminal = cfg.stop_success_reward if success else cfg.stop_failure_reward
            rewards = [r + terminal for r in rewards] if self.n_robots > 1 else [terminal]
        elif cfg.end_at_rho and world.explored_rate > cfg.rho:
            terminated, self.stop_reason = True, "rho"
            rewards = [r + cfg.stop_success_reward for r in rewards]
        elif all(self.stopped[i] or (len(self.team_candidates[i]) == 0 and self.targets[i] is None)
                 for i in range(self.n_robots)):
            terminated, self.stop_reason = True, "no_candidates"
        truncated = not terminated and self.steps >= cfg.max_steps
        if truncated:
            self.stop_reason = "max_steps"
        info = {
            "path_length": world.path_length,
            "step_length": float(sum(moved.values())) if moved else 0.0,
            "entropy": world.entropy,
            "explored_rate": world.explored_rate,
            "elapsed": world.elapsed,
            "stop_reason": self.stop_reason,
        }
        return self.observations(), [float(r) for r in rewards], terminated, truncated, info

    def _require_world(self) -> ExplorationWorld:
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        return self.world

    def _refresh_candidates(self, rng: np.random.Generator) -> None:
        """New candidates for every robot that has not stopped (in robot order)."""
        world, k = self._require_world(), self.config.max_candidates
        for i in range(self.n_robots):
            if self.stopped[i]:
                self.team_candidates[i] = CandidateSet.empty()
                continue
            tic = time.perf_counter()
            candidates = offer(self.candidate_source, self.fallback_source, world, rng, robot=i)
            self.sampling_s += time.perf_counter() - tic
            if len(candidates) > k:
                candidates = CandidateSet(candidates.points[:k], candidates.is_local[:k], candidates.mi[:k])
            self.team_candidates[i] = candidates

    # ----------------------------------------------------------------- observation
    def observations(self) -> list[dict[str, np.ndarray]]:
        """Every robot's observation."""
        return [self.observation(i) for i in range(self.n_robots)]

    def observation(self, robot: int = 0) -> dict[str, np.ndarray]:
        world, k = self._require_world(), self.config.max_candidates
        robot = world.check_robot(robot)
        h, w = world.map.shape
        cand = self.team_candidates[robot]
        n = len(cand)
        team = self.n_robots > 1
        f = image_factor((h, w), self.image_size)  # 1: the map fits and is only padded
        image = np.zeros((5 if team else 3,) + self.image_size, dtype=np.float32)
        image[0].fill(1.0)
        belief = block_max(BELIEF_TO_PROBABILITY[world.belief.array], f)
        image[0, : belief.shape[0], : belief.shape[1]] = belief
        r, c = world.robots[robot].position
        image[1, r // f, c // f] = 1.0
        if self.config.candidate_plane == "gain":
            share = np.minimum(cand.mi / self.sensor.max_gain, 1.0)
            mark(image[2], cand.points // f, GAIN_PLANE_FLOOR + (1.0 - GAIN_PLANE_FLOOR) * share)
        else:
            mark(image[2], cand.points // f, 1.0)
        points = np.zeros((k, 2), dtype=np.int64)
        points[:n] = cand.points
        mi = np.zeros(k, dtype=np.float32)
        mi[:n] = cand.mi
        true_gain = np.zeros(k, dtype=np.float32)
        true_gain[:n] = world.true_gain(cand.points)
        distance = np.zeros(k, dtype=np.float32)
        clearance = np.zeros(k, dtype=np.float32)
        if n:
            distance[:n] = world.distances(robot)[cand.points[:, 0], cand.points[:, 1]]
            clearance[:n] = world.clearance_at(cand.points)
        is_local = np.zeros(k, dtype=bool)
        is_local[:n] = cand.is_local
        mask = np.zeros(k, dtype=bool)
        mask[:n] = True
        obs = {
            "image": image,
            "position": np.array([r, c], dtype=np.int64),
            "candidate_points": points,
            "candidate_mi": mi,
            "candidate_distance": distance,
            "candidate_clearance": clearance,
            "candidate_is_local": is_local,
            "candidate_mask": mask,
            "action_mask": np.append(mask, n == 0 or not self.config.end_at_rho),
            "explored_rate": np.array([world.explored_rate], dtype=np.float32),
            "unexplored_cells": np.array([world.unexplored_cells], dtype=np.float32),
            "candidate_true_gain": true_gain,
        }
        if team:
            obs.update(self._teammate_view(robot, image, points, mask))
        return obs

    def _teammate_view(self, robot: int, image: np.ndarray, points: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
        """The teammates' planes (image planes 3 and 4), their cells and targets, the flag of
        candidates near a teammate's target, the nearest teammate's path to each candidate, and
        the action mask with "continue"."""
        world = self._require_world()
        mates = [j for j in range(self.n_robots) if j != robot]
        positions = np.array([world.robots[j].position for j in mates], dtype=np.int64)
        targets = np.array([self.targets[j] if self.targets[j] is not None else (-1, -1) for j in mates], dtype=np.int64)
        f = self.image_factor
        mark(image[3], positions // f, 1.0)
        claimed = targets[(targets >= 0).all(axis=1)]
        mark(image[4], claimed // f, 1.0)
        near = np.zeros(len(points), dtype=bool)
        if len(claimed):
            d2 = ((points[:, None, :] - claimed[None, :, :]) ** 2).sum(axis=-1)
            near = mask & (d2 <= self.config.teammate_radius**2).any(axis=1)
        self._near_teammate[robot] = near
        teammate_distance = np.zeros(len(points), dtype=np.float32)
        if mask.any():  # the nearest teammate still exploring, by its own path (inf: none reaches it)
            rows, cols = points[mask, 0], points[mask, 1]
            paths = [world.distances(j)[rows, cols] for j in mates if not self.stopped[j]]
            teammate_distance[mask] = np.min(paths, axis=0) if paths else np.inf
        valid = mask & ~near if self.config.mask_teammate_targets else mask
        keep_going = self.targets[robot] is not None and not self.stopped[robot]
        may_stop = not self.config.end_at_rho or not (valid.any() or keep_going)
        return {
            "candidate_near_teammate": near,
            "candidate_teammate_distance": teammate_distance,
            "teammate_positions": positions,
            "teammate_targets": targets,
            "action_mask": np.concatenate([valid, [may_stop, keep_going]]),
        }
