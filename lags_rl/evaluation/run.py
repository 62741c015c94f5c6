"""One whole evaluation: load the maps, make the jobs, check the output folder, run every episode
not yet recorded there (each written as it finishes), then write the summaries and figures anew
from all of them. This is what ``python -m lags_rl.evaluate`` does after parsing its arguments."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

from envs import MapError, load_map
from envs.atomic import write_text_atomic
from lags_rl.methods import EpisodeSettings

from .figures import log_to_tensorboard, write_figures
from .jobs import Cell, EvaluationError, job_key, make_jobs
from .results import EpisodeWriter, prepare_out
from .runner import run_jobs
from .specs import MethodSpecs
from .summary import (
    BY_ROBOTS_FIELDS,
    SUMMARY_FIELDS,
    TEAM_SUMMARY_FIELDS,
    add_sizes,
    as_team_rows,
    csv_text,
    summarise,
    summarise_pooled,
    summarise_team,
)


def run_evaluation(
    out: Path,
    map_paths: Sequence[Path],
    specs: MethodSpecs,
    episodes: int,
    seed: int,
    settings: EpisodeSettings = EpisodeSettings(),
    *,
    robots: Sequence[int] = (),
    team: Sequence[str] = (),
    starts: Sequence[Cell] | None = None,
    common_random_numbers: bool = False,
    reference: str | None = None,
    workers: int = 1,
    backend: str = "process",
    ray_address: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    figures: bool = True,
    figure_episodes: int = 3,
    tensorboard: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate the methods of ``specs`` (label -> (method, options)) on the maps with every robot
    count of ``robots`` (default one robot; :func:`~.jobs.make_jobs`, the ``team`` labels a team
    job at every count) and write the outputs into ``out``. Returns the summaries (``by_map``,
    ``by_size``, ``pooled``, ``team``, ``by_robots``, ``by_robots_pooled``), the failed episodes'
    one-line errors (``failures``) and the (method, map) pairs with an episode cut off at the
    decision cap (``capped``)."""
    methods = list(specs)
    try:
        maps = [load_map(p) for p in map_paths]
    except MapError as exc:
        raise EvaluationError(str(exc)) from None
    names = [m.name for m in maps]
    if len(set(names)) != len(names):
        raise EvaluationError("--maps: two maps have the same name; rename one (outputs are keyed by name)")
    try:
        jobs = make_jobs(list(zip(map_paths, maps)), methods, episodes, seed, starts, common_random_numbers,
                         robots, team)
    except MapError as exc:
        raise EvaluationError(f"--starts: {exc}" if starts else f"--robots: {exc}") from None
    if resume and overwrite:
        raise EvaluationError("--resume and --overwrite: choose one")
    recorded = prepare_out(out, resume, overwrite, seed, {
        "common_random_numbers": common_random_numbers, "max_steps": settings.max_steps,
        "sensor_radius": settings.sensor_radius, "sensor_beams": settings.sensor_beams})
    todo = [job for job in jobs if job_key(job) not in recorded]
    failures: list[str] = []
    with EpisodeWriter(out) as writer:
        for job, result in run_jobs(todo, specs, settings, min(workers, max(len(todo), 1)), progress=progress,
                                    backend=backend, maps={str(p): m for p, m in zip(map_paths, maps)},
                                    ray_address=ray_address):
            if "error" in result:
                failures.append(result["error"])
                print(f"error: {result['error']}", file=sys.stderr)
                continue
            writer.write(result)  # every finished episode is kept, whatever happens next
            recorded[job_key(job)] = result
    done = [(job, recorded[job_key(job)]) for job in jobs if job_key(job) in recorded]
    jobs, results = [j for j, _ in done], [r for _, r in done]
    rows = [r["row"] for r in results]
    single_rows = [r["row"] for job, r in zip(jobs, results) if not job.robots]
    team_rows = [r["row"] for job, r in zip(jobs, results) if job.robots]
    by_map = summarise(single_rows, "map", reference)
    by_size = summarise(add_sizes(single_rows, maps), "size", reference)
    pooled = summarise_pooled(single_rows, reference)
    by_team = summarise_team(team_rows, maps, reference_method=reference)
    every_row = as_team_rows(results)  # one-robot episodes as teams of one
    by_robots = summarise_team(every_row, maps, reference_method=reference)
    by_robots_pooled = summarise_team(every_row, maps, reference_method=reference, pooled=True)
    if single_rows:
        write_text_atomic(out / "summary.csv", csv_text(by_map, SUMMARY_FIELDS))
        write_text_atomic(out / "summary_by_size.csv", csv_text(by_size, SUMMARY_FIELDS))
        write_text_atomic(out / "summary_pooled.csv", csv_text(pooled, SUMMARY_FIELDS))
    if team_rows:
        write_text_atomic(out / "summary_team.csv", csv_text(by_team, TEAM_SUMMARY_FIELDS))
    if rows:
        write_text_atomic(out / "summary_by_robots.csv", csv_text(by_robots, BY_ROBOTS_FIELDS))
        write_text_atomic(out / "summary_by_robots_pooled.csv", csv_text(by_robots_pooled, BY_ROBOTS_FIELDS))
    written = write_figures(out, maps, methods, jobs, results, figure_episodes, by_robots) if figures and rows else {}
    if tensorboard is not None:
        log_to_tensorboard(tensorboard, by_map, by_size, {k: out / v for k, v in written.items()}, by_team)
    capped = sorted({(r["method"], r["map"]) for r in rows if r["stop_reason"] == "max_steps"})
    return {"by_map": by_map, "by_size": by_size, "pooled": pooled, "team": by_team, "by_robots": by_robots,
            "by_robots_pooled": by_robots_pooled, "failures": failures,
            "capped": capped}
