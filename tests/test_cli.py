"""Command-line entry points end to end: benchmark and figures."""

from __future__ import annotations

import json
import subprocess
import sys

from PIL import Image

from kit import REPO, run_together


def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_bench_quick_writes_json(tmp_path, test_maps_dir):
    out = tmp_path / "bench.json"
    result = run("-m", "lags_rl.bench", "--quick", "--only", "simulator", "--maps",
                 str(test_maps_dir / "gen_60x80_s1_0.png"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    data = json.loads(out.read_text())
    names = {r["name"] for r in data["simulator"]}
    assert {"scan", "scan_cold", "mi_gain_1000", "distance_field"} <= names
    assert all(r["median_ms"] > 0 and r["runs"] > 0 for r in data["simulator"])


def test_bench_rejects_unknown_group_and_missing_maps(tmp_path):
    bench = [sys.executable, "-m", "lags_rl.bench"]
    unknown, result = run_together([*bench, "--only", "nope"],
                                   [*bench, "--maps", str(tmp_path / "none"), "--out", str(tmp_path / "b.json")])
    assert unknown.returncode != 0 and "nope" in unknown.stderr
    assert result.returncode == 1 and "none" in result.stderr
    assert not (tmp_path / "b.json").exists()


def test_candidates_figure(tmp_path, test_maps_dir):
    out = tmp_path / "fig3.png"
    candidates = [sys.executable, "-m", "lags_rl.plots", "candidates"]
    result, bad = run_together([*candidates, "--map", str(test_maps_dir / "gen_60x80_s1_0.png"), "--seed", "2",
                                "--rate", "0.4", "--out", str(out)],
                               [*candidates, "--map", str(tmp_path / "missing.png"), "--out", str(tmp_path / "not_drawn.png")])
    assert result.returncode == 0, result.stderr
    width, height = Image.open(out).size
    assert width > 600 and height > 400
    assert not (tmp_path / "not_drawn.png").exists()
    assert bad.returncode == 1 and "missing.png" in bad.stderr and "Traceback" not in bad.stderr


def test_train_resume_that_changes_the_network_is_one_line_not_a_traceback(tmp_path):
    """``python -m lags_rl.train --resume X model.hidden=...``: exit 1 with one line
    naming the file and the mismatch, before the run folder exists."""
    import numpy as np

    from envs import GridMap
    from lags_rl.config import load_config
    from lags_rl.learner import build_learner, save

    occ = np.ones((20, 30), dtype=bool)
    occ[1:19, 1:29] = False
    GridMap.from_array(occ, name="a").to_png(tmp_path / "maps" / "a.png")
    config = load_config(None, [f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "model.hidden=32",
                                "env.candidate_source=frontier", f"logger.log_dir={tmp_path / 'runs'}",
                                "logger.eval_every=0"])
    checkpoint = tmp_path / "ck.pt"
    save(checkpoint, build_learner(config), config, {"updates": 1, "frames": 8, "episodes": 0})
    result = run("-m", "lags_rl.train", "--quiet", "--resume", str(checkpoint), "model.hidden=128", cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    err = result.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {checkpoint}: its weights do not fit the network of model.hidden=128 "
                          f"(the checkpoint has 32): ")
    assert not (tmp_path / "runs").exists()


def test_the_pointer_profile_finds_each_share_by_file_and_function():
    """``lags_rl.bench.profile_shares`` reads the cumulative time of the outermost frame of each
    share (the learner's ``update`` in lags_rl/learner.py, not an ``update`` of another file), and
    each share of this repo's code names a function its file defines (a moved function reads 0 %)."""
    import ast

    from lags_rl.bench import PROFILE_SHARES, profile_shares

    for name, suffix, function in PROFILE_SHARES:
        if suffix.startswith(("lags_rl/", "envs/")):
            tree = ast.parse((REPO / suffix).read_text())
            defined = {node.name for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}
            assert function in defined, f"{name}: {suffix} defines no {function}"

    class Stats:  # the part of pstats.Stats it reads: (file, line, function) -> (cc, nc, tt, cumulative, callers)
        stats = {
            ("/x/lags_rl/learner.py", 228, "update"): (1, 1, 0.1, 3.0, {}),
            ("/x/lags_rl/train.py", 90, "update"): (1, 1, 0.1, 5.0, {}),  # not the learner's file
            ("/x/lags_rl/progress.py", 10, "update"): (1, 1, 0.1, 9.0, {}),  # another file's update
            ("/x/envs/task.py", 481, "_refresh_candidates"): (1, 1, 0.2, 1.5, {}),
            ("/x/envs/task.py", 481, "_refresh_candidates "): (1, 1, 0.2, 7.0, {}),  # not the name
            ("/x/lags_rl/team_env.py", 150, "_step"): (2, 2, 0.3, 2.0, {}),
            ("/v/torchrl/envs/transforms/_base.py", 1372, "_step"): (2, 2, 0.3, 6.0, {}),  # a transform's _step
            ("/v/torchrl/collectors/_single.py", 2088, "rollout"): (1, 1, 0.1, 4.5, {}),
            ("/v/torchrl/collectors/_multi_sync.py", 1, "rollout"): (1, 1, 0.1, 8.0, {}),
        }

    shares = profile_shares(Stats())
    assert set(shares) == {name for name, _, _ in PROFILE_SHARES}
    assert shares == {"candidates": 1.5, "env_step": 2.0, "collecting": 4.5, "learner_update": 3.0}
