"""The PettingZoo env over the team task (envs/multi_robot.py): the PettingZoo API, seed and
render tests (through envs.testing), team episode semantics, multi-step determinism, bad actions,
torchrl's PettingZooWrapper, render (rgb_array and the live "human" window), state, and with one
robot the single-robot Gymnasium adapter's episode."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from envs.gym_env import ExplorationGymEnv
from envs.multi_robot import ROBOT_COLOURS, INFO_KEYS, MultiRobotExplorationEnv, env as aec_env, path_tint
from envs.task import STOP_REASONS, ExplorationTask, TaskConfig
from envs.testing import check_parallel_env
from kit import two_rooms


def config(robots: int, max_steps: int = 12, **options) -> TaskConfig:
    return TaskConfig(robots=robots, candidate_source="frontier", sensor_radius=6, sensor_beams=180,
                      max_steps=max_steps, **options)


def make(robots: int = 2, max_steps: int = 12, render_mode=None, **options) -> MultiRobotExplorationEnv:
    return MultiRobotExplorationEnv(two_rooms(14, 30), config(robots, max_steps, **options), render_mode=render_mode)


def random_actions(env: MultiRobotExplorationEnv, observations: dict, policy: np.random.Generator,
                   stop_probability: float = 0.05) -> dict[str, int]:
    """A valid action per robot: rarely stop, else a random valid candidate or "continue"."""
    actions = {}
    for agent in env.agents:
        valid = np.flatnonzero(observations[agent]["action_mask"])
        moves = valid[valid != env.task.stop_action]
        stop = len(moves) == 0 or policy.random() < stop_probability
        actions[agent] = env.task.stop_action if stop else int(policy.choice(moves))
    return actions


def episode(env: MultiRobotExplorationEnv, seed: int | None, policy_seed: int = 0, stop_probability: float = 0.05,
            actions_taken: list | None = None) -> list[tuple]:
    """Reset with ``seed`` and run to the end with seeded random valid actions; every step as
    (observations, rewards, terminations, truncations, infos), the reset as (observations, infos).
    The actions go to ``actions_taken`` if given."""
    policy = np.random.default_rng(policy_seed)
    observations, infos = env.reset(seed=seed)
    steps = [(observations, infos)]
    while env.agents:
        actions = random_actions(env, observations, policy, stop_probability)
        if actions_taken is not None:
            actions_taken.append(actions)
        out = env.step(actions)
        steps.append(out)
        observations = out[0]
    return steps


def assert_same(a, b, where=""):
    """Deep equality of nested dicts / lists of arrays and numbers, exact."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, where


# ------------------------------------------------------------------------------ PettingZoo API
@pytest.mark.parametrize("robots", [1, 2, 4])
def test_parallel_api_test(robots):
    """envs.testing.check_parallel_env: pettingzoo.test's parallel_api_test (its warnings are
    failures), parallel_seed_test and render_test, then same seed same rollout and bad actions."""
    report = check_parallel_env(lambda **kw: make(robots, max_steps=10, **kw), num_cycles=30)
    assert report.checkers == ["pettingzoo.test.parallel_api_test", "pettingzoo.test.parallel_seed_test",
                               "pettingzoo.test.render_test"]
    assert report.steps == 4 * 30 and report.episodes >= 1 and report.bad_actions_refused == 7 * 30
    assert make(robots).possible_agents == [f"robot_{i}" for i in range(robots)]


def test_pettingzoo_render_test_passes():
    """``pettingzoo.test.render_test`` over the AEC env, both render modes (headless: Agg)."""
    from pettingzoo.test import render_test

    made = []

    def env_fn(render_mode=None):
        made.append(aec_env(maps=two_rooms(14, 30), config=config(3, max_steps=8), render_mode=render_mode))
        return made[-1]

    render_test(env_fn)
    assert [e.unwrapped.render_mode for e in made] == ["human", "human", "rgb_array"]  # every declared mode ran


def test_human_render_is_a_live_window_of_the_rgb_picture():
    """render_mode="human": a matplotlib figure redrawn at reset and every step with the rgb_array
    picture and a caption; render() returns None; close() closes the figure."""
    import matplotlib.pyplot as plt

    env, twin = make(2, render_mode="human"), make(2, render_mode="rgb_array")
    assert env.window is None  # nothing opened before the first frame
    observations, _ = env.reset(seed=4)
    twin.reset(seed=4)
    figure = env.window.figure
    assert figure is not None and plt.fignum_exists(figure.number)
    shown = figure.axes[0].images[0].get_array()
    np.testing.assert_array_equal(np.asarray(shown), twin.render())
    assert env.render() is None
    policy = np.random.default_rng(0)
    actions = random_actions(env, observations, policy, stop_probability=0.0)
    env.step(actions)
    twin.step(actions)
    assert env.window.figure is figure  # the same window, redrawn
    np.testing.assert_array_equal(np.asarray(figure.axes[0].images[0].get_array()), twin.render())
    caption = figure.texts[0].get_text()
    assert caption.startswith("decision 1/12") and f"path {env.task.world.path_length:.1f} cells" in caption
    env.close()
    assert env.window is None and not plt.fignum_exists(figure.number)
    env.close()  # twice is fine


def test_float_and_other_bad_actions_are_refused_naming_the_agent():
    env = make(2)
    env.reset(seed=0)
    for bad in (1.0, np.float32(2), torch.tensor(1.5), True, "0", -1, env.task.n_actions):
        with pytest.raises(ValueError, match=r"^action .* of robot_1 (is not an action index|is outside)") as caught:
            env.step({"robot_0": 0, "robot_1": bad})
        assert "\n" not in str(caught.value) and "[0, 26] (0-24 a candidate slot, 25 stop, 26 continue)" in str(caught.value)
        assert env.task.steps == 0  # nothing happened, not even robot_0's move
    # integers of other dtypes are the action they hold
    outs = []
    for actions in ({"robot_0": 0, "robot_1": 1}, {"robot_0": np.int64(0), "robot_1": np.int8(1)},
                    {"robot_0": torch.tensor(0), "robot_1": np.array(1)}):
        fresh = make(2)
        fresh.reset(seed=0)
        outs.append(fresh.step(actions))
    assert_same(outs[0], outs[1])
    assert_same(outs[0], outs[2])
    # a stopped robot's action is ignored, but it must still be an action
    env.reset(seed=0)
    env.step({"robot_0": env.task.stop_action, "robot_1": 0})
    with pytest.raises(ValueError, match="robot_0"):
        env.step({"robot_0": 0.0, "robot_1": 0})
    env.step({"robot_1": 0})  # omitted: fine


def test_aec_api_test():
    from pettingzoo.test import api_test

    api_test(aec_env(maps=two_rooms(14, 30), config=config(2, max_steps=8)), num_cycles=60)


def test_spaces_are_cached_and_every_observation_lies_in_them():
    env = make(3)
    task_keys = set(ExplorationTask(two_rooms(14, 30), config(3)).reset_team(np.random.default_rng(0))[0])
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert set(env.observation_space(agent).spaces) == task_keys
        assert env.action_space(agent).n == env.task.n_actions == 25 + 2
    assert env.observation_space("robot_0") is not env.observation_space("robot_1")  # seeded apart
    for step in episode(env, seed=1):
        for agent, obs in step[0].items():
            assert obs["action_mask"].dtype == np.int8
            assert env.observation_space(agent).contains(obs), agent
    assert make(1).observation_space("robot_0")["image"].shape == (3, 16, 63)  # one robot: the 3 planes


def test_team_episode_semantics():
    """Every robot stays until the episode ends; a stopped robot gets 0, may only stop, and its
    action may be left out; all leave at once; terminations and truncations cover everybody."""
    env = make(3, max_steps=20)
    observations, _ = env.reset(seed=9)  # three frontiers in view: robot_1 and robot_2 take different ones
    stop, go = env.task.stop_action, env.task.continue_action
    moves = {a: int(np.flatnonzero(observations[a]["action_mask"][:stop])[0]) for a in env.agents}
    far = observations["robot_2"]["candidate_distance"] * observations["robot_2"]["action_mask"][:stop]
    moves["robot_2"] = int(np.argmax(far))  # farther than robot_1's target, and a different one
    observations, rewards, terminations, truncations, infos = env.step({**moves, "robot_0": stop})
    assert env.agents == env.possible_agents and not any(terminations.values()) and not any(truncations.values())
    assert rewards["robot_0"] == 0.0 and infos["robot_0"]["stopped"] and not infos["robot_1"]["stopped"]
    assert observations["robot_0"]["action_mask"].tolist() == [0] * stop + [1, 0]  # stop only
    assert rewards["robot_1"] != 0.0
    with pytest.raises(ValueError, match="no action for robot_1"):
        env.step({"robot_2": stop})
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"robot_1": stop, "robot_2": stop, "robot_9": 0})
    # robot_2 is on its way (robot_1 arrived first); robot_0 (stopped) left out, robot_1 stops
    assert env.task.targets[2] is not None and observations["robot_2"]["action_mask"][go] == 1
    target = env.task.targets[2]
    observations, rewards, terminations, truncations, infos = env.step({"robot_1": stop, "robot_2": go})
    assert env.agents == env.possible_agents and not any(terminations.values())
    assert rewards["robot_0"] == rewards["robot_1"] == 0.0 and infos["robot_1"]["stopped"]
    assert infos["robot_2"]["robot_step_length"] > 0 and env.task.world.robots[2].targets[-1] == target
    observations, rewards, terminations, truncations, infos = env.step({a: stop for a in env.agents})
    assert env.agents == [] and set(terminations) == set(truncations) == set(env.possible_agents)
    assert all(terminations.values()) and not any(truncations.values())
    assert len(set(rewards.values())) == 1  # the team's terminal reward, robots that stopped earlier too
    assert rewards["robot_0"] in (1.0, -0.2)
    assert {info["stop_reason"] for info in infos.values()} == {float(STOP_REASONS.index("terminal"))}
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({a: stop for a in env.possible_agents})


def test_truncation_ends_the_episode_for_every_robot():
    env = make(2, max_steps=3)
    steps = episode(env, seed=0, policy_seed=1, stop_probability=0.0)  # never stops: the limit ends it
    _, _, terminations, truncations, infos = steps[-1]
    assert len(steps) == 4 and env.agents == []
    assert all(truncations.values()) and not any(terminations.values())
    assert {info["stop_reason"] for info in infos.values()} == {float(STOP_REASONS.index("max_steps"))}


def test_infos_are_numeric_with_the_same_keys_at_every_step_the_reset_included():
    env = make(3)
    for step in episode(env, seed=2):
        infos = step[-1]
        assert set(infos) == set(env.possible_agents)
        for agent, info in infos.items():
            assert tuple(info) == INFO_KEYS
            assert all(isinstance(v, (float, bool)) for v in info.values())
        paths = [info["robot_path_length"] for info in infos.values()]
        assert sum(paths) == pytest.approx(infos["robot_0"]["path_length"])
        # unit speed, all moving at once: the longest path <= the team's time <= the total path
        assert max(paths) - 1e-9 <= infos["robot_0"]["elapsed"] <= sum(paths) + 1e-9
    reset_infos = episode(env, seed=2)[0][1]
    assert all(info["path_length"] == info["step_length"] == info["elapsed"] == info["stop_reason"] == 0.0
               and not info["stopped"] for info in reset_infos.values())


def test_exported_lazily_from_envs():
    import subprocess
    import sys

    script = ("import sys, envs; assert 'pettingzoo' not in sys.modules; "
              "from envs import MultiRobotExplorationEnv; assert 'MultiRobotExplorationEnv' in envs.__all__; "
              "print(MultiRobotExplorationEnv.metadata['name'])")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "lags_multi_robot_exploration_v0"


# ------------------------------------------------------------------------------ determinism
def test_same_seed_same_episode_different_seed_different_start():
    env = make(3, max_steps=15)
    first = episode(env, seed=7, policy_seed=3)
    assert len(first) >= 4 and any(r != 0 for step in first[1:] for r in step[1].values())
    episode(env, seed=8)  # another episode in between leaves nothing behind
    assert_same(first, episode(env, seed=7, policy_seed=3))
    assert_same(first, episode(make(3, max_steps=15), seed=7, policy_seed=3))  # and a fresh env
    starts = []
    for seed in range(4):
        observations, _ = env.reset(seed=seed)
        starts.append(tuple(tuple(observations[a]["position"].tolist()) for a in env.agents))
    assert len(set(starts)) == 4


def test_reset_without_a_seed_goes_on_with_the_same_generator():
    env = make(2)
    env.reset(seed=5)
    second = env.reset()[0]
    task = ExplorationTask(two_rooms(14, 30), config(2))
    rng = np.random.default_rng(5)
    task.reset_team(rng)
    expected = task.reset_team(rng)
    for i, agent in enumerate(env.possible_agents):
        np.testing.assert_array_equal(second[agent]["image"], expected[i]["image"])
        np.testing.assert_array_equal(second[agent]["position"], expected[i]["position"])


def test_the_env_is_the_task_driven_with_default_rng():
    env = make(3, max_steps=15)
    taken: list[dict] = []
    steps = episode(env, seed=11, policy_seed=2, actions_taken=taken)
    task = ExplorationTask(two_rooms(14, 30), config(3, max_steps=15))
    rng = np.random.default_rng(11)
    observations = task.reset_team(rng)
    agents = env.possible_agents
    for t, step in enumerate(steps):
        if t:
            # a stopped robot's action is left out of the dict and ignored by the task
            actions = [taken[t - 1].get(a, task.stop_action) for a in agents]
            observations, rewards, terminated, truncated, _ = task.step_team(actions, rng)
            assert [step[1][a] for a in agents] == rewards
            assert all(step[2][a] == terminated and step[3][a] == truncated for a in agents)
        for i, agent in enumerate(agents):
            assert step[0][agent].keys() == observations[i].keys()
            for key, value in observations[i].items():
                np.testing.assert_array_equal(step[0][agent][key], value, err_msg=f"{t} {agent} {key}")


# ------------------------------------------------------------------------------ torchrl
def wrap(env: MultiRobotExplorationEnv):
    from torchrl.envs import PettingZooWrapper

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        return PettingZooWrapper(env=env, group_map=None, return_state=True, categorical_actions=True)


@pytest.mark.parametrize("robots", [2, 4])
def test_torchrl_pettingzoo_wrapper(robots):
    from torchrl.envs.utils import check_env_specs

    env = make(robots, max_steps=6)
    wrapped = wrap(env)
    assert wrapped.group_map == {"robot": env.possible_agents}
    check_env_specs(wrapped, seed=0)
    spec = wrapped.observation_spec
    assert spec["robot", "action_mask"].shape == (robots, env.task.n_actions)
    assert spec["robot", "observation", "image"].shape == (robots, 5, 16, 63)
    assert spec["state"].shape == env.state_space.shape
    assert set(spec["robot", "info"].keys()) == set(INFO_KEYS)

    rollout = wrapped.rollout(14, break_when_any_done=False)  # random actions from the masked spec
    assert rollout.batch_size == (14,) and rollout["robot"].batch_size == (14, robots)  # every robot, every step
    actions, masks = rollout["robot", "action"], rollout["robot", "action_mask"]
    assert masks.gather(-1, actions.unsqueeze(-1)).all()  # only valid actions drawn
    done = rollout["next", "done"].reshape(-1)
    group_done = rollout["next", "robot", "done"].squeeze(-1)
    assert done.any() and (group_done == done[:, None]).all()  # the team is done together
    t = int(done.nonzero()[0])
    assert t + 1 < len(done)  # max_steps=6: the first episode ends within the rollout
    # the step after a done one starts a fresh episode, with every robot back
    assert (rollout[t + 1]["robot", "info", "path_length"] == 0).all()
    assert not rollout[t + 1]["done"].item() and not rollout[t + 1]["robot", "info", "stopped"].any()
    # a not-done step's mask under ("robot", "action_mask") is the env's own
    td = wrapped.reset(seed=3)
    observations, _ = make(robots, max_steps=6).reset(seed=3)
    for i, agent in enumerate(env.possible_agents):
        assert td["robot", "action_mask"][i].tolist() == observations[agent]["action_mask"].astype(bool).tolist()
        np.testing.assert_array_equal(td["robot", "observation", "image"][i].numpy(), observations[agent]["image"])
    assert torch.equal(td["state"], torch.from_numpy(env.state()))


# ------------------------------------------------------------------------------ render, state
def test_render_draws_the_belief_and_every_robot_in_its_colour():
    env = make(4, render_mode="rgb_array")
    observations, _ = env.reset(seed=1)
    h, w = env.task.world.map.shape
    s = env.render_scale
    assert s >= 3 and s == -(-512 // max(env.task.image_size))  # the default: >= 512 pixels on the longer side
    frame = env.render()
    assert frame.shape == (h * s, w * s, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3).tolist()}
    assert all(tuple(ROBOT_COLOURS[i].tolist()) in colours for i in range(4))
    assert {(255, 255, 255), (128, 128, 128), (0, 0, 0)} <= colours  # free, unknown, occupied (and outlines)
    # one block per cell, no smoothing: every s x s block is one colour except outlined cells
    blocks = frame.reshape(h, s, w, s, 3)
    uniform = (blocks == blocks[:, :1, :, :1]).all(axis=(1, 3, 4))
    assert uniform.sum() >= h * w - 2 * 4  # robots' cells and targets carry outlines
    policy = np.random.default_rng(0)
    for _ in range(3):
        if env.agents:
            observations = env.step(random_actions(env, observations, policy, stop_probability=0.0))[0]
    colours = {tuple(c) for c in env.render().reshape(-1, 3).tolist()}
    moved = [i for i, r in enumerate(env.task.world.robots) if r.path_length > 0]
    assert moved and all(tuple(path_tint(ROBOT_COLOURS[i]).tolist()) in colours for i in moved)
    plain = make(2)
    plain.reset(seed=0)
    assert plain.render() is None  # no render_mode: nothing drawn
    with pytest.raises(ValueError, match="render_mode"):
        make(2, render_mode="ansi")


def test_state_is_the_belief_the_robots_and_their_targets():
    env = make(3)
    observations, _ = env.reset(seed=5)  # a seed where someone is still on its way after the first step
    state = env.state()
    assert env.state_space.contains(state) and state.dtype == np.float32
    np.testing.assert_array_equal(state[0], observations["robot_0"]["image"][0])
    cells = {tuple(r.position) for r in env.task.world.robots}
    assert set(map(tuple, np.argwhere(state[1] == 1).tolist())) == cells
    assert not state[2].any()  # no targets before the first decision
    observations = env.step(random_actions(env, observations, np.random.default_rng(0), 0.0))[0]
    state = env.state()
    targets = {t for t in env.task.targets if t is not None}
    assert targets and set(map(tuple, np.argwhere(state[2] == 1).tolist())) == targets
    assert env.state_space.contains(state)
    with pytest.raises(RuntimeError, match="reset"):
        make(2).state()


# ------------------------------------------------------------------------------ one robot
def test_one_robot_is_the_single_robot_gymnasium_episode():
    """N = 1: the same rewards, flags and observations as ExplorationGymEnv for a seed and the
    same actions (the action mask is int8 here, bool there; the values agree)."""
    env = make(1, max_steps=15)
    gym_env = ExplorationGymEnv(two_rooms(14, 30), config(1, max_steps=15))
    for seed in (0, 3):
        taken: list[dict] = []
        steps = episode(env, seed=seed, policy_seed=seed, actions_taken=taken)
        assert len(steps) >= 3
        replay = [gym_env.reset(seed=seed)]
        replay += [gym_env.step(actions["robot_0"]) for actions in taken]
        assert len(replay) == len(steps) and (replay[-1][2] or replay[-1][3])  # it ended there too
        for t, (step, gym_step) in enumerate(zip(steps, replay)):
            mine, theirs = step[0]["robot_0"], gym_step[0]
            assert set(mine) == set(theirs)  # with one robot no team keys are added
            for key in theirs:
                np.testing.assert_array_equal(mine[key], theirs[key], err_msg=f"seed {seed} step {t}: {key}")
            for key in ("path_length", "entropy", "explored_rate"):
                assert step[-1]["robot_0"][key] == gym_step[-1][key], key
            if t:
                assert step[1]["robot_0"] == gym_step[1]
                assert (step[2]["robot_0"], step[3]["robot_0"]) == gym_step[2:4]


@pytest.mark.parametrize("share", [0.5, 0.0, 1.0])
def test_the_team_reward_is_one_for_all_and_with_one_robot_the_path_reward(share):
    """reward="team": every robot gets progress - path_weight ((1 - s) dt + s mean path) / R
    (s = team_path_share), read back from the infos' elapsed time and total path; one robot gets
    exactly reward="path"'s rewards whatever s."""
    for robots in (2, 3):
        env = make(robots, max_steps=20, reward="team", path_weight=0.1, invalid_action_penalty=0.0,
                   team_path_share=share)
        steps = episode(env, seed=1, policy_seed=2)
        rho, radius = env.task.config.rho, env.task.sensor.radius
        for before, after in zip(steps, steps[1:]):
            rewards, info0, info1 = after[1], before[-1]["robot_0"], after[-1]["robot_0"]
            assert len(set(rewards.values())) == 1, rewards  # shared
            progress = (min(info1["explored_rate"], rho) - min(info0["explored_rate"], rho)) / rho
            time, mean_path = info1["elapsed"] - info0["elapsed"], (info1["path_length"] - info0["path_length"]) / robots
            cost = (1 - share) * time + share * mean_path
            terminal = 0.0
            if all(after[2].values()) and env.task.stop_reason == "terminal":
                terminal = env.task.config.stop_success_reward if info1["explored_rate"] > rho else \
                    env.task.config.stop_failure_reward
            assert rewards["robot_0"] == pytest.approx(progress - 0.1 * cost / radius + terminal, abs=1e-9)
    for seed in (0, 4):
        team = episode(make(1, max_steps=15, reward="team", team_path_share=share), seed=seed, policy_seed=seed)
        path = episode(make(1, max_steps=15, reward="path"), seed=seed, policy_seed=seed)
        assert len(team) == len(path) >= 3
        for a, b in zip(team[1:], path[1:]):
            assert a[1]["robot_0"] == pytest.approx(b[1]["robot_0"], abs=1e-12)
