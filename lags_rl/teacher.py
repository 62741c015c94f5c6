"""The teacher of the candidate pointer: a rule on the run's own candidates, stopping where the
true explored rate passes rho, as a batched torch function of the group env's observations; for a
team with ``model.turn_order``, taken in the policy's turns (each robot without the candidates near
the targets chosen before it). ``teacher.rule`` names it:

* ``lags-fixed``: the LAGS rule at omega = 0. :func:`rule_scores` is eq. 10-14 for every candidate
  slot of a batch of decisions (the numpy reference, one decision at a time, is
  :func:`lags_rl.agent.fused_scores`); :func:`teacher_actions` is
  :func:`lags_rl.agent.select_action` at omega = 0 for each robot.
* ``true-gain``: the same rule reading each candidate's true gain (``candidate_true_gain``: the
  cells its scan would add to the explored rate, on the known map) where eq. 10-11 read its MI.
  A privileged teacher (no explorer can know it): the MI counts unknown cells behind walls or
  outside the building that no scan will ever reveal as free; the true gain does not, so the rule
  rejects the candidates that would reveal nothing and goes to the nearest that reveals enough.
* ``coordinated``: Burgard et al.'s coordinated exploration (the ``coordinated`` team rule) on the
  candidates: :func:`coordinated_actions`.

The stop is read from the privileged explored rate (training only: the student never sees it).
The labels are what the rule on the same candidates would do in each state the student reaches
(DAgger's expert query), so they cost no extra episode. :class:`TeacherRule` is the rule of a
config; the ``teacher`` evaluation method runs it as a policy (:mod:`lags_rl.methods.teacher_rule`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .config import TEACHER_RULES, LagsScoring, turn_radius


def local_scores(mi: torch.Tensor, clearance: torch.Tensor, max_gain: float, scoring: LagsScoring) -> torch.Tensor:
    """Eq. 10-11 for every slot: ``min(I / I_ht, 1)``, or -1 at or below ``I_lt`` or next to a
    known obstacle (the numpy reference is :func:`lags_rl.agent.local_score`)."""
    local = torch.clamp(mi / (scoring.gain_high * max_gain), max=1.0)
    rejected = (mi <= scoring.gain_low * max_gain) | (clearance < scoring.min_clearance + 1)
    return torch.where(rejected, -torch.ones_like(local), local)


def rule_scores(mi: torch.Tensor, distance: torch.Tensor, clearance: torch.Tensor, mask: torch.Tensor,
                omega: float, max_gain: float, scoring: LagsScoring) -> torch.Tensor:
    """Eq. 14 ``local + eta * global`` (or the global score alone, ``use_local=False``) of every
    slot ``(..., K)``, in float64; ``-inf`` where ``mask`` is False. ``g`` and ``d`` of eq. 13 are
    normalised by their largest value over the valid slots of each decision."""
    mi, distance, clearance = (x.to(torch.float64) for x in (mi, distance, clearance))
    zero = torch.zeros_like(mi)
    g_max = torch.where(mask, mi, zero).amax(-1, keepdim=True)
    d_max = torch.where(mask, distance, zero).amax(-1, keepdim=True)
    g = torch.where(g_max > 0, mi / g_max.clamp_min(1e-300), zero)
    d = torch.where(d_max > 0, distance / d_max.clamp_min(1e-300), zero)
    score = omega * g + (1.0 - omega) * (1.0 - d)  # eq. 13
    if scoring.use_local:
        score = local_scores(mi, clearance, max_gain, scoring) + scoring.eta * score
    return torch.where(mask, score, torch.full_like(score, -torch.inf))


def teacher_actions(observation: TensorDictBase, max_gain: float, scoring: LagsScoring, rho: float,
                    step: torch.Tensor | None = None, turn_radius: float | None = None,
                    gain: str = "candidate_mi") -> torch.Tensor:
    """The teacher's action for every robot of a batch of group observations (``(..., N)`` int64):
    the best valid candidate by :func:`rule_scores` at omega = 0 (ties: the lower slot), or stop
    (slot K) once the true explored rate is above ``rho`` or no candidate is left. With
    ``turn_radius`` (a team with ``model.turn_order``) the robots choose in the policy's turns
    (``step``: the team decision, :class:`lags_rl.turns.TurnOrderedCategorical`): each takes its
    best candidate not within ``turn_radius`` of a target chosen before it in that decision.
    ``gain``: the observation key eq. 10-11 read (``candidate_true_gain`` for ``true-gain``)."""
    mask = observation.get("candidate_mask").bool()
    scores = rule_scores(observation.get(gain), observation.get("candidate_distance"),
                         observation.get("candidate_clearance"), mask, 0.0, max_gain, scoring)
    stop = (observation.get("explored_rate")[..., 0] > rho) | ~mask.any(-1)
    k = mask.shape[-1]
    if turn_radius is None:
        best = scores.argmax(-1)  # the first of equal maxima: the lower index, as select_action
    else:
        from .turns import TurnOrderedCategorical

        low = torch.finfo(scores.dtype).min  # stop (and continue, never allowed) below every candidate
        logits = torch.cat([torch.nan_to_num(scores, neginf=low), torch.full_like(scores[..., :2], low / 2)], -1)
        allowed = torch.cat([mask & ~stop.unsqueeze(-1), torch.ones_like(mask[..., :1]), torch.zeros_like(mask[..., :1])],
                            -1)
        best = TurnOrderedCategorical(logits, allowed, observation.get("candidate_points"), step, turn_radius).mode
    return torch.where(stop, torch.full_like(best, k), best)


def coordinated_actions(observation: TensorDictBase, rho: float, sensor_radius: float, beta: float = 1.0,
                        step: torch.Tensor | None = None, turn_radius: float | None = None) -> torch.Tensor:
    """Burgard et al.'s coordinated exploration (``coordinated``, :class:`lags_rl.methods.team.
    CoordinatedFrontiers`) on the run's candidates, in the policy's turns: each candidate starts with
    utility 1; the robot whose turn it is takes its candidate with the largest ``U - beta * d / R``
    (``d`` its path length, ``R`` the sensor radius), and every candidate within ``R`` of that
    target loses ``1 - dist / R`` of its utility (Euclidean) for the robots after it. With
    ``turn_radius`` the candidates the policy's turn mask leaves out are left out here too, so the
    label is always an action the student can take. Stop (slot K) as :func:`teacher_actions`."""
    from .turns import TurnOrderedCategorical, of_robot

    mask = observation.get("candidate_mask").bool()
    points = observation.get("candidate_points")
    cost = beta * observation.get("candidate_distance").to(torch.float64) / sensor_radius
    stop = (observation.get("explored_rate")[..., 0] > rho) | ~mask.any(-1)
    k = mask.shape[-1]
    allowed = torch.cat([mask & ~stop.unsqueeze(-1), torch.ones_like(mask[..., :1]), torch.zeros_like(mask[..., :1])], -1)
    logits = torch.zeros(allowed.shape, dtype=torch.float64)
    claimed: list[tuple[torch.Tensor, torch.Tensor]] = []  # (target cell [..., 2], chose a target [...]) per turn
    low = torch.finfo(torch.float64).min

    def choose(t, robot, masked):
        cells = of_robot(points, robot).to(torch.float64)  # [..., K, 2]
        utility = torch.ones(cells.shape[:-1], dtype=torch.float64)
        for target, chose in claimed:
            near = (1.0 - (cells - target.unsqueeze(-2)).norm(dim=-1) / sensor_radius).clamp(min=0.0)
            utility = utility - near * chose.unsqueeze(-1)
        score = utility - of_robot(cost, robot)
        valid = masked[..., :k] > low
        score = torch.where(valid, score, torch.full_like(score, -torch.inf))
        best = score.argmax(-1)
        action = torch.where(valid.any(-1), best, torch.full_like(best, k))  # no valid candidate: stop
        target = cells.gather(-2, best.reshape(*best.shape, 1, 1).expand(*best.shape, 1, 2)).squeeze(-2)
        claimed.append((target, action < k))
        return action

    radius = -1.0 if turn_radius is None else turn_radius  # None: no turn mask (the robots still take turns)
    actions, _ = TurnOrderedCategorical(logits, allowed, points, step, radius).take_turns(choose)
    return torch.where(stop, torch.full_like(actions, k), actions)


class TeacherRule:
    """The rule ``config.teacher.rule`` names (or ``rule``), with the run's scoring, sensor, rho and
    turns: called with a batch of group observations (and the team decision, for the turns), it
    gives every robot's action ``(..., N)``."""

    def __init__(self, config, rule: str | None = None) -> None:
        from envs import BeamSensor

        self.rule = rule or config.teacher.rule
        if self.rule not in TEACHER_RULES[1:]:
            raise ValueError(f"teacher.rule: must be one of {', '.join(TEACHER_RULES[1:])}, got {self.rule!r}")
        self.max_gain = float(BeamSensor(config.env.sensor_radius, config.env.sensor_beams).max_gain)
        self.scoring, self.rho = config.scoring, float(config.env.rho)
        self.sensor_radius = float(config.env.sensor_radius)
        self.turn_radius = turn_radius(config)

    def __call__(self, observation: TensorDictBase, step: torch.Tensor | None = None) -> torch.Tensor:
        if self.rule == "coordinated":
            return coordinated_actions(observation, self.rho, self.sensor_radius, 1.0, step, self.turn_radius)
        gain = "candidate_true_gain" if self.rule == "true-gain" else "candidate_mi"
        return teacher_actions(observation, self.max_gain, self.scoring, self.rho, step, self.turn_radius, gain)


class Teacher:
    """DAgger for the candidate pointer (``config.teacher``): the teacher labels every state the
    student's own rollouts reach (:class:`TeacherRule`), the labelled decisions are aggregated
    (the latest ``buffer_frames``, a torchrl ``ReplayBuffer``), and the actor is trained on them by
    cross-entropy. For the first ``imitation_frames`` this is all the actor learns (the critic
    learns its value loss meanwhile); after them the cross-entropy on each batch is added to the
    A2C loss with a weight that decays linearly from ``clone_coef`` to 0 over
    ``clone_decay_frames`` (:meth:`clone_weight`)."""

    LABEL = "teacher_action"

    def __init__(self, config, agent, group: str = "robot") -> None:
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.data.replay_buffers.samplers import RandomSampler

        self.settings, self.group = config.teacher, group
        self.policy = agent.get_policy_operator()  # the whole actor: trunk, then head
        self.head = agent.get_policy_head()  # for decisions that already hold the trunk's output
        self.rule = TeacherRule(config)
        self.keys = list(self.policy.in_keys)  # the group's observations, and the team decision for the turns
        self.aggregate = ReplayBuffer(storage=LazyTensorStorage(self.settings.buffer_frames), sampler=RandomSampler(),
                                      batch_size=self.settings.replay_batch_size)

    def imitating(self, frames: int) -> bool:
        """Whether the run (``frames`` collected before this update) is still in the DAgger phase."""
        return frames < self.settings.imitation_frames

    def clone_weight(self, frames: int) -> float:
        """The cloning term's weight after ``frames``: 1 while imitating, then ``clone_coef``
        decaying linearly to 0 over ``clone_decay_frames``."""
        if self.imitating(frames):
            return 1.0
        decay = self.settings.clone_decay_frames
        done = (frames - self.settings.imitation_frames) / decay if decay else 1.0
        return self.settings.clone_coef * max(0.0, 1.0 - done)

    def label(self, batch: TensorDictBase) -> TensorDictBase:
        """The decisions of ``batch`` flattened, with the policy's inputs and the teacher's label
        ``(group, "teacher_action")``; added to the aggregate while imitating (``add``)."""
        flat = batch.reshape(-1)
        labels = self.rule(flat.get((self.group, "observation")), flat.get("step_count", None))
        labelled = flat.select(*self.keys)
        labelled.set((self.group, self.LABEL), labels)
        return labelled

    def add(self, labelled: TensorDictBase) -> None:
        self.aggregate.extend(labelled)

    def cross_entropy(self, labelled: TensorDictBase, embedded: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean ``-log pi(teacher's action)`` over the decisions and robots of ``labelled``, and
        (detached) the share of them where the student's most likely action is the teacher's.
        ``embedded``: ``labelled`` holds the trunk's output already (the learner computed it for
        the loss), so only the actor's head runs."""
        dist = (self.head if embedded else self.policy).get_dist(labelled.clone(False))
        labels = labelled.get((self.group, self.LABEL))
        log_prob = dist.log_prob(labels)
        agreement = (dist.mode == labels).float().mean().detach()
        return -log_prob.mean(), agreement

    def replay(self) -> TensorDictBase | None:
        """A minibatch of the aggregate, or None while it is empty."""
        return self.aggregate.sample() if len(self.aggregate) else None
