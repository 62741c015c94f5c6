"""Atomic file writes: write a temporary file beside the target, then rename it over the target.

The one place that does it, for both packages (``envs`` is the lowest layer: this module
imports nothing of the project). A reader of the target sees the old file or the new one,
never a half-written one; a writer that fails or is interrupted leaves the target as it was
and no temporary file behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path to write in place of ``path``; moved over ``path`` when the block ends.

    The parent folder is created if missing. The temporary file, ``.<name>.<random>.tmp`` in the
    same folder (so the final ``os.replace`` is an atomic rename on one file system), exists
    and is empty when the block starts (made by :func:`tempfile.mkstemp`, mode 0600); write it
    by name. Before the rename it gets the mode a plain ``open(path, "w")`` would have given
    (0666 less the umask), so results and checkpoints are readable as any other file. On any exception in the block, ``KeyboardInterrupt`` included, it is removed,
    ``path`` is left untouched and the exception propagates.

    The suffix is ``.tmp``, so a writer that infers the format from the file name (e.g.
    ``Figure.savefig``) must be told the format.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding=encoding)


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as JSON (indent 1, ASCII, a final newline) to ``path`` atomically."""
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
