"""Running episodes: one episode of a method (:func:`run_episode`), and every job of an evaluation
in this process, a pool of worker processes or as Ray tasks (:func:`run_jobs`), the results in job
order as they finish. The backends give the same results (only timing fields such as
``decision_ms`` differ): a method's random draws come from :func:`~.jobs.method_rng`, never from
the process it runs in.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import signal
import sys
from typing import Any, Iterator

import numpy as np

from envs import GridMap, load_map
from lags_rl.episode import TEAM_METRICS
from lags_rl.methods import EpisodeSettings, is_team_method, make_method
from lags_rl.progress import Progress
from lags_rl.stopping import STOP_SIGNALS, stop_signals_blocked

from .jobs import EvaluationError, Job, method_rng
from .specs import MethodSpecs

_MAP_CACHE: dict[str, GridMap] = {}
_METHOD_CACHE: dict[tuple[str, int], Any] = {}  # (label, robots) -> the method
_WORKER_STATE: dict[str, Any] = {}


def run_episode(method, job: Job, grid_map: GridMap, settings: EpisodeSettings) -> dict[str, Any]:
    """One episode of ``method`` as ``job`` describes it: the ``episodes.jsonl`` row, and the
    targets, trace and driven cells for the figures. A team method (``run(grid_map, starts, ...)``)
    gets the list of start cells, one robot's ``[start]`` in a single-robot job; a single-robot
    method gets one cell, robot 0's in a team job of one."""
    rng = method_rng(job.seed, job.map_name, job.episode, job.method, job.common_random_numbers, job.robots)
    starts = [tuple(s) for s in job.starts] if job.robots else [tuple(job.start)]
    if job.robots:
        result = method.run(grid_map, starts if is_team_method(method) else starts[0], settings, rng)
        row = {"method": job.method, "map": job.map_name, "episode": job.episode, "robots": job.robots,
               "start": list(job.start), "starts": [list(s) for s in job.starts], "seed": job.seed,
               **result.metrics()}
    else:  # the record of a run without teams, as it always was (no team keys)
        result = method.run(grid_map, starts if is_team_method(method) else job.start, settings, rng)
        row = {"method": job.method, "map": job.map_name, "episode": job.episode, "start": list(job.start),
               "seed": job.seed, **{k: v for k, v in result.metrics().items() if k not in TEAM_METRICS}}
    out = {"row": row, "targets": [list(t) for t in result.targets], "trace": result.trace,
           "driven_cells": result.driven_cells.astype(np.int32)}
    if job.robots:
        out.update(robot_cells=[np.asarray(c).astype(np.int32) for c in result.robot_cells],
                   robot_targets=[[list(t) for t in ts] for ts in result.robot_targets],
                   time_trace=result.time_trace)
    return out


def _init_worker(method_options: MethodSpecs, settings: EpisodeSettings) -> None:
    from lags_rl.threads import single_threaded

    single_threaded()  # one process per core: more threads only fight each other
    _METHOD_CACHE.clear()  # a process that ran another evaluation before (in-process, a Ray worker)
    _MAP_CACHE.clear()
    _WORKER_STATE["options"] = method_options
    _WORKER_STATE["settings"] = settings


def _init_pool_worker(method_options: MethodSpecs, settings: EpisodeSettings) -> None:
    """:func:`_init_worker` in a pool process. A terminal's Ctrl-C goes to the whole foreground
    group: the worker ignores SIGINT and the evaluation stops the run. SIGTERM (``timeout``,
    Slurm, or the pool's own terminate) ends the worker through ``SystemExit``, so the locks it
    holds on the pool's queues are released on the way out (a worker killed holding one hangs the
    pool). The worker starts with both signals blocked (:func:`~lags_rl.stopping.stop_signals_blocked`):
    one that comes while it still imports waits for these handlers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    atexit.register(signal.signal, signal.SIGTERM, _exit_now_on_sigterm)  # runs first: atexit is last in, first out
    if hasattr(signal, "pthread_sigmask"):  # started with both blocked (a signal while importing is held, not a traceback)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    _init_worker(method_options, settings)


def _exit_on_sigterm(signum, frame) -> None:
    signal.signal(signal.SIGTERM, _exit_now_on_sigterm)  # exiting already: a second SIGTERM ends it at once
    raise SystemExit(128 + signum)


def _exit_now_on_sigterm(signum, frame) -> None:
    """SIGTERM once the worker is past its loop, in the exit handlers (Ray's ``shutdown``, which
    torchrl's import registered, imports modules): an exception raised there can leave an import
    lock held and the process hung, so the worker ends at once; it holds no lock of the pool."""
    os._exit(128 + signum)


def _failure(job: Job, what: str) -> dict[str, Any]:
    team = f", {job.robots} robots" if job.robots else ""
    return {"error": f"{job.method} on {job.map_name} (episode {job.episode}{team}): {what}"}


def _run_job(job: Job) -> dict[str, Any]:
    """Run one episode (in a worker process or in this one). A method that fails gives
    ``{"error": one line}`` instead of stopping the evaluation."""
    try:
        grid_map = _MAP_CACHE.get(job.map_path)
        if grid_map is None:
            grid_map = _MAP_CACHE[job.map_path] = load_map(job.map_path)
        method = _METHOD_CACHE.get((job.method, job.robots))
        if method is None:
            name, options = _WORKER_STATE["options"][job.method]
            method = _METHOD_CACHE[(job.method, job.robots)] = make_method(name, job.robots or 1, **options)
        return run_episode(method, job, grid_map, _WORKER_STATE["settings"])
    except Exception as exc:  # noqa: BLE001 - reported per method and map; the other episodes go on
        detail = str(exc).splitlines()[0] if str(exc) else ""
        return _failure(job, f"{type(exc).__name__}: {detail}")


def _run_ray_job(evaluation: str, job: Job, method_options: MethodSpecs, settings: EpisodeSettings,
                 grid_map: GridMap) -> dict[str, Any]:
    """:func:`_run_job` as a Ray task: the worker state a pool process gets from its initializer
    (set again when the task belongs to another ``evaluation``), the map sent as data."""
    if _WORKER_STATE.get("evaluation") != evaluation:
        _init_worker(method_options, settings)
        _WORKER_STATE["evaluation"] = evaluation
    _MAP_CACHE.setdefault(job.map_path, grid_map)
    return _run_job(job)


def _ray_results(jobs: list[Job], method_options: MethodSpecs, settings: EpisodeSettings, workers: int,
                 maps: dict[str, GridMap], ray_address: str | None) -> Iterator[dict[str, Any]]:
    """Every job as a Ray task of :func:`_run_ray_job` (one CPU each; a local Ray gets ``workers``
    CPUs), the results in job order as they finish. A task whose worker process died is retried
    by Ray; if it still fails, its result is ``{"error": ...}``."""
    import uuid

    import ray

    from lags_rl.distributed import RayUnavailable, init_ray, task_result

    try:
        owns_ray = init_ray(ray_address, num_cpus=workers, what="--ray-address")
    except RayUnavailable as exc:
        raise EvaluationError(str(exc)) from None
    try:
        task = ray.remote(num_cpus=1)(_run_ray_job)
        options_ref, settings_ref = ray.put(method_options), ray.put(settings)
        map_refs = {path: ray.put(grid_map) for path, grid_map in maps.items()}
        evaluation = uuid.uuid4().hex
        refs = [task.remote(evaluation, job, options_ref, settings_ref, map_refs[job.map_path]) for job in jobs]
        for job, ref in zip(jobs, refs):
            try:
                yield task_result(ref)  # waits in short steps; fails once the cluster has no CPU left
            except RayUnavailable as exc:
                raise EvaluationError(str(exc)) from None
            except ray.exceptions.RayError as exc:
                detail = str(exc).strip().splitlines()
                yield _failure(job, f"the Ray task failed: {type(exc).__name__}: {detail[0] if detail else ''}")
    finally:
        if owns_ray:
            ray.shutdown()


def run_jobs(
    jobs: list[Job],
    method_options: MethodSpecs,
    settings: EpisodeSettings,
    workers: int,
    progress: bool = True,
    backend: str = "process",
    maps: dict[str, GridMap] | None = None,
    ray_address: str | None = None,
) -> Iterator[tuple[Job, dict[str, Any]]]:
    """Run the episodes, in ``workers`` processes if > 1, yielding ``(job, result)`` in job order
    as they finish (a failed episode's result is ``{"error": ...}``). ``backend="ray"``: as Ray
    tasks (:func:`_ray_results`) on a local Ray with ``workers`` CPUs, or on the cluster at
    ``ray_address``; ``maps`` (``job.map_path`` -> map) are sent to the tasks as data."""
    bar = Progress(len(jobs), desc="episodes", unit="ep", enabled=progress)  # plain lines in a log file
    try:
        if backend == "ray":
            if maps is None:
                maps = {path: load_map(path) for path in dict.fromkeys(job.map_path for job in jobs)}
            for job, result in zip(jobs, _ray_results(jobs, method_options, settings, workers, maps, ray_address)):
                yield job, result
                bar.update(1)
        elif workers <= 1:
            _init_worker(method_options, settings)
            for job in jobs:
                yield job, _run_job(job)
                bar.update(1)
        else:
            context = multiprocessing.get_context("spawn")
            with stop_signals_blocked():  # the workers start with them blocked, until their handlers are set
                pool = context.Pool(workers, initializer=_init_pool_worker, initargs=(method_options, settings))
            try:
                for job, result in zip(jobs, pool.imap(_run_job, jobs, chunksize=1)):
                    yield job, result
                    bar.update(1)
                pool.close()  # done: the workers end their loop and exit on their own, no signal sent
                pool.join()
            finally:
                pool.terminate()  # stopped early (a signal, an error): SIGTERM ends the workers
    finally:
        bar.close()
