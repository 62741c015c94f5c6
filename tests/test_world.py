"""ExplorationWorld: metrics by hand, sensing along paths, shared belief, bad input."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from kit import corridor
from kit import two_rooms as _two_rooms
from reference import brute_force_gain, brute_force_scan

from envs import BeamSensor, ExplorationWorld, GridMap, MapError
from envs.planning import path_length
from envs.sensor import FREE, OCCUPIED, UNKNOWN

# A 5 x 30 room: wall border, free 3 x 28 inside.
corridor_map = functools.partial(corridor, length=28, width=3)
# 8 x 22: two 6 x 8 rooms joined by a one-cell door at (3, 9), plus an isolated 2 x 2 closet
# (rows 2..3, columns 19..20), another component.
two_rooms = functools.partial(_two_rooms, 6, 8, door=1, closet=2)


def test_initial_state_by_hand():
    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=BeamSensor(3, 360))
    belief = world.belief.array
    assert belief.dtype == np.int8
    # radius 3 from (2, 2) in a 3-row corridor: free columns 1..5 (centres within 3)
    known_free = {tuple(x) for x in np.argwhere(belief == FREE)}
    expected = {(r, c) for r in range(1, 4) for c in range(1, 29) if (r - 2) ** 2 + (c - 2) ** 2 <= 9}
    assert known_free == expected
    assert world.explored_rate == pytest.approx(len(expected) / (3 * 28))
    assert world.unexplored_cells == 3 * 28 - len(expected)
    assert world.entropy == np.count_nonzero(belief == UNKNOWN)
    assert world.initial_entropy == 5 * 30
    assert world.path_length == 0.0 and world.efficiency == 0.0
    assert world.trace == [(0.0, world.explored_rate)]


def test_move_senses_along_the_path():
    sensor = BeamSensor(3, 360)
    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=sensor)
    total = 0.0
    for column in (5, 8, 11, 14):  # each target is at the edge of what is known
        total += world.move_to((2, column))
    assert total == pytest.approx(12.0)
    assert world.position == (2, 14) and world.path_length == pytest.approx(12.0)
    # a scan at every cell of the path: known = union of the scans from columns 2..14
    expected = set()
    for c in range(2, 15):
        expected |= brute_force_scan(corridor_map().occupied, (2, c), 3, 360)
    known = {tuple(x) for x in np.argwhere(world.belief.array != UNKNOWN)}
    assert known == expected
    assert [length for length, _ in world.trace] == pytest.approx([0, 3, 6, 9, 12])
    assert world.trace[-1][1] == world.explored_rate
    h0 = 150
    assert world.efficiency == pytest.approx((h0 - world.entropy) / 12.0)


def test_a_path_is_kept_read_only_until_the_world_changes():
    """``path_to`` gives the distance field's path, the same read-only array when asked again, and
    a new path from the robot's new cell once it moved."""
    from envs.planning import distance_field

    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=BeamSensor(3, 360))
    path = world.path_to((2, 5))
    free = world.belief.array == FREE
    assert np.array_equal(path, distance_field(free, (2, 2)).path_to((2, 5)))
    assert world.path_to((2, 5)) is path and not path.flags.writeable
    assert np.array_equal(world.path_to((3, 4)), distance_field(free, (2, 2)).path_to((3, 4)))
    world.move_to((2, 5))
    assert np.array_equal(world.path_to((2, 8)), distance_field(world.belief.array == FREE, (2, 5)).path_to((2, 8)))
    assert world.path_to((2, 5)).tolist() == [[2, 5]]


def test_diagonal_move_length():
    world = ExplorationWorld(corridor_map(), start=(1, 1), sensor=BeamSensor(4, 360))
    assert world.move_to((3, 3)) == pytest.approx(2 * math.sqrt(2))


def test_full_exploration_reaches_rate_one_and_ignores_other_components():
    world = ExplorationWorld(two_rooms(), start=(3, 3), sensor=BeamSensor(20, 720))
    world.move_to((3, 9))
    world.move_to((3, 14))
    assert world.free_cells == 6 * 8 * 2 + 1  # the closet is not part of the explored component
    assert world.explored_rate == 1.0
    assert len(world.frontiers()) == 0


def test_mi_gain_matches_brute_force_on_the_belief():
    world = ExplorationWorld(two_rooms(), start=(3, 3), sensor=BeamSensor(6, 180))
    points = np.argwhere(world.map.free)
    gains = world.mi_gain(points)
    belief = np.asarray(world.belief.array)
    expected = [brute_force_gain(belief, (int(r), int(c)), 6, 180) for r, c in points]
    assert gains.tolist() == expected
    assert world.mi_gain(np.array([world.position]))[0] == 0  # nothing left to see from here


def test_true_gain_counts_the_free_cells_of_the_component_a_scan_there_would_newly_reveal():
    """``true_gain`` against a brute-force scan of the true map: the cells it reveals that are free,
    in the start's component (not the closet) and not yet known free; at most the MI (which also
    counts unknown walls and cells a wall hides), and less somewhere; from a scanned cell, 0."""
    from scipy import ndimage

    grid_map = two_rooms()
    world = ExplorationWorld(grid_map, start=(3, 3), sensor=BeamSensor(6, 180))
    labels, _ = ndimage.label(grid_map.free, structure=np.ones((3, 3)))
    component = labels == labels[3, 3]
    assert component.sum() == world.free_cells and not component[2, 19]  # the closet is apart
    points = np.argwhere(grid_map.free)
    for _ in range(2):
        belief = np.asarray(world.belief.array)
        want = [sum(component[cell] and belief[cell] != FREE
                    for cell in brute_force_scan(grid_map.occupied, (int(r), int(c)), 6, 180)) for r, c in points]
        got = world.true_gain(points)
        assert got.tolist() == want
        mi = world.mi_gain(points)
        assert (got <= mi).all() and (got < mi).any()
        assert world.true_gain(np.array([world.position]))[0] == 0
        world.move_to((3, 9))  # to the door: a second, partly known state
    assert world.true_gain(np.zeros((0, 2), dtype=np.int64)).shape == (0,)


def test_mi_gain_rejects_points_outside():
    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=BeamSensor(3, 90))
    with pytest.raises(ValueError, match="outside"):
        world.mi_gain(np.array([[2, 30]]))


def test_distances_and_frontiers_follow_the_belief():
    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=BeamSensor(3, 360))
    d = world.distances()
    assert d[2, 2] == 0 and d[2, 5] == pytest.approx(3.0)
    assert np.isinf(d[2, 10])  # not known yet
    frontier = {tuple(x) for x in world.frontiers()}
    assert frontier and all(world.belief.array[f] == FREE for f in frontier)
    assert all(c >= 4 for _, c in frontier)  # only at the known end of the corridor
    world.move_to((2, 5))
    assert np.isfinite(world.distances()[2, 7])
    with pytest.raises(ValueError, match="not reachable"):
        world.move_to((2, 27))


def test_clearance_counts_known_obstacles_only():
    world = ExplorationWorld(corridor_map(), start=(2, 2), sensor=BeamSensor(3, 360))
    clearance = world.clearance()
    assert clearance[2, 2] == 2.0  # walls at rows 0 and 4
    assert clearance[1, 2] == 1.0


def test_two_robots_share_one_belief():
    sensor = BeamSensor(3, 360)
    world = ExplorationWorld(corridor_map(), starts=[(2, 2), (2, 26)], sensor=sensor)
    left = ExplorationWorld(corridor_map(), start=(2, 2), sensor=sensor)
    right = ExplorationWorld(corridor_map(), start=(2, 26), sensor=sensor)
    union = (left.belief.array != UNKNOWN) | (right.belief.array != UNKNOWN)
    assert np.array_equal(world.belief.array != UNKNOWN, union)
    world.move_to((2, 24), robot=1)
    assert world.robots[1].position == (2, 24) and world.robots[0].position == (2, 2)
    assert world.path_length == pytest.approx(2.0)
    assert np.isfinite(world.distances(robot=0)[2, 4])


def test_random_start_is_seeded_and_in_the_largest_component():
    m = two_rooms()
    starts = {ExplorationWorld(m, seed=s, sensor=BeamSensor(3, 90)).position for s in range(20)}
    assert all(m.largest_component()[s] for s in starts)
    assert len(starts) > 5
    a = ExplorationWorld(m, seed=7, sensor=BeamSensor(3, 90)).position
    b = ExplorationWorld(m, seed=7, sensor=BeamSensor(3, 90)).position
    assert a == b


def test_bad_starts_raise_naming_the_map():
    m = corridor_map()
    with pytest.raises(MapError, match="corridor.*inside a wall"):
        ExplorationWorld(m, start=(0, 0))
    with pytest.raises(MapError, match="corridor.*outside"):
        ExplorationWorld(m, start=(9, 3))


def test_cached_truth_scans_equal_fresh_ones(test_maps_dir):
    m = GridMap.from_png(test_maps_dir / "gen_77x93_s2_0.png")
    sensor = BeamSensor(20, 720)
    world = ExplorationWorld(m, seed=1, sensor=sensor)
    for target in np.argwhere(np.isfinite(world.distances()))[::97][:4]:
        world.move_to(tuple(target))
    again = ExplorationWorld(m, seed=1, sensor=sensor)  # same map object: warm cache
    for target in world.robots[0].targets:
        again.move_to(target)
    assert np.array_equal(world.belief.array, again.belief.array)
    fresh = {tuple(x) for x in np.argwhere(world.belief.array != UNKNOWN)}
    expected = set()
    path_cells = [world.robots[0].start]
    probe = ExplorationWorld(m, start=world.robots[0].start, sensor=sensor)
    for target in world.robots[0].targets:
        path_cells += [tuple(p) for p in probe.path_to(target)]
        probe.move_to(target)
    for cell in set(path_cells):
        expected |= brute_force_scan(m.occupied, cell, 20, 720)
    assert fresh == expected
    assert world.belief.array[world.belief.array != UNKNOWN].min() >= FREE
    assert OCCUPIED in world.belief.array


def test_trace_cells_records_the_rate_after_every_path_cell(test_maps_dir):
    m = GridMap.from_png(test_maps_dir / "gen_60x80_s1_0.png")
    fine = ExplorationWorld(m, seed=2, trace_cells=True)
    coarse = ExplorationWorld(m, seed=2)
    for _ in range(4):
        cells = coarse.frontiers()
        d = coarse.distances()[cells[:, 0], cells[:, 1]]
        d[d == 0] = np.inf
        target = tuple(cells[int(np.argmin(d))])
        path = coarse.path_to(target)
        probe = ExplorationWorld(m, start=coarse.position, sensor=coarse.sensor)
        probe.belief.padded[:] = coarse.belief.padded
        probe.belief.version += 1
        expected = []
        for cell in path[1:]:  # scan cell by cell, the slow way
            probe.sense(np.array([cell]))
            expected.append(probe.explored_rate)
        n_before = len(fine.trace)
        fine.move_to(target)
        coarse.move_to(target)
        added = fine.trace[n_before:]
        assert [rate for _, rate in added] == pytest.approx(expected)
        assert added[-1] == (pytest.approx(coarse.path_length), pytest.approx(coarse.explored_rate))
        assert all(b[0] > a[0] for a, b in zip(fine.trace[:-1], fine.trace[1:]))
    assert np.array_equal(fine.belief.array, coarse.belief.array)


def test_driven_cells_go_round_the_wall_through_every_target():
    m = two_rooms()  # the wall column 9 between the rooms is open at the door (3, 9) only
    world = ExplorationWorld(m, start=(6, 5), sensor=BeamSensor(20, 360))
    targets = [(3, 9), (6, 5), (6, 12)]  # the straight line (6, 5) -> (6, 12) crosses the wall at (6, 9)
    for target in targets:
        world.move_to(target)
    cells = world.robots[0].driven_cells()
    steps = np.diff(cells, axis=0)
    assert tuple(cells[0]) == (6, 5) and tuple(cells[-1]) == world.position == (6, 12)
    assert np.abs(steps).max() == 1 and np.abs(steps).sum(axis=1).min() >= 1  # 8-adjacent, no standing still
    assert not m.occupied[cells[:, 0], cells[:, 1]].any()
    diagonal = np.abs(steps).sum(axis=1) == 2  # no corner cut: both cells beside a diagonal step are free
    assert not m.occupied[cells[:-1][diagonal, 0], cells[1:][diagonal, 1]].any()
    assert not m.occupied[cells[1:][diagonal, 0], cells[:-1][diagonal, 1]].any()
    ends = np.cumsum([len(segment) for segment in world.robots[0].segments])  # each move ends at its target
    assert cells[ends].tolist() == [list(t) for t in targets]
    assert [3, 9] in cells[ends[1] : ends[2]].tolist()  # the last move goes back through the door
    assert path_length(cells) == pytest.approx(world.path_length)


@pytest.mark.parametrize("trace_cells", [False, True])
def test_driving_back_over_scanned_cells_reveals_what_fresh_scans_do(test_maps_dir, trace_cells):
    """A scan is skipped where one was taken before (the truth never changes): driving there and
    back again must leave the belief and the trace as scanning every cell would."""
    m = GridMap.from_png(test_maps_dir / "gen_60x80_s1_0.png")
    sensor = BeamSensor(8, 360)  # a short range, so the way back still sees new cells
    world = ExplorationWorld(m, seed=3, sensor=sensor, trace_cells=trace_cells)
    start = world.position
    far = np.argwhere(np.isfinite(world.distances()))
    far = tuple(far[int(np.argmax(world.distances()[far[:, 0], far[:, 1]]))])
    cells = [start]
    for target in (far, start, far):
        path = world.path_to(target)
        before = len(world.trace)
        world.move_to(target)
        cells += [tuple(c) for c in path[1:]]
        probe = ExplorationWorld(m, start=start, sensor=sensor)
        for cell in cells[1:]:  # one scan per path cell, every time, the slow way
            probe.belief.reveal(probe._visibility.revealed(probe.belief.flat_index(np.array([cell]))),
                                probe._visibility.truth_flat)
            probe.belief.version += 1
        assert np.array_equal(world.belief.array, probe.belief.array)
        assert world.trace[-1][1] == pytest.approx(probe.explored_rate)
        if trace_cells:
            assert len(world.trace) - before == len(path) - 1
    expected = set()
    for cell in set(cells):
        expected |= brute_force_scan(m.occupied, cell, 8, 360)
    assert {tuple(x) for x in np.argwhere(world.belief.array != UNKNOWN)} == expected


def test_the_unexplored_cells_are_the_start_components_free_cells_not_yet_known_free():
    """The privileged area still to explore, counted by hand: the start's component (the two
    rooms and their door, not the closet) minus its known-free cells, after every move; a map
    fully explored has none left."""
    grid_map = two_rooms()
    world = ExplorationWorld(grid_map, start=(3, 3), sensor=BeamSensor(4, 360))
    free = grid_map.free
    component = np.zeros_like(free)
    component[1:7, 1:18] = free[1:7, 1:18]  # both rooms and the door; the closet lies at columns 19..20
    assert np.count_nonzero(component) == world.free_cells
    for _ in range(5):  # on to the known cell farthest right, then the next: the whole component
        reachable = np.argwhere(np.isfinite(world.distances(0)))
        world.move_to(tuple(reachable[np.lexsort((reachable[:, 0], reachable[:, 1]))[-1]]))
        known = np.count_nonzero((world.belief.array == FREE) & component)
        assert world.unexplored_cells == np.count_nonzero(component) - known
        assert world.explored_rate == known / np.count_nonzero(component)
    assert world.unexplored_cells == 0 and world.explored_rate == 1.0
