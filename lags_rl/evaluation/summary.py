"""Summaries of ``episodes.jsonl`` rows: paper Table 4 per method and map (or size class), the
team table per (method, robots, size class), and their CSV / Markdown text.

``summary_by_robots.csv`` is the one table of every run: one row per (method, robot count, size
class), single-robot and team episodes alike (:func:`as_team_rows`: with one robot the makespan is
the path length). ``summary.csv`` / ``summary_by_size.csv`` (the single-robot episodes) and
``summary_team.csv`` (the team episodes) are written beside it as they always were.

Every ratio is a ratio of sums over the episodes where both sides reached the rate (the sum of
the method's path to 95 % over the sum of the reference's), never a mean of per-episode ratios.
"""

from __future__ import annotations

import csv
import io
import statistics
from collections import defaultdict
from typing import Any, Iterable, Sequence

from envs import GridMap
from lags_rl.episode import path_length_to

SUMMARY_FIELDS = [
    "method", "map", "episodes", "path_length", "explored_rate", "efficiency",
    "path_length_to_95", "reached_95", "ratio_to_nf_95", "ratio_to_oracle_95", "ratio_to_reference_95",
    "ratio_to_reference_95_low", "ratio_to_reference_95_high", "end_over_95", "decision_ms",
]

BOOTSTRAP_DRAWS = 2000  # resamples of the maps for the interval of ratio_to_reference_95 (seed 0)

TEAM_SUMMARY_FIELDS = [
    "method", "robots", "size", "episodes", "makespan_to_95", "makespan_to_99", "makespan", "path_length",
    "explored_rate", "reached_95", "ratio_to_1_robot_95", "ratio_to_mr_nf_95", "ratio_to_reference_95",
    "ratio_to_reference_95_low", "ratio_to_reference_95_high", "decision_ms",
]


# summary_by_robots.csv: the team table's columns with the path to 95 % and the ratio to nf beside
BY_ROBOTS_FIELDS = [
    "method", "robots", "size", "episodes", "makespan_to_95", "makespan_to_99", "makespan", "path_length",
    "path_length_to_95", "explored_rate", "reached_95", "ratio_to_1_robot_95", "ratio_to_nf_95",
    "ratio_to_reference_95", "ratio_to_reference_95_low", "ratio_to_reference_95_high", "decision_ms",
]


def size_of(grid_map: GridMap) -> str:
    """A map's size class, "HxW" (the key of ``summary_by_size.csv`` and the team table)."""
    return f"{grid_map.height}x{grid_map.width}"


def add_sizes(rows: list[dict[str, Any]], maps: Sequence[GridMap]) -> list[dict[str, Any]]:
    """Copies of the rows with the ``size`` of their map ("HxW"), the key of summary_by_size."""
    sizes = {m.name: size_of(m) for m in maps}
    return [{**row, "size": sizes[row["map"]]} for row in rows]


def _mean(values: Iterable[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return float(statistics.fmean(kept)) if kept else None


def ratio_of_sums(pairs: Iterable[tuple[float | None, float | None]]) -> float | None:
    """sum(a) / sum(b) over the pairs where both reached the rate (a is not None, b > 0)."""
    kept = [(a, b) for a, b in pairs if a is not None and b]
    return sum(a for a, _ in kept) / sum(b for _, b in kept) if kept else None


def interval_over_maps(pairs: Iterable[tuple[str, float | None, float | None]]) -> tuple[float | None, float | None]:
    """The 95 % percentile bootstrap interval of the ratio of sums over ``(map, a, b)`` pairs,
    resampling the maps (each map's pairs stay together; :data:`BOOTSTRAP_DRAWS` draws, seed 0,
    ``scipy.stats.bootstrap``); ``(None, None)`` with fewer than two maps. The maps are taken in
    name order, so the interval does not depend on the order of the pairs (of the rows of
    ``episodes.jsonl``, which a resumed evaluation appends to)."""
    import numpy as np
    from scipy.stats import bootstrap

    a_sums: dict[str, float] = defaultdict(float)
    b_sums: dict[str, float] = defaultdict(float)
    for name, a, b in pairs:
        if a is not None and b:
            a_sums[name] += a
            b_sums[name] += b
    if len(a_sums) < 2:
        return None, None
    names = sorted(a_sums)
    a, b = np.array([a_sums[name] for name in names]), np.array([b_sums[name] for name in names])
    result = bootstrap((a, b), lambda x, y, axis=-1: x.sum(axis) / y.sum(axis), paired=True, vectorized=True,
                       n_resamples=BOOTSTRAP_DRAWS, method="percentile", rng=np.random.default_rng(0))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def summarise(rows: list[dict[str, Any]], key: str, reference_method: str | None = None) -> list[dict[str, Any]]:
    """One row per (method, ``row[key]``): means over episodes, and path-to-95 ratios.

    The ratios are over the episodes where both the method and the reference (nf, the oracle's
    0.95 tour, or ``reference_method``: ``--reference``) reached 95 %: mean path of the method
    / mean path of the reference. ``end_over_95``: over the method's episodes that reached 95 %
    after driving, the path at its end (where it stopped) over its path to 95 %, a ratio of sums;
    1.0 is a stop right at 95 %. ``ratio_to_reference_95_low`` / ``_high``: the 95 % bootstrap
    interval of ``ratio_to_reference_95`` over the group's maps (:func:`interval_over_maps`; empty
    for one map).
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["method"], row[key])].append(row)
    reference = {(r["map"], r["episode"], r["method"]): r["path_length_to_95"] for r in rows}

    def ratio(group: list[dict[str, Any]], ref_method: str) -> float | None:
        return ratio_of_sums((r["path_length_to_95"], reference.get((r["map"], r["episode"], ref_method))) for r in group)

    out = []
    for (method, name), group in groups.items():
        low, high = (interval_over_maps((r["map"], r["path_length_to_95"],
                                         reference.get((r["map"], r["episode"], reference_method))) for r in group)
                     if reference_method else (None, None))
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
            "ratio_to_reference_95_low": low,
            "ratio_to_reference_95_high": high,
        })
    return out


def summarise_pooled(rows: list[dict[str, Any]], reference_method: str | None = None) -> list[dict[str, Any]]:
    """:func:`summarise` over every map at once: one row per method, ``map`` = ``"all"``, its
    interval resampling all the maps (``summary_pooled.csv``, the eval/ curves of a training run)."""
    return summarise([{**r, "pooled": "all"} for r in rows], "pooled", reference_method)


def as_team_rows(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of episode results (``{"row": ..., "trace": ...}``) with the team fields: a team
    episode's row as it is, a single-robot one's as a team of one: ``robots`` 1, the makespan its
    path length, the makespan to 95 % its path to 95 % (for the oracle its 0.95 tour, as the team
    oracle's) and to 99 % the path length at which its trace first reached 0.99."""
    out = []
    for result in results:
        row = result["row"]
        if "robots" not in row:
            trace = result.get("trace") or []
            row = {**row, "robots": 1, "makespan": row["path_length"],
                   "makespan_to_95": row["path_length_to_95"], "makespan_to_99": path_length_to(trace, 0.99)}
        out.append(row)
    return out


def summarise_team(rows: list[dict[str, Any]], maps: Sequence[GridMap], nf: str = "nf",
                   reference_method: str | None = None, pooled: bool = False) -> list[dict[str, Any]]:
    """One row per (method, robot count, map size) of team episodes (with ``pooled``, per (method,
    robot count) over every map at once, ``size`` = ``"all"``, the interval resampling all the
    maps: ``summary_by_robots_pooled.csv``): means over episodes (the
    makespans over those that reached the rate), the share that reached 95 %, and the ratios of
    makespan to 95 %: to the same method with one robot (``ratio_to_1_robot_95``), to ``mr-nf``
    (``ratio_to_mr_nf_95``), to ``nf`` (``ratio_to_nf_95``; its old name ``mr-nf`` where the
    rows hold no ``nf``) and to ``reference_method`` (``--reference``; ``ratio_to_reference_95``
    with its bootstrap interval over the group's maps, :func:`interval_over_maps`) with as many
    robots, each over the episodes where both reached 95 % (sum of the method's / sum of the
    reference's).
    """
    if not any(r["method"] == nf for r in rows):
        nf = "mr-nf"
    sizes = {m.name: "all" if pooled else size_of(m) for m in maps}
    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["method"], row["robots"], sizes[row["map"]])].append(row)
    reference = {(r["method"], r["robots"], r["map"], r["episode"]): r["makespan_to_95"] for r in rows}

    def ratio(group: list[dict[str, Any]], method: str | None, robots: int | None) -> float | None:
        return ratio_of_sums((r["makespan_to_95"],
                              reference.get((method or r["method"], robots or r["robots"], r["map"], r["episode"])))
                             for r in group)

    methods = list(dict.fromkeys(r["method"] for r in rows))
    order = sorted(groups, key=lambda k: ([int(v) for v in k[2].split("x") if v.isdigit()], methods.index(k[0]), k[1]))
    out = []
    for method, robots, size in order:  # by size, then method (as listed), then robot count
        group = groups[(method, robots, size)]
        low, high = (interval_over_maps((r["map"], r["makespan_to_95"],
                                         reference.get((reference_method, r["robots"], r["map"], r["episode"])))
                                        for r in group) if reference_method else (None, None))
        out.append({
            "method": method,
            "robots": robots,
            "size": size,
            "episodes": len(group),
            "makespan_to_95": _mean(r["makespan_to_95"] for r in group),
            "makespan_to_99": _mean(r["makespan_to_99"] for r in group),
            "makespan": _mean(r["makespan"] for r in group),
            "path_length": _mean(r["path_length"] for r in group),
            "path_length_to_95": _mean(r["path_length_to_95"] for r in group),
            "explored_rate": _mean(r["explored_rate"] for r in group),
            "reached_95": sum(r["makespan_to_95"] is not None for r in group) / len(group),
            "ratio_to_1_robot_95": ratio(group, None, 1),
            "ratio_to_mr_nf_95": ratio(group, "mr-nf", None),
            "ratio_to_nf_95": ratio(group, nf, None),
            "ratio_to_reference_95": ratio(group, reference_method, None) if reference_method else None,
            "ratio_to_reference_95_low": low,
            "ratio_to_reference_95_high": high,
            "decision_ms": _mean(r["decision_ms"] for r in group),
        })
    return out


def csv_text(rows: list[dict[str, Any]], fields: list[str]) -> str:
    """The ``fields`` of the rows as CSV (floats with 4 decimals, None empty)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) else ("" if v is None else v))
                         for k, v in ((k, row[k]) for k in fields)})
    return buffer.getvalue()


def markdown_table(rows: list[dict[str, Any]], fields: list[str]) -> str:
    """The rows as a Markdown table (floats with 3 decimals)."""
    lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    for row in rows:
        cells = [f"{row[f]:.3f}" if isinstance(row[f], float) else ("" if row[f] is None else str(row[f])) for f in fields]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
