"""Smoke training: a tiny map, a few rollouts, two asynchronous workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs import GridMap
from lags_rl.config import load_config
from lags_rl.lags_env import make_env
from lags_rl.models import ActorHead
from lags_rl.checkpoint import CheckpointError, export_checkpoint, load_checkpoint
from lags_rl.train import build_learner, make_collector, train, update
from lags_rl.train import save as save_checkpoint


@pytest.fixture()
def tiny_config(tmp_path):
    occ = np.ones((20, 30), dtype=bool)
    occ[1:19, 1:14] = False
    occ[1:19, 15:29] = False
    occ[8:12, 14] = False
    for name in ("a", "b"):
        GridMap.from_array(occ, name=name).to_png(tmp_path / "maps" / f"{name}.png")
    return load_config(None, [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=2", "optim.total_frames=32",
        f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=smoke", "logger.eval_every=0",
        "logger.image_every=2", "logger.checkpoint_every=2",
    ])


def collect_batch(config, learner, steps=16):
    env = make_env(config.maps[0], config, seed=0)
    with torch.no_grad():
        return env.rollout(steps, learner.agent.get_policy_operator(), break_when_any_done=False)


def test_loss_decreases_on_a_fixed_batch(tiny_config):
    tiny_config.optim.lr = 3e-3  # a few steps on one batch must show it
    tiny_config.optim.total_frames = 100_000  # no decay within the test
    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner)
    first = update(learner, batch.clone(), max_grad_norm=40.0)
    for _ in range(60):
        last = update(learner, batch.clone(), max_grad_norm=40.0)
    assert last["loss_critic"] < 0.7 * first["loss_critic"]
    assert np.isfinite(last["loss_objective"]) and last["grad_norm"] > 0


def test_new_weights_reach_the_workers(tiny_config):
    tiny_config.optim.total_frames = 1000
    learner = build_learner(tiny_config)
    collector = make_collector(tiny_config, learner)
    try:
        batches = iter(collector)
        next(batches)
        head = next(m for m in learner.agent.modules() if isinstance(m, ActorHead))
        with torch.no_grad():
            head.linear.weight.zero_()
            head.linear.bias[2] = 20.0  # stop with probability ~1
        collector.update_policy_weights_()
        stops = []
        for _ in range(4):
            batch = next(batches)
            stops.append(batch.get(("action", "stop")).float().mean().item())
        assert max(stops[-2:]) == 1.0  # both workers now run the new weights
    finally:
        collector.shutdown()


def test_training_writes_events_and_checkpoints_and_resumes(tiny_config, tmp_path):
    result = train(tiny_config, progress=False)
    assert result["status"] == "finished" and result["frames"] >= 32 and result["updates"] >= 4
    run_dir = tmp_path / "runs" / "smoke"
    assert list(run_dir.rglob("events.out.tfevents*"))
    state = load_checkpoint(run_dir / "checkpoint.pt")
    assert state["counters"] == {k: result[k] for k in ("updates", "frames", "episodes")}
    assert state["config"]["collector"]["workers"] == 2
    tiny_config.optim.total_frames = 64
    resumed = train(tiny_config, resume=str(run_dir / "checkpoint.pt"), progress=False)
    assert resumed["updates"] == result["updates"] + (resumed["frames"] - result["frames"]) // 8
    assert resumed["frames"] >= 64 and resumed["updates"] > result["updates"]
    again = load_checkpoint(run_dir / "checkpoint.pt")
    assert again["scheduler"]["last_epoch"] == resumed["updates"]


def test_a_dead_worker_stops_training_with_its_map_and_a_checkpoint(tiny_config, tmp_path, monkeypatch):
    import os
    import signal

    import lags_rl.train as train_module
    from lags_rl.train import TrainingError

    tiny_config.optim.total_frames = 10_000
    made, real_make, real_update = [], train_module.make_collector, train_module.update

    def capture(*args, **kwargs):
        made.append(real_make(*args, **kwargs))
        return made[-1]

    def update_then_kill(learner, batch, max_grad_norm):
        out = real_update(learner, batch, max_grad_norm)
        if learner.scheduler.last_epoch == 2:  # after the second update, worker 1 crashes
            os.kill(made[0].procs[1].pid, signal.SIGKILL)
            made[0].procs[1].join(10)
        return out

    monkeypatch.setattr(train_module, "make_collector", capture)
    monkeypatch.setattr(train_module, "update", update_then_kill)
    with pytest.raises(TrainingError) as info:
        train(tiny_config, progress=False)
    message = str(info.value)
    assert "worker 1 on b.png" in message and f"exit code {-signal.SIGKILL}" in message
    checkpoint = tmp_path / "runs" / "smoke" / "checkpoint.pt"
    assert f"--resume {checkpoint}" in message
    state = load_checkpoint(checkpoint)  # the progress up to the failure is kept
    assert state["counters"]["updates"] >= 2 and state["scheduler"]["last_epoch"] == state["counters"]["updates"]


def test_bad_resume_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt: not a readable checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="missing.pt: no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_non_finite_loss_stops_with_a_message(tiny_config):
    from lags_rl.train import TrainingError

    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner, steps=8)
    batch.set(("next", "reward"), torch.full_like(batch.get(("next", "reward")), float("nan")))
    with pytest.raises(TrainingError, match="non-finite"):
        update(learner, batch, max_grad_norm=40.0)


def test_exported_checkpoint_evaluates_but_does_not_resume(tiny_config, tmp_path):
    from lags_rl.methods import EpisodeSettings, make_method

    learner = build_learner(tiny_config)
    full = tmp_path / "full.pt"
    save_checkpoint(full, learner, tiny_config, {"updates": 3, "frames": 24, "episodes": 1})
    small = tmp_path / "small.pt"
    export_checkpoint(full, small)
    assert small.stat().st_size < full.stat().st_size
    grid_map = GridMap.from_png(next((tmp_path / "maps").glob("*.png")))
    result = make_method("lags", checkpoint=str(small)).run(
        grid_map, (5, 5), EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=12), np.random.default_rng(0)
    )
    assert 0 < result.explored_rate <= 1 and result.steps >= 1
    with pytest.raises(CheckpointError, match="cannot be resumed"):
        train(tiny_config, resume=str(small), progress=False)


@pytest.mark.parametrize("learned_stop", [True, False])
def test_lags_method_can_ignore_the_learned_stop(tiny_config, tmp_path, learned_stop):
    """A policy that always stops ends at once; with learned_stop=False it explores on."""
    from lags_rl.methods import EpisodeSettings, make_method
    from lags_rl.models import ActorHead

    learner = build_learner(tiny_config)
    head = next(m for m in learner.agent.modules() if isinstance(m, ActorHead))
    with torch.no_grad():
        head.linear.weight[2].zero_()
        head.linear.bias[2].fill_(20.0)  # p(stop) = 1
    path = tmp_path / "always_stop.pt"
    save_checkpoint(path, learner, tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    grid_map = GridMap.from_png(next((tmp_path / "maps").glob("*.png")))
    result = make_method("lags", checkpoint=str(path), learned_stop=learned_stop).run(
        grid_map, (5, 5), EpisodeSettings(sensor_radius=6, sensor_beams=120, max_steps=12), np.random.default_rng(0)
    )
    if learned_stop:
        assert result.stop_reason == "terminal" and result.steps == 1
    else:
        assert result.stop_reason != "terminal" and result.steps > 1


def test_checkpoints_compared_in_one_evaluation(tiny_config, tmp_path):
    """``lags:checkpoint=A,lags:checkpoint=B``: two policies, two labelled sets of rows."""
    import json

    from lags_rl.evaluate import main
    from lags_rl.models import ActorHead

    paths = {}
    for name, bias in (("stops", 20.0), ("explores", -20.0)):
        learner = build_learner(tiny_config)
        head = next(m for m in learner.agent.modules() if isinstance(m, ActorHead))
        with torch.no_grad():
            head.linear.weight[2].zero_()
            head.linear.bias[2].fill_(bias)
        paths[name] = tmp_path / f"{name}.pt"
        save_checkpoint(paths[name], learner, tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    labels = [f"lags:checkpoint={paths['stops']}", f"lags:checkpoint={paths['explores']}"]
    argv = ["--methods", ",".join(labels), "--maps", str(tmp_path / "maps" / "a.png"), "--episodes", "2",
            "--out", str(tmp_path / "out"), "--quiet", "--workers", "1", "--no-figures", "--max-steps", "12"]
    assert main(argv) == 0
    rows = [json.loads(line) for line in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    by_label = {label: [r for r in rows if r["method"] == label] for label in labels}
    assert all(r["stop_reason"] == "terminal" and r["steps"] == 1 for r in by_label[labels[0]])
    assert len(by_label[labels[1]]) == 2 and all(r["stop_reason"] != "terminal" for r in by_label[labels[1]])
    assert main(["--methods", f"lags:checkpoint={tmp_path / 'nope.pt'}", "--maps", str(tmp_path / "maps"),
                 "--out", str(tmp_path / "bad"), "--quiet"]) == 2


def test_checkpoint_flag_serves_every_variant_of_its_method(tiny_config, tmp_path):
    """--checkpoint lags=PATH is used by lags and by lags:learned_stop=false alike."""
    from lags_rl.evaluate import build_parser, resolve

    path = tmp_path / "mine.pt"
    save_checkpoint(path, build_learner(tiny_config), tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    args = build_parser().parse_args(["--methods", "lags,lags:learned_stop=false", "--maps", str(tmp_path / "maps"),
                                      "--checkpoint", f"lags={path}", "--out", str(tmp_path / "out")])
    _, _, specs, _ = resolve(args)
    assert {label: options["checkpoint"] for label, (_, options) in specs.items()} == {
        "lags": str(path), "lags:learned_stop=false": str(path)}


def test_periodic_evaluation_equals_the_evaluate_command(tiny_config, tmp_path):
    """The eval/ curves in TensorBoard are summary_by_size.csv of ``python -m lags_rl.evaluate``
    for the same weights: same starts, same random numbers, same ratio of sums to NF."""
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from lags_rl.evaluate import main

    tiny_config.logger.eval_maps = [str(tmp_path / "maps")]
    tiny_config.logger.eval_every = 4  # the last of the 4 updates, whose weights the final checkpoint holds
    tiny_config.seed = 3
    result = train(tiny_config, progress=False)
    assert result["updates"] == 4
    events = EventAccumulator(str(tmp_path / "runs" / "smoke"))
    events.Reload()
    logged = {tag: events.Scalars(tag)[-1].value for tag in events.Tags()["scalars"] if tag.startswith("eval/")}
    assert logged, "no evaluation was logged"
    out = tmp_path / "evaluation"
    assert main(["--methods", "nf,lags", "--checkpoint", f"lags={result['checkpoint']}", "--maps", str(tmp_path / "maps"),
                 "--episodes", "2", "--seed", "3", "--sensor-radius", "6", "--sensor-beams", "120",
                 "--out", str(out), "--quiet", "--workers", "1", "--no-figures"]) == 0
    with open(out / "summary_by_size.csv") as fh:
        (row,) = [r for r in csv.DictReader(fh) if r["method"] == "lags"]
    for column, tag in (("path_length", "path_length"), ("explored_rate", "explored_rate"),
                        ("reached_95", "reached_95"), ("ratio_to_nf_95", "path_to_95_vs_nf")):
        if row[column] == "":
            assert f"eval/20x30/{tag}" not in logged
            continue
        assert logged[f"eval/20x30/{tag}"] == pytest.approx(float(row[column]), abs=1e-4), column
        assert logged[f"eval/{tag}"] == pytest.approx(float(row[column]), abs=1e-4), column  # one size: all = 20x30


@pytest.mark.parametrize("signame, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_saves_the_run_and_exits_non_zero(tiny_config, tmp_path, signame, code):
    """SIGTERM (timeout, schedulers, container stops) saves like Ctrl-C; both exit 128 + signal."""
    import signal
    import subprocess
    import sys

    import yaml

    from lags_rl.config import to_dict

    tiny_config.optim.total_frames = 100_000
    tiny_config.logger.checkpoint_every = 0  # only the final save writes a checkpoint
    config_file = tmp_path / "run.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(tiny_config)))
    # a job started in the background inherits SIGINT ignored (and Python then keeps ignoring it):
    # give the run the default handlers a terminal's Ctrl-C meets
    restore = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)]  # noqa: E731
    proc = subprocess.Popen([sys.executable, "-m", "lags_rl.train", "--config", str(config_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=restore)
    seen = b""
    while b"updates=2" not in seen:  # the progress bar shows the run is under way
        chunk = proc.stderr.read1(4096)
        assert chunk, f"training ended early: {seen.decode(errors='replace')[-2000:]}"
        seen += chunk
    proc.send_signal(getattr(signal, signame))
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == code, err.decode(errors="replace")[-2000:]
    assert b"--resume" in err
    state = load_checkpoint(tmp_path / "runs" / "smoke" / "checkpoint.pt")
    assert state["counters"]["updates"] >= 2


def test_a_new_run_never_replaces_an_earlier_one_silently(tiny_config, tmp_path):
    from lags_rl.train import TrainingError

    run_dir = tmp_path / "runs" / "smoke"
    train(tiny_config, progress=False)
    first = load_checkpoint(run_dir / "checkpoint.pt")
    with pytest.raises(TrainingError, match=r"already holds a run.*--resume .*checkpoint.pt.*--overwrite"):
        train(tiny_config, progress=False)
    assert load_checkpoint(run_dir / "checkpoint.pt")["counters"] == first["counters"]
    (run_dir / ".checkpoint.pt.x1y2.tmp").write_bytes(b"half a save")  # as a SIGKILL mid-save leaves it
    train(tiny_config, progress=False, overwrite=True)
    assert len(list(run_dir.glob("events.out.tfevents*"))) == 1  # one run on the TensorBoard page
    assert not list(run_dir.glob(".checkpoint.pt.*.tmp"))


def test_export_never_replaces_a_resumable_checkpoint(tiny_config, tmp_path):
    full = tmp_path / "full.pt"
    other = tmp_path / "other.pt"
    for path in (full, other):
        save_checkpoint(path, build_learner(tiny_config), tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    with pytest.raises(CheckpointError, match="onto itself"):
        export_checkpoint(full, full)
    with pytest.raises(CheckpointError, match="refusing to replace a resumable checkpoint"):
        export_checkpoint(full, other)
    assert load_checkpoint(full)["optimizer"] is not None and load_checkpoint(other)["optimizer"] is not None
    export_checkpoint(full, tmp_path / "small.pt")
    export_checkpoint(full, tmp_path / "small.pt")  # an exported copy may be exported again


def test_a_failing_periodic_evaluation_saves_first_and_names_itself(tiny_config, tmp_path, monkeypatch):
    from lags_rl.monitor import RunLogger
    from lags_rl.train import TrainingError

    def broken(self, counters, agent):
        raise FileNotFoundError("maps/gone.png")

    monkeypatch.setattr(RunLogger, "log_evaluation", broken)
    tiny_config.logger.eval_every, tiny_config.logger.checkpoint_every = 3, 2
    with pytest.raises(TrainingError, match=r"the periodic evaluation \(logger.eval_maps\) failed at update 3: "
                                            r"FileNotFoundError: maps/gone.png.*--resume"):
        train(tiny_config, progress=False)
    assert load_checkpoint(tmp_path / "runs" / "smoke" / "checkpoint.pt")["counters"]["updates"] == 3


class _Payload:
    def __reduce__(self):  # what a malicious pickle does: call something on load
        import os

        return (os.system, ("echo pwned > /dev/null",))


def test_a_checkpoint_that_holds_code_is_refused(tmp_path):
    bad = tmp_path / "evil.pt"
    torch.save({"model": {}, "optimizer": None, "scheduler": None, "counters": {}, "config": {}, "x": _Payload()}, bad)
    with pytest.raises(CheckpointError, match="evil.pt: not a readable checkpoint"):
        load_checkpoint(bad)


def test_a_full_training_checkpoint_loads_as_plain_data(tiny_config, tmp_path):
    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner, steps=8)
    update(learner, batch, max_grad_norm=40.0)  # the optimiser has state now
    save_checkpoint(tmp_path / "c.pt", learner, tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    state = load_checkpoint(tmp_path / "c.pt")
    assert state["optimizer"]["state"] and state["counters"]["updates"] == 1


def test_single_worker_training_is_reproducible_bit_for_bit(tiny_config, tmp_path):
    """collector.workers=1 runs in step with the learner: same seed, same weights; the seed matters."""
    tiny_config.collector.workers = 1
    weights = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        tiny_config.seed, tiny_config.logger.run_name = seed, name
        result = train(tiny_config, progress=False)
        weights.append(load_checkpoint(result["checkpoint"])["model"])
        assert result["updates"] == 4
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])
