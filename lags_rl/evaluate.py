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
import csv
import inspect
import io
import json
import multiprocessing
import os
import statistics
import sys
import typing
import zlib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from envs import GridMap, MapError, find_maps, load_map
from envs.atomic import write_text_atomic
from envs.resources import resolve_path
from envs.task import EMBEDDED_MAPS, MAX_ROBOTS, TaskConfig, team_starts
from lags_rl.checkpoint import CheckpointError
from lags_rl.config import ConfigError, check_type, parse_override, ray_missing
from lags_rl.episode import TEAM_METRICS
from lags_rl.methods import METHODS, EpisodeSettings, is_team_method, make_method

Cell = tuple[int, int]


class EvaluationError(Exception):
    """A bad argument or input: reported as one line, exit status 2."""


@dataclass(frozen=True)
class Job:
    """One episode of one method."""

    method: str
    map_path: str
    map_name: str
    episode: int
    start: Cell
    seed: int
    common_random_numbers: bool = False  # True: the method's draws do not depend on its label
    robots: int = 0  # a team job's robot count (0: a single-robot method's job)
    starts: tuple[Cell, ...] = ()  # a team job's start cells, robot 0's (= start) first


def stable_id(text: str) -> int:
    """A process-independent integer for a name (Python's hash() is salted per process)."""
    return zlib.crc32(text.encode())


def episode_starts(grid_map: GridMap, episodes: int, seed: int, starts: Sequence[Cell] | None) -> list[Cell]:
    """The start cell of each episode on a map (shared by all methods)."""
    if starts:
        return [grid_map.check_start(starts[e % len(starts)]) for e in range(episodes)]
    return [grid_map.random_start(np.random.default_rng([seed, stable_id(grid_map.name), e])) for e in range(episodes)]


def team_episode_starts(grid_map: GridMap, robots: int, episodes: int, seed: int,
                        starts: Sequence[Cell] | None) -> list[list[Cell]]:
    """Each episode's start cells for a team of ``robots`` (shared by all team methods): robot 0
    at :func:`episode_starts`' cell, the teammates from :func:`envs.task.team_starts` seeded by
    (seed, map, episode, robots)."""
    out = []
    for e, first in enumerate(episode_starts(grid_map, episodes, seed, starts)):
        rng = np.random.default_rng([seed, stable_id(grid_map.name), e, robots])
        out.append(team_starts(grid_map, robots, rng, TaskConfig.start_spread, first=first))
    return out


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


# ------------------------------------------------------------------------------- running
_MAP_CACHE: dict[str, GridMap] = {}
_METHOD_CACHE: dict[str, Any] = {}
_WORKER_STATE: dict[str, Any] = {}


MethodSpecs = dict[str, tuple[str, dict[str, Any]]]  # label -> (registered name, constructor options)


def parse_method_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"lags-fixed:omega=0.25"`` -> ``("lags-fixed", {"omega": 0.25})``: values parsed and
    type-checked as config overrides are, against the method's constructor."""
    name, *parts = spec.split(":")
    if name not in METHODS:
        raise EvaluationError(f"--methods: unknown method {name!r} (known: {', '.join(sorted(METHODS))})")
    params = list(inspect.signature(METHODS[name]).parameters)
    hints = typing.get_type_hints(METHODS[name])
    options: dict[str, Any] = {}
    for part in parts:
        try:
            key, value = parse_override(part)
            if len(key) != 1 or key[0] not in params:
                raise EvaluationError(f"--methods: {spec!r}: {name} has no option {'.'.join(key)!r} "
                                      f"(options: {', '.join(params) or 'none'})")
            options[key[0]] = check_type(value, hints.get(key[0], Any), key[0])
        except ConfigError as exc:
            raise EvaluationError(f"--methods: {spec!r}: {exc}") from None
    return name, options


def _init_worker(method_options: MethodSpecs, settings: EpisodeSettings) -> None:
    from lags_rl.threads import single_threaded

    single_threaded()  # one process per core: more threads only fight each other
    _METHOD_CACHE.clear()  # a process that ran another evaluation before (in-process, a Ray worker)
    _MAP_CACHE.clear()
    _WORKER_STATE["options"] = method_options
    _WORKER_STATE["settings"] = settings


def method_rng(seed: int, map_name: str, episode: int, label: str, common_random_numbers: bool = False,
               robots: int = 0) -> np.random.Generator:
    """The random numbers of one method in one episode (see the module docstring); a team job
    (``robots`` > 0) adds its robot count to the key."""
    key = [seed, stable_id(map_name), episode] + ([robots] if robots else [])
    return np.random.default_rng(key if common_random_numbers else key + [stable_id(label)])


def run_episode(method, job: Job, grid_map: GridMap, settings: EpisodeSettings) -> dict[str, Any]:
    """One episode of ``method`` as ``job`` describes it: the ``episodes.jsonl`` row, and the
    targets, trace and driven cells for the figures."""
    rng = method_rng(job.seed, job.map_name, job.episode, job.method, job.common_random_numbers, job.robots)
    if job.robots:
        result = method.run(grid_map, [tuple(s) for s in job.starts], settings, rng)
        row = {"method": job.method, "map": job.map_name, "episode": job.episode, "robots": job.robots,
               "start": list(job.start), "starts": [list(s) for s in job.starts], "seed": job.seed,
               **result.metrics()}
    else:  # the record of a run without teams, as it always was (no team keys)
        result = method.run(grid_map, job.start, settings, rng)
        row = {"method": job.method, "map": job.map_name, "episode": job.episode, "start": list(job.start),
               "seed": job.seed, **{k: v for k, v in result.metrics().items() if k not in TEAM_METRICS}}
    out = {"row": row, "targets": [list(t) for t in result.targets], "trace": result.trace,
           "driven_cells": result.driven_cells.astype(np.int32)}
    if job.robots:
        out.update(robot_cells=[np.asarray(c).astype(np.int32) for c in result.robot_cells],
                   robot_targets=[[list(t) for t in ts] for ts in result.robot_targets],
                   time_trace=result.time_trace)
    return out


def _run_job(job: Job) -> dict[str, Any]:
    """Run one episode (in a worker process or in this one). A method that fails gives
    ``{"error": one line}`` instead of stopping the evaluation."""
    try:
        grid_map = _MAP_CACHE.get(job.map_path)
        if grid_map is None:
            grid_map = _MAP_CACHE[job.map_path] = load_map(job.map_path)
        method = _METHOD_CACHE.get(job.method)
        if method is None:
            name, options = _WORKER_STATE["options"][job.method]
            method = _METHOD_CACHE[job.method] = make_method(name, **options)
        return run_episode(method, job, grid_map, _WORKER_STATE["settings"])
    except Exception as exc:  # noqa: BLE001 - reported per method and map; the other episodes go on
        detail = str(exc).splitlines()[0] if str(exc) else ""
        team = f", {job.robots} robots" if job.robots else ""
        return {"error": f"{job.method} on {job.map_name} (episode {job.episode}{team}): {type(exc).__name__}: {detail}"}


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

    from lags_rl.distributed import init_ray

    owns_ray = init_ray(ray_address, num_cpus=workers)
    try:
        task = ray.remote(num_cpus=1)(_run_ray_job)
        options_ref, settings_ref = ray.put(method_options), ray.put(settings)
        map_refs = {path: ray.put(grid_map) for path, grid_map in maps.items()}
        evaluation = uuid.uuid4().hex
        refs = [task.remote(evaluation, job, options_ref, settings_ref, map_refs[job.map_path]) for job in jobs]
        for job, ref in zip(jobs, refs):
            try:
                yield ray.get(ref)
            except ray.exceptions.RayError as exc:
                detail = str(exc).strip().splitlines()
                team = f", {job.robots} robots" if job.robots else ""
                yield {"error": f"{job.method} on {job.map_name} (episode {job.episode}{team}): the Ray task failed: "
                                f"{type(exc).__name__}: {detail[0] if detail else ''}"}
    finally:
        if owns_ray:
            ray.shutdown()


def job_key(job: Job) -> tuple:
    """What identifies an episode in ``episodes.jsonl`` (and so what ``--resume`` skips)."""
    return (job.method, job.map_name, job.episode, job.robots or 0)


def row_key(row: dict[str, Any]) -> tuple:
    return (row["method"], row["map"], row["episode"], row.get("robots", 0))


def make_jobs(maps: Sequence[tuple[str, GridMap]], methods: Sequence[str], episodes: int, seed: int,
              starts: Sequence[Cell] | None = None, common_random_numbers: bool = False,
              robots: Sequence[int] = (), team: Sequence[str] = ()) -> list[Job]:
    """Every (map, method, episode) of an evaluation, all methods from the same start cells; the
    ``team`` methods once per robot count in ``robots``, all of them from the same team starts."""
    jobs = []
    for path, grid_map in maps:
        cells = episode_starts(grid_map, episodes, seed, starts)
        for method in methods:
            if method in team:
                continue
            for e, start in enumerate(cells):
                jobs.append(Job(method, str(path), grid_map.name, e, start, seed, common_random_numbers))
        for n in robots if team else ():
            team_cells = team_episode_starts(grid_map, n, episodes, seed, starts)
            for method in team:
                for e, cells_e in enumerate(team_cells):
                    jobs.append(Job(method, str(path), grid_map.name, e, cells_e[0], seed, common_random_numbers,
                                    robots=n, starts=tuple(cells_e)))
    return jobs


def add_sizes(rows: list[dict[str, Any]], maps: Sequence[GridMap]) -> list[dict[str, Any]]:
    """Copies of the rows with the ``size`` of their map ("HxW"), the key of summary_by_size."""
    size_of = {m.name: f"{m.height}x{m.width}" for m in maps}
    return [{**row, "size": size_of[row["map"]]} for row in rows]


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
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="episodes", unit="ep", disable=not progress, file=sys.stderr)
    try:
        if backend == "ray":
            if maps is None:
                maps = {path: load_map(path) for path in dict.fromkeys(job.map_path for job in jobs)}
            for job, result in zip(jobs, _ray_results(jobs, method_options, settings, workers, maps, ray_address)):
                yield job, result
                bar.update()
        elif workers <= 1:
            _init_worker(method_options, settings)
            for job in jobs:
                yield job, _run_job(job)
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(workers, initializer=_init_worker, initargs=(method_options, settings)) as pool:
                for job, result in zip(jobs, pool.imap(_run_job, jobs, chunksize=1)):
                    yield job, result
                    bar.update()
    finally:
        bar.close()


# ------------------------------------------------------------------------------- summaries
SUMMARY_FIELDS = [
    "method", "map", "episodes", "path_length", "explored_rate", "efficiency",
    "path_length_to_95", "reached_95", "ratio_to_nf_95", "ratio_to_oracle_95", "ratio_to_reference_95",
    "end_over_95", "decision_ms",
]


def _mean(values: Iterable[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(statistics.fmean(kept)) if kept else None


def ratio_of_sums(pairs: Iterable[tuple[float | None, float | None]]) -> float | None:
    """sum(a) / sum(b) over the pairs where both reached the rate (a is not None, b > 0)."""
    kept = [(a, b) for a, b in pairs if a is not None and b]
    return sum(a for a, _ in kept) / sum(b for _, b in kept) if kept else None


def summarise(rows: list[dict[str, Any]], key: str, reference_method: str | None = None) -> list[dict[str, Any]]:
    """One row per (method, ``row[key]``): means over episodes, and path-to-95 ratios.

    The ratios are over the episodes where both the method and the reference (nf, the oracle's
    0.95 tour, or ``reference_method``: ``--reference``) reached 95 %: mean path of the method
    / mean path of the reference. ``end_over_95``: over the method's episodes that reached 95 %
    after driving, the path at its end (where it stopped) over its path to 95 %, a ratio of sums;
    1.0 is a stop right at 95 %.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["method"], row[key])].append(row)
    reference = {(r["map"], r["episode"], r["method"]): r["path_length_to_95"] for r in rows}

    def ratio(group: list[dict[str, Any]], ref_method: str) -> float | None:
        return ratio_of_sums((r["path_length_to_95"], reference.get((r["map"], r["episode"], ref_method))) for r in group)

    out = []
    for (method, name), group in groups.items():
        out.append({
            "method": method,
            "map": name,
            "episodes": len(group),
            "path_length": _mean(r["path_length"] for r in group),
            "explored_rate": _mean(r["explored_rate"] for r in group),
            "efficiency": _mean(r["efficiency"] for r in group),
            "path_length_to_95": _mean(r["path_length_to_95"] for r in group),
            "reached_95": sum(r["path_length_to_95"] is not None for r in group) / len(group),
            "ratio_to_nf_95": ratio(group, "nf"),
            "ratio_to_oracle_95": ratio(group, "oracle"),
            "ratio_to_reference_95": ratio(group, reference_method) if reference_method else None,
            "end_over_95": ratio_of_sums((r["path_length"], r["path_length_to_95"]) for r in group),
            "decision_ms": _mean(r["decision_ms"] for r in group),
        })
    return out


TEAM_SUMMARY_FIELDS = [
    "method", "robots", "size", "episodes", "makespan_to_95", "makespan_to_99", "makespan", "path_length",
    "explored_rate", "reached_95", "ratio_to_1_robot_95", "ratio_to_mr_nf_95", "decision_ms",
]


def summarise_team(rows: list[dict[str, Any]], maps: Sequence[GridMap]) -> list[dict[str, Any]]:
    """One row per (method, robot count, map size) of team episodes: means over episodes (the
    makespans over those that reached the rate), the share that reached 95 %, and the ratios of
    makespan to 95 %: to the same method with one robot and to ``mr-nf`` with as many robots,
    each over the episodes where both reached 95 % (sum of the method's / sum of the reference's).
    """
    size_of = {m.name: f"{m.height}x{m.width}" for m in maps}
    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["method"], row["robots"], size_of[row["map"]])].append(row)
    reference = {(r["method"], r["robots"], r["map"], r["episode"]): r["makespan_to_95"] for r in rows}

    def ratio(group: list[dict[str, Any]], method: str | None, robots: int | None) -> float | None:
        return ratio_of_sums((r["makespan_to_95"],
                              reference.get((method or r["method"], robots or r["robots"], r["map"], r["episode"])))
                             for r in group)

    methods = list(dict.fromkeys(r["method"] for r in rows))
    order = sorted(groups, key=lambda k: ([int(v) for v in k[2].split("x")], methods.index(k[0]), k[1]))
    out = []
    for method, robots, size in order:  # by size, then method (as listed), then robot count
        group = groups[(method, robots, size)]
        out.append({
            "method": method,
            "robots": robots,
            "size": size,
            "episodes": len(group),
            "makespan_to_95": _mean(r["makespan_to_95"] for r in group),
            "makespan_to_99": _mean(r["makespan_to_99"] for r in group),
            "makespan": _mean(r["makespan"] for r in group),
            "path_length": _mean(r["path_length"] for r in group),
            "explored_rate": _mean(r["explored_rate"] for r in group),
            "reached_95": sum(r["makespan_to_95"] is not None for r in group) / len(group),
            "ratio_to_1_robot_95": ratio(group, None, 1),
            "ratio_to_mr_nf_95": ratio(group, "mr-nf", None),
            "decision_ms": _mean(r["decision_ms"] for r in group),
        })
    return out


def csv_text(rows: list[dict[str, Any]], fields: list[str]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) else ("" if v is None else v)) for k, v in row.items()})
    return buffer.getvalue()


def markdown_table(rows: list[dict[str, Any]], fields: list[str]) -> str:
    lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    for row in rows:
        cells = [f"{row[f]:.3f}" if isinstance(row[f], float) else ("" if row[f] is None else str(row[f])) for f in fields]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------- command line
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
    if not methods:
        raise EvaluationError("--methods: no method given")
    specs: MethodSpecs = {label: parse_method_spec(label) for label in methods}
    if len(set(methods)) != len(methods):
        raise EvaluationError("--methods: a method is listed twice")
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
    checkpoints: dict[str | None, Path] = {}
    for item in args.checkpoint:
        name, _, path = item.rpartition("=") if "=" in item else (None, "", item)
        if name is not None and name not in methods and name not in {n for n, _ in specs.values()}:
            raise EvaluationError(f"--checkpoint: {name!r} is not among --methods")
        checkpoints[name or None] = resolve_path(path)
    for path in checkpoints.values():
        if not path.is_file():
            raise EvaluationError(f"--checkpoint: {path}: no such file")
    if args.omega is not None and not 0.0 <= args.omega <= 1.0:
        raise EvaluationError(f"--omega must be in [0, 1], got {args.omega}")
    try:
        map_paths = find_maps([resolve_path(m) for m in args.maps])
    except MapError as exc:
        raise EvaluationError(f"--maps: {exc}") from None
    omega_used = False
    for label, (name, options) in specs.items():
        params = inspect.signature(METHODS[name]).parameters
        if "checkpoint" in options:  # from the spec (lags:checkpoint=PATH): compare checkpoints in one run
            options["checkpoint"] = str(resolve_path(options["checkpoint"]))
            if not Path(options["checkpoint"]).is_file():
                raise EvaluationError(f"--methods: {label}: checkpoint {options['checkpoint']}: no such file")
        elif "checkpoint" in params:
            # METHOD=PATH names a label or a method: lags=PATH also serves lags:learned_stop=false
            path = checkpoints.get(label, checkpoints.get(name, checkpoints.get(None)))
            if path is None:
                default = params["checkpoint"].default
                if default is inspect.Parameter.empty or not Path(default).is_file():
                    raise EvaluationError(f"--methods: {label} needs a checkpoint (--checkpoint {label}=PATH)")
                path = Path(default)
            options["checkpoint"] = str(path)
        if "omega" in params and args.omega is not None and "omega" not in options:
            options["omega"] = args.omega
            omega_used = True
        try:  # a bad option value, or a checkpoint the method cannot use, fails here, before any episode runs
            method = make_method(name, **options)
            if "checkpoint" in options and hasattr(method, "load"):
                method.load()
        except (TypeError, ValueError, CheckpointError) as exc:
            raise EvaluationError(f"--methods: {label}: {exc}") from None
    if args.omega is not None and not omega_used:  # a flag that would change nothing is a mistake, not a no-op
        takers = sorted(n for n, method in METHODS.items() if "omega" in inspect.signature(method).parameters)
        own = [label for label, (name, _) in specs.items() if name in takers]
        why = (f"every method of --methods that takes it sets its own ({', '.join(own)})" if own else
               f"no method of --methods ({', '.join(methods)}) takes it")
        raise EvaluationError(f"--omega: {why}; it is the constant weight of {' and '.join(takers)}")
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


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Run the evaluation the arguments describe and write its outputs; returns the summary."""
    methods, map_paths, options, starts = resolve(args)
    robots, team = resolve_team(args, options)
    try:
        maps = [load_map(p) for p in map_paths]
    except MapError as exc:
        raise EvaluationError(str(exc)) from None
    names = [m.name for m in maps]
    if len(set(names)) != len(names):
        raise EvaluationError("--maps: two maps have the same name; rename one (outputs are keyed by name)")
    try:
        jobs = make_jobs(list(zip(map_paths, maps)), methods, args.episodes, args.seed, starts,
                         args.common_random_numbers, robots, team)
    except MapError as exc:
        raise EvaluationError(f"--starts: {exc}" if starts else f"--robots: {exc}") from None
    settings = EpisodeSettings(sensor_radius=args.sensor_radius, sensor_beams=args.sensor_beams,
                               max_steps=args.max_steps)
    if args.resume and args.overwrite:
        raise EvaluationError("--resume and --overwrite: choose one")
    recorded = prepare_out(args.out, args.resume, args.overwrite, args.seed, {
        "common_random_numbers": args.common_random_numbers, "max_steps": args.max_steps,
        "sensor_radius": args.sensor_radius, "sensor_beams": args.sensor_beams})
    todo = [job for job in jobs if job_key(job) not in recorded]
    failures: list[str] = []
    with open(args.out / "episodes.jsonl", "a") as rows_fh, open(args.out / FIGURE_DATA, "a") as figures_fh:
        for job, result in run_jobs(todo, options, settings, min(args.workers, max(len(todo), 1)),
                                    progress=not args.quiet, backend=getattr(args, "backend", "process"),
                                    maps={str(p): m for p, m in zip(map_paths, maps)},
                                    ray_address=getattr(args, "ray_address", None)):
            if "error" in result:
                failures.append(result["error"])
                print(f"error: {result['error']}", file=sys.stderr)
                continue
            rows_fh.write(json.dumps(result["row"]) + "\n")
            rows_fh.flush()  # every finished episode is kept, whatever happens next
            figures_fh.write(json.dumps(_figure_record(result)) + "\n")
            figures_fh.flush()
            recorded[job_key(job)] = result
    done = [(job, recorded[job_key(job)]) for job in jobs if job_key(job) in recorded]
    jobs, results = [j for j, _ in done], [r for _, r in done]
    rows = [r["row"] for r in results]
    single_rows = [r["row"] for job, r in zip(jobs, results) if not job.robots]
    team_rows = [r["row"] for job, r in zip(jobs, results) if job.robots]
    by_map = summarise(single_rows, "map", getattr(args, "reference", None))
    by_size = summarise(add_sizes(single_rows, maps), "size", getattr(args, "reference", None))
    by_team = summarise_team(team_rows, maps)
    if single_rows:
        write_text_atomic(args.out / "summary.csv", csv_text(by_map, SUMMARY_FIELDS))
        write_text_atomic(args.out / "summary_by_size.csv", csv_text(by_size, SUMMARY_FIELDS))
    if team_rows:
        write_text_atomic(args.out / "summary_team.csv", csv_text(by_team, TEAM_SUMMARY_FIELDS))
    figures = {} if args.no_figures or not rows else write_figures(args.out, maps, methods, jobs, results,
                                                                 args.figure_episodes)
    if team_rows and not args.no_figures:
        figures.update(write_team_figures(args.out, maps, team, jobs, results, by_team, args.figure_episodes))
    if args.tensorboard is not None:
        log_to_tensorboard(args.tensorboard, by_map, by_size, {k: args.out / v for k, v in figures.items()}, by_team)
    capped = sorted({(r["method"], r["map"]) for r in rows if r["stop_reason"] == "max_steps"})
    return {"by_map": by_map, "by_size": by_size, "team": by_team, "failures": failures, "capped": capped}


FIGURE_DATA = "figure_data.jsonl"  # per episode: what the figures draw (trace, targets, driven cells)
OUTPUTS = ("episodes.jsonl", FIGURE_DATA, "summary.csv", "summary_by_size.csv", "summary_team.csv", "coverage.png",
           "scaling.png", "paths_*.png")


def _figure_record(result: dict[str, Any]) -> dict[str, Any]:
    def plain(value):
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return {"key": list(row_key(result["row"])), **{k: plain(v) for k, v in result.items() if k != "row"}}


SETTINGS_FILE = "settings.json"  # the options every episode of a folder must share (checked by --resume)


def prepare_out(out: Path, resume: bool, overwrite: bool, seed: int,
                settings: dict[str, Any] | None = None) -> dict[tuple, dict[str, Any]]:
    """Check ``--out`` before the first episode: it must be writable; results already there are
    kept and skipped with ``--resume``, deleted with ``--overwrite``, else an error. ``--resume``
    also needs the ``--seed`` of the recorded episodes and the ``settings`` (CLI option names as
    keys, e.g. ``max_steps``) stored in ``settings.json``: episodes run under other random
    numbers or another cap must not be mixed into one table. Returns the recorded episodes
    (``{key: result}``); stale summaries and figures are removed (they are written anew from
    every episode at the end)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise EvaluationError(f"--out: cannot write to {out} ({type(exc).__name__}: {exc.strerror or exc})") from None
    earlier = sorted({p for pattern in OUTPUTS for p in out.glob(pattern)})
    if earlier and not (resume or overwrite):
        raise EvaluationError(f"--out: {out} already holds results ({', '.join(p.name for p in earlier[:3])}"
                              f"{', ...' if len(earlier) > 3 else ''}): --resume to continue them, --overwrite to "
                              f"replace them, or choose another folder")
    recorded: dict[tuple, dict[str, Any]] = {}
    settings = dict(settings or {})
    stored_path = out / SETTINGS_FILE
    if resume and (out / "episodes.jsonl").exists() and stored_path.exists():
        try:
            stored = json.loads(stored_path.read_text())
        except (OSError, ValueError) as exc:
            raise EvaluationError(f"--resume: {stored_path}: unreadable ({exc}); --overwrite to start again") from None
        for key, value in settings.items():
            if key in stored and stored[key] != value:
                flag = "--" + key.replace("_", "-")
                raise EvaluationError(f"--resume: {out} was run with {flag} {_shown(stored[key])}, not "
                                      f"{_shown(value)}; give the same {flag}, or --overwrite / another --out")
    if resume and (out / "episodes.jsonl").exists():
        figures = {}
        if (out / FIGURE_DATA).exists():
            for line in (out / FIGURE_DATA).read_text().splitlines():
                if line.strip():
                    record = json.loads(line)
                    figures[tuple(record.pop("key"))] = record
        for line in (out / "episodes.jsonl").read_text().splitlines():
            if not line.strip():
                continue
            row = json.loads(line)
            if row.get("seed") != seed:
                raise EvaluationError(f"--resume: {out / 'episodes.jsonl'} was run with --seed {row.get('seed')}, "
                                      f"not {seed}")
            recorded[row_key(row)] = {"row": row, **figures.get(row_key(row), {"targets": [], "trace": [],
                                                                                "driven_cells": []})}
    keep = {"episodes.jsonl", FIGURE_DATA} if resume else set()
    for path in earlier:
        if path.name not in keep:
            path.unlink()
    write_text_atomic(stored_path, json.dumps({"seed": seed, **settings}, indent=1) + "\n")
    if resume:  # rewrite both files from what was read (a line cut short by a kill is dropped)
        write_text_atomic(out / "episodes.jsonl", "".join(json.dumps(r["row"]) + "\n" for r in recorded.values()))
        write_text_atomic(out / FIGURE_DATA, "".join(json.dumps(_figure_record(r)) + "\n" for r in recorded.values()))
    return recorded


def _shown(value: Any) -> Any:
    """An option's value as a message shows it: a flag as on / off."""
    return ("on" if value else "off") if isinstance(value, bool) else value


def write_figures(folder: Path, maps, methods, jobs, results, figure_episodes: int) -> dict[str, str]:
    """coverage.png and paths_<map>.png of the single-robot jobs into ``folder`` (nothing
    without any); returns {tag: file name}."""
    from lags_rl.plots import coverage_figure, paths_figure, save_figure_atomic

    import matplotlib.pyplot as plt

    written: dict[str, str] = {}
    kept = [(job, result) for job, result in zip(jobs, results) if not job.robots]
    if not kept:
        return written
    jobs, results = [job for job, _ in kept], [result for _, result in kept]
    methods = [m for m in methods if any(job.method == m for job in jobs)]
    traces: dict[tuple[str, str], list] = defaultdict(list)
    size_of = {m.name: f"{m.height}x{m.width}" for m in maps}
    for job, result in zip(jobs, results):
        traces[(job.method, size_of[job.map_name])].append(result["trace"])
    fig = coverage_figure(traces, methods)
    save_figure_atomic(fig, folder / "coverage.png")
    plt.close(fig)
    written["coverage"] = "coverage.png"
    for grid_map in maps:
        episodes: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for job, result in zip(jobs, results):
            if job.map_name == grid_map.name and job.episode < figure_episodes:
                episodes[job.method].append({"start": job.start, **result})
        fig = paths_figure(grid_map, methods, episodes)
        name = f"paths_{grid_map.name}.png"
        save_figure_atomic(fig, folder / name)
        plt.close(fig)
        written[f"paths/{grid_map.name}"] = name
    return written


def write_team_figures(folder: Path, maps, team: list[str], jobs, results, by_team, figure_episodes: int) -> dict[str, str]:
    """scaling.png and paths_<map>_<N>robots.png of the team jobs into ``folder``."""
    from lags_rl.plots import save_figure_atomic, scaling_figure, team_paths_figure

    import matplotlib.pyplot as plt

    fig = scaling_figure(by_team, team)
    save_figure_atomic(fig, folder / "scaling.png")
    plt.close(fig)
    written = {"scaling": "scaling.png"}
    for grid_map in maps:
        for n in sorted({job.robots for job in jobs if job.robots}):
            episodes: dict[str, list[dict[str, Any]]] = defaultdict(list)
            for job, result in zip(jobs, results):
                if job.robots == n and job.map_name == grid_map.name and job.episode < figure_episodes:
                    episodes[job.method].append({"starts": job.starts, **result})
            fig = team_paths_figure(grid_map, team, episodes, n)
            name = f"paths_{grid_map.name}_{n}robots.png"
            save_figure_atomic(fig, folder / name)
            plt.close(fig)
            written[f"paths/{grid_map.name}/{n}robots"] = name
    return written


def log_to_tensorboard(folder: Path, by_map, by_size, figures: dict[str, Path], by_team=()) -> None:
    """The summary tables as text, their numbers as scalars, the figures as images."""
    from PIL import Image
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    logger = TensorboardLogger(exp_name="evaluation", log_dir=str(folder))
    writer = logger.experiment
    if by_map:
        writer.add_text("summary/by_map", markdown_table(by_map, SUMMARY_FIELDS))
        writer.add_text("summary/by_size", markdown_table(by_size, SUMMARY_FIELDS))
    if by_team:
        writer.add_text("summary/team", markdown_table(by_team, TEAM_SUMMARY_FIELDS))
    for row in by_team:
        for field in ("makespan_to_95", "makespan", "path_length", "ratio_to_1_robot_95"):
            if row[field] is not None:
                writer.add_scalar(f"{row['size']}/{row['method']}/{row['robots']}robots/{field}", row[field], 0)
    for row in by_size:
        for field in ("path_length", "explored_rate", "efficiency", "path_length_to_95", "ratio_to_nf_95", "ratio_to_oracle_95"):
            if row[field] is not None:
                writer.add_scalar(f"{row['map']}/{row['method']}/{field}", row[field], 0)
    for tag, path in figures.items():
        if path.exists():
            writer.add_image(f"figures/{tag}", np.asarray(Image.open(path).convert("RGB")), 0, dataformats="HWC")
    writer.flush()
    writer.close()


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
