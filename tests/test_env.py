"""Tests for the RL environments: envs.task.ExplorationTask through its two adapters,
envs.torchrl_env.ExplorationEnv (TorchRL) and envs.gym_env.ExplorationGymEnv (gymnasium).

Specs, batched/transformed use, seeding, the reward and termination rules checked by hand
against the world, the observation contents and the error paths. Tiny hand-made maps with a
small sensor (radius 4, 90 beams) make exploration take several decisions and keep this fast.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch
from kit import TRAIN_MAP, room
from kit import TEST_MAPS_DIR as TEST_MAPS  # 60x80, 77x93, 95x95
from kit import corridor as _corridor
from kit import two_rooms as _two_rooms
from tensordict import TensorDict
from torchrl.envs import Compose, ParallelEnv, RewardSum, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.gym_env import ENV_ID, ExplorationGymEnv
from envs.maps import MapError
from envs.sensor import FREE, OCCUPIED, UNKNOWN
from envs.task import STOP_REASONS, TaskConfig
from envs.testing import check_gym_env, check_torchrl_env
from envs.torchrl_env import ExplorationEnv

K = 6  # max_candidates in most tests: small, but more than the tiny maps ever offer at once


def small_config(**kw) -> TaskConfig:
    opts = dict(max_candidates=K, max_steps=30, sensor_radius=4, sensor_beams=90)
    opts.update(kw)
    return TaskConfig(**opts)


# 12x30: a 10x28 free room inside a one-cell wall; radius 4 needs many scans.
corridor = functools.partial(_corridor, length=28, width=10)
# 12x30: two 10x13 rooms joined by a 2x2 door (rows 5..6) in a two-cell-thick wall (columns 14..15).
two_rooms = functools.partial(_two_rooms, 10, 13, wall=2, door=2)
# 5x5 with a 3x3 room: one scan of radius 4 from the centre sees every cell.
closet = functools.partial(room, 3, 3, name="closet")


def first_valid(td: TensorDict) -> TensorDict:
    """Deterministic policy: the first valid candidate (or stop, the last, always-valid entry)."""
    td.set("action", td.get("action_mask").to(torch.int64).argmax(-1))
    return td


def make_small_env(seed: int | None = None) -> ExplorationEnv:
    """Module-level factory (picklable) for the batched-env tests."""
    return ExplorationEnv(str(TRAIN_MAP), small_config(max_steps=10), seed=seed)


def step_action(env: ExplorationEnv, td: TensorDict, action: int) -> TensorDict:
    """One step with the given action; returns the "next" TensorDict."""
    td = td.clone()
    td.set("action", torch.tensor(action, dtype=torch.int64))
    return env.step(td).get("next")


def n_valid(td: TensorDict) -> int:
    return int(td.get("candidate_mask").sum())


# ------------------------------------------------------------------ 1. specs
def test_check_env_specs_one_map():
    """envs.testing.check_torchrl_env: check_env_specs, same seed same rollout, bad actions refused."""
    report = check_torchrl_env(lambda: ExplorationEnv(str(TRAIN_MAP), small_config(max_steps=10)), steps=12)
    assert report.steps == 4 * 12 and report.bad_actions_refused == 6 * 12
    env = ExplorationEnv(str(TRAIN_MAP), small_config(max_steps=10), seed=0)
    assert env.action_spec.n == K + 1
    assert env.observation_spec["image"].shape == (3, 60, 80)


def test_check_env_specs_folder_of_maps_pads_image():
    config = TaskConfig(max_candidates=K, max_steps=10, sensor_radius=6, sensor_beams=180)
    env = ExplorationEnv(str(TEST_MAPS), config, seed=0)
    assert sorted(m.shape for m in env.task.maps) == [(60, 80), (77, 93), (95, 95)]
    assert env.task.image_size == (95, 95)
    assert env.observation_spec["image"].shape == (3, 95, 95)
    check_env_specs(env, seed=0)

    seen = set()
    for seed in range(30):
        env.set_seed(seed)
        td = env.reset()
        world = env.task.world
        h, w = world.map.shape
        seen.add((h, w))
        image = td["image"].numpy()
        assert image.shape == (3, 95, 95)
        # padding reads as occupied in channel 0 and is empty in the other channels
        assert (image[0, h:, :] == 1.0).all() and (image[0, :, w:] == 1.0).all()
        assert not image[1:, h:, :].any() and not image[1:, :, w:].any()
        # inside the map, channel 0 is the belief's occupancy probability
        belief = world.belief.array
        expected = np.select([belief == FREE, belief == OCCUPIED, belief == UNKNOWN], [0.0, 1.0, 0.5], -1.0)
        np.testing.assert_array_equal(image[0, :h, :w], expected)
    assert seen == {(60, 80), (77, 93), (95, 95)}  # every map was drawn, so every padding checked


def test_a_map_larger_than_image_size_is_downsampled_into_it():
    """No MapError any more: the 95x95 map is seen at factor 2 (48x48) in the 80x80 image, the
    60x80 one unchanged (tests/test_any_size.py checks the view itself)."""
    env = ExplorationEnv(str(TEST_MAPS), small_config(image_size=(80, 80), max_steps=5), seed=0)
    assert env.observation_spec["image"].shape == (3, 80, 80)
    check_env_specs(env, seed=0)


# ------------------------------------------------------------------ 2. batched and transformed
def test_serial_env_specs_and_rollout():
    env = SerialEnv(2, make_small_env)
    try:
        check_env_specs(env, seed=0)
        env.set_seed(7)
        rollout = env.rollout(5, policy=first_valid, break_when_any_done=False)
        assert rollout.batch_size == torch.Size([2, 5])
        # worker 0 got seed 7: same trajectory as a lone env seeded with 7
        single = make_small_env()
        single.set_seed(7)
        alone = single.rollout(5, policy=first_valid, break_when_any_done=False)
        assert (rollout[0] == alone).all()
        # the two workers were seeded differently
        assert not torch.equal(rollout[0]["position"], rollout[1]["position"])
    finally:
        env.close()


def test_parallel_env_rollout():
    factory = functools.partial(make_small_env, seed=None)
    env = ParallelEnv(2, factory)
    try:
        env.set_seed(3)
        rollout = env.rollout(3, policy=first_valid, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.batch_size == torch.Size([2, 3])
    serial = SerialEnv(2, factory)
    try:
        serial.set_seed(3)
        expected = serial.rollout(3, policy=first_valid, break_when_any_done=False)
    finally:
        serial.close()
    assert (rollout == expected).all()


def test_transformed_env_step_counter_and_reward_sum():
    env = TransformedEnv(ExplorationEnv(corridor(), small_config(max_steps=8, start=(5, 2)), seed=0),
                         Compose(StepCounter(), RewardSum()))
    check_env_specs(env, seed=0)
    rollout = env.rollout(100, policy=first_valid)
    n = rollout.batch_size[0]
    assert n == 8  # truncated after max_steps (the corridor is not explored in 8 decisions)
    assert rollout["next", "truncated"][-1].item() and not rollout["next", "terminated"][-1].item()
    np.testing.assert_array_equal(rollout["next", "step_count"].squeeze(-1).numpy(), np.arange(1, n + 1))
    rewards = rollout["next", "reward"].squeeze(-1)
    np.testing.assert_allclose(rollout["next", "episode_reward"].squeeze(-1).numpy(),
                               torch.cumsum(rewards, 0).numpy(), rtol=1e-5, atol=1e-6)
    assert rewards.abs().sum() > 0


# ------------------------------------------------------------------ 3. reproducibility
def test_torchrl_seed_reproducible_and_seeds_differ():
    env = ExplorationEnv(str(TRAIN_MAP), small_config(max_steps=12))
    rollouts = []
    for seed in (5, 5, 6):
        env.set_seed(seed)
        rollouts.append(env.rollout(12, policy=first_valid, break_when_any_done=False))
    a, b, c = rollouts
    assert a.batch_size == b.batch_size == torch.Size([12])
    assert (a == b).all()
    assert not torch.equal(a[0]["position"], c[0]["position"])
    starts = set()
    for seed in range(5):
        env.set_seed(seed)
        starts.add(tuple(env.reset()["position"].tolist()))
    assert len(starts) == 5


def test_constructor_seed_equals_set_seed():
    env_a = ExplorationEnv(str(TRAIN_MAP), small_config(), seed=11)
    env_b = ExplorationEnv(str(TRAIN_MAP), small_config())
    env_b.set_seed(11)
    assert (env_a.reset() == env_b.reset()).all()


def _gym_rollout(env: gym.Env, seed: int, n: int):
    obs, info = env.reset(seed=seed)
    steps = [(obs, 0.0, False, False)]
    for _ in range(n):
        action = int(np.argmax(obs["action_mask"]))
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs, reward, terminated, truncated))
        if terminated or truncated:
            break
    return steps


def _assert_same_steps(a, b):
    assert len(a) == len(b)
    for (obs_a, r_a, te_a, tr_a), (obs_b, r_b, te_b, tr_b) in zip(a, b):
        assert obs_a.keys() == obs_b.keys()
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key], err_msg=key)
        assert (r_a, te_a, tr_a) == (r_b, te_b, tr_b)


def test_gym_env_checker_and_reproducible():
    """envs.testing.check_gym_env (gymnasium's check_env with its render checks, same seed same
    rollout, bad actions refused), then the rollouts by hand."""
    report = check_gym_env(lambda: gym.make(ENV_ID, maps=str(TRAIN_MAP), config=small_config(max_steps=10),
                                            render_mode="rgb_array"), steps=12)
    assert report.steps == 4 * 12 and report.bad_actions_refused == 7 * 12
    env = gym.make(ENV_ID, maps=str(TRAIN_MAP), config=small_config(max_steps=10))
    assert isinstance(env.unwrapped, ExplorationGymEnv)
    a, b, c = (_gym_rollout(env, s, 10) for s in (4, 4, 9))
    _assert_same_steps(a, b)
    assert not np.array_equal(a[0][0]["position"], c[0][0]["position"])
    obs, _ = env.reset(seed=4)
    assert env.observation_space.contains(obs)
    env.close()


def test_gym_matches_torchrl_with_same_seed():
    # Both adapters drive the same ExplorationTask with a numpy Generator, and
    # np.random.default_rng(s) (torchrl env) and gymnasium's seeding.np_random(s) (gym env) are
    # both PCG64(SeedSequence(s)): the same seed gives the same episode.
    config = small_config(max_steps=10)
    gym_env = ExplorationGymEnv(str(TRAIN_MAP), config)
    torchrl_env = ExplorationEnv(str(TRAIN_MAP), config)
    for seed in (0, 21):
        steps = _gym_rollout(gym_env, seed, 10)
        torchrl_env.set_seed(seed)
        rollout = torchrl_env.rollout(10, policy=first_valid)
        assert len(steps) == rollout.batch_size[0] + 1
        for key in steps[0][0]:
            np.testing.assert_array_equal(rollout[0][key].numpy(), steps[0][0][key], err_msg=key)
        for t, (obs, reward, terminated, truncated) in enumerate(steps[1:]):
            nxt = rollout[t]["next"]
            for key in obs:
                np.testing.assert_array_equal(nxt[key].numpy(), obs[key], err_msg=key)
            assert nxt["reward"].item() == pytest.approx(reward, rel=1e-6, abs=1e-7)
            assert (nxt["terminated"].item(), nxt["truncated"].item()) == (terminated, truncated)


def test_gym_render_rgb_array():
    env = ExplorationGymEnv(corridor(), small_config(start=(5, 2)), render_mode="rgb_array")
    env.reset(seed=0)
    rgb = env.render()
    assert rgb.shape == (12, 30, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[5, 2]) == (230, 30, 30)
    r, c = env.task.candidates.points[0]
    assert tuple(rgb[r, c]) == (40, 90, 255)
    assert ExplorationGymEnv(corridor(), small_config()).render() is None
    env.step(0)  # drives to candidate 0: the cells on the way turn light red
    rgb = env.render()
    driven = env.task.world.robots[0].driven_cells()
    on_the_way = [tuple(cell) for cell in driven[1:-1].tolist() if tuple(cell) not in
                  set(map(tuple, env.task.candidates.points.tolist()))]
    assert on_the_way and all(tuple(rgb[cell]) == (242, 142, 142) for cell in on_the_way)
    assert tuple(rgb[env.task.world.position]) == (230, 30, 30)
    with pytest.raises(ValueError, match="render_mode"):
        ExplorationGymEnv(corridor(), small_config(), render_mode="ansi")


def test_gym_render_human_is_a_live_window_closed_by_close():
    """render_mode="human": drawn at reset and step (gymnasium's convention), render() None, the
    picture of rgb_array enlarged; headless it draws off-screen (Agg) without a warning."""
    import warnings

    import matplotlib.pyplot as plt

    env = gym.make(ENV_ID, maps=corridor(), config=small_config(start=(5, 2)), render_mode="human")
    twin = ExplorationGymEnv(corridor(), small_config(start=(5, 2)), render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0)
        twin.reset(seed=0)
        window = env.unwrapped.window
        np.testing.assert_array_equal(np.asarray(window.figure.axes[0].images[0].get_array()), twin.render())
        width, height = window.figure.get_size_inches() * window.figure.dpi
        assert width >= 512 and height > 12 * width / 30  # enlarged, cells square, a caption below
        env.step(0)
        twin.step(0)
        assert env.render() is None
        np.testing.assert_array_equal(np.asarray(window.figure.axes[0].images[0].get_array()), twin.render())
        assert window.figure.texts[0].get_text().startswith("decision 1/30")
    number = window.figure.number
    env.close()
    assert not plt.fignum_exists(number) and env.unwrapped.window is None

# ------------------------------------------------------------------ 4. reward and termination
@pytest.mark.parametrize("grid_map,start", [(corridor(), (5, 2)), (two_rooms(), (5, 3))])
def test_reward_matches_entropy_drop_and_path(grid_map, start):
    config = small_config(start=start)
    env = ExplorationEnv(grid_map, config, seed=0)
    world_sensor = env.task.sensor
    td = env.reset()
    assert td["path_length"].item() == 0.0
    assert td["entropy"].item() == env.task.world.entropy
    n_moves = 0
    while True:
        valid = np.flatnonzero(td["candidate_mask"].numpy())
        if len(valid) == 0:
            break
        i = int(valid[-1] if n_moves % 2 else valid[0])  # mix near and far candidates
        target = tuple(td["candidate_points"][i].tolist())
        h_before, len_before = env.task.world.entropy, env.task.world.path_length
        assert td["entropy"].item() == h_before and td["path_length"].item() == pytest.approx(len_before)
        expected_move = float(env.task.world.distances()[target])
        nxt = step_action(env, td, i)
        world = env.task.world
        n_moves += 1
        assert tuple(nxt["position"].tolist()) == target == world.position
        assert nxt["entropy"].item() == world.entropy < h_before
        moved = nxt["path_length"].item() - len_before
        assert moved == pytest.approx(world.path_length - len_before, abs=1e-4)
        assert moved == pytest.approx(expected_move, abs=1e-4)  # drove the shortest path
        expected = (h_before - world.entropy) / world_sensor.max_gain - config.path_weight * moved / config.sensor_radius
        assert nxt["reward"].item() == pytest.approx(expected, abs=1e-5)
        td = nxt
        if td["done"].item():
            break
    assert n_moves >= 5  # several decisions needed: the test exercised real exploration
    assert td["terminated"].item() and not td["truncated"].item()
    assert td["stop_reason"].item() == STOP_REASONS.index("no_candidates")
    assert td["explored_rate"].item() == 1.0


@pytest.mark.parametrize("grid_map,start", [(corridor(), (5, 2)), (two_rooms(), (5, 3))])
def test_path_reward_is_progress_to_rho_minus_path_and_sums_to_the_progress_weight(grid_map, start):
    """reward="path": r = w_p * (min(e', rho) - min(e, rho)) / rho - lambda * L / R per move; the
    progress terms of an episode that passes rho add up to w_p (a potential difference), and a
    stop above rho gets the success reward alone."""
    config = small_config(start=start, reward="path", progress_weight=2.0, path_weight=0.3,
                          stop_failure_reward=-3.0)
    env = ExplorationEnv(grid_map, config, seed=0)
    td = env.reset()
    progress_sum, n_moves = 0.0, 0
    while td["explored_rate"].item() <= config.rho:
        valid = np.flatnonzero(td["candidate_mask"].numpy())
        assert len(valid), "the map ran out of candidates before rho"
        e_before, len_before = env.task.world.explored_rate, env.task.world.path_length
        nxt = step_action(env, td, int(valid[n_moves % len(valid)]))
        world = env.task.world
        moved = world.path_length - len_before
        progress = 2.0 * (min(world.explored_rate, 0.95) - min(e_before, 0.95)) / 0.95
        assert nxt["reward"].item() == pytest.approx(progress - 0.3 * moved / 4, abs=1e-5)
        assert progress >= 0 and moved > 0
        progress_sum += progress
        n_moves += 1
        td = nxt
    assert n_moves >= 2
    assert progress_sum == pytest.approx(2.0 * (0.95 - min(env.task.world.trace[0][1], 0.95)) / 0.95, abs=1e-9)
    if not td["done"].item():  # past rho: a stop is the success reward alone
        nxt = step_action(env, td, K)
        assert nxt["reward"].item() == pytest.approx(config.stop_success_reward)
    early = ExplorationEnv(grid_map, config, seed=0)
    nxt = step_action(early, early.reset(), K)  # stopping at once: the failure reward
    assert nxt["reward"].item() == pytest.approx(-3.0)


def test_reward_setting_is_checked():
    with pytest.raises(ValueError, match="reward: expected one of paper, path"):
        small_config(reward="metric")
    with pytest.raises(ValueError, match="progress_weight"):
        small_config(progress_weight=-1.0)


def test_stop_before_explored_fails():
    env = ExplorationEnv(corridor(), small_config(start=(5, 2)), seed=0)
    td = env.reset()
    assert td["explored_rate"].item() <= 0.95
    nxt = step_action(env, td, K)
    assert nxt["reward"].item() == pytest.approx(-0.2)
    assert nxt["terminated"].item() and nxt["done"].item() and not nxt["truncated"].item()
    assert nxt["stop_reason"].item() == STOP_REASONS.index("terminal")
    assert tuple(nxt["position"].tolist()) == (5, 2) and nxt["path_length"].item() == 0.0


def test_stop_after_exploring_succeeds():
    env = ExplorationEnv(corridor(), small_config(start=(5, 2)), seed=0)
    td = env.reset()
    while td["explored_rate"].item() <= 0.95:
        assert not td["done"].item() and n_valid(td) > 0
        td = step_action(env, td, 0)
    assert n_valid(td) > 0  # candidates are left, so stopping is the agent's choice
    nxt = step_action(env, td, K)
    assert nxt["reward"].item() == pytest.approx(1.0)
    assert nxt["terminated"].item() and not nxt["truncated"].item()
    assert nxt["stop_reason"].item() == STOP_REASONS.index("terminal")


def test_stop_on_fully_seen_map_succeeds():
    env = ExplorationEnv(closet(), small_config(start=(2, 2)), seed=0)
    td = env.reset()
    assert td["explored_rate"].item() == 1.0
    nxt = step_action(env, td, K)
    assert nxt["reward"].item() == pytest.approx(1.0)
    assert nxt["stop_reason"].item() == STOP_REASONS.index("terminal")


def test_rho_threshold_is_configurable():
    env = ExplorationEnv(corridor(), small_config(start=(5, 2), rho=0.1, stop_success_reward=2.5), seed=0)
    td = env.reset()
    assert td["explored_rate"].item() > 0.1
    assert step_action(env, td, K)["reward"].item() == pytest.approx(2.5)


def test_invalid_slot_wastes_the_step():
    config = small_config(start=(5, 2), invalid_action_penalty=0.3)
    env = ExplorationEnv(corridor(), config, seed=0)
    td = env.reset()
    n = n_valid(td)
    assert 0 < n < K
    for slot in (n, K - 1):
        nxt = step_action(env, td, slot)
        assert nxt["reward"].item() == pytest.approx(-0.3)
        assert tuple(nxt["position"].tolist()) == (5, 2)
        assert nxt["path_length"].item() == 0.0
        assert nxt["entropy"].item() == td["entropy"].item()
        assert not nxt["done"].item() and nxt["stop_reason"].item() == 0
        for key in ("candidate_points", "candidate_mask", "action_mask", "image", "explored_rate"):
            assert torch.equal(nxt[key], td[key]), key
        td = nxt


def test_truncation_at_max_steps():
    env = ExplorationEnv(corridor(), small_config(start=(5, 2), max_steps=3), seed=0)
    td = env.reset()
    for t in range(3):
        nxt = step_action(env, td, 0)
        if t < 2:
            assert not nxt["done"].item() and nxt["stop_reason"].item() == STOP_REASONS.index("")
        td = nxt
    assert nxt["truncated"].item() and nxt["done"].item()
    assert not nxt["terminated"].item()
    assert nxt["stop_reason"].item() == STOP_REASONS.index("max_steps")
    # invalid actions count towards max_steps too
    td = env.reset()
    for _ in range(3):
        td = step_action(env, td, K - 1)
    assert td["truncated"].item() and td["stop_reason"].item() == STOP_REASONS.index("max_steps")
    # a new episode starts clean
    td = env.reset()
    assert not td["done"].item() and td["stop_reason"].item() == 0 and td["path_length"].item() == 0.0


def test_first_scan_sees_everything_ends_with_no_candidates():
    env = ExplorationEnv(closet(), small_config(start=(2, 2)), seed=0)
    td = env.reset()
    assert td["explored_rate"].item() == 1.0
    # every free cell is known (only the four corner wall cells, behind walls, stay unknown)
    assert (env.task.world.belief.array[closet().free] == FREE).all()
    assert n_valid(td) == 0
    assert td["action_mask"].tolist() == [False] * K + [True]
    nxt = step_action(env, td, 0)  # nothing to drive to: an empty slot
    assert nxt["terminated"].item() and not nxt["truncated"].item()
    assert nxt["stop_reason"].item() == STOP_REASONS.index("no_candidates")
    assert nxt["reward"].item() == pytest.approx(-env.config.invalid_action_penalty)


def test_one_move_explores_all_then_no_candidates():
    shelf = room(3, 7, name="shelf")  # a 3x7 room; radius 4 from the left end does not see the right end
    env = ExplorationEnv(shelf, small_config(start=(2, 1)), seed=0)
    td = env.reset()
    assert td["explored_rate"].item() < 1.0 and n_valid(td) == 1
    nxt = step_action(env, td, 0)
    assert nxt["explored_rate"].item() == 1.0
    assert nxt["terminated"].item() and nxt["stop_reason"].item() == STOP_REASONS.index("no_candidates")
    assert nxt["reward"].item() > 0


# ------------------------------------------------------------------ 5. observation contents
def _check_observation(td: TensorDict, env: ExplorationEnv) -> None:
    world, k = env.task.world, env.config.max_candidates
    h, w = world.map.shape
    image = td["image"].numpy()
    pos = tuple(td["position"].tolist())
    assert pos == world.position
    mask = td["candidate_mask"].numpy()
    action_mask = td["action_mask"].numpy()
    assert action_mask.shape == (k + 1,) and action_mask[-1]
    np.testing.assert_array_equal(action_mask[:k], mask)
    n = int(mask.sum())
    assert mask[:n].all() and not mask[n:].any()  # valid slots come first
    # channel 1: one-hot at the robot
    assert image[1].sum() == 1.0 and image[1][pos] == 1.0
    # channel 2: exactly the valid candidates' cells
    points = td["candidate_points"].numpy()
    valid = points[mask]
    expected = np.zeros(image.shape[1:], dtype=np.float32)
    expected[valid[:, 0], valid[:, 1]] = 1.0
    np.testing.assert_array_equal(image[2], expected)
    assert len({tuple(p) for p in valid}) == n
    # channel 0: the belief
    belief = world.belief.array
    np.testing.assert_array_equal(image[0, :h, :w], np.where(belief == UNKNOWN, 0.5, belief.astype(np.float32)))
    # candidates: reachable known-free cells with the world's MI gain, distance and clearance
    if n:
        assert ((valid >= 0) & (valid < [h, w])).all()
        assert (belief[valid[:, 0], valid[:, 1]] == FREE).all()
        dist = world.distances()[valid[:, 0], valid[:, 1]]
        assert np.isfinite(dist).all()
        np.testing.assert_allclose(td["candidate_distance"].numpy()[:n], dist, rtol=1e-6)
        np.testing.assert_array_equal(td["candidate_mi"].numpy()[:n], world.mi_gain(valid).astype(np.float32))
        np.testing.assert_allclose(td["candidate_clearance"].numpy()[:n],
                                   world.clearance()[valid[:, 0], valid[:, 1]], rtol=1e-6)
    # empty slots are zero
    assert not points[~mask].any()
    for key in ("candidate_mi", "candidate_distance", "candidate_clearance", "candidate_is_local"):
        assert not td[key].numpy()[~mask].any(), key
    assert td["explored_rate"].item() == pytest.approx(world.explored_rate)
    assert td["entropy"].item() == world.entropy
    assert td["path_length"].item() == pytest.approx(world.path_length, abs=1e-4)


@pytest.mark.parametrize("which", ["two_rooms", "train_map"])
def test_observation_contents(which):
    if which == "two_rooms":
        env = ExplorationEnv(two_rooms(), small_config(start=(5, 3)), seed=0)
    else:
        env = ExplorationEnv(str(TRAIN_MAP), small_config(max_candidates=25, max_steps=8, sensor_radius=8,
                                                          sensor_beams=240), seed=1)
    td = env.reset()
    _check_observation(td, env)
    checked_nonempty = 0
    for t in range(30):
        valid = np.flatnonzero(td["candidate_mask"].numpy())
        action = int(valid[t % len(valid)]) if len(valid) else env.config.max_candidates
        td = step_action(env, td, action)
        _check_observation(td, env)
        checked_nonempty += n_valid(td) > 0
        if td["done"].item():
            break
    assert checked_nonempty >= 3


def test_gain_candidate_plane_encodes_each_candidates_mi():
    # same seed, same episode: only channel 2 differs, and there by the documented formula
    binary = ExplorationEnv(two_rooms(), small_config(start=(5, 3)), seed=0)
    gain = ExplorationEnv(two_rooms(), small_config(start=(5, 3), candidate_plane="gain"), seed=0)
    td_b, td_g = binary.reset(), gain.reset()
    for _ in range(4):
        np.testing.assert_array_equal(td_b["image"][:2].numpy(), td_g["image"][:2].numpy())
        mask = td_g["candidate_mask"].numpy()
        points = td_g["candidate_points"].numpy()[mask]
        share = np.minimum(td_g["candidate_mi"].numpy()[mask] / gain.task.sensor.max_gain, 1.0)
        expected = np.zeros(td_g["image"].shape[1:], dtype=np.float32)
        expected[points[:, 0], points[:, 1]] = 0.25 + 0.75 * share
        np.testing.assert_allclose(td_g["image"][2].numpy(), expected, rtol=1e-6)
        assert (expected[points[:, 0], points[:, 1]] < 1.0).any()  # some pixel really differs from binary
        if not mask.any():
            break
        td_b, td_g = step_action(binary, td_b, 0), step_action(gain, td_g, 0)
        if td_g["done"].item():
            break


def test_the_observation_holds_each_candidates_true_gain_for_a_privileged_teacher():
    """``candidate_true_gain``: the world's true gain at each filled slot (at most its MI, less
    where the MI counts cells a scan will never reveal as free), zero in the empty slots."""
    env = ExplorationEnv(two_rooms(), small_config(start=(5, 3)), seed=0)
    td, below = env.reset(), 0
    for _ in range(6):
        mask = td["candidate_mask"].numpy()
        gain = td["candidate_true_gain"].numpy()
        world = env.task.world
        np.testing.assert_array_equal(gain[mask], world.true_gain(td["candidate_points"].numpy()[mask]))
        assert (gain[~mask] == 0).all() and (gain <= td["candidate_mi"].numpy()).all()
        below += int((gain[mask] < td["candidate_mi"].numpy()[mask]).sum())
        if not mask.any():
            break
        td = step_action(env, td, 0)
        if td["done"].item():
            break
    assert below > 0


def test_unknown_candidate_plane_is_an_error():
    with pytest.raises(ValueError, match="candidate_plane"):
        small_config(candidate_plane="colour")


def test_max_candidates_truncates_to_nearest():
    # K = 1 on a map with several frontier clusters: only the nearest is offered
    env_1 = ExplorationEnv(two_rooms(), small_config(max_candidates=1, start=(5, 12)), seed=0)
    env_k = ExplorationEnv(two_rooms(), small_config(start=(5, 12)), seed=0)
    td_1, td_k = env_1.reset(), env_k.reset()
    assert n_valid(td_k) >= 2 and n_valid(td_1) == 1
    assert td_1["action_mask"].tolist() == [True, True]
    assert torch.equal(td_1["candidate_points"][0], td_k["candidate_points"][0])
    d = td_k["candidate_distance"][: n_valid(td_k)]
    assert (d[1:] >= d[:-1]).all() and d[1] > d[0]  # nearest first, and the other one is farther


# ------------------------------------------------------------------ 6. errors
def test_bad_map_path_raises_map_error(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(MapError, match="nope.png"):
        ExplorationEnv(str(missing))
    with pytest.raises(MapError, match="nope.png"):
        ExplorationGymEnv(str(missing))
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not a png at all")
    with pytest.raises(MapError, match="garbage.png"):
        ExplorationEnv(str(garbage))
    empty = tmp_path / "empty_folder"
    empty.mkdir()
    with pytest.raises(MapError, match="empty_folder"):
        ExplorationEnv(str(empty))
    with pytest.raises(MapError):
        ExplorationEnv([])


@pytest.mark.parametrize("action", [1.0, np.float32(2), np.float64(0), torch.tensor(1.5), torch.tensor(2.0), True,
                                    np.bool_(False), "1", None, [0, 1]])
def test_float_and_other_non_integer_actions_are_refused(action):
    """Never rounded or guessed: one line naming the value and the actions allowed, in both adapters."""
    allowed = f"[0, {K}] (0-{K - 1} a candidate slot, {K} stop)"
    env = ExplorationEnv(corridor(), small_config(start=(5, 2)), seed=0)
    td = env.reset()
    gym_env = ExplorationGymEnv(corridor(), small_config(start=(5, 2)))
    gym_env.reset(seed=0)
    attempts = [lambda: gym_env.step(action)]
    if isinstance(action, torch.Tensor):
        attempts.append(lambda: env.step(td.clone().set("action", action)))
    for attempt in attempts:
        with pytest.raises(ValueError, match="is not an action index") as caught:
            attempt()
        message = str(caught.value)
        assert "\n" not in message and message.endswith(f"expected an integer in {allowed}")
        shown = action.item() if hasattr(action, "item") and not isinstance(action, np.bool_) else action
        assert repr(shown) in message or str(shown) in message, message
    assert env.task.steps == gym_env.task.steps == 0  # nothing happened


@pytest.mark.parametrize("action", [np.int64(1), np.int8(1), np.uint16(1), np.array(1), np.array([1]),
                                    torch.tensor(1), torch.tensor([1], dtype=torch.int32)])
def test_integer_actions_of_any_dtype_are_accepted(action):
    reference = ExplorationGymEnv(corridor(), small_config(start=(5, 2)))
    reference.reset(seed=0)
    expected = reference.step(1)
    gym_env = ExplorationGymEnv(corridor(), small_config(start=(5, 2)))
    gym_env.reset(seed=0)
    got = gym_env.step(action)
    for key in expected[0]:
        np.testing.assert_array_equal(got[0][key], expected[0][key], err_msg=key)
    assert got[1:4] == expected[1:4]
    if isinstance(action, torch.Tensor):
        env = ExplorationEnv(corridor(), small_config(start=(5, 2)), seed=0)
        nxt = env.step(env.reset().set("action", action))["next"]
        np.testing.assert_array_equal(nxt["position"].numpy(), expected[0]["position"])
        assert nxt["reward"].item() == pytest.approx(expected[1], rel=1e-6)


@pytest.mark.parametrize("action", [-1, K + 1, 100])
def test_action_out_of_range_raises(action):
    env = ExplorationEnv(corridor(), small_config(start=(5, 2)), seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="outside"):
        step_action(env, td, action)
    gym_env = ExplorationGymEnv(corridor(), small_config(start=(5, 2)))
    gym_env.reset(seed=0)
    with pytest.raises(ValueError, match="outside"):
        gym_env.step(action)


def test_step_before_reset_raises():
    env = ExplorationGymEnv(corridor(), small_config())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


def test_bad_config_raises():
    with pytest.raises(ValueError, match="max_candidates"):
        TaskConfig(max_candidates=0)
    with pytest.raises(ValueError, match="max_steps"):
        TaskConfig(max_steps=0)
    with pytest.raises(MapError, match="inside a wall"):
        ExplorationEnv(corridor(), small_config(start=(0, 0))).reset()
