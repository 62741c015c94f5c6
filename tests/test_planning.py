"""Navigation against independent references: scipy Dijkstra on a hand-built graph, by-hand cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import distance_transform_bf

from envs.planning import (
    clearance,
    clearance_at,
    distance_field,
    frontier_clusters,
    frontier_mask,
    path_length,
)
from reference import reference_distances


@pytest.mark.parametrize("seed", range(5))
def test_distance_field_matches_scipy_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    free = rng.random((17, 23)) > 0.3
    source = tuple(int(x) for x in np.argwhere(free)[rng.integers(free.sum())])
    field = distance_field(free, source)
    expected = reference_distances(free, source)
    assert np.array_equal(np.isinf(field.distances), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(field.distances[finite], expected[finite], rtol=0, atol=1e-9)


def test_no_corner_cutting():
    free = np.array([[1, 0], [0, 1]], dtype=bool)
    field = distance_field(free, (0, 0))
    assert np.isinf(field.distances[1, 1])
    free = np.ones((3, 3), dtype=bool)
    free[1, 1] = False  # a pillar: going round it diagonally past its corners is not allowed
    field = distance_field(free, (0, 0))
    assert field.distances[2, 2] == pytest.approx(4.0)
    assert field.distances[0, 2] == pytest.approx(2.0)


def test_paths_are_shortest_and_connected():
    rng = np.random.default_rng(11)
    free = rng.random((25, 25)) > 0.25
    source = tuple(int(x) for x in np.argwhere(free)[0])
    field = distance_field(free, source)
    for target in np.argwhere(np.isfinite(field.distances))[::17]:
        path = field.path_to(tuple(target))
        assert tuple(path[0]) == source and tuple(path[-1]) == tuple(target)
        assert free[path[:, 0], path[:, 1]].all()
        steps = np.abs(np.diff(path, axis=0))
        assert (steps.max(axis=1) == 1).all()  # 8-connected unit moves
        for (r, c), (r2, c2) in zip(path[:-1], path[1:]):
            if r != r2 and c != c2:
                assert free[r, c2] and free[r2, c]
        assert path_length(path) == pytest.approx(field.distances[tuple(target)])


def test_unreachable_target_and_wall_source_raise():
    free = np.ones((3, 5), dtype=bool)
    free[:, 2] = False
    field = distance_field(free, (1, 0))
    with pytest.raises(ValueError, match="not reachable"):
        field.path_to((1, 4))
    with pytest.raises(ValueError, match="not a free cell"):
        distance_field(free, (0, 2))


def test_path_length_by_hand():
    path = np.array([[0, 0], [1, 1], [1, 2], [2, 3]])
    assert path_length(path) == pytest.approx(1 + 2 * math.sqrt(2))
    assert path_length(path[:1]) == 0.0


def test_clearance_matches_brute_force():
    rng = np.random.default_rng(2)
    occupied = rng.random((20, 30)) < 0.1
    padded = np.pad(~occupied, 1, constant_values=False)
    expected = distance_transform_bf(padded)[1:-1, 1:-1]
    np.testing.assert_allclose(clearance(occupied), expected)
    assert clearance(np.zeros((5, 5), dtype=bool))[2, 2] == 3.0  # the map edge is a wall


def test_frontiers_by_hand():
    belief = np.array(
        [
            [0, 0, 0, -1, -1],
            [0, 1, 0, -1, -1],
            [0, 0, 0, 0, -1],
            [-1, 0, 1, 1, 1],
        ],
        dtype=np.int8,
    )
    mask = frontier_mask(belief)
    expected = {(0, 2), (1, 2), (2, 3), (2, 0), (3, 1)}
    assert {tuple(x) for x in np.argwhere(mask)} == expected
    clusters = frontier_clusters(mask)
    assert len(clusters) == 2  # {(0,2),(1,2),(2,3)} and {(2,0),(3,1)} (8-connected)
    assert sorted(clusters.sizes.tolist()) == [2, 3]
    for rep, label in zip(clusters.representatives, range(len(clusters))):
        members = clusters.cells[clusters.labels == label]
        assert any((rep == m).all() for m in members)
    big = int(np.argmax(clusters.sizes))
    assert tuple(clusters.representatives[big]) == (1, 2)  # nearest the centroid (1, 2.33)


def test_no_frontiers_when_nothing_unknown():
    belief = np.zeros((4, 4), dtype=np.int8)
    clusters = frontier_clusters(frontier_mask(belief))
    assert len(clusters) == 0 and clusters.cells.shape == (0, 2)


def test_clearance_at_points_equals_the_full_transform():
    rng = np.random.default_rng(4)
    occupied = rng.random((31, 17)) < 0.08
    points = np.argwhere(~occupied)
    np.testing.assert_allclose(clearance_at(occupied, points), clearance(occupied)[points[:, 0], points[:, 1]])
    assert clearance_at(np.zeros((4, 4), dtype=bool), np.array([[0, 0], [1, 2]])).tolist() == [1.0, 2.0]
