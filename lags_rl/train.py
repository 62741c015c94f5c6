"""Train LAGS (or GS) with A3C-style asynchronous TorchRL workers: ``python -m lags_rl.train``.

    python -m lags_rl.train [--config configs/lags.yaml] [key=value ...]
    python -m lags_rl.train --resume PATH [key=value ...]   # the checkpoint's config, then the overrides

One loop for every model kind and team size. The collector workers (:mod:`lags_rl.collect`: one
per training map, paper section 6.3, asynchronous unless ``collector.sync``, on processes or
Ray) deliver batches of T = ``collector.frames_per_batch`` decisions collected with the current
policy; the A2C loss with entropy and the GAE advantages of the run's model kind
(:mod:`lags_rl.learner`, eq. 16-19) are computed on each batch, Adam takes a step with polynomially
decaying learning rate, and the new weights go back to the workers before they continue (GA3C:
asynchronous actors, one learner). One run logger (:mod:`lags_rl.monitor`) writes every run's
TensorBoard curves.

Model kinds (:func:`lags_rl.learner.make_network`), both on the group env (:mod:`lags_rl.team_env`, one robot a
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
import sys
import time
from pathlib import Path
from typing import Any


from envs.resources import data_path

from .checkpoint import CheckpointError, export_checkpoint, load_checkpoint
from .collect import dead_workers, make_collector, worker_failure
from .config import ConfigError, TrainConfig, load_train_config
from .dataclass_tree import describe_config, dump_config
from .distributed import RayUnavailable, RestartingRayCollector
from .learner import TrainingError, build_learner, resume_state, save, update
from .monitor import RunLogger, episode_stats
from .progress import Progress
from .stopping import RunInterrupted, StopRequested, StopSignals, exit_code
from .threads import single_threaded

DEFAULT_CONFIG = data_path("configs", "lags.yaml")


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


def throughput(now: float, frames: int, learner_s: float, window: tuple[float, int, float],
               started: float, frames_at_start: int) -> dict[str, float]:
    """``train/frames_per_s`` and ``train/learner_busy`` (the learner's share of the wall time;
    << 1: the workers set the pace) over the run after its first batch (``window``: the time,
    the frames counted with that batch and the learner's seconds then), so starting the workers
    and their first batch are left out; for the first update, since the run started."""
    since, counted, learned = window
    if frames <= counted:  # the first batch only
        since, counted, learned = started, frames_at_start, 0.0
    elapsed = max(now - since, 1e-9)
    return {"frames_per_s": (frames - counted) / elapsed, "learner_busy": (learner_s - learned) / elapsed}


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
    learner = build_learner(config, resume)  # a resume is checked before the run folder is touched
    counters = learner.counters
    prepare_run_dir(run_dir, resume, overwrite)
    checkpoint = run_dir / "checkpoint.pt"
    logger = RunLogger(TensorboardLogger(exp_name=config.logger.run_name, log_dir=config.logger.log_dir), config)
    if counters["updates"] == 0:
        logger.log_config()
    stops = (stops if stops is not None else StopSignals()).__enter__()
    bar = Progress(config.optim.total_frames, counters["frames"], desc=config.logger.run_name, enabled=progress,
                   every_s=config.logger.progress_every_s)  # a bar on a terminal, else a line every N s
    started, frames_at_start = time.perf_counter(), counters["frames"]
    window = None  # (time, frames, learner seconds) as the first batch arrived: the rates' start
    status, learner_s, stats, failure, collector = "finished", 0.0, {}, None, None
    try:
        if stops.received is None:
            with stops.shielding_children():  # a signal to the whole group is the trainer's to handle
                collector = make_collector(config, learner.policy, counters["frames"], stops,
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
            if window is None:  # from here on the workers are up and collecting
                window = (tic, counters["frames"] + batch.numel(), learner_s)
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
            counters["episodes"] += len(episodes.get("team_return", ()))
            stats.update(throughput(time.perf_counter(), counters["frames"], learner_s, window, started, frames_at_start))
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
            if (config.time_limit_minutes is not None
                    and time.perf_counter() - started > 60.0 * config.time_limit_minutes):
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
