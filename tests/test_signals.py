"""A signal to the whole process group of a training run is a clean stop (process backend).

A terminal's Ctrl-C sends SIGINT to every process of the foreground group, GNU ``timeout`` and
Slurm send SIGTERM to every process of the job: the collector workers get it too. The run must
still exit 130 / 143 with its one "stopped by ..." line and the checkpoint, at start-up as in
training, with no traceback and no "worker died".
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from kit import run_together, write_training_maps
from lags_rl.checkpoint import load_checkpoint
from lags_rl.config import load_config
from lags_rl.dataclass_tree import to_dict
from lags_rl.stopping import RunInterrupted, StopRequested, StopSignals


def start_run(tmp_path):
    """``python -m lags_rl.train`` with two worker processes, in a new session (its own process
    group, as a terminal's foreground job), SIGINT and SIGTERM at their defaults."""
    write_training_maps(tmp_path)
    config = load_config(None, [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.candidate_source=frontier", "env.max_candidates=6", "model.hidden=32",
        "collector.frames_per_batch=8", "collector.workers=2", "optim.total_frames=100000",
        f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=group", "logger.eval_every=0",
        "logger.image_every=0", "logger.checkpoint_every=0",  # only the stop writes a checkpoint
        "logger.progress_every_s=0.01",  # stderr is a pipe: a progress line at every update
    ])
    config_file = tmp_path / "run.yaml"
    config_file.write_text(yaml.safe_dump(to_dict(config)))
    restore = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)]  # noqa: E731
    return subprocess.Popen([sys.executable, "-m", "lags_rl.train", "--config", str(config_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, preexec_fn=restore)


def read_until(proc, marker: bytes) -> bytes:
    seen = b""
    while marker not in seen:
        chunk = proc.stderr.read1(4096)
        assert chunk, f"training ended early: {seen.decode(errors='replace')[-2000:]}"
        seen += chunk
    return seen


def group_members(pgid: int) -> list[int]:
    members = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if os.getpgid(int(entry)) == pgid:
                    members.append(int(entry))
            except ProcessLookupError:
                pass
    return members


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the process group from /proc")
@pytest.mark.parametrize("signame, code, when", [("SIGINT", 130, "start-up"), ("SIGTERM", 143, "training")])
def test_a_signal_to_the_process_group_stops_the_run_cleanly(tmp_path, signame, code, when):
    """Ctrl-C while the workers start, ``timeout`` / Slurm's SIGTERM while they collect (the code
    path does not depend on which signal: the other two pairs add minutes, not coverage)."""
    proc = start_run(tmp_path)
    try:
        if when == "training":
            seen = read_until(proc, b"updates=2")  # the progress bar: two updates done
            assert len(group_members(proc.pid)) >= 3  # the trainer and its two workers, all in the group
        else:
            seen = read_until(proc, b"seed: ")  # the config is printed: the run starts its workers now
        os.killpg(proc.pid, getattr(signal, signame))
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = (seen + err).decode(errors="replace")
    assert proc.returncode == code, err[-3000:]
    assert "Traceback" not in err and "worker died" not in err and "error:" not in err, err[-3000:]
    checkpoint = tmp_path / "runs" / "group" / "checkpoint.pt"
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"stopped by {signame}: saved {checkpoint} after ") and f"--resume {checkpoint}" in last
    state = load_checkpoint(checkpoint)
    if when == "training":
        assert state["counters"]["updates"] >= 2
    deadline = time.monotonic() + 20  # multiprocessing's resource tracker exits when it reads the trainer's end
    while group_members(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [open(f"/proc/{pid}/cmdline").read().replace("\0", " ") for pid in group_members(proc.pid)]
    assert left == [], "outlived the run"


@pytest.fixture()
def sigint_handled():
    """SIGINT at Python's default for the test: a process started as a background job of a
    non-interactive shell (``nohup cmd &``) inherits it ignored, and StopSignals rightly leaves an
    ignored SIGINT alone."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_the_first_signal_asks_for_a_stop_and_a_second_one_stops_at_once(sigint_handled):
    """The first SIGINT / SIGTERM is only recorded (an exception raised inside torchrl's loss can
    come out as a RuntimeError, and a run hit there exited 1 without its status); a second one
    raises; the handlers are restored afterwards."""
    before = signal.getsignal(signal.SIGTERM)
    for signum, second in ((signal.SIGTERM, RunInterrupted), (signal.SIGINT, KeyboardInterrupt)):
        with StopSignals() as stops:
            os.kill(os.getpid(), signum)
            for _ in range(1000):  # the handler runs between bytecodes of this thread
                if stops.received is not None:
                    break
            assert stops.received == signum
            assert stops.status == f"stopped by {signal.Signals(signum).name}"
            with pytest.raises(second):
                os.kill(os.getpid(), signum)
                for _ in range(1000):
                    pass
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_signal_ends_a_wait_at_once_and_children_started_in_a_shield_ignore_it(tmp_path, sigint_handled):
    """Inside ``waiting()`` the first signal raises StopRequested (the wait is abandoned); a child
    started inside ``shielding_children()`` has both signals blocked (a group's signal leaves it
    running), and a signal that arrives while the main thread shields is still handled."""
    with StopSignals() as stops:
        with stops.shielding_children():
            child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
            os.kill(os.getpid(), signal.SIGTERM)  # taken by the receiver thread: this thread blocks it
            deadline = time.monotonic() + 5
            while stops.received is None and time.monotonic() < deadline:
                time.sleep(0.01)
        assert stops.received == signal.SIGTERM
        blocked = int(next(line for line in open(f"/proc/{child.pid}/status") if line.startswith("SigBlk:")).split()[1], 16)
        assert blocked & (1 << (signal.SIGINT - 1)) and blocked & (1 << (signal.SIGTERM - 1))
        child.send_signal(signal.SIGTERM)
        time.sleep(0.2)
        assert child.poll() is None  # blocked: still running
        child.kill()
        child.wait()
    with StopSignals() as stops:
        with pytest.raises(StopRequested):
            with stops.waiting():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)  # the handler interrupts the sleep
        assert stops.received == signal.SIGINT


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the process group from /proc")
def test_a_signal_while_python_imports_torch_is_a_clean_stop_too(tmp_path):
    """0.3 s after the start Python is still importing (torch alone takes longer): the package's
    early handler records the signal and the run's StopSignals acts on it."""
    proc = start_run(tmp_path)
    try:
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = err.decode(errors="replace")
    assert proc.returncode == 143, err[-3000:]
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("stopped by SIGTERM")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the process group from /proc")
@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_to_an_evaluations_process_group_stops_it_in_one_line_and_resume_completes_it(tmp_path, test_maps_dir,
                                                                                               signame, code):
    """``python -m lags_rl.evaluate --workers 2`` stopped by Ctrl-C / SIGTERM to its whole group: exit
    130 / 143, one "stopped by ..." line, no traceback from it or its pool workers, every finished
    episode kept; ``--resume`` then runs only the rest, and the whole equals an uninterrupted run."""
    maps = [str(test_maps_dir / "gen_60x80_s1_0.png")]  # episodes of ~0.1 s: the run is still going when signalled
    episodes_per_map = 24
    command = [sys.executable, "-m", "lags_rl.evaluate", "--methods", "nf,ls", "--maps", *maps, "--episodes",
               str(episodes_per_map), "--seed", "1", "--workers", "2", "--no-figures"]
    out = tmp_path / "eval"
    restore = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)]  # noqa: E731
    proc = subprocess.Popen([*command, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=restore)
    episodes = out / "episodes.jsonl"
    try:
        deadline = time.monotonic() + 120
        while not (episodes.exists() and len(episodes.read_text().splitlines()) >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, "the evaluation ended before the signal"
            time.sleep(0.05)
        os.killpg(proc.pid, getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = err.decode(errors="replace")
    assert proc.returncode == code, err[-2000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
    assert err.strip().splitlines()[-1].startswith(f"stopped by {signame}: the finished episodes are in {episodes}")
    kept = episodes.read_text().splitlines()
    total = 2 * len(maps) * episodes_per_map
    assert 2 <= len(kept) < total and all(line.endswith("}") for line in kept)
    if signame == "SIGTERM":
        return  # the stop is the same code path; resuming is checked once (it costs a whole evaluation)

    # the resumed run and an uninterrupted one side by side (the episodes do not depend on the timing)
    resumed, whole = run_together([*command, "--out", str(out), "--resume", "--quiet"],
                                  [*command, "--out", str(tmp_path / "whole"), "--quiet"])
    assert (resumed.returncode, whole.returncode) == (0, 0), resumed.stderr + whole.stderr
    assert "Traceback" not in resumed.stderr + whole.stderr, whole.stderr[-2000:]

    def rows(path):
        timing = {"decision_ms"}
        return sorted(json.dumps({k: v for k, v in json.loads(line).items() if k not in timing}, sort_keys=True)
                      for line in path.read_text().splitlines())

    assert rows(episodes) == rows(tmp_path / "whole" / "episodes.jsonl")
