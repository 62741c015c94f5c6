"""The one learner of every run: the actor-critic of the run's model kind and team size
(:func:`make_network`), its A2C loss with entropy and GAE advantages (:mod:`lags_rl.loss`, eq.
16-19; or PPO's clipped surrogate, ``loss.algorithm=ppo``), Adam with a polynomially decaying
learning rate, the teacher when there is one (:mod:`lags_rl.teacher`), one update on a batch
(:func:`update`), and the checkpoint of it all (:func:`save`, :func:`resume_state`).
:mod:`lags_rl.train` runs the loop around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.modules import set_recurrent_mode
from torchrl.objectives.value import GAE

from .checkpoint import CheckpointError, config_of, is_resumable, load_checkpoint, load_weights, save_checkpoint
from .collect import frames_per_update
from .config import ConfigError, OptimConfig, TrainConfig
from .lags_head import decision_head
from .loss import DiagnosedA2CLoss, DiagnosedClipPPOLoss, StopLabel, a2c_objective, ppo_objective, with_trunk
from .models import make_agent, unread_features
from .teacher import Teacher
from .team_env import GROUP, make_team_agent


class TrainingError(RuntimeError):
    """A run that cannot go on (non-finite loss, bad resume file): a one-line message."""


@dataclass
class Learner:
    """The model and everything that updates it, with what the collectors run (``policy``) and
    how far it has come (``counters``: updates, frames, episodes; a resumed run's to go on from)."""

    agent: Any
    loss: DiagnosedA2CLoss | DiagnosedClipPPOLoss
    advantage: GAE
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    total_updates: int
    teacher: Teacher | None = None  # config.teacher: DAgger, then a decaying cloning term (lags_rl.teacher)
    policy: Any = None  # acting_policy(agent, config)
    passes: tuple[int, int] = (1, 1)  # (epochs, minibatches) of each batch: A2C one step on it, PPO loss.ppo_*
    critic_warmup_frames: int = 0  # loss.critic_warmup_frames: until then only the critic's term is applied
    counters: dict[str, int] = field(default_factory=lambda: {"updates": 0, "frames": 0, "episodes": 0})


def build_learner(config: TrainConfig, resume: str | Path | None = None) -> Learner:
    """The run's actor-critic (:func:`make_network`), its loss and advantage estimator
    (:func:`lags_rl.loss.a2c_objective`, the heads and keys of its model kind; with
    ``loss.algorithm=ppo`` :func:`lags_rl.loss.ppo_objective`, ``loss.ppo_epochs`` x
    ``loss.ppo_minibatches`` steps per batch), Adam with polynomially decaying learning rate,
    the teacher, and the policy the collectors run. With
    ``resume`` (a checkpoint, checked first by :func:`resume_state`) the weights, optimiser,
    schedule, counters and torch generator go on from it."""
    torch.manual_seed(config.seed)
    agent = make_network(config)
    if config.model.init_from is not None and resume is None:
        start_from(agent, config.model.init_from)
    pointer = config.model.kind == "candidate"
    stop_label = (StopLabel(config.loss.stop_label_coef, config.env.rho, config.env.max_candidates, GROUP)
                  if config.loss.stop_label_coef > 0 else None)
    ppo = config.loss.algorithm == "ppo"
    if ppo:
        loss, advantage = ppo_objective(agent, config.loss, group=GROUP, stop_label=stop_label)
    else:
        loss, advantage = a2c_objective(agent, config.loss, group=GROUP if pointer else None, omega_head=not pointer,
                                        stop_label=stop_label)
    passes = (config.loss.ppo_epochs, config.loss.ppo_minibatches) if ppo else (1, 1)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.optim.lr)
    scheduler, total_updates = _polynomial_schedule(config.optim, frames_per_update(config), optimizer)
    teacher = Teacher(config, agent, GROUP) if config.teacher.enabled else None
    learner = Learner(agent, loss, advantage, optimizer, scheduler, total_updates, teacher, acting_policy(agent, config),
                      passes, config.loss.critic_warmup_frames)
    if resume is not None:
        state = resume_state(resume, config, agent)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        learner.counters.update(state["counters"])
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"])
    return learner


def start_from(agent, path: str | Path) -> None:
    """``model.init_from``: load the weights of the checkpoint ``path`` into a new run's ``agent``.
    Every tensor of the actor (the image encoder and the policy head) must fit, else one
    :class:`CheckpointError` line; the critic's are taken where their shapes fit and start
    fresh elsewhere (e.g. a team's centralised critic over a single-robot pointer). A candidate
    feature this network reads and the file's did not (``model.teammate_distance``) starts with
    zero weights (:func:`lags_rl.models.unread_features`): the policy starts as the file's."""
    if not Path(path).is_file():
        raise CheckpointError(f"model.init_from={path}: no such checkpoint")
    own = agent.state_dict()
    weights = unread_features(load_checkpoint(path)["model"], own)
    fits = {k: v for k, v in weights.items() if k in own and getattr(v, "shape", None) == own[k].shape}
    actor = {t.data_ptr() for t in agent.get_policy_operator().state_dict().values()}
    missing = [k for k, v in own.items() if v.data_ptr() in actor and k not in fits]
    if missing:
        raise CheckpointError(f"model.init_from={path}: its actor does not fit this network: {missing[0]} is "
                              f"{tuple(getattr(weights.get(missing[0]), 'shape', ())) or 'missing'} in the file, "
                              f"{tuple(own[missing[0]].shape)} here")
    agent.load_state_dict({**own, **fits})


def make_network(config: TrainConfig):
    """The actor-critic ``config.model`` describes: ``kind=lags`` the (omega, stop) network of
    Table 3 (:func:`lags_rl.models.make_agent`), ``kind=candidate`` the shared-parameter candidate
    pointer on the robot group (:func:`lags_rl.team_env.make_team_agent`)."""
    if config.model.kind == "candidate":
        return make_team_agent(config)
    return make_agent(tuple(config.env.image_size), config.model.hidden, config.model.stop_bias, group=GROUP)[0]


def acting_policy(agent, config: TrainConfig):
    """What the collectors run: the actor, and with ``model.kind=lags`` the decision rule after it
    (:class:`lags_rl.lags_head.LagsDecision`: (omega, stop) -> the candidate, the env's action)."""
    policy = agent.get_policy_operator()
    if config.model.kind == "candidate":
        return policy
    return TensorDictSequential(policy, decision_head(config))


def _polynomial_schedule(optim: OptimConfig, per_update: int, optimizer: torch.optim.Optimizer):
    """The learning rate decays polynomially from ``optim.lr`` to ``optim.lr_end`` over the run's
    updates (``per_update`` frames each); returns the scheduler and the number of updates."""
    total_updates = max(1, math.ceil(optim.total_frames / per_update))
    floor = optim.lr_end / optim.lr

    def polynomial(update: int) -> float:
        progress = min(update / total_updates, 1.0)
        return floor + (1.0 - floor) * (1.0 - progress) ** optim.decay_power

    return torch.optim.lr_scheduler.LambdaLR(optimizer, polynomial), total_updates


# the settings that shape the network: a resumed run that changes one cannot load its weights (not
# env.robots: the observation and action shapes are the same at every team size, lags_rl.team_env)
NETWORK_KEYS = ("model.kind", "model.hidden", "model.privileged_critic", "model.privileged_area", "model.critic_hidden",
                "model.centralised_critic", "model.candidate_attention", "model.teammate_distance", "env.image_size")


def _setting(config: TrainConfig, key: str) -> Any:
    value = config
    for part in key.split("."):
        value = getattr(value, part)
    return list(value) if isinstance(value, tuple) else value


def resume_state(path: str | Path, config: TrainConfig, agent: Any | None = None) -> dict[str, Any]:
    """The checkpoint ``path`` to resume ``config`` (its stored config plus the overrides) from,
    checked before anything is written: it must be resumable (not an exported copy) and its
    weights must fit the network ``config`` describes (loaded into ``agent`` when given, else into
    a network built for the check only). A mismatch is one :class:`CheckpointError` line naming
    the file, the overridden setting that changed the network and the first differing tensor."""
    state = load_checkpoint(path)
    if not is_resumable(state):
        raise CheckpointError(f"{path}: an exported checkpoint (model only) cannot be resumed")
    if agent is None:
        agent = make_network(config)
    try:
        stored = config_of(state)
    except ConfigError:
        stored = None
    changed = [f"{key}={_setting(config, key)} (the checkpoint has {_setting(stored, key)})" for key in NETWORK_KEYS
               if stored is not None and _setting(config, key) != _setting(stored, key)]
    network = (f"the network of {', '.join(changed)}" if changed else
               f"the network of its config (model.kind={config.model.kind}, model.hidden={config.model.hidden}, "
               f"env.image_size={_setting(config, 'env.image_size')})")
    try:
        load_weights(agent, state["model"], path, network)
    except CheckpointError as exc:
        if not changed:
            raise
        raise CheckpointError(f"{exc}; a resumed run keeps its network: drop the override"
                              f"{'s' if len(changed) > 1 else ''}") from None
    return state


def save(path: Path, learner: Learner, config: TrainConfig, counters: dict[str, int]) -> None:
    save_checkpoint(path, learner.agent, learner.optimizer, learner.scheduler, config, counters)


def update(learner: Learner, batch: TensorDictBase, max_grad_norm: float, frames: int = 0) -> dict[str, float]:
    """One update on a batch (one worker's ``[T]``, or ``[workers, T]`` with ``collector.sync``):
    the advantages once, then one step on the whole batch (A2C), or with ``loss.algorithm=ppo``
    ``ppo_epochs`` passes over ``ppo_minibatches`` shuffled minibatches of its decisions, a step
    on each (:func:`minibatches`); raises TrainingError on a non-finite loss. Returns every loss
    term, the total, the entropy (with a composite action also per head: ``entropy_omega``,
    ``entropy_stop``), the loss's diagnostics (A2C ``log_ratio``, the policy lag,
    :class:`DiagnosedA2CLoss`, before the step; PPO ``clip_fraction``, ``kl_approx``, ``ESS``),
    the gradient norm and the rate; with several steps, each the mean over the steps; and the
    critic's :func:`explained_variance` of the batch's value targets.

    With a teacher (``frames``: collected before this batch) the batch is labelled and
    ``loss_clone`` (its weight times the cross-entropy to the teacher's actions) joins the sum;
    while imitating, the policy-gradient and entropy terms are reported but not applied, and
    ``teacher.replay_batches`` more steps are taken on minibatches of the aggregate (DAgger).
    Before ``loss.critic_warmup_frames`` only the critic's term is applied (and no replay)."""
    with torch.no_grad(), set_recurrent_mode(True):
        learner.advantage(batch)
    teacher = learner.teacher
    imitating = teacher is not None and teacher.imitating(frames)
    warming = frames < learner.critic_warmup_frames
    labelled = teacher.label(batch) if teacher is not None else None  # flat, as the minibatches
    if imitating:
        teacher.add(labelled)
    steps = [_objective_step(learner, part, labels, frames, imitating, warming, max_grad_norm)
             for part, labels in minibatches(batch, labelled, *learner.passes)]
    learner.scheduler.step()
    for _ in range(teacher.settings.replay_batches if imitating and not warming else 0):  # DAgger: retrain on the aggregate
        replayed, _ = teacher.cross_entropy(teacher.replay())
        _step(learner, replayed, max_grad_norm)
    out = {name: sum(step[name] for step in steps) / len(steps) for name in steps[0]}
    keys = learner.advantage.tensor_keys
    out["explained_variance"] = explained_variance(batch.get(keys.value), batch.get(keys.value_target))
    out["lr"] = learner.optimizer.param_groups[0]["lr"]
    return out


def explained_variance(values: torch.Tensor, targets: torch.Tensor) -> float:
    """1 - Var[target - value] / Var[target] over a batch (the critic's fit, as SB3 and CleanRL log
    it): 1 for a perfect critic, 0 for one no better than the mean, negative when worse; NaN when
    the targets do not vary. The values are the critic's before the batch's step."""
    values, targets = values.detach().double().reshape(-1), targets.detach().double().reshape(-1)
    spread = targets.var(unbiased=False)
    if not spread > 0:
        return float("nan")
    return float(1.0 - (targets - values).var(unbiased=False) / spread)


def minibatches(batch: TensorDictBase, labelled: TensorDictBase | None, epochs: int, count: int):
    """``(part, its teacher labels)`` for each step of an update: the whole batch once (A2C,
    ``epochs = count = 1``), else ``epochs`` passes, each over the batch's decisions shuffled
    (the torch generator) and split into ``count`` minibatches of near-equal size (PPO)."""
    if (epochs, count) == (1, 1):
        yield batch, labelled
        return
    flat = batch.reshape(-1)
    for _ in range(epochs):
        for rows in torch.randperm(flat.shape[0]).tensor_split(count):
            yield flat[rows], (labelled[rows] if labelled is not None else None)


def _objective_step(learner: Learner, batch: TensorDictBase, labelled: TensorDictBase | None, frames: int,
                    imitating: bool, warming: bool, max_grad_norm: float) -> dict[str, float]:
    """The loss on ``batch`` (with the teacher's cloning term on ``labelled``), one step on it
    (on the critic's term alone while ``warming``), and what :func:`update` reports of it. The
    shared trunk runs once, here, and the actor's, the critic's and the cloning terms read its
    output (:func:`lags_rl.loss.with_trunk`)."""
    batch, labelled = with_trunk(learner.agent, batch, labelled)
    losses = learner.loss(batch)
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    teacher, extra = learner.teacher, {}
    if teacher is not None:
        cross_entropy, agreement = teacher.cross_entropy(labelled, embedded=True)
        extra = {"clone_weight": teacher.clone_weight(frames), "teacher_agreement": float(agreement),
                 "clone_cross_entropy": float(cross_entropy.detach())}
        terms["loss_clone"] = extra["clone_weight"] * cross_entropy
    for name, value in terms.items():
        if not torch.isfinite(value):
            raise TrainingError(f"{name} is {value.item()} (non-finite)")
    applied = ({"loss_critic": terms["loss_critic"]} if warming else
               {k: v for k, v in terms.items() if not (imitating and k in ("loss_objective", "loss_entropy"))})
    total = sum(applied.values())
    grad_norm = _step(learner, total, max_grad_norm)
    out = {k: float(v.detach()) for k, v in terms.items()}
    out.update(extra)
    entropy = losses.get("entropy", torch.tensor(float("nan")))
    out.update(loss_total=float(total.detach()), entropy=float(entropy.detach()), grad_norm=float(grad_norm))
    out.update({k: float(v.float().mean()) for k, v in losses.items()  # a team's PPO ESS: one per robot
                if k.startswith(("entropy_", "log_ratio", "stop_label_", "clip_fraction", "kl_approx", "ESS"))})
    return out


def _step(learner: Learner, loss: torch.Tensor, max_grad_norm: float) -> torch.Tensor:
    """One Adam step on ``loss`` with the gradient clipped to ``max_grad_norm``; its norm."""
    learner.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(learner.agent.parameters(), max_grad_norm)
    if not torch.isfinite(grad_norm):
        raise TrainingError(f"the gradient norm is {grad_norm.item()} (non-finite)")
    learner.optimizer.step()
    return grad_norm
