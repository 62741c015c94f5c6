"""The global-perception network (paper section 5.2, Table 3, Figure 4) as TorchRL modules.

image (3, H, W) -> Conv 16-8/4 valid -> Conv 32-4/2 valid -> Conv 32-3/2 same -> Conv 32-3/2 same
(ReLU after each) -> FC 256 -> LSTM 256 -> actor head and critic head.

All maps are padded to one image size by the environment (``env.image_size``, default 96x96,
padding reads as occupied), so one network serves every map up to that size.

The actor outputs a distribution over the composite action ``("action", "omega")`` — the weight
of eq. 13, a Beta distribution on (0, 1) with concentrations ``1 + softplus(x)`` (> 1: unimodal,
finite log-probabilities at the ends) — and ``("action", "stop")``, a Bernoulli. The paper
passes omega through a sigmoid; a Beta is the natural distribution on (0, 1) for a policy
gradient, has an analytic entropy and a mode for deterministic evaluation, and needs no
change-of-variables term (a sigmoid-squashed Normal would).
"""

from __future__ import annotations

import torch
from tensordict.nn import CompositeDistribution, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ActorValueOperator, LSTMModule, ProbabilisticActor, ValueOperator

RECURRENT_KEYS = ("recurrent_state_h", "recurrent_state_c")


class ConvEncoder(nn.Module):
    """The four convolutions of Table 3 and the FC layer."""

    def __init__(self, image_size: tuple[int, int], hidden: int = 256, in_channels: int = 3) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 16, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, stride=2, padding=1),  # "same" (stride 2: ceil(n / 2))
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, in_channels, *image_size)).shape[-1]
        self.fc = nn.Sequential(nn.Linear(flat, hidden), nn.ReLU())

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        batch = image.shape[:-3]
        out = self.fc(self.conv(image.reshape(-1, *image.shape[-3:])))
        return out.reshape(*batch, -1)


class ActorHead(nn.Module):
    """LSTM features -> Beta concentrations of omega and the stop logit.

    The stop logit starts at ``stop_bias`` (-3: p = 0.05), so a fresh policy explores rather
    than stopping at random; when to stop is learnt.
    """

    def __init__(self, hidden: int = 256, stop_bias: float = -3.0) -> None:
        super().__init__()
        self.linear = nn.Linear(hidden, 3)
        with torch.no_grad():
            self.linear.bias[2].fill_(stop_bias)

    def forward(self, features: torch.Tensor):
        out = self.linear(features)
        concentration = 1.0 + nn.functional.softplus(out[..., :2])
        return concentration[..., 0:1], concentration[..., 1:2], out[..., 2:3]


def beta_distribution(concentration1: torch.Tensor, concentration0: torch.Tensor) -> torch.distributions.Beta:
    return torch.distributions.Beta(concentration1, concentration0)


def bernoulli_distribution(logits: torch.Tensor) -> torch.distributions.Bernoulli:
    return torch.distributions.Bernoulli(logits=logits)


def make_agent(image_size: tuple[int, int], hidden: int = 256) -> tuple[ActorValueOperator, LSTMModule]:
    """The actor-critic with a shared trunk (conv + FC + LSTM); returns it and its LSTM."""
    encoder = TensorDictModule(ConvEncoder(image_size, hidden), in_keys=["image"], out_keys=["embedding"])
    lstm = LSTMModule(
        input_size=hidden,
        hidden_size=hidden,
        in_keys=["embedding", *RECURRENT_KEYS],
        out_keys=["features", *(("next", k) for k in RECURRENT_KEYS)],
    )
    trunk = TensorDictSequential(encoder, lstm)
    head = TensorDictModule(
        ActorHead(hidden),
        in_keys=["features"],
        out_keys=[("params", "omega", "concentration1"), ("params", "omega", "concentration0"),
                  ("params", "stop", "logits")],
    )
    actor = ProbabilisticActor(
        head,
        in_keys=["params"],
        out_keys=[("action", "omega"), ("action", "stop")],
        distribution_class=CompositeDistribution,
        distribution_kwargs={
            "distribution_map": {"omega": beta_distribution, "stop": bernoulli_distribution},
            "name_map": {"omega": ("action", "omega"), "stop": ("action", "stop")},
        },
        return_log_prob=True,
    )
    critic = ValueOperator(nn.Linear(hidden, 1), in_keys=["features"])
    return ActorValueOperator(trunk, actor, critic), lstm
