"""Evaluate exploration methods on maps: paper Table 4 and Figures 6-7.

    python -m lags_rl.evaluate --methods nf,mi,ls,oracle --maps maps/test --episodes 50 \\
        --seed 0 --out runs/eval [--workers N] [--max-steps N] [--starts "r,c;r,c"] \\
        [--checkpoint [METHOD=]PATH ...] [--omega W] [--tensorboard DIR] [--robots 1,2,4]

A method may carry options, ``NAME:key=value[:key=value]``, e.g. ``--methods
nf,lags-fixed:omega=0,lags-fixed:omega=0.5`` sweeps the fixed weight in one run; the whole spec
is the method's label in the outputs.

Every method gets the same start cells: episode ``e`` on a map starts at a cell drawn uniformly
from the map's largest free component with ``default_rng([seed, crc32(map name), e])`` (or the
``--starts`` cells, in turn). A method's own random choices in that episode use
``default_rng([seed, crc32(map name), e, crc32(method)])``, so results do not depend on the
order or the process episodes run in, and ``--workers`` does not change them. With
``--common-random-numbers`` the method's label is left out of that seed: every method then sees the
same random draws in an episode (e.g. the same BO Sobol points while their choices agree), which
removes the sampling noise from comparisons between close variants.

``--backend ray`` runs every episode as a Ray task (the same per-episode function as the process
pool, the maps sent as data) on a local Ray with ``--workers`` CPUs, or with ``--ray-address
auto`` on a running cluster: the results are the same as with the process backend (only timing
fields such as ``decision_ms`` differ), written in the same order, each as soon as it and the
ones before it have finished. Needs ``pip install -e ".[distributed]"``; a checkpoint must be at
its (absolute) path on every node.

Outputs in ``--out`` (checked to be writable before the first episode; a folder that already
holds results needs ``--resume``, which skips the episodes recorded there, or ``--overwrite``):
``episodes.jsonl`` (one object per episode, written and flushed as each finishes, with the
figures' data beside it in ``figure_data.jsonl``; a method that fails on a map is reported in one
line and the rest goes on, the exit status is then 1), ``summary.csv`` (one row
per method and map, Table 4's columns plus path length to 95 % and its ratios to NF and to the
oracle's 0.95 tour), ``summary_by_size.csv`` (the same per map size), ``coverage.png``
(Figure 6), ``paths_<map>.png`` (Figure 7, the first episodes).

Teams: ``--robots 1,2,4`` runs the team methods (``mr-nf``, ``mr-coordinated``, ``mr-assign``,
``mr-lags``, ``mr-oracle``, :mod:`lags_rl.methods.team`) with each robot count. At robot count N
every method gets the same start cells: robot 0 at the single-robot episode start above, its
teammates drawn by :func:`envs.task.team_starts` (within ``TaskConfig.start_spread`` cells of
robot 0) with ``default_rng([seed, crc32(map name), e, N])``; a team method's own draws add N to
its key. Team methods listed without ``--robots`` run with one robot; a single-robot method in a
run with N > 1 is an error (single-robot methods run as before when N = 1 is among the counts).
Team episodes add to ``episodes.jsonl`` (robots, starts, makespan to 95 % / 99 % and at the end,
total and per-robot path, stop reason) and write ``summary_team.csv`` (one row per method,
robot count and map size, with the makespan-to-95 % ratio to the method's own 1-robot run and to
``mr-nf`` with as many robots), ``scaling.png`` (makespan to 95 % against N) and
``paths_<map>_<N>robots.png`` (one colour per robot); ``summary.csv``, ``summary_by_size.csv``,
``coverage.png`` and ``paths_<map>.png`` hold the single-robot methods only, as without teams.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from envs import MapError, find_maps
from envs.resources import resolve_path
from envs.task import EMBEDDED_MAPS, MAX_ROBOTS
from lags_rl.config import ray_missing
from lags_rl.evaluation import (
    SUMMARY_FIELDS,
    TEAM_SUMMARY_FIELDS,
    Cell,
    EvaluationError,
    MethodSpecs,
    complete_specs,
    markdown_table,
    parse_checkpoints,
    parse_method_specs,
    run_evaluation,
)
from lags_rl.methods import METHODS, EpisodeSettings, is_team_method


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
                        help=f"comma-separated, of: {', '.join(sorted(METHODS))}; options as NAME:key=value "
                             "(e.g. lags-fixed:omega=0.25)")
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
    parser.add_argument("--robots", help="robot counts of the team methods (mr-*), e.g. 1,2,4 (default 1); "
                                         "single-robot methods only with 1")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="[METHOD=]PATH",
                        help="trained model for the learned methods (lags, gs; default: checkpoints/<method>.pt); "
                             "METHOD=PATH for one method and all its NAME:key=value variants, repeatable")
    parser.add_argument("--omega", type=float, help="the constant weight of lags-fixed (default 0.5) and mr-lags (default 0)")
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
    complete_specs(specs, checkpoints, args.omega)
    return methods, map_paths, specs, parse_starts(args.starts)


def resolve_team(args: argparse.Namespace, specs: MethodSpecs) -> tuple[list[int], list[str]]:
    """The robot counts and the labels of the team methods; EvaluationError for a single-robot
    method with more than one robot."""
    robots = parse_robots(getattr(args, "robots", None))
    team = [label for label, (name, _) in specs.items() if is_team_method(METHODS[name])]
    if robots is not None and max(robots) > 1:
        single = [label for label in specs if label not in team]
        if single:
            raise EvaluationError(f"--methods: {', '.join(single)}: single-robot method(s) cannot run with "
                                  f"--robots {args.robots}; use the team methods (mr-nf, mr-coordinated, ...)")
    return (robots or [1]) if team else [], team


def evaluate(args: argparse.Namespace) -> dict:
    """Run the evaluation the arguments describe and write its outputs; returns the summary
    (:func:`lags_rl.evaluation.run_evaluation`)."""
    methods, map_paths, specs, starts = resolve(args)
    robots, team = resolve_team(args, specs)
    settings = EpisodeSettings(sensor_radius=args.sensor_radius, sensor_beams=args.sensor_beams,
                               max_steps=args.max_steps)
    return run_evaluation(
        args.out, map_paths, specs, args.episodes, args.seed, settings, robots=robots, team=team, starts=starts,
        common_random_numbers=args.common_random_numbers, reference=getattr(args, "reference", None),
        workers=args.workers, backend=getattr(args, "backend", "process"),
        ray_address=getattr(args, "ray_address", None), resume=args.resume, overwrite=args.overwrite,
        figures=not args.no_figures, figure_episodes=args.figure_episodes, tensorboard=args.tensorboard,
        progress=not args.quiet)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        summary = evaluate(args)
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written = ["episodes.jsonl"]
    if summary["by_size"]:
        print(markdown_table(summary["by_size"], SUMMARY_FIELDS))
        written += ["summary.csv", "summary_by_size.csv"]
    if summary["team"]:
        print(markdown_table(summary["team"], TEAM_SUMMARY_FIELDS))
        written += ["summary_team.csv"]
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
