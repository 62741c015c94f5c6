"""A tree of typed dataclasses to and from plain data: the machinery under :mod:`lags_rl.config`.

:func:`build` makes a dataclass from a nested dict, checking every key and converting every value
to its declared type where that is lossless (:func:`check_type`); dotted ``key=value`` overrides
are parsed as YAML (:func:`parse_override`), checked against the tree (:func:`check_override_keys`)
and applied (:func:`apply_overrides`). The way back: :func:`to_dict`, :func:`dump_config`, and
:func:`describe_config`, the YAML with each field's documentation (the comment beside the field,
:func:`field_docs`). Every failure is one :class:`ConfigError` line naming the key.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import io
import re
import types
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from envs.resources import resolve_path


class ConfigError(ValueError):
    """An unknown key, a wrong type, a missing path or an unreadable config file."""


def check_type(value: Any, annotation: Any, key: str) -> Any:
    """``value`` converted to ``annotation`` where that is lossless, or ConfigError."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return check_type(value, option, key)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:  # X | None: say what X needs
            raise ConfigError(f"{errors[0]} (or null)") from None
        raise ConfigError(f"{key}: expected {_type_name(annotation)}, got {value!r}")
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (item,) = typing.get_args(annotation) or (Any,)
        return [check_type(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is tuple:
        items = typing.get_args(annotation)
        if not isinstance(value, (list, tuple)) or (items and len(value) != len(items)):
            raise ConfigError(f"{key}: expected a list of {len(items)} values, got {value!r}")
        return tuple(check_type(v, t, f"{key}[{i}]") for i, (v, t) in enumerate(zip(value, items or [Any] * len(value))))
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


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def build(cls: type, data: dict[str, Any], prefix: str = "", renamed: Mapping[str, str] | None = None) -> Any:
    """The dataclass ``cls`` from plain data, every key and type checked (errors name the key;
    ``renamed``: old dotted key -> new, for a hint when an old key is met)."""
    renamed = renamed or {}
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        key = f"{prefix}{unknown[0]}"
        hint = f"; renamed to {renamed[key]!r}" if key in renamed else ""
        raise ConfigError(f"unknown config key {key!r}{hint} (known under {prefix.rstrip('.') or 'the top level'}: "
                          f"{', '.join(sorted(known))})")
    values = {}
    for name in known & set(data):
        annotation = hints[name]
        if dataclasses.is_dataclass(annotation):
            if not isinstance(data[name], dict):
                raise ConfigError(f"{prefix}{name}: expected a mapping, got {data[name]!r}")
            values[name] = build(annotation, data[name], f"{prefix}{name}.", renamed)
        else:
            values[name] = check_type(data[name], annotation, f"{prefix}{name}")
    try:
        return cls(**values)
    except ValueError as exc:  # a dataclass's own check, "field: what is wrong"
        raise ConfigError(f"{prefix}{exc}") from None


# ------------------------------------------------------------------------------- loading
def parse_override(text: str) -> tuple[list[str], Any]:
    """``"optim.lr=3e-4"`` -> (["optim", "lr"], 0.0003); the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        reason = " ".join(str(exc).split())
        raise ConfigError(f"override {text!r}: the value of {key!r} is not valid YAML ({reason})") from None
    return key.split("."), value


def check_override_keys(cls: type, overrides: Sequence[str], renamed: Mapping[str, str] | None = None) -> None:
    """ConfigError naming the override (``override 'modl.hidden=3': unknown config key 'modl' ...``)
    whose dotted key is not in the config tree of ``cls``; checked before the overrides are
    applied, so the error names the override, not the file (or checkpoint) it was applied to."""
    for text in overrides:
        path, _ = parse_override(text)
        node = cls
        for i, part in enumerate(path):
            fields = {f.name: f for f in dataclasses.fields(node)}
            if part not in fields:
                prefix = ".".join(path[:i])
                key = ".".join(path[: i + 1])
                full = ".".join(path)
                hint = f"; renamed to {renamed[full]!r}" if renamed and full in renamed else ""
                raise ConfigError(f"override {text!r}: unknown config key {key!r}{hint} (known under "
                                  f"{prefix or 'the top level'}: {', '.join(sorted(fields))})")
            annotation = typing.get_type_hints(node)[part]
            if not dataclasses.is_dataclass(annotation):
                break  # a value (a dict value may take dotted keys; other types are checked when built)
            node = annotation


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


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The top-level mapping of a YAML config file (a relative path may name a bundled config)."""
    path = resolve_path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})".replace("\n", " ")) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping")
    return data


# ------------------------------------------------------------------------------- writing
def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def to_dict(config: Any) -> dict[str, Any]:
    """The config as plain data (for YAML, checkpoints and TensorBoard hparams)."""
    return _plain(dataclasses.asdict(config))


def dump_config(config: Any) -> str:
    return yaml.safe_dump(to_dict(config), sort_keys=False)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field: documentation}`` of a config dataclass: the comment beside each field."""
    docs: dict[str, str] = {}
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return docs
    names = {f.name for f in dataclasses.fields(cls)}
    for line in source.splitlines():
        match = re.match(r"\s+(\w+):[^#]*#\s*(.+)$", line)
        if match and match.group(1) in names and match.group(1) not in docs:
            docs[match.group(1)] = match.group(2).strip()
    return docs


def describe_config(config: Any) -> str:
    """The config as YAML with each field's documentation as a comment (``--show-config``)."""
    out = io.StringIO()

    def write(node: Any, indent: int) -> None:
        docs = field_docs(type(node))
        for f in dataclasses.fields(node):
            value = getattr(node, f.name)
            pad = "  " * indent
            doc = f"  # {docs[f.name]}" if f.name in docs else ""
            if dataclasses.is_dataclass(value):
                out.write(f"{pad}{f.name}:{doc}\n")
                write(value, indent + 1)
            else:
                text = yaml.safe_dump({f.name: _plain(value)}, default_flow_style=True, width=10**6).strip()
                out.write(f"{pad}{text[1:-1] if text.startswith('{') else text}{doc}\n")

    write(config, 0)
    return out.getvalue()
