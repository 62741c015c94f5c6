"""Baselines on tiny hand-made maps where the right behaviour is known."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from kit import corridor
from kit import two_rooms as _two_rooms

from envs import BeamSensor, ExplorationWorld
from lags_rl.methods import EpisodeSettings, make_method, nearest_frontier

SMALL = EpisodeSettings(sensor_radius=5, sensor_beams=180, max_steps=200)

# corridor(): 5 x 60, a free 3 x 58 corridor. two_rooms(): 11 x 27, two 9 x 12 rooms side by
# side, a 3-cell door (rows 4..6) in the one-cell wall at column 13 between them.
two_rooms = functools.partial(_two_rooms, 9, 12, door=3)


@pytest.mark.parametrize("method", ["nf", "mi", "ls"])
def test_every_baseline_explores_the_corridor_end_to_end(method):
    result = make_method(method).run(corridor(), (2, 2), SMALL, np.random.default_rng(0))
    assert result.explored_rate == 1.0
    assert result.stop_reason == "no_candidates"
    # from one end the robot must drive to within a sensor radius of the other end
    assert 58 - 2 - 5 - 1 <= result.path_length <= 2 * 58
    columns = [c for _, c in result.targets]
    assert columns == sorted(columns)  # never turns back in a corridor


def test_nearest_frontier_picks_the_closest_frontier_cell():
    world = ExplorationWorld(corridor(), start=(2, 30), sensor=BeamSensor(5, 180))
    target = nearest_frontier(world)
    d = world.distances()
    frontier = world.frontiers()
    best = min(d[r, c] for r, c in frontier)
    assert d[target] == best
    for _ in range(50):
        t = nearest_frontier(world)
        if t is None:
            break
        world.move_to(t)
    assert nearest_frontier(world) is None and world.explored_rate == 1.0


def test_mi_goes_to_the_cell_with_the_largest_gain():
    world = ExplorationWorld(two_rooms(), start=(5, 3), sensor=BeamSensor(5, 180))
    method = make_method("mi")
    target = method.decide(world, np.random.default_rng(0))
    from envs.candidates import mi_surface

    cells, gain = mi_surface(world)
    assert world.mi_gain(np.array([target]))[0] == gain.max()


def test_two_rooms_all_methods_cross_the_door():
    for name in ("nf", "mi", "ls"):
        result = make_method(name).run(two_rooms(), (5, 3), SMALL, np.random.default_rng(1))
        assert result.explored_rate == 1.0, name
        assert any(c > 13 for _, c in result.targets), name  # went into the second room
        assert result.path_length_to_95 is not None and result.path_length_to_95 <= result.path_length


def test_ls_rescues_at_a_dead_end():
    """Back at the explored end of a corridor nothing near gains anything: frontier rescue."""
    ls = make_method("ls")
    world = ExplorationWorld(corridor(), start=(2, 2), sensor=BeamSensor(5, 180))
    for column in (6, 10, 14, 18, 22):
        world.move_to((2, column))
    world.move_to((2, 2))  # everything within the sensor window is known now
    assert world.mi_gain(ls.sample(world, np.random.default_rng(0))).max() <= ls.min_gain
    target = ls.decide(world, np.random.default_rng(0))
    assert target == nearest_frontier(world) and target[1] > 20


def test_runs_are_reproducible_and_seeds_matter_for_ls():
    m = two_rooms()
    a = make_method("ls").run(m, (5, 3), SMALL, np.random.default_rng(3))
    b = make_method("ls").run(m, (5, 3), SMALL, np.random.default_rng(3))
    assert a.targets == b.targets and a.path_length == b.path_length
    # on this map the draws matter: the start's window holds more safe cells (46) than LS
    # samples (40), so the rng-scrambled Sobol points pick a subset, and two rngs pick differently
    ls = make_method("ls")
    world = ExplorationWorld(two_rooms(), start=(5, 3), sensor=SMALL.sensor())
    draws = [{tuple(p) for p in ls.sample(world, np.random.default_rng(s)).tolist()} for s in (3, 4)]
    assert draws[0] != draws[1]
    c = make_method("ls").run(two_rooms(), (5, 3), SMALL, np.random.default_rng(4))
    assert c.explored_rate == a.explored_rate == 1.0
    assert c.targets != a.targets and c.path_length != a.path_length


def test_max_steps_cuts_an_episode():
    result = make_method("nf").run(corridor(), (2, 2), EpisodeSettings(5, 180, max_steps=2), np.random.default_rng(0))
    assert result.steps == 2 and result.stop_reason == "max_steps" and result.explored_rate < 1.0


def test_unknown_method_is_an_error():
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        make_method("nope")


@pytest.mark.parametrize("name, checkpoint", [("lags", None), ("gs", None), ("lags", "lags_sizes_gain.pt")])
def test_shipped_checkpoints_load_and_explore(name, checkpoint):
    """checkpoints/lags.pt and checkpoints/gs.pt are the evaluation defaults and must run, and so
    must every other checkpoint the README describes."""
    from envs import load_map
    from envs.task import EMBEDDED_MAPS
    from lags_rl.methods.lags import SHIPPED

    grid_map = load_map(EMBEDDED_MAPS / "test" / "gen_60x80_s1_0.png")
    method = make_method(name, **({"checkpoint": str(SHIPPED / checkpoint)} if checkpoint else {}))
    assert method.checkpoint.endswith(checkpoint or f"{name}.pt")
    result = method.run(grid_map, grid_map.random_start(np.random.default_rng(0)), EpisodeSettings(max_steps=3),
                        np.random.default_rng(0))
    assert 1 <= result.steps <= 3 and result.explored_rate > 0.1 and result.path_length_to_95 is None


@pytest.mark.parametrize("new, old, robots", [
    (("pointer", {}), ("lags-pointer", {}), 1),
    (("pointer", {}), ("mr-pointer", {}), 2),
    (("pointer", {"checkpoint": "multi_robot_team.pt"}), ("mr-learned", {}), 2),
    (("pointer", {"checkpoint": "multi_robot_team.pt"}), ("mr-learned", {}), 1),
    (("pointer", {"checkpoint": "multi_robot.pt"}), ("mr-learned", {"checkpoint": "multi_robot.pt"}), 2),
])
def test_the_shipped_pointer_checkpoints_give_the_same_episodes_under_their_new_name(new, old, robots):
    """``pointer`` (with ``checkpoint=multi_robot_team.pt``, the old ``mr-learned``) drives one robot or a
    team exactly as the old names did."""
    from envs import load_map
    from envs.task import EMBEDDED_MAPS, team_starts
    from lags_rl.methods.lags import SHIPPED

    grid_map = load_map(EMBEDDED_MAPS / "test" / "gen_60x80_s1_0.png")
    starts = team_starts(grid_map, robots, np.random.default_rng(5))
    settings = EpisodeSettings(max_steps=12)

    def run(name, options):
        options = {k: str(SHIPPED / v) for k, v in options.items()}
        method = make_method(name, robots, **options)
        team = getattr(method, "team", False)
        return method.run(grid_map, starts if team else starts[0], settings, np.random.default_rng(1))

    a, b = run(*new), run(*old)
    assert a.steps == b.steps >= 2
    assert a.robot_targets == b.robot_targets and a.time_trace == b.time_trace
    assert (a.path_length, a.makespan, a.stop_reason) == (b.path_length, b.makespan, b.stop_reason)
