"""What an exploration method is, how an episode of one runs, and the method registry.

A method is anything with ``run(grid_map, start, settings, rng) -> EpisodeResult`` (a team
method, ``team = True``: ``run(grid_map, starts, ...)`` with one start per robot). Most are
*explorers*: subclasses of :class:`Explorer` that look at the world and return the next
target (or ``None`` to stop); :meth:`Explorer.run` drives them. A method that is not an
explorer (the known-map oracle) overrides ``run`` itself. Methods register by name
(:func:`register_method`) so the evaluation takes new ones without change.

One name, every team size: each method class declares the team sizes it runs
(``team_sizes``, a range of robot counts). A rule whose team version is another class registers
that class under the same name (``register_method(name, team_variant=True)``): ``nf`` with one
robot is :class:`~lags_rl.methods.nf.NearestFrontier`, with four the team rule
:class:`~lags_rl.methods.team.TeamNearestFrontier` (:func:`method_class`). The names the team
rules had before (``mr-nf``, ``mr-learned``, ``lags-pointer``, ...) stay registered as
deprecated aliases (:data:`DEPRECATED`): they run exactly as they always did.
"""

from __future__ import annotations

import inspect
import time
from typing import Any, Callable

import numpy as np

from envs import ExplorationWorld, GridMap
from envs.task import MAX_ROBOTS

from ..episode import STOP_REASONS, Cell, EpisodeResult, EpisodeSettings, path_length_to

__all__ = ["ANY_TEAM", "DEPRECATED", "METHODS", "ONE_ROBOT", "STOP_REASONS", "TEAM_VARIANTS", "Cell", "EpisodeResult",
           "EpisodeSettings", "Explorer", "describe_sizes", "is_legacy_team_name", "make_method", "method_class",
           "path_length_to", "register_method", "team_sizes"]

ONE_ROBOT = range(1, 2)  # the team sizes of a single-robot method
ANY_TEAM = range(1, MAX_ROBOTS + 1)  # ... of a team rule: 1 to envs.task.MAX_ROBOTS robots


class Explorer:
    """Base class of methods that pick one target after another on the belief."""

    name = "explorer"
    team_sizes = ONE_ROBOT

    def reset(self, world: ExplorationWorld, rng: np.random.Generator) -> None:
        """Called once per episode, after the first scan."""

    def decide(self, world: ExplorationWorld, rng: np.random.Generator) -> Cell | None:
        """The next target cell (reachable over known-free cells), or None to stop."""
        raise NotImplementedError

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings, rng: np.random.Generator) -> EpisodeResult:
        world = ExplorationWorld(grid_map, start=start, sensor=settings.sensor(), trace_cells=True)
        self.reset(world, rng)
        decide_s, steps, stop_reason = 0.0, 0, "max_steps"
        while steps < settings.max_steps:
            tic = time.perf_counter()
            target = self.decide(world, rng)
            decide_s += time.perf_counter() - tic
            steps += 1
            if target is None:
                stop_reason = self.stop_reason(world)
                break
            world.move_to(target)
        return EpisodeResult.from_world(world, steps, stop_reason, decide_s, settings.rho)

    def stop_reason(self, world: ExplorationWorld) -> str:
        """Why a ``None`` decision ended the episode: heuristics run out of candidates."""
        return "no_candidates"


METHODS: dict[str, Callable[..., Any]] = {}  # name -> the class that runs it (with one robot, for a rule with a team variant)
TEAM_VARIANTS: dict[str, Callable[..., Any]] = {}  # name -> the class that runs it with more robots
DEPRECATED: dict[str, str] = {}  # an old name -> its new spelling (printed in its deprecation line)


def register_method(name: str, *, team_variant: bool = False, deprecated: str | None = None):
    """Class decorator: make a method constructible by name. ``team_variant=True``: the class
    runs the rule ``name`` with the robot counts of its ``team_sizes`` that the class registered
    as ``name`` does not run. ``deprecated``: ``name`` is an old name, kept so that published
    commands still run; the evaluation prints one line naming ``deprecated``, its new spelling."""

    def decorate(cls):
        if team_variant:
            TEAM_VARIANTS[name] = cls
            return cls
        METHODS[name] = cls
        if deprecated is None or "name" not in vars(cls):  # an old alias does not rename the class
            cls.name = name
        if deprecated is not None:
            DEPRECATED[name] = deprecated
        return cls

    return decorate


def _check_known(name: str) -> None:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r} (known: {', '.join(sorted(METHODS))})")


def team_sizes(name: str) -> list[int]:
    """The robot counts the method ``name`` runs with (its class's and its team variant's)."""
    _check_known(name)
    classes = [METHODS[name]] + ([TEAM_VARIANTS[name]] if name in TEAM_VARIANTS else [])
    return sorted({n for cls in classes for n in cls.team_sizes})


def describe_sizes(sizes: list[int]) -> str:
    """[1] -> "1", [1, ..., 8] -> "1-8", [1, 2, 4] -> "1, 2, 4"."""
    if len(sizes) > 2 and sizes == list(range(sizes[0], sizes[-1] + 1)):
        return f"{sizes[0]}-{sizes[-1]}"
    return ", ".join(map(str, sizes))


def method_class(name: str, robots: int = 1):
    """The class that runs ``name`` with ``robots`` robots; ValueError (one line naming the method
    and the team sizes it runs) for a count it does not run."""
    _check_known(name)
    for cls in (METHODS[name], TEAM_VARIANTS.get(name)):
        if cls is not None and robots in cls.team_sizes:
            return cls
    sizes = team_sizes(name)
    runs = "one robot only" if sizes == [1] else f"{describe_sizes(sizes)} robots"
    raise ValueError(f"{name} runs with {runs} (team sizes: {describe_sizes(sizes)}), not {robots}")


def is_legacy_team_name(name: str) -> bool:
    """An old team-method name (``mr-nf``, ...): it runs as a team of its robot count even with one
    robot (its record and draws as before), where a new name with one robot runs alone."""
    return name in DEPRECATED and bool(getattr(METHODS[name], "team", False))


def make_method(name: str, robots: int = 1, **options):
    """A registered method by name for a team of ``robots``, e.g. ``make_method("nf")`` or
    ``make_method("nf", robots=4)`` (the team rule). A rule's team variant gets the rule's own
    defaults for the options both take (``lags-fixed``'s omega 0.5 with any number of robots); an
    option the class for ``robots`` does not take is a one-line ValueError."""
    cls = method_class(name, robots)
    params = inspect.signature(cls).parameters
    unknown = [key for key in options if key not in params]
    if unknown:
        raise ValueError(f"{name} with {robots} robot(s) has no option {unknown[0]!r} "
                         f"(options: {', '.join(params) or 'none'})")
    if cls is not METHODS[name]:  # the team variant: the rule's defaults where the variant's differ
        base = inspect.signature(METHODS[name]).parameters
        for key, param in params.items():
            if key not in options and key in base and base[key].default is not inspect.Parameter.empty:
                options = {**options, key: base[key].default}
    method = cls(**options)
    if getattr(method, "name", None) != name:
        method.name = name  # messages name the method as it was asked for
    return method
