"""An evaluation's figures (paper Figures 6 and 7, and the team figures) and its TensorBoard log.

``coverage.png`` (explored rate against path length per method and size class), ``paths_<map>.png``
(the first episodes' driven paths), ``scaling.png`` (team makespan to 95 % against the robot
count) and ``paths_<map>_<N>robots.png`` (one colour per robot), drawn by :mod:`lags_rl.plots`.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from .summary import SUMMARY_FIELDS, TEAM_SUMMARY_FIELDS, markdown_table, size_of


def write_figures(folder: Path, maps, methods, jobs, results, figure_episodes: int, by_robots=()) -> dict[str, str]:
    """Every figure of an evaluation into ``folder``: coverage.png and paths_<map>.png of the
    single-robot jobs, scaling.png (from the ``by_robots`` summary rows, :data:`~.summary.BY_ROBOTS_FIELDS`,
    of the methods with team jobs, their one-robot point included) and paths_<map>_<N>robots.png
    of the team jobs; nothing for a kind of job the run has none of. Returns {tag: file name}."""
    written = _single_robot_figures(folder, maps, methods, jobs, results, figure_episodes)
    team = [m for m in methods if any(job.robots and job.method == m for job in jobs)]
    if team:
        rows = [r for r in by_robots if r["method"] in team]
        written.update(write_team_figures(folder, maps, team, jobs, results, rows, figure_episodes))
    return written


def _single_robot_figures(folder: Path, maps, methods, jobs, results, figure_episodes: int) -> dict[str, str]:
    """coverage.png and paths_<map>.png of the single-robot jobs (nothing without any)."""
    from lags_rl.plots import coverage_figure, paths_figure, save_figure_atomic

    import matplotlib.pyplot as plt

    written: dict[str, str] = {}
    kept = [(job, result) for job, result in zip(jobs, results) if not job.robots]
    if not kept:
        return written
    jobs, results = [job for job, _ in kept], [result for _, result in kept]
    methods = [m for m in methods if any(job.method == m for job in jobs)]
    traces: dict[tuple[str, str], list] = defaultdict(list)
    sizes = {m.name: size_of(m) for m in maps}
    for job, result in zip(jobs, results):
        traces[(job.method, sizes[job.map_name])].append(result["trace"])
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
    """scaling.png (from the summary rows ``by_team``) and paths_<map>_<N>robots.png (the ``team``
    methods with jobs of N robots, one column each) of the team jobs into ``folder``."""
    from lags_rl.plots import save_figure_atomic, scaling_figure, team_paths_figure

    import matplotlib.pyplot as plt

    fig = scaling_figure(by_team, team)
    save_figure_atomic(fig, folder / "scaling.png")
    plt.close(fig)
    written = {"scaling": "scaling.png"}
    for grid_map in maps:
        for n in sorted({job.robots for job in jobs if job.robots}):
            columns = [m for m in team if any(job.robots == n and job.method == m for job in jobs)]
            episodes: dict[str, list[dict[str, Any]]] = defaultdict(list)
            for job, result in zip(jobs, results):
                if job.robots == n and job.map_name == grid_map.name and job.episode < figure_episodes:
                    episodes[job.method].append({"starts": job.starts, **result})
            fig = team_paths_figure(grid_map, columns, episodes, n)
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
