"""A learned stop that reads statistics of the belief: a small classifier of "the map is explored
past rho", fitted on a policy's own episodes (``python -m lags_rl.fit_stop``) and used by the
candidate-pointer methods as ``pointer:stop_classifier=PATH``.

The pointer's own stop logit reads the belief image, and the image does not show how much of the
map is still unseen: its stop comes late or early (docs/methods/lags_pointer_teacher.md). The
classifier reads what the belief does say about that, once per decision (:class:`BeliefStats`):
the frontier (cells, clusters, the MI gain of a scan at each cluster, eq. 5), the known cells,
the unknown cells inside the known bounding box, the path so far, and how many cells the last
1, 3 and 6 decisions revealed per cell driven. Its label is privileged (the true explored rate,
eq. 15, above rho), used only to fit it; at run time it reads the belief alone.

The network is scikit-learn's ``MLPClassifier`` on standardised statistics; its weights are
stored as tensors (``torch.save``, read back with ``weights_only``) and run by torch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from envs.atomic import atomic_path
from envs.sensor import FREE, UNKNOWN

FORMAT = "lags-rl stop classifier"
HISTORY = (1, 3, 6)  # decisions back for the recent-gain statistics
STAT_NAMES = (
    "log_frontier_cells", "log_clusters", "log_mi_sum", "log_mi_max",
    "frontier_per_known_free", "mi_sum_per_known_free", "mi_max_per_known_free", "mi_top3_per_known_free",
    "known_free_share", "known_share", "box_unknown_share", "box_unknown_per_known_free", "log_known_free",
    "log_reachable_clusters", "log_nearest_cluster_distance",
    *(f"{kind}_{k}" for k in HISTORY for kind in ("gain_per_path", "gain_per_known_free")),
    "log_path", "path_per_sqrt_known_free",
)


class StopClassifierError(ValueError):
    """A stop classifier file that cannot be read: the message names it."""


@dataclass
class BeliefStats:
    """The classifier's input at each decision of one episode (call it once per decision, in
    order, with the episode's world; a new episode needs a new instance). Robot 0's distances;
    the path is the team's."""

    known_free: list[float] = field(default_factory=list)
    path: list[float] = field(default_factory=list)

    def __call__(self, world) -> np.ndarray:
        belief = world.belief.array
        unknown = belief == UNKNOWN
        known_free = float(np.count_nonzero(belief == FREE))
        n_known = belief.size - float(np.count_nonzero(unknown))
        clusters = world.frontier_clusters()
        reps = clusters.representatives
        mi = np.sort(world.mi_gain(reps)) if len(reps) else np.zeros(1)
        rows, cols = np.nonzero(~unknown)
        box = unknown[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
        box_unknown = float(np.count_nonzero(box))
        distances = world.distances()[reps[:, 0], reps[:, 1]] if len(reps) else np.zeros(0)
        reachable = distances[np.isfinite(distances)]
        path = float(world.path_length)
        self.known_free.append(known_free)
        self.path.append(path)
        recent = []
        for k in HISTORY:
            n = len(self.path) - 1
            gain, driven = (known_free - self.known_free[n - k], path - self.path[n - k]) if n >= k else (0.0, 1.0)
            recent += [gain / max(driven, 1.0), gain / known_free]
        stats = [
            np.log1p(len(clusters.cells)), np.log1p(len(clusters)), np.log1p(mi.sum()), np.log1p(mi[-1]),
            len(clusters.cells) / known_free, mi.sum() / known_free, mi[-1] / known_free, mi[-3:].sum() / known_free,
            known_free / belief.size, n_known / belief.size, box_unknown / box.size, box_unknown / known_free,
            np.log(known_free), np.log1p(len(reachable)), np.log1p(reachable.min() if len(reachable) else 0.0),
            *recent, np.log1p(path), path / np.sqrt(known_free),
        ]
        return np.asarray(stats, dtype=np.float64)


class StopClassifier(nn.Module):
    """p(explored rate > rho | belief statistics): standardisation, then ReLU layers, then a logit.

    ``threshold`` is the probability at which the methods stop (chosen when it was fitted;
    ``pointer:stop_threshold=p`` overrides it)."""

    def __init__(self, mean: torch.Tensor, scale: torch.Tensor, weights: list[torch.Tensor],
                 biases: list[torch.Tensor], threshold: float, info: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.register_buffer("mean", mean.double())
        self.register_buffer("scale", scale.double())
        self.layers = nn.ModuleList()
        for w, b in zip(weights, biases):
            layer = nn.Linear(w.shape[0], w.shape[1]).double()
            layer.weight.data.copy_(w.T)
            layer.bias.data.copy_(b)
            self.layers.append(layer)
        self.threshold = float(threshold)
        self.info = dict(info or {})

    @classmethod
    def from_sklearn(cls, scaler, mlp, threshold: float, info: dict[str, Any] | None = None) -> "StopClassifier":
        """From a fitted ``StandardScaler`` and ``MLPClassifier`` (ReLU hidden layers, one output)."""
        if mlp.activation != "relu" or mlp.n_outputs_ != 1:
            raise ValueError("from_sklearn needs a binary MLPClassifier with activation='relu'")
        t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
        return cls(t(scaler.mean_), t(scaler.scale_), [t(w) for w in mlp.coefs_], [t(b) for b in mlp.intercepts_],
                   threshold, info)

    def forward(self, stats: torch.Tensor) -> torch.Tensor:
        x = (stats.double() - self.mean) / self.scale
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x.squeeze(-1)

    @torch.no_grad()
    def probability(self, stats: np.ndarray) -> np.ndarray:
        """p for (N, S) or (S,) statistics."""
        return torch.sigmoid(self(torch.as_tensor(np.asarray(stats, dtype=np.float64)))).numpy()

    def save(self, path: str | Path) -> None:
        """Atomically, as tensors and plain data."""
        state = {
            "format": FORMAT, "stats": list(STAT_NAMES), "threshold": self.threshold,
            "info": json.loads(json.dumps(self.info, default=float)),  # plain data: numpy scalars become floats
            "mean": self.mean, "scale": self.scale,
            "weights": [layer.weight.detach().T.contiguous() for layer in self.layers],
            "biases": [layer.bias.detach().clone() for layer in self.layers],
        }
        with atomic_path(path) as tmp:
            torch.save(state, tmp)


def load_stop_classifier(path: str | Path) -> StopClassifier:
    """A classifier written by :meth:`StopClassifier.save`; one-line errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise StopClassifierError(f"{path}: no such stop classifier")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise StopClassifierError(f"{path}: not a readable stop classifier ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise StopClassifierError(f"{path}: not a stop classifier (written by python -m lags_rl.fit_stop)")
    if list(state["stats"]) != list(STAT_NAMES):
        raise StopClassifierError(f"{path}: its statistics ({len(state['stats'])}) are not this version's "
                                  f"({len(STAT_NAMES)}); fit it again with python -m lags_rl.fit_stop")
    return StopClassifier(state["mean"], state["scale"], list(state["weights"]), list(state["biases"]),
                          state["threshold"], state["info"])
