"""Evaluate exploration methods on maps: paper Table 4 and Figures 6-7, for one robot and for teams.

    python -m lags_rl.evaluate --methods nf,mi,ls,oracle --maps maps/test --episodes 50 \\
        --seed 0 --out runs/eval [--robots 1,2,4] [--workers N] [--max-steps N] [--starts "r,c;r,c"] \\
        [--checkpoint [METHOD=]PATH ...] [--omega W] [--tensorboard DIR] [--backend ray]

The command line over the evaluation library :mod:`lags_rl.evaluation` (``docs/evaluation.md``):
it parses and checks the arguments, then :func:`lags_rl.evaluation.run_evaluation` runs them.

A method may carry options, ``NAME:key=value[:key=value]``, e.g. ``--methods
nf,lags-fixed:omega=0,lags-fixed:omega=0.5`` sweeps the fixed weight in one run; the whole spec
is the method's label in the outputs. Every method runs with each robot count of ``--robots``
(default 1) that is among its team sizes (``nf`` with 4 robots is the team rule that was called
``mr-nf``); the old names (``mr-nf``, ``mr-learned``, ``lags-pointer``, ...) still run, as before,
after one deprecation line each.

Every method gets the same start cells: episode ``e`` on a map starts at a cell drawn uniformly
from the map's largest free component with ``default_rng([seed, crc32(map name), e])`` (or the
``--starts`` cells, in turn); with N > 1 robots robot 0 starts there and its teammates are drawn
by :func:`envs.task.team_starts` with ``default_rng([seed, crc32(map name), e, N])``. A method's
own random choices use ``default_rng([seed, crc32(map name), e, (N,) crc32(label)])``, so results
do not depend on the order or the process episodes run in, and ``--workers`` / ``--backend ray``
do not change them; ``--common-random-numbers`` leaves the label out of that key.

Outputs in ``--out`` (checked to be writable before the first episode; a folder that already
holds results needs ``--resume`` or ``--overwrite``): ``episodes.jsonl`` and ``figure_data.jsonl``
(each episode as it finishes), ``summary_by_robots.csv`` (one row per method, robot count and
size class, every episode) and ``summary_by_robots_pooled.csv`` (the same over every map at
once), ``summary.csv`` / ``summary_by_size.csv`` / ``summary_pooled.csv``
(the one-robot episodes: Table 4 per map / size class / over every map), ``summary_team.csv``
(the team episodes), ``coverage.png`` (Figure 6), ``paths_<map>.png`` (Figure 7), ``scaling.png``
and ``paths_<map>_<N>robots.png``.
A method that fails on a map is reported in one line and the rest goes on (exit status 1).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from envs import MapError, find_maps
from envs.resources import resolve_path
from envs.task import EMBEDDED_MAPS, MAX_ROBOTS
from lags_rl.config import ray_missing
from lags_rl.stopping import STOP_SIGNALS, exit_code, stop_status
from lags_rl.evaluation import (
    SUMMARY_FIELDS,
    TEAM_SUMMARY_FIELDS,
    Cell,
    EvaluationError,
    MethodSpecs,
    complete_specs,
    deprecation_lines,
    markdown_table,
    parse_checkpoints,
    parse_method_specs,
    run_evaluation,
)
from lags_rl.methods import DEPRECATED, METHODS, EpisodeSettings, describe_sizes, is_legacy_team_name, method_class, team_sizes


def parse_robots(text: str | None) -> list[int] | None:
    """``"1,2,4"`` -> [1, 2, 4] (sorted, each once)."""
    if text is None:
        return None
    try:
        counts = sorted({int(part) for part in text.split(",") if part.strip()})
    except ValueError:
        raise EvaluationError(f"--robots: expected robot counts like '1,2,4', got {text!r}") from None
    if not counts or not all(1 <= n <= MAX_ROBOTS for n in counts):
        raise EvaluationError(f"--robots: expected robot counts from 1 to {MAX_ROBOTS} like '1,2,4', got {text!r}")
    return counts


def parse_starts(text: str | None) -> list[Cell] | None:
    """``"r,c;r,c"`` -> [(r, c), ...]."""
    if not text:
        return None
    try:
        cells = [tuple(int(v) for v in part.split(",")) for part in text.split(";") if part.strip()]
    except ValueError:
        raise EvaluationError(f"--starts: expected 'row,col;row,col', got {text!r}") from None
    if not cells or any(len(c) != 2 for c in cells):
        raise EvaluationError(f"--starts: expected 'row,col;row,col', got {text!r}")
    return cells  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m lags_rl.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="nf,mi,ls,oracle",
                        help="comma-separated, of (team sizes in brackets): " + ", ".join(
                            f"{n} [{describe_sizes(team_sizes(n))}]" for n in sorted(METHODS) if n not in DEPRECATED)
                             + "; options as NAME:key=value (e.g. lags-fixed:omega=0.25); old names still run: "
                             + ", ".join(sorted(DEPRECATED)))
    parser.add_argument("--maps", nargs="+", default=[str(EMBEDDED_MAPS / "test")], help="PNG files and/or folders")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per map and method")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--common-random-numbers", action="store_true",
                        help="seed each method's draws by map and episode only, not by its label, so close "
                             "variants are compared on the same random numbers")
    parser.add_argument("--reference", metavar="METHOD",
                        help="a method label of --methods: the summaries' ratio_to_reference_95 is each method's "
                             "path to 95 %% over this one's, episode by episode (e.g. lags-fixed:omega=0)")
    parser.add_argument("--out", type=Path, default=Path("runs/eval"))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: cores); with --backend ray and no --ray-address, the CPUs "
                             "of the local Ray")
    parser.add_argument("--backend", choices=("process", "ray"), default="process",
                        help="process: a pool of worker processes on this machine; ray: every episode as a Ray task "
                             "(same results; needs pip install -e \".[distributed]\")")
    parser.add_argument("--ray-address", metavar="ADDRESS",
                        help="with --backend ray: 'auto' or host:port joins a running Ray cluster (default: start a "
                             "local Ray)")
    parser.add_argument("--max-steps", type=int, default=EpisodeSettings.max_steps, help="decisions per episode")
    parser.add_argument("--sensor-radius", type=float, default=EpisodeSettings.sensor_radius,
                        help="sensor range in cells, for every method")
    parser.add_argument("--sensor-beams", type=int, default=EpisodeSettings.sensor_beams, help="sensor beams")
    parser.add_argument("--starts", help="explicit start cells 'r,c;r,c' used in turn instead of random ones")
    parser.add_argument("--robots", help="robot counts, e.g. 1,2,4 (default 1): every method runs with each, "
                                         "and each must be among its team sizes")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="[METHOD=]PATH",
                        help="trained model for the learned methods (lags, gs; default: checkpoints/<method>.pt); "
                             "METHOD=PATH for one method and all its NAME:key=value variants, repeatable")
    parser.add_argument("--omega", type=float, help="the constant weight of lags-fixed (default 0.5; with any number "
                                                    "of robots) and of the old name mr-lags (default 0)")
    parser.add_argument("--tensorboard", type=Path, help="also log the summary and figures to this TensorBoard folder")
    parser.add_argument("--figure-episodes", type=int, default=3, help="episodes drawn per map in paths_<map>.png")
    parser.add_argument("--no-figures", action="store_true", help="skip coverage.png, paths_<map>.png and the team figures")
    parser.add_argument("--resume", action="store_true",
                        help="continue the results in --out: episodes already recorded there are skipped")
    parser.add_argument("--overwrite", action="store_true", help="delete the results already in --out first")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def resolve(args: argparse.Namespace) -> tuple[list[str], list[Path], MethodSpecs, list[Cell] | None]:
    """Validate the arguments before anything runs or is written."""
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    specs = parse_method_specs(methods)
    reference = getattr(args, "reference", None)
    if reference is not None and reference not in methods:
        raise EvaluationError(f"--reference: {reference!r} is not among --methods ({', '.join(methods)})")
    if args.episodes < 1:
        raise EvaluationError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps < 1:
        raise EvaluationError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.sensor_radius <= 0 or args.sensor_beams < 1:
        raise EvaluationError(f"--sensor-radius must be > 0 and --sensor-beams >= 1, got {args.sensor_radius}, "
                              f"{args.sensor_beams}")
    if args.workers < 1:
        raise EvaluationError(f"--workers must be >= 1, got {args.workers}")
    missing = ray_missing("--backend ray") if getattr(args, "backend", "process") == "ray" else None
    if missing:
        raise EvaluationError(missing)
    if getattr(args, "ray_address", None) is not None and getattr(args, "backend", "process") != "ray":
        raise EvaluationError("--ray-address needs --backend ray")
    checkpoints = parse_checkpoints(args.checkpoint, specs)
    if args.omega is not None and not 0.0 <= args.omega <= 1.0:
        raise EvaluationError(f"--omega must be in [0, 1], got {args.omega}")
    try:
        map_paths = find_maps([resolve_path(m) for m in args.maps])
    except MapError as exc:
        raise EvaluationError(f"--maps: {exc}") from None
    counts = robot_counts(args, specs)
    complete_specs(specs, checkpoints, args.omega, {label: counts for label in specs})
    return methods, map_paths, specs, parse_starts(args.starts)


def robot_counts(args: argparse.Namespace, specs: MethodSpecs) -> list[int]:
    """``--robots`` (default one robot); EvaluationError naming a method that does not run one
    of the counts, and the team sizes it runs."""
    counts = parse_robots(getattr(args, "robots", None)) or [1]
    for label, (name, _) in specs.items():
        for n in counts:
            try:
                method_class(name, n)
            except ValueError as exc:
                raise EvaluationError(f"--robots {args.robots}: {label}: {exc}") from None
    return counts


def resolve_team(args: argparse.Namespace, specs: MethodSpecs) -> tuple[list[int], list[str]]:
    """The robot counts (``--robots``, default 1) and the labels under an old team name
    (``mr-nf``, ...), which run a team job even with one robot, as they always did."""
    return robot_counts(args, specs), [label for label, (name, _) in specs.items() if is_legacy_team_name(name)]


def evaluate(args: argparse.Namespace) -> dict:
    """Run the evaluation the arguments describe and write its outputs; returns the summary
    (:func:`lags_rl.evaluation.run_evaluation`)."""
    methods, map_paths, specs, starts = resolve(args)
    robots, team = resolve_team(args, specs)
    for line in deprecation_lines(specs):
        print(line, file=sys.stderr)
    settings = EpisodeSettings(sensor_radius=args.sensor_radius, sensor_beams=args.sensor_beams,
                               max_steps=args.max_steps)
    return run_evaluation(
        args.out, map_paths, specs, args.episodes, args.seed, settings, robots=robots, team=team, starts=starts,
        common_random_numbers=args.common_random_numbers, reference=getattr(args, "reference", None),
        workers=args.workers, backend=getattr(args, "backend", "process"),
        ray_address=getattr(args, "ray_address", None), resume=args.resume, overwrite=args.overwrite,
        figures=not args.no_figures, figure_episodes=args.figure_episodes, tensorboard=args.tensorboard,
        progress=not args.quiet)


class EvaluationStopped(BaseException):
    """Ctrl-C (SIGINT) or SIGTERM during an evaluation: every finished episode is already written."""

    def __init__(self, signum: int) -> None:
        super().__init__(stop_status(signum))
        self.signum = signum


def _stop(signum, frame) -> None:
    raise EvaluationStopped(signum)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, _stop) for s in STOP_SIGNALS if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        summary = evaluate(args)
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except EvaluationStopped as stop:  # episodes.jsonl holds every episode that finished (one flushed line each)
        print(f"{stop}: the finished episodes are in {args.out / 'episodes.jsonl'}; run the same command with "
              f"--resume to continue", file=sys.stderr)
        return exit_code(stop.signum)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    written = ["episodes.jsonl"]
    if summary["by_size"]:
        print(markdown_table(summary["by_size"], SUMMARY_FIELDS))
        written += ["summary.csv", "summary_by_size.csv", "summary_pooled.csv"]
    if summary["team"]:
        print(markdown_table(summary["team"], TEAM_SUMMARY_FIELDS))
        written += ["summary_team.csv"]
    if summary["by_robots"]:
        written += ["summary_by_robots.csv", "summary_by_robots_pooled.csv"]
    print(f"wrote {args.out}/" + ", ".join(written) + ("" if args.no_figures else ", figures"))
    if summary["capped"]:
        pairs = ", ".join(f"{m} on {name}" for m, name in summary["capped"][:4]) + (", ..." if len(summary["capped"]) > 4 else "")
        print(f"warning: episodes of {pairs} ended at the decision cap (--max-steps {args.max_steps}), not because "
              f"the method stopped: their explored rate and path are cut short", file=sys.stderr)
    if summary["failures"]:
        print(f"error: {len(summary['failures'])} episode(s) failed (listed above); the others are in {args.out}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
