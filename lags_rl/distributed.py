"""The Ray backend: training workers as Ray actors (one torchrl ``Collector`` each), evaluation
episodes as Ray tasks (``collector.backend=ray``, ``python -m lags_rl.evaluate --backend ray``).

Ray is an optional extra (``pip install -e ".[distributed]"``): nothing here imports it at module
level, and :func:`lags_rl.config.ray_missing` gives the one-line error reported without it.

:class:`RestartingRayCollector` is what the trainer iterates with ``backend=ray``: it keeps a run
going through lost workers and lost nodes, or stops it in one line, and never waits on Ray
without a timeout (``collector.ray``; docs/ray.md says what survives what).
"""

from __future__ import annotations

import signal
import socket
import sys
import threading
import time
from typing import Any, Callable, Iterator, NamedTuple

import torch
from torchrl.collectors import Collector

from .threads import single_threaded


RAY_TIMEOUT_S = 30.0  # the default of every wait on Ray (collector.ray.timeout_s)
POLL_S = 0.5  # every wait on Ray is cut in steps this long: signals are handled in between
CLUSTER_HELP = ("start one with `ray start --head` on the head machine (and `ray start --address=<head>` on the "
                "others) and give the address it prints (the node's own address: 127.0.0.1 only if it bound there)")


class RayUnavailable(RuntimeError):
    """Ray cannot serve the run: an unreachable address, or a cluster too small; a one-line message."""


def init_ray(address: str | None, num_cpus: int | None = None, timeout_s: float = RAY_TIMEOUT_S,
             what: str = "collector.ray.address") -> bool:
    """Connect to Ray: ``address`` None starts a local Ray with ``num_cpus`` CPUs (None: this
    machine's cores), ``"auto"`` or ``"host:port"`` joins a running cluster (``ray start``). A Ray
    already initialised in this process is used as it is. Returns whether this call started the
    connection (the caller then ends it with ``ray.shutdown()``).

    A ``host:port`` that does not accept a connection within ``timeout_s``, or a cluster Ray
    cannot join, is one :class:`RayUnavailable` line naming ``what`` and the address (Ray itself
    would retry for minutes)."""
    import ray

    if ray.is_initialized():
        return False
    if address not in (None, "auto"):
        _check_reachable(address, timeout_s, what)
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    options: dict[str, Any] = {"address": address, "logging_level": "warning"}
    if address is None:
        options["num_cpus"] = num_cpus
    try:
        context = ray.init(**options)
    except (ConnectionError, TimeoutError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RayUnavailable(f"{what}={address}: Ray could not join a cluster there ({first}); {CLUSTER_HELP}") from None
    _give_back_signals(handlers)
    url = getattr(context, "dashboard_url", None)
    where = "a local Ray" if address is None else f"the Ray cluster at {address}"
    print(f"using {where} with {cluster_cpus():g} CPUs" + (f"; its dashboard: http://{url}" if url else ""),
          file=sys.stderr, flush=True)
    return True


def _give_back_signals(handlers: dict[int, Any]) -> None:
    """Reinstall the Python handlers of SIGINT / SIGTERM that ``ray.init`` replaced at the C level
    (its driver installs a failure handler for SIGTERM that aborts the process, exit -6 with a
    stack dump, instead of the run's clean stop)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum, handler in handlers.items():
        if handler is not None:
            signal.signal(signum, handler)


def _check_reachable(address: str, timeout_s: float, what: str) -> None:
    """RayUnavailable unless something accepts a TCP connection at ``host:port`` within ``timeout_s``."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RayUnavailable(f'{what}={address}: not "auto" or host:port')
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__).lower()
        raise RayUnavailable(f"{what}={address}: no Ray cluster answers there within {timeout_s:g} s ({reason}); "
                             f"{CLUSTER_HELP}") from None


def cluster_cpus() -> float:
    """The CPUs of the Ray cluster this process is connected to (all nodes, used or not)."""
    import ray

    return float(ray.cluster_resources().get("CPU", 0.0))


def task_result(ref: Any, timeout_s: float = RAY_TIMEOUT_S) -> Any:
    """``ray.get(ref)`` of a task, waiting in :data:`POLL_S` steps (Ctrl-C is handled in between):
    :class:`RayUnavailable` once the cluster has had no CPU to run it for ``timeout_s`` (every node
    that had one left). A task whose node is lost is retried by Ray on another node."""
    import ray

    without_cpus = None
    while True:
        done, _ = ray.wait([ref], timeout=POLL_S)
        if done:
            return ray.get(ref)
        if cluster_cpus() >= 1.0:
            without_cpus = None
        elif without_cpus is None:
            without_cpus = time.monotonic()
        elif time.monotonic() - without_cpus > timeout_s:
            raise RayUnavailable(f"the Ray cluster has had no CPU for {timeout_s:g} s (its nodes left): {CLUSTER_HELP}")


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

    def load_weights(self, weights) -> None:
        """Copy the learner's weights (a TensorDict shaped as the policy's parameters) into the policy."""
        weights.to_module(self.policy, inplace=True)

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


class WorkerSpec(NamedTuple):
    """One remote collector: its env factory, the seed of its torch generator, its maps (for messages)."""

    env_fn: Callable[[], Any]
    torch_seed: int
    label: str


START_MIN_S = 120.0  # the least time workers get to start (a process, torch's imports: slow on a loaded machine)
SILENT_MIN_S = 120.0  # the least time without a batch from any worker before they count as hung
RECHECK_S = 5.0  # how long a reservation of CPUs may wait before the cluster's nodes are counted again
REGROW_EVERY_S = 10.0  # how often a run with fewer workers than configured looks for CPUs that joined
REPORT_EVERY_S = 30.0  # how often a wait for CPUs says so


class _NoStops:
    received = None

    @staticmethod
    def check() -> None:
        """Nothing asks this run to stop (it runs without :class:`lags_rl.stopping.StopSignals`)."""


class RestartingRayCollector:
    """The remote collectors of ``collector.backend=ray``: one torchrl ``Collector`` per Ray actor
    (:class:`RayWorkerCollector`), restarted from the learner's current weights when one dies,
    shrunk to what the cluster can place when a node leaves, grown back when CPUs return.

    ``workers_for(frames, count)`` gives the :class:`WorkerSpec` of ``count`` workers for a run
    that has ``frames`` frames from this object so far (their seeds depend on them; ``count``
    workers share all training maps). The workers ask for ``settings.num_cpus`` CPUs each, in one
    placement group (Ray reserves them all before any worker starts, or says it cannot).

    Iterating yields the batches in arrival order; the worker whose batch was consumed gets the
    policy's weights (those of the learner's update that batch fed, through Ray's object store)
    before it collects again, as a process-backend worker reads them when it starts its next
    batch. A worker whose process dies (``RayActorError``: killed, out of memory, node lost)
    restarts the workers, at most ``settings.max_restarts`` times in a run (counted in
    :attr:`restarts`, which a resumed run passes back): as many as the cluster can place now, up
    to ``target``; when that is fewer, the run goes on with them and looks for returning CPUs
    every 10 s (growing back is a restart too). Fewer than ``settings.min_workers`` placeable for
    ``settings.timeout_s`` is :class:`RayUnavailable`; one more loss than ``max_restarts``, or a
    Python error inside a worker, is :class:`WorkerLost` naming the worker. ``on_loss()`` is called
    when a worker is lost, before anything waits (the trainer saves its checkpoint there: when the
    head node is lost, Ray ends the driver process 60 s later, with no chance to save).

    No wait on Ray here blocks: each is cut in :data:`POLL_S` steps that call ``stops.check()``
    (:class:`lags_rl.stopping.StopSignals`), and each ends after ``settings.timeout_s`` (starting
    workers, and the wait for a batch from any worker: 4 x ``timeout_s``, at least
    :data:`START_MIN_S` and :data:`SILENT_MIN_S`, as a loaded machine needs them to start a process
    and import torch, and to collect a batch).

    Why not torchrl's ``RayCollector`` (0.15): its constructor and iterator wait in ``ray.get`` /
    ``ray.wait`` without a timeout (a restart waited for ever for the CPU of a lost node, and Ray
    handles no signal inside them); a dead actor ends its iterator; and its weight sync
    (``RayWeightSyncScheme``) joins every worker into one gloo group around a helper actor that
    Ray may place on any node, so losing that node broke the restart. Here there is no helper
    actor: the weights travel as an object the driver owns. ``owns_ray``: :meth:`shutdown` also
    ends the Ray connection (the run started it).
    """

    def __init__(self, workers_for: Callable[[int, int], list[WorkerSpec]], policy: Any, target: int, settings: Any,
                 collector_kwargs: dict[str, Any], stops: Any = None, owns_ray: bool = False, restarts: int = 0,
                 on_loss: Callable[[], None] | None = None) -> None:
        self._workers_for = workers_for
        self._on_loss = on_loss
        self._policy = policy
        self._kwargs = collector_kwargs
        self._owns_ray = owns_ray
        self.target = target
        self.settings = settings
        self.stops = stops if stops is not None else _NoStops()
        self.max_restarts = settings.max_restarts
        self.restarts = restarts
        self.frames = 0  # frames delivered by every worker of this run so far
        self.actors: list[Any] = []
        self.labels: list[str] = []
        self._group = None
        self._dead: list[tuple[int, str]] = []
        self._looked = time.monotonic()
        try:
            self._start()
        except BaseException:
            self.shutdown()
            raise

    # ----------------------------------------------------------------------------- starting
    def placeable(self) -> int:
        """How many workers the cluster's live nodes hold (``num_cpus`` each, used or not)."""
        import ray

        each = self.settings.num_cpus
        return sum(int(node.get("Resources", {}).get("CPU", 0.0) / each + 1e-9)
                   for node in ray.nodes() if node.get("Alive"))

    def _capacity(self) -> int:
        """The number of workers to start now: up to ``target``, at least ``min_workers`` (waiting
        up to ``timeout_s`` for them), else RayUnavailable."""
        s, waited = self.settings, time.monotonic()
        reported = None
        while True:
            count = min(self.target, self.placeable())
            if count >= s.min_workers:
                if count < self.target:
                    print(f"collector.backend=ray: the cluster holds {count} of the {self.target} workers "
                          f"({cluster_cpus():g} CPUs, collector.ray.num_cpus={s.num_cpus:g}); running with {count}, "
                          f"the others start when CPUs join", file=sys.stderr, flush=True)
                return count
            now = time.monotonic()
            short = self._too_few(count)
            if now - waited >= s.timeout_s:
                raise self._too_few_for_timeout(count)
            if reported is None or now - reported >= REPORT_EVERY_S:
                print(f"collector.backend=ray: {short}; waiting up to {s.timeout_s - (now - waited):.0f} s for CPUs "
                      f"to join", file=sys.stderr, flush=True)
                reported = now
            self._sleep(min(1.0, s.timeout_s - (now - waited)))

    def _too_few(self, count: int) -> str:
        s = self.settings
        return (f"the cluster holds {count} of the {self.target} workers ({cluster_cpus():g} CPUs, "
                f"collector.ray.num_cpus={s.num_cpus:g}), fewer than collector.ray.min_workers={s.min_workers}")

    def _too_few_for_timeout(self, count: int) -> RayUnavailable:
        s = self.settings
        return RayUnavailable(f"collector.backend=ray: {self._too_few(count)}, for collector.ray.timeout_s="
                              f"{s.timeout_s:g} s: add nodes, or lower collector.ray.min_workers or "
                              f"collector.ray.num_cpus")

    def _start(self) -> None:
        """Reserve the CPUs of the workers (a placement group), start them, wait until each is up."""
        import ray
        from ray.util.placement_group import placement_group, remove_placement_group
        from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

        end = time.monotonic() + self.settings.timeout_s
        while True:  # the cluster's view of its nodes lags a lost node by a moment: look again if the CPUs do not come
            count = self._capacity()
            self._group = placement_group([{"CPU": self.settings.num_cpus}] * count)
            left = end - time.monotonic()
            if self._ready([self._group.ready()], min(RECHECK_S, left)):
                break
            remove_placement_group(self._group)
            self._group = None
            if left <= RECHECK_S:
                now_holds = min(self.target, self.placeable())  # a lost node has been counted by now, or is still up
                if now_holds < self.settings.min_workers:
                    raise self._too_few_for_timeout(now_holds)
                raise RayUnavailable(f"collector.backend=ray: reserving {count} x {self.settings.num_cpus:g} CPUs did "
                                     f"not finish within collector.ray.timeout_s={self.settings.timeout_s:g} s: the "
                                     f"cluster is busy (ray status shows what it holds)")
        specs = self._workers_for(self.frames, count)
        self.labels = [spec.label for spec in specs]
        for i, spec in enumerate(specs):
            strategy = PlacementGroupSchedulingStrategy(self._group, placement_group_bundle_index=i)
            remote = ray.remote(num_cpus=self.settings.num_cpus, scheduling_strategy=strategy)(RayWorkerCollector)
            self.actors.append(remote.remote(spec.env_fn, policy=self._policy, total_frames=-1, worker_idx=i,
                                             torch_seed=spec.torch_seed, **self._kwargs))
        self._wait([actor.__ray_ready__.remote() for actor in self.actors], f"starting {count} workers",
                   max(4 * self.settings.timeout_s, START_MIN_S))
        self._looked = time.monotonic()

    def _stop_workers(self) -> None:
        import ray
        from ray.util.placement_group import remove_placement_group

        for actor in self.actors:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:  # noqa: BLE001 - already gone with its node
                pass
        self.actors = []
        if self._group is not None:
            try:
                remove_placement_group(self._group)
            except Exception:  # noqa: BLE001 - the cluster lost it
                pass
            self._group = None

    # ----------------------------------------------------------------------------- waiting
    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + max(seconds, 0.0)
        while True:
            self.stops.check()
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(POLL_S, left))

    def _ready(self, refs: list[Any], timeout_s: float) -> bool:
        """Whether ``refs`` are all ready within ``timeout_s``, waiting in steps of :data:`POLL_S` and
        checking for a stop in between (the error of a ref that failed is raised)."""
        import ray

        end, pending = time.monotonic() + timeout_s, list(refs)
        while pending:
            self.stops.check()
            left = end - time.monotonic()
            if left <= 0:
                return False
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=min(POLL_S, left))
            ray.get(done)  # a worker that could not start raises here
        return True

    def _wait(self, refs: list[Any], what: str, timeout_s: float) -> None:
        """:meth:`_ready`, or RayUnavailable after ``timeout_s``."""
        if not self._ready(refs, timeout_s):
            raise RayUnavailable(f"collector.backend=ray: {what} did not finish within {timeout_s:g} s (4 x "
                                 f"collector.ray.timeout_s, at least {START_MIN_S:g} s): the nodes are slow to start "
                                 f"processes, or busy")

    # ----------------------------------------------------------------------------- collecting
    def __iter__(self) -> Iterator[Any]:
        import ray
        from tensordict import TensorDict

        pending = {actor.next.remote(): i for i, actor in enumerate(self.actors)}
        silent_s = max(4 * self.settings.timeout_s, SILENT_MIN_S)
        last = time.monotonic()
        while True:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            if not done:
                self.stops.check()
                if time.monotonic() - last > silent_s:  # alive to Ray, yet silent: hung, not lost
                    raise RayUnavailable(f"collector.backend=ray: none of the {len(self.actors)} workers delivered a "
                                         f"batch for {silent_s:g} s (4 x collector.ray.timeout_s, at least "
                                         f"{SILENT_MIN_S:g} s): they hang; the Ray dashboard's Actors and Logs show where")
                continue
            last = time.monotonic()
            index = pending.pop(done[0])
            try:
                batch = ray.get(done[0])
            except ray.exceptions.RayActorError as exc:
                self._restart(index, f"its Ray actor died ({_death_cause(exc)})")
                pending = {actor.next.remote(): i for i, actor in enumerate(self.actors)}
                continue
            except ray.exceptions.ObjectLostError as exc:  # its batch was in the object store of a lost node
                self._restart(index, f"its batch was lost with its node ({type(exc).__name__}: {_death_cause(exc)})")
                pending = {actor.next.remote(): i for i, actor in enumerate(self.actors)}
                continue
            except ray.exceptions.RayTaskError as exc:  # the worker's own Python error: a restart repeats it
                print(f"collector.backend=ray: worker {index} on {self._label(index)} failed:\n{exc}",
                      file=sys.stderr, flush=True)  # the worker's traceback
                cause = getattr(exc, "cause", None) or exc
                detail = str(cause).strip().splitlines()
                self._dead = [(index, f"{type(cause).__name__}: {detail[0] if detail else ''} in the worker")]
                raise WorkerLost(f"worker {index} failed", self._dead) from None
            self.frames += batch.numel()
            yield batch  # the learner updates on it before asking for the next one
            if self._should_grow():
                self._restart(None, "")
                pending = {actor.next.remote(): i for i, actor in enumerate(self.actors)}
                continue
            weights = ray.put(TensorDict.from_module(self._policy).data)
            self.actors[index].load_weights.remote(weights)  # an actor runs its calls in order: before next()
            pending[self.actors[index].next.remote()] = index

    def _should_grow(self) -> bool:
        if len(self.actors) >= self.target or self.restarts >= self.max_restarts:
            return False
        if time.monotonic() - self._looked < REGROW_EVERY_S:
            return False
        self._looked = time.monotonic()
        return self.placeable() > len(self.actors)

    def _restart(self, index: int | None, what: str) -> None:
        """Restart the workers after worker ``index`` died (``what``), or to grow back (``index`` None)."""
        if index is not None and self._on_loss is not None:
            self._on_loss()  # e.g. save: a restart may wait, and a lost head ends the process without a word
        if index is not None and self.restarts >= self.max_restarts:
            self._dead = [(index, f"{what}; restarts used: {self.restarts} of collector.ray.max_restarts="
                                  f"{self.max_restarts}")]
            raise WorkerLost(f"worker {index} died after {self.restarts} restarts", self._dead)
        self.restarts += 1
        why = (f"worker {index} on {self._label(index)}: {what}" if index is not None else
               f"the cluster holds more than the {len(self.actors)} running workers again")
        print(f"collector.backend=ray: {why}; restarting the workers from the learner's weights (restart "
              f"{self.restarts} of collector.ray.max_restarts={self.max_restarts})", file=sys.stderr, flush=True)
        tic = time.monotonic()
        self._stop_workers()
        self._start()
        print(f"collector.backend=ray: {len(self.actors)} workers running again after {time.monotonic() - tic:.1f} s",
              file=sys.stderr, flush=True)

    # ----------------------------------------------------------------------------- the trainer's interface
    def dead_workers(self) -> list[tuple[int, str]]:
        """``[(index, what happened)]`` of the worker that stopped the run (empty while it runs)."""
        return list(self._dead)

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """Nothing to send: each worker gets the current weights before its next batch (see the
        class docstring)."""

    def shutdown(self) -> None:
        import ray

        try:
            self._stop_workers()
        finally:
            if self._owns_ray and ray.is_initialized():
                ray.shutdown()

    def _label(self, index: int) -> str:
        return self.labels[index] if index is not None and 0 <= index < len(self.labels) else "?"


def _death_cause(exc: Exception) -> str:
    """The reason Ray gives for an actor's death, in one line."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reasons = [line for line in lines if line.startswith("The actor is dead because")]
    reason = (reasons[0] if reasons else lines[0] if lines else type(exc).__name__).split(" Traceback")[0]
    return (reason if len(reason) <= 240 else reason[:240] + "...").rstrip(".")
