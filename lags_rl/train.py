"""Train LAGS (or GS) with A3C-style asynchronous TorchRL workers: ``python -m lags_rl.train``.

    python -m lags_rl.train [--config configs/lags.yaml] [key=value ...] [--resume PATH]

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
from torchrl.collectors import MultiAsyncCollector
from torchrl.modules import set_recurrent_mode
from torchrl.modules.distributions.utils import composite_entropy
from torchrl.objectives import A2CLoss
from torchrl.objectives.value import GAE

from envs import find_maps
from envs.resources import data_path

from .checkpoint import CheckpointError, export_checkpoint, is_resumable, load_checkpoint, save_checkpoint
from .config import ConfigError, TrainConfig, describe_config, dump_config, load_train_config
from .lags_env import make_env
from .models import make_agent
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


def _on_sigterm(signum, frame) -> None:
    raise RunInterrupted()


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


class CompositeA2CLoss(A2CLoss):
    """A2CLoss for the composite (omega, stop) action: the entropy is analytic per head.

    The stock Monte-Carlo entropy needs ``rsample``, which a Bernoulli does not have (torchrl
    0.15); PPOLoss uses ``composite_entropy`` for this, and so do we: H = H(Beta) + H(Bernoulli).
    """

    def get_entropy_bonus(self, dist: torch.distributions.Distribution) -> torch.Tensor:
        if not isinstance(dist, CompositeDistribution):
            return super().get_entropy_bonus(dist)
        entropy = composite_entropy(dist)
        if isinstance(entropy, TensorDictBase):
            leaves = [v.reshape(*dist.batch_shape, -1).sum(-1) for v in entropy.values(True, True)]
            entropy = torch.stack(leaves, -1).sum(-1)
        return entropy.unsqueeze(-1)


@dataclass
class Learner:
    """The model and everything that updates it."""

    agent: Any
    loss: CompositeA2CLoss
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
    With ``model.kind=candidate``: :func:`build_team_learner`."""
    if is_team_run(config):
        return build_team_learner(config)
    torch.manual_seed(config.seed)
    agent, _ = make_agent(tuple(config.env.image_size), config.model.hidden)
    loss = CompositeA2CLoss(
        agent.get_policy_operator(),
        agent.get_value_operator(),
        entropy_coeff=config.loss.entropy_coeff,
        critic_coeff=config.loss.critic_coeff,
        loss_critic_type="l2",
    )
    loss.set_keys(action="action")  # the composite action lives at the root key
    advantage = GAE.for_recurrent(
        gamma=config.loss.gamma, lmbda=config.loss.lmbda, value_network=agent.get_value_operator(), average_gae=True
    )
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config, optimizer)
    return Learner(agent, loss, advantage, optimizer, scheduler, total_updates)


def _polynomial_schedule(config: TrainConfig, optimizer: torch.optim.Optimizer):
    """The learning rate decays polynomially from ``optim.lr`` to ``optim.lr_end`` over the run's
    updates; returns the scheduler and the number of updates."""
    total_updates = max(1, math.ceil(config.optim.total_frames / config.collector.frames_per_batch))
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
    The loss and the advantage read the group keys, as torchrl's multiagent ``mappo_ippo.py``."""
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
    loss = A2CLoss(
        agent.get_policy_operator(),
        agent.get_value_operator(),
        entropy_coeff=config.loss.entropy_coeff,
        critic_coeff=config.loss.critic_coeff,
        loss_critic_type="l2",
    )
    loss.set_keys(action=team_key("action"), sample_log_prob=team_key("action_log_prob"), **keys)
    advantage = GAE(gamma=config.loss.gamma, lmbda=config.loss.lmbda, value_network=agent.get_value_operator(),
                    average_gae=True)
    advantage.set_keys(**keys)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config, optimizer)
    return Learner(agent, loss, advantage, optimizer, scheduler, total_updates)


def training_maps(config: TrainConfig) -> list[str]:
    """The training map files (``config.maps``, resolved when the config was loaded)."""
    return [str(p) for p in find_maps(config.maps)]


def worker_maps(config: TrainConfig) -> list[list[str]]:
    """The maps of each collector worker: one map each, or ``collector.workers`` sharing them."""
    maps = training_maps(config)
    workers = config.collector.workers or len(maps)
    if workers >= len(maps):
        return [[maps[i % len(maps)]] for i in range(workers)]
    return [maps[i::workers] for i in range(workers)]


def _dead_workers(collector: MultiAsyncCollector) -> list[tuple[int, int | None]]:
    """(index, exit code) of the collector's worker processes that are no longer running."""
    return [(i, p.exitcode) for i, p in enumerate(getattr(collector, "procs", ()))
            if not getattr(p, "_closed", False) and not p.is_alive()]


def _worker_failure(config: TrainConfig, dead: list[tuple[int, int | None]], detail: str) -> str:
    maps = worker_maps(config)
    names = "; ".join(f"worker {i} on {', '.join(Path(m).name for m in maps[i]) if i < len(maps) else '?'} "
                      f"(exit code {code})" for i, code in dead)
    return f"a collector worker died: {names or detail}; its traceback is printed above"


def make_collector(config: TrainConfig, learner: Learner, frames_done: int = 0):
    """The workers: one asynchronous process per training map (or ``collector.workers`` over
    all maps, ``MultiAsyncCollector``). With ``collector.workers=1`` the one worker runs in this
    process, in step with the learner (``Collector``): such a run is reproducible bit for bit on
    the CPU. Asynchronous runs are not (which batch arrives next, and with which weights it was
    collected, depends on timing), though every worker's episodes are seeded."""
    from torchrl.collectors import Collector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    env_fn = make_team_env if is_team_run(config) else make_env
    factories = [functools.partial(env_fn, own, config, seed=config.seed * 1000 + i + frames_done)
                 for i, own in enumerate(worker_maps(config))]
    common = dict(
        policy=learner.agent.get_policy_operator(),
        frames_per_batch=config.collector.frames_per_batch,
        total_frames=max(config.optim.total_frames - frames_done, config.collector.frames_per_batch),
        device=config.collector.device,
    )
    if len(factories) == 1:
        return Collector(create_env_fn=factories[0], **common)
    return MultiAsyncCollector(
        create_env_fn=factories,
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        auto_register_policy_transforms=False,
        num_sub_threads=1,
        **common,
    )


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
    """One A2C step on one worker's batch; raises TrainingError on a non-finite loss."""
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
    out["lr"] = learner.optimizer.param_groups[0]["lr"]
    return out


def train(config: TrainConfig, resume: str | None = None, progress: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Run (or continue) a training run; returns the final counters and the checkpoint path.

    Every way a run can end saves the checkpoint first: the frame budget, the time limit, Ctrl-C,
    SIGTERM, a dead worker, a failed periodic evaluation (a non-finite loss keeps the last good one).
    """
    from torchrl.record.loggers.tensorboard import TensorboardLogger
    from tqdm import tqdm

    single_threaded()
    run_dir = Path(config.logger.log_dir) / config.logger.run_name
    prepare_run_dir(run_dir, resume, overwrite)
    learner = build_learner(config)
    counters = {"updates": 0, "frames": 0, "episodes": 0}
    if resume is not None:
        state = load_checkpoint(resume)
        if not is_resumable(state):
            raise CheckpointError(f"{resume}: an exported checkpoint (model only) cannot be resumed")
        learner.agent.load_state_dict(state["model"])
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
    bar = tqdm(total=config.optim.total_frames, initial=counters["frames"], unit="frame", disable=not progress,
               file=sys.stderr, desc=config.logger.run_name)
    started, frames_at_start = time.perf_counter(), counters["frames"]
    status, learner_s, stats, failure = "finished", 0.0, {}, None
    batches = iter(collector)
    main_thread = threading.current_thread() is threading.main_thread()
    previous_handler = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    try:
        while True:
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
                logger.log_rollout_image(counters, batch)
            if config.logger.checkpoint_every and counters["updates"] % config.logger.checkpoint_every == 0:
                save(checkpoint, learner, config, counters)
            if config.logger.eval_every and counters["updates"] % config.logger.eval_every == 0:
                try:
                    logger.log_evaluation(counters, learner.agent)
                except Exception as exc:  # noqa: BLE001 - reported as the evaluation's failure, after the save
                    failure = (f"the periodic evaluation (logger.eval_maps) failed at update {counters['updates']}: "
                               f"{type(exc).__name__}: {exc}")
                    break
            bar.update(frames)
            bar.set_postfix(updates=counters["updates"], episodes=counters["episodes"], fps=f"{stats['frames_per_s']:.1f}")
            if counters["frames"] >= config.optim.total_frames:
                break
            if config.time_limit_minutes is not None and elapsed > 60.0 * config.time_limit_minutes:
                status = "time limit reached"
                break
    except KeyboardInterrupt:
        status = "interrupted"
    except RunInterrupted:
        status = "terminated (SIGTERM)"
    finally:
        bar.close()
        if main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the final save short
        try:
            collector.shutdown()
        finally:
            save(checkpoint, learner, config, counters)
            logger.close()
            if main_thread:
                signal.signal(signal.SIGTERM, previous_handler)
    if failure is not None:
        raise TrainingError(f"{failure}. Stopped after {counters['updates']} updates; saved {checkpoint}, "
                            f"continue with --resume {checkpoint}")
    return {"status": status, "checkpoint": str(checkpoint), "frames_per_s": stats.get("frames_per_s"),
            "learner_busy": stats.get("learner_busy"), **counters}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.train", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                        help="YAML config; a relative path may name a bundled one (default: configs/lags.yaml)")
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
        stored = load_checkpoint(args.resume)["config"] if args.resume else None
        config = load_train_config(args.config, args.overrides, stored=stored)
        if args.show_config:
            print(describe_config(config), end="")
            return 0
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
