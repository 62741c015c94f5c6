"""Shared fixtures: the repo's maps and, where present, the HouseExpo maps in ../shared.

The map builders and path constants themselves live in tests/kit.py (plain functions, importable
from every test file because this folder is put on sys.path here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/kit.py, tests/reference.py

from kit import HOUSEEXPO, REPO, TEST_MAPS_DIR, random_walls  # noqa: E402,F401  (re-exported)


@pytest.fixture(scope="session")
def houseexpo_dir() -> Path:
    if not (HOUSEEXPO / "index.json").exists():
        pytest.skip(f"HouseExpo maps not found at {HOUSEEXPO} (they live in ../shared beside the repo)")
    return HOUSEEXPO


@pytest.fixture(scope="session")
def test_maps_dir() -> Path:
    return TEST_MAPS_DIR
