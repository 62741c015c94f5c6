"""The Ray backend on a cluster whose nodes come and go: a two-node ``ray.cluster_utils.Cluster``
on this machine (one CPU per node, so two workers sit one on each node), a node removed while a
worker runs on it, an address nothing listens on.

The cluster is started once for the file; each test that removes a node adds its own first.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

ray = pytest.importorskip("ray", reason='the Ray backend needs the extra: pip install -e ".[distributed]"')
from ray.cluster_utils import Cluster  # noqa: E402

import yaml  # noqa: E402

from kit import write_training_maps  # noqa: E402
from lags_rl import evaluate as evaluate_module  # noqa: E402
from lags_rl import train as train_module  # noqa: E402
from lags_rl.checkpoint import load_checkpoint  # noqa: E402
from lags_rl.config import load_config  # noqa: E402
from lags_rl.dataclass_tree import to_dict  # noqa: E402

TIMING_FIELDS = ("decision_ms",)
pytestmark = pytest.mark.slow  # about 2-3 minutes on two shared cores


@pytest.fixture(scope="module")
def cluster():
    if ray.is_initialized():
        pytest.skip("Ray is already initialised in this process")
    # Ray declares a node dead after 5 missed health checks 3 s apart (15 s) by default; checks every
    # 0.5 s keep the file short (docs/ray.md reports the times with the defaults)
    fast = {"health_check_period_ms": 500, "health_check_failure_threshold": 3}
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False, "_system_config": fast})
    ray.init(address=c.address, logging_level="warning")
    yield c
    ray.shutdown()
    c.shutdown()


@pytest.fixture()
def worker_node(cluster):
    """A second node with one CPU, removed at the end if the test did not."""
    node = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    deadline = time.monotonic() + 60
    while ray.cluster_resources().get("CPU", 0) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    yield node
    if node in cluster.worker_nodes:
        cluster.remove_node(node, allow_graceful=False)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("cluster")
    write_training_maps(path)
    return path


def overrides(folder, run_name, *more):
    return [
        f"maps=[{folder / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=2", f"logger.log_dir={folder / 'runs'}",
        f"logger.run_name={run_name}", "logger.eval_every=0", "logger.image_every=0", "logger.checkpoint_every=0",
        "logger.progress_every_s=0.01", "collector.backend=ray", *more,  # a pipe: a progress line at every update
    ]


def remove_and_wait_until_dead(cluster, node, timeout_s: float = 60.0) -> None:
    """Remove ``node`` and wait until Ray's control store has declared it dead, so the run cannot
    finish its frames on the other worker before the loss is seen (a quiet machine is fast)."""
    cluster.remove_node(node, allow_graceful=False)
    deadline = time.monotonic() + timeout_s
    while any(n["NodeID"] == node.node_id and n["Alive"] for n in ray.nodes()):
        assert time.monotonic() < deadline, f"node {node.node_id} still alive {timeout_s} s after its removal"
        time.sleep(0.1)


def after_updates(monkeypatch, actions: dict[int, object]) -> None:
    """Call ``actions[n]()`` right after the learner's ``n``-th update of the run."""
    real_update, updates = train_module.update, []

    def update_then_act(learner, batch, max_grad_norm, frames=0):
        out = real_update(learner, batch, max_grad_norm, frames)
        updates.append(1)
        if len(updates) in actions:
            actions[len(updates)]()
        return out

    monkeypatch.setattr(train_module, "update", update_then_act)


def test_a_lost_node_leaves_the_run_going_on_the_other_and_it_grows_back(cluster, worker_node, folder, monkeypatch,
                                                                        capsys):
    from lags_rl import distributed

    monkeypatch.setattr(distributed, "REGROW_EVERY_S", 0.0)  # look for returning CPUs after every batch
    made, added, real_make = [], [], train_module.make_collector

    def capture(*args, **kwargs):
        made.append(real_make(*args, **kwargs))
        return made[-1]

    def add_a_node_once_shrunk():
        if not added and len(made[0].actors) == 1:  # the run goes on with the head's worker: CPUs come back
            added.append(cluster.add_node(num_cpus=1))

    monkeypatch.setattr(train_module, "make_collector", capture)
    after_updates(monkeypatch, {2: lambda: remove_and_wait_until_dead(cluster, worker_node),  # worker 1's node
                                **{n: add_a_node_once_shrunk for n in range(3, 12)}})
    config = load_config(None, overrides(folder, "shrink", "optim.total_frames=96", "collector.ray.max_restarts=2"))
    result = train_module.train(config, progress=False)
    err = capsys.readouterr().err
    assert result["status"] == "finished" and result["frames"] >= 96, err[-3000:]
    assert "its Ray actor died" in err and "restart 1 of collector.ray.max_restarts=2" in err, err[-3000:]
    assert "the cluster holds 1 of the 2 workers" in err  # went on with the worker the head holds
    assert "the cluster holds more than the 1 running workers again" in err  # and grew back
    assert "restart 2 of collector.ray.max_restarts=2" in err and "2 workers running again" in err
    state = load_checkpoint(folder / "runs" / "shrink" / "checkpoint.pt")
    assert state["counters"]["worker_restarts"] == 2 and state["counters"]["frames"] == result["frames"]
    for node in added:
        cluster.remove_node(node, allow_graceful=False)


def test_fewer_workers_than_min_workers_stops_in_one_line_with_a_checkpoint(cluster, worker_node, folder,
                                                                           monkeypatch, capsys):
    after_updates(monkeypatch, {2: lambda: cluster.remove_node(worker_node, allow_graceful=False)})
    config_file = folder / "min_workers.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(load_config(None, overrides(
        folder, "min_workers", "optim.total_frames=400", "collector.ray.min_workers=2",
        "collector.ray.timeout_s=5")))))
    code = train_module.main(["--config", str(config_file), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    checkpoint = folder / "runs" / "min_workers" / "checkpoint.pt"
    assert code == 1, err[-10:]
    assert err[-1].startswith("error: collector.backend=ray: the cluster holds 1 of the 2 workers"), err[-10:]
    assert "fewer than collector.ray.min_workers=2, for collector.ray.timeout_s=5 s" in err[-1]
    assert f"saved {checkpoint}, continue with --resume {checkpoint}" in err[-1]
    assert load_checkpoint(checkpoint)["counters"]["updates"] >= 2


def test_a_cluster_smaller_than_the_workers_is_reported_at_start_in_one_line(cluster, folder, capsys):
    """Only the head (1 CPU) for 2 workers: with min_workers=1 the run says so and trains with
    one; with min_workers=2 it fails in one line once timeout_s has passed."""
    assert len(cluster.worker_nodes) == 0
    config = load_config(None, overrides(folder, "small", "optim.total_frames=16"))
    assert train_module.train(config, progress=False)["status"] == "finished"
    err = [line for line in capsys.readouterr().err.splitlines() if "collector.backend=ray" in line]
    assert err == ["collector.backend=ray: the cluster holds 1 of the 2 workers (1 CPUs, collector.ray.num_cpus=1); "
                   "running with 1, the others start when CPUs join"]
    config_file = folder / "too_small.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(load_config(None, overrides(
        folder, "too_small", "collector.ray.min_workers=2", "collector.ray.timeout_s=1")))))
    tic = time.monotonic()
    assert train_module.main(["--config", str(config_file), "--quiet"]) == 1
    assert time.monotonic() - tic < 30
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: collector.backend=ray: the cluster holds 1 of the 2 workers (1 CPUs, "
                              "collector.ray.num_cpus=1), fewer than collector.ray.min_workers=2, for "
                              "collector.ray.timeout_s=1 s: add nodes"), err[-5:]


def test_sigterm_while_a_restart_waits_for_cpus_exits_within_10_s(cluster, worker_node, folder):
    config_file = folder / "blocked.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(load_config(None, overrides(
        folder, "blocked", "optim.total_frames=100000", "collector.ray.min_workers=2",
        "collector.ray.timeout_s=300", f"collector.ray.address={cluster.address}")))))
    restore = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)]  # noqa: E731
    proc = subprocess.Popen([sys.executable, "-m", "lags_rl.train", "--config", str(config_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, preexec_fn=restore)
    seen = b""
    try:
        for marker in (b"updates=2", b"waiting up to"):
            while marker not in seen:
                chunk = proc.stderr.read1(4096)
                assert chunk, f"training ended early (exit {proc.wait()}): {seen.decode(errors='replace')[-3000:]}"
                seen += chunk
            if marker == b"updates=2":
                cluster.remove_node(worker_node, allow_graceful=False)
        sent = time.monotonic()
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = (seen + err).decode(errors="replace")
    assert proc.returncode == 143, err[-3000:]
    print(f"exited {took:.1f} s after SIGTERM")  # shown with pytest -s
    assert took < 10, f"exited {took:.1f} s after SIGTERM"
    checkpoint = folder / "runs" / "blocked" / "checkpoint.pt"
    assert err.strip().splitlines()[-1].startswith(f"stopped by SIGTERM: saved {checkpoint} after ")
    assert "Traceback" not in err
    assert load_checkpoint(checkpoint)["counters"]["updates"] >= 2


def test_evaluation_with_a_node_lost_writes_the_episodes_of_the_process_backend(cluster, worker_node, folder):
    maps = [str(folder / "maps" / "a.png"), str(folder / "maps" / "b.png")]
    rows = {}
    for backend in ("process", "ray"):
        out = folder / f"eval_{backend}"
        remover = None
        if backend == "ray":  # remove the node once the first episodes are written: its tasks run again on the head
            def remove_after_first_rows(path=out / "episodes.jsonl"):
                while not (path.exists() and len(path.read_text().splitlines()) >= 2):
                    time.sleep(0.05)
                cluster.remove_node(worker_node, allow_graceful=False)

            remover = threading.Thread(target=remove_after_first_rows, daemon=True)
            remover.start()
        code = evaluate_module.main([
            "--methods", "nf,ls", "--maps", *maps, "--episodes", "4", "--seed", "3", "--sensor-radius", "6",
            "--sensor-beams", "120", "--max-steps", "8", "--workers", "2", "--backend", backend,
            *(["--ray-address", cluster.address] if backend == "ray" else []),
            "--out", str(out), "--quiet", "--no-figures",
        ])
        assert code == 0
        if remover is not None:
            remover.join(timeout=1)
            assert not remover.is_alive() and worker_node not in cluster.worker_nodes  # removed mid-run
        lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
        rows[backend] = [{k: v for k, v in row.items() if k not in TIMING_FIELDS} for row in lines]
    assert len(rows["ray"]) == 16 and rows["ray"] == rows["process"]


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_an_address_nothing_listens_on_fails_in_one_line_within_the_timeout(folder, command):
    args = ([sys.executable, "-m", "lags_rl.train", *overrides(folder, "nowhere", "collector.ray.address=127.0.0.1:1",
                                                               "collector.ray.timeout_s=5")]
            if command == "train" else
            [sys.executable, "-m", "lags_rl.evaluate", "--methods", "nf", "--maps", str(folder / "maps" / "a.png"),
             "--episodes", "1", "--backend", "ray", "--ray-address", "127.0.0.1:1", "--out", str(folder / "nowhere"),
             "--quiet", "--no-figures"])
    tic = time.monotonic()
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    took = time.monotonic() - tic
    err = [line for line in done.stderr.strip().splitlines() if line.startswith("error:")]
    assert done.returncode in (1, 2), done.stderr[-2000:]
    assert len(err) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    flag = "collector.ray.address" if command == "train" else "--ray-address"
    assert err[0].startswith(f"error: {flag}=127.0.0.1:1: no Ray cluster answers there within ")
    assert "ray start --head" in err[0]
    assert took < 60  # the imports and the one refused connection, not Ray's minutes of retries
