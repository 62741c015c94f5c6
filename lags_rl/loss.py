"""The objective of every model kind: torchrl's ``A2CLoss`` with entropy (eq. 16-19) and GAE, or
for the candidate pointer torchrl's ``ClipPPOLoss`` (``loss.algorithm=ppo``, :func:`ppo_objective`).

:func:`a2c_objective` builds the loss and the advantage estimator for an actor-critic, reading
the keys of its action head: the paper's composite ``(omega, stop)`` action at the root with a
recurrent GAE (:class:`CompositeA2CLoss`, the LSTM network of Table 3), or a categorical action
of the robot group with GAE per robot over the time dimension (:class:`DiagnosedA2CLoss`, the
candidate pointer). As torchrl's multiagent ``mappo_ippo.py``, the loss and the advantage read
the group keys (each robot's reward and value, the team's done); the agent dimension is a
batch dimension (shared parameters).

The losses hold the actor's and the critic's heads only (``get_policy_head``,
``get_value_head``): the learner runs the shared trunk (the image encoder, and the LSTM of
Table 3) once on each batch, with the gradient, and both terms read its output
(:func:`with_trunk`, called by :func:`lags_rl.learner.update`). torchrl's operators would each
run the trunk, twice per step; the gradient is the same. A loss given a batch whose trunk output
carries no gradient (e.g. the embedding the collector stored) refuses it in one line. The
advantage estimators hold the whole value operator (their values are taken without a gradient,
before the step).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import CompositeDistribution
from torchrl.modules import set_recurrent_mode
from torchrl.modules.distributions.utils import composite_entropy
from torchrl.objectives import A2CLoss, ClipPPOLoss
from torchrl.objectives.value import GAE

from .config import LossConfig


def head_inputs(agent) -> list:
    """The keys of the shared trunk's output that the actor's and the critic's heads read (its
    out keys but the LSTM's next state)."""
    return [key for key in agent.module[0].out_keys if not (isinstance(key, tuple) and key[0] == "next")]


def with_trunk(agent, batch: TensorDictBase, labelled: TensorDictBase | None = None):
    """``batch`` (a shallow copy) with the output of ``agent``'s shared trunk (its common module:
    the image embedding, the LSTM's features), computed once with the gradient, for the loss's
    heads; and ``labelled`` (the same decisions, flattened: the teacher's) with the same output.
    In recurrent mode, as torchrl's losses run their networks: the LSTM goes through each row's
    time dimension, and the gradient through its states."""
    with set_recurrent_mode(True):
        batch = agent.module[0](batch.clone(False))
    if labelled is not None:
        labelled = labelled.clone(False)
        for key in head_inputs(agent):
            value = batch.get(key)
            labelled.set(key, value.reshape(*labelled.batch_size, *value.shape[batch.batch_dims:]))
    return batch, labelled


class _Diagnostics:
    """What a loss of this stack adds to torchrl's outputs, detached where it is for logging: the
    entries its forward pass records in ``self._diagnostics`` (the :class:`StopLabel` term among
    them, computed on the objective's own distribution by :meth:`_record_stop_label`). With
    ``trunk_keys`` (the heads' inputs from the shared trunk) a batch whose trunk output has no
    gradient while one is taken is refused: it did not go through :func:`with_trunk`."""

    stop_label: "StopLabel | None" = None
    trunk_keys: tuple = ()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if torch.is_grad_enabled():
            for key in self.trunk_keys:
                if not tensordict.get(key).requires_grad:
                    raise ValueError(f"the loss reads the shared trunk's output {key!r} and it has no gradient: "
                                     "pass the batch through lags_rl.loss.with_trunk first")
        self._diagnostics: dict[str, torch.Tensor] = {}
        out = super().forward(tensordict)
        for name, value in self._diagnostics.items():
            out.set(name, value)
        return out

    def _record_stop_label(self, dist, tensordict: TensorDictBase) -> None:
        if self.stop_label is not None:
            cross_entropy, accuracy = self.stop_label(dist, tensordict)
            self._diagnostics["loss_stop_label"] = self.stop_label.coef * cross_entropy
            self._diagnostics["stop_label_accuracy"] = accuracy


class DiagnosedA2CLoss(_Diagnostics, A2CLoss):
    """torchrl's A2CLoss that also returns, detached and for logging only, ``log_ratio``: the
    mean over the batch of log pi_current(a) - the stored ``sample_log_prob`` (the policy lag: 0
    for a batch collected with the current weights, negative for an asynchronous worker's batch
    collected with older ones). It comes from the objective's own forward pass, so before the
    optimiser step. The loss terms are torchrl's, unchanged.

    With a :class:`StopLabel` (``loss.stop_label_coef``, the candidate pointer) it adds
    ``loss_stop_label``, the label's cross-entropy on the same forward pass's distribution."""

    def _log_probs(self, tensordict: TensorDictBase):
        log_prob, dist = super()._log_probs(tensordict)  # the joint log-prob of the stored action, [*batch, 1]
        keys = self.tensor_keys.sample_log_prob
        keys = [keys] if isinstance(keys, (str, tuple)) else list(keys)  # one key, or one per head
        stored = sum(tensordict.get(key).reshape(log_prob.shape) for key in keys)
        self._diagnostics["log_ratio"] = (log_prob.detach() - stored).mean()
        self._record_stop_label(dist, tensordict)
        return log_prob, dist


class DiagnosedClipPPOLoss(_Diagnostics, ClipPPOLoss):
    """torchrl's ClipPPOLoss (``loss.algorithm=ppo``), unchanged, with the :class:`StopLabel` term
    on the distribution of its current policy. torchrl's own diagnostics come with it
    (``clip_fraction``, ``kl_approx``, ``ESS``: the ratio to the collecting policy)."""

    def _get_cur_log_prob(self, tensordict: TensorDictBase, params=None):
        log_prob, dist, is_composite = super()._get_cur_log_prob(tensordict, params)
        if params is None:  # the current policy (not a proximal copy)
            self._record_stop_label(dist, tensordict)
        return log_prob, dist, is_composite


class StopLabel:
    """A privileged label for the candidate pointer's stop (``loss.stop_label_coef``): at every
    decision of a batch, should the robot stop? Yes iff the true explored rate is above ``rho``
    (the env's success test of eq. 12, read from the critic's privileged ``explored_rate``; the
    actor never reads it). The term is the binary cross-entropy of ``p(stop)`` (slot ``stop_slot``
    = K of the actor's masked categorical; a team's turns never mask stop) against it, over the
    batch and the robots, so the stop learns from every decision, not only from the terminal
    rewards of the few it took. Decisions where stop is the only valid action are left out (there
    is no choice to teach). ``accuracy``: how often ``p(stop) > 1/2`` agrees with the label."""

    def __init__(self, coef: float, rho: float, stop_slot: int, group: str) -> None:
        self.coef, self.rho, self.stop_slot = float(coef), float(rho), int(stop_slot)
        self.explored_key, self.mask_key = (group, "observation", "explored_rate"), (group, "action_mask")

    def __call__(self, dist, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        mask = tensordict.get(self.mask_key).bool()
        others = torch.arange(mask.shape[-1], device=mask.device) != self.stop_slot  # every action but stop
        log_p = torch.log_softmax(dist.logits.masked_fill(~mask, torch.finfo(dist.logits.dtype).min), -1)
        log_stop, log_go = log_p[..., self.stop_slot], torch.logsumexp(log_p[..., others], -1)
        label = tensordict.get(self.explored_key)[..., 0] > self.rho
        choice = mask[..., others].any(-1)
        n = choice.sum().clamp(min=1)
        cross_entropy = -torch.where(label, log_stop, log_go).masked_fill(~choice, 0.0).sum() / n
        accuracy = (((log_stop > log_go) == label) & choice).sum() / n
        return cross_entropy, accuracy.detach()


class CompositeA2CLoss(DiagnosedA2CLoss):
    """A2CLoss for the composite (omega, stop) action: the entropy is analytic per head, and
    omega's log-probability can be masked where omega did not matter.

    The stock Monte-Carlo entropy needs ``rsample``, which a Bernoulli does not have (torchrl
    0.15); PPOLoss uses ``composite_entropy`` for this, and so do we: H = H(Beta) + H(Bernoulli).
    Each head's entropy is also returned (``entropy_omega``, ``entropy_stop``, for logging).

    With ``omega_matters_key`` (``loss.mask_omega``) the policy-gradient term is
    ``-A (log p(stop) + m log p(omega))`` with ``m`` the boolean the env recorded
    (:class:`lags_rl.lags_head.LagsDecision`, at the decision: not a stop, and some omega in [0, 1] picks another
    candidate). Where m = 0 the candidate, hence everything that follows, does not depend on
    omega, and omega is sampled independently of stop given the state, so that step's
    ``A grad log p(omega)`` has expectation zero: dropping it keeps the gradient unbiased and
    removes its variance. Without the key: torchrl's joint log-prob, unchanged.
    """

    OMEGA, STOP = ("action", "omega"), ("action", "stop")

    def __init__(self, *args, omega_matters_key: tuple[str, ...] | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.omega_matters_key = omega_matters_key
        self._diagnostics = {}

    def get_entropy_bonus(self, dist: torch.distributions.Distribution) -> torch.Tensor:
        if not isinstance(dist, CompositeDistribution):
            return super().get_entropy_bonus(dist)
        entropy = composite_entropy(dist)
        if isinstance(entropy, TensorDictBase):
            leaves = {key: v.reshape(*dist.batch_shape, -1).sum(-1) for key, v in entropy.items(True, True)}
            for key, value in leaves.items():  # ("action", "omega_entropy") -> entropy_omega
                name = (key[-1] if isinstance(key, tuple) else key).removesuffix("_entropy")
                self._diagnostics[f"entropy_{name}"] = value.detach().mean()
            entropy = torch.stack(list(leaves.values()), -1).sum(-1)
        return entropy.unsqueeze(-1)

    def _log_probs(self, tensordict: TensorDictBase):
        joint, dist = super()._log_probs(tensordict)  # also records the log-ratio of the joint action
        if self.omega_matters_key is None or not isinstance(dist, CompositeDistribution):
            return joint, dist
        omega = dist.dists[self.OMEGA].log_prob(tensordict.get(self.OMEGA))
        stop = dist.dists[self.STOP].log_prob(tensordict.get(self.STOP))
        matters = tensordict.get(self.omega_matters_key).reshape(omega.shape)
        return stop + torch.where(matters, omega, torch.zeros_like(omega)), dist  # [*batch, 1], as the joint


def group_keys(group: str) -> dict[str, tuple[str, ...]]:
    """The value keys of a torchrl agent group: each robot's reward, done flags, value and
    advantage (``mappo_ippo.py`` sets the same on its loss and its GAE)."""
    names = ("reward", "done", "terminated")
    keys = {name: (group, name) for name in names}
    keys.update(value=(group, "state_value"), advantage=(group, "advantage"), value_target=(group, "value_target"))
    return keys


def a2c_objective(agent, settings: LossConfig, *, group: str | None = None, omega_head: bool = False,
                  stop_label: StopLabel | None = None) -> tuple[DiagnosedA2CLoss, GAE]:
    """The A2C loss (policy gradient + ``critic_coeff`` x l2 value loss - ``entropy_coeff`` x
    entropy, eq. 16-19) and the advantage estimator of ``agent`` (an ``ActorValueOperator``).

    ``omega_head``: the composite (omega, stop) action at the root key and a recurrent GAE (the
    LSTM network); ``settings.mask_omega`` masks omega's log-probability where omega did not
    matter (:class:`CompositeA2CLoss`, read from the decision's ``omega_matters``, which the
    decision rule after the actor writes: :class:`lags_rl.lags_head.LagsDecision`).
    ``group``: the action, its log-probability and the value keys are the group's
    (:func:`group_keys`), GAE runs per robot. The advantages are standardised over each update's
    batch with ``loss.normalize_advantage=batch`` (torchrl's ``average_gae``), raw with ``none``.
    ``stop_label`` (the pointer, ``loss.stop_label_coef`` > 0) adds its :class:`StopLabel` term.
    """
    common = dict(entropy_coeff=settings.entropy_coeff, critic_coeff=settings.critic_coeff, loss_critic_type="l2")
    average = settings.normalize_advantage == "batch"
    if omega_head:
        loss = CompositeA2CLoss(
            agent.get_policy_head(), agent.get_value_head(),
            omega_matters_key="omega_matters" if settings.mask_omega else None, **common)
        loss.set_keys(action="action")  # the composite action lives at the root key
        loss.trunk_keys = tuple(head_inputs(agent))
        advantage = GAE.for_recurrent(gamma=settings.gamma, lmbda=settings.lmbda,
                                      value_network=agent.get_value_operator(), average_gae=average)
        return loss, advantage
    return _group_objective(DiagnosedA2CLoss(agent.get_policy_head(), agent.get_value_head(), **common),
                            agent, settings, group, stop_label)


def ppo_objective(agent, settings: LossConfig, *, group: str, stop_label: StopLabel | None = None
                  ) -> tuple[DiagnosedClipPPOLoss, GAE]:
    """``loss.algorithm=ppo`` for the candidate pointer: torchrl's clipped surrogate
    ``-min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``r = pi(a) / pi_old(a)`` (eps
    ``settings.clip_epsilon``), the same value loss, entropy bonus, group keys, GAE and
    advantage standardisation as :func:`a2c_objective`. The advantages are estimated once per
    batch; :func:`lags_rl.learner.update` then takes ``ppo_epochs`` passes over its minibatches."""
    loss = DiagnosedClipPPOLoss(agent.get_policy_head(), agent.get_value_head(),
                                clip_epsilon=settings.clip_epsilon, entropy_coeff=settings.entropy_coeff,
                                critic_coeff=settings.critic_coeff, loss_critic_type="l2", normalize_advantage=False)
    return _group_objective(loss, agent, settings, group, stop_label)


def _group_objective(loss, agent, settings: LossConfig, group: str | None, stop_label: StopLabel | None):
    """``loss`` on the keys of the robot group (:func:`group_keys`), with its stop label and GAE."""
    keys = group_keys(group) if group else {}
    if group:
        loss.set_keys(action=(group, "action"), sample_log_prob=(group, "action_log_prob"), **keys)
    loss.stop_label = stop_label
    loss.trunk_keys = tuple(head_inputs(agent))
    advantage = OneCallGAE(agent.get_value_operator(), gamma=settings.gamma, lmbda=settings.lmbda,
                           average_gae=settings.normalize_advantage == "batch")
    advantage.set_keys(**keys)
    return loss, advantage


class OneCallGAE(GAE):
    """torchrl's GAE (for the paper's k-step advantage ``R_t - V(s_t)`` of section 5.3, as in
    every model kind here) with the values of a batch from one call of ``critic``: over
    the batch's observations and, from ``next``, only those of a truncated step and of each row's
    last step. Elsewhere the next observation of step t is step t + 1's, whose value that call
    already holds; a terminated step's next value is never read. So the critic reads T + a few
    observations instead of 2T (torchrl stacks both halves, 2 x 128 images a batch) and the
    advantages are those of two calls (``tests/test_team_train.py``). The time is the batch's last
    dimension (``[T]``, or ``[workers, T]`` with ``collector.sync``).

    torchrl's own ``GAE(shifted=True)`` reads as few observations, but places them with an
    elementwise ``scatter`` of every image that cost more than the second call saves here."""

    def __init__(self, critic, **kwargs) -> None:
        super().__init__(value_network=None, **kwargs)
        self.critic = critic

    def forward(self, tensordict: TensorDictBase, **kwargs) -> TensorDictBase:
        self.write_values(tensordict)
        return super().forward(tensordict, **kwargs)

    def write_values(self, batch: TensorDictBase) -> None:
        """``state_value`` and ``("next", state_value)`` (the value keys) of every step of ``batch``."""
        keys = self.tensor_keys
        done, terminated = batch.get(("next", keys.done)), batch.get(("next", keys.terminated))
        ends = (done & ~terminated).reshape(*batch.batch_size, -1).any(-1)  # truncated: a robot's or the team's
        ends[..., -1] = True  # the row's last step: its next observation is in no later step
        inputs = self.critic.in_keys
        root = batch.select(*inputs).reshape(-1)
        values = self.critic(torch.cat([root, batch.get("next").select(*inputs)[ends]], 0)).get(keys.value)
        value = values[: root.numel()].reshape(*batch.batch_size, *values.shape[1:])
        following = torch.roll(value, -1, dims=batch.batch_dims - 1)  # step t + 1's value (the last: replaced)
        following[ends] = values[root.numel():]
        batch.set(keys.value, value)
        batch.set(("next", keys.value), following)
