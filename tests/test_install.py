"""A wheel installed into a fresh virtual environment (not an editable install) trains and
evaluates from any directory: embedded maps, configs and checkpoints come as package data."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from kit import REPO

pytestmark = pytest.mark.slow


def run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{' '.join(map(str, args))} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The python of a temporary venv holding the built wheel. Its dependencies (torch and the
    rest) are taken from this environment through a .pth line rather than downloaded again."""
    folder = tmp_path_factory.mktemp("install")
    shutil.copytree(REPO, folder / "src", ignore=shutil.ignore_patterns(".venv", ".git", "runs", "build", "*.egg-info",
                                                                         "__pycache__", ".pytest_cache"))
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(folder / "dist"), str(folder / "src")], folder)
    (wheel,) = (folder / "dist").glob("lags_rl-*.whl")
    run([sys.executable, "-m", "venv", "--without-pip", str(folder / "venv")], folder)
    python = folder / "venv" / "bin" / "python"
    run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel)], folder)
    target = Path(run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], folder).stdout.strip())
    ours = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]] if Path(p).is_dir()]
    (target / "outer_dependencies.pth").write_text("\n".join(dict.fromkeys(ours)) + "\n")
    shutil.rmtree(folder / "src")  # nothing of the source tree is left to fall back on
    return python


def test_the_installed_package_is_the_wheel_not_the_source_tree(installed, tmp_path):
    out = run([str(installed), "-c", "import envs, lags_rl, envs.resources as r; print(lags_rl.__file__); "
                                     "print(r.DATA_ROOT)"], tmp_path).stdout.split()
    assert all(str(installed.parents[1]) in line for line in out), out
    assert not any(str(REPO) in line for line in out)


def test_train_and_evaluate_run_from_any_directory(installed, tmp_path):
    train = run([str(installed), "-m", "lags_rl.train", "--quiet", "optim.total_frames=60", "collector.workers=1",
                 f"logger.log_dir={tmp_path / 'runs'}", "logger.eval_every=0", "logger.image_every=0"], tmp_path)
    assert "finished: 2 updates, 60 frames" in train.stdout
    assert (tmp_path / "runs" / "lags" / "checkpoint.pt").is_file()
    shutil.copy(REPO / "maps" / "test" / "gen_60x80_s1_0.png", tmp_path / "mine.png")
    run([str(installed), "-m", "lags_rl.evaluate", "--methods", "nf,lags", "--maps", "mine.png", "--episodes", "1",
         "--out", "eval", "--workers", "1", "--quiet", "--no-figures"], tmp_path)
    rows = (tmp_path / "eval" / "episodes.jsonl").read_text().splitlines()
    assert len(rows) == 2 and '"method": "lags"' in rows[1]
    # a relative name of a bundled folder or config works from here too
    shown = run([str(installed), "-m", "lags_rl.train", "--config", "configs/gs.yaml", "--show-config"], tmp_path).stdout
    assert "use_local: false" in shown and "/_data/maps/train" in shown
