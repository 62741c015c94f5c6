"""The LAGS decision rule (paper section 5): local score, global filter, fusion.

Given the candidates of one decision (their exact MI gain, A* path distance and clearance)
and the policy's outputs (the weight omega in (0, 1) and the stop flag), pick the target:

* local score (eq. 10-11): 1 if the gain reaches ``I_ht`` (``gain_high`` = 70 % of the most one
  scan can reveal), ``gain / I_ht`` between the thresholds, -1 if the gain is at most ``I_lt``
  (``gain_low``, slightly above zero) or the candidate is too close to a known obstacle;
* global score (eq. 13): ``omega * g + (1 - omega) * (1 - d)``, with ``g`` and ``d`` the gain and
  the path distance divided by their largest value over the candidate set;
* final score (eq. 14): ``local + eta * global``; the best valid candidate is the target.

``stop`` ends the episode instead (the terminal action of section 5.1.2). The GS baseline uses
the global score only (``use_local=False``). This is a deterministic step after the policy has
sampled (omega, stop), so the log-probabilities a loss sees are those of omega and stop.
"""

from __future__ import annotations

import numpy as np

from .config import LagsScoring

__all__ = ["LagsScoring", "fused_scores", "global_score", "local_score", "select_action"]


def local_score(mi: np.ndarray, clearance: np.ndarray, max_gain: float, scoring: LagsScoring) -> np.ndarray:
    """Eq. 10-11: the local exploration score of each candidate, in [-1, 1]."""
    high = scoring.gain_high * max_gain
    low = scoring.gain_low * max_gain
    score = np.minimum(mi / high, 1.0)
    too_close = clearance < scoring.min_clearance + 1
    return np.where((mi <= low) | too_close, -1.0, score)


def global_score(omega: float, mi: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Eq. 13: ``omega * g + (1 - omega) * (1 - d)`` with g, d normalised by their maximum."""
    g = mi / mi.max() if len(mi) and mi.max() > 0 else np.zeros_like(mi)
    d = distance / distance.max() if len(distance) and distance.max() > 0 else np.zeros_like(distance)
    return omega * g + (1.0 - omega) * (1.0 - d)


def fused_scores(
    omega: float,
    mi: np.ndarray,
    distance: np.ndarray,
    clearance: np.ndarray,
    max_gain: float,
    scoring: LagsScoring,
) -> np.ndarray:
    """Eq. 14: ``local + eta * global`` (or the global score alone for GS)."""
    glob = global_score(omega, mi, distance)
    if not scoring.use_local:
        return glob
    return local_score(mi, clearance, max_gain, scoring) + scoring.eta * glob


def select_action(obs: dict[str, np.ndarray], omega: float, stop: bool, max_gain: float, scoring: LagsScoring) -> int:
    """The discrete action of :class:`envs.task.ExplorationTask` for (omega, stop).

    Returns ``K`` (the stop action) when ``stop`` is set or no candidate is valid, else the index
    of the best-scoring valid candidate (ties: the lower index).
    """
    mask = np.asarray(obs["candidate_mask"], dtype=bool)
    k = len(mask)
    if stop or not mask.any():
        return k
    valid = np.flatnonzero(mask)
    scores = fused_scores(
        float(omega),
        np.asarray(obs["candidate_mi"], dtype=np.float64)[valid],
        np.asarray(obs["candidate_distance"], dtype=np.float64)[valid],
        np.asarray(obs["candidate_clearance"], dtype=np.float64)[valid],
        max_gain,
        scoring,
    )
    return int(valid[int(np.argmax(scores))])
