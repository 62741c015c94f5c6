"""envs.atomic: the one atomic-write helper (and the writers built on it)."""

from __future__ import annotations

import json
import os
import re

import pytest

from envs import atomic
from envs.atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_success_replaces_the_target_only_when_the_block_ends(tmp_path, monkeypatch):
    target = tmp_path / "out.json"
    target.write_text("old")
    renames = []
    real_replace = os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda src, dst: (renames.append((src, dst)), real_replace(src, dst)))
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.exists()
        assert re.fullmatch(r"\.out\.json\..+\.tmp", tmp.name)  # the orphan clean-up looks for .<name>.*.tmp
        tmp.write_text("new")
        assert target.read_text() == "old"  # readers still see the old file
        assert renames == []
    assert target.read_text() == "new"
    assert renames == [(tmp, target)]  # one rename over the target, no copy
    assert not tmp.exists() and _leftovers(tmp_path) == []


def test_parent_folders_are_created(tmp_path):
    target = tmp_path / "a" / "b" / "c" / "x.txt"
    write_text_atomic(str(target), "héllo\n")  # a str path too
    assert target.read_text(encoding="utf-8") == "héllo\n"
    assert _leftovers(target.parent) == []


@pytest.mark.parametrize("error", [ValueError("writer failed"), KeyboardInterrupt()])
def test_a_failing_writer_leaves_the_old_file_and_no_temp_file(tmp_path, error):
    target = tmp_path / "keep.png"
    target.write_bytes(b"old bytes")
    with pytest.raises(type(error)):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half of the new")
            raise error
    assert target.read_bytes() == b"old bytes"
    assert not tmp.exists() and _leftovers(tmp_path) == []


def test_a_failing_writer_creates_no_target(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "new.bin"):
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []


def test_a_writer_that_removed_its_temp_file_still_fails_cleanly(tmp_path):
    with pytest.raises(OSError):
        with atomic_path(tmp_path / "x") as tmp:
            tmp.unlink()
            raise OSError("gone")
    assert list(tmp_path.iterdir()) == []


def test_a_failing_rename_removes_the_temp_file(tmp_path):
    target = tmp_path / "busy"
    target.mkdir()
    (target / "inside").write_text("x")  # a non-empty folder cannot be replaced by a file
    with pytest.raises(OSError):
        write_bytes_atomic(target, b"data")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]
    assert (target / "inside").read_text() == "x"


def test_write_json_atomic_format(tmp_path):
    data = {"a": [1, 2.5, "é"], "b": None}
    write_json_atomic(tmp_path / "m.json", data)
    text = (tmp_path / "m.json").read_text(encoding="utf-8")
    assert text == json.dumps(data, indent=1) + "\n" and text.isascii()
    assert json.loads(text) == data


def test_save_figure_atomic_takes_the_format_from_the_suffix(tmp_path):
    import matplotlib.pyplot as plt

    from lags_rl.plots import save_figure_atomic

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    try:
        save_figure_atomic(fig, tmp_path / "figs" / "f.png")
        save_figure_atomic(fig, tmp_path / "figs" / "f.SVG")
        save_figure_atomic(fig, tmp_path / "figs" / "f.pdf")
    finally:
        plt.close(fig)
    assert (tmp_path / "figs" / "f.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert b"<svg" in (tmp_path / "figs" / "f.SVG").read_bytes()[:500]
    assert (tmp_path / "figs" / "f.pdf").read_bytes().startswith(b"%PDF")
    assert _leftovers(tmp_path / "figs") == []


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_the_written_file_has_the_mode_a_plain_open_gives(tmp_path, umask):
    """mkstemp's temporary file is 0600; the result must not stay private to its writer."""
    old = os.umask(umask)
    try:
        write_text_atomic(tmp_path / "atomic.txt", "x")
        (tmp_path / "plain.txt").write_text("x")
    finally:
        os.umask(old)
    mode = lambda name: (tmp_path / name).stat().st_mode & 0o777  # noqa: E731
    assert mode("atomic.txt") == mode("plain.txt") == 0o666 & ~umask
