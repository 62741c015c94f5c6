"""Shared fixtures: the repo's maps and, where present, the HouseExpo maps in ../shared."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
HOUSEEXPO = REPO.parent / "shared" / "maps" / "houseexpo"
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/reference.py


@pytest.fixture(scope="session")
def houseexpo_dir() -> Path:
    if not (HOUSEEXPO / "index.json").exists():
        pytest.skip(f"HouseExpo maps not found at {HOUSEEXPO} (they live in ../shared beside the repo)")
    return HOUSEEXPO


@pytest.fixture(scope="session")
def test_maps_dir() -> Path:
    return REPO / "maps" / "test"


def random_walls(rng: np.random.Generator, shape: tuple[int, int], density: float) -> np.ndarray:
    """A random wall grid with one guaranteed free cell in the middle."""
    walls = rng.random(shape) < density
    walls[shape[0] // 2, shape[1] // 2] = False
    return walls
