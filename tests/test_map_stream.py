"""The generated-map stream: reproducible, disjoint from every evaluation seed, valid maps, its
config section, the envs taking it, and a training run on it from the command line."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from envs import GridMap, TaskConfig
from envs.map_stream import STREAM_TAG, MapStream, MapStreamConfig, stream_seed
from envs.map_styles import FEATURES, MIN_SIDE, RANGES, STYLES, close_diagonal_gaps, draw_map
from envs.task import ExplorationTask, team_starts
from kit import MAPS, REPO
from lags_rl.config import ConfigError, load_config, load_train_config

FOUR = ndimage.generate_binary_structure(2, 1)
STREAM = MapStreamConfig(share=1.0)
EVAL_SETS = ["test", "test_120x160", "stream_test/60x80", "stream_test/77x93", "stream_test/95x95",
             "stream_test/120x160"]


def stream_maps(seed=0, lane=(0, 0), count=5, config=STREAM, episodes=0):
    stream, rng = MapStream(config, seed, lane), np.random.default_rng(episodes)
    return [stream.next_map(rng).occupied for _ in range(count)]


# ------------------------------------------------------------------ reproducible
def test_map_i_depends_only_on_seed_lane_and_i_and_the_episode_seed_picks_i():
    stream = MapStream(STREAM, 0, (0, 0))
    assert all(np.array_equal(stream.map_at(i).occupied, MapStream(STREAM, 0, (0, 0)).map_at(i).occupied)
               for i in range(3))
    first, again = stream_maps(count=4), stream_maps(count=4)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))  # same episode seed, same maps
    indices = np.random.default_rng(0).integers(2**62, size=4)  # what next_map draws
    assert all(np.array_equal(stream.map_at(int(i)).occupied, m) for i, m in zip(indices, first))
    other = stream_maps(count=4, episodes=1)
    assert not any(a.shape == b.shape and np.array_equal(a, b) for a in first for b in other)
    clone = pickle.loads(pickle.dumps(stream))  # a collector worker receives it pickled
    assert np.array_equal(clone.map_at(7).occupied, stream.map_at(7).occupied)


def test_an_env_reset_with_one_seed_twice_gives_the_same_generated_map():
    from envs.torchrl_env import ExplorationEnv

    env = ExplorationEnv(MapStream(MapStreamConfig(share=1.0, size_range=(30, 50)), 0, (0, 0)),
                         TaskConfig(candidate_source="frontier", max_steps=3))
    names = []
    for seed in (4, 5, 4):
        env.set_seed(seed)
        env.reset()
        names.append(env.task.world.map.name)
    assert names[0] == names[2] != names[1]


@pytest.mark.parametrize("other", [dict(lane=(1, 0)), dict(lane=(0, 480)), dict(seed=1)])
def test_another_worker_start_or_seed_gets_other_maps(other):
    mine = stream_maps(count=5)
    theirs = stream_maps(**{"seed": 0, "lane": (0, 0), **other}, count=5)
    assert not any(a.shape == b.shape and np.array_equal(a, b) for a in mine for b in theirs)


def test_each_training_worker_gets_its_own_lane_of_the_run_seed(tmp_path):
    from lags_rl.collect import worker_map_sources

    config = load_train_config(None, ["maps=[]", "map_stream.share=1", "collector.workers=3", "seed=5",
                                      "logger.eval_every=0"])
    sources = worker_map_sources(config, frames_done=64)
    streams = [own[-1] for own in sources]
    assert all(isinstance(s, MapStream) and s.seed == 5 for s in streams)
    assert [s.lane for s in streams] == [(0, 64), (1, 64), (2, 64)]
    mixed = load_train_config(None, ["map_stream.share=0.5", "logger.eval_every=0"])
    assert all(isinstance(own[0], str) and isinstance(own[1], MapStream) for own in worker_map_sources(mixed))
    off = load_train_config(None, ["logger.eval_every=0"])
    assert not any(isinstance(m, MapStream) for own in worker_map_sources(off) for m in own)


# ------------------------------------------------------------------ disjoint from evaluation
def on_disk_seeds() -> set[int]:
    seeds = set()
    for manifest in MAPS.rglob("manifest.json"):
        seeds.update(int(entry["seed"]) for entry in json.loads(manifest.read_text())["maps"])
    return seeds


def test_stream_seed_words_never_equal_an_evaluation_seeds():
    """numpy hashes the entropy words (padded to 4 when there is a spawn key) then the spawn key:
    a stream map's words carry STREAM_TAG and are at least 6 long; map sets on disk hash
    [seed, i], evaluation episodes [seed, crc32(map), episode(, robots)(, crc32(method))]."""
    seeds = on_disk_seeds()
    assert {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10} <= seeds
    sequence = stream_seed(3, (1, 0), 7)
    assert sequence.entropy == 3 and sequence.spawn_key == (STREAM_TAG, 1, 0, 7)
    # the words hashed are the padded entropy, then the key: the same pool as those 8 words given as entropy
    words = [3, 0, 0, 0, STREAM_TAG, 1, 0, 7]
    assert np.array_equal(sequence.pool, np.random.SeedSequence(words).pool)
    assert STREAM_TAG not in seeds and STREAM_TAG >= 2**16  # no map set on disk is seeded with it
    # and the generator states themselves differ from every map set's on disk (maps 0..63)
    disk = {tuple(np.random.SeedSequence([s, i]).generate_state(4)) for s in seeds for i in range(64)}
    stream = {tuple(stream_seed(s, (w, 0), i).generate_state(4)) for s in range(4) for w in range(4) for i in range(64)}
    assert not disk & stream


def test_no_stream_map_is_an_evaluation_map():
    evaluation = [GridMap.from_png(p).occupied for name in EVAL_SETS for p in sorted((MAPS / name).glob("*.png"))]
    assert len(evaluation) == 3 + 13 + 4 * 13
    for seed in (0, 1):
        for occ in stream_maps(seed=seed, count=20):
            assert not any(occ.shape == e.shape and np.array_equal(occ, e) for e in evaluation)


def test_the_stream_evaluation_sets_on_disk_regenerate_from_their_manifest(tmp_path):
    from envs.maps import main

    folder = MAPS / "stream_test" / "60x80"
    entry = json.loads((folder / "manifest.json").read_text())["maps"][0]
    argv = entry["command"].split()[3:]  # after "python -m envs.maps"
    argv[argv.index("--out") + 1] = str(tmp_path)
    argv[argv.index("--count") + 1] = "2"
    assert main(argv) == 0
    for name in ("stream_60x80_s7_0.png", "stream_60x80_s7_1.png"):
        assert np.array_equal(GridMap.from_png(tmp_path / name).occupied, GridMap.from_png(folder / name).occupied)
    written = json.loads((tmp_path / "manifest.json").read_text())["maps"][0]
    assert written["style"] == entry["style"] and written["params"] == entry["params"]


# ------------------------------------------------------------------ valid maps
def brute_force_diagonal_gaps(occ: np.ndarray) -> int:
    n = 0
    for r in range(occ.shape[0] - 1):
        for c in range(occ.shape[1] - 1):
            block = occ[r:r + 2, c:c + 2]
            n += bool(block[0, 0] == block[1, 1] != block[0, 1] == block[1, 0])
    return n


@pytest.mark.parametrize("style", STYLES)
def test_every_map_is_walled_one_component_in_range_and_explorable(style):
    for i in range(40 if style == "house" else 25):
        rng = np.random.default_rng([99, i])
        occ, drawn_style, params = draw_map(rng, {style: 1.0}, size_range=(MIN_SIDE, 160))
        h, w = occ.shape
        assert drawn_style == style
        assert MIN_SIDE <= h <= 160 and MIN_SIDE <= w <= 160 and max(h, w) <= 2.0 * min(h, w)
        assert occ[[0, -1], :].all() and occ[:, [0, -1]].all()
        assert ndimage.label(~occ, structure=FOUR)[1] == 1
        assert (~occ).mean() >= 0.05, f"{style} {i}: only {(~occ).mean():.1%} free"
        if i < 6:
            assert brute_force_diagonal_gaps(occ) == 0
        for name, (lo, hi) in RANGES[style].items():
            off_allowed = name in FEATURES[style]  # a feature left out has count 0
            assert lo <= params[name] <= hi or (off_allowed and params[name] == 0), (name, params[name])
        grid_map = GridMap.from_array(occ, name=f"{style}{i}")
        starts = team_starts(grid_map, 4, np.random.default_rng(i))
        assert len(set(starts)) == 4 and not any(occ[s] for s in starts)


def test_styles_are_drawn_by_weight_and_the_size_range_is_kept():
    config = MapStreamConfig(share=1.0, size_range=(50, 70), styles={"house": 3.0, "cave": 1.0, "dungeon": 0.0})
    styles = [MapStream(config, 0, (0, 0)).draw(i)[1] for i in range(80)]
    assert set(styles) == {"house", "cave"}
    assert 0.6 < styles.count("house") / len(styles) < 0.9
    shapes = [MapStream(config, 0, (0, 0)).map_at(i).shape for i in range(10)]
    assert all(50 <= s <= 70 for shape in shapes for s in shape)
    assert len(set(shapes)) > 5  # not one size


def test_close_diagonal_gaps_leaves_no_corner_touching_walls():
    rng = np.random.default_rng(0)
    for _ in range(20):
        occ = rng.random((12, 14)) < 0.45
        closed = close_diagonal_gaps(occ)
        assert brute_force_diagonal_gaps(closed) == 0
        assert (closed >= occ).all()  # only fills


# ------------------------------------------------------------------ config
@pytest.mark.parametrize("override, message", [
    (["map_stream.share=1.5"], "map_stream.share: must be in [0, 1]"),
    (["map_stream.size_range=[10, 50]"], "map_stream.size_range: expected [lo, hi] with 24 <= lo <= hi"),
    (["map_stream.size_range=[90, 50]"], "map_stream.size_range: expected [lo, hi]"),
    (["map_stream.size_range=[40]"], "map_stream.size_range: expected a list of 2 values"),
    (["map_stream.max_aspect=0.5"], "map_stream.max_aspect: must be >= 1"),
    (["map_stream.styles={castle: 1}"], "map_stream.styles: unknown style 'castle'"),
    (["map_stream.styles={cave: -1}"], "map_stream.styles.cave: the weight must be a number >= 0"),
    (["map_stream.styles={cave: 0}"], "map_stream.styles: at least one weight must be > 0"),
    (["map_stream.sahre=1"], "unknown config key 'map_stream.sahre'"),
    (["map_stream.share=1"], "maps: with map_stream.share=1 every episode is on a generated map"),
    (["maps=[]"], "maps: no training maps; name PNG files or folders, or set map_stream.share=1"),
    (["map_stream.share=0.5", "env.start=[5, 5]"], "env.start: fixed start cells cannot fit every generated map"),
])
def test_bad_map_stream_settings_are_one_line_errors_naming_the_key(override, message):
    with pytest.raises(ConfigError) as info:
        load_config(None, override)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_stream_sets_the_default_image_size_and_round_trips(tmp_path):
    config = load_train_config(None, ["maps=[]", "map_stream.share=1", "map_stream.size_range=[40, 120]",
                                      "logger.eval_every=0"])
    assert config.env.image_size == (120, 120)
    mixed = load_train_config(None, ["map_stream.share=0.3", "map_stream.size_range=[30, 50]", "logger.eval_every=0"])
    assert mixed.env.image_size == (60, 80)  # the training maps are larger
    from lags_rl.dataclass_tree import dump_config

    path = tmp_path / "run.yaml"
    path.write_text(dump_config(config))
    assert load_config(path).map_stream == config.map_stream


# ------------------------------------------------------------------ envs
def test_the_task_draws_a_fresh_map_every_episode_or_a_share_of_them():
    small = MapStreamConfig(share=1.0, size_range=(30, 40))
    task = ExplorationTask([MapStream(small, 0, (0, 0))], TaskConfig(candidate_source="frontier"))
    assert task.image_size == (40, 40)
    rng = np.random.default_rng(0)
    names = []
    for _ in range(4):
        task.reset(rng)
        names.append(task.world.map.name)
    assert len(set(names)) == 4 and all(n.startswith("stream_") for n in names)
    half = MapStreamConfig(share=0.5, size_range=(30, 40))
    task = ExplorationTask([str(MAPS / "train"), MapStream(half, 0, (0, 0))], TaskConfig(candidate_source="frontier"))
    picked = [task.next_map(rng).name for _ in range(40)]
    generated = sum(n.startswith("stream_") for n in picked)
    assert 10 <= generated <= 30 and task.stream.drawn == generated


def test_team_and_single_robot_envs_take_the_stream():
    from envs.multi_robot import MultiRobotExplorationEnv
    from envs.torchrl_env import ExplorationEnv

    small = MapStreamConfig(share=1.0, size_range=(30, 40))
    team = MultiRobotExplorationEnv(MapStream(small, 0, (0, 0)), TaskConfig(robots=2, candidate_source="frontier",
                                                                             max_steps=4))
    shapes = []
    for seed in range(3):
        obs, _ = team.reset(seed=seed)
        shapes.append(team.task.world.map.shape)
        assert obs["robot_0"]["image"].shape == (5, 40, 40)
        while team.agents:
            obs, *_ = team.step({a: int(np.flatnonzero(obs[a]["action_mask"])[0]) for a in team.agents})
    assert team.task.stream.drawn == 3
    env = ExplorationEnv(MapStream(small, 1, (0, 0)), TaskConfig(candidate_source="frontier", max_steps=3), seed=0)
    rollout = env.rollout(8, break_when_any_done=False)
    assert rollout.get("image").shape[-2:] == (40, 40) and env.task.stream.drawn >= 2


# ------------------------------------------------------------------ command line
def test_training_on_the_stream_from_the_command_line_is_reproducible(tmp_path):
    """Two runs of the CLI with the same seed, one worker in step with the learner: the same
    weights bit for bit."""
    import torch

    from lags_rl.checkpoint import load_checkpoint
    from lags_rl.train import main

    argv = ["--config", "configs/lags_pointer_stream.yaml", "--quiet", "map_stream.size_range=[30, 44]",
            "env.image_size=null", "env.max_steps=6", "env.sensor_radius=6", "env.sensor_beams=120",
            "env.max_candidates=6", "model.hidden=16", "collector.frames_per_batch=8", "optim.total_frames=24",
            f"logger.log_dir={tmp_path}"]
    weights = []
    for name in ("a", "b"):
        assert main(argv + [f"logger.run_name={name}"]) == 0
        checkpoint = load_checkpoint(tmp_path / name / "checkpoint.pt")
        weights.append(checkpoint["model"])
    stored = checkpoint["config"]
    assert stored["maps"] == [] and stored["map_stream"]["share"] == 1.0
    assert stored["env"]["image_size"] == [44, 44]  # the largest map the stream draws
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])

    # the stream-trained policy evaluates on a given map with given starts (its config had refused fixed starts)
    from lags_rl.evaluate import main as evaluate

    out = tmp_path / "eval"
    assert evaluate(["--methods", f"nf,pointer:checkpoint={tmp_path / 'a' / 'checkpoint.pt'}", "--maps",
                     "maps/test/gen_60x80_s1_0.png", "--episodes", "1", "--seed", "0", "--no-figures", "--quiet",
                     "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all("error" not in row for row in rows)


def test_the_figure_command_draws_the_stream(tmp_path):
    from lags_rl.plots import main

    out = tmp_path / "stream.png"
    assert main(["maps-stream", "--seed", "0", "--count", "4", "--cols", "2", "--size-range", "30", "60",
                 "--out", str(out)]) == 0
    from PIL import Image

    with Image.open(out) as img:
        assert img.width > 100 and img.height > 100
    assert main(["maps-stream", "--count", "0", "--out", str(out)]) == 1
    assert (REPO / "docs" / "img" / "map_stream.png").is_file()


def test_a_team_trains_on_the_stream_with_two_worker_processes(tmp_path):
    """The team env in two collector processes, each on its own lane of the stream."""
    from lags_rl.train import train

    config = load_config(None, [
        "maps=[]", "map_stream.share=1", "map_stream.size_range=[30, 40]", "env.robots=2", "env.max_steps=8",
        "env.sensor_radius=6", "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6",
        "model.kind=candidate", "model.hidden=16", "collector.frames_per_batch=8", "collector.workers=2",
        "optim.total_frames=32", f"logger.log_dir={tmp_path}", "logger.run_name=team", "logger.eval_every=0",
        "logger.image_every=0",
    ])
    from lags_rl.config import resolve_paths

    result = train(resolve_paths(config), progress=False)
    assert result["status"] == "finished" and result["updates"] == 4 and result["frames"] >= 32


def test_the_envs_on_the_stream_pass_the_conformance_suites():
    """Same seed, same rollout (the map included), the libraries' own checkers, bad actions."""
    import gymnasium as gym

    from envs.gym_env import ENV_ID
    from envs.multi_robot import MultiRobotExplorationEnv
    from envs.testing import check_gym_env, check_parallel_env, check_torchrl_env
    from envs.torchrl_env import ExplorationEnv

    def stream():
        return MapStream(MapStreamConfig(share=1.0, size_range=(30, 50)), 0, (0, 0))

    config = TaskConfig(max_candidates=5, max_steps=6, sensor_radius=4, sensor_beams=90)
    check_gym_env(lambda: gym.make(ENV_ID, maps=stream(), config=config))
    check_torchrl_env(lambda: ExplorationEnv([str(MAPS / "train"), stream()], config))
    team = TaskConfig(robots=2, max_candidates=5, max_steps=6, sensor_radius=4, sensor_beams=90)
    check_parallel_env(lambda **kw: MultiRobotExplorationEnv(stream(), team, **kw))
