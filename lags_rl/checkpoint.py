"""Checkpoints: save (atomically), load, export for shipping, and the config they carry.

A checkpoint is a ``torch.save``'d dict: ``model`` (the agent's state dict), ``optimizer`` and
``scheduler`` (None in an exported, evaluation-only copy), ``counters`` (updates, frames,
episodes), ``config`` (the run's :class:`~lags_rl.config.TrainConfig` as plain data),
``config_version`` and ``torch_rng``: tensors and plain data only, so :func:`load_checkpoint`
reads it with ``torch.load(weights_only=True)`` and a file that holds code is refused. Checkpoints written before the config tree was unified
(config version 1) load too: :func:`lags_rl.config.config_from_dict` upgrades their config.

``version`` is the layout of the weights. Version 1 candidate pointers trained with one robot read
3 image planes and had K + 1 actions; since version 2 the network has the team layout at every
team size (5 planes, K + 2 actions, :mod:`lags_rl.team_env`), and :func:`upgrade_model` brings an
older one to it on load with outputs unchanged: zero weights for the two teammate planes (empty
with one robot) and a zero "continue" logit (masked with one robot). Since version 3 each
candidate has two more features (the rule's normalised distance and local score,
:func:`lags_rl.models.candidate_features`); an older pointer gets zero weights for them.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from envs.atomic import atomic_path

from .config import CONFIG_VERSION, TrainConfig, config_from_dict
from .dataclass_tree import to_dict
from .models import CANDIDATE_FEATURES, zero_feature_columns

REQUIRED_KEYS = ("model", "optimizer", "scheduler", "counters", "config")
CHECKPOINT_VERSION = 3  # 2: the candidate pointer has the team layout at every team size; 3: 9 candidate features (upgrade_model)
TEAM_PLANES, TEAM_EXTRA_ACTIONS = 5, 2  # image planes and extra actions (stop, continue) of the team layout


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
        "version": CHECKPOINT_VERSION,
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
    return upgrade_model(state)


def upgrade_model(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` with its weights in the layout of :data:`CHECKPOINT_VERSION` (see the module
    docstring): a version-1 candidate pointer's first convolution gets zero weights for the
    missing image planes and its extra-action layer a zero "continue" row, and an older than
    version-3 one zero weights for the new candidate features, so every output it gave is
    unchanged. Other networks are unchanged; the optimiser state is kept as it is (Adam's
    moments of a padded tensor restart at zero for the new entries)."""
    if state.get("version", 1) >= CHECKPOINT_VERSION:
        return state
    model = dict(state["model"]) if isinstance(state["model"], dict) else state["model"]
    config = state.get("config")
    kind = config.get("model", {}).get("kind", "lags") if isinstance(config, dict) else None
    if kind == "candidate" and isinstance(model, dict):
        for key, value in list(model.items()):
            if key.endswith("conv.0.weight") and value.ndim == 4 and value.shape[1] < TEAM_PLANES:
                model[key] = torch.cat([value, value.new_zeros(value.shape[0], TEAM_PLANES - value.shape[1],
                                                               *value.shape[2:])], 1)
            elif key.endswith("extra.weight") and value.shape[0] < TEAM_EXTRA_ACTIONS:
                model[key] = torch.cat([value, value.new_zeros(TEAM_EXTRA_ACTIONS - value.shape[0], value.shape[1])])
            elif key.endswith("extra.bias") and value.shape[0] < TEAM_EXTRA_ACTIONS:
                model[key] = torch.cat([value, value.new_zeros(TEAM_EXTRA_ACTIONS - value.shape[0])])
            elif key.endswith("phi.0.weight") and value.shape[1] < CANDIDATE_FEATURES:
                model[key] = zero_feature_columns(value, CANDIDATE_FEATURES)
        if state.get("optimizer"):
            state = {**state, "optimizer": _padded_adam_state(state["optimizer"], state["model"], model)}
    return {**state, "model": model, "version": CHECKPOINT_VERSION}


def _padded_adam_state(optimizer: dict[str, Any], before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """The optimiser state for ``after``'s weights: parameter i of the optimiser is entry i of the
    state dict (the candidate pointer has no buffers), and each moment of a padded weight is
    padded with zeros as the weight was."""
    keys = list(after)
    groups = [i for group in optimizer.get("param_groups", ()) for i in group.get("params", ())]
    if len(groups) != len(keys):
        return optimizer  # not the layout this upgrade knows: left for load_state_dict to judge
    out = {**optimizer, "state": {}}
    for index, entry in optimizer.get("state", {}).items():
        key = keys[groups.index(index)] if index in groups else None
        grown = key is not None and before[key].shape != after[key].shape
        padded = {}
        for name, value in entry.items():
            if grown and torch.is_tensor(value) and value.shape == before[key].shape:
                fresh = value.new_zeros(after[key].shape)
                fresh[tuple(slice(0, n) for n in value.shape)] = value
                value = fresh
            padded[name] = value
        out["state"][index] = padded
    return out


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
