"""Where the project's own data lives: ``maps/``, ``configs/`` and ``checkpoints/``.

In a source checkout they are the folders at the repository root. An installed wheel carries
copies of them as package data in ``envs/_data/`` (``setup.py`` copies them in at build
time), so ``python -m lags_rl.train`` and ``python -m lags_rl.evaluate`` find the embedded
maps, configs and shipped checkpoints from any working directory.

A relative path a user gives (``maps/test``, ``configs/gs.yaml``) means the file under the
current directory if it exists there, else the bundled one: :func:`resolve_path`.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DATA = Path(__file__).resolve().parent / "_data"
_SOURCE_ROOT = Path(__file__).resolve().parents[1]

#: the folder that holds ``maps/``, ``configs/`` and ``checkpoints/``
DATA_ROOT = _PACKAGE_DATA if _PACKAGE_DATA.is_dir() else _SOURCE_ROOT


def data_path(*parts: str) -> Path:
    """A path inside the project's data folder, e.g. ``data_path("maps", "train")``."""
    return DATA_ROOT.joinpath(*parts)


def resolve_path(path: str | Path) -> Path:
    """``path`` as given if it exists (absolute, or relative to the current directory), else
    the bundled file of that relative name if that exists; otherwise ``path`` unchanged, for
    the caller to report as missing."""
    path = Path(path).expanduser()
    if path.exists() or path.is_absolute():
        return path.resolve() if path.exists() else path
    bundled = DATA_ROOT / path
    return bundled if bundled.exists() else path
