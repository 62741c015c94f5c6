"""Build hook: the wheel carries the project's data folders as package data.

``maps/``, ``configs/`` and ``checkpoints/`` live at the repository root (where a researcher
looks for them); ``build_py`` copies them into ``envs/_data/`` of the built package, where
:mod:`envs.resources` finds them in an installed (non-editable) copy. Everything else is in
``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_FOLDERS = ("maps", "configs", "checkpoints")


class BuildWithData(build_py):
    def run(self):
        super().run()
        if self.editable_mode:  # an editable install reads the folders in place
            return
        root = Path(__file__).resolve().parent
        target = Path(self.build_lib) / "envs" / "_data"
        for name in DATA_FOLDERS:
            if (target / name).exists():
                shutil.rmtree(target / name)
            shutil.copytree(root / name, target / name, ignore=shutil.ignore_patterns("__pycache__", ".*"))


setup(cmdclass={"build_py": BuildWithData})
