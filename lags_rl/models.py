"""The global-perception network (paper section 5.2, Table 3, Figure 4) as TorchRL modules.

image (3, H, W) -> Conv 16-8/4 valid -> Conv 32-4/2 valid -> Conv 32-3/2 same -> Conv 32-3/2 same
(ReLU after each) -> FC 256 -> LSTM 256 -> actor head and critic head.

All maps are brought to one image size by the environment (``env.image_size``, 96x96 for the
shipped policies): a smaller map is padded (padding reads as occupied), a larger one is seen
downsampled to fit (one integer factor, the maximum over each block: :class:`envs.task.ExplorationTask`),
so one network serves every map size without retraining.

The actor outputs a distribution over the composite action ``("action", "omega")`` — the weight
of eq. 13, a Beta distribution on (0, 1) with concentrations ``1 + softplus(x)`` (> 1: unimodal,
finite log-probabilities at the ends) — and ``("action", "stop")``, a Bernoulli. The paper
passes omega through a sigmoid; a Beta is the natural distribution on (0, 1) for a policy
gradient, has an analytic entropy, and needs no change-of-variables term (a sigmoid-squashed
Normal would). Deterministic evaluation (``ExplorationType.DETERMINISTIC``, :mod:`lags_rl.rollout`)
takes omega = the Beta's *mean* ``c1 / (c1 + c0)`` and stop = the Bernoulli's mode (stop iff
p > 0.5): tensordict's ``CompositeDistribution.deterministic_sample`` gives each head's mean,
or its mode where the support is enumerable, and a Beta has no ``deterministic_sample`` of its
own. The Beta's mode ``(c1 - 1) / (c1 + c0 - 2)`` is not used.

:func:`make_candidate_agent` is the other policy (``model.kind=candidate``): it picks a candidate
slot itself (a pointer over the candidates, plus stop and "continue"), through a
``MaskedCategorical`` with the action mask. Its convolutions end in ``AdaptiveAvgPool2d``, so one
set of weights runs on any map size; it has no LSTM. With the agent dimension of torchrl's
PettingZoo group as a batch dimension it is the shared-parameter team policy (one network for 1..8 robots).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import CompositeDistribution, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import ActorValueOperator, LSTMModule, ProbabilisticActor, ValueOperator

from .config import LagsScoring
from .teacher import local_scores

RECURRENT_KEYS = ("recurrent_state_h", "recurrent_state_c")


class ImageEncoder(nn.Module):
    """``conv`` then ``fc`` over the last three dimensions (C, H, W), any leading batch shape.

    Where a gradient is taken (the loss's batch) the convolutions run on a channels-last copy of
    the images: on the CPU the pointer's loss, forward and backward over 128 decisions, takes
    111 ms instead of 180 (docs/benchmarks.md). Without a gradient (acting, the advantages'
    values) the copy costs more than it saves, so the images stay as they are."""

    conv: nn.Module
    fc: nn.Module

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        batch = image.shape[:-3]
        images = image.reshape(-1, *image.shape[-3:])
        if torch.is_grad_enabled():
            images = images.contiguous(memory_format=torch.channels_last)
        out = self.fc(self.conv(images))
        return out.reshape(*batch, -1)


class ConvEncoder(ImageEncoder):
    """The four convolutions of Table 3 and the FC layer.

    ``robot``: the input is a robot group's images ``(..., N, C', H, W)`` and the network reads
    robot ``robot``'s first ``in_channels`` planes (the single-robot planes: belief, own cell,
    candidates), a ``(...)``-batched image: the (omega, stop) network on the group env, one robot
    being a team of one."""

    def __init__(self, image_size: tuple[int, int], hidden: int = 256, in_channels: int = 3,
                 robot: int | None = None) -> None:
        super().__init__()
        self.robot, self.in_channels = robot, in_channels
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
        if self.robot is not None:
            image = image[..., self.robot, : self.in_channels, :, :]
        return super().forward(image)


class ActorHead(nn.Module):
    """LSTM features -> Beta concentrations of omega and the stop logit.

    The stop logit starts at ``stop_bias`` (``model.stop_bias``; -3: p = 0.047 a decision, so a
    fresh policy stops within 30 decisions with p = 0.76; -5: p = 0.0067, within 30 with 0.18),
    so a fresh policy explores rather than stopping at random; when to stop is learnt.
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


def make_agent(image_size: tuple[int, int], hidden: int = 256, stop_bias: float = -3.0,
               group: str | None = None) -> tuple[ActorValueOperator, LSTMModule]:
    """The actor-critic with a shared trunk (conv + FC + LSTM); returns it and its LSTM.
    ``stop_bias``: the initial bias of the stop logit (:class:`ActorHead`). ``group``: the image
    is robot 0's of that group, ``(group, "observation", "image")[..., 0, :3]`` (one robot, a team
    of one), so the LSTM sees the collector's time as the last batch dimension; everything else
    (LSTM states, the (omega, stop) action, the value) sits at the root, as without a group."""
    image = (group, "observation", "image") if group else "image"
    encoder = TensorDictModule(ConvEncoder(image_size, hidden, robot=0 if group else None), in_keys=[image],
                               out_keys=["embedding"])
    lstm = LSTMModule(
        input_size=hidden,
        hidden_size=hidden,
        in_keys=["embedding", *RECURRENT_KEYS],
        out_keys=["features", *(("next", k) for k in RECURRENT_KEYS)],
    )
    trunk = TensorDictSequential(encoder, lstm)
    head = TensorDictModule(
        ActorHead(hidden, stop_bias),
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


# ------------------------------------------------------------------------------- candidate pointer
# MI / G_max, distance / R, clearance / R, is_local, near_teammate, offset / R (2), then two that let the
# pointer express the LAGS rule's score exactly (the teacher's, lags_rl.teacher): distance / the decision's
# largest distance (eq. 13's d) and the local score of eq. 10-11
CANDIDATE_FEATURES = 9
# with ``teammate_distance``: one more, the nearest teammate's path to the candidate as exp(-d / (2R))
# (0 where no teammate reaches it, so a robot alone reads 0 everywhere)
TEAMMATE_DISTANCE_SCALE = 2.0
CANDIDATE_KEYS = ("position", "candidate_points", "candidate_mi", "candidate_distance", "candidate_clearance",
                  "candidate_is_local")


class PooledConvEncoder(ImageEncoder):
    """image (C, H, W) -> Conv 16-8/4 -> Conv 32-4/2 -> Conv 32-3/1 same (ReLU after each) ->
    AdaptiveAvgPool2d(pooled) -> FC ``hidden``: the same weights for any map size >= 20x20."""

    def __init__(self, in_channels: int, hidden: int = 256, pooled: tuple[int, int] = (4, 4)) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 16, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, stride=1, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(pooled),
            nn.Flatten(),
        )
        self.fc = nn.Sequential(nn.Linear(32 * pooled[0] * pooled[1], hidden), nn.ReLU())


def candidate_features(position, points, mi, distance, clearance, is_local, near_teammate, max_gain: float,
                       radius: float, scoring: LagsScoring | None = None, teammate_distance=None) -> torch.Tensor:
    """(..., K, 9) normalised features of every candidate slot (see :data:`CANDIDATE_FEATURES`),
    (..., K, 10) with ``teammate_distance``.
    The last two of the nine: ``d`` of eq. 13 (empty slots are zero, so the largest distance is the valid
    slots' largest) and the local score of eq. 10-11 under ``scoring`` (default: the paper's), so
    the rule's score at omega = 0, ``local + eta (1 - d)`` (eq. 14), is linear in the features.
    With ``teammate_distance`` (the env's ``candidate_teammate_distance``, cells) a tenth:
    ``exp(-d_mate / (2R))``, 1 for a teammate on the candidate, 0.61 at one sensor radius R of
    path, 0 where none reaches it."""
    scoring = scoring if scoring is not None else LagsScoring()
    offset = (points - position.unsqueeze(-2)).float() / radius
    if near_teammate is None:
        near_teammate = torch.zeros_like(mi)
    mi, distance, clearance = mi.float(), distance.float(), clearance.float()
    longest = distance.amax(-1, keepdim=True)
    share = torch.where(longest > 0, distance / longest.clamp_min(1e-12), torch.zeros_like(distance))
    local = local_scores(mi, clearance, max_gain, scoring)  # eq. 10-11
    scalars = torch.stack([mi / max_gain, distance / radius, clearance / radius, is_local.float(),
                           near_teammate.float()], dim=-1)
    columns = [scalars, offset, share.unsqueeze(-1), local.unsqueeze(-1)]
    if teammate_distance is not None:
        columns.append(torch.exp(-teammate_distance.float() / (TEAMMATE_DISTANCE_SCALE * radius)).unsqueeze(-1))
    return torch.cat(columns, dim=-1)


def zero_feature_columns(weight: torch.Tensor, width: int) -> torch.Tensor:
    """A ``phi.0.weight`` (out, features) widened to ``width`` input columns with zeros: the
    candidate features it never read (appended last by :func:`candidate_features`) change nothing."""
    return torch.cat([weight, weight.new_zeros(weight.shape[0], width - weight.shape[1])], 1)


def unread_features(weights: dict, own: dict) -> dict:
    """``weights`` (a candidate pointer's state dict) for a network ``own`` that reads more
    candidate features: each ``phi.0.weight`` with fewer input columns than ``own``'s gets zero
    columns for the features it never read (:func:`candidate_features` appends them last), so
    the network's outputs are the file's."""
    out = dict(weights)
    for key, value in weights.items():
        target = own.get(key)
        if (key.endswith("phi.0.weight") and target is not None and value.ndim == 2 and target.ndim == 2
                and value.shape[0] == target.shape[0] and value.shape[1] < target.shape[1]):
            out[key] = zero_feature_columns(value, target.shape[1])
    return out


class CandidateAttention(nn.Module):
    """``layers`` transformer encoder layers (``torch.nn.TransformerEncoderLayer``, 4 heads, no
    dropout) over the candidate slots: each candidate's embedding ``phi_i`` attends to every valid
    candidate's, so its score can depend on the others (the last candidate left in a room against
    one of many in a hall); a greedy rule scores each alone. Empty slots are no one's keys."""

    def __init__(self, width: int, layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(nn.TransformerEncoderLayer(width, nhead=4, dim_feedforward=2 * width, dropout=0.0,
                                                               batch_first=True) for _ in range(layers))

    def forward(self, phi: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        batch, (slots, width) = phi.shape[:-2], phi.shape[-2:]
        x, ignored = phi.reshape(-1, slots, width), ~valid.reshape(-1, slots)
        ignored = ignored & ~ignored.all(-1, keepdim=True)  # a state with no candidate: its (unused) scores stay finite
        for layer in self.layers:
            x = layer(x, src_key_padding_mask=ignored)
        return x.reshape(*batch, slots, width)


class CandidateHead(nn.Module):
    """Image embedding + candidates -> logits of every action (K candidates, then ``n_extra``).

    Candidate i's logit is ``score(phi(features_i), embedding)``: one MLP ``phi`` over each
    candidate's normalised features, then an MLP over it concatenated with the image embedding,
    so the same weights score any number of slots. The extra actions (stop, and with a team
    "continue") get their logits from the embedding alone; stop starts at ``stop_bias`` (-3: a
    fresh policy rarely stops), continue at 0. With ``attention`` layers (:class:`CandidateAttention`)
    the ``phi_i`` first attend to each other, and the extra logits also read the valid candidates'
    largest ``phi`` (stop can weigh the best gain left); the forward then needs ``valid``, the
    candidates' part of the action mask. With ``teammate_distance`` each candidate also has the
    tenth feature of :func:`candidate_features` (the nearest teammate's path to it), and the
    forward needs it.
    """

    def __init__(self, hidden: int, max_gain: float, radius: float, n_extra: int = 2, candidate_hidden: int = 64,
                 stop_bias: float = -3.0, scoring: LagsScoring | None = None, attention: int = 0,
                 teammate_distance: bool = False) -> None:
        super().__init__()
        self.max_gain, self.radius = float(max_gain), float(radius)
        self.scoring = scoring if scoring is not None else LagsScoring()
        self.teammate_distance = teammate_distance
        self.phi = nn.Sequential(nn.Linear(CANDIDATE_FEATURES + teammate_distance, candidate_hidden), nn.ReLU(),
                                 nn.Linear(candidate_hidden, candidate_hidden), nn.ReLU())
        self.attention = CandidateAttention(candidate_hidden, attention) if attention else None
        self.score = nn.Sequential(nn.Linear(candidate_hidden + hidden, candidate_hidden), nn.ReLU(),
                                   nn.Linear(candidate_hidden, 1))
        self.extra = nn.Linear(hidden + (candidate_hidden if attention else 0), n_extra)
        with torch.no_grad():
            self.extra.bias.zero_()
            self.extra.bias[0].fill_(stop_bias)

    def forward(self, embedding, position, points, mi, distance, clearance, is_local, near_teammate=None, valid=None,
                teammate_distance=None):
        if self.teammate_distance and teammate_distance is None:
            raise ValueError("CandidateHead(teammate_distance=True) needs the candidates' teammate distances")
        features = candidate_features(position, points, mi, distance, clearance, is_local, near_teammate,
                                      self.max_gain, self.radius, self.scoring,
                                      teammate_distance if self.teammate_distance else None)
        phi = self.phi(features)
        summary = embedding
        if self.attention is not None:
            valid = valid[..., :phi.shape[-2]].bool()
            phi = self.attention(phi, valid)
            best = phi.masked_fill(~valid.unsqueeze(-1), -torch.inf).amax(-2)
            summary = torch.cat([embedding, torch.where(torch.isfinite(best), best, torch.zeros_like(best))], dim=-1)
        context = embedding.unsqueeze(-2).expand(*phi.shape[:-1], embedding.shape[-1])
        scores = self.score(torch.cat([phi, context], dim=-1)).squeeze(-1)
        return torch.cat([scores, self.extra(summary)], dim=-1)


AREA_SCALE = 1000.0  # a privileged critic reads the free cells still to explore in thousands


@dataclass(frozen=True)
class CriticSettings:
    """What the value reads and how (``config.model``): ``privileged`` the true explored rate e,
    ``area`` also the free cells still to explore (``unexplored_cells`` / :data:`AREA_SCALE`),
    ``width`` 0 a linear value, else an MLP with two hidden layers of that width, ``detached``
    the value loss does not train the image encoder (the critic reads the embedding without
    its gradient: the actor's features learn from the policy's terms only)."""

    privileged: bool = False
    area: bool = False
    width: int = 0
    detached: bool = False

    def __post_init__(self) -> None:
        if self.area and not self.privileged:
            raise ValueError("a critic reading the unexplored area needs privileged=True (both read the true map)")

    @property
    def privileged_keys(self) -> tuple[str, ...]:
        return ("explored_rate",) * self.privileged + ("unexplored_cells",) * self.area

    def layers(self, inputs: int) -> tuple[str, nn.Module]:
        """The value's layers over ``inputs`` numbers, and their attribute name (``linear``, as
        in every checkpoint before the MLP, or ``mlp``)."""
        if not self.width:
            return "linear", nn.Linear(inputs, 1)
        return "mlp", nn.Sequential(nn.Linear(inputs, self.width), nn.ReLU(), nn.Linear(self.width, self.width),
                                    nn.ReLU(), nn.Linear(self.width, 1))

    def inputs(self, embedding: torch.Tensor, privileged: tuple[torch.Tensor, ...]) -> list[torch.Tensor]:
        """The embedding (detached if so set) and the privileged inputs, scaled, as one list."""
        scale = {"explored_rate": 1.0, "unexplored_cells": 1.0 / AREA_SCALE}
        extra = [value.to(embedding.dtype) * scale[key] for key, value in zip(self.privileged_keys, privileged)]
        return [embedding.detach() if self.detached else embedding, *extra]


class RobotValue(nn.Module):
    """Each robot's value from its own embedding: V = w . [embedding, e] + b, with e the true
    explored rate (an asymmetric actor-critic: the critic reads what only training knows). Under
    ``env.reward=path`` the value is the progress still to come, ``progress_weight * (1 - min(e,
    rho) / rho)``, minus the path still to drive: the first part is linear in e, which the belief
    image can only guess (it does not show how much of the map is still unseen). The path still
    to drive grows with the free area still unseen, which e alone does not give across map sizes:
    with ``settings.area`` the value also reads it; with ``settings.width`` it is an MLP of its
    inputs (:class:`CriticSettings`)."""

    def __init__(self, hidden: int, settings: CriticSettings = CriticSettings(privileged=True)) -> None:
        super().__init__()
        self.settings = settings
        self.layer_name, layers = settings.layers(hidden + len(settings.privileged_keys))
        self.add_module(self.layer_name, layers)

    def forward(self, embedding: torch.Tensor, *privileged: torch.Tensor) -> torch.Tensor:
        return getattr(self, self.layer_name)(torch.cat(self.settings.inputs(embedding, privileged), dim=-1))


class TeamValue(nn.Module):
    """A centralised critic for a team with one reward: V = w . [mean_i h_i, max_i h_i, e] + b,
    the same for every robot, from every robot's embedding ``h_i`` (``[..., N, hidden]``, pooled
    over the robots, so it runs with any team size) and, when privileged, the true explored rate
    ``e`` (the team's: robot 0's); else ``e`` is left out. Returns ``[..., N, 1]``. The other
    :class:`CriticSettings` as in :class:`RobotValue`."""

    def __init__(self, hidden: int, settings: CriticSettings = CriticSettings()) -> None:
        super().__init__()
        self.settings = settings
        self.layer_name, layers = settings.layers(2 * hidden + len(settings.privileged_keys))
        self.add_module(self.layer_name, layers)

    def forward(self, embedding: torch.Tensor, *privileged: torch.Tensor) -> torch.Tensor:
        team, *extra = self.settings.inputs(embedding, tuple(value[..., 0, :] for value in privileged))
        value = getattr(self, self.layer_name)(torch.cat([team.mean(-2), team.amax(-2), *extra], dim=-1))
        return value.unsqueeze(-2).expand(*embedding.shape[:-1], 1)


def make_candidate_agent(
    in_channels: int,
    hidden: int,
    max_gain: float,
    radius: float,
    *,
    group: str | None = "robot",
    n_extra: int = 2,
    teammates: bool = True,
    candidate_hidden: int = 64,
    stop_bias: float = -3.0,
    critic: CriticSettings = CriticSettings(),
    scoring: LagsScoring | None = None,
    turn_radius: float | None = None,
    centralised_critic: bool = False,
    candidate_attention: int = 0,
    teammate_distance: bool = False,
) -> ActorValueOperator:
    """The candidate-pointer actor-critic: the policy picks a candidate slot (or stop, continue).

    Keys: with ``group`` (the torchrl PettingZoo layout) observations are read from
    ``(group, "observation", key)``, the mask from ``(group, "action_mask")`` and the action goes
    to ``(group, "action")``; without (a single-robot env) all of them sit at the root. The agent
    dimension of a group is a batch dimension: every robot runs the same weights (parameter
    sharing). Trunk: :class:`PooledConvEncoder` -> ``embedding``; actor: :class:`CandidateHead`
    -> ``logits`` -> ``MaskedCategorical`` (the mask as bool; stop is always valid); critic: a
    linear value of the same embedding (decentralised: each robot's own observation, which already
    holds the shared belief and every teammate's cell and target). With ``critic.privileged`` the
    value is linear in the embedding and the true explored rate (:class:`RobotValue`), which
    the actor never reads: the policy stays a function of the belief, and only the advantages
    (training) use the known map; the other :class:`CriticSettings` add the unexplored area, an
    MLP and a detached embedding.
    ``scoring``: the LAGS rule whose local score is a candidate feature
    (:func:`candidate_features`; the run's ``config.scoring``). With ``turn_radius`` the
    robots of a decision choose in turn (:class:`lags_rl.turns.TurnOrderedCategorical`, needs
    ``group``): each without the candidates within that many cells of the targets chosen before it.
    With ``centralised_critic`` (needs ``group``) the value is the team's, one for every robot,
    from all robots' embeddings (:class:`TeamValue`; with ``critic.privileged`` also the true
    explored rate): the critic of a team rewarded as one (``env.reward=team``). With
    ``candidate_attention`` layers the candidates attend to each other before they are scored
    (:class:`CandidateAttention`). With ``teammate_distance`` (needs ``teammates``) the head also
    reads ``candidate_teammate_distance``, the nearest teammate's path to each candidate.
    """
    from torchrl.modules import MaskedCategorical

    def key(*names):
        return (group, *names) if group else (names if len(names) > 1 else names[0])

    def obs(name):
        return key("observation", name) if group else name

    candidate_in = [obs(k) for k in CANDIDATE_KEYS] + ([obs("candidate_near_teammate")] if teammates else [])
    encoder = TensorDictModule(PooledConvEncoder(in_channels, hidden), in_keys=[obs("image")],
                               out_keys=[key("embedding")])
    if candidate_attention or teammate_distance:
        if not teammates:
            raise ValueError("candidate_attention and teammate_distance need teammates=True (the team's keys)")
        candidate_in.append(key("action_mask"))  # ``valid``, read with attention
    if teammate_distance:
        candidate_in.append(obs("candidate_teammate_distance"))
    head = TensorDictModule(CandidateHead(hidden, max_gain, radius, n_extra, candidate_hidden, stop_bias, scoring,
                                          candidate_attention, teammate_distance),
                            in_keys=[key("embedding"), *candidate_in], out_keys=[key("logits")])
    if turn_radius is None:
        distribution, dist_keys, dist_kwargs = MaskedCategorical, {}, {}
    else:
        from .turns import TurnOrderedCategorical

        distribution, dist_kwargs = TurnOrderedCategorical, {"radius": float(turn_radius)}
        dist_keys = {"points": obs("candidate_points"), "step": "step_count"}
    actor = ProbabilisticActor(
        head,
        in_keys={"logits": key("logits"), "mask": key("action_mask"), **dist_keys},
        out_keys=[key("action")],
        distribution_class=distribution,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
    )
    value_in = [key("embedding")] + [obs(name) for name in critic.privileged_keys]
    if centralised_critic:
        value = TeamValue(hidden, critic)
    elif critic != CriticSettings():
        value = RobotValue(hidden, critic)
    else:
        value = nn.Linear(hidden, 1)
    return ActorValueOperator(encoder, actor, ValueOperator(value, in_keys=value_in, out_keys=[key("state_value")]))
