"""Procedural HouseExpo-like floor plans (occupancy grids, True = wall).

The house spans the map on one axis and may be narrower on the other (outside = wall, like
a HouseExpo house centred on its canvas). Its interior is split recursively by binary space
partitioning (BSP) into rooms separated by 1-cell walls; some top-level splits make corridors
instead (a free strip between two walls). Every split wall gets at least one door (a gap of
``door_min``-``door_max`` cells) where both sides are free, so each BSP subtree is connected
and hence the whole plan is one 4-connected free component. Then a few corner rooms are
removed (filled with wall: L-shaped and notched footprints), short wall stubs are added (each
kept only if the free space stays connected) and small free-standing pillars with clearance.

Everything is drawn by slicing rectangles; the only Python loops run over rooms, walls and
features (tens of them), never over cells.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

__all__ = ["FloorPlanParams", "generate_floor_plan", "keep_largest", "min_size"]

_FOUR = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class FloorPlanParams:
    """Knobs of :func:`generate_floor_plan` (all sizes in cells)."""

    min_room: int = 8            # smallest room side (must be >= door_max + 2)
    max_room: int = 44           # regions with a side longer than this are always split
    split_prob: float = 0.3      # chance to split a region that could stay a room
    door_min: int = 3            # door gap width range (inclusive)
    door_max: int = 5
    extra_door_prob: float = 0.2     # chance of a second door on an ordinary wall
    corridor_prob: float = 0.35      # chance that a top-level split is a corridor
    corridor_width: tuple[int, int] = (4, 6)
    corridor_min_length: int = 30    # corridors only along regions at least this long
    corridor_door_prob: float = 0.8  # chance of a door into each room along a corridor
    margin_share: float = 0.15       # the house spans the map on one axis and shrinks by up to
                                     # this share on the other (outside = wall), as in HouseExpo
    remove_rooms: int = 2            # at most this many corner rooms removed
    remove_prob: float = 0.5         # chance per attempt of removing one
    remove_max_share: float = 0.2    # removed rooms cover at most this share of the map in total
    stubs: int = 3                   # at most this many wall stubs
    stub_length: tuple[int, int] = (2, 6)
    pillars: int = 1                 # at most this many free-standing pillars
    pillar_size: tuple[int, int] = (1, 3)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def validate(self) -> None:
        """Raise ValueError on inconsistent parameters."""
        if not 1 <= self.door_min <= self.door_max:
            raise ValueError(f"need 1 <= door_min <= door_max, got {self.door_min}, {self.door_max}")
        if self.min_room < self.door_max + 2:
            raise ValueError(f"min_room ({self.min_room}) must be >= door_max + 2 ({self.door_max + 2})")
        if self.max_room < 2 * self.min_room + 1:
            raise ValueError(f"max_room ({self.max_room}) must be >= 2 * min_room + 1")
        lo, hi = self.corridor_width
        if not 1 <= lo <= hi:
            raise ValueError(f"bad corridor_width {self.corridor_width}")
        for name in ("margin_share", "split_prob", "extra_door_prob", "corridor_prob", "corridor_door_prob",
                     "remove_prob", "remove_max_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class _Room:
    r0: int
    r1: int
    c0: int
    c1: int
    corridor: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        return self.r1 - self.r0, self.c1 - self.c0


@dataclass(frozen=True)
class _Wall:
    horizontal: bool  # True: a row of wall cells at `line`, spanning columns [lo, hi)
    line: int
    lo: int
    hi: int
    corridor: bool = False


def min_size(params: FloorPlanParams | None = None) -> int:
    """Smallest height/width accepted by :func:`generate_floor_plan`."""
    return (params or FloorPlanParams()).min_room + 2


def generate_floor_plan(
    height: int,
    width: int,
    rng: np.random.Generator,
    params: FloorPlanParams | None = None,
) -> np.ndarray:
    """Return a (height, width) bool occupancy grid (True = wall) of a random floor plan.

    Deterministic given the state of ``rng``. The free cells form one 4-connected component,
    the outermost rows/columns are wall.
    """
    params = params or FloorPlanParams()
    params.validate()
    if height < min_size(params) or width < min_size(params):
        raise ValueError(f"map size {height}x{width} too small (minimum {min_size(params)} per side)")
    house = _footprint(height, width, rng, params)
    rooms, walls = _partition(house, rng, params)
    occ = np.ones((height, width), dtype=bool)
    for room in rooms:
        occ[room.r0:room.r1, room.c0:room.c1] = False
    doors = np.zeros_like(occ)
    for wall in walls:
        _cut_doors(occ, doors, wall, rng, params)
    _remove_rooms(occ, house, rooms, rng, params)
    _add_stubs(occ, doors, rooms, rng, params)
    _add_pillars(occ, rooms, rng, params)
    return keep_largest(occ)


# --------------------------------------------------------------------------- partition
def _footprint(height: int, width: int, rng: np.random.Generator, p: FloorPlanParams) -> _Room:
    """Interior of the house: full size on one axis, shrunk by <= margin_share on the other."""
    inner = [height - 2, width - 2]
    offset = [0, 0]
    axis = int(rng.integers(2))
    shrink = min(int(rng.random() * p.margin_share * inner[axis]), inner[axis] - p.min_room)
    if shrink > 0:
        offset[axis] = int(rng.integers(0, shrink + 1))
        inner[axis] -= shrink
    r0, c0 = 1 + offset[0], 1 + offset[1]
    return _Room(r0, r0 + inner[0], c0, c0 + inner[1])


def _partition(
    house: _Room, rng: np.random.Generator, p: FloorPlanParams
) -> tuple[list[_Room], list[_Wall]]:
    """BSP of the house interior into rooms and the walls between them."""
    rooms: list[_Room] = []
    walls: list[_Wall] = []
    stack: list[tuple[_Room, int]] = [(house, 0)]
    while stack:
        region, depth = stack.pop()
        children = _split(region, depth, rng, p, walls)
        if children is None:
            rooms.append(region)
        else:
            stack.extend((child, depth + 1) for child in reversed(children))
    return rooms, walls


def _split(
    region: _Room, depth: int, rng: np.random.Generator, p: FloorPlanParams, walls: list[_Wall]
) -> list[_Room] | None:
    """Split ``region`` (appending the new walls) or return None to keep it as a room."""
    if region.corridor:
        return None
    h, w = region.shape
    can_rows, can_cols = h >= 2 * p.min_room + 1, w >= 2 * p.min_room + 1
    if not (can_rows or can_cols):
        return None
    must = depth == 0 or max(h, w) > p.max_room  # the house always has >= 2 rooms if it fits
    if not must and rng.random() >= p.split_prob:
        return None
    if can_rows and can_cols:
        # Prefer cutting across the longer side (keeps rooms compact).
        across_rows = rng.random() < (0.8 if h > w else 0.2 if w > h else 0.5)
    else:
        across_rows = can_rows
    if depth <= 1 and rng.random() < p.corridor_prob:
        parts = _corridor_split(region, across_rows, rng, p, walls)
        if parts is not None:
            return parts
    return _wall_split(region, across_rows, rng, p, walls)


def _wall_split(
    region: _Room, across_rows: bool, rng: np.random.Generator, p: FloorPlanParams,
    walls: list[_Wall],
) -> list[_Room]:
    """One 1-cell wall across the region at a uniform position leaving rooms >= min_room."""
    lo, hi = (region.r0, region.r1) if across_rows else (region.c0, region.c1)
    q = int(rng.integers(lo + p.min_room, hi - p.min_room))  # wall line; both sides >= min_room
    walls.append(_wall_across(region, across_rows, q))
    return _slice(region, across_rows, [(lo, q), (q + 1, hi)])


def _corridor_split(
    region: _Room, across_rows: bool, rng: np.random.Generator, p: FloorPlanParams,
    walls: list[_Wall],
) -> list[_Room] | None:
    """Room | wall | corridor strip | wall | room, the strip parallel to the long side."""
    lo, hi = (region.r0, region.r1) if across_rows else (region.c0, region.c1)
    length = region.shape[1] if across_rows else region.shape[0]
    cw = int(rng.integers(p.corridor_width[0], p.corridor_width[1] + 1))
    if length < p.corridor_min_length or hi - lo < 2 * p.min_room + cw + 2:
        return None
    a = int(rng.integers(lo + p.min_room, hi - p.min_room - cw - 1 + 1))  # first wall line
    b = a + cw + 1  # second wall line
    walls.append(_wall_across(region, across_rows, a, corridor=True))
    walls.append(_wall_across(region, across_rows, b, corridor=True))
    parts = _slice(region, across_rows, [(lo, a), (a + 1, b), (b + 1, hi)])
    parts[1] = _Room(parts[1].r0, parts[1].r1, parts[1].c0, parts[1].c1, corridor=True)
    return parts


def _wall_across(region: _Room, across_rows: bool, q: int, corridor: bool = False) -> _Wall:
    if across_rows:
        return _Wall(True, q, region.c0, region.c1, corridor)
    return _Wall(False, q, region.r0, region.r1, corridor)


def _slice(region: _Room, across_rows: bool, spans: list[tuple[int, int]]) -> list[_Room]:
    if across_rows:
        return [_Room(a, b, region.c0, region.c1) for a, b in spans]
    return [_Room(region.r0, region.r1, a, b) for a, b in spans]


# --------------------------------------------------------------------------- doors
def _runs(ok: np.ndarray) -> np.ndarray:
    """(n, 2) array of [start, stop) of the True runs of a 1-D bool array."""
    edges = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    return np.stack([np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)], axis=1)


def _cut_doors(
    occ: np.ndarray, doors: np.ndarray, wall: _Wall, rng: np.random.Generator, p: FloorPlanParams
) -> None:
    """Cut one door (more on corridor walls / by chance) where both sides of ``wall`` are free."""
    grid = occ if wall.horizontal else occ.T
    dmask = doors if wall.horizontal else doors.T
    q, lo, hi = wall.line, wall.lo, wall.hi
    ok = ~grid[q - 1, lo:hi] & ~grid[q + 1, lo:hi]
    width = int(rng.integers(p.door_min, p.door_max + 1))
    runs = _runs(ok)
    runs = runs[runs[:, 1] - runs[:, 0] >= p.door_min]
    if len(runs) == 0:
        return  # cannot happen for valid params (the first run is >= min_room); kept safe
    order = rng.permutation(len(runs))
    extra = p.corridor_door_prob if wall.corridor else p.extra_door_prob
    for k, idx in enumerate(order):
        if k > 0 and rng.random() >= extra:
            continue
        start, stop = (int(v) for v in runs[idx])
        w = min(width, stop - start)
        if stop - start >= w + 2:  # keep the wall end visible next to a corner
            start, stop = start + 1, stop - 1
        s = int(rng.integers(start, stop - w + 1))
        grid[q, lo + s:lo + s + w] = False
        dmask[q, lo + s:lo + s + w] = True
        if not wall.corridor and k > 0:
            break  # at most two doors on an ordinary wall


# --------------------------------------------------------------------------- features
def _n_components(occ: np.ndarray) -> int:
    return int(ndimage.label(~occ, structure=_FOUR)[1])


def _remove_rooms(
    occ: np.ndarray, house: _Room, rooms: list[_Room], rng: np.random.Generator,
    p: FloorPlanParams,
) -> None:
    """Fill a few corner rooms (and their wall ring) to vary the footprint, if still connected."""
    h, w = occ.shape
    outer = [
        r for r in rooms
        if not r.corridor and r.r0 in (house.r0, house.r1 - r.shape[0])
        and r.c0 in (house.c0, house.c1 - r.shape[1])
    ]
    budget = p.remove_max_share * h * w
    if len(rooms) < 4 or not outer:
        return
    removed = 0
    for idx in rng.permutation(len(outer)):
        if removed >= p.remove_rooms:
            break
        if rng.random() >= p.remove_prob:
            continue
        r = outer[idx]
        area = (r.shape[0] + 2) * (r.shape[1] + 2)
        if area > budget:
            continue
        window = (slice(r.r0 - 1, r.r1 + 1), slice(r.c0 - 1, r.c1 + 1))
        saved = occ[window].copy()
        occ[window] = True
        if _n_components(occ) != 1:
            occ[window] = saved
        else:
            removed += 1
            budget -= area


def _add_stubs(
    occ: np.ndarray, doors: np.ndarray, rooms: list[_Room], rng: np.random.Generator,
    p: FloorPlanParams,
) -> None:
    """Short wall stubs sticking out of a room side, away from doors and corners."""
    lmin, lmax = p.stub_length
    if p.stubs <= 0 or not rooms:
        return
    n = int(rng.integers(0, p.stubs + 1))
    for _ in range(n):
        r = rooms[int(rng.integers(len(rooms)))]
        h, w = r.shape
        if r.corridor or min(h, w) < 2 * lmin + 4:
            continue
        side = int(rng.integers(4))  # 0 top, 1 bottom, 2 left, 3 right
        along, across = (w, h) if side < 2 else (h, w)
        length = int(rng.integers(lmin, min(lmax, across // 2) + 1))
        pos = int(rng.integers(2, along - 2))  # keep 2 cells from the room corners
        if side == 0:
            rows, cols = slice(r.r0, r.r0 + length), slice(r.c0 + pos, r.c0 + pos + 1)
        elif side == 1:
            rows, cols = slice(r.r1 - length, r.r1), slice(r.c0 + pos, r.c0 + pos + 1)
        elif side == 2:
            rows, cols = slice(r.r0 + pos, r.r0 + pos + 1), slice(r.c0, r.c0 + length)
        else:
            rows, cols = slice(r.r0 + pos, r.r0 + pos + 1), slice(r.c1 - length, r.c1)
        near = (slice(max(rows.start - 3, 0), rows.stop + 3), slice(max(cols.start - 3, 0), cols.stop + 3))
        if doors[near].any() or occ[rows, cols].any():
            continue
        occ[rows, cols] = True
        if _n_components(occ) != 1:
            occ[rows, cols] = False


def _add_pillars(
    occ: np.ndarray, rooms: list[_Room], rng: np.random.Generator, p: FloorPlanParams
) -> None:
    """Small free-standing blocks with >= 3 free cells all around (cannot disconnect)."""
    smin, smax = p.pillar_size
    clear = 3
    if p.pillars <= 0 or not rooms:
        return
    n = int(rng.integers(0, p.pillars + 1))
    for _ in range(n):
        r = rooms[int(rng.integers(len(rooms)))]
        size = int(rng.integers(smin, smax + 1))
        h, w = r.shape
        if r.corridor or min(h, w) < size + 2 * clear + 2:
            continue
        r0 = r.r0 + int(rng.integers(clear, h - clear - size + 1))
        c0 = r.c0 + int(rng.integers(clear, w - clear - size + 1))
        if occ[r0 - clear:r0 + size + clear, c0 - clear:c0 + size + clear].any():
            continue
        occ[r0:r0 + size, c0:c0 + size] = True


def keep_largest(occ: np.ndarray) -> np.ndarray:
    """``occ`` with every free 4-connected component but the largest filled with wall."""
    labels, n = ndimage.label(~occ, structure=_FOUR)
    if n <= 1:
        return occ
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels != int(np.argmax(sizes))
