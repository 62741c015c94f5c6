"""Train LAGS (or GS) with A3C-style asynchronous TorchRL workers: ``python -m lags_rl.train``.

    python -m lags_rl.train [--config configs/lags.yaml] [key=value ...]
    python -m lags_rl.train --resume PATH [key=value ...]   # the checkpoint's config, then the overrides

One loop for every model kind and team size. The collector workers (:mod:`lags_rl.collect`: one
per training map, paper section 6.3, asynchronous unless ``collector.sync``, on processes or
Ray) deliver batches of T = ``collector.frames_per_batch`` decisions collected with the current
policy; the A2C loss with entropy and the GAE advantages of the run's model kind
(:mod:`lags_rl.loss`, eq. 16-19) are computed on each batch, Adam takes a step with polynomially
decaying learning rate, and the new weights go back to the workers before they continue (GA3C:
asynchronous actors, one learner). One run logger (:mod:`lags_rl.monitor`) writes every run's
TensorBoard curves.

Model kinds (:func:`make_network`), both on the group env (:mod:`lags_rl.team_env`, one robot a
team of one): ``model.kind=lags`` the (omega, stop) network of Table 3 with the decision rule
after it (:mod:`lags_rl.lags_head`); ``model.kind=candidate`` the candidate pointer
shared by every robot of the group env (:mod:`lags_rl.team_env`, ``configs/multi_robot.yaml``,
``configs/lags_pointer.yaml``), where a frame is one team decision. With ``collector.backend=ray``
lost workers (or nodes) are restarted from the learner's weights up to ``collector.ray.max_restarts``
times in a run (``train/worker_restarts``) before the run stops as it does with processes (docs/ray.md).

TensorBoard logs go to ``<logger.log_dir>/<logger.run_name>/``; checkpoints (atomic, with the
model, optimiser, scheduler, counters and config) to the same folder. Ctrl-C and SIGTERM save and exit 130 / 143
(:mod:`lags_rl.stopping`).
A non-finite loss stops the run with a message and leaves the last good checkpoint in place.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.modules import set_recurrent_mode
from torchrl.objectives.value import GAE

from envs.resources import data_path

from .checkpoint import (CheckpointError, config_of, export_checkpoint, is_resumable, load_checkpoint,
                         load_weights, save_checkpoint)
# worker_maps and worker_map_sources stay importable from here, as before the collectors had their module
from .collect import (dead_workers, frames_per_update, make_collector, worker_failure,  # noqa: F401
                      worker_map_sources, worker_maps)
from .config import ConfigError, OptimConfig, TrainConfig, describe_config, dump_config, load_train_config
from .distributed import RayUnavailable, RestartingRayCollector
from .lags_head import decision_head
from .loss import DiagnosedA2CLoss, a2c_objective
from .models import make_agent
from .monitor import RunLogger, episode_stats
from .progress import Progress
from .stopping import RunInterrupted, StopRequested, StopSignals, exit_code  # noqa: F401 - RunInterrupted: the second SIGTERM
from .teacher import Teacher
from .team_env import GROUP, make_team_agent
from .threads import single_threaded

DEFAULT_CONFIG = data_path("configs", "lags.yaml")


class TrainingError(RuntimeError):
    """A run that cannot go on (non-finite loss, bad resume file): a one-line message."""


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


@dataclass
class Learner:
    """The model and everything that updates it."""

    agent: Any
    loss: DiagnosedA2CLoss
    advantage: GAE
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    total_updates: int
    teacher: Teacher | None = None  # config.teacher: DAgger, then a decaying cloning term (lags_rl.teacher)


def build_learner(config: TrainConfig) -> Learner:
    """The run's actor-critic (:func:`make_network`), its A2C loss and advantage estimator
    (:func:`lags_rl.loss.a2c_objective`, the heads and keys of its model kind), and Adam with
    polynomially decaying learning rate."""
    torch.manual_seed(config.seed)
    agent = make_network(config)
    pointer = config.model.kind == "candidate"
    loss, advantage = a2c_objective(agent, config.loss, group=GROUP if pointer else None, omega_head=not pointer)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config.optim, frames_per_update(config), optimizer)
    teacher = Teacher(config, agent.get_policy_operator(), GROUP) if config.teacher.enabled else None
    return Learner(agent, loss, advantage, optimizer, scheduler, total_updates, teacher)


def make_network(config: TrainConfig):
    """The actor-critic ``config.model`` describes: ``kind=lags`` the (omega, stop) network of
    Table 3 (:func:`lags_rl.models.make_agent`), ``kind=candidate`` the shared-parameter candidate
    pointer on the robot group (:func:`lags_rl.team_env.make_team_agent`)."""
    if config.model.kind == "candidate":
        return make_team_agent(config)
    return make_agent(tuple(config.env.image_size), config.model.hidden, config.model.stop_bias, group=GROUP)[0]


def acting_policy(agent, config: TrainConfig):
    """What the collectors run: the actor, and with ``model.kind=lags`` the decision rule after it
    (:class:`lags_rl.lags_head.LagsDecision`: (omega, stop) -> the candidate, the env's action)."""
    policy = agent.get_policy_operator()
    if config.model.kind == "candidate":
        return policy
    return TensorDictSequential(policy, decision_head(config))


def _polynomial_schedule(optim: OptimConfig, per_update: int, optimizer: torch.optim.Optimizer):
    """The learning rate decays polynomially from ``optim.lr`` to ``optim.lr_end`` over the run's
    updates (``per_update`` frames each); returns the scheduler and the number of updates."""
    total_updates = max(1, math.ceil(optim.total_frames / per_update))
    floor = optim.lr_end / optim.lr

    def polynomial(update: int) -> float:
        progress = min(update / total_updates, 1.0)
        return floor + (1.0 - floor) * (1.0 - progress) ** optim.decay_power

    return torch.optim.lr_scheduler.LambdaLR(optimizer, polynomial), total_updates


# the settings that shape the network: a resumed run that changes one cannot load its weights (not
# env.robots: the observation and action shapes are the same at every team size, lags_rl.team_env)
NETWORK_KEYS = ("model.kind", "model.hidden", "model.privileged_critic", "env.image_size")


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
        agent = make_network(config)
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
def update(learner: Learner, batch: TensorDictBase, max_grad_norm: float, frames: int = 0) -> dict[str, float]:
    """One A2C step on a batch (one worker's ``[T]``, or ``[workers, T]`` with ``collector.sync``);
    raises TrainingError on a non-finite loss. Returns every loss term, the total, the entropy
    (with a composite action also per head: ``entropy_omega``, ``entropy_stop``), ``log_ratio``
    (the policy lag, :class:`DiagnosedA2CLoss`, before the step), the gradient norm and the rate.

    With a teacher (``frames``: collected before this batch) the batch is labelled and
    ``loss_clone`` (its weight times the cross-entropy to the teacher's actions) joins the sum;
    while imitating, the policy-gradient and entropy terms are reported but not applied, and
    ``teacher.replay_batches`` more steps are taken on minibatches of the aggregate (DAgger)."""
    with torch.no_grad(), set_recurrent_mode(True):
        learner.advantage(batch)
    losses = learner.loss(batch)
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    teacher, extra = learner.teacher, {}
    imitating = teacher is not None and teacher.imitating(frames)
    if teacher is not None:
        labelled = teacher.label(batch)
        cross_entropy, agreement = teacher.cross_entropy(labelled)
        extra = {"clone_weight": teacher.clone_weight(frames), "teacher_agreement": float(agreement),
                 "clone_cross_entropy": float(cross_entropy.detach())}
        terms["loss_clone"] = extra["clone_weight"] * cross_entropy
        if imitating:
            teacher.add(labelled)
    for name, value in terms.items():
        if not torch.isfinite(value):
            raise TrainingError(f"{name} is {value.item()} (non-finite)")
    applied = {k: v for k, v in terms.items() if not (imitating and k in ("loss_objective", "loss_entropy"))}
    total = sum(applied.values())
    grad_norm = _step(learner, total, max_grad_norm)
    learner.scheduler.step()
    for _ in range(teacher.settings.replay_batches if imitating else 0):  # DAgger: retrain on the aggregate
        replayed, _ = teacher.cross_entropy(teacher.replay())
        _step(learner, replayed, max_grad_norm)
    out = {k: float(v.detach()) for k, v in terms.items()}
    out.update(extra)
    entropy = losses.get("entropy", torch.tensor(float("nan")))
    out.update(loss_total=float(total.detach()), entropy=float(entropy.detach()), grad_norm=float(grad_norm))
    out.update({k: float(v) for k, v in losses.items() if k.startswith(("entropy_", "log_ratio"))})
    out["lr"] = learner.optimizer.param_groups[0]["lr"]
    return out


def _step(learner: Learner, loss: torch.Tensor, max_grad_norm: float) -> torch.Tensor:
    """One Adam step on ``loss`` with the gradient clipped to ``max_grad_norm``; its norm."""
    learner.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(learner.agent.parameters(), max_grad_norm)
    if not torch.isfinite(grad_norm):
        raise TrainingError(f"the gradient norm is {grad_norm.item()} (non-finite)")
    learner.optimizer.step()
    return grad_norm


def train(config: TrainConfig, resume: str | None = None, progress: bool = True, overwrite: bool = False,
          stops: StopSignals | None = None) -> dict[str, Any]:
    """Run (or continue) a training run; returns the final counters and the checkpoint path.

    Every way a run can end saves the checkpoint first: the frame budget, the time limit, Ctrl-C,
    SIGTERM (to the trainer or its whole process group, at any moment: ``stops``, the caller's
    :class:`lags_rl.stopping.StopSignals`, else the run's own), a dead worker, a failed periodic
    evaluation (a non-finite loss keeps the last good one).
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
    logger = RunLogger(TensorboardLogger(exp_name=config.logger.run_name, log_dir=config.logger.log_dir), config)
    if counters["updates"] == 0:
        logger.log_config()
    stops = (stops if stops is not None else StopSignals()).__enter__()
    bar = Progress(config.optim.total_frames, counters["frames"], desc=config.logger.run_name, enabled=progress,
                   every_s=config.logger.progress_every_s)  # a bar on a terminal, else a line every N s
    started, frames_at_start = time.perf_counter(), counters["frames"]
    status, learner_s, stats, failure, collector = "finished", 0.0, {}, None, None
    try:
        if stops.received is None:
            with stops.shielding_children():  # a signal to the whole group is the trainer's to handle
                collector = make_collector(config, acting_policy(learner.agent, config), counters["frames"], stops,
                                           counters.get("worker_restarts", 0),
                                           on_loss=lambda: save(checkpoint, learner, config, counters))
        batches = iter(collector if collector is not None else ())
        while stops.received is None:
            try:
                with stops.waiting():  # a stop signal ends the wait for the next batch at once
                    batch = next(batches)
            except (StopIteration, StopRequested):
                break
            except RayUnavailable as exc:  # too few workers placeable, or all of them hang: one line
                failure = str(exc)
                break
            except Exception as exc:  # noqa: BLE001 - torchrl: "At least one process failed: worker i ..."
                if stops.received is not None:  # a wait the signal cut short
                    break
                failure = worker_failure(config, dead_workers(collector), str(exc).splitlines()[0])
                break
            tic = time.perf_counter()
            try:
                stats = update(learner, batch, config.loss.max_grad_norm, counters["frames"])
            except TrainingError as exc:
                raise TrainingError(
                    f"update {counters['updates'] + 1}: {exc}; stopped, the last good checkpoint is {checkpoint}"
                ) from None
            if isinstance(collector, RestartingRayCollector):
                stats["worker_restarts"] = counters["worker_restarts"] = collector.restarts  # train/worker_restarts
            dead = dead_workers(collector) if stops.received is None else []  # a stop's: the trainer ends them
            if dead:  # checked first: sending weights to a dead worker waits for its acknowledgement
                failure = worker_failure(config, dead, "")
            elif stops.received is None:  # not to workers that are about to stop (their acknowledgement may not come)
                with stops.waiting():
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
                    with stops.shielding_children():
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
    except (KeyboardInterrupt, RunInterrupted, StopRequested):
        if stops.received is None:
            raise
    finally:
        status = stops.status or status
        bar.close()
        stops.hold()  # another signal must not cut the final save short
        try:
            if collector is not None:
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
    with StopSignals() as stops:  # from here on a signal (to this process or its group) is a clean stop
        try:
            result = _run(args, stops)
        except (ConfigError, TrainingError, CheckpointError, RayUnavailable, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        except (KeyboardInterrupt, RunInterrupted, StopRequested):
            if stops.received is None:
                raise
            print(f"{stops.status} before the run started: nothing to save", file=sys.stderr)
            return exit_code(stops.received)
    if result is None:
        return 0
    if stops.received is not None:  # one line: what stopped it, what was saved, how to go on
        print(f"{result['status']}: saved {result['checkpoint']} after {result['updates']} updates, "
              f"{result['frames']} frames, {result['episodes']} episodes; continue with --resume {result['checkpoint']}",
              file=sys.stderr)
        return exit_code(stops.received)
    print(f"{result['status']}: {result['updates']} updates, {result['frames']} frames, "
          f"{result['episodes']} episodes; checkpoint {result['checkpoint']}")
    return 0


def _run(args: argparse.Namespace, stops: StopSignals) -> dict[str, Any] | None:
    """What ``main`` does for ``args``: the training run's result, or None (export, --show-config)."""
    if args.export:
        export_checkpoint(*args.export)
        print(f"wrote {args.export[1]}")
        return None
    if args.resume and args.config is not None:
        raise ConfigError(f"--config {args.config}: a resumed run uses the config stored in {args.resume}; "
                          f"drop --config and give any changes as key=value overrides")
    stored = load_checkpoint(args.resume)["config"] if args.resume else None
    config = load_train_config(args.config or DEFAULT_CONFIG, args.overrides, stored=stored)
    if args.show_config:
        print(describe_config(config), end="")
        return None
    if args.resume:  # a model-only copy, or weights the overridden network cannot take: before anything runs
        resume_state(args.resume, config)
    print(dump_config(config), file=sys.stderr) if not args.quiet else None
    return train(config, resume=args.resume, progress=not args.quiet, overwrite=args.overwrite, stops=stops)


if __name__ == "__main__":
    raise SystemExit(main())
