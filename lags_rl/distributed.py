"""The Ray backend: training workers through torchrl's ``RayCollector``, evaluation episodes as
Ray tasks (``collector.backend=ray``, ``python -m lags_rl.evaluate --backend ray``).

Ray is an optional extra (``pip install -e ".[distributed]"``): nothing here imports it at module
level, and :func:`lags_rl.config.ray_missing` gives the one-line error reported without it.

:class:`RestartingRayCollector` is what the trainer iterates with ``backend=ray``. torchrl's
``RayCollector`` (0.15) does not survive a dead remote collector: the ``ray.get`` of its pending
batch raises ``RayActorError`` out of the iterator, which then shuts every remote collector down;
and its weight sync (``RayWeightSyncScheme``) joins all remote collectors into one gloo process
group, so one actor cannot be replaced in place. So a lost worker is restarted the sound way:
a new ``RayCollector`` (every worker, a new process group) from the learner's current weights,
at most ``collector.ray.max_restarts`` times in a run.
"""

from __future__ import annotations

import re
import sys
from typing import Any, Callable, Iterator

import torch
from torchrl.collectors import Collector

from .threads import single_threaded


def init_ray(address: str | None, num_cpus: int | None = None) -> bool:
    """Connect to Ray: ``address`` None starts a local Ray with ``num_cpus`` CPUs (None: this
    machine's cores), ``"auto"`` or ``"host:port"`` joins a running cluster (``ray start``). A Ray
    already initialised in this process is used as it is. Returns whether this call started the
    connection (the caller then ends it with ``ray.shutdown()``)."""
    import ray

    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"address": address, "logging_level": "warning"}
    if address is None:
        options["num_cpus"] = num_cpus
    context = ray.init(**options)
    url = getattr(context, "dashboard_url", None)
    where = "a local Ray" if address is None else f"the Ray cluster at {address}"
    print(f"using {where} with {cluster_cpus():g} CPUs" + (f"; its dashboard: http://{url}" if url else ""),
          file=sys.stderr, flush=True)
    return True


def cluster_cpus() -> float:
    """The CPUs of the Ray cluster this process is connected to (all nodes, used or not)."""
    import ray

    return float(ray.cluster_resources().get("CPU", 0.0))


class RayWorkerCollector(Collector):
    """The remote collector of one Ray worker: torchrl's ``Collector`` with one torch thread, its
    torch generator seeded by ``torch_seed`` (else every worker process samples the same stream),
    a one-line repr (Ray prints an actor's repr as the prefix of its log lines), always true."""

    def __init__(self, *args, torch_seed: int | None = None, **kwargs) -> None:
        single_threaded()
        if torch_seed is not None:  # this worker's action sampling (its episodes are seeded by the env)
            torch.manual_seed(torch_seed)
        super().__init__(*args, **kwargs)

    def __repr__(self) -> str:
        return f"RayWorker({getattr(self, 'worker_idx', '?')})"

    def __bool__(self) -> bool:
        # Ray takes an actor's truthiness when it stores a task's error; without this, bool()
        # calls BaseCollector.__len__, which returns inf (a float) for the remote collector's
        # endless total_frames, and the TypeError kills the worker instead of reporting the error.
        return True


class WorkerLost(RuntimeError):
    """A Ray worker failed and is not restarted; ``dead`` is ``[(index, what happened)]``."""

    def __init__(self, message: str, dead: list[tuple[int, str]]) -> None:
        super().__init__(message)
        self.dead = dead


class RestartingRayCollector:
    """torchrl's ``RayCollector``, rebuilt from the learner's current weights when a worker dies.

    ``build(frames)`` makes the ``RayCollector`` for a run that has ``frames`` frames from this
    object so far (its seeds and frame budget depend on them); ``labels[i]`` names worker ``i`` in
    messages. Iterating yields the batches in arrival order; a worker whose process dies
    (``RayActorError``: killed, out of memory, node lost) is restarted with all the others, at
    most ``max_restarts`` times (each printed and counted in :attr:`restarts`); one more, or a
    Python error inside a worker, raises :class:`WorkerLost` naming the worker. ``owns_ray``:
    :meth:`shutdown` also ends the Ray connection (the run started it).

    Weights: the ``RayCollector`` is built with ``update_after_each_batch=True``, so the worker
    whose batch was just consumed gets the learner's current weights before it collects again
    (as with the process backend, where a worker reads them when it starts its next batch);
    :meth:`update_policy_weights_` therefore has nothing left to send.
    """

    def __init__(self, build: Callable[[int], Any], labels: list[str], max_restarts: int,
                 owns_ray: bool = False) -> None:
        self._build = build
        self._owns_ray = owns_ray  # this run started Ray (init_ray): shutdown() ends it
        self.labels = labels
        self.max_restarts = max_restarts
        self.restarts = 0
        self.frames = 0  # frames delivered by every RayCollector of this run so far
        self._dead: list[tuple[int, str]] = []
        self.collector = self._start()

    def _start(self):
        collector = build_and_sync(self._build, self.frames)
        self._actor_ids = [_actor_id(a) for a in collector.remote_collectors]
        return collector

    def __iter__(self) -> Iterator[Any]:
        import ray

        while True:
            try:
                for batch in self.collector:
                    self.frames += batch.numel()
                    yield batch
                return
            except ray.exceptions.RayActorError as exc:
                index = self._index_of(exc)
                what = f"its Ray actor died ({_death_cause(exc)})"
                if self.restarts >= self.max_restarts:
                    self._dead = [(index, f"{what}; restarts used: {self.restarts} of collector.ray.max_restarts="
                                          f"{self.max_restarts}")]
                    raise WorkerLost(f"worker {index} died after {self.restarts} restarts", self._dead) from None
                self.restarts += 1
                print(f"collector.backend=ray: worker {index} on {self._label(index)}: {what}; restarting the workers "
                      f"from the learner's weights (restart {self.restarts} of collector.ray.max_restarts="
                      f"{self.max_restarts})", file=sys.stderr, flush=True)
                self.collector.shutdown()
                try:
                    self.collector = self._start()
                except Exception as start_exc:  # noqa: BLE001 - e.g. the cluster lost the CPUs
                    self._dead = [(index, f"{what}; its restart failed: {type(start_exc).__name__}: "
                                          f"{str(start_exc).splitlines()[0] if str(start_exc) else ''}")]
                    raise WorkerLost(f"worker {index}: restart failed", self._dead) from None
            except ray.exceptions.RayTaskError as exc:  # the worker's own Python error: a restart repeats it
                index = self._index_of(exc)
                print(f"collector.backend=ray: worker {index} on {self._label(index)} failed:\n{exc}", file=sys.stderr,
                      flush=True)  # the worker's traceback
                cause = getattr(exc, "cause", None) or exc
                detail = str(cause).strip().splitlines()
                self._dead = [(index, f"{type(cause).__name__}: {detail[0] if detail else ''} in the worker")]
                raise WorkerLost(f"worker {index} failed", self._dead) from None

    def dead_workers(self) -> list[tuple[int, str]]:
        """``[(index, what happened)]`` of the worker that stopped the run (empty while it runs)."""
        return list(self._dead)

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """Nothing to send: each worker gets the current weights before its next batch (see the
        class docstring)."""

    def shutdown(self) -> None:
        import ray

        try:
            self.collector.shutdown()
        finally:
            if self._owns_ray and ray.is_initialized():
                ray.shutdown()

    def _index_of(self, exc: Exception) -> int:
        actor = getattr(exc, "actor_id", None)  # RayActorError; a RayTaskError names it in its first line
        if actor is None:
            match = re.search(r"actor_id=([0-9a-f]+)", str(exc))
            actor = match.group(1) if match else None
        return self._actor_ids.index(actor) if actor in self._actor_ids else -1

    def _label(self, index: int) -> str:
        return self.labels[index] if 0 <= index < len(self.labels) else "?"


def build_and_sync(build: Callable[[int], Any], frames: int):
    """``build(frames)``, then the first weight sync (it sets up the gloo group of
    ``RayWeightSyncScheme`` while every worker is idle, instead of behind a running batch)."""
    collector = build(frames)
    collector.update_policy_weights_()
    return collector


def _actor_id(handle) -> str | None:
    actor_id = getattr(handle, "_actor_id", None)
    return actor_id.hex() if actor_id is not None else None


def _death_cause(exc: Exception) -> str:
    """The reason Ray gives for an actor's death, in one line."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reasons = [line for line in lines if line.startswith("The actor is dead because")]
    reason = (reasons[0] if reasons else lines[0] if lines else type(exc).__name__).split(" Traceback")[0]
    return (reason if len(reason) <= 240 else reason[:240] + "...").rstrip(".")
