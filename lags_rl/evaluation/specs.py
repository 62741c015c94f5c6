"""Method specs: ``NAME[:key=value[:key=value]]`` labels, each the registered method it names and
the constructor options it carries (values parsed and type-checked as config overrides are), with
the checkpoints and the constant weight filled in, every method built once to fail before any
episode runs."""

from __future__ import annotations

import inspect
import typing
from pathlib import Path
from typing import Any, Sequence

from envs.resources import resolve_path
from lags_rl.checkpoint import CheckpointError
from lags_rl.dataclass_tree import ConfigError, check_type, parse_override
from lags_rl.methods import DEPRECATED, METHODS, TEAM_VARIANTS, make_method

from .jobs import EvaluationError

MethodSpecs = dict[str, tuple[str, dict[str, Any]]]  # label -> (registered name, constructor options)


def parse_method_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"lags-fixed:omega=0.25"`` -> ``("lags-fixed", {"omega": 0.25})``: values parsed and
    type-checked as config overrides are, against the method's constructor."""
    name, *parts = spec.split(":")
    if name not in METHODS:
        raise EvaluationError(f"--methods: unknown method {name!r} (known: {', '.join(sorted(METHODS))})")
    params, hints = option_types(name)
    options: dict[str, Any] = {}
    for part in parts:
        try:
            key, value = parse_override(part)
            if len(key) != 1 or key[0] not in params:
                raise EvaluationError(f"--methods: {spec!r}: {name} has no option {'.'.join(key)!r} "
                                      f"(options: {', '.join(params) or 'none'})")
            options[key[0]] = check_type(value, hints.get(key[0], Any), key[0])
        except ConfigError as exc:
            raise EvaluationError(f"--methods: {spec!r}: {exc}") from None
    return name, options


def method_classes(name: str) -> list:
    """The classes that run ``name``: its own and, for a rule with a team variant, that one."""
    return [METHODS[name]] + ([TEAM_VARIANTS[name]] if name in TEAM_VARIANTS else [])


def option_types(name: str) -> tuple[list[str], dict[str, Any]]:
    """The options of the method ``name`` (its classes' constructor parameters, in order) and
    their type hints."""
    params: dict[str, None] = {}
    hints: dict[str, Any] = {}
    for cls in reversed(method_classes(name)):
        hints.update(typing.get_type_hints(cls))
    for cls in method_classes(name):
        params.update(dict.fromkeys(inspect.signature(cls).parameters))
    return list(params), hints


def takes_option(name: str, option: str) -> bool:
    return option in option_types(name)[0]


def deprecation_lines(specs: "MethodSpecs") -> list[str]:
    """One line per label that uses an old method name, naming its new spelling."""
    lines = []
    for label, (name, _) in specs.items():
        if name in DEPRECATED:
            new = DEPRECATED[name] + label[len(name):]
            lines.append(f"warning: --methods {label}: {name} is an old name, kept so that published commands run "
                         f"unchanged; its new spelling is {new} (with --robots N for a team)")
    return lines


def parse_method_specs(labels: Sequence[str]) -> MethodSpecs:
    """Every label's spec; EvaluationError for an unknown method or option, or a label given twice."""
    if not labels:
        raise EvaluationError("--methods: no method given")
    specs: MethodSpecs = {label: parse_method_spec(label) for label in labels}
    if len(set(labels)) != len(labels):
        raise EvaluationError("--methods: a method is listed twice")
    return specs


def parse_checkpoints(items: Sequence[str], specs: MethodSpecs) -> dict[str | None, Path]:
    """``[METHOD=]PATH`` items -> {label or method name (None: every learned method): path}."""
    checkpoints: dict[str | None, Path] = {}
    for item in items:
        name, _, path = item.rpartition("=") if "=" in item else (None, "", item)
        if name is not None and name not in specs and name not in {n for n, _ in specs.values()}:
            raise EvaluationError(f"--checkpoint: {name!r} is not among --methods")
        checkpoints[name or None] = resolve_path(path)
    for path in checkpoints.values():
        if not path.is_file():
            raise EvaluationError(f"--checkpoint: {path}: no such file")
    return checkpoints


def complete_specs(specs: MethodSpecs, checkpoints: dict[str | None, Path], omega: float | None,
                   robots: dict[str, Sequence[int]] | None = None) -> MethodSpecs:
    """Fill in each learned method's checkpoint (its spec's, else ``checkpoints``' for its label,
    its method or all, else its default) and ``omega`` where a method takes it and its spec does
    not set it; build every method for each of its robot counts (``robots``: label -> counts,
    default one robot; loading its checkpoint), so that a bad option value, an option the class
    for a count does not take or a checkpoint the method cannot use fails here, before any
    episode runs. An ``omega`` that no
    method takes is an error, not a flag that changes nothing. Changes ``specs`` in place."""
    omega_used = False
    for label, (name, options) in specs.items():
        params = {key: param for cls in reversed(method_classes(name))
                  for key, param in inspect.signature(cls).parameters.items()}
        if "checkpoint" in options:  # from the spec (lags:checkpoint=PATH): compare checkpoints in one run
            options["checkpoint"] = str(resolve_path(options["checkpoint"]))
            if not Path(options["checkpoint"]).is_file():
                raise EvaluationError(f"--methods: {label}: checkpoint {options['checkpoint']}: no such file")
        elif "checkpoint" in params:
            # METHOD=PATH names a label or a method: lags=PATH also serves lags:learned_stop=false
            path = checkpoints.get(label, checkpoints.get(name, checkpoints.get(None)))
            if path is None:
                default = params["checkpoint"].default
                if default is inspect.Parameter.empty or not Path(default).is_file():
                    raise EvaluationError(f"--methods: {label} needs a checkpoint (--checkpoint {label}=PATH)")
                path = Path(default)
            options["checkpoint"] = str(path)
        if "omega" in params and omega is not None and "omega" not in options:
            options["omega"] = omega
            omega_used = True
        for n in (robots or {}).get(label, [1]):
            try:
                method = make_method(name, n, **options)
                if "checkpoint" in options and hasattr(method, "load"):
                    method.load()
            except (TypeError, ValueError, CheckpointError) as exc:
                raise EvaluationError(f"--methods: {label}: {exc}") from None
    if omega is not None and not omega_used:
        takers = sorted(n for n in METHODS if n not in DEPRECATED and takes_option(n, "omega"))
        own = [label for label, (name, _) in specs.items() if name in takers]
        why = (f"every method of --methods that takes it sets its own ({', '.join(own)})" if own else
               f"no method of --methods ({', '.join(specs)}) takes it")
        raise EvaluationError(f"--omega: {why}; it is the constant weight of {' and '.join(takers)}")
    return specs
