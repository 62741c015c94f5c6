"""The Ray backend: training through torchrl's RayCollector on a local Ray with 2 CPUs,
a worker killed mid-run, resumes with either backend, and ``evaluate --backend ray``.

The tests share one local Ray (started once, 2 CPUs, no dashboard) and run in file order: the
first run's checkpoint is resumed by the next ones.
"""

from __future__ import annotations

import json
import os
import signal

import pytest

ray = pytest.importorskip("ray", reason='the Ray backend needs the extra: pip install -e ".[distributed]"')

from kit import write_training_maps  # noqa: E402
from lags_rl import evaluate as evaluate_module  # noqa: E402
from lags_rl import train as train_module  # noqa: E402
from lags_rl.checkpoint import load_checkpoint  # noqa: E402
from lags_rl.config import load_config  # noqa: E402

TIMING_FIELDS = ("decision_ms",)  # the only fields of episodes.jsonl that depend on the machine's speed


@pytest.fixture(scope="module")
def local_ray():
    if ray.is_initialized():
        pytest.skip("Ray is already initialised in this process")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("ray")
    write_training_maps(path)
    return path


def ray_config(folder, *overrides):
    return load_config(None, [
        f"maps=[{folder / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=2", "optim.total_frames=48",
        f"logger.log_dir={folder / 'runs'}", "logger.run_name=ray", "logger.eval_every=0",
        "logger.image_every=0", "logger.checkpoint_every=2", "collector.backend=ray", "collector.ray.max_restarts=1",
        *overrides,
    ])


def kill_worker_after(monkeypatch, update_number: int, worker: int = 1) -> None:
    """SIGKILL worker ``worker``'s Ray actor process right after the learner's ``update_number``-th
    update of the run (counted from 1 in this process)."""
    made, real_make, real_update = [], train_module.make_collector, train_module.update
    updates = []

    def capture(*args, **kwargs):
        made.append(real_make(*args, **kwargs))
        return made[-1]

    def update_then_kill(learner, batch, max_grad_norm, frames=0):
        out = real_update(learner, batch, max_grad_norm, frames)
        updates.append(1)
        if len(updates) == update_number:
            from ray._private import state

            actor = made[0].actors[worker]
            os.kill(state.actors(actor._actor_id.hex())["Pid"], signal.SIGKILL)
        return out

    monkeypatch.setattr(train_module, "make_collector", capture)
    monkeypatch.setattr(train_module, "update", update_then_kill)


def scalars(run_dir, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir)).Reload()
    return [e.value for e in events.Scalars(tag)] if tag in events.Tags()["scalars"] else []


def test_a_killed_worker_is_restarted_and_the_run_completes(local_ray, folder, monkeypatch, capsys):
    kill_worker_after(monkeypatch, 2)
    result = train_module.train(ray_config(folder), progress=False)
    assert result["status"] == "finished" and result["frames"] >= 48
    err = capsys.readouterr().err
    assert "worker 1 on b.png: its Ray actor died" in err and "restart 1 of collector.ray.max_restarts=1" in err
    run_dir = folder / "runs" / "ray"
    restarts = scalars(run_dir, "train/worker_restarts")
    assert restarts[0] == 0 and restarts[-1] == 1  # logged at every update
    state = load_checkpoint(run_dir / "checkpoint.pt")
    assert state["counters"]["frames"] == result["frames"] and state["config"]["collector"]["backend"] == "ray"


def test_past_max_restarts_the_resumed_run_stops_naming_the_worker_and_saves(local_ray, folder, monkeypatch, capsys):
    checkpoint = folder / "runs" / "ray" / "checkpoint.pt"
    before = load_checkpoint(checkpoint)["counters"]
    kill_worker_after(monkeypatch, 2)
    code = train_module.main(["--resume", str(checkpoint), "--quiet", "optim.total_frames=400",
                              "collector.ray.max_restarts=0"])
    err = capsys.readouterr().err
    assert code == 1
    assert "a collector worker died: worker 1 on b.png (its Ray actor died" in err
    # the first run's restart is stored in the checkpoint's counters and counts here: none is left
    assert before["worker_restarts"] == 1
    assert "restarts used: 1 of collector.ray.max_restarts=0" in err and f"--resume {checkpoint}" in err
    after = load_checkpoint(checkpoint)  # the resumed run went on from the checkpoint, and saved
    assert after["counters"]["updates"] >= before["updates"] + 2
    assert after["scheduler"]["last_epoch"] == after["counters"]["updates"]


def test_workers_that_hang_stop_the_run_in_one_line_with_a_checkpoint(local_ray, folder, monkeypatch, capsys):
    """SIGSTOP both worker processes: Ray still counts them alive, no batch comes; after 4 x
    collector.ray.timeout_s (the floor of 120 s for silence lowered here) the run stops and saves."""
    from ray._private import state

    from lags_rl import distributed

    monkeypatch.setattr(distributed, "SILENT_MIN_S", 0.0)  # starting keeps its floor: CI may be loaded
    made, real_make, real_update, stopped = [], train_module.make_collector, train_module.update, []

    def capture(*args, **kwargs):
        made.append(real_make(*args, **kwargs))
        return made[-1]

    def update_then_freeze(learner, batch, max_grad_norm, frames=0):
        out = real_update(learner, batch, max_grad_norm, frames)
        if not stopped:
            stopped.extend(state.actors(a._actor_id.hex())["Pid"] for a in made[0].actors)
            for pid in stopped:
                os.kill(pid, signal.SIGSTOP)
        return out

    monkeypatch.setattr(train_module, "make_collector", capture)
    monkeypatch.setattr(train_module, "update", update_then_freeze)
    config = ray_config(folder, "logger.run_name=hang", "optim.total_frames=400", "collector.ray.timeout_s=4")
    try:
        with pytest.raises(train_module.TrainingError) as error:
            train_module.train(config, progress=False)
    finally:
        for pid in stopped:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    message = str(error.value)
    assert message.startswith("collector.backend=ray: none of the 2 workers delivered a batch for 16 s"), message
    checkpoint = folder / "runs" / "hang" / "checkpoint.pt"
    assert f"saved {checkpoint}" in message and load_checkpoint(checkpoint)["counters"]["updates"] >= 1


def test_a_ray_checkpoint_resumes_with_the_process_backend(folder, capsys):
    checkpoint = folder / "runs" / "ray" / "checkpoint.pt"
    before = load_checkpoint(checkpoint)["counters"]
    code = train_module.main(["--resume", str(checkpoint), "--quiet", f"optim.total_frames={before['frames'] + 16}",
                              "collector.backend=process", "collector.workers=1"])
    assert code == 0, capsys.readouterr().err[-2000:]
    after = load_checkpoint(checkpoint)
    assert after["counters"]["frames"] == before["frames"] + 16 and after["counters"]["updates"] == before["updates"] + 2
    assert after["config"]["collector"]["backend"] == "process"


def test_evaluate_on_ray_writes_the_same_episodes_as_the_process_backend(local_ray, folder):
    maps = [str(folder / "maps" / "a.png"), str(folder / "maps" / "b.png")]
    checkpoint = folder / "runs" / "ray" / "checkpoint.pt"
    assert checkpoint.is_file(), "the first test of this file trains the checkpoint: run the whole file"
    rows = {}
    for backend, workers in (("process", "1"), ("ray", "2")):
        out = folder / f"eval_{backend}"
        code = evaluate_module.main([
            "--methods", "nf,lags", "--checkpoint", str(checkpoint), "--maps", *maps, "--episodes", "2",
            "--seed", "3", "--sensor-radius", "6", "--sensor-beams", "120", "--max-steps", "6", "--workers", workers,
            "--backend", backend, "--out", str(out), "--quiet", "--no-figures",
        ])
        assert code == 0
        lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
        rows[backend] = [{k: v for k, v in row.items() if k not in TIMING_FIELDS} for row in lines]
    assert len(rows["ray"]) == 8 and rows["ray"] == rows["process"]  # same rows, same order


def test_more_workers_than_a_local_ray_can_place_is_an_error_at_load_time(folder, monkeypatch):
    """Ray would wait forever for CPUs it does not have: a local Ray's are checked when the
    config is read (a cluster's when the trainer connects)."""
    from lags_rl.config import ConfigError, load_train_config

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    with pytest.raises(ConfigError, match=r"collector.ray.num_cpus: 3 workers x 1 CPUs need 3, this machine "
                                          r"\(a local Ray\) has 2"):
        load_train_config(None, [f"maps=[{folder / 'maps'}]", "collector.backend=ray", "collector.workers=3"])
    config = load_train_config(None, [f"maps=[{folder / 'maps'}]", "collector.backend=ray", "collector.workers=3",
                                      "collector.ray.num_cpus=0.5"])
    assert config.collector.ray.num_cpus == 0.5
    assert load_train_config(None, [f"maps=[{folder / 'maps'}]", "collector.backend=ray", "collector.workers=3",
                                    "collector.ray.address=auto"]).collector.ray.address == "auto"


@pytest.mark.parametrize("override, message", [
    ("collector.ray.min_workers=0", "collector.ray.min_workers: must be >= 1, got 0"),
    ("collector.ray.timeout_s=0", "collector.ray.timeout_s: must be > 0, got 0"),
    ("collector.ray.min_workers=3", "collector.ray.min_workers: 3 is more than the run's 2 workers"),
])
def test_bad_min_workers_and_timeouts_are_errors_at_load_time(folder, override, message):
    from lags_rl.config import ConfigError, load_train_config

    with pytest.raises(ConfigError, match=message):
        load_train_config(None, [f"maps=[{folder / 'maps'}]", "collector.backend=ray", "collector.workers=2",
                                 "collector.ray.num_cpus=0.5", override])
