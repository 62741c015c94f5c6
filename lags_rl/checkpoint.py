"""Checkpoints: save (atomically), load, export for shipping, and the config they carry.

A checkpoint is a ``torch.save``'d dict: ``model`` (the agent's state dict), ``optimizer`` and
``scheduler`` (None in an exported, evaluation-only copy), ``counters`` (updates, frames,
episodes), ``config`` (the run's :class:`~lags_rl.config.TrainConfig` as plain data),
``config_version`` and ``torch_rng``: tensors and plain data only, so :func:`load_checkpoint`
reads it with ``torch.load(weights_only=True)`` and a file that holds code is refused. Checkpoints written before the config tree was unified
(version 1) load too: :func:`lags_rl.config.config_from_dict` upgrades their config.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from envs.atomic import atomic_path

from .config import CONFIG_VERSION, TrainConfig, config_from_dict, to_dict

REQUIRED_KEYS = ("model", "optimizer", "scheduler", "counters", "config")


class CheckpointError(RuntimeError):
    """A missing, unreadable or unsuitable checkpoint file: a one-line message naming it."""


def save_atomic(state: dict[str, Any], path: str | Path) -> None:
    """torch.save through a temporary file in the same folder, then rename over ``path``."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def save_checkpoint(path: str | Path, agent: torch.nn.Module, optimizer, scheduler, config: TrainConfig,
                    counters: dict[str, int]) -> None:
    """Everything a run needs to continue, written atomically."""
    save_atomic({
        "version": 1,
        "config_version": CONFIG_VERSION,
        "model": agent.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "counters": dict(counters),
        "config": to_dict(config),
        "torch_rng": torch.get_rng_state(),
    }, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint written by :func:`save_checkpoint` or :func:`export_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        # weights_only: tensors and plain data only, so a checkpoint from a stranger cannot run code
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        # one line: torch's first sentence (its weights_only report runs to a dozen lines)
        detail = re.split(r"(?<=\.)\s", (str(exc).strip().splitlines() or [""])[0], maxsplit=1)[0]
        if detail.startswith("Weights only load failed"):
            detail = "not a torch.save file of tensors and plain data, refused by torch.load(weights_only=True)"
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {detail})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a lags-rl checkpoint (a {type(state).__name__}, not a dict)")
    missing = set(REQUIRED_KEYS) - set(state)
    if missing:
        raise CheckpointError(f"{path}: not a lags-rl checkpoint (missing {', '.join(sorted(missing))})")
    return state


def load_weights(module: torch.nn.Module, weights: Any, path: str | Path, network: str) -> None:
    """``module.load_state_dict(weights)``, or one :class:`CheckpointError` line naming ``path``,
    the ``network`` it was meant for and the first mismatch (a missing, extra or differently
    shaped tensor) instead of torch's many-line report."""
    if not isinstance(weights, dict):
        raise CheckpointError(f"{path}: its model is a {type(weights).__name__}, not a state dict")
    own = module.state_dict()
    problems = [f"{key} is {_shape(weights[key])} in the file, {_shape(value)} in the network"
                for key, value in own.items() if key in weights and _shape(weights[key]) != _shape(value)]
    problems += [f"{key} is missing from the file" for key in own if key not in weights]
    problems += [f"{key} is in the file, not in the network" for key in weights if key not in own]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise CheckpointError(f"{path}: its weights do not fit {network}: {problems[0]}{more}")
    try:
        module.load_state_dict(weights)
    except (RuntimeError, TypeError, ValueError) as exc:  # e.g. a value that is not a tensor
        raise CheckpointError(f"{path}: its weights do not load into {network} ({str(exc).splitlines()[0]})") from None


def _shape(value: Any) -> tuple[int, ...] | None:
    return tuple(value.shape) if hasattr(value, "shape") else None


def is_resumable(state: dict[str, Any]) -> bool:
    """False for an exported (model-only) checkpoint."""
    return state.get("optimizer") is not None


def config_of(state: dict[str, Any], overrides=()) -> TrainConfig:
    """The run config stored in a checkpoint (paths as stored, not looked up)."""
    return config_from_dict(state["config"], overrides)


def export_checkpoint(source: str | Path, target: str | Path) -> None:
    """A small copy of a training checkpoint for shipping: model, counters and config only
    (no optimiser or scheduler state, so it evaluates but does not resume)."""
    state = load_checkpoint(source)
    target = Path(target)
    if target.exists() and target.resolve() == Path(source).resolve():
        raise CheckpointError(f"{target}: refusing to export a checkpoint onto itself (it would stop being resumable)")
    if target.is_file():
        try:
            earlier = load_checkpoint(target)
        except CheckpointError:
            earlier = None
        if earlier is not None and is_resumable(earlier):
            raise CheckpointError(f"{target}: refusing to replace a resumable checkpoint with an exported copy; "
                                  f"choose another file")
    small = {k: state[k] for k in ("model", "counters", "config")}
    small.update(version=state.get("version", 1), config_version=state.get("config_version", 1),
                 optimizer=None, scheduler=None, exported_from=str(source))
    save_atomic(small, target)
