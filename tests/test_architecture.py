"""The import graph runs one way: config -> models / decision rule -> env -> rollout / checkpoint
-> methods -> evaluation (the library) -> evaluate (its command line) -> monitor -> train (the
simulator package ``envs`` below all of it)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from kit import REPO

# lowest first; a module may import from its own layer and the layers before it, never after
LAYERS = [
    ["envs"],
    ["lags_rl", "lags_rl.threads", "lags_rl.dataclass_tree", "lags_rl.config", "lags_rl.distributed", "lags_rl.progress", "lags_rl.stopping"],
    ["lags_rl.models", "lags_rl.agent", "lags_rl.lags_head", "lags_rl.episode", "lags_rl.loss", "lags_rl.teacher",
     "lags_rl.turns", "lags_rl.stop_classifier", "lags_rl.ensemble", "lags_rl.gain_model"],
    ["lags_rl.team_env"],
    ["lags_rl.rollout", "lags_rl.checkpoint", "lags_rl.collect"],
    ["lags_rl.learner"],
    ["lags_rl.methods"],
    ["lags_rl.plots"],
    ["lags_rl.evaluation"],
    ["lags_rl.evaluate"],
    ["lags_rl.monitor"],
    ["lags_rl.train", "lags_rl.fit_stop", "lags_rl.fit_gain"],
    ["lags_rl.bench"],
]


def layer_of(module: str) -> int:
    """The layer of a module: its own entry, else its package's (``lags_rl.methods.nf`` -> methods)."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        for i, layer in enumerate(LAYERS):
            if name in layer:
                return i
    raise KeyError(module)


def project_modules() -> dict[str, Path]:
    out = {}
    for package in ("envs", "lags_rl"):
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports_of(module: str, path: Path) -> set[str]:
    """Every project module ``module`` imports, at the top or inside a function."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)  # from pkg import submodule
    modules = project_modules()
    return {name for name in found if name in modules and name != module}


def test_every_module_has_a_layer():
    for module in project_modules():
        layer_of(module)


def test_no_import_points_back_up():
    upward = []
    for module, path in project_modules().items():
        for target in imports_of(module, path):
            if layer_of(target) > layer_of(module):
                upward.append(f"{module} imports {target}")
    assert not upward, "imports that point back up the layers: " + "; ".join(sorted(upward))


def test_the_module_graph_has_no_cycle():
    modules = project_modules()
    graph = {m: imports_of(m, p) for m, p in modules.items()}
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                pytest.fail("import cycle: " + " -> ".join(trail[trail.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = 2

    for module in graph:
        if module not in state:
            visit(module, [module])


def test_layer_check_catches_an_upward_import(tmp_path):
    """The checker itself: a methods module that imports the trainer is reported."""
    bad = tmp_path / "lags.py"
    bad.write_text("from ..train import load_checkpoint\n")
    assert "lags_rl.train" in imports_of("lags_rl.methods.lags", bad)
    assert layer_of("lags_rl.train") > layer_of("lags_rl.methods.lags")


def test_importing_in_layer_order_in_a_fresh_interpreter_loads_nothing_above():
    """Each module, imported in layer order, pulls in no module of a later layer; in
    particular evaluating a trained policy (``lags_rl.methods``) does not import the trainer."""
    order = [m for layer in LAYERS for m in layer if m in project_modules()]
    script = f"""
import importlib, sys
layers = {LAYERS!r}
order = {order!r}
def layer(name):
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        for i, group in enumerate(layers):
            if ".".join(parts[:n]) in group:
                return i
    return -1
for name in order:
    importlib.import_module(name)
    above = sorted(m for m in sys.modules if m.startswith(("lags_rl", "envs")) and layer(m) > layer(name))
    if above:
        print(f"importing {{name}} loaded {{above}}")
        sys.exit(1)
"""
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


MAX_MODULE_LINES = 600


def test_no_module_is_over_600_lines():
    """Small modules with one job each: a module that grows past 600 lines is split."""
    long = {m: n for m, p in project_modules().items() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_the_line_limit_check_sees_every_package():
    """The check above reads the simulator and the stack alike, packages included."""
    modules = project_modules()
    assert {"envs.task", "lags_rl.train", "lags_rl.evaluation.run", "lags_rl.bench.training"} <= set(modules)
