"""An evaluation's output folder: ``episodes.jsonl`` (one row per episode) and ``figure_data.jsonl``
(what the figures draw), appended and flushed as each episode finishes; ``settings.json`` (the
options every episode of the folder shares); and the rules for a folder that already holds
results (refused, resumed or overwritten)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from envs.atomic import write_text_atomic

from .jobs import EvaluationError, row_key

EPISODES = "episodes.jsonl"
FIGURE_DATA = "figure_data.jsonl"  # per episode: what the figures draw (trace, targets, driven cells)
OUTPUTS = (EPISODES, FIGURE_DATA, "summary.csv", "summary_by_size.csv", "summary_pooled.csv", "summary_team.csv",
           "summary_by_robots.csv", "summary_by_robots_pooled.csv", "coverage.png", "scaling.png", "paths_*.png")
SETTINGS_FILE = "settings.json"  # the options every episode of a folder must share (checked by --resume)


def figure_record(result: dict[str, Any]) -> dict[str, Any]:
    """The ``figure_data.jsonl`` line of an episode's result: its key and everything but the row,
    arrays as lists."""
    def plain(value):
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return {"key": list(row_key(result["row"])), **{k: plain(v) for k, v in result.items() if k != "row"}}


class EpisodeWriter:
    """Appends every finished episode to ``episodes.jsonl`` and ``figure_data.jsonl`` of ``out``,
    flushed at once, so that whatever happens next the episode is kept."""

    def __init__(self, out: Path) -> None:
        self.rows = open(out / EPISODES, "a")
        self.figures = open(out / FIGURE_DATA, "a")

    def write(self, result: dict[str, Any]) -> None:
        self.rows.write(json.dumps(result["row"]) + "\n")
        self.rows.flush()
        self.figures.write(json.dumps(figure_record(result)) + "\n")
        self.figures.flush()

    def close(self) -> None:
        self.rows.close()
        self.figures.close()

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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
    if resume and (out / EPISODES).exists() and stored_path.exists():
        try:
            stored = json.loads(stored_path.read_text())
        except (OSError, ValueError) as exc:
            raise EvaluationError(f"--resume: {stored_path}: unreadable ({exc}); --overwrite to start again") from None
        for key, value in settings.items():
            if key in stored and stored[key] != value:
                flag = "--" + key.replace("_", "-")
                raise EvaluationError(f"--resume: {out} was run with {flag} {_shown(stored[key])}, not "
                                      f"{_shown(value)}; give the same {flag}, or --overwrite / another --out")
    if resume and (out / EPISODES).exists():
        figures = {}
        if (out / FIGURE_DATA).exists():
            for line in (out / FIGURE_DATA).read_text().splitlines():
                if line.strip():
                    record = json.loads(line)
                    figures[tuple(record.pop("key"))] = record
        for line in (out / EPISODES).read_text().splitlines():
            if not line.strip():
                continue
            row = json.loads(line)
            if row.get("seed") != seed:
                raise EvaluationError(f"--resume: {out / EPISODES} was run with --seed {row.get('seed')}, "
                                      f"not {seed}")
            recorded[row_key(row)] = {"row": row, **figures.get(row_key(row), {"targets": [], "trace": [],
                                                                                "driven_cells": []})}
    keep = {EPISODES, FIGURE_DATA} if resume else set()
    for path in earlier:
        if path.name not in keep:
            path.unlink()
    write_text_atomic(stored_path, json.dumps({"seed": seed, **settings}, indent=1) + "\n")
    if resume:  # rewrite both files from what was read (a line cut short by a kill is dropped)
        write_text_atomic(out / EPISODES, "".join(json.dumps(r["row"]) + "\n" for r in recorded.values()))
        write_text_atomic(out / FIGURE_DATA, "".join(json.dumps(figure_record(r)) + "\n" for r in recorded.values()))
    return recorded


def _shown(value: Any) -> Any:
    """An option's value as a message shows it: a flag as on / off."""
    return ("on" if value else "off") if isinstance(value, bool) else value
