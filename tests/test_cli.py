"""Command-line entry points end to end: benchmark and figures."""

from __future__ import annotations

import json
import subprocess
import sys

from PIL import Image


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
    assert run("-m", "lags_rl.bench", "--only", "nope").returncode != 0
    result = run("-m", "lags_rl.bench", "--maps", str(tmp_path / "none"), "--out", str(tmp_path / "b.json"))
    assert result.returncode == 1 and "none" in result.stderr
    assert not (tmp_path / "b.json").exists()


def test_candidates_figure(tmp_path, test_maps_dir):
    out = tmp_path / "fig3.png"
    result = run("-m", "lags_rl.plots", "candidates", "--map", str(test_maps_dir / "gen_60x80_s1_0.png"),
                 "--seed", "2", "--rate", "0.4", "--out", str(out))
    assert result.returncode == 0, result.stderr
    width, height = Image.open(out).size
    assert width > 600 and height > 400
    bad = run("-m", "lags_rl.plots", "candidates", "--map", str(tmp_path / "missing.png"), "--out", str(out))
    assert bad.returncode == 1 and "missing.png" in bad.stderr and "Traceback" not in bad.stderr
