"""The episodes of an evaluation: one :class:`Job` per (method, map, episode[, robots]), the start
cells every method shares, and the seed of each method's own random draws.

Episode ``e`` on a map starts at a cell drawn uniformly from the map's largest free component with
``default_rng([seed, crc32(map name), e])`` (or the given start cells, in turn); a team of N robots
has robot 0 there and its teammates from :func:`envs.task.team_starts` seeded by
``[seed, crc32(map name), e, N]``. A method's own draws in an episode use
``default_rng([seed, crc32(map name), e, (N,) crc32(label)])`` (:func:`method_rng`), so results do
not depend on the order or the process episodes run in; with common random numbers the label is
left out of that key.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from envs import GridMap
from envs.task import TaskConfig, team_starts

Cell = tuple[int, int]


class EvaluationError(Exception):
    """A bad argument or input: reported as one line (the command line exits with status 2)."""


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


def method_rng(seed: int, map_name: str, episode: int, label: str, common_random_numbers: bool = False,
               robots: int = 0) -> np.random.Generator:
    """The random numbers of one method in one episode (see the module docstring); a team job
    (``robots`` > 0) adds its robot count to the key."""
    key = [seed, stable_id(map_name), episode] + ([robots] if robots else [])
    return np.random.default_rng(key if common_random_numbers else key + [stable_id(label)])


def job_key(job: Job) -> tuple:
    """What identifies an episode in ``episodes.jsonl`` (and so what a resumed run skips)."""
    return (job.method, job.map_name, job.episode, job.robots or 0)


def row_key(row: dict[str, Any]) -> tuple:
    """:func:`job_key` of an ``episodes.jsonl`` row."""
    return (row["method"], row["map"], row["episode"], row.get("robots", 0))


def make_jobs(maps: Sequence[tuple[str, GridMap]], methods: Sequence[str], episodes: int, seed: int,
              starts: Sequence[Cell] | None = None, common_random_numbers: bool = False,
              robots: Sequence[int] = (), team: Sequence[str] = ()) -> list[Job]:
    """Every (map, method, robot count, episode) of an evaluation, all methods from the same start
    cells. Each method runs with every count of ``robots`` (default: one robot): with one robot a
    single-robot job (no team record, its draws keyed without the count), with N > 1 a team job
    of N from the same team starts as every other method; the ``team`` methods (the old team
    names, :func:`lags_rl.methods.is_legacy_team_name`) run a team job at every count, one robot
    included, as they always did."""
    counts = list(robots) or [1]
    jobs = []
    for path, grid_map in maps:
        cells = episode_starts(grid_map, episodes, seed, starts)
        for method in methods if 1 in counts else ():
            if method in team:
                continue
            for e, start in enumerate(cells):
                jobs.append(Job(method, str(path), grid_map.name, e, start, seed, common_random_numbers))
        for n in counts:
            runs = [method for method in methods if method in team or n > 1]
            if not runs:
                continue
            team_cells = team_episode_starts(grid_map, n, episodes, seed, starts)
            for method in runs:
                for e, cells_e in enumerate(team_cells):
                    jobs.append(Job(method, str(path), grid_map.name, e, cells_e[0], seed, common_random_numbers,
                                    robots=n, starts=tuple(cells_e)))
    return jobs
