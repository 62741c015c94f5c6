"""The LAGS decision rule as a per-robot action head: (omega, stop) -> the candidate to drive to.

The (omega, stop) network of Table 3 (:func:`lags_rl.models.make_agent`) samples omega and stop;
:class:`LagsDecision`, a deterministic module after it, turns them into the group env's action
``("robot", "action")``: robot 0's candidate index by eq. 10-14 (:func:`lags_rl.agent.select_action`,
K = stop), read from the robot's own candidate table. It also records ``omega_matters`` (not a
stop, and some omega in [0, 1] picks another candidate: :func:`lags_rl.agent.omega_changes_choice`,
exact), which the loss uses to drop omega's log-probability where it did not matter
(:class:`lags_rl.loss.CompositeA2CLoss`). The network is the paper's single-robot one: one robot
is a team of one (``env.robots=1``).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from envs import BeamSensor

from .agent import LagsScoring, omega_changes_choice, select_action

OMEGA, STOP = ("action", "omega"), ("action", "stop")
TABLE = ("candidate_mask", "candidate_mi", "candidate_distance", "candidate_clearance")
OMEGA_MATTERS = "omega_matters"


class LagsDecision(TensorDictModuleBase):
    """(omega, stop) at the root -> ``(group, "action")`` (N = 1: shape ``(..., 1)``) and
    ``omega_matters`` (``(..., 1)`` bool) for the decision of this step; any batch shape."""

    def __init__(self, max_gain: float, scoring: LagsScoring, group: str = "robot") -> None:
        super().__init__()
        self.max_gain, self.scoring, self.group = float(max_gain), scoring, group
        self.in_keys = [OMEGA, STOP, *((group, "observation", key) for key in TABLE)]
        self.out_keys = [(group, "action"), OMEGA_MATTERS]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        omega = tensordict.get(OMEGA).detach()
        batch = omega.shape[:-1]
        omegas = omega.reshape(-1).cpu().numpy()
        stops = (tensordict.get(STOP).detach().reshape(-1) > 0.5).cpu().numpy()
        tables = {key: tensordict.get((self.group, "observation", key))[..., 0, :].detach().cpu().numpy()
                  .reshape(len(omegas), -1) for key in TABLE}
        actions, matters = np.empty(len(omegas), np.int64), np.empty(len(omegas), bool)
        for i, (w, stop) in enumerate(zip(omegas, stops)):  # one decision per env of the batch
            obs = {key: value[i] for key, value in tables.items()}
            actions[i] = select_action(obs, float(w), bool(stop), self.max_gain, self.scoring)
            matters[i] = not stop and omega_changes_choice(obs, self.max_gain, self.scoring)
        device = omega.device
        tensordict.set((self.group, "action"), torch.from_numpy(actions).to(device).reshape(*batch, 1))
        tensordict.set(OMEGA_MATTERS, torch.from_numpy(matters).to(device).reshape(*batch, 1))
        return tensordict


def decision_head(config) -> LagsDecision:
    """The decision rule of ``config`` (its scoring, and G_max of its sensor ``config.env``)."""
    env = config.env
    return LagsDecision(float(BeamSensor(env.sensor_radius, env.sensor_beams).max_gain), config.scoring)

