"""Train LAGS (or GS) with A3C-style asynchronous TorchRL workers: ``python -m lags_rl.train``.

    python -m lags_rl.train [--config configs/lags.yaml] [key=value ...]
    python -m lags_rl.train --resume PATH [key=value ...]   # the checkpoint's config, then the overrides

One collector worker per training map (paper section 6.3: three agents on training maps 1-3,
random starts every episode) collects T = 30 steps at a time with the current policy
(``MultiAsyncCollector``: whichever worker is ready delivers); one shared-parameter A2C loss
(policy gradient + alpha * value loss - beta * entropy, eq. 16-19) is computed on each batch
with recurrent GAE advantages, Adam takes a step with polynomially decaying learning rate, and
the new weights go back to the workers through shared memory (atomic) before they continue.
This is the GA3C form of A3C: asynchronous actors, one learner.

Team runs (``model.kind=candidate``, ``configs/multi_robot.yaml``): the same loop, collectors,
checkpoints, signals and time limit, on the PettingZoo team env (:mod:`lags_rl.team_env`), with
one candidate-pointer network shared by every robot (:func:`build_team_learner`) and the team's
TensorBoard curves (:mod:`lags_rl.team_monitor`). A frame is then one team decision.

``collector.backend=ray`` (:func:`make_ray_collector`, :mod:`lags_rl.distributed`): the workers are
torchrl's ``RayCollector`` on a local Ray or a cluster (``collector.ray``); the loop is the same,
and a worker that dies is restarted from the learner's weights up to ``collector.ray.max_restarts``
times (``train/worker_restarts`` in TensorBoard) before the run stops as it does with processes.

TensorBoard logs go to ``<logger.log_dir>/<logger.run_name>/``; checkpoints (atomic, with the
model, optimiser, scheduler, counters and config) to the same folder. Ctrl-C saves and exits.
A non-finite loss stops the run with a message and leaves the last good checkpoint in place.
"""

from __future__ import annotations

import argparse
import functools
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import CompositeDistribution
from torchrl.collectors import MultiAsyncCollector, MultiSyncCollector
from torchrl.modules import set_recurrent_mode
from torchrl.modules.distributions.utils import composite_entropy
from torchrl.objectives import A2CLoss
from torchrl.objectives.value import GAE

from envs import find_maps, load_map
from envs.map_stream import MapStream
from envs.resources import data_path

from .checkpoint import (CheckpointError, config_of, export_checkpoint, is_resumable, load_checkpoint,
                         load_weights, save_checkpoint)
from .config import ConfigError, TrainConfig, describe_config, dump_config, load_train_config, ray_missing
from .distributed import RayWorkerCollector, RestartingRayCollector, cluster_cpus, init_ray
from .lags_env import make_env
from .models import make_agent
from .progress import Progress
from .monitor import RunLogger
from .team_env import make_team_agent, make_team_env, team_key
from .team_monitor import TeamRunLogger, team_episode_stats
from .threads import single_threaded

DEFAULT_CONFIG = data_path("configs", "lags.yaml")


class TrainingError(RuntimeError):
    """A run that cannot go on (non-finite loss, bad resume file): a one-line message."""


class RunInterrupted(BaseException):
    """SIGTERM (what ``timeout``, schedulers and container stops send), handled like Ctrl-C."""


EXIT_CODES = {"interrupted": 130, "terminated (SIGTERM)": 143}  # 128 + the signal, as shells report it


class StopSignals:
    """Ctrl-C (SIGINT) and SIGTERM during a run, as a context manager around the loop.

    The first signal only asks the loop to stop after the current step (:attr:`received`): an
    exception raised at an arbitrary point can be lost, e.g. inside torchrl's loss, where a
    context manager's exit turns a KeyboardInterrupt into a RuntimeError. A second signal stops
    at once (KeyboardInterrupt, or :class:`RunInterrupted` for SIGTERM). :meth:`hold` ignores both
    while the final checkpoint is written. SIGINT is left alone where it is ignored (a background
    job). Outside the main thread nothing is installed.
    """

    STATUS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated (SIGTERM)"}

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                if signum == signal.SIGINT and signal.getsignal(signum) is signal.SIG_IGN:
                    continue
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt() if signum == signal.SIGINT else RunInterrupted()
        self.received = signum
        print(f"\n{signal.Signals(signum).name}: saving after this update (again: stop at once)", file=sys.stderr)

    @property
    def status(self) -> str | None:
        return self.STATUS.get(self.received) if self.received is not None else None

    def hold(self) -> None:
        for signum in self._previous:
            signal.signal(signum, signal.SIG_IGN)

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def prepare_run_dir(run_dir: Path, resume: str | None, overwrite: bool) -> None:
    """Remove temporary files a killed save left behind; refuse to start a new run over an
    earlier one's checkpoint or TensorBoard events unless ``overwrite`` (which deletes them)."""
    for orphan in run_dir.glob(".checkpoint.pt.*.tmp"):
        orphan.unlink(missing_ok=True)
    if resume is not None:
        return
    earlier = [p for p in [run_dir / "checkpoint.pt", *run_dir.glob("events.out.tfevents*")] if p.exists()]
    if earlier and not overwrite:
        raise TrainingError(f"{run_dir} already holds a run ({', '.join(sorted({p.name.split('.')[0] for p in earlier}))}): "
                            f"continue it with --resume {run_dir / 'checkpoint.pt'}, start it over with --overwrite "
                            f"(deletes it), or choose another logger.run_name")
    for path in earlier:
        path.unlink()


class DiagnosedA2CLoss(A2CLoss):
    """torchrl's A2CLoss that also returns, detached and for logging only, ``log_ratio``: the
    mean over the batch of log pi_current(a) - the stored ``sample_log_prob`` (the policy lag: 0
    for a batch collected with the current weights, negative for an asynchronous worker's batch
    collected with older ones). It comes from the objective's own forward pass, so before the
    optimiser step. The loss terms are torchrl's, unchanged."""

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._diagnostics: dict[str, torch.Tensor] = {}
        out = super().forward(tensordict)
        for name, value in self._diagnostics.items():
            out.set(name, value)
        return out

    def _log_probs(self, tensordict: TensorDictBase):
        log_prob, dist = super()._log_probs(tensordict)  # the joint log-prob of the stored action, [*batch, 1]
        keys = self.tensor_keys.sample_log_prob
        keys = [keys] if isinstance(keys, (str, tuple)) else list(keys)  # one key, or one per head
        stored = sum(tensordict.get(key).reshape(log_prob.shape) for key in keys)
        self._diagnostics["log_ratio"] = (log_prob.detach() - stored).mean()
        return log_prob, dist


class CompositeA2CLoss(DiagnosedA2CLoss):
    """A2CLoss for the composite (omega, stop) action: the entropy is analytic per head, and
    omega's log-probability can be masked where omega did not matter.

    The stock Monte-Carlo entropy needs ``rsample``, which a Bernoulli does not have (torchrl
    0.15); PPOLoss uses ``composite_entropy`` for this, and so do we: H = H(Beta) + H(Bernoulli).
    Each head's entropy is also returned (``entropy_omega``, ``entropy_stop``, for logging).

    With ``omega_matters_key`` (``loss.mask_omega``) the policy-gradient term is
    ``-A (log p(stop) + m log p(omega))`` with ``m`` the boolean the env recorded
    (:class:`lags_rl.lags_env.LagsEnv`: not a stop, and some omega in [0, 1] picks another
    candidate). Where m = 0 the candidate, hence everything that follows, does not depend on
    omega, and omega is sampled independently of stop given the state, so that step's
    ``A grad log p(omega)`` has expectation zero: dropping it keeps the gradient unbiased and
    removes its variance. Without the key: torchrl's joint log-prob, unchanged.
    """

    OMEGA, STOP = ("action", "omega"), ("action", "stop")

    def __init__(self, *args, omega_matters_key: tuple[str, ...] | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.omega_matters_key = omega_matters_key
        self._diagnostics = {}

    def get_entropy_bonus(self, dist: torch.distributions.Distribution) -> torch.Tensor:
        if not isinstance(dist, CompositeDistribution):
            return super().get_entropy_bonus(dist)
        entropy = composite_entropy(dist)
        if isinstance(entropy, TensorDictBase):
            leaves = {key: v.reshape(*dist.batch_shape, -1).sum(-1) for key, v in entropy.items(True, True)}
            for key, value in leaves.items():  # ("action", "omega_entropy") -> entropy_omega
                name = (key[-1] if isinstance(key, tuple) else key).removesuffix("_entropy")
                self._diagnostics[f"entropy_{name}"] = value.detach().mean()
            entropy = torch.stack(list(leaves.values()), -1).sum(-1)
        return entropy.unsqueeze(-1)

    def _log_probs(self, tensordict: TensorDictBase):
        joint, dist = super()._log_probs(tensordict)  # also records the log-ratio of the joint action
        if self.omega_matters_key is None or not isinstance(dist, CompositeDistribution):
            return joint, dist
        omega = dist.dists[self.OMEGA].log_prob(tensordict.get(self.OMEGA))
        stop = dist.dists[self.STOP].log_prob(tensordict.get(self.STOP))
        matters = tensordict.get(self.omega_matters_key).reshape(omega.shape)
        return stop + torch.where(matters, omega, torch.zeros_like(omega)), dist  # [*batch, 1], as the joint


@dataclass
class Learner:
    """The model and everything that updates it."""

    agent: Any
    loss: DiagnosedA2CLoss
    advantage: GAE
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    total_updates: int


def is_team_run(config: TrainConfig) -> bool:
    """Whether the run trains the candidate-pointer policy on the PettingZoo team env
    (``model.kind=candidate``, required for ``env.robots > 1``)."""
    return config.model.kind == "candidate"


def build_learner(config: TrainConfig) -> Learner:
    """Network (Table 3), A2C loss (eq. 16-19), recurrent GAE, Adam with polynomial decay.
    With ``model.kind=candidate``: :func:`build_team_learner`.

    The advantages are standardised over each update's batch with ``loss.normalize_advantage=batch``
    (torchrl's ``average_gae``: over one worker's ``[T]`` batch, or the ``[workers, T]`` batch of
    ``collector.sync``), left raw with ``none``; ``loss.mask_omega`` masks omega's log-probability
    where omega did not matter (:class:`CompositeA2CLoss`)."""
    if is_team_run(config):
        return build_team_learner(config)
    torch.manual_seed(config.seed)
    agent, _ = make_agent(tuple(config.env.image_size), config.model.hidden, config.model.stop_bias)
    loss = CompositeA2CLoss(
        agent.get_policy_operator(),
        agent.get_value_operator(),
        entropy_coeff=config.loss.entropy_coeff,
        critic_coeff=config.loss.critic_coeff,
        loss_critic_type="l2",
        omega_matters_key=("next", "omega_matters") if config.loss.mask_omega else None,  # the step's own record
    )
    loss.set_keys(action="action")  # the composite action lives at the root key
    advantage = GAE.for_recurrent(
        gamma=config.loss.gamma, lmbda=config.loss.lmbda, value_network=agent.get_value_operator(),
        average_gae=config.loss.normalize_advantage == "batch",
    )
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config, optimizer)
    return Learner(agent, loss, advantage, optimizer, scheduler, total_updates)


def frames_per_update(config: TrainConfig) -> int:
    """Decisions in one update's batch: T (``collector.frames_per_batch``), or with
    ``collector.sync`` T x the number of workers (one ``[workers, T]`` batch)."""
    if config.collector.sync:
        return config.collector.frames_per_batch * len(worker_maps(config))
    return config.collector.frames_per_batch


def _polynomial_schedule(config: TrainConfig, optimizer: torch.optim.Optimizer):
    """The learning rate decays polynomially from ``optim.lr`` to ``optim.lr_end`` over the run's
    updates; returns the scheduler and the number of updates."""
    total_updates = max(1, math.ceil(config.optim.total_frames / frames_per_update(config)))
    floor = config.optim.lr_end / config.optim.lr

    def polynomial(update: int) -> float:
        progress = min(update / total_updates, 1.0)
        return floor + (1.0 - floor) * (1.0 - progress) ** config.optim.decay_power

    return torch.optim.lr_scheduler.LambdaLR(optimizer, polynomial), total_updates


def build_team_learner(config: TrainConfig) -> Learner:
    """The shared-parameter candidate pointer (:func:`lags_rl.models.make_candidate_agent`) on the
    robot group of :mod:`lags_rl.team_env`: A2C (policy gradient, ``critic_coeff`` x l2 value loss,
    ``entropy_coeff`` x the masked categorical's entropy), GAE per robot over the time dimension
    (each robot's own reward and value, the team's done), Adam with the same polynomial decay.
    The loss and the advantage read the group keys, as torchrl's multiagent ``mappo_ippo.py``;
    ``loss.normalize_advantage`` and ``collector.sync`` act as for :func:`build_learner`."""
    torch.manual_seed(config.seed)
    agent = make_team_agent(config)
    keys = dict(
        reward=team_key("reward"),
        done=team_key("done"),
        terminated=team_key("terminated"),
        value=team_key("state_value"),
        advantage=team_key("advantage"),
        value_target=team_key("value_target"),
    )
    loss = DiagnosedA2CLoss(
        agent.get_policy_operator(),
        agent.get_value_operator(),
        entropy_coeff=config.loss.entropy_coeff,
        critic_coeff=config.loss.critic_coeff,
        loss_critic_type="l2",
    )
    loss.set_keys(action=team_key("action"), sample_log_prob=team_key("action_log_prob"), **keys)
    advantage = GAE(gamma=config.loss.gamma, lmbda=config.loss.lmbda, value_network=agent.get_value_operator(),
                    average_gae=config.loss.normalize_advantage == "batch")
    advantage.set_keys(**keys)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config, optimizer)
    return Learner(agent, loss, advantage, optimizer, scheduler, total_updates)


def training_maps(config: TrainConfig) -> list[str]:
    """The training map files (``config.maps``, resolved when the config was loaded)."""
    return [str(p) for p in find_maps(config.maps)]


def worker_maps(config: TrainConfig) -> list[list[str]]:
    """The maps of each collector worker: one map each, or ``collector.workers`` sharing them
    (none with only the map stream: then one worker unless ``collector.workers`` says more)."""
    maps = training_maps(config) if config.maps else []
    workers = config.collector.workers or len(maps) or 1
    if not maps:
        return [[] for _ in range(workers)]
    if workers >= len(maps):
        return [[maps[i % len(maps)]] for i in range(workers)]
    return [maps[i::workers] for i in range(workers)]


def _dead_workers(collector: MultiAsyncCollector) -> list[tuple[int, int | str | None]]:
    """(index, exit code) of the collector's worker processes that are no longer running; with
    ``backend=ray``, (index, what happened) of the worker that stopped the run."""
    if hasattr(collector, "dead_workers"):
        return collector.dead_workers()
    return [(i, p.exitcode) for i, p in enumerate(getattr(collector, "procs", ()))
            if not getattr(p, "_closed", False) and not p.is_alive()]


def worker_map_sources(config: TrainConfig, frames_done: int = 0) -> list[list[str | MapStream]]:
    """What each collector worker's env draws its maps from: its :func:`worker_maps` and, with
    ``map_stream.share > 0``, its own :class:`envs.map_stream.MapStream` seeded by ``config.seed``
    in lane (worker index, ``frames_done``): no two workers, and no resumed run, see the same
    generated maps, and a rerun sees the same ones again."""
    stream = config.map_stream
    return [own + ([MapStream(stream, config.seed, (i, frames_done))] if stream.enabled else [])
            for i, own in enumerate(worker_maps(config))]


def _worker_labels(config: TrainConfig) -> list[str]:
    """Each worker's maps, for messages: ``"a.png, b.png"`` (and ``"map stream"``)."""
    stream = ["map stream"] if config.map_stream.enabled else []
    return [", ".join([Path(m).name for m in own] + stream) for own in worker_maps(config)]


def _worker_failure(config: TrainConfig, dead: list[tuple[int, int | str | None]], detail: str) -> str:
    labels = _worker_labels(config)
    names = "; ".join(f"worker {i} on {labels[i] if 0 <= i < len(labels) else '?'} "
                      f"({code if isinstance(code, str) else f'exit code {code}'})" for i, code in dead)
    return f"a collector worker died: {names or detail}; its traceback is printed above"


def _torch_seeded(factory, seed: int):
    """``factory()`` after seeding this process's torch generator: run in a collector worker, it
    makes the worker's action sampling reproducible (its episodes are seeded by ``factory``)."""
    torch.manual_seed(seed)
    return factory()


def make_collector(config: TrainConfig, learner: Learner, frames_done: int = 0):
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

    ``collector.backend=ray``: the same workers as remote collectors on Ray
    (:func:`make_ray_collector`), asynchronous, restarted when one dies."""
    from torchrl.collectors import Collector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    if config.collector.backend == "ray":
        return make_ray_collector(config, learner, frames_done)
    env_fn = make_team_env if is_team_run(config) else make_env
    factories = [functools.partial(env_fn, own, config, seed=config.seed * 1000 + i + frames_done)
                 for i, own in enumerate(worker_map_sources(config, frames_done))]
    if config.collector.sync and len(factories) > 1:
        factories = [functools.partial(_torch_seeded, factory, factory.keywords["seed"]) for factory in factories]
    per_update = frames_per_update(config)  # MultiSyncCollector counts frames_per_batch over all workers
    common = dict(
        policy=learner.agent.get_policy_operator(),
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


def make_ray_collector(config: TrainConfig, learner: Learner, frames_done: int = 0) -> RestartingRayCollector:
    """``collector.backend=ray``: torchrl's ``RayCollector`` with one remote ``Collector`` per
    entry of :func:`worker_maps` (each reserving ``collector.ray.num_cpus``), on the Ray that
    ``collector.ray.address`` names. The maps are loaded here and sent as data (a worker on
    another node needs no map files); the env factories are ``functools.partial`` of
    :func:`make_env` / :func:`make_team_env`, seeded as with the process backend. A worker that
    dies is restarted with the learner's current weights (:class:`RestartingRayCollector`)."""
    missing = ray_missing("collector.backend=ray")
    if missing:
        raise ConfigError(missing)
    from torchrl.collectors.distributed import RayCollector

    settings = config.collector.ray
    env_fn = make_team_env if is_team_run(config) else make_env
    owns_ray = init_ray(settings.address)

    def build(frames: int) -> RayCollector:
        done = frames_done + frames
        groups = [[load_map(path) if isinstance(path, str) else path for path in own]
                  for own in worker_map_sources(config, done)]
        need, have = len(groups) * settings.num_cpus, cluster_cpus()
        if need > have:  # Ray would wait for the missing CPUs forever
            raise ConfigError(f"collector.ray.num_cpus: {len(groups)} workers x {settings.num_cpus:g} CPUs need {need:g}, "
                              f"the Ray cluster has {have:g}: lower collector.ray.num_cpus or collector.workers, "
                              f"or add nodes")
        seeds = [config.seed * 1000 + i + done for i in range(len(groups))]
        return RayCollector(
            [functools.partial(env_fn, maps, config, seed=seed) for maps, seed in zip(groups, seeds)],
            policy=learner.agent.get_policy_operator(),
            frames_per_batch=config.collector.frames_per_batch,
            total_frames=max(config.optim.total_frames - done, config.collector.frames_per_batch),
            device=config.collector.device,
            collector_class=RayWorkerCollector,
            collector_kwargs=[{"auto_register_policy_transforms": False,  # as the process backend: the env has them
                               "torch_seed": seed} for seed in seeds],  # each worker's sampling, seeded as its env
            remote_configs={"num_cpus": settings.num_cpus},
            update_after_each_batch=True,  # the worker that delivered gets the new weights before its next batch
        )

    try:
        return RestartingRayCollector(build, _worker_labels(config), settings.max_restarts, owns_ray=owns_ray)
    except BaseException:
        if owns_ray:
            import ray

            ray.shutdown()
        raise


# the settings that shape the network: a resumed run that changes one cannot load its weights
NETWORK_KEYS = ("model.kind", "model.hidden", "model.privileged_critic", "env.image_size", "env.robots")


def _setting(config: TrainConfig, key: str) -> Any:
    value = config
    for part in key.split("."):
        value = getattr(value, part)
    return list(value) if isinstance(value, tuple) else value


def resume_state(path: str | Path, config: TrainConfig, agent: Any | None = None) -> dict[str, Any]:
    """The checkpoint ``path`` to resume ``config`` (its stored config plus the overrides) from,
    checked before anything is written: it must be resumable (not an exported copy) and its
    weights must fit the network ``config`` describes (loaded into ``agent`` when given, else into
    a network built for the check only). A mismatch is one :class:`CheckpointError` line naming
    the file, the overridden setting that changed the network and the first differing tensor."""
    state = load_checkpoint(path)
    if not is_resumable(state):
        raise CheckpointError(f"{path}: an exported checkpoint (model only) cannot be resumed")
    if agent is None:
        agent = (make_team_agent(config) if is_team_run(config)
                 else make_agent(tuple(config.env.image_size), config.model.hidden, config.model.stop_bias)[0])
    try:
        stored = config_of(state)
    except ConfigError:
        stored = None
    changed = [f"{key}={_setting(config, key)} (the checkpoint has {_setting(stored, key)})" for key in NETWORK_KEYS
               if stored is not None and _setting(config, key) != _setting(stored, key)]
    network = (f"the network of {', '.join(changed)}" if changed else
               f"the network of its config (model.kind={config.model.kind}, model.hidden={config.model.hidden}, "
               f"env.image_size={_setting(config, 'env.image_size')})")
    try:
        load_weights(agent, state["model"], path, network)
    except CheckpointError as exc:
        if not changed:
            raise
        raise CheckpointError(f"{exc}; a resumed run keeps its network: drop the override"
                              f"{'s' if len(changed) > 1 else ''}") from None
    return state


def save(path: Path, learner: Learner, config: TrainConfig, counters: dict[str, int]) -> None:
    save_checkpoint(path, learner.agent, learner.optimizer, learner.scheduler, config, counters)


# ------------------------------------------------------------------------------- the loop
def _episode_stats(batch: TensorDictBase) -> dict[str, torch.Tensor]:
    done = batch.get(("next", "done")).reshape(-1)
    if not done.any():
        return {}
    nxt = batch.get("next")
    pick = lambda key: nxt.get(key).reshape(len(done), -1)[done, 0].float()  # noqa: E731
    stop_terminal = pick("stop_reason") == 1
    return {
        "return": pick("episode_reward"),
        "path_length": pick("path_length"),
        "explored_rate": pick("explored_rate"),
        "efficiency": pick("efficiency"),
        "stopped": stop_terminal.float(),
        "steps": pick("step_count"),
    }


def update(learner: Learner, batch: TensorDictBase, max_grad_norm: float) -> dict[str, float]:
    """One A2C step on a batch (one worker's ``[T]``, or ``[workers, T]`` with ``collector.sync``);
    raises TrainingError on a non-finite loss. Returns every loss term, the total, the entropy
    (with a composite action also per head: ``entropy_omega``, ``entropy_stop``), ``log_ratio``
    (the policy lag, :class:`DiagnosedA2CLoss`, before the step), the gradient norm and the rate."""
    with torch.no_grad(), set_recurrent_mode(True):
        learner.advantage(batch)
    losses = learner.loss(batch)
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    for name, value in terms.items():
        if not torch.isfinite(value):
            raise TrainingError(f"{name} is {value.item()} (non-finite)")
    total = sum(terms.values())
    learner.optimizer.zero_grad(set_to_none=True)
    total.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(learner.agent.parameters(), max_grad_norm)
    if not torch.isfinite(grad_norm):
        raise TrainingError(f"the gradient norm is {grad_norm.item()} (non-finite)")
    learner.optimizer.step()
    learner.scheduler.step()
    out = {k: float(v.detach()) for k, v in terms.items()}
    entropy = losses.get("entropy", torch.tensor(float("nan")))
    out.update(loss_total=float(total.detach()), entropy=float(entropy.detach()), grad_norm=float(grad_norm))
    out.update({k: float(v) for k, v in losses.items() if k.startswith(("entropy_", "log_ratio"))})
    out["lr"] = learner.optimizer.param_groups[0]["lr"]
    return out


def train(config: TrainConfig, resume: str | None = None, progress: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Run (or continue) a training run; returns the final counters and the checkpoint path.

    Every way a run can end saves the checkpoint first: the frame budget, the time limit, Ctrl-C,
    SIGTERM, a dead worker, a failed periodic evaluation (a non-finite loss keeps the last good one).
    """
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    single_threaded()
    run_dir = Path(config.logger.log_dir) / config.logger.run_name
    learner = build_learner(config)
    counters = {"updates": 0, "frames": 0, "episodes": 0}
    if resume is not None:  # checked (a model-only copy, weights that do not fit) before the run folder is touched
        state = resume_state(resume, config, learner.agent)
    prepare_run_dir(run_dir, resume, overwrite)
    if resume is not None:
        learner.optimizer.load_state_dict(state["optimizer"])
        learner.scheduler.load_state_dict(state["scheduler"])
        counters.update(state["counters"])
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"])
    checkpoint = run_dir / "checkpoint.pt"
    team = is_team_run(config)
    episode_stats = team_episode_stats if team else _episode_stats
    logger = (TeamRunLogger if team else RunLogger)(
        TensorboardLogger(exp_name=config.logger.run_name, log_dir=config.logger.log_dir), config)
    if counters["updates"] == 0:
        logger.log_config()
    collector = make_collector(config, learner, counters["frames"])
    bar = Progress(config.optim.total_frames, counters["frames"], desc=config.logger.run_name, enabled=progress,
                   every_s=config.logger.progress_every_s)  # a bar on a terminal, else a line every N s
    started, frames_at_start = time.perf_counter(), counters["frames"]
    status, learner_s, stats, failure = "finished", 0.0, {}, None
    batches = iter(collector)
    stops = StopSignals().__enter__()
    try:
        while stops.received is None:
            try:
                batch = next(batches)
            except StopIteration:
                break
            except RuntimeError as exc:  # torchrl: "At least one process failed: worker i ..."
                failure = _worker_failure(config, _dead_workers(collector), str(exc).splitlines()[0])
                break
            tic = time.perf_counter()
            try:
                stats = update(learner, batch, config.loss.max_grad_norm)
            except TrainingError as exc:
                raise TrainingError(
                    f"update {counters['updates'] + 1}: {exc}; stopped, the last good checkpoint is {checkpoint}"
                ) from None
            if isinstance(collector, RestartingRayCollector):
                stats["worker_restarts"] = collector.restarts  # TensorBoard train/worker_restarts
            dead = _dead_workers(collector)
            if dead:  # checked first: sending weights to a dead worker waits for its acknowledgement
                failure = _worker_failure(config, dead, "")
            else:
                collector.update_policy_weights_()
            learner_s += time.perf_counter() - tic
            frames = batch.numel()
            counters["updates"] += 1
            counters["frames"] += frames
            episodes = episode_stats(batch)
            counters["episodes"] += len(episodes.get("return", episodes.get("team_return", ())))
            elapsed = time.perf_counter() - started
            stats["frames_per_s"] = (counters["frames"] - frames_at_start) / max(elapsed, 1e-9)
            stats["learner_busy"] = learner_s / max(elapsed, 1e-9)  # << 1: the workers set the pace
            logger.log_update(counters, stats, batch, episodes)
            if failure is not None:
                break
            if config.logger.image_every and counters["updates"] % config.logger.image_every == 0:
                logger.log_rollout_image(counters, batch if batch.ndim == 1 else batch[-1])  # one worker's steps
            if config.logger.checkpoint_every and counters["updates"] % config.logger.checkpoint_every == 0:
                save(checkpoint, learner, config, counters)
            if config.logger.eval_every and counters["updates"] % config.logger.eval_every == 0:
                try:
                    logger.log_evaluation(counters, learner.agent)
                except Exception as exc:  # noqa: BLE001 - reported as the evaluation's failure, after the save
                    failure = (f"the periodic evaluation (logger.eval_maps) failed at update {counters['updates']}: "
                               f"{type(exc).__name__}: {exc}")
                    break
            bar.update(frames, updates=counters["updates"], episodes=counters["episodes"], fps=f"{stats['frames_per_s']:.1f}")
            if counters["frames"] >= config.optim.total_frames:
                break
            if config.time_limit_minutes is not None and elapsed > 60.0 * config.time_limit_minutes:
                status = "time limit reached"
                break
        status = stops.status or status
    except KeyboardInterrupt:
        status = "interrupted"
    except RunInterrupted:
        status = "terminated (SIGTERM)"
    finally:
        bar.close()
        stops.hold()  # another signal must not cut the final save short
        try:
            collector.shutdown()
        finally:
            save(checkpoint, learner, config, counters)
            logger.close()
            stops.__exit__(None, None, None)
    if failure is not None:
        raise TrainingError(f"{failure}. Stopped after {counters['updates']} updates; saved {checkpoint}, "
                            f"continue with --resume {checkpoint}")
    return {"status": status, "checkpoint": str(checkpoint), "frames_per_s": stats.get("frames_per_s"),
            "learner_busy": stats.get("learner_busy"), **counters}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.train", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML config; a relative path may name a bundled one (default: configs/lags.yaml); "
                             "not with --resume, which uses the checkpoint's config")
    parser.add_argument("--resume", help="continue from this checkpoint (its config, then the overrides)")
    parser.add_argument("--show-config", action="store_true",
                        help="print the effective config (defaults, file, overrides) with every field's documentation, "
                             "and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--overwrite", action="store_true",
                        help="start a new run even if logger.log_dir/logger.run_name holds an earlier one (deletes its "
                             "checkpoint and TensorBoard events)")
    parser.add_argument("--export", nargs=2, metavar=("CHECKPOINT", "OUT"),
                        help="write a small evaluation-only copy of a checkpoint (model + config) and exit")
    parser.add_argument("overrides", nargs="*", help="config overrides key=value, e.g. optim.lr=3e-4")
    args = parser.parse_args(argv)
    try:
        if args.export:
            export_checkpoint(*args.export)
            print(f"wrote {args.export[1]}")
            return 0
        if args.resume and args.config is not None:
            raise ConfigError(f"--config {args.config}: a resumed run uses the config stored in {args.resume}; "
                              f"drop --config and give any changes as key=value overrides")
        stored = load_checkpoint(args.resume)["config"] if args.resume else None
        config = load_train_config(args.config or DEFAULT_CONFIG, args.overrides, stored=stored)
        if args.show_config:
            print(describe_config(config), end="")
            return 0
        if args.resume:  # a model-only copy, or weights the overridden network cannot take: before anything runs
            resume_state(args.resume, config)
        print(dump_config(config), file=sys.stderr) if not args.quiet else None
        result = train(config, resume=args.resume, progress=not args.quiet, overwrite=args.overwrite)
    except (ConfigError, TrainingError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{result['status']}: {result['updates']} updates, {result['frames']} frames, "
          f"{result['episodes']} episodes; checkpoint {result['checkpoint']}")
    if result["status"] in EXIT_CODES:
        print(f"the run did not finish; continue it with --resume {result['checkpoint']}", file=sys.stderr)
    return EXIT_CODES.get(result["status"], 0)


if __name__ == "__main__":
    raise SystemExit(main())
