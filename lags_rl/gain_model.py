"""A learned estimate of a candidate's true gain, from the belief around it.

The MI of eq. 5 counts every unknown cell a scan could reach if the unknown were free; most of
them are walls, lie behind walls or outside the building, so the MI of a candidate is about 1.8
times what its scan really adds to the explored cells (the true gain,
:meth:`envs.world.ExplorationWorld.true_gain`, read from the known map). :class:`GainNet` is a
small CNN that predicts the true gain from the belief in the sensor's square around the
candidate (two planes: unknown, occupied) and the candidate's MI, fitted by regression on the map
stream (``python -m lags_rl.fit_gain``). The LAGS rule can read it where eq. 10-11 read the MI
(``--methods lags-fixed:omega=0:gain_model=checkpoints/gain_model.pt``), with no privileged input.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from envs.atomic import atomic_path

UNKNOWN_PIXEL, OCCUPIED_PIXEL = 0.5, 1.0  # the belief plane of the task's image (free 0; padding 1)


@dataclass(frozen=True)
class GainModelInfo:
    """What a gain model was fitted on and how well it fits (stored with its weights)."""

    radius: int  # the patch is (2 radius + 1)^2 cells around the candidate: the sensor's reach
    sensor_radius: float
    sensor_beams: int
    seed: int  # the map stream's seed of the fit (no evaluation set uses it)
    episodes: int
    samples: int
    holdout_r2: float  # R^2 of the predicted true gain on the held-out tenth of the samples
    mi_r2: float  # the same for the best straight line in the MI alone


class GainNet(nn.Module):
    """(N, 2, P, P) belief planes and (N,) MI / G_max -> (N,) predicted true gain / G_max."""

    def __init__(self, radius: int) -> None:
        super().__init__()
        self.radius = int(radius)
        self.conv = nn.Sequential(nn.Conv2d(2, 16, 5, stride=2), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2), nn.ReLU(),
                                  nn.Conv2d(32, 32, 3, stride=2), nn.ReLU(), nn.Flatten())
        side = 2 * self.radius + 1
        with torch.no_grad():
            width = self.conv(torch.zeros(1, 2, side, side)).shape[-1]
        self.head = nn.Sequential(nn.Linear(width + 1, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, planes: torch.Tensor, mi_share: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.conv(planes), mi_share.unsqueeze(-1)], -1)).squeeze(-1)


def belief_patches(belief: torch.Tensor, points: torch.Tensor, radius: int) -> torch.Tensor:
    """The unknown and occupied planes ``(N, 2, 2r + 1, 2r + 1)`` of the belief plane ``(H, W)``
    (the task image's plane 0 at full resolution) around each of the ``(N, 2)`` cells; outside the
    map reads as occupied, as the simulator's padded belief."""
    padded = F.pad(belief.unsqueeze(0), (radius, radius, radius, radius), value=OCCUPIED_PIXEL)[0]
    offsets = torch.arange(2 * radius + 1, device=belief.device)
    rows = (points[:, 0, None] + offsets)[:, :, None]  # (N, P, 1), in the padded grid's rows
    cols = (points[:, 1, None] + offsets)[:, None, :]  # (N, 1, P)
    patch = padded[rows, cols]
    return torch.stack([patch == UNKNOWN_PIXEL, patch == OCCUPIED_PIXEL], 1).float()


def predict_gain(net: GainNet, belief: torch.Tensor, points: torch.Tensor, mi: torch.Tensor,
                 max_gain: float) -> torch.Tensor:
    """The predicted true gain (cells, >= 0, at most the MI) of a scan at each candidate."""
    if not len(points):
        return torch.zeros(0, dtype=mi.dtype)
    with torch.no_grad():
        share = net(belief_patches(belief, points.long(), net.radius), mi.float() / max_gain)
    return torch.minimum((share * max_gain).clamp(min=0.0), mi.float()).to(mi.dtype)


def save_gain_model(path: str | os.PathLike[str], net: GainNet, info: GainModelInfo) -> None:
    """Write the weights and their :class:`GainModelInfo` atomically."""
    with atomic_path(path) as tmp:
        torch.save({"kind": "gain_model", "info": asdict(info), "model": net.state_dict()}, tmp)


class GainModelError(ValueError):
    """A gain-model file that is missing or is not one (one line, naming the file)."""


def load_gain_model(path: str | os.PathLike[str]) -> tuple[GainNet, GainModelInfo]:
    """The fitted net (in eval mode) and its info; a bad file is one :class:`GainModelError` line."""
    if not os.path.isfile(path):
        raise GainModelError(f"{path}: no such gain model file (make one with python -m lags_rl.fit_gain)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a file that is not a checkpoint
        raise GainModelError(f"{path}: not a gain model file ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("kind") != "gain_model":
        raise GainModelError(f"{path}: not a gain model file (python -m lags_rl.fit_gain writes them)")
    info = GainModelInfo(**state["info"])
    net = GainNet(info.radius)
    net.load_state_dict(state["model"])
    return net.eval(), info
