"""Training progress (lags_rl/progress.py): a tqdm bar on a terminal, plain lines every
``logger.progress_every_s`` seconds anywhere else (a log file, nohup), never carriage returns there."""

from __future__ import annotations

import io
import re
import subprocess
import sys

import pytest

from kit import REPO, write_training_maps
from lags_rl.config import ConfigError, load_config
from lags_rl.progress import Progress

LINE = re.compile(r"^smoke: [\d,]+/[\d,]+ frames \(\d+\.\d %\), \d+:\d\d:\d\d elapsed(, ~\d+:\d\d:\d\d left)?; "
                  r"updates=\d+, episodes=\d+, fps=[\d.]+$")


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_lines_every_n_seconds_when_the_stream_is_not_a_terminal():
    clock, out = FakeClock(), io.StringIO()
    progress = Progress(1000, desc="smoke", every_s=30.0, stream=out, clock=clock)
    written = []
    for update in range(1, 11):  # one update every 10 s
        clock.now += 10.0
        progress.update(100, updates=update, episodes=2 * update, fps="10.0")
        written.append(out.getvalue().count("\n"))
    # a line at the first update (the run is under way), then one whenever 30 s have passed
    assert written == [1, 1, 1, 2, 2, 2, 3, 3, 3, 4]
    progress.close()
    progress.close()  # once only
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and len(lines) == 4  # the last line showed every frame: no extra one
    assert all(LINE.match(line) for line in lines), lines
    assert lines[0] == "smoke: 100/1,000 frames (10.0 %), 0:00:10 elapsed, ~0:01:30 left; updates=1, episodes=2, fps=10.0"
    assert lines[-1] == "smoke: 1,000/1,000 frames (100.0 %), 0:01:40 elapsed; updates=10, episodes=20, fps=10.0"


def test_close_writes_the_frames_since_the_last_line_and_resumed_runs_count_from_their_start():
    clock, out = FakeClock(), io.StringIO()
    progress = Progress(1000, 500, desc="smoke", every_s=60.0, stream=out, clock=clock)  # resumed at 500
    clock.now += 10.0
    progress.update(50, updates=1, episodes=0, fps="5.0")
    clock.now += 10.0
    progress.update(50, updates=2, episodes=1, fps="5.0")
    progress.close()  # interrupted: the last line says where the run stopped
    first, last = out.getvalue().splitlines()
    assert first.startswith("smoke: 550/1,000 frames (55.0 %), 0:00:10 elapsed, ~0:01:30 left")  # 5 frames/s since 500
    assert last.startswith("smoke: 600/1,000 frames (60.0 %), 0:00:20 elapsed, ~0:01:20 left; updates=2")


def test_a_terminal_gets_the_tqdm_bar_and_disabled_shows_nothing():
    out = Terminal()
    progress = Progress(100, desc="smoke", stream=out)
    progress.update(10, updates=1)
    progress.close()
    assert "\r" in out.getvalue() and "updates=1" in out.getvalue() and "10/100" in out.getvalue()
    quiet = io.StringIO()
    progress = Progress(100, stream=quiet, enabled=False)
    progress.update(10, updates=1)
    progress.close()
    assert quiet.getvalue() == ""
    with pytest.raises(ValueError, match="every_s"):
        Progress(100, every_s=0)


def test_progress_every_s_is_checked_when_the_config_is_loaded():
    assert load_config(None, []).logger.progress_every_s == 30.0
    with pytest.raises((ConfigError, ValueError), match="progress_every_s"):
        load_config(None, ["logger.progress_every_s=0"])


def test_training_logged_to_a_file_writes_progress_lines_and_no_carriage_return(tmp_path):
    """The CLI with stdout and stderr redirected to one file, as ``nohup`` or ``> run.log 2>&1``."""
    write_training_maps(tmp_path)
    log = tmp_path / "run.log"
    overrides = [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=1", "optim.total_frames=48",
        f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=smoke", "logger.eval_every=0",
        "logger.image_every=0", "logger.checkpoint_every=0", "logger.progress_every_s=0.01",
    ]
    with log.open("w") as out:
        done = subprocess.run([sys.executable, "-m", "lags_rl.train", *overrides], stdout=out, stderr=subprocess.STDOUT,
                              cwd=REPO, timeout=600)
    text = log.read_text()
    assert done.returncode == 0, text[-2000:]
    assert "\r" not in text
    lines = [line for line in text.splitlines() if line.startswith("smoke: ")]
    assert len(lines) == 6 and all(LINE.match(line) for line in lines), lines  # 48 frames / 8: one per update
    assert lines[-1].startswith("smoke: 48/48 frames (100.0 %)") and "updates=6" in lines[-1]
    assert "finished: 6 updates, 48 frames" in text
