"""Typed YAML configs with key=value overrides; unknown keys and bad values are errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from lags_rl.config import ConfigError, TrainConfig, dump_config, load_config


def test_defaults_and_overrides():
    config = load_config(None, ["optim.lr=3e-4", "env.maps=[a, b]", "collector.workers=2", "sampler.options={n_bo: 30}"])
    assert isinstance(config, TrainConfig)
    assert config.optim.lr == 3e-4 and isinstance(config.optim.lr, float)
    assert config.env.maps == ["a", "b"] and config.collector.workers == 2
    assert config.sampler.options == {"n_bo": 30}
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
        ("env.maps=3", "env.maps: expected a list"),
        ("optim=3", "optim: expected a mapping"),
        ("collector.workers=two", "collector.workers"),
        ("novalue", "expected key=value"),
        ("env.candidate_plane=colour", "env.candidate_plane: expected one of binary, gain"),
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
    from lags_rl.train import worker_maps

    config = load_config(path)  # map paths relative to the repo resolve from any working directory
    assignment = worker_maps(config)
    assert assignment and all(assignment)
    if path.name == "lags_sizes_gain.yaml":  # 3 workers share the 3 + 4 maps, each gets a larger one
        assert len(assignment) == 3 and sum(map(len, assignment)) == 7
        assert all(any("train_sizes" in m for m in maps) for maps in assignment)
