"""The collector workers of a training run: which maps each worker explores, the torchrl
collector that runs them (processes, or Ray), and which of them died.

One collector worker per training map (paper section 6.3: three agents on training maps 1-3,
random starts every episode) collects T = ``collector.frames_per_batch`` steps at a time with the
current policy; ``MultiAsyncCollector`` delivers whichever worker is ready, and the new weights go
back to the workers through shared memory (atomic) before they continue (GA3C: asynchronous
actors, one learner). ``collector.sync``: ``MultiSyncCollector``, one ``[workers, T]`` batch.
``collector.backend=ray``: one torchrl ``Collector`` per Ray actor (:mod:`lags_rl.distributed`),
restarted from the learner's weights when workers or nodes are lost (docs/ray.md).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path

import torch
from torchrl.collectors import MultiAsyncCollector, MultiSyncCollector

from envs import find_maps, load_map
from envs.map_stream import MapStream

from .config import ConfigError, TrainConfig, ray_missing
from .distributed import RestartingRayCollector, WorkerSpec, cluster_cpus, init_ray
from .team_env import make_team_env


def env_factory(config: TrainConfig):
    """The env constructor of a run, ``(maps, config, seed=...) -> env``, picklable for workers:
    the group env for every model kind (:func:`lags_rl.team_env.make_team_env`)."""
    return make_team_env


def frames_per_update(config: TrainConfig) -> int:
    """Decisions in one update's batch: T (``collector.frames_per_batch``), or with
    ``collector.sync`` T x the number of workers (one ``[workers, T]`` batch)."""
    if config.collector.sync:
        return config.collector.frames_per_batch * len(worker_maps(config))
    return config.collector.frames_per_batch


def training_maps(config: TrainConfig) -> list[str]:
    """The training map files (``config.maps``, resolved when the config was loaded)."""
    return [str(p) for p in find_maps(config.maps)]


def worker_maps(config: TrainConfig, workers: int | None = None) -> list[list[str]]:
    """The maps of each collector worker: one map each, or ``collector.workers`` (or ``workers``,
    e.g. those a shrunk Ray cluster holds) sharing them (none with only the map stream: then one
    worker unless ``collector.workers`` says more)."""
    maps = training_maps(config) if config.maps else []
    workers = workers or config.collector.workers or len(maps) or 1
    if not maps:
        return [[] for _ in range(workers)]
    if workers >= len(maps):
        return [[maps[i % len(maps)]] for i in range(workers)]
    return [maps[i::workers] for i in range(workers)]


def dead_workers(collector: MultiAsyncCollector) -> list[tuple[int, int | str | None]]:
    """(index, exit code) of the collector's worker processes that are no longer running; with
    ``backend=ray``, (index, what happened) of the worker that stopped the run."""
    if hasattr(collector, "dead_workers"):
        return collector.dead_workers()
    return [(i, p.exitcode) for i, p in enumerate(getattr(collector, "procs", ()))
            if not getattr(p, "_closed", False) and not p.is_alive()]


def worker_map_sources(config: TrainConfig, frames_done: int = 0,
                       workers: int | None = None) -> list[list[str | MapStream]]:
    """What each collector worker's env draws its maps from: its :func:`worker_maps` and, with
    ``map_stream.share > 0``, its own :class:`envs.map_stream.MapStream` seeded by ``config.seed``
    in lane (worker index, ``frames_done``): no two workers, and no resumed run, see the same
    generated maps, and a rerun sees the same ones again. ``workers``: as for :func:`worker_maps`."""
    own_maps, stream = worker_maps(config, workers), config.map_stream
    return [own + ([MapStream(stream, config.seed, (i, frames_done))] if stream.enabled else [])
            for i, own in enumerate(own_maps)]


def worker_configs(config: TrainConfig, workers: int) -> list[TrainConfig]:
    """The config each of ``workers`` collector workers builds its env from: ``config`` itself, or
    with ``collector.team_sizes`` worker i's team size ``team_sizes[i % len]`` as ``env.robots``
    (the network is the same at every size, :mod:`lags_rl.team_env`)."""
    sizes = config.collector.team_sizes
    if not sizes:
        return [config] * workers
    return [dataclasses.replace(config, env=dataclasses.replace(config.env, robots=sizes[i % len(sizes)]))
            for i in range(workers)]


def _worker_labels(config: TrainConfig, workers: int | None = None) -> list[str]:
    """Each worker's maps, for messages: ``"a.png, b.png"`` (and ``"map stream"``; ``", 4 robots"``
    with ``collector.team_sizes``)."""
    stream = ["map stream"] if config.map_stream.enabled else []
    owns = worker_maps(config, workers)
    sizes = [f"{c.env.robots} robots" for c in worker_configs(config, len(owns))] if config.collector.team_sizes else []
    return [", ".join([Path(m).name for m in own] + stream + sizes[i:i + 1]) for i, own in enumerate(owns)]


def worker_failure(config: TrainConfig, dead: list[tuple[int, int | str | None]], detail: str) -> str:
    labels = _worker_labels(config)
    names = "; ".join(f"worker {i} on {labels[i] if 0 <= i < len(labels) else '?'} "
                      f"({code if isinstance(code, str) else f'exit code {code}'})" for i, code in dead)
    return f"a collector worker died: {names or detail}; its traceback is printed above"


def _torch_seeded(factory, seed: int):
    """``factory()`` after seeding this process's torch generator: run in a collector worker, it
    makes the worker's action sampling reproducible (its episodes are seeded by ``factory``)."""
    torch.manual_seed(seed)
    return factory()


def make_collector(config: TrainConfig, policy, frames_done: int = 0, stops=None, restarts: int = 0,
                   on_loss=None):
    """The workers: one asynchronous process per training map (or ``collector.workers`` over
    all maps, ``MultiAsyncCollector``). With ``collector.workers=1`` the one worker runs in this
    process, in step with the learner (``Collector``): such a run is reproducible bit for bit on
    the CPU. Asynchronous runs are not (which batch arrives next, and with which weights it was
    collected, depends on timing), though every worker's episodes are seeded.

    ``collector.sync``: the workers collect in step (``MultiSyncCollector``, results stacked): each
    batch is ``[workers, T]``, worker i's T steps in row i, all collected with the weights of the
    last update (no worker steps between a batch and the next request). Each worker's torch
    generator (the policy's sampling) is seeded like its episodes (:func:`_torch_seeded`), so such
    a run is reproducible bit for bit on the CPU too.

    ``collector.team_sizes``: worker i explores with ``team_sizes[i % len]`` robots
    (:func:`worker_configs`), so the one policy learns from teams of several sizes.

    ``collector.backend=ray``: the same workers as remote collectors on Ray
    (:func:`make_ray_collector`), asynchronous, restarted when one dies (``restarts``: how many
    times a resumed run already did; ``stops``: the run's :class:`lags_rl.stopping.StopSignals`,
    which end any wait on Ray; ``on_loss()``: called when a worker is lost, before the restart)."""
    if config.collector.backend == "process":
        return _process_collector(config, policy, frames_done)
    return make_ray_collector(config, policy, frames_done, stops, restarts, on_loss)


def _process_collector(config: TrainConfig, policy, frames_done: int):
    """``collector.backend=process``: see :func:`make_collector`."""
    from torchrl.collectors import Collector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    env_fn = env_factory(config)
    sources = worker_map_sources(config, frames_done)
    factories = [functools.partial(env_fn, own, own_config, seed=config.seed * 1000 + i + frames_done)
                 for i, (own, own_config) in enumerate(zip(sources, worker_configs(config, len(sources))))]
    if config.collector.sync and len(factories) > 1:
        factories = [functools.partial(_torch_seeded, factory, factory.keywords["seed"]) for factory in factories]
    per_update = frames_per_update(config)  # MultiSyncCollector counts frames_per_batch over all workers
    common = dict(
        policy=policy,
        frames_per_batch=per_update,
        total_frames=max(config.optim.total_frames - frames_done, per_update),
        device=config.collector.device,
    )
    if len(factories) == 1:
        return Collector(create_env_fn=factories[0], **common)
    if config.collector.sync:
        common["cat_results"] = "stack"  # [workers, T], time last (the recurrent GAE and LSTM need it)
    return (MultiSyncCollector if config.collector.sync else MultiAsyncCollector)(
        create_env_fn=factories,
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        auto_register_policy_transforms=False,
        num_sub_threads=1,
        **common,
    )


def make_ray_collector(config: TrainConfig, policy, frames_done: int = 0, stops=None, restarts: int = 0,
                       on_loss=None) -> RestartingRayCollector:
    """``collector.backend=ray``: one remote ``Collector`` per entry of :func:`worker_maps` (each
    reserving ``collector.ray.num_cpus``) on the Ray that ``collector.ray.address`` names. The
    maps are loaded here and sent as data (a worker on another node needs no map files); the env
    factories are ``functools.partial`` of :func:`make_team_env`, seeded as with
    the process backend. Lost workers are restarted (:class:`RestartingRayCollector`; ``restarts``:
    those a resumed run already used; ``on_loss()`` runs first)."""
    missing = ray_missing("collector.backend=ray")
    if missing:
        raise ConfigError(missing)
    settings = config.collector.ray
    env_fn, target = env_factory(config), len(worker_maps(config))
    maps = {path: load_map(path) for path in (training_maps(config) if config.maps else [])}  # loaded once

    def workers_for(frames: int, count: int) -> list[WorkerSpec]:
        done = frames_done + frames
        groups = [[maps[path] if isinstance(path, str) else path for path in own]
                  for own in worker_map_sources(config, done, count)]
        return [WorkerSpec(functools.partial(env_fn, group, own_config, seed=config.seed * 1000 + i + done),
                           config.seed * 1000 + i + done, label)
                for i, (group, own_config, label) in enumerate(zip(groups, worker_configs(config, len(groups)),
                                                                   _worker_labels(config, count)))]

    owns_ray = init_ray(settings.address, timeout_s=settings.timeout_s)
    if not owns_ray:
        print(f"using the Ray this process is connected to ({cluster_cpus():g} CPUs)", file=sys.stderr, flush=True)
    kwargs = dict(frames_per_batch=config.collector.frames_per_batch, device=config.collector.device,
                  auto_register_policy_transforms=False, split_trajs=False)  # as the process backend: the env has them
    try:
        return RestartingRayCollector(workers_for, policy, target, settings, kwargs, stops=stops, owns_ray=owns_ray,
                                      restarts=restarts, on_loss=on_loss)
    except BaseException:
        if owns_ray:
            import ray

            ray.shutdown()
        raise
