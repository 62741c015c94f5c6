"""The exploration task for N robots: one robot is today's single-robot task bit for bit; the
shared belief is the union of every robot's scans; the time model; bad team input."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from envs import BeamSensor, ExplorationWorld, MapError
from envs.sensor import FREE
from envs.task import ExplorationTask, TaskConfig, team_starts
from kit import REPO, TEST_MAPS_DIR, TRAIN_MAPS_DIR, two_rooms
from reference import reference_distances

GOLDEN = REPO / "tests" / "data" / "single_robot_episodes.json"


ADDED_SINCE = ("unexplored_cells", "candidate_true_gain")  # observation keys newer than the recording: checked apart


def digest(obs: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(set(obs) - set(ADDED_SINCE)):
        h.update(key.encode())
        h.update(np.ascontiguousarray(obs[key]).tobytes())
    return h.hexdigest()[:16]


def record_single_robot_episodes() -> list[dict]:
    """Seeded single-robot episodes with a seeded random policy (some invalid and stop actions)."""
    out = []
    for source in ("frontier", "bo"):
        for seed in (0, 1):
            cfg = TaskConfig(candidate_source=source, max_steps=40, trace_cells=True)
            task = ExplorationTask([str(TEST_MAPS_DIR / "gen_60x80_s1_0.png"), str(TRAIN_MAPS_DIR / "gen_60x80_s0_1.png")], cfg)
            rng = np.random.default_rng(seed)
            obs = task.reset(rng)
            policy = np.random.default_rng(100 + seed)
            steps = [{"obs": digest(obs)}]
            while True:
                valid = np.flatnonzero(obs["action_mask"])
                action = int(policy.choice(valid[:-1])) if len(valid) > 1 and policy.random() > 0.03 else int(valid[-1])
                if policy.random() < 0.05:
                    action = int(cfg.max_candidates - 1)  # sometimes an empty slot (invalid)
                obs, reward, terminated, truncated, info = task.step(action, rng)
                free = task.world.free_cells  # the newer key agrees with the recorded explored rate
                assert obs["unexplored_cells"][0] == free - round(float(obs["explored_rate"][0]) * free)
                mask = obs["candidate_mask"]
                assert (obs["candidate_true_gain"][mask] == task.world.true_gain(obs["candidate_points"][mask])).all()
                steps.append({"action": action, "reward": reward.hex(), "obs": digest(obs), "terminated": terminated,
                              "truncated": truncated, "path_length": info["path_length"].hex(),
                              "stop_reason": info["stop_reason"]})
                if terminated or truncated:
                    break
            trace = [(float(a).hex(), float(b).hex()) for a, b in task.world.trace]
            out.append({"source": source, "seed": seed, "steps": steps,
                        "trace": hashlib.sha256(json.dumps(trace).encode()).hexdigest()[:16]})
    return out


def test_one_robot_is_the_single_robot_task_bit_for_bit():
    """tests/data/single_robot_episodes.json was recorded by the single-robot task before it
    served teams (commit 37941c0): observations (the keys of that time), rewards (float hex), path
    lengths, traces."""
    assert record_single_robot_episodes() == json.loads(GOLDEN.read_text())


def team_task(robots=2, **options) -> ExplorationTask:
    options.setdefault("candidate_source", "frontier")
    config = TaskConfig(robots=robots, max_steps=60, sensor_radius=6, sensor_beams=180, trace_cells=True, **options)
    return ExplorationTask(two_rooms(14, 30, name="team"), config)


def random_team_episode(task: ExplorationTask, seed: int):
    rng, policy = np.random.default_rng(seed), np.random.default_rng(seed + 7)
    observations = task.reset_team(rng)
    history = []
    while True:
        actions = []
        for obs in observations:
            valid = np.flatnonzero(obs["action_mask"])
            moves = valid[valid != task.stop_action]
            actions.append(int(policy.choice(moves)) if len(moves) else task.stop_action)
        observations, rewards, terminated, truncated, info = task.step_team(actions, rng)
        history.append((actions, rewards, info["elapsed"]))
        if terminated or truncated:
            return history


def test_the_shared_belief_is_the_union_of_each_robots_scans():
    """Replay each robot's driven cells in a world of its own: the union of those beliefs is
    the team's belief, cell for cell."""
    task = team_task(robots=3)
    random_team_episode(task, seed=2)
    world = task.world
    union = np.full(world.map.shape, -1, dtype=np.int8)
    for robot in world.robots:
        alone = ExplorationWorld(world.map, start=robot.start, sensor=task.sensor)
        alone.sense(robot.driven_cells())
        seen = alone.belief.array != -1
        assert (union[seen & (union != -1)] == alone.belief.array[seen & (union != -1)]).all()
        union[seen] = alone.belief.array[seen]
    assert (union == world.belief.array).all()
    assert all(len(r.driven_cells()) > 1 for r in world.robots)  # every robot moved


def test_robots_advance_together_until_the_first_arrives():
    grid = two_rooms(14, 30, name="team")
    world = ExplorationWorld(grid, starts=[(3, 3), (10, 3)], sensor=BeamSensor(6, 180))
    near = world.path_to((3, 6), 0)  # 3 straight steps
    far = world.path_to((10, 8), 1)  # 5 straight steps
    assert len(near) == 4 and len(far) == 6
    moved = world.advance({0: near, 1: far})
    assert world.elapsed == pytest.approx(3.0) and moved == {0: pytest.approx(3.0), 1: pytest.approx(3.0)}
    assert world.robots[0].position == (3, 6) and world.robots[1].position == (10, 6)
    assert world.robots[0].targets == [(3, 6)] and world.robots[1].targets == []  # robot 1 is on its way
    assert world.time_trace[-1][0] == pytest.approx(3.0) and world.trace[-1][0] == pytest.approx(6.0)
    with pytest.raises(ValueError, match="starts at"):
        world.advance({1: far})  # the old path no longer starts at robot 1's cell


def test_team_decisions_keep_or_change_targets_and_rewards_are_per_robot():
    task = team_task(robots=2, starts=[(3, 3), (10, 3)])
    rng = np.random.default_rng(0)
    observations = task.reset_team(rng)
    assert observations[0]["image"].shape[0] == 5 and observations[0]["action_mask"].shape == (task.n_actions,)
    assert not observations[0]["action_mask"][task.continue_action]  # no target yet
    far = [int(np.argmax(o["candidate_distance"] * o["candidate_mask"])) for o in observations]
    observations, rewards, terminated, truncated, info = task.step_team(far, rng)
    assert sum(t is None for t in task.targets) >= 1  # the first to arrive decides anew
    on_the_way = [i for i, t in enumerate(task.targets) if t is not None]
    for i in on_the_way:
        assert observations[i]["action_mask"][task.continue_action]
        others = observations[1 - i]
        assert (others["teammate_targets"][0] == task.targets[i]).all()
        assert others["image"][4][task.targets[i]] == 1.0  # the teammate's target plane
    before = task.world.entropy
    stay = [task.continue_action if i in on_the_way else task.stop_action for i in range(2)]
    observations, rewards, terminated, truncated, info = task.step_team(stay, rng)
    if on_the_way:
        (i,) = on_the_way
        assert rewards[1 - i] == 0.0 and task.stopped[1 - i]  # a stopped robot earns nothing
        assert rewards[i] == pytest.approx((before - task.world.entropy) / task.sensor.max_gain
                                           - 0.1 * info["step_length"] / task.sensor.radius)


def test_the_episode_ends_when_all_robots_stopped_with_the_terminal_reward_for_all():
    task = team_task(robots=2)
    rng = np.random.default_rng(1)
    task.reset_team(rng)
    _, rewards, terminated, _, _ = task.step_team([task.stop_action, task.stop_action], rng)
    assert terminated and task.stop_reason == "terminal" and rewards == [-0.2, -0.2]


def test_team_episodes_are_reproducible_and_seeds_matter():
    first, again = random_team_episode(team_task(3), 5), random_team_episode(team_task(3), 5)
    assert first == again
    assert random_team_episode(team_task(3), 6) != first


def test_team_starts_are_distinct_near_robot_0_and_robot_0_starts_as_alone():
    grid = two_rooms(14, 30, name="team")
    starts = team_starts(grid, 4, np.random.default_rng(3), spread=5.0)
    assert len(set(starts)) == 4 and starts[0] == grid.random_start(np.random.default_rng(3))
    assert all(np.hypot(r - starts[0][0], c - starts[0][1]) <= 5.0 for r, c in starts[1:])


@pytest.mark.parametrize("options, error, message", [
    ({"robots": 0}, ValueError, "robots: expected 1 to 8"),
    ({"robots": 9}, ValueError, "robots: expected 1 to 8"),
    ({"robots": 2, "starts": [(3, 3), (3, 3)]}, ValueError, "share a start cell"),
    ({"robots": 2, "starts": [(3, 3)]}, ValueError, "1 start cells for 2 robot"),
])
def test_bad_team_settings_name_the_setting(options, error, message):
    with pytest.raises(error, match=message):
        TaskConfig(**options)


def test_bad_team_input_is_a_clear_error():
    grid = two_rooms(14, 30, name="team")
    with pytest.raises(MapError, match="inside a wall"):
        ExplorationTask(grid, TaskConfig(robots=2, starts=[(3, 3), (0, 0)])).reset_team(np.random.default_rng(0))
    with pytest.raises(MapError, match="outside"):
        ExplorationTask(grid, TaskConfig(robots=2, starts=[(3, 3), (99, 0)])).reset_team(np.random.default_rng(0))
    tiny = np.ones((5, 5), dtype=bool)
    tiny[2, 1:3] = False
    from envs import GridMap

    with pytest.raises(MapError, match="3 robots need distinct start cells, the free component has 2"):
        team_starts(GridMap.from_array(tiny, name="tiny"), 3, np.random.default_rng(0))
    world = ExplorationWorld(grid, starts=[(3, 3), (10, 3)])
    for bad in (2, -1):
        with pytest.raises(ValueError, match=f"robot index {bad} is out of range: this world has 2 robot"):
            world.move_to((3, 5), robot=bad)
    task = team_task(robots=2)
    task.reset_team(np.random.default_rng(0))
    with pytest.raises(ValueError, match="step_team: 1 actions for 2 robot"):
        task.step_team([0], np.random.default_rng(0))
    with pytest.raises(ValueError, match="use step_team"):
        task.step(0, np.random.default_rng(0))


def test_a_robot_stopped_between_cells_loses_no_time():
    """Same speed for all: the robot that is mid-step when the first arrives finishes that step
    in the time it has left, so its arrival time is its path length."""
    grid = two_rooms(14, 30, name="team")
    world = ExplorationWorld(grid, starts=[(3, 3), (10, 3)], sensor=BeamSensor(6, 180))
    straight = world.path_to((3, 6), 0)  # 3 steps: arrives at t = 3
    diagonal = world.path_to((7, 6), 1)  # 3 diagonal steps: t = 3 sqrt(2)
    assert len(diagonal) == 4 and np.abs(np.diff(diagonal, axis=0)).sum() == 6
    world.advance({0: straight, 1: diagonal})
    assert world.robots[1].position == (8, 5) and world.robots[1].underway == pytest.approx(3 - 2 * np.sqrt(2))
    world.advance({1: world.path_to((7, 6), 1)})
    assert world.elapsed == pytest.approx(3 * np.sqrt(2)) and world.robots[1].underway == 0.0
    assert max(r.path_length for r in world.robots) <= world.elapsed + 1e-9


def test_masked_teammate_targets_are_invalid_actions_and_a_single_start_is_refused_for_teams():
    task = team_task(robots=2, starts=[(3, 3), (10, 26)], mask_teammate_targets=True, teammate_radius=30.0)
    rng = np.random.default_rng(0)
    observations = task.reset_team(rng)
    far = [int(np.argmax(o["candidate_distance"] * o["candidate_mask"])) for o in observations]
    observations, *_ = task.step_team(far, rng)
    mover = next(i for i, t in enumerate(task.targets) if t is not None)  # on its way, its target claimed
    other = 1 - mover
    flagged = np.flatnonzero(observations[other]["candidate_near_teammate"])
    assert len(flagged) and not observations[other]["action_mask"][flagged].any()
    before = task.world.robots[other].position
    actions = [task.continue_action] * 2
    actions[other] = int(flagged[0])
    _, rewards, *_ = task.step_team(actions, rng)
    assert rewards[other] == -task.config.invalid_action_penalty and task.world.robots[other].position == before
    with pytest.raises(ValueError, match="start: one start cell for 2 robots"):
        TaskConfig(robots=2, start=(3, 3))


def test_each_candidate_has_its_nearest_exploring_teammates_path_length():
    """``candidate_teammate_distance`` against Dijkstra on a hand-built graph from every robot:
    the shortest over the teammates that have not stopped, inf once none is left, zero in empty
    slots. Robot 2 (on the far side) stops at the third decision, robot 1 at the fifth."""
    task = team_task(robots=3, starts=[(3, 3), (10, 3), (3, 26)])
    rng, policy = np.random.default_rng(0), np.random.default_rng(1)
    observations = task.reset_team(rng)
    checked, alone = 0, 0
    for step in range(8):
        free = task.world.belief.array == FREE
        fields = [reference_distances(free, bot.position) for bot in task.world.robots]
        for i, obs in enumerate(observations):
            got, filled = obs["candidate_teammate_distance"], obs["candidate_mask"].astype(bool)
            assert got.dtype == np.float32 and (got[~filled] == 0).all()
            mates = [j for j in range(3) if j != i and not task.stopped[j]]
            for slot in np.flatnonzero(filled):
                r, c = obs["candidate_points"][slot]
                want = min((fields[j][r, c] for j in mates), default=np.inf)
                assert got[slot] == pytest.approx(want, rel=1e-6), (step, i, slot)
                checked += 1
                alone += not mates
        actions = []
        for i, obs in enumerate(observations):
            moves = np.flatnonzero(obs["action_mask"][: task.stop_action])
            stop = (i == 2 and step >= 2) or (i == 1 and step >= 4) or not len(moves)
            actions.append(task.stop_action if stop else int(policy.choice(moves)))
        observations, _, terminated, truncated, _ = task.step_team(actions, rng)
        if terminated or truncated:
            break
    assert task.stopped[1] and task.stopped[2] and checked > 20 and alone > 0


def test_a_target_the_team_has_already_seen_is_dropped():
    """Two robots sent to the same frontier: the first to arrive reveals it, so the other's
    target is useless and it must choose again ("continue" is no longer valid)."""
    task = team_task(robots=2, starts=[(3, 3), (10, 3)])
    rng = np.random.default_rng(0)
    observations = task.reset_team(rng)
    same = [0, 0]
    assert (observations[0]["candidate_points"][0] == observations[1]["candidate_points"][0]).all()
    observations, *_ = task.step_team(same, rng)
    assert task.targets == [None, None]
    assert not any(o["action_mask"][task.continue_action] for o in observations)


def moving_episode(task: ExplorationTask, seed: int, stop_at: float | None = None):
    """A seeded episode of random moves (never stop, unless the explored rate is past ``stop_at``:
    then every robot stops): per decision the robots' actions, rewards, masks and the stop reason."""
    rng, policy = np.random.default_rng(seed), np.random.default_rng(seed + 7)
    observations = task.reset_team(rng)
    history = []
    while True:
        masks = [obs["action_mask"].copy() for obs in observations]
        if stop_at is not None and task.world.explored_rate > stop_at:
            actions = [task.stop_action] * task.n_robots
        else:
            actions = []
            for mask in masks:
                moves = np.flatnonzero(mask)
                moves = moves[moves != task.stop_action]
                actions.append(int(policy.choice(moves)) if len(moves) else task.stop_action)
        explored = task.world.explored_rate
        observations, rewards, terminated, truncated, info = task.step_team(actions, rng)
        history.append({"actions": actions, "rewards": rewards, "masks": masks, "explored_before": explored,
                        "explored": info["explored_rate"], "reason": info["stop_reason"]})
        if terminated or truncated:
            return history


@pytest.mark.parametrize("robots, reward", [(1, "path"), (2, "team"), (3, "team")])
def test_end_at_rho_ends_the_episode_when_rho_is_passed_as_a_stop_right_after_it_would(robots, reward):
    """The same seeded moves with and without ``end_at_rho``: the same decisions and rewards up
    to the one that passes rho, which ends the episode with the success reward added; there the
    episode without it stops every robot at the next decision and gets the success reward alone.
    No robot may stop while it has another action."""
    options = dict(reward=reward, stop_failure_reward=-2.0, sensor_radius=6, sensor_beams=180, max_steps=200)
    make = lambda **extra: ExplorationTask(two_rooms(20, 40, name="rho"),  # noqa: E731
                                           TaskConfig(robots=robots, candidate_source="frontier", **options, **extra))
    for seed in (0, 1, 2):
        ended = moving_episode(make(end_at_rho=True), seed)
        plain = moving_episode(make(), seed, stop_at=0.95)
        last = ended[-1]
        assert last["reason"] == "rho" and last["explored"] > 0.95 >= last["explored_before"]
        assert all(step["explored"] <= 0.95 for step in ended[:-1])
        assert len(plain) == len(ended) + 1 and plain[-1]["reason"] == "terminal"
        for a, b in zip(ended[:-1], plain):
            assert a["actions"] == b["actions"] and a["rewards"] == b["rewards"]
        assert last["actions"] == plain[len(ended) - 1]["actions"]
        success = plain[-1]["rewards"]
        assert success == [pytest.approx(1.0)] * robots  # the stop right after rho: the success reward alone
        assert last["rewards"] == pytest.approx([r + 1.0 for r in plain[len(ended) - 1]["rewards"]])
        stop = make().stop_action
        for step in ended:
            for mask in step["masks"]:
                assert mask[stop] == (not np.delete(mask, stop).any())  # stop only with nothing else to do
