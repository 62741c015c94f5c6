"""A vote of several candidate-pointer policies: one policy whose action probabilities are the
mean of its members' (a mixture), each member reading the same observation.

``mixture_policy([p0, p1, ...])`` takes the policy operators of :func:`lags_rl.models.make_candidate_agent`
(every one ending in the same kind of masked distribution) and returns one of the same layout: its
logits are ``log(mean_m softmax_m)`` over the valid actions, so its mode is the action the members
give the most probability on average (soft voting), and its stop probability (``stop_threshold``)
the members' mean. The distribution (and its keys) is the first member's: with a team's
turn order (:class:`lags_rl.turns.TurnOrderedCategorical`) the mixture's logits are what the turns
mask, robot by robot.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import (ProbabilisticTensorDictSequential, TensorDictModuleBase, TensorDictSequential)


class MixtureLogits(TensorDictModuleBase):
    """``logits`` = log of the mean of the members' masked softmax (each member: every module of
    its policy before the distribution). Masked actions get logit 0: the distribution masks them."""

    def __init__(self, members: Sequence[TensorDictSequential], logits_key, mask_key) -> None:
        super().__init__()
        self.members = torch.nn.ModuleList(members)
        self.logits_key, self.mask_key = logits_key, mask_key
        self.in_keys = sorted({key for member in members for key in member.in_keys} | {mask_key}, key=str)
        self.out_keys = [logits_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        valid = tensordict.get(self.mask_key).bool()
        log_probs = [torch.log_softmax(member(tensordict.clone(False)).get(self.logits_key)
                                       .masked_fill(~valid, -torch.inf), -1) for member in self.members]
        mixture = torch.logsumexp(torch.stack(log_probs), 0) - math.log(len(log_probs))
        tensordict.set(self.logits_key, mixture.masked_fill(~valid, 0.0))
        return tensordict


def mixture_policy(policies: Sequence[ProbabilisticTensorDictSequential]) -> ProbabilisticTensorDictSequential:
    """One policy voting with ``policies`` (:class:`MixtureLogits`, then the first one's distribution)."""
    if not policies:
        raise ValueError("mixture_policy: no policy given")
    if len(policies) == 1:
        return policies[0]
    distribution = policies[0].module[-1]
    logits_key, mask_key = distribution.in_keys[0], distribution.in_keys[1]  # (logits, mask, ...) of make_candidate_agent
    if _leaf(logits_key) != "logits" or _leaf(mask_key) != "action_mask":
        raise ValueError(f"mixture_policy: the distribution reads {distribution.in_keys}, not (logits, action_mask, ...)")
    members = [TensorDictSequential(*policy.module[:-1]) for policy in policies]
    for policy, member in zip(policies, members):
        if logits_key not in member.out_keys or type(policy.module[-1]) is not type(distribution) \
                or policy.module[-1].in_keys != distribution.in_keys:
            raise ValueError("mixture_policy: every policy must write the same logits into the same distribution")
    return type(policies[0])(MixtureLogits(members, logits_key, mask_key), distribution)


def _leaf(key) -> str:
    return key[-1] if isinstance(key, tuple) else key
