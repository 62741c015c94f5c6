"""Team decisions taken in turn: the robots of one team decision choose one after the other, and
each one's mask leaves out the candidates near the targets the robots before it have just chosen.

:class:`TurnOrderedCategorical` is the actor's distribution over the group's actions ``[..., N]``
(``model.turn_order``): per robot the masked categorical of the candidate pointer, sampled in
turn. The order rotates with the team's decision count (``step_count``): at decision s robot
``(s + t) % N`` has turn t, so every robot goes first as often as every other. Robot i's mask
drops each candidate within ``radius`` cells (Chebyshev distance, ``env.teammate_radius``, the
distance of the env's ``candidate_near_teammate`` flags) of a target chosen at an earlier turn
of the same decision; stop is always valid, and "continue" chooses no new target. A choice that
would leave a later robot no candidate does not narrow that robot's mask (the earlier ones still
do).

The joint log-probability is the sum of the robots' conditional ones (returned per robot, as
torchrl's ``MaskedCategorical`` returns them, so the loss's sum over the group is the joint's).
:meth:`TurnOrderedCategorical.entropy` is the sum of the conditional entropies under the masks of
the actions last sampled or scored (the loss scores the batch's actions first, then asks for the
entropy), else under the env's masks.
"""

from __future__ import annotations

import torch
from torch.distributions import Distribution, constraints


def of_robot(x: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
    """``x[..., robot, ...]``: the row of robot ``robot`` ``[...]`` (one per team decision) of a
    group tensor ``x`` ``[..., N, ...]``."""
    index = robot.reshape(*robot.shape, *([1] * (x.ndim - robot.ndim)))
    return x.gather(robot.ndim, index.expand(*robot.shape, 1, *x.shape[robot.ndim + 1:])).squeeze(robot.ndim)


class TurnOrderedCategorical(Distribution):
    """Masked categoricals over ``logits`` ``[..., N, A]`` (A = K + 2: K candidates, stop,
    continue), taken in turn; ``mask`` ``[..., N, A]``, ``points`` the candidates' cells
    ``[..., N, K, 2]``, ``step`` the team decision ``[..., 1]`` (None: robot 0 first)."""

    arg_constraints: dict = {}
    has_enumerate_support = False

    def __init__(self, logits: torch.Tensor, mask: torch.Tensor, points: torch.Tensor,
                 step: torch.Tensor | None = None, radius: float = 10.0) -> None:
        self.logits, self.env_mask, self.points = logits, mask.bool(), points
        self.radius = float(radius)
        n = logits.shape[-2]
        offset = (torch.zeros(logits.shape[:-2], dtype=torch.long, device=logits.device) if step is None
                  else step.reshape(logits.shape[:-2]).long() % n)
        turns = torch.arange(n, device=logits.device)
        self.turn_robot = (turns + offset.unsqueeze(-1)) % n  # [..., N]: the robot whose turn t is
        self.turn_of = (turns - offset.unsqueeze(-1)) % n  # [..., N]: the turn of robot i (the inverse)
        self._masks = self.env_mask
        super().__init__(batch_shape=logits.shape[:-1], validate_args=False)

    @property
    def support(self):
        return constraints.integer_interval(0, self.logits.shape[-1] - 1)

    # ----------------------------------------------------------------------------- turns
    def take_turns(self, choose) -> tuple[torch.Tensor, torch.Tensor]:
        """Go through the turns: ``choose(t, robot, masked_logits)`` gives the action ``[...]`` of
        the robot at turn t; returns (actions ``[..., N]``, the masks they were chosen under)."""
        k = self.points.shape[-2]
        masks = self.env_mask.clone()
        actions = torch.zeros(self.logits.shape[:-1], dtype=torch.long, device=self.logits.device)
        for t in range(self.logits.shape[-2]):
            robot = self.turn_robot[..., t]  # [...]
            pick = lambda x: of_robot(x, robot)  # noqa: E731
            mask = pick(masks)
            action = choose(t, robot, self.logits_under(pick(self.logits), mask))
            actions.scatter_(-1, robot.unsqueeze(-1), action.unsqueeze(-1))
            chose = action < k  # a new target (not stop, not continue)
            target = pick(self.points).gather(-2, action.clamp(max=k - 1).reshape(*action.shape, 1, 1)
                                              .expand(*action.shape, 1, 2)).squeeze(-2)  # [..., 2]
            near = (self.points - target.unsqueeze(-2).unsqueeze(-2)).abs().amax(-1) <= self.radius  # [..., N, K]
            later = (self.turn_of > t) & chose.unsqueeze(-1)  # [..., N]: robots still to choose
            drop = near & later.unsqueeze(-1)
            kept = masks[..., :k] & ~drop
            some_left = kept.any(-1, keepdim=True)  # else this choice does not narrow the mask
            masks = torch.cat([torch.where(some_left, kept, masks[..., :k]), masks[..., k:]], -1)
        return actions, masks

    @staticmethod
    def logits_under(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return logits.masked_fill(~mask, torch.finfo(logits.dtype).min)

    # ----------------------------------------------------------------------------- the distribution
    @torch.no_grad()
    def sample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        if len(sample_shape):
            raise ValueError("TurnOrderedCategorical draws one joint action per team decision (no sample_shape)")
        actions, self._masks = self.take_turns(
            lambda t, robot, logits: torch.distributions.Categorical(logits=logits).sample())
        return actions

    @property
    def mode(self) -> torch.Tensor:
        actions, self._masks = self.take_turns(lambda t, robot, logits: logits.argmax(-1))
        return actions

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode

    def masks_for(self, actions: torch.Tensor) -> torch.Tensor:
        """The mask each robot chose ``actions`` ``[..., N]`` under."""
        return self.take_turns(lambda t, robot, logits: actions.gather(-1, robot.unsqueeze(-1)).squeeze(-1))[1]

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = value.long()
        self._masks = self.masks_for(value)
        log_p = torch.log_softmax(self.logits_under(self.logits, self._masks), -1)
        return log_p.gather(-1, value.unsqueeze(-1)).squeeze(-1)

    def entropy(self) -> torch.Tensor:
        logits = self.logits_under(self.logits, self._masks)
        log_p = torch.log_softmax(logits, -1)
        return -(log_p.exp() * log_p).masked_fill(~self._masks, 0.0).sum(-1)
