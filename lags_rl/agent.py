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

Whether omega can change the choice at all (:func:`omega_changes_choice`) is exact: every fused
score is linear in omega, so the pick depends on omega iff it differs between omega = 0 and 1.
"""

from __future__ import annotations

import numpy as np

from .config import LagsScoring

__all__ = ["LagsScoring", "fused_scores", "global_score", "local_score", "omega_changes_choice", "select_action"]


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


def omega_changes_choice(obs: dict[str, np.ndarray], max_gain: float, scoring: LagsScoring) -> bool:
    """Whether some omega in [0, 1] makes :func:`select_action` (without stop) pick another
    candidate than another omega does: exactly when the picks at omega = 0 and omega = 1 differ.

    Every fused score is linear in omega (eq. 13-14; g and d are normalised over the candidate set,
    not over omega), so the best score ``f(omega) = max_i s_i(omega)`` is convex. If candidate i
    wins at 0 and at 1, then ``f <= (1 - omega) f(0) + omega f(1) = s_i(omega)`` on [0, 1]: i is
    best everywhere, and a lower index tied with it inside the interval would be the same line,
    so tied at 0 too, and would have won there. So the pick is constant iff it is the same at both
    ends; no crossing point needs checking. False with fewer than two valid candidates.
    """
    return select_action(obs, 0.0, False, max_gain, scoring) != select_action(obs, 1.0, False, max_gain, scoring)
