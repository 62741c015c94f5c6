"""Benchmark groups of training: throughput with 1-3 workers, the candidate pointer's
decisions per second and where its time goes, and the Ray backend against processes."""

from __future__ import annotations

import sys
import tempfile
import time

from envs import GridMap

from .registry import Record, benchmark, time_ms


def throughput_record(config, name: str, maps: str) -> Record:
    """Train ``config`` once and record its frames per second (after the workers are up) and the
    learner's busy share."""
    from lags_rl.train import train

    start = time.perf_counter()
    result = train(config, progress=False)
    return {"name": name, "map": maps, "runs": 1, "median_ms": 1e3 / result["frames_per_s"],
            "frames_per_s": round(result["frames_per_s"], 2), "learner_busy": round(result["learner_busy"], 3),
            "frames": result["frames"], "wall_s": round(time.perf_counter() - start, 1)}


@benchmark("train")
def bench_train(maps: list[GridMap], quick: bool) -> list[Record]:
    """Training throughput with 1, 2 and 3 asynchronous workers (BO candidates, embedded
    training maps): frames/s after the workers are up, and the learner's busy share."""
    from lags_rl.config import load_train_config
    from lags_rl.train import DEFAULT_CONFIG

    frames = 150 if quick else 900
    out: list[Record] = []
    with tempfile.TemporaryDirectory() as folder:
        for workers in (1, 2, 3):
            config = load_train_config(DEFAULT_CONFIG, [
                f"collector.workers={workers}", f"optim.total_frames={frames}", f"logger.log_dir={folder}",
                f"logger.run_name=bench{workers}", "logger.eval_every=0", "logger.image_every=0",
                "logger.checkpoint_every=0",
            ])
            out.append(throughput_record(config, f"train_{workers}_workers", "maps/train"))
    return out


POINTER_CONFIG = "configs/lags_pointer.yaml"


def pointer_overrides(folder: str, name: str, frames: int, workers: int, source: str) -> list[str]:
    """The shipped pointer config (``configs/lags_pointer.yaml``) for a short benchmark run."""
    return [f"collector.workers={workers}", f"optim.total_frames={frames}", f"env.candidate_source={source}",
            f"logger.log_dir={folder}", f"logger.run_name={name}", "logger.eval_every=0",
            "logger.image_every=0", "logger.checkpoint_every=0"]


# where the time of an in-process pointer run goes: (share, file path suffix, function name), by the
# cumulative time of the outermost such frame; collecting = env steps + the policy's forward passes
PROFILE_SHARES = (
    ("candidates", "envs/task.py", "_refresh_candidates"),
    ("env_step", "lags_rl/team_env.py", "_step"),
    ("collecting", "torchrl/collectors/_single.py", "rollout"),
    ("learner_update", "lags_rl/learner.py", "update"),
)


def profile_shares(stats) -> dict[str, float]:
    """Cumulative seconds of each :data:`PROFILE_SHARES` entry in a ``pstats.Stats``."""
    out = {name: 0.0 for name, _, _ in PROFILE_SHARES}
    for (filename, _line, function), (_cc, _nc, _tt, cumulative, _callers) in stats.stats.items():
        path = filename.replace("\\", "/")
        for name, suffix, wanted in PROFILE_SHARES:
            if function == wanted and path.endswith(suffix):
                out[name] = max(out[name], cumulative)
    return out


@benchmark("train_pointer")
def bench_train_pointer(maps: list[GridMap], quick: bool) -> list[Record]:
    """Training throughput of the candidate pointer (``configs/lags_pointer.yaml``): decisions
    (frames) per second with 1 worker (in-process) and 2 asynchronous workers, on frontier and on
    lattice candidates, after the workers are up; then one profiled in-process run per source,
    splitting its wall time into candidates, the env step (candidates included), the policy's
    forward passes while collecting and the learner's updates; one update on a fixed batch
    (:func:`update_record`); and how much two busy processes get done at once against one
    (:func:`two_processes_record`), which bounds what the second worker can add."""
    import cProfile
    import pstats

    from envs.resources import data_path
    from lags_rl.config import load_train_config
    from lags_rl.train import train

    frames = 512 if quick else 3072
    out: list[Record] = []
    config_path = data_path(*POINTER_CONFIG.split("/"))
    with tempfile.TemporaryDirectory() as folder:
        for source in ("frontier", "lattice"):
            for workers in (1, 2):
                name = f"{source}_{workers}w"
                config = load_train_config(config_path, pointer_overrides(folder, name, frames, workers, source))
                out.append(throughput_record(config, f"pointer_{name}", "maps/train+train_sizes"))
            name = f"{source}_profiled"
            config = load_train_config(config_path, pointer_overrides(folder, name, frames // 2, 1, source))
            profiler = cProfile.Profile()
            start = time.perf_counter()
            profiler.enable()
            result = train(config, progress=False)
            profiler.disable()
            wall = time.perf_counter() - start
            shares = profile_shares(pstats.Stats(profiler))
            out.append({
                "name": f"pointer_{name}", "map": "maps/train+train_sizes", "runs": 1,
                "median_ms": 1e3 * wall / max(result["frames"], 1), "wall_s": round(wall, 1),
                "frames": result["frames"], **{f"{k}_share": round(v / wall, 3) for k, v in shares.items()},
            })
        config = load_train_config(config_path, pointer_overrides(folder, "update", frames, 1, "frontier"))
        out.append(update_record(config, 3 if quick else 10))
    out.append(two_processes_record(1 if quick else 3))
    return out


def update_record(config, runs: int) -> Record:
    """One learner update of ``config`` on one collected batch (a fresh policy's first
    ``collector.frames_per_batch`` decisions): the median ms of the whole update and of its
    advantage estimate, over ``runs`` updates of the same batch."""
    import torch

    from lags_rl.collect import env_factory, training_maps
    from lags_rl.learner import build_learner, update

    learner = build_learner(config)
    env = env_factory(config)(training_maps(config), config, seed=0)
    with torch.no_grad():
        batch = env.rollout(config.collector.frames_per_batch, learner.policy, break_when_any_done=False)
    env.close()

    def advantage():
        with torch.no_grad():
            learner.advantage(batch.clone())

    return {"name": "pointer_update", "map": "maps/train+train_sizes", "runs": runs,
            "median_ms": round(time_ms(lambda: update(learner, batch.clone(), 1.0), runs), 1),
            "advantage_ms": round(time_ms(advantage, runs), 1), "frames": int(batch.numel())}


def _busy_work(barrier, results) -> None:
    """A fixed single-threaded load (matrix products and a Python loop) started at ``barrier``;
    puts its wall seconds on ``results``."""
    import numpy as np

    barrier.wait()
    start = time.perf_counter()
    a = np.random.default_rng(0).random((300, 300))
    for _ in range(300):
        a @ a
    total = 0
    for i in range(3_000_000):
        total += i
    results.put(time.perf_counter() - start)


def _busy_processes(count: int) -> float:
    """The slowest of ``count`` processes running :func:`_busy_work` at the same time (seconds)."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    barrier, results = context.Barrier(count), context.Queue()
    processes = [context.Process(target=_busy_work, args=(barrier, results)) for _ in range(count)]
    for process in processes:
        process.start()
    seconds = [results.get() for _ in processes]
    for process in processes:
        process.join()
    return max(seconds)


def two_processes_record(runs: int) -> Record:
    """How much two busy processes get done side by side against one alone (``speedup``: 2 on
    two full cores, less where they share a physical core or a CPU quota): the same fixed load
    (:func:`_busy_work`, one BLAS thread) in one process, then in two started together; medians
    of ``runs``. It bounds what a second collector worker can add."""
    import statistics

    from lags_rl.threads import single_threaded

    single_threaded()  # the children inherit one BLAS thread
    alone = statistics.median(_busy_processes(1) for _ in range(runs))
    pair = statistics.median(_busy_processes(2) for _ in range(runs))
    return {"name": "two_processes", "map": "-", "runs": runs, "median_ms": round(1e3 * alone, 1),
            "pair_ms": round(1e3 * pair, 1), "speedup": round(2 * alone / pair, 2)}


def policy_and_batch_bytes(config) -> dict[str, int]:
    """What the Ray backend moves for ``config``: one worker's batch (a real ``T``-step rollout's
    TensorDict, ``TensorDict.bytes()``) and one weight sync (the policy's parameters and buffers,
    what each weight send puts in Ray's object store)."""
    import torch
    from tensordict import TensorDict

    from envs import find_maps
    from lags_rl.collect import env_factory
    from lags_rl.learner import acting_policy, build_learner

    learner = build_learner(config)
    policy = acting_policy(learner.agent, config)
    env = env_factory(config)([str(find_maps(config.maps)[0])], config, seed=0)
    with torch.no_grad():
        batch = env.rollout(config.collector.frames_per_batch, policy, break_when_any_done=False)
    env.close()
    return {"bytes_per_batch": int(batch.bytes()), "bytes_per_weight_sync": int(TensorDict.from_module(policy).bytes())}


def compare_backends(overrides: list[str], frames: int, workers: int = 2) -> list[Record]:
    """One training run per backend (process, then ray on a local Ray with ``workers`` CPUs and no
    dashboard), ``workers`` workers, ``frames`` frames, the default config plus ``overrides``:
    frames/s after the workers are up, the learner's busy share, and the Ray overhead per batch:
    how much longer one worker's batch takes end to end on Ray (``workers * T`` / frames/s of
    each backend, the difference; negative: Ray is faster), beside the bytes each batch and
    weight sync moves."""
    import ray

    from lags_rl.config import load_train_config
    from lags_rl.train import DEFAULT_CONFIG, train

    out: list[Record] = []
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as folder:
        for backend in ("process", "ray"):
            config = load_train_config(DEFAULT_CONFIG, [
                f"collector.workers={workers}", f"optim.total_frames={frames}", f"logger.log_dir={folder}",
                f"logger.run_name=bench_{backend}", "logger.eval_every=0", "logger.image_every=0",
                "logger.checkpoint_every=0", f"collector.backend={backend}", *overrides,
            ])
            sizes = sizes or policy_and_batch_bytes(config)
            if backend == "ray":
                ray.init(num_cpus=workers, include_dashboard=False, logging_level="warning")
            start = time.perf_counter()
            try:
                result = train(config, progress=False)
            finally:
                if backend == "ray":
                    ray.shutdown()
            out.append({
                "name": f"train_{backend}", "map": "maps/train", "runs": 1, "backend": backend, "workers": workers,
                "median_ms": 1e3 / result["frames_per_s"], "frames_per_s": round(result["frames_per_s"], 2),
                "learner_busy": round(result["learner_busy"], 3), "frames": result["frames"],
                "batch_ms": round(1e3 * workers * config.collector.frames_per_batch / result["frames_per_s"], 1),
                "wall_s": round(time.perf_counter() - start, 1), **sizes,
            })
    process, on_ray = out
    on_ray["overhead_per_batch_ms"] = round(on_ray["batch_ms"] - process["batch_ms"], 1)
    return out


@benchmark("train_ray")
def bench_train_ray(maps: list[GridMap], quick: bool) -> list[Record]:
    """The Ray backend (``collector.backend=ray``) against the process backend in the same run:
    2 workers, BO candidates on the embedded training maps, a local Ray with 2 CPUs. Per backend:
    frames/s, the learner's busy share (``learner_busy``; on Ray the weight sync to the worker
    that delivered happens in the next request, not in the learner's share), one worker's batch
    time (``batch_ms``); on Ray also ``overhead_per_batch_ms``, and both carry the bytes of a
    batch and of a weight sync (:func:`policy_and_batch_bytes`). Needs the ``distributed`` extra."""
    from lags_rl.config import ray_missing

    missing = ray_missing("the train_ray benchmark")
    if missing:
        print(f"train_ray: skipped: {missing}", file=sys.stderr)
        return []
    return compare_backends([], 150 if quick else 900)
