"""Smoke training: a tiny map, a few rollouts, two asynchronous workers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict.nn import InteractionType, set_interaction_type as set_exploration_type
from torchrl.modules import set_recurrent_mode

from envs import GridMap
from kit import write_training_maps
from lags_rl.config import load_config
from lags_rl.team_env import make_team_env
from lags_rl.models import ActorHead
from lags_rl.checkpoint import CheckpointError, export_checkpoint, load_checkpoint
from lags_rl.collect import make_collector
from lags_rl.learner import acting_policy, build_learner, explained_variance, update
from lags_rl.loss import with_trunk
from lags_rl.train import train
from lags_rl.learner import save as save_checkpoint


@pytest.fixture()
def tiny_config(tmp_path):
    write_training_maps(tmp_path)
    return load_config(None, [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=2", "optim.total_frames=32",
        f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=smoke", "logger.eval_every=0",
        "logger.image_every=2", "logger.checkpoint_every=2",
    ])


def collect_batch(config, learner, steps=16, seed=0):
    """A [steps] batch as a collector gathers it: sampled actions (InteractionType.RANDOM; a bare
    ``env.rollout`` would take the policy's deterministic action), episodes reset as they end."""
    env = make_team_env(config.maps[0], config, seed=seed)
    with torch.no_grad(), set_exploration_type(InteractionType.RANDOM):
        return env.rollout(steps, acting_policy(learner.agent, config), break_when_any_done=False)


def test_loss_decreases_on_a_fixed_batch(tiny_config):
    tiny_config.optim.lr = 3e-3  # a few steps on one batch must show it
    tiny_config.optim.total_frames = 100_000  # no decay within the test
    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner)
    c1, c0 = batch.get(("params", "omega", "concentration1")), batch.get(("params", "omega", "concentration0"))
    assert (batch.get(("action", "omega")) != c1 / (c1 + c0)).all()  # sampled, not the deterministic Beta mean
    first = update(learner, batch.clone(), max_grad_norm=40.0)
    for _ in range(60):
        last = update(learner, batch.clone(), max_grad_norm=40.0)
    assert last["loss_critic"] < 0.7 * first["loss_critic"]
    assert np.isfinite(last["loss_objective"]) and last["grad_norm"] > 0


def test_new_weights_reach_the_workers(tiny_config):
    tiny_config.optim.total_frames = 1000
    learner = build_learner(tiny_config)
    collector = make_collector(tiny_config, acting_policy(learner.agent, tiny_config))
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
    from lags_rl.learner import TrainingError

    tiny_config.optim.total_frames = 10_000
    made, real_make, real_update = [], train_module.make_collector, train_module.update

    def capture(*args, **kwargs):
        made.append(real_make(*args, **kwargs))
        return made[-1]

    def update_then_kill(learner, batch, max_grad_norm, frames=0):
        out = real_update(learner, batch, max_grad_norm, frames)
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
    from lags_rl.learner import TrainingError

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

    from lags_rl.dataclass_tree import to_dict

    tiny_config.optim.total_frames = 100_000
    tiny_config.logger.checkpoint_every = 0  # only the final save writes a checkpoint
    tiny_config.logger.progress_every_s = 0.01  # stderr is a pipe: a progress line at every update
    config_file = tmp_path / "run.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(tiny_config)))
    # a job started in the background inherits SIGINT ignored (and Python then keeps ignoring it):
    # give the run the default handlers a terminal's Ctrl-C meets
    restore = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)]  # noqa: E731
    proc = subprocess.Popen([sys.executable, "-m", "lags_rl.train", "--config", str(config_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=restore)
    seen = b""
    while b"updates=2" not in seen:  # the progress lines show the run is under way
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
    from lags_rl.learner import TrainingError

    run_dir = tmp_path / "runs" / "smoke"
    tiny_config.collector.workers = 1  # in-process: the guard is before any worker starts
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
    from lags_rl.learner import TrainingError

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


def test_a_time_limit_stops_the_run_after_an_update_and_saves_it(tiny_config):
    tiny_config.collector.workers = 1
    tiny_config.time_limit_minutes = 1e-9  # passed by the first update
    result = train(tiny_config, progress=False)
    assert result["status"] == "time limit reached" and result["updates"] == 1
    assert load_checkpoint(result["checkpoint"])["counters"]["updates"] == 1


def test_the_throughput_counts_from_the_first_batch():
    """frames/s and the learner's share cover the run after its first batch arrived (window: 10 s
    in, 100 frames counted, 1 s of learning then); the first update, the run so far."""
    from lags_rl.train import throughput

    later = throughput(now=20.0, frames=300, learner_s=3.0, window=(10.0, 100, 1.0), started=0.0, frames_at_start=0)
    assert later == pytest.approx({"frames_per_s": 20.0, "learner_busy": 0.2})
    first = throughput(now=20.0, frames=100, learner_s=3.0, window=(10.0, 100, 1.0), started=0.0, frames_at_start=0)
    assert first == pytest.approx({"frames_per_s": 5.0, "learner_busy": 0.15})


def test_starting_the_workers_does_not_lower_the_reported_throughput(tiny_config, monkeypatch):
    """A collector that takes 3 s to start: the run's frames/s leaves that out. The frames after the
    first batch, at that rate, take no longer than the run's wall time without the 3 s (counted
    from the start, the rate would put about 3/4 of the 3 s back in)."""
    import time

    import lags_rl.train as train_module

    real = train_module.make_collector

    def slow_to_start(*args, **kwargs):
        time.sleep(3.0)
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, "make_collector", slow_to_start)
    tiny_config.collector.workers = 1
    start = time.perf_counter()
    result = train(tiny_config, progress=False)
    wall = time.perf_counter() - start
    assert result["updates"] == 4
    after_first = result["frames"] - tiny_config.collector.frames_per_batch
    assert after_first / result["frames_per_s"] <= wall - 3.0


# ------------------------------------------------------------------------ synchronous workers, masked omega
def _advantages(learner, batch):
    with torch.no_grad(), set_recurrent_mode(True):
        learner.advantage(batch)
    return batch


def _mid_episode_window(batch, length):
    """``length`` steps that start and end inside an episode (the LSTM starts from a stored, non-zero
    state; GAE must not bootstrap from the next row) with an episode boundary inside, as a worker's
    batch usually is."""
    init, done = batch.get("is_init").reshape(-1), batch.get(("next", "done")).reshape(-1)
    for start in range(len(batch) - length + 1):
        if not init[start] and not done[start + length - 1] and done[start:start + length - 1].any():
            return batch[start:start + length]
    raise AssertionError("no such window in the rollout")


def test_a_stacked_batch_gets_the_advantages_and_loss_of_its_rows(tiny_config):
    """collector.sync gives [workers, T]: the recurrent GAE and the LSTM (recurrent mode) must
    treat each row as its own sequence, resets inside a row included."""
    tiny_config.loss.normalize_advantage = "none"
    learner = build_learner(tiny_config)
    rows = [_mid_episode_window(collect_batch(tiny_config, learner, steps=40, seed=seed), 16) for seed in (0, 1)]
    stacked = torch.stack([row.clone() for row in rows], 0)
    assert stacked.shape == (2, 16)
    _advantages(learner, stacked)
    for i, row in enumerate(rows):
        _advantages(learner, row)
        for key in ("advantage", "value_target", "state_value"):
            torch.testing.assert_close(stacked.get(key)[i], row.get(key), rtol=1e-5, atol=1e-6)
    both = learner.loss(with_trunk(learner.agent, stacked)[0])
    alone = [learner.loss(with_trunk(learner.agent, row)[0]) for row in rows]
    for key in ("loss_objective", "loss_critic", "loss_entropy"):  # means over 2 x 16 and over 16
        torch.testing.assert_close(both[key], (alone[0][key] + alone[1][key]) / 2, rtol=1e-5, atol=1e-6)

    tiny_config.loss.normalize_advantage = "batch"  # standardised over the combined batch, not per row
    normalised = _advantages(build_learner(tiny_config), torch.stack([row.clone() for row in rows], 0))
    raw = stacked.get("advantage")
    torch.testing.assert_close(normalised.get("advantage"), (raw - raw.mean()) / raw.std(), rtol=1e-5, atol=1e-6)


def test_sync_workers_deliver_one_on_policy_batch_of_every_worker(tiny_config):
    """collector.sync: [workers, T] batches, each collected with the weights of the last update
    (policy lag 0), the schedule counted in those batches; the loop trains on them."""
    tiny_config.collector.sync = True
    tiny_config.optim.total_frames = 1000
    learner = build_learner(tiny_config)
    assert learner.total_updates == math.ceil(1000 / (2 * 8))
    collector = make_collector(tiny_config, acting_policy(learner.agent, tiny_config))
    try:
        batches = iter(collector)
        first = next(batches)
        assert first.shape == (2, 8)
        assert first.get(("collector", "traj_ids"))[0, 0] != first.get(("collector", "traj_ids"))[1, 0]
        stats = update(learner, first, max_grad_norm=40.0)
        assert abs(stats["log_ratio"]) < 1e-5  # collected with the weights being trained
        head = next(m for m in learner.agent.modules() if isinstance(m, ActorHead))
        with torch.no_grad():
            head.linear.weight.mul_(3.0)  # a large change, as a big step would make
        collector.update_policy_weights_()
        second = next(batches)
        assert abs(update(learner, second, max_grad_norm=40.0)["log_ratio"]) < 1e-5  # every row has the new weights
    finally:
        collector.shutdown()


def test_sync_training_counts_worker_by_time_batches_and_is_reproducible(tiny_config):
    """Two workers in step: 16 frames an update; the same seed gives the same weights bit for bit
    (the workers' sampling is seeded; asynchronous runs cannot be)."""
    tiny_config.collector.sync = True
    weights = []
    for name in ("a", "b"):
        tiny_config.logger.run_name = name
        result = train(tiny_config, progress=False)
        assert result["status"] == "finished" and result["frames"] == 32 and result["updates"] == 2
        weights.append(load_checkpoint(result["checkpoint"])["model"])
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_omega_matters_is_exact_on_random_candidate_sets():
    """omega_changes_choice against the rule itself on a fine omega grid, with ties and both scorings."""
    from lags_rl.agent import LagsScoring, fused_scores, omega_changes_choice, select_action

    rng = np.random.default_rng(12)
    grid = np.linspace(0.0, 1.0, 20001)
    changes = 0
    for trial in range(300):
        k = int(rng.integers(1, 8))
        coarse = trial % 2 == 0  # few distinct values: many exact ties and shared crossing points
        obs = {
            "candidate_mask": rng.random(k) < 0.85,
            "candidate_mi": np.round(rng.random(k) * 4) if coarse else rng.random(k) * 10,
            "candidate_distance": np.round(rng.random(k) * 3) + 1 if coarse else rng.random(k) * 20 + 1,
            "candidate_clearance": rng.integers(0, 4, k).astype(float),
        }
        scoring = LagsScoring(use_local=bool(trial % 3))
        valid = np.flatnonzero(obs["candidate_mask"])
        winners = np.full(len(grid), len(obs["candidate_mask"]))  # select_action of every grid omega, at once
        if len(valid):
            scores = fused_scores(grid[:, None], *(obs[key][valid] for key in ("candidate_mi", "candidate_distance",
                                                                              "candidate_clearance")), 10.0, scoring)
            winners = valid[np.argmax(scores, axis=1)]
        for w in rng.choice(len(grid), 5):  # the vectorised grid is the rule itself
            assert winners[w] == select_action(obs, grid[w], False, 10.0, scoring)
        brute = len(set(winners.tolist())) > 1
        assert omega_changes_choice(obs, 10.0, scoring) == brute, (trial, obs)
        changes += brute
    assert 50 < changes < 250  # both outcomes are exercised


def test_the_decision_rule_records_whether_omega_mattered(tiny_config):
    """omega_matters (written with the decision, by the head after the actor): False on a stop,
    else whether omega can change the candidate of robot 0's table; the env's action is the
    candidate the rule picks for (omega, stop)."""
    from tensordict import TensorDict

    from lags_rl.agent import omega_changes_choice, select_action
    from lags_rl.lags_head import TABLE, decision_head

    env = make_team_env(tiny_config.maps[0], tiny_config, seed=0)
    head = decision_head(tiny_config)
    max_gain = float(env.base_env._env.task.sensor.max_gain)
    assert head.max_gain == max_gain
    td = env.reset()
    seen = set()
    for step in range(12):
        obs = {key: td.get(("robot", "observation", key))[0].numpy() for key in TABLE}
        expected_free = omega_changes_choice(obs, max_gain, tiny_config.scoring)
        stop = step == 11
        td.set("action", TensorDict({"omega": torch.tensor([0.3]), "stop": torch.tensor([float(stop)])}, []))
        td = head(td)
        assert bool(td.get("omega_matters")) == (expected_free and not stop)
        assert td.get(("robot", "action")).tolist() == [select_action(obs, 0.3, stop, max_gain, tiny_config.scoring)]
        seen.add(bool(td.get("omega_matters")))
        td = env.step(td)
        if td.get(("next", "done")).any():
            break
        td = td.get("next").clone()
    assert seen == {True, False}


def test_masked_omega_gets_no_gradient_where_it_did_not_matter(tiny_config):
    tiny_config.loss.mask_omega = True
    learner = build_learner(tiny_config)
    batch = _advantages(learner, collect_batch(tiny_config, learner, steps=16))
    head = next(m for m in learner.agent.modules() if isinstance(m, ActorHead))

    def objective(matters):
        data = batch.clone()
        data.set("omega_matters", matters.reshape(16, 1))
        learner.agent.zero_grad(set_to_none=True)
        loss = learner.loss(with_trunk(learner.agent, data)[0])["loss_objective"]
        loss.backward()
        return loss.detach(), head.linear.weight.grad.clone(), head.linear.bias.grad.clone()

    none = torch.zeros(16, dtype=torch.bool)
    loss_none, weight_grad, bias_grad = objective(none)
    assert (weight_grad[:2] == 0).all() and (bias_grad[:2] == 0).all()  # omega's concentrations: nothing
    assert weight_grad[2].abs().sum() > 0  # the stop head still learns
    one = none.clone()
    one[5] = True
    loss_one, weight_grad, _ = objective(one)
    assert weight_grad[:2].abs().sum() > 0
    dist = learner.loss.actor_network.get_dist(batch.select(*learner.loss.actor_network.in_keys).copy())
    log_p_omega = dist.dists[("action", "omega")].log_prob(batch.get(("action", "omega")))[5, 0]
    torch.testing.assert_close(loss_one - loss_none, -(batch.get("advantage")[5, 0] * log_p_omega).detach() / 16)
    every = objective(torch.ones(16, dtype=torch.bool))[0]
    tiny_config.loss.mask_omega = False  # unmasked: torchrl's joint log-prob, the same value when omega always matters
    unmasked = build_learner(tiny_config)
    torch.testing.assert_close(unmasked.loss(with_trunk(unmasked.agent, batch.clone())[0])["loss_objective"], every)


def test_update_logs_each_head_entropy_and_the_policy_lag(tiny_config):
    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner, steps=8)
    fresh = update(learner, batch.clone(), max_grad_norm=40.0)
    assert fresh["entropy"] == pytest.approx(fresh["entropy_omega"] + fresh["entropy_stop"], abs=1e-5)
    assert abs(fresh["log_ratio"]) < 1e-5  # the first update: collected with these weights
    stale = batch.clone()
    stale.set(("action", "omega_log_prob"), stale.get(("action", "omega_log_prob")) + 0.25)
    learner = build_learner(tiny_config)  # the same seed: the same weights as at collection
    assert update(learner, stale, max_grad_norm=40.0)["log_ratio"] == pytest.approx(-0.25, abs=1e-5)


def test_explained_variance_is_one_for_a_perfect_critic_zero_for_the_mean_and_nan_without_spread():
    targets = torch.tensor([1.0, -2.0, 0.5, 3.0])
    assert explained_variance(targets, targets) == pytest.approx(1.0)
    assert explained_variance(torch.full((4,), float(targets.mean())), targets) == pytest.approx(0.0)
    assert explained_variance(-targets, targets) < 0  # worse than the mean
    noisy = targets + torch.tensor([0.5, -0.5, 0.5, -0.5])
    expected = 1 - np.var((targets - noisy).numpy()) / np.var(targets.numpy())
    assert explained_variance(noisy.reshape(2, 2, 1), targets.reshape(2, 2, 1)) == pytest.approx(expected)
    assert np.isnan(explained_variance(torch.zeros(3), torch.ones(3)))


def test_an_lags_update_reports_the_critics_explained_variance(tiny_config):
    learner = build_learner(tiny_config)
    batch = collect_batch(tiny_config, learner, steps=8)
    stats = update(learner, batch, max_grad_norm=40.0)  # the advantages are written into batch
    assert stats["explained_variance"] == pytest.approx(explained_variance(batch["state_value"], batch["value_target"]))


def test_stop_bias_sets_a_fresh_networks_stop_logit(tiny_config):
    head = next(m for m in build_learner(tiny_config).agent.modules() if isinstance(m, ActorHead))
    assert head.linear.bias[2] == -3.0  # the default: the shipped checkpoints' training
    tiny_config.model.stop_bias = -5.0
    head = next(m for m in build_learner(tiny_config).agent.modules() if isinstance(m, ActorHead))
    assert head.linear.bias[2] == -5.0


def test_deterministic_evaluation_takes_the_beta_mean_and_the_bernoulli_mode(tiny_config):
    """What lags_rl.models and lags_rl.rollout document (the Beta's mode is not used)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type as set_type

    learner = build_learner(tiny_config)
    env = make_team_env(tiny_config.maps[0], tiny_config, seed=0)
    with torch.no_grad(), set_type(ExplorationType.DETERMINISTIC):
        td = learner.agent.get_policy_operator()(env.reset())
    c1, c0 = td.get(("params", "omega", "concentration1")), td.get(("params", "omega", "concentration0"))
    torch.testing.assert_close(td.get(("action", "omega")), c1 / (c1 + c0))
    assert not torch.allclose(td.get(("action", "omega")), (c1 - 1) / (c1 + c0 - 2))
    p_stop = torch.sigmoid(td.get(("params", "stop", "logits")))
    assert td.get(("action", "stop")).item() == float(p_stop.item() > 0.5)


@pytest.mark.parametrize("overrides, message", [
    (["loss.normalize_advantage=running"], "loss.normalize_advantage: must be one of batch, none, got 'running'"),
    (["loss.mask_omega=true", "model.kind=candidate", "logger.eval_every=0"],
     "loss.mask_omega: only model.kind=lags has an omega head"),
    (["collector.sync=true", "collector.backend=ray"], "collector.sync: needs backend=process"),
    (["env.end_at_rho=true"], "env.end_at_rho: trains the candidate pointer"),
    (["env.end_at_rho=true", "model.kind=candidate", "logger.eval_every=0", "loss.stop_label_coef=0.5"],
     "env.end_at_rho: the stop is masked"),
])
def test_training_setup_settings_are_checked_when_read(overrides, message):
    from lags_rl.config import ConfigError

    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides)


# ------------------------------------------------------------------------- --resume: one line, nothing written
def _resumable(tiny_config, tmp_path):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, build_learner(tiny_config), tiny_config, {"updates": 1, "frames": 8, "episodes": 0})
    return path


@pytest.mark.parametrize("override, changed", [
    ("model.hidden=64", "model.hidden=64 (the checkpoint has 32)"),
    ("env.image_size=[96, 96]", "env.image_size=[96, 96] (the checkpoint has [40, 40])"),
    ("model.kind=candidate", "model.kind=candidate (the checkpoint has lags)"),
])
def test_resume_with_an_override_that_changes_the_network_is_one_line_before_anything_is_written(
        tiny_config, tmp_path, capsys, override, changed):
    """Not load_state_dict's many-line RuntimeError after the run folder was prepared: one line
    naming the file, the override and the first tensor that differs, from main() and from train()."""
    from lags_rl.config import load_train_config
    from lags_rl.train import main

    checkpoint = _resumable(tiny_config, tmp_path)
    assert main(["--quiet", "--resume", str(checkpoint), override]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"error: {checkpoint}: its weights do not fit the network of {changed}: ")
    assert err.endswith("a resumed run keeps its network: drop the override")
    assert not (tmp_path / "runs").exists()
    config = load_train_config(None, [override], stored=load_checkpoint(checkpoint)["config"])
    with pytest.raises(CheckpointError, match=f"{checkpoint}: its weights do not fit"):
        train(config, resume=str(checkpoint), progress=False)
    assert not (tmp_path / "runs").exists()


def test_resume_refuses_an_explicit_config(tiny_config, tmp_path, capsys):
    """--config beside --resume was silently ignored (the checkpoint's config is used): refused;
    the default --config is not 'given', so --resume alone still works."""
    from lags_rl.train import main

    checkpoint = _resumable(tiny_config, tmp_path)
    other = tmp_path / "other.yaml"
    other.write_text("optim:\n  lr: 0.001\n")
    assert main(["--quiet", "--resume", str(checkpoint), "--config", str(other), "optim.lr=3e-4"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (f"error: --config {other}: a resumed run uses the config stored in {checkpoint}; drop --config "
                   f"and give any changes as key=value overrides")
    assert not (tmp_path / "runs").exists()
    assert main(["--resume", str(checkpoint), "--show-config", "optim.lr=3e-4"]) == 0
    shown = capsys.readouterr().out
    assert "model:" in shown and "hidden: 32" in shown and "lr: 0.0003" in shown


def test_an_override_typo_with_resume_names_the_key_and_leaves_no_yaml_behind(tiny_config, tmp_path, capsys,
                                                                              monkeypatch):
    import tempfile

    from lags_rl.train import main

    checkpoint = _resumable(tiny_config, tmp_path)
    work, scratch = tmp_path / "cwd", tmp_path / "tmp"
    work.mkdir(), scratch.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    yaml_files = lambda: sorted(p for d in (work, scratch, tmp_path, Path(tempfile.gettempdir()))  # noqa: E731
                                for p in d.glob("*.y*ml"))
    before = yaml_files()
    assert main(["--quiet", "--resume", str(checkpoint), "modl.hidden=3"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: override 'modl.hidden=3': unknown config key 'modl' (known under the top level: ")
    assert ".yaml" not in err
    assert yaml_files() == before
    assert not (tmp_path / "runs").exists()
