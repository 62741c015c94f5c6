"""Scrambled 2-D Sobol points in power-of-two draws: the one place candidate samplers get them.

The BO seeding (:mod:`envs.candidates.bo`) and the local strategy (``lags_rl.methods.ls``)
both draw here and map the unit points to cells their own way.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterator

import numpy as np
from scipy.stats import qmc

MAX_LOG2 = 16  # 2^16 = 65k points in one draw hit every cell of any box of a few thousand cells


def sobol_draws(n: int, rng: np.random.Generator, max_log2: int = MAX_LOG2) -> Iterator[np.ndarray]:
    """Successive draws of scrambled 2-D Sobol points in [0, 1)^2, one (k, 2) array per draw.

    Sobol balance needs every draw to bring the total to a power of two: the first draw has
    2^m points, the smallest power of two >= ``n`` (at least 2), then each draw has as many as
    all the draws before it (2^m, 2^(m+1), ...), so the points seen after any draw are a
    balanced prefix of one sequence. The iterator ends before a draw of more than
    2^``max_log2`` points. The scrambling comes from ``rng`` (scipy spawns a child generator
    of it, so each call scrambles anew) when this function is called, not at the first draw;
    the draws themselves take nothing more from ``rng``.
    """
    engine = qmc.Sobol(d=2, scramble=True, seed=rng)
    m = max(int(np.ceil(np.log2(max(n, 2)))), 1)
    return _draws(engine, itertools.chain([m], itertools.count(m)), max_log2)


def _draws(engine: qmc.Sobol, sizes: Iterator[int], max_log2: int) -> Iterator[np.ndarray]:
    for m in sizes:
        if m > max_log2:
            return
        with warnings.catch_warnings():  # not around the yield: the caller's code runs in between
            warnings.simplefilter("ignore", UserWarning)
            unit = engine.random_base2(m)
        yield unit
