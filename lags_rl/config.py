"""Run configurations: YAML files in ``configs/`` loaded into typed dataclasses.

A config is a tree of dataclasses (see :class:`TrainConfig`). ``load_config(path, overrides)``
reads the YAML, applies ``key=value`` overrides with dotted keys (``optim.lr=3e-4``,
``env.maps=[maps/train]``), checks every key exists and every value has the declared type, and
raises :class:`ConfigError` naming the key (and the file) otherwise.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml


class ConfigError(ValueError):
    """An unknown key, a wrong type or an unreadable config file."""


@dataclass
class EnvConfig:
    maps: list[str] = field(default_factory=lambda: ["maps/train"])  # one worker per map
    image_size: list[int] = field(default_factory=lambda: [96, 96])  # maps are padded to this
    max_steps: int = 60  # decisions per episode before truncation
    sensor_radius: float = 20.0
    sensor_beams: int = 720
    rho: float = 0.95  # explored rate above which stopping is rewarded (eq. 12)
    path_weight: float = 0.1
    candidate_plane: str = "binary"  # image plane 3: "binary" (paper) or "gain" (MI-weighted)

    def __post_init__(self) -> None:
        from envs.task import CANDIDATE_PLANES

        if self.candidate_plane not in CANDIDATE_PLANES:
            raise ConfigError(f"env.candidate_plane: expected one of {', '.join(CANDIDATE_PLANES)}, "
                              f"got {self.candidate_plane!r}")


@dataclass
class SamplerConfig:
    source: str = "bo"  # candidate source: bo, dense or frontier
    options: dict[str, Any] = field(default_factory=dict)  # passed to the source
    max_candidates: int = 25


@dataclass
class ModelConfig:
    hidden: int = 256  # FC and LSTM size (Table 3)
    eta: float = 0.75  # weight of the global score (eq. 14)
    use_local: bool = True  # False for the GS baseline (global term only)
    gain_high: float = 0.7  # I_ht as a share of the most a scan can reveal (eq. 11)
    gain_low: float = 0.02  # I_lt as a share of the same
    min_clearance: int = 1  # candidates closer to a known obstacle score -1 locally


@dataclass
class LossConfig:
    gamma: float = 0.99
    lmbda: float = 0.95  # GAE lambda (1.0 = n-step returns)
    critic_coeff: float = 0.5  # alpha (Table 2)
    entropy_coeff: float = 0.01  # beta (Table 2)
    max_grad_norm: float = 40.0


@dataclass
class OptimConfig:
    lr: float = 1e-4
    lr_end: float = 1e-6  # polynomial decay to this
    decay_power: float = 1.0
    total_frames: int = 200_000


@dataclass
class CollectorConfig:
    frames_per_batch: int = 30  # T (Table 2), per worker
    workers: int | None = None  # None: one per map
    device: str = "cpu"


@dataclass
class LoggerConfig:
    run_name: str = "lags"
    log_dir: str = "runs"
    eval_every: int = 200  # updates between evaluations on the test maps (0 = never)
    eval_maps: list[str] = field(default_factory=lambda: ["maps/test"])
    eval_episodes: int = 2
    image_every: int = 100  # updates between rollout images
    checkpoint_every: int = 100  # updates between checkpoints


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    time_limit_minutes: float | None = None  # stop (and save) after this much wall time


# ------------------------------------------------------------------------------- loading
def check_type(value: Any, annotation: Any, key: str) -> Any:
    """``value`` converted to ``annotation`` where that is lossless, or ConfigError."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return check_type(value, option, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: expected {annotation}, got {value!r}")
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (item,) = typing.get_args(annotation) or (Any,)
        return [check_type(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return dict(value)
    if annotation is Any:
        return value
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if annotation is float and isinstance(value, str):  # YAML reads "3e-4" (no dot) as a string
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"{key}: expected float, got {value!r}") from None
    if annotation in (int, float, str, bool):
        if isinstance(value, annotation) and not (annotation is int and isinstance(value, bool)):
            return value
        raise ConfigError(f"{key}: expected {annotation.__name__}, got {value!r}")
    return value


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        key = f"{prefix}{unknown[0]}"
        raise ConfigError(f"unknown config key {key!r} (known under {prefix or 'the top level'}: {', '.join(sorted(known))})")
    values = {}
    for name in known & set(data):
        annotation = hints[name]
        if dataclasses.is_dataclass(annotation):
            if not isinstance(data[name], dict):
                raise ConfigError(f"{prefix}{name}: expected a mapping, got {data[name]!r}")
            values[name] = _build(annotation, data[name], f"{prefix}{name}.")
        else:
            values[name] = check_type(data[name], annotation, f"{prefix}{name}")
    return cls(**values)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"optim.lr=3e-4"`` -> (["optim", "lr"], 0.0003); the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    if not key.strip():
        raise ConfigError(f"override {text!r}: empty key")
    return key.strip().split("."), yaml.safe_load(raw) if raw.strip() else ""


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Set dotted keys in a nested dict (the dataclass check happens afterwards)."""
    for text in overrides:
        path, value = parse_override(text)
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {part} is not a section")
        node[path[-1]] = value
    return data


def load_config(path: str | Path | None, overrides: Sequence[str] = (), cls: type = TrainConfig) -> Any:
    """The config in ``path`` (None: the defaults) with ``key=value`` overrides applied."""
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: no such config file")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({exc})".replace("\n", " ")) from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: the top level must be a mapping")
    data = apply_overrides(data, overrides)
    try:
        return _build(cls, data, "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}" if path is not None else str(exc)) from None


def to_dict(config: Any) -> dict[str, Any]:
    """The config as plain data (for YAML, checkpoints and TensorBoard hparams)."""
    return dataclasses.asdict(config)


def dump_config(config: Any) -> str:
    return yaml.safe_dump(to_dict(config), sort_keys=False)
