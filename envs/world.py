"""The exploration world: a true map, one shared belief map, and the robots that explore it.

Three pieces of state are kept apart so that several robots can share one map later:

* :class:`~envs.maps.GridMap` — the truth (never changes);
* :class:`BeliefMap` — what has been seen: -1 unknown, 0 free, 1 occupied (shared by all robots);
* :class:`Robot` — a position, the path driven so far and the targets chosen.

:class:`ExplorationWorld` ties them together with the sensor and the planner. Its single-robot
properties (``position``, ``distances()``, ``move_to``) refer to robot 0 unless a ``robot``
index is given.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .maps import GridMap, MapError
from .planning import (
    DistanceField,
    FrontierClusters,
    clearance,
    clearance_at,
    distance_field,
    frontier_clusters,
    frontier_mask,
    path_length,
)
from .sensor import FREE, OCCUPIED, UNKNOWN, BeamSensor, pad_grid

Cell = tuple[int, int]


class BeliefMap:
    """The shared map estimate, stored with a border of known-occupied cells for the sensor."""

    def __init__(self, shape: tuple[int, int], pad: int) -> None:
        h, w = shape
        self.shape = (h, w)
        self.pad = pad
        self.padded = np.full((h + 2 * pad, w + 2 * pad), OCCUPIED, dtype=np.int8)
        self.padded[pad : pad + h, pad : pad + w] = UNKNOWN
        self.version = 0  # bumped on every change; derived fields are cached against it
        self._n_unknown = h * w
        self._counted_version = 0

    @property
    def array(self) -> np.ndarray:
        """(H, W) int8 view: -1 unknown, 0 free, 1 occupied. Read-only."""
        view = self.padded[self.pad : self.pad + self.shape[0], self.pad : self.pad + self.shape[1]]
        view = view.view()
        view.flags.writeable = False
        return view

    @property
    def padded_width(self) -> int:
        return self.padded.shape[1]

    def flat_index(self, cells: np.ndarray) -> np.ndarray:
        """Flat indices into the padded grid of (N, 2) interior cells."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return (cells[:, 0] + self.pad) * self.padded_width + cells[:, 1] + self.pad

    def reveal(self, flat: np.ndarray, truth_padded_flat: np.ndarray) -> None:
        """Copy the true state of the given padded cells (flat indices) into the belief."""
        current = self.padded.reshape(-1)
        unknown = flat[current[flat] == UNKNOWN]
        if len(unknown):
            current[unknown] = truth_padded_flat[unknown]
            self.version += 1

    @property
    def n_unknown(self) -> int:
        """Unknown cells of the grid (counted once per belief version)."""
        if self._counted_version != self.version:
            self._n_unknown = int(np.count_nonzero(self.array == UNKNOWN))
            self._counted_version = self.version
        return self._n_unknown


class TruthVisibility:
    """What a scan from each cell reveals on the true map, computed in batches and cached.

    The true map never changes, so the cells visible from a position never change either: the
    first scan from a cell runs the vectorised ray march, later ones are a lookup. One cache is
    shared by every world on the same map and sensor.
    """

    def __init__(self, grid_map: GridMap, sensor: BeamSensor) -> None:
        self.sensor = sensor
        self.pad = sensor.pad
        self.truth = pad_grid(grid_map.occupied.astype(np.int8), sensor.pad, OCCUPIED)
        self.truth_flat = self.truth.reshape(-1)
        self.width = self.truth.shape[1]
        self.offsets = sensor.reveal_offsets(self.width)
        n_bytes = -(-len(self.offsets) // 8)
        self._bits = np.zeros((self.truth.size, n_bytes), dtype=np.uint8)  # calloc: lazy pages
        self._known = np.zeros(self.truth.size, dtype=bool)

    def flat_index(self, cells: np.ndarray) -> np.ndarray:
        """Padded flat indices of (N, 2) map cells (the sensor's origins)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return (cells[:, 0] + self.pad) * self.width + cells[:, 1] + self.pad

    def visible(self, origins: np.ndarray) -> np.ndarray:
        """(N, R) bool: which of the cells ``origins[i] + offsets`` a scan from origin i reveals."""
        origins = np.asarray(origins, dtype=np.int64).reshape(-1)
        missing = np.unique(origins[~self._known[origins]])
        if len(missing):
            visible = self.sensor.visibility(self.truth_flat, self.width, missing)
            self._bits[missing] = np.packbits(visible, axis=1)
            self._known[missing] = True
        return np.unpackbits(self._bits[origins], axis=1, count=len(self.offsets)).view(bool)  # 0/1 bytes

    def revealed(self, origins: np.ndarray) -> np.ndarray:
        """Padded flat indices of every cell revealed by scans from the origins (with repeats)."""
        return self.revealed_by(origins)[0]

    def revealed_by(self, origins: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`revealed`, plus for each index the position of the origin that saw it."""
        origins = np.asarray(origins, dtype=np.int64).reshape(-1)
        visible = self.visible(origins)
        # np.nonzero's order (row-major); a 2-D nonzero takes three times as long as this
        rows, cols = np.divmod(np.flatnonzero(visible), visible.shape[1])
        return origins[rows] + self.offsets[cols], rows


_VISIBILITY_CACHE: "weakref.WeakKeyDictionary[GridMap, dict]" = weakref.WeakKeyDictionary()


def truth_visibility(grid_map: GridMap, sensor: BeamSensor) -> TruthVisibility:
    """The shared :class:`TruthVisibility` of a map and sensor."""
    per_map = _VISIBILITY_CACHE.setdefault(grid_map, {})
    key = (sensor.radius, sensor.beams)
    if key not in per_map:
        per_map[key] = TruthVisibility(grid_map, sensor)
    return per_map[key]


@dataclass
class Robot:
    """One robot's state: where it is, how far and through which cells it has driven, and where
    it was sent."""

    position: Cell
    start: Cell
    path_length: float = 0.0
    targets: list[Cell] = field(default_factory=list)
    # time already spent towards the next cell when a team move ended between cells (see advance)
    underway: float = 0.0
    # the (K, 2) cells of each move after its first (the cell the move started from)
    segments: list[np.ndarray] = field(default_factory=list, repr=False, compare=False)

    def driven_cells(self) -> np.ndarray:
        """(N, 2) every cell driven through, from the start on (consecutive cells 8-adjacent)."""
        return np.concatenate([np.array([self.start], dtype=np.int64), *self.segments])


class ExplorationWorld:
    """A map being explored by one or more robots with a shared belief (paper section 6.2).

    Args:
        grid_map: the true map.
        start: the first robot's start cell; ``None`` draws it uniformly from the largest free
            component with ``seed``.
        sensor: the beam sensor (default: 720 beams, radius 20 cells).
        starts: several start cells (one robot each); overrides ``start``.
        seed: seed for a random start.
        trace_cells: record the trace after the scan at every cell of a path, not only after
            every move (finer coverage curves and path-to-95 %, for evaluation; a little slower).
    """

    def __init__(
        self,
        grid_map: GridMap,
        start: Cell | None = None,
        sensor: BeamSensor | None = None,
        *,
        starts: Sequence[Cell] | None = None,
        seed: int | None = None,
        trace_cells: bool = False,
    ) -> None:
        self.map = grid_map
        self.sensor = sensor if sensor is not None else BeamSensor()
        if starts is None:
            if start is None:
                start = grid_map.random_start(np.random.default_rng(seed))
            starts = [start]
        if len(starts) == 0:
            raise MapError(f"{grid_map.name}: at least one start cell is needed")
        cells = [grid_map.check_start(s) for s in starts]
        self.robots = [Robot(position=c, start=c) for c in cells]
        self.belief = BeliefMap(grid_map.shape, self.sensor.pad)
        self._visibility = truth_visibility(grid_map, self.sensor)
        component = np.zeros(grid_map.shape, dtype=bool)
        for c in cells:
            component |= grid_map.component_of(c)
        self._component = component
        self._component_size = int(component.sum())
        self.trace_cells = trace_cells
        self._counted_flat = pad_grid(component & grid_map.free, self.sensor.pad, 0).reshape(-1)
        self.initial_entropy = float(grid_map.height * grid_map.width)  # H0: all cells unknown
        self._cache: dict[str, tuple[object, object]] = {}
        # cells a scan was taken from: the truth never changes, so a second scan there reveals nothing
        self._scanned = np.zeros(self._counted_flat.shape, dtype=bool)
        self.sense(np.array(cells))
        self.elapsed = 0.0  # team time: robots move at one cell per unit of time (see advance)
        self.trace: list[tuple[float, float]] = [(0.0, self.explored_rate)]  # (total path, explored rate)
        self.time_trace: list[tuple[float, float]] = [(0.0, self.explored_rate)]  # (elapsed time, explored rate)

    # ----------------------------------------------------------------- state and metrics
    @property
    def position(self) -> Cell:
        """Robot 0's cell (row, col)."""
        return self.robots[0].position

    @property
    def path_length(self) -> float:
        """Total path driven by all robots, in cells (straight step 1, diagonal sqrt(2))."""
        return float(sum(r.path_length for r in self.robots))

    @property
    def entropy(self) -> float:
        """Shannon entropy of the belief (eq. 4): one bit per unknown cell."""
        return float(self.belief.n_unknown)

    @property
    def explored_rate(self) -> float:
        """Known-free cells of the start's free component over that component's size (eq. 15)."""

        return self._known_free_count / self._component_size

    @property
    def unexplored_cells(self) -> int:
        """Cells of the start's free component the belief does not yet hold free: the true free
        area still to explore (privileged: it reads the true map)."""
        return self._component_size - self._known_free_count

    @property
    def _known_free_count(self) -> int:
        def count() -> int:
            return int(np.count_nonzero((self.belief.array == FREE) & self._component))

        return self._cached("known_free_count", count, per_position=False)

    @property
    def efficiency(self) -> float:
        """Exploration efficiency (eq. 17): (H0 - H) / path length; 0 before the first move."""
        length = self.path_length
        return (self.initial_entropy - self.entropy) / length if length > 0 else 0.0

    @property
    def free_cells(self) -> int:
        """Free cells of the component being explored (the explored rate's denominator)."""
        return self._component_size

    # ----------------------------------------------------------------- sensing
    def sense(self, cells: np.ndarray) -> int:
        """Scan from every given (N, 2) cell; returns the number of cells that became known."""
        before = self.belief.n_unknown
        origins = self.belief.flat_index(cells)
        fresh = self._first_scans(origins)
        if len(fresh):
            self.belief.reveal(self._visibility.revealed(origins[fresh]), self._visibility.truth_flat)
        return before - self.belief.n_unknown

    def _first_scans(self, flat: np.ndarray) -> np.ndarray:
        """The positions in ``flat`` (padded flat cells) of the cells no scan was taken from
        before, now marked scanned."""
        fresh = np.flatnonzero(~self._scanned[flat])
        self._scanned[flat[fresh]] = True
        return fresh

    def mi_gain(self, points: np.ndarray) -> np.ndarray:
        """MI gain (eq. 5) of a scan from each (N, 2) cell over the current belief -> (N,) counts."""
        points = np.asarray(points, dtype=np.int64).reshape(-1, 2)
        h, w = self.map.shape
        inside = (points[:, 0] >= 0) & (points[:, 0] < h) & (points[:, 1] >= 0) & (points[:, 1] < w)
        if not inside.all():
            bad = points[~inside][0].tolist()
            raise ValueError(f"mi_gain: point {tuple(bad)} is outside the {h}x{w} map")
        flat = self.belief.flat_index(points)
        return self.sensor.gain(self.belief.padded.reshape(-1), self.belief.padded_width, flat)

    def true_gain(self, points: np.ndarray) -> np.ndarray:
        """What a scan from each (N, 2) cell would add to the explored rate's numerator: the cells of
        the start's free component, not yet known free, that the scan reveals on the true map ->
        (N,) counts. Privileged (it reads the true map): for a teacher in training, never a policy."""
        points = np.asarray(points, dtype=np.int64).reshape(-1, 2)
        if not len(points):
            return np.zeros(0, dtype=np.int64)
        flat = self._visibility.flat_index(points)
        cells = flat[:, None] + self._visibility.offsets[None, :]
        fresh = self._counted_flat[cells].astype(bool) & (self.belief.padded.reshape(-1)[cells] != FREE)
        return np.count_nonzero(self._visibility.visible(flat) & fresh, axis=1)

    # ----------------------------------------------------------------- planning
    def _cached(self, key: str, compute, per_position: bool = True):
        """``compute()``, reused until the belief (or, if ``per_position``, a robot) changes."""
        stamp = (self.belief.version, tuple(r.position for r in self.robots) if per_position else None)
        hit = self._cache.get(key)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        value = compute()
        self._cache[key] = (stamp, value)
        return value

    def distance_field(self, robot: int = 0) -> DistanceField:
        """Shortest paths over known-free cells from the robot (cached until the world changes)."""
        source = self.robots[self.check_robot(robot)].position
        return self._cached(f"dist{robot}", lambda: distance_field(self.belief.array == FREE, source))

    def distances(self, robot: int = 0) -> np.ndarray:
        """(H, W) path lengths from the robot over known-free cells; inf where unreachable."""
        return self.distance_field(robot).distances

    def path_to(self, target: Cell, robot: int = 0) -> np.ndarray:
        """(K, 2) shortest path of cells from the robot to ``target``, both ends included; read-only,
        kept until the world changes (a decision asks for it, then the move it drives)."""
        field, cell = self.distance_field(robot), (int(target[0]), int(target[1]))
        paths = self._cached(f"paths{robot}", dict)
        if cell not in paths:
            paths[cell] = field.path_to(cell)
            paths[cell].flags.writeable = False
        return paths[cell]

    def clearance(self) -> np.ndarray:
        """(H, W) distance from each cell to the nearest known-occupied cell (or the map edge)."""
        return self._cached("clearance", lambda: clearance(self.belief.array == OCCUPIED), per_position=False)

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """:meth:`clearance` at (N, 2) cells only (cheaper for a few candidates)."""
        return clearance_at(self.belief.array == OCCUPIED, points)

    def frontiers(self) -> np.ndarray:
        """(K, 2) frontier cells: known-free cells with an unknown 4-neighbour."""
        return self.frontier_clusters().cells

    def frontier_clusters(self) -> FrontierClusters:
        """Frontier cells grouped into 8-connected clusters with representative cells."""
        compute = lambda: frontier_clusters(frontier_mask(self.belief.array))  # noqa: E731
        return self._cached("frontiers", compute, per_position=False)

    # ----------------------------------------------------------------- acting
    def check_robot(self, robot: int) -> int:
        """``robot`` if it indexes a robot of this world, else ValueError naming it."""
        if not isinstance(robot, (int, np.integer)) or not 0 <= robot < len(self.robots):
            raise ValueError(f"robot index {robot!r} is out of range: this world has {len(self.robots)} robot(s)")
        return int(robot)

    def move_to(self, target: Cell, robot: int = 0) -> float:
        """Drive the robot along the shortest known-free path to ``target``, scanning at every
        cell of the path. Returns the length moved. Raises ValueError if unreachable."""
        robot = self.check_robot(robot)
        target = (int(target[0]), int(target[1]))
        path = self.path_to(target, robot)
        bot = self.robots[robot]
        moved = path_length(path)
        lead = self._lead(robot, path)  # 0 but after a team move that ended between cells
        if len(path) > 1:
            if self.trace_cells:
                steps = np.cumsum(_step_lengths(path))
                self._sense_traced(path[1:], self.path_length + steps, self.elapsed + (steps - lead))
            else:
                self.sense(path[1:])
        bot.position = target
        bot.path_length += moved
        bot.segments.append(path[1:])
        bot.targets.append(target)
        bot.underway = 0.0
        self.elapsed += moved - lead
        self._add_trace_point()
        return moved

    def _lead(self, robot: int, path: np.ndarray) -> float:
        """The time robot ``robot`` has already spent on the first step of ``path``."""
        underway = self.robots[robot].underway
        return min(underway, float(_step_lengths(path[:2])[0])) if underway and len(path) > 1 else 0.0

    def advance(self, paths: dict[int, np.ndarray]) -> dict[int, float]:
        """Move several robots at once, at the same speed (one cell per unit of time, a diagonal
        step its length), each along its (K, 2) cell path (from its cell to its target), until the
        first of them arrives; every robot scans at every cell it passes. A robot that arrives
        records its target. Returns the length each robot moved (``elapsed`` grows by the time
        that passed: the shortest of the paths). Robots move cell by cell: one that is between two
        cells when the first arrives stays on the last cell it reached and keeps the time it has
        spent towards the next one (``Robot.underway``) for its next move, so no time is lost.

        One moving robot drives its whole path, as :meth:`move_to`.
        """
        moving = {}
        for robot, path in paths.items():
            robot, path = self.check_robot(robot), np.asarray(path, dtype=np.int64).reshape(-1, 2)
            if tuple(path[0]) != self.robots[robot].position:
                raise ValueError(f"advance: the path of robot {robot} starts at {tuple(path[0])}, "
                                 f"not at its cell {self.robots[robot].position}")
            if len(path) > 1:
                moving[robot] = path
        if len(moving) == 1:
            ((robot, path),) = moving.items()
            return {robot: self.move_to(tuple(path[-1]), robot)}
        if not moving:
            return {}
        # a robot that stopped between two cells last time has already spent ``underway`` of the next step
        arrival = {robot: np.cumsum(_step_lengths(path)) - self._lead(robot, path) for robot, path in moving.items()}
        horizon = min(float(t[-1]) for t in arrival.values())
        cells, costs, times, owners = [], [], [], []
        for robot, path in moving.items():
            n = int(np.searchsorted(arrival[robot], horizon + 1e-9, side="right"))  # cells reached in time
            cells.append(path[1 : n + 1])
            costs.append(_step_lengths(path)[:n])
            times.append(arrival[robot][:n])
            owners.append(np.full(n, robot))
        cells, costs, times, owners = map(np.concatenate, (cells, costs, times, owners))
        order = np.argsort(times, kind="stable")  # scans in time order (robot order at equal times)
        if self.trace_cells:
            self._sense_traced(cells[order], self.path_length + np.cumsum(costs[order]), self.elapsed + times[order])
        else:
            self.sense(cells)
        moved = {}
        for robot, path in moving.items():
            mine = owners == robot
            bot = self.robots[robot]
            moved[robot] = float(costs[mine].sum())
            if mine.any():
                bot.position = tuple(int(v) for v in cells[mine][-1])
                bot.path_length += moved[robot]
                bot.segments.append(cells[mine])
            reached = float(times[mine][-1]) if mine.any() else -self._lead(robot, path)
            bot.underway = max(horizon - reached, 0.0) if len(path) - 1 > int(mine.sum()) else 0.0
            if bot.position == tuple(int(v) for v in path[-1]):
                bot.targets.append(bot.position)
        self.elapsed += horizon
        self._add_trace_point()
        return moved

    def _add_trace_point(self) -> None:
        self.trace.append((self.path_length, self.explored_rate))
        self.time_trace.append((self.elapsed, self.explored_rate))

    def _sense_traced(self, cells: np.ndarray, lengths: np.ndarray, times: np.ndarray) -> None:
        """Scan from the (N, 2) cells in turn, with a trace point after each scan but the last
        (the caller adds that one): total path ``lengths[i]`` and elapsed time ``times[i]``."""
        origins = self.belief.flat_index(cells)
        fresh = self._first_scans(origins)
        revealed, by = self._visibility.revealed_by(origins[fresh])
        by = fresh[by]  # the position in ``cells`` of the scan that saw each cell
        new = (self.belief.padded.reshape(-1)[revealed] == UNKNOWN) & self._counted_flat[revealed]
        flat, by = revealed[new], by[new]
        order = np.lexsort((by, flat))  # each newly seen free cell counts at its first scan
        first = np.ones(len(order), dtype=bool)
        first[1:] = flat[order][1:] != flat[order][:-1]
        gained = np.cumsum(np.bincount(by[order][first], minlength=len(cells)))
        rates = (self.explored_rate + gained / self._component_size)[:-1].tolist()
        self.trace.extend(zip(lengths[:-1].tolist(), rates))
        self.time_trace.extend(zip(times[:-1].tolist(), rates))
        self.belief.reveal(revealed, self._visibility.truth_flat)


def _step_lengths(path: np.ndarray) -> np.ndarray:
    """(K - 1,) length of each step of a (K, 2) cell path: 1 straight, sqrt(2) diagonal."""
    return np.where(np.abs(np.diff(path, axis=0)).sum(axis=1) == 2, np.sqrt(2.0), 1.0)
