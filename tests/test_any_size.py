"""Every learned method runs on any map size (20x20 to 256x256).

A map larger than the network's image is seen as a downsampled global view (envs.task: one
integer factor, the maximum over each block); a map that fits gives exactly the image it always
gave; an unusable checkpoint is one error line naming the file and the mismatch.
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
import torch
from kit import REPO, TEST_MAPS_DIR
from torchrl.envs.utils import check_env_specs

from envs import GridMap
from envs.gym_env import ExplorationGymEnv
from envs.mapgen import FloorPlanParams, generate_floor_plan
from envs.multi_robot import MultiRobotExplorationEnv
from envs.sensor import FREE, OCCUPIED, UNKNOWN
from envs.image import block_max, image_factor
from envs.task import ExplorationTask, TaskConfig
from envs.torchrl_env import ExplorationEnv
from lags_rl.checkpoint import CheckpointError
from lags_rl.evaluate import main as evaluate_main
from lags_rl.methods import EpisodeSettings, make_method
from lags_rl.rollout import episode_config

CHECKPOINTS = REPO / "checkpoints"
TEAM_CHECKPOINT = CHECKPOINTS / "multi_robot.pt"  # model.kind=candidate; lags_pointer.pt is not shipped yet
SETTINGS = EpisodeSettings(sensor_radius=12.0, sensor_beams=180, max_steps=6)


@functools.lru_cache(maxsize=None)
def _floor_plan(height: int, width: int, seed: int) -> np.ndarray:
    return generate_floor_plan(height, width, np.random.default_rng([seed, 0]), FloorPlanParams())


def fresh(height: int, width: int, seed: int = 11) -> GridMap:
    """A new map of the floor plan ``python -m envs.maps generate --size HxW --seed 11`` writes
    (seed 11: no shipped map); maps cache truth scans, so every test gets its own object."""
    return GridMap.from_array(_floor_plan(height, width, seed), name=f"gen_{height}x{width}_s{seed}_0")


def small_task(**kw) -> TaskConfig:
    opts = dict(max_candidates=8, max_steps=8, sensor_radius=8.0, sensor_beams=180, candidate_source="frontier")
    opts.update(kw)
    return TaskConfig(**opts)


def play(task: ExplorationTask, steps: int, seed: int = 0):
    """Observations along an episode of random valid actions (every robot's, each decision)."""
    rng = np.random.default_rng(seed)
    observations = task.reset_team(rng)
    yield observations
    for _ in range(steps):
        actions = [int(rng.choice(np.flatnonzero(obs["action_mask"][: task.stop_action]))) if
                   obs["action_mask"][: task.stop_action].any() else task.stop_action for obs in observations]
        observations, _, terminated, truncated, _ = task.step_team(actions, rng)
        yield observations
        if terminated or truncated:
            return


# ------------------------------------------------------------------ references
PROBABILITY = {FREE: 0.0, UNKNOWN: 0.5, OCCUPIED: 1.0}


def old_image(task: ExplorationTask, robot: int = 0) -> np.ndarray:
    """The image exactly as the task built it before downsampling existed (maps that fit)."""
    world = task.world
    h, w = world.map.shape
    cand = task.team_candidates[robot]
    image = np.zeros((5 if task.n_robots > 1 else 3,) + task.image_size, dtype=np.float32)
    image[0].fill(1.0)
    image[0, :h, :w] = np.vectorize(PROBABILITY.get)(world.belief.array)
    r, c = world.robots[robot].position
    image[1, r, c] = 1.0
    if task.config.candidate_plane == "gain":
        share = np.minimum(cand.mi / task.sensor.max_gain, 1.0)
        image[2, cand.points[:, 0], cand.points[:, 1]] = 0.25 + 0.75 * share
    else:
        image[2, cand.points[:, 0], cand.points[:, 1]] = 1.0
    if task.n_robots > 1:
        mates = [j for j in range(task.n_robots) if j != robot]
        for j in mates:
            image[3][world.robots[j].position] = 1.0
            if task.targets[j] is not None:
                image[4][task.targets[j]] = 1.0
    return image


def brute_force_image(task: ExplorationTask, robot: int = 0) -> np.ndarray:
    """The downsampled view block by block: pixel (i, j) is the maximum over the map cells
    (r, c) with r // f == i and c // f == j, of each plane at full resolution."""
    world = task.world
    height, width = world.map.shape
    (h, w), f = task.image_size, image_factor((height, width), task.image_size)
    full = np.zeros((5 if task.n_robots > 1 else 3, height, width), dtype=np.float32)
    full[0] = old_image_planes_belief(world.belief.array)
    full[1][world.robots[robot].position] = 1.0
    cand = task.team_candidates[robot]
    for point, mi in zip(cand.points, cand.mi):
        full[2][tuple(point)] = (0.25 + 0.75 * min(mi / task.sensor.max_gain, 1.0)
                                 if task.config.candidate_plane == "gain" else 1.0)
    if task.n_robots > 1:
        for j in range(task.n_robots):
            if j != robot:
                full[3][world.robots[j].position] = 1.0
                if task.targets[j] is not None:
                    full[4][task.targets[j]] = 1.0
    image = np.zeros((len(full), h, w), dtype=np.float32)
    image[0].fill(1.0)
    for i in range(-(-height // f)):
        for j in range(-(-width // f)):
            image[:, i, j] = full[:, i * f:(i + 1) * f, j * f:(j + 1) * f].max(axis=(1, 2))
    return image


def old_image_planes_belief(belief: np.ndarray) -> np.ndarray:
    return np.vectorize(PROBABILITY.get)(belief).astype(np.float32)


# ------------------------------------------------------------------ the image
@pytest.mark.parametrize("plane", ["binary", "gain"])
@pytest.mark.parametrize("robots", [1, 2])
def test_a_map_that_fits_gives_exactly_the_old_image(plane, robots):
    task = ExplorationTask(str(TEST_MAPS_DIR), small_task(candidate_plane=plane, robots=robots))
    assert task.image_size == (95, 95)
    for seed in range(3):  # each draws one of the three maps
        for observations in play(task, 4, seed):
            assert task.image_factor == 1
            for i, obs in enumerate(observations):
                np.testing.assert_array_equal(obs["image"], old_image(task, i))


@pytest.mark.parametrize("shape, image_size, factor", [((120, 160), (96, 96), 2), ((200, 200), (96, 96), 3),
                                                      ((256, 256), (96, 96), 3), ((95, 95), (40, 60), 3)])
@pytest.mark.parametrize("plane", ["binary", "gain"])
def test_the_downsampled_view_is_the_block_maximum(shape, image_size, factor, plane):
    grid_map = fresh(*shape) if shape != (95, 95) else str(TEST_MAPS_DIR / "gen_95x95_s3_0.png")
    task = ExplorationTask(grid_map, small_task(image_size=image_size, candidate_plane=plane))
    for observations in play(task, 3):
        obs = observations[0]
        assert task.image_factor == factor == image_factor(task.world.map.shape, image_size)
        image = obs["image"]
        assert image.shape == (3, *image_size)
        np.testing.assert_array_equal(image, brute_force_image(task))
        f = factor
        # the robot and every candidate stay visible, at their cell // f
        r, c = obs["position"]
        assert image[1, r // f, c // f] == 1.0 and image[1].sum() == 1.0
        points = obs["candidate_points"][obs["candidate_mask"]]
        assert len(points) and (image[2, points[:, 0] // f, points[:, 1] // f] >= 0.25).all()
        # a wall stays visible: every block holding a known wall reads occupied
        walls = np.argwhere(task.world.belief.array == OCCUPIED)
        assert len(walls) and (image[0, walls[:, 0] // f, walls[:, 1] // f] == 1.0).all()
        unknown = np.argwhere(task.world.belief.array == UNKNOWN)
        assert (image[0, unknown[:, 0] // f, unknown[:, 1] // f] >= 0.5).all()
        # the values the network was trained on, and padding occupied
        assert set(np.unique(image[0])) <= {0.0, 0.5, 1.0}
        rows, cols = -(-shape[0] // f), -(-shape[1] // f)
        assert (image[0, rows:] == 1.0).all() and (image[0, :, cols:] == 1.0).all()
        assert not image[1:, rows:].any() and not image[1:, :, cols:].any()


def test_a_one_cell_wall_survives_any_factor_and_partial_blocks_hold_only_map_cells():
    plane = np.zeros((7, 10), dtype=np.float32)
    plane[:, 4] = 1.0  # a one-cell wall
    plane[6, 9] = 0.5
    for f in (2, 3, 4):
        out = block_max(plane, f)
        assert out.shape == (-(-7 // f), -(-10 // f))
        assert (out[:, 4 // f] == 1.0).all()
        assert out[-1, -1] == 0.5  # the edge block is the maximum of the cells it holds (no padding)
    assert block_max(plane, 1) is plane


def test_image_factor_keeps_the_aspect_ratio_and_one_factor():
    assert image_factor((60, 80), (96, 96)) == 1
    assert image_factor((96, 96), (96, 96)) == 1
    assert image_factor((97, 20), (96, 96)) == 2
    assert image_factor((120, 160), (96, 96)) == 2
    assert image_factor((200, 200), (96, 96)) == 3
    assert image_factor((256, 256), (96, 96)) == 3
    assert image_factor((20, 300), (96, 96)) == 4


def test_a_team_sees_its_teammates_downsampled_and_the_state_matches():
    env = MultiRobotExplorationEnv(fresh(200, 200), small_task(robots=2, image_size=(96, 96)))
    observations, _ = env.reset(seed=0)
    for _ in range(3):
        task = env.task
        for i, agent in enumerate(env.agents):
            np.testing.assert_array_equal(observations[agent]["image"], brute_force_image(task, i))
            assert env.observation_space(agent).contains(observations[agent])
        state = env.state()
        assert env.state_space.contains(state)
        f = task.image_factor
        for robot in task.world.robots:
            assert state[1, robot.position[0] // f, robot.position[1] // f] == 1.0
        actions = {a: env.action_space(a).sample(mask=observations[a]["action_mask"]) for a in env.agents}
        observations, *_ = env.step(actions)
        if not env.agents:
            break


def test_the_adapters_accept_maps_larger_than_the_image():
    maps = [fresh(120, 160), fresh(60, 40)]
    config = small_task(image_size=(48, 48), max_steps=4)
    env = ExplorationEnv(maps, config, seed=0)
    assert env.observation_spec["image"].shape == (3, 48, 48)
    check_env_specs(env, seed=0)
    gym_env = ExplorationGymEnv(maps, config)
    assert gym_env.task.grid_extent == (120, 160)
    obs, _ = gym_env.reset(seed=1)
    for _ in range(4):
        assert gym_env.observation_space.contains(obs)
        obs, _, terminated, truncated, _ = gym_env.step(int(np.flatnonzero(obs["action_mask"])[0]))
        if terminated or truncated:
            break


# ------------------------------------------------------------------ the learned methods
LEARNED = [("lags", {}), ("gs", {}), ("lags-pointer", {"checkpoint": str(TEAM_CHECKPOINT)})]


@pytest.mark.parametrize("shape", [(120, 160), (200, 200), (20, 20)])
@pytest.mark.parametrize("name, options", LEARNED, ids=[n for n, _ in LEARNED])
def test_the_learned_methods_finish_an_episode_on_any_map_size(name, options, shape):
    grid_map = fresh(*shape)
    method = make_method(name, **options)
    start = grid_map.random_start(np.random.default_rng(0))
    result = method.run(grid_map, start, SETTINGS, np.random.default_rng(1))
    assert 1 <= result.steps <= SETTINGS.max_steps
    assert result.path_length > 0 and 0 < result.explored_rate <= 1


def test_the_shipped_policies_keep_their_image_size():
    """The rollout keeps the network's 96x96 image: a larger map is downsampled into it."""
    method = make_method("lags")
    method.load()
    for shape in [(60, 80), (120, 160), (256, 256)]:
        grid_map = fresh(*shape)
        config = episode_config(method._config, grid_map, grid_map.random_start(np.random.default_rng(0)), SETTINGS)
        assert config.env.image_size == (96, 96)


# ------------------------------------------------------------------ an incompatible checkpoint
def test_an_incompatible_checkpoint_is_one_error_naming_the_file_and_the_mismatch(tmp_path, capsys):
    state = torch.load(CHECKPOINTS / "lags.pt", weights_only=True)
    other = copy.deepcopy(state)
    other["config"]["model"]["hidden"] = 128
    torch.save(other, tmp_path / "hidden128.pt")
    with pytest.raises(CheckpointError, match=r"hidden128.pt: its weights do not fit the network of its config "
                                              r"\(model.hidden=128, env.image_size=\[96, 96\]\): .*fc.0.weight "
                                              r"is \(256, 288\) in the file, \(128, 288\) in the network"):
        make_method("lags", checkpoint=str(tmp_path / "hidden128.pt")).load()
    with pytest.raises(CheckpointError, match=r"multi_robot.pt: gs needs a model.kind=lags checkpoint .* "
                                              r"this one is model.kind=candidate"):
        make_method("gs", checkpoint=str(TEAM_CHECKPOINT)).load()
    team = torch.load(TEAM_CHECKPOINT, weights_only=True)
    team["config"]["model"]["hidden"] = 64
    torch.save(team, tmp_path / "team64.pt")
    with pytest.raises(CheckpointError, match=r"team64.pt: its weights do not fit the network of its config "
                                              r"\(model.kind=candidate, model.hidden=64\): .* in the file, .* in the network"):
        make_method("mr-learned", checkpoint=str(tmp_path / "team64.pt")).load()
    with pytest.raises(CheckpointError, match=r"lags.pt: lags-pointer needs a model.kind=candidate checkpoint"):
        make_method("lags-pointer", checkpoint=str(CHECKPOINTS / "lags.pt")).load()
    (tmp_path / "notes.pt").write_text("{}")
    with pytest.raises(CheckpointError, match=r"notes.pt: not a readable checkpoint \([^\n]*\)$"):
        make_method("lags", checkpoint=str(tmp_path / "notes.pt")).load()

    common = ["--maps", str(TEST_MAPS_DIR / "gen_60x80_s1_0.png"), "--episodes", "2", "--quiet", "--workers", "1",
              "--no-figures"]
    for argv, where in [(["--methods", f"lags:checkpoint={tmp_path / 'hidden128.pt'}"], "hidden128.pt"),
                        (["--methods", "lags", "--checkpoint", f"lags={TEAM_CHECKPOINT}"], "multi_robot.pt")]:
        assert evaluate_main(argv + common + ["--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and where in err and err.startswith("error: --methods: lags")
        assert not (tmp_path / "out" / "episodes.jsonl").exists()  # before any episode
