"""Typed YAML configs with key=value overrides; unknown keys and bad values are errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from lags_rl.config import ConfigError, TrainConfig, load_config, load_train_config
from lags_rl.dataclass_tree import dump_config


def test_defaults_and_overrides():
    config = load_config(None, ["optim.lr=3e-4", "maps=[a, b]", "collector.workers=2", "env.candidate_source=bo",
                                "env.candidate_options={n_bo: 30}"])
    assert isinstance(config, TrainConfig)
    assert config.optim.lr == 3e-4 and isinstance(config.optim.lr, float)
    assert config.maps == ["a", "b"] and config.collector.workers == 2
    assert config.env.candidate_options == {"n_bo": 30}
    assert load_config(None).loss.gamma == 0.99  # paper Table 2


def test_yaml_file_round_trip(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("optim:\n  lr: 0.001\nlogger:\n  run_name: test\nseed: 3\n")
    config = load_config(path, ["seed=4"])
    assert config.optim.lr == 0.001 and config.logger.run_name == "test" and config.seed == 4
    again = tmp_path / "again.yaml"
    again.write_text(dump_config(config))
    assert load_config(again) == config


@pytest.mark.parametrize(
    "override, message",
    [
        ("optim.lrr=1", "unknown config key 'optim.lrr'"),
        ("nope.x=1", "unknown config key 'nope'"),
        ("optim.lr=abc", "optim.lr: expected float"),
        ("seed=1.5", "seed: expected int"),
        ("maps=3", "maps: expected a list"),
        ("env.image_size=[10]", "env.image_size: expected a list of 2 values"),
        ("sampler.source=bo", "unknown config key 'sampler'"),
        ("env.maps=[a]", "unknown config key 'env.maps'; renamed to 'maps'"),
        ("optim=3", "optim: expected a mapping"),
        ("collector.workers=two", "collector.workers"),
        ("novalue", "expected key=value"),
        ("maps='[maps/train]", "override .*: the value of 'maps' is not valid YAML"),
        ("env.candidate_plane=colour", "env.candidate_plane: expected one of binary, gain"),
        # checked when the config is read, not inside a worker
        ("collector.frames_per_batch=0", "collector.frames_per_batch: must be >= 1, got 0"),
        ("optim.lr=0", "optim.lr: must be > 0"),
        ("collector.workers=-1", "collector.workers: must be >= 1, or null for one per map"),
        ("collector.workers=0", "collector.workers: must be >= 1, or null for one per map"),
        ("env.max_steps=0", "env.max_steps: must be >= 1"),
        ("env.candidate_source=foo", "env.candidate_source: expected one of bo, dense, frontier, lattice, got 'foo'"),
        ("env.candidate_options={nope: 1}", "env.candidate_options: frontier: .*unexpected keyword argument 'nope'"),
        ("logger.run_name=a/b", "logger.run_name: must be a folder name"),
        ("loss.gamma=1.5", "loss.gamma: must be in"),
        ("collector.backend=mpi", "collector.backend: must be one of process, ray, got 'mpi'"),
        ("collector.ray.num_cpus=0", "collector.ray.num_cpus: must be > 0, got 0"),
        ("collector.ray.max_restarts=-1", "collector.ray.max_restarts: must be >= 0, got -1"),
        ("collector.ray.address=' '", "collector.ray.address: must be null"),
        ("collector.ray.port=1", "unknown config key 'collector.ray.port'"),
    ],
)
def test_bad_keys_and_values_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        load_config(None, [override])


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="missing.yaml: no such config file"):
        load_config(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("optim: [unclosed\n")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        load_config(broken)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("optim:\n  betas: 1\n")
    with pytest.raises(ConfigError, match="wrong.yaml: unknown config key 'optim.betas'"):
        load_config(wrong)


REPO_CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", REPO_CONFIGS, ids=lambda p: p.name)
def test_repo_configs_load_and_their_maps_exist(path):
    from lags_rl.collect import worker_map_sources

    config = load_train_config(path)  # map paths relative to the repo resolve from any working directory
    assignment = worker_map_sources(config)  # every worker has maps, or its map stream
    assert assignment and all(assignment)
    if path.name == "lags_sizes_gain.yaml":  # 3 workers share the 3 + 4 maps, each gets a larger one
        assert len(assignment) == 3 and sum(map(len, assignment)) == 7
        assert all(any("train_sizes" in m for m in maps) for maps in assignment)


def _leaves(data, prefix=""):
    for key, value in data.items():
        if isinstance(value, dict) and value:
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.parametrize("path", REPO_CONFIGS, ids=lambda p: p.name)
def test_repo_configs_list_only_what_differs_from_the_defaults(path):
    import yaml

    from lags_rl.dataclass_tree import to_dict

    defaults = dict(_leaves(to_dict(TrainConfig())))
    listed = dict(_leaves(yaml.safe_load(path.read_text())))
    same = [key for key, value in listed.items() if defaults.get(key) == value]
    assert not same, f"{path.name} repeats defaults: {same}"


def test_one_config_tree_holds_the_task_and_rule_dataclasses():
    from envs.task import TaskConfig
    from lags_rl.agent import LagsScoring as RuleScoring
    from lags_rl.config import LagsScoring

    config = TrainConfig()
    assert type(config.env) is TaskConfig and type(config.scoring) is RuleScoring is LagsScoring
    assert config.env.max_steps == TaskConfig().max_steps  # one default per setting


def test_every_config_field_is_documented():
    import dataclasses
    import typing

    from lags_rl.dataclass_tree import field_docs

    missing, stack, seen = [], [TrainConfig], set()
    while stack:
        cls = stack.pop()
        seen.add(cls)
        docs = field_docs(cls)
        missing += [f"{cls.__name__}.{f.name}" for f in dataclasses.fields(cls) if f.name not in docs]
        stack += [t for t in typing.get_type_hints(cls).values() if dataclasses.is_dataclass(t) and t not in seen]
    assert len(seen) == 11  # TrainConfig, its nine sections and collector.ray
    assert not missing, f"fields without documentation: {missing}"


def test_show_config_prints_every_setting_with_its_documentation(capsys):
    from lags_rl.train import main

    assert main(["--config", "configs/gs.yaml", "--show-config", "optim.lr=3e-4"]) == 0
    shown = capsys.readouterr().out
    assert "use_local: false  # False: global score only (the GS baseline)" in shown
    assert "lr: 0.0003  # initial learning rate (Table 2)" in shown
    assert "candidate_source: frontier  # where candidates come from" in shown
    assert "max_steps: 60  # decisions before the episode is truncated" in shown


def test_load_train_config_resolves_paths_once_and_names_a_missing_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the bundled maps are found from any working directory
    config = load_train_config("configs/lags.yaml")
    assert all(Path(p).is_absolute() and Path(p).exists() for p in config.maps + config.logger.eval_maps)
    with pytest.raises(ConfigError, match=r"logger.eval_maps\[0\]: maps/nonexistent: no such file or folder"):
        load_train_config("configs/lags.yaml", ["logger.eval_maps=[maps/nonexistent]"])
    with pytest.raises(ConfigError, match=r"maps\[1\]: nope: no such file or folder"):
        load_train_config(None, ["maps=[maps/train, nope]"])
    sized = load_train_config(None, ["maps=[maps/train]"])  # image_size None: the largest training map
    assert sized.env.image_size == (60, 80)
    with pytest.raises(ConfigError, match=r"env.image_size: the network \(Table 3\) needs at least 20x20, got \[10, 10\]"):
        load_train_config(None, ["env.image_size=[10, 10]"])


def test_the_ray_backend_without_ray_is_one_line_naming_the_extra(monkeypatch):
    """collector.backend=ray fails when a training config is loaded if Ray is missing; the
    config itself (e.g. a checkpoint's, for evaluation) still loads."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ConfigError) as info:
        load_train_config(None, ["collector.backend=ray"])
    assert str(info.value) == 'collector.backend=ray needs Ray, which is not installed: pip install -e ".[distributed]"'
    assert load_config(None, ["collector.backend=ray"]).collector.backend == "ray"
    assert load_train_config(None, []).collector.backend == "process"  # the default is unchanged


def test_a_version_1_checkpoint_config_upgrades_to_the_same_config():
    """The layout stored by checkpoints before the unified tree (env/sampler/model mirrors)."""
    from lags_rl.config import config_from_dict

    old = {
        "env": {"maps": ["maps/train"], "image_size": [96, 96], "max_steps": 60, "sensor_radius": 20.0,
                "sensor_beams": 720, "rho": 0.95, "path_weight": 0.1, "candidate_plane": "gain"},
        "sampler": {"source": "bo", "options": {}, "max_candidates": 25},
        "model": {"hidden": 256, "eta": 0.75, "use_local": False, "gain_high": 0.7, "gain_low": 0.02, "min_clearance": 1},
        "seed": 0,
    }
    config = config_from_dict(old)
    assert config.maps == ["maps/train"] and config.env.candidate_source == "bo"
    assert config.collector.backend == "process" and config.collector.ray.address is None  # stored before the Ray backend existed
    assert config.env.image_size == (96, 96) and config.env.candidate_plane == "gain"
    assert config.scoring.use_local is False and config.model.hidden == 256


def test_a_bundled_checkpoint_to_start_from_resolves_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # configs/lags_pointer_ppo.yaml starts from checkpoints/lags_pointer_attention.pt
    config = load_train_config(REPO_CONFIGS[0].parent / "lags_pointer_ppo.yaml")
    assert Path(config.model.init_from).is_absolute() and Path(config.model.init_from).is_file()
    assert Path(config.model.init_from).name == "lags_pointer_attention.pt"
    missing = load_train_config(None, ["model.init_from=nowhere.pt", "env.image_size=[40, 40]"])
    assert missing.model.init_from == "nowhere.pt"  # left for the run to report, where it is read
