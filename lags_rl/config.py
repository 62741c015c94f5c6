"""Run configurations: one tree of typed dataclasses, loaded from YAML with ``key=value`` overrides.

:class:`TrainConfig` is the whole tree. Its ``env`` section *is* the task's own settings
(:class:`envs.task.TaskConfig`) and its ``scoring`` section the decision rule's
(:class:`LagsScoring`), so there is one default per setting and nothing to convert. A YAML file
lists only what differs from these defaults (see ``configs/``).

``load_config(path, overrides)`` reads the YAML, applies dotted overrides (``optim.lr=3e-4``,
``maps=[maps/train]``), checks that every key exists and every value has the declared type,
and raises :class:`ConfigError` naming the key (and the file) otherwise. :func:`load_train_config`
does that for a training run and also resolves every path once (:func:`resolve_paths`).
``python -m lags_rl.train --show-config`` prints the effective config with the documentation of
each field: the comment written beside the field in its dataclass (:func:`lags_rl.dataclass_tree.field_docs`).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from envs.map_stream import MapStreamConfig
from envs.maps import MapError, find_maps, load_map
from envs.resources import resolve_path
from envs.task import MAX_ROBOTS, TaskConfig

from .dataclass_tree import ConfigError, apply_overrides, build, check_override_keys, read_yaml

CONFIG_VERSION = 2  # 1: the layout before env = TaskConfig and scoring = LagsScoring
MIN_IMAGE_SIZE = 20  # the smallest image the convolutions of Table 3 take (8/4, then 4/2)
MODEL_KINDS = ("lags", "candidate")  # ModelConfig.kind: lags_rl.models.make_agent, make_candidate_agent
ADVANTAGE_NORMALISATIONS = ("batch", "none")  # LossConfig.normalize_advantage
LOSS_ALGORITHMS = ("a2c", "ppo")  # LossConfig.algorithm: lags_rl.loss.a2c_objective, ppo_objective
COLLECTOR_BACKENDS = ("process", "ray")  # CollectorConfig.backend: lags_rl.collect.make_collector
TEACHER_RULES = ("none", "lags-fixed", "true-gain", "coordinated")  # TeacherConfig.rule: lags_rl.teacher


RAY_INSTALL = 'pip install -e ".[distributed]"'  # the optional extra that brings Ray (pyproject.toml)


def ray_missing(what: str) -> str | None:
    """The one-line error for ``what`` (e.g. ``"collector.backend=ray"``) when Ray is not
    installed, else None."""
    if importlib.util.find_spec("ray") is None:
        return f"{what} needs Ray, which is not installed: {RAY_INSTALL}"
    return None


@dataclass(frozen=True)
class LagsScoring:
    """Parameters of the LAGS decision rule, eq. 10-14 (defaults: the paper's)."""

    eta: float = 0.75  # weight of the global score (eq. 14)
    use_local: bool = True  # False: global score only (the GS baseline)
    gain_high: float = 0.7  # I_ht as a share of the sensor's largest possible gain (eq. 11)
    gain_low: float = 0.02  # I_lt as a share of the same
    min_clearance: int = 1  # free cells required to the nearest known obstacle (else local score -1)


@dataclass
class ModelConfig:
    """The network (Table 3)."""

    hidden: int = 256  # FC and LSTM size (Table 3); model.kind=candidate: the image embedding size
    kind: str = "lags"  # "lags": the (omega, stop) network of Table 3 (one robot); "candidate": a shared-parameter policy that picks a candidate itself (teams: env.robots > 1)
    stop_bias: float = -3.0  # initial bias of the stop logit (only a fresh network; a loaded one keeps its weights): -3 (p = 0.047) stops within 30 decisions with p = 0.76, -5 (p = 0.0067) with 0.18
    privileged_critic: bool = False  # model.kind=candidate: the critic also reads the true explored rate (the known map; training only, the actor never sees it): an asymmetric actor-critic
    privileged_area: bool = False  # with privileged_critic: the critic also reads the free cells still to explore (true map; the explored rate alone does not give them across map sizes)
    critic_hidden: int = 0  # model.kind=candidate: 0: the value is linear in its inputs; > 0: an MLP with two hidden layers of this width
    critic_detached: bool = False  # model.kind=candidate: the value loss does not train the image encoder (the critic reads the embedding without its gradient)
    init_from: str | None = None  # a checkpoint whose weights start a new run (not a resume: a fresh optimiser and counters); every actor tensor must fit, critic tensors are taken where they fit (a team run from a single-robot pointer)
    centralised_critic: bool = False  # model.kind=candidate: one value for the whole team, from every robot's embedding (pooled: any team size) and, with privileged_critic, the true explored rate; for env.reward=team
    candidate_attention: int = 0  # model.kind=candidate: transformer layers over the candidates before they are scored (each scored knowing the others; stop also reads them); 0: each candidate scored alone
    teammate_distance: bool = False  # model.kind=candidate: each candidate also reads the nearest teammate's path to it (exp(-d / 2R); 0 alone or where no teammate reaches it); from a checkpoint without it (init_from), that input starts unread
    turn_order: bool = False  # model.kind=candidate: the robots of a team decision choose in turn (rotating with the decision), each without the candidates within env.teammate_radius of the targets chosen before it (lags_rl.turns)

    def __post_init__(self) -> None:
        _require(self.hidden >= 1, "hidden", "must be >= 1", self.hidden)
        _require(self.kind in MODEL_KINDS, "kind", f"must be one of {', '.join(MODEL_KINDS)}", self.kind)
        _require(not self.privileged_critic or self.kind == "candidate", "privileged_critic",
                 "needs model.kind=candidate (the paper's network has no separate critic input)", self.privileged_critic)
        _require(not self.centralised_critic or self.kind == "candidate", "centralised_critic",
                 "needs model.kind=candidate (the paper's network drives one robot)", self.centralised_critic)
        _require(not self.privileged_area or self.privileged_critic, "privileged_area",
                 "needs model.privileged_critic=true (both read the true map)", self.privileged_area)
        _require(self.critic_hidden >= 0, "critic_hidden", "must be >= 0", self.critic_hidden)
        for name in ("critic_hidden", "critic_detached"):
            _require(not getattr(self, name) or self.kind == "candidate", name,
                     "needs model.kind=candidate (the paper's network shares its LSTM with the critic)", getattr(self, name))
        _require(self.candidate_attention >= 0, "candidate_attention", "must be >= 0", self.candidate_attention)
        _require(not self.candidate_attention or self.kind == "candidate", "candidate_attention",
                 "needs model.kind=candidate (the paper's network scores no candidates)", self.candidate_attention)
        _require(not self.teammate_distance or self.kind == "candidate", "teammate_distance",
                 "needs model.kind=candidate (the paper's network scores no candidates)", self.teammate_distance)
        _require(not self.turn_order or self.kind == "candidate", "turn_order",
                 "needs model.kind=candidate (the paper's network drives one robot)", self.turn_order)


@dataclass
class LossConfig:
    """The loss and its advantages: A2C with entropy (eq. 16-19), or PPO's clipped surrogate."""

    algorithm: str = "a2c"  # "a2c": one step on each batch (eq. 16-19); "ppo": torchrl's ClipPPOLoss, ppo_epochs passes over ppo_minibatches shuffled minibatches of each batch (model.kind=candidate)
    clip_epsilon: float = 0.2  # algorithm=ppo: the clipped surrogate's epsilon
    ppo_epochs: int = 4  # algorithm=ppo: passes over each batch
    ppo_minibatches: int = 4  # algorithm=ppo: minibatches per pass (each batch's decisions shuffled, then split)
    gamma: float = 0.99  # discount per decision (Table 2)
    lmbda: float = 0.95  # GAE lambda (1.0 = n-step returns)
    critic_coeff: float = 0.5  # alpha, weight of the value loss (Table 2)
    entropy_coeff: float = 0.01  # beta, weight of the entropy bonus (Table 2)
    max_grad_norm: float = 40.0  # gradients are clipped to this norm
    normalize_advantage: str = "batch"  # "batch": standardise the advantages over each update's batch (one worker's T steps, or every worker's with collector.sync); "none": the raw GAE advantages
    mask_omega: bool = False  # model.kind=lags: drop omega's log-probability where omega did not matter (a stop, or no omega in [0, 1] changes the chosen candidate); unbiased, less variance
    critic_warmup_frames: int = 0  # the first frames update the critic only (every other term reported but not applied): a new critic learns before its advantages move the actor; with model.critic_detached the actor stays as it was
    stop_label_coef: float = 0.0  # model.kind=candidate: weight of a binary cross-entropy teaching the stop probability whether the true explored rate is above env.rho (a privileged label: training only, the actor never reads it); 0: the stop learns from the reward alone

    def __post_init__(self) -> None:
        _require(0.0 < self.gamma <= 1.0, "gamma", "must be in (0, 1]", self.gamma)
        _require(0.0 <= self.lmbda <= 1.0, "lmbda", "must be in [0, 1]", self.lmbda)
        _require(self.critic_coeff >= 0.0, "critic_coeff", "must be >= 0", self.critic_coeff)
        _require(self.critic_warmup_frames >= 0, "critic_warmup_frames", "must be >= 0", self.critic_warmup_frames)
        for name in ("entropy_coeff", "stop_label_coef"):
            _require(getattr(self, name) >= 0.0, name, "must be >= 0", getattr(self, name))
        _require(self.max_grad_norm > 0.0, "max_grad_norm", "must be > 0", self.max_grad_norm)
        _require(self.algorithm in LOSS_ALGORITHMS, "algorithm", f"must be one of {', '.join(LOSS_ALGORITHMS)}",
                 self.algorithm)
        _require(0.0 < self.clip_epsilon < 1.0, "clip_epsilon", "must be in (0, 1)", self.clip_epsilon)
        for name in ("ppo_epochs", "ppo_minibatches"):
            _require(getattr(self, name) >= 1, name, "must be >= 1", getattr(self, name))
        _require(self.normalize_advantage in ADVANTAGE_NORMALISATIONS, "normalize_advantage",
                 f"must be one of {', '.join(ADVANTAGE_NORMALISATIONS)}", self.normalize_advantage)


@dataclass
class OptimConfig:
    """Adam with a polynomially decaying learning rate."""

    lr: float = 1e-4  # initial learning rate (Table 2)
    lr_end: float = 1e-6  # the learning rate decays polynomially to this
    decay_power: float = 1.0  # power of the decay (1 = linear; below 1 the rate stays up longer: 0.25 keeps 85 % of lr at half-way, 58 % at 90 % of the run)
    total_frames: int = 200_000  # decisions to train for, over all workers

    def __post_init__(self) -> None:
        _require(self.lr > 0.0, "lr", "must be > 0", self.lr)
        _require(0.0 <= self.lr_end <= self.lr, "lr_end", "must be in [0, lr]", self.lr_end)
        _require(self.decay_power > 0.0, "decay_power", "must be > 0", self.decay_power)
        _require(self.total_frames >= 1, "total_frames", "must be >= 1", self.total_frames)


@dataclass
class RayConfig:
    """The Ray backend (``collector.backend=ray``): where Ray runs, what each worker reserves."""

    address: str | None = None  # null: start a local Ray with this machine's cores; "auto" or "host:port": join that running cluster (ray start)
    num_cpus: float = 1.0  # CPUs each collector worker reserves on its Ray node
    max_restarts: int = 3  # worker losses survived in a run, resumes included (each restarts the workers from the learner's current weights, as many as the cluster holds; growing back when CPUs return counts too); one more stops the run
    min_workers: int = 1  # the fewest workers a run goes on with: when the cluster holds fewer (nodes lost) for timeout_s, the run stops with a checkpoint
    timeout_s: float = 30.0  # the longest wait on Ray: reaching the address, reserving the workers' CPUs, too few of them (starting the workers, and a batch from any of them: 4 x this, at least 120 s)

    def __post_init__(self) -> None:
        _require(self.address is None or bool(self.address.strip()), "address",
                 'must be null (a local Ray), "auto" or "host:port"', self.address)
        _require(self.num_cpus > 0, "num_cpus", "must be > 0", self.num_cpus)
        _require(self.max_restarts >= 0, "max_restarts", "must be >= 0", self.max_restarts)
        _require(self.min_workers >= 1, "min_workers", "must be >= 1", self.min_workers)
        _require(self.timeout_s > 0, "timeout_s", "must be > 0", self.timeout_s)


@dataclass
class TeacherConfig:
    """A rule the candidate pointer imitates before and during RL (lags_rl.teacher, docs/training.md)."""

    rule: str = "none"  # "lags-fixed": the LAGS rule at omega = 0 on the run's own candidates, stopping once the true explored rate passes env.rho (training only); "true-gain": the same rule reading each candidate's true gain (the known map: what its scan adds to the explored rate) in place of its MI, a privileged teacher; "coordinated": Burgard et al.'s coordinated rule on them (utility minus path in sensor radii, the utility near targets chosen before discounted), the same stop; "none": A2C from scratch
    imitation_frames: int = 0  # the first frames are DAgger: the student acts, the teacher labels every state it reaches, the actor learns only the labels (cross-entropy), the critic its value loss
    clone_coef: float = 1.0  # after imitation_frames: weight of the cloning term added to the A2C loss, decaying linearly to 0 over clone_decay_frames
    clone_decay_frames: int = 50_000  # frames over which the cloning term decays to 0 after imitation (0: pure A2C at once)
    buffer_frames: int = 8192  # DAgger's aggregate: the latest labelled decisions kept for replay (a 95x95 decision holds 180 kB)
    replay_batches: int = 4  # per update while imitating: extra cross-entropy minibatches drawn from the aggregate
    replay_batch_size: int = 256  # decisions per replayed minibatch

    def __post_init__(self) -> None:
        _require(self.rule in TEACHER_RULES, "rule", f"must be one of {', '.join(TEACHER_RULES)}", self.rule)
        for name in ("imitation_frames", "clone_decay_frames", "replay_batches"):
            _require(getattr(self, name) >= 0, name, "must be >= 0", getattr(self, name))
        _require(self.clone_coef >= 0.0, "clone_coef", "must be >= 0", self.clone_coef)
        for name in ("buffer_frames", "replay_batch_size"):
            _require(getattr(self, name) >= 1, name, "must be >= 1", getattr(self, name))

    @property
    def enabled(self) -> bool:
        return self.rule != "none"


@dataclass
class CollectorConfig:
    """The workers (asynchronous unless ``sync``)."""

    frames_per_batch: int = 30  # T (Table 2): decisions per batch, per worker
    workers: int | None = None  # collector processes; None: one per training map (one with only the map stream)
    device: str = "cpu"  # where the workers' policy runs
    backend: str = "process"  # "process": worker processes on this machine (MultiAsyncCollector); "ray": one torchrl Collector per Ray actor on a local Ray or a cluster (collector.ray; needs pip install -e ".[distributed]")
    ray: RayConfig = field(default_factory=RayConfig)  # the Ray backend's settings (read with backend=ray)
    sync: bool = False  # False: every worker's T steps are one update as they arrive (MultiAsyncCollector); True: the workers collect in step and one update sees all of them, a [workers, T] batch (MultiSyncCollector), on-policy
    team_sizes: list[int] = field(default_factory=list)  # the team size of each worker in turn (worker i: team_sizes[i % len]), so that one run trains one network on several sizes at once; []: env.robots for every worker

    def __post_init__(self) -> None:
        _require(isinstance(self.team_sizes, list) and all(isinstance(n, int) and not isinstance(n, bool)
                                                           and 1 <= n <= MAX_ROBOTS for n in self.team_sizes),
                 "team_sizes", f"must be a list of robot counts 1-{MAX_ROBOTS}", self.team_sizes)
        _require(not (self.sync and len(set(self.team_sizes)) > 1), "team_sizes",
                 "must be one size with sync=true (the workers' batches are stacked)", self.team_sizes)
        _require(not self.team_sizes or (self.workers or 0) >= len(self.team_sizes), "team_sizes",
                 f"needs collector.workers >= {len(self.team_sizes)}, one worker per entry at least "
                 f"(collector.workers={self.workers})", self.team_sizes)
        _require(self.frames_per_batch >= 1, "frames_per_batch", "must be >= 1", self.frames_per_batch)
        _require(self.workers is None or self.workers >= 1, "workers", "must be >= 1, or null for one per map",
                 self.workers)
        _require(self.backend in COLLECTOR_BACKENDS, "backend", f"must be one of {', '.join(COLLECTOR_BACKENDS)}",
                 self.backend)
        _require(not (self.sync and self.backend != "process"), "sync", "needs backend=process (the Ray backend "
                 "is asynchronous)", self.sync)


@dataclass
class LoggerConfig:
    """TensorBoard, checkpoints and the periodic evaluation."""

    run_name: str = "lags"  # the run's folder under log_dir
    log_dir: str = "runs"  # TensorBoard events and checkpoints go to log_dir/run_name
    eval_every: int = 200  # updates between evaluations on eval_maps (0 = never)
    eval_maps: list[str] = field(default_factory=lambda: ["maps/test"])  # maps of the periodic evaluation
    eval_episodes: int = 2  # episodes per evaluation map (starts as in python -m lags_rl.evaluate)
    image_every: int = 100  # updates between rollout images (0 = never)
    checkpoint_every: int = 100  # updates between checkpoints (0 = only at the end)
    progress_every_s: float = 30.0  # seconds between progress lines when stderr is not a terminal (a log file, nohup); a terminal shows a bar

    def __post_init__(self) -> None:
        _require(self.progress_every_s > 0, "progress_every_s", "must be > 0 (seconds)", self.progress_every_s)
        _require(bool(self.run_name) and "/" not in self.run_name and self.run_name not in (".", ".."),
                 "run_name", "must be a folder name (no '/')", self.run_name)
        for name in ("eval_every", "image_every", "checkpoint_every"):
            _require(getattr(self, name) >= 0, name, "must be >= 0 (0 = never)", getattr(self, name))
        _require(self.eval_episodes >= 1, "eval_episodes", "must be >= 1", self.eval_episodes)


@dataclass
class TrainConfig:
    """A training run (LAGS or GS): what to train on, the task, the rule, the learner."""

    maps: list[str] = field(default_factory=lambda: ["maps/train"])  # training maps (PNG files or folders); [] with map_stream.share=1
    map_stream: MapStreamConfig = field(default_factory=MapStreamConfig)  # generated training maps (envs.map_stream, docs/maps.md): a fresh map for map_stream.share of the episodes, each worker its own stream
    env: TaskConfig = field(default_factory=TaskConfig)  # the exploration task (envs.task.TaskConfig)
    scoring: LagsScoring = field(default_factory=LagsScoring)  # the decision rule (eq. 10-14)
    model: ModelConfig = field(default_factory=ModelConfig)  # the network
    loss: LossConfig = field(default_factory=LossConfig)  # the A2C loss
    optim: OptimConfig = field(default_factory=OptimConfig)  # the optimiser
    collector: CollectorConfig = field(default_factory=CollectorConfig)  # the workers
    logger: LoggerConfig = field(default_factory=LoggerConfig)  # logs, checkpoints, evaluation
    teacher: TeacherConfig = field(default_factory=TeacherConfig)  # a rule to imitate first (DAgger), then a decaying cloning term
    seed: int = 0  # seeds the network's initial weights and every worker's episodes
    time_limit_minutes: float | None = None  # stop (and save) after this much wall time

    def __post_init__(self) -> None:
        _require(self.time_limit_minutes is None or self.time_limit_minutes > 0, "time_limit_minutes",
                 "must be > 0 or null", self.time_limit_minutes)
        if self.map_stream.share == 1.0 and self.maps:
            raise ValueError(f"maps: with map_stream.share=1 every episode is on a generated map and the folders "
                             f"are never used; set maps=[] (or map_stream.share below 1), got {self.maps!r}")
        if not self.maps and self.map_stream.share < 1.0:
            raise ValueError(f"maps: no training maps; name PNG files or folders, or set map_stream.share=1 (every "
                             f"episode on a generated map), got maps=[] with map_stream.share={self.map_stream.share:g}")
        if self.map_stream.enabled and (self.env.start is not None or self.env.starts is not None):
            key = "env.start" if self.env.start is not None else "env.starts"
            raise ValueError(f"{key}: fixed start cells cannot fit every generated map of map_stream; set {key}=null "
                             f"(random starts), got {getattr(self.env, key.split('.')[1])!r}")
        largest = max(self.collector.team_sizes or [self.env.robots])
        if largest > 1 and self.model.kind != "candidate":
            raise ValueError(f"model.kind: a team ({largest} robots) needs model.kind=candidate, "
                             f"got {self.model.kind!r}")
        if self.teacher.enabled and self.model.kind != "candidate":
            raise ValueError(f"teacher.rule: the {self.teacher.rule} teacher labels the candidate pointer "
                             f"(model.kind=candidate), got model.kind={self.model.kind!r}")
        if self.teacher.enabled and largest > 1 and not self.model.turn_order:
            raise ValueError(f"teacher.rule: a team's teacher ({largest} robots) chooses in turn: set "
                             f"model.turn_order=true (without it every robot would be taught the same target)")
        if self.teacher.enabled and len(set(self.collector.team_sizes)) > 1:
            raise ValueError(f"teacher.rule: the teacher's aggregate holds team decisions of one size; set "
                             f"collector.team_sizes to one size or teacher.rule=none, got {self.collector.team_sizes}")
        for key, kind, has in (("mask_omega", "lags", "an omega head"), ("stop_label_coef", "candidate", "a stop slot")):
            if getattr(self.loss, key) and self.model.kind != kind:
                raise ValueError(f"loss.{key}: only model.kind={kind} has {has}, got model.kind={self.model.kind!r}")
        if self.env.end_at_rho and self.model.kind != "candidate":
            raise ValueError(f"env.end_at_rho: trains the candidate pointer (model.kind=candidate), whose action mask "
                             f"holds the stop; the (omega, stop) head of model.kind={self.model.kind!r} would still stop")
        if self.env.end_at_rho and self.loss.stop_label_coef:
            raise ValueError("env.end_at_rho: the stop is masked while anything else is valid, so loss.stop_label_coef "
                             "has nothing to teach; set it to 0")
        if self.loss.algorithm == "ppo" and self.model.kind != "candidate":
            raise ValueError(f"loss.algorithm: ppo trains the candidate pointer (model.kind=candidate; its minibatches "
                             f"would cut the LSTM's sequences), got model.kind={self.model.kind!r}")
        if self.loss.algorithm == "ppo" and self.loss.ppo_minibatches > self.collector.frames_per_batch:
            raise ValueError(f"loss.ppo_minibatches: {self.loss.ppo_minibatches} minibatches of a batch of "
                             f"collector.frames_per_batch={self.collector.frames_per_batch} decisions leave some empty")


def turn_radius(config: TrainConfig) -> float | None:
    """How near (cells) to a target chosen earlier in a team decision a robot's candidates are
    left out (``env.teammate_radius``), or None without ``model.turn_order`` (lags_rl.turns)."""
    return float(config.env.teammate_radius) if config.model.turn_order else None


def episode_on_map(config: TrainConfig, env: TaskConfig, map_name: str) -> TrainConfig:
    """``config`` for one evaluation episode on a given map (``map_name``) with the task ``env``
    (its starts, sensor, cap, image, team size): no map stream (the map is given; a stream-trained
    run's config would refuse fixed starts), no teacher (a training setting: a one-robot run's
    teacher would refuse the team an evaluation runs it with), and the training maps kept, or the
    map's name where the run trained on the stream alone, so that the copy is a valid config."""
    return dataclasses.replace(config, env=env, map_stream=MapStreamConfig(), teacher=TeacherConfig(),
                               maps=list(config.maps) or [map_name])


def _require(ok: bool, name: str, rule: str, value: Any) -> None:
    """A dataclass check: ValueError ``"name: rule, got value"`` (ConfigError adds the section)."""
    if not ok:
        raise ValueError(f"{name}: {rule}, got {value!r}")


# keys of the version-1 layout (checkpoints written before the config tree was unified)
RENAMED = {
    "env.maps": "maps",
    "sampler.source": "env.candidate_source",
    "sampler.options": "env.candidate_options",
    "sampler.max_candidates": "env.max_candidates",
    **{f"model.{k}": f"scoring.{k}" for k in ("eta", "use_local", "gain_high", "gain_low", "min_clearance")},
}


def upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """A version-1 config dict (from an old checkpoint) in today's layout."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for old, new in RENAMED.items():
        section, key = old.split(".")
        if isinstance(data.get(section), dict) and key in data[section]:
            value = data[section].pop(key)
            *parents, leaf = new.split(".")
            node = data
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
    if isinstance(data.get("sampler"), dict) and not data["sampler"]:
        del data["sampler"]
    return data


# ------------------------------------------------------------------------------- loading
def load_config(path: str | Path | None, overrides: Sequence[str] = (), cls: type = TrainConfig,
                data: dict[str, Any] | None = None) -> Any:
    """The config in ``path`` (or in ``data``; neither: the defaults) with overrides applied."""
    if data is None:
        data = read_yaml(path) if path is not None else {}
    if dataclasses.is_dataclass(cls):
        check_override_keys(cls, overrides, RENAMED)
    data = apply_overrides(data, overrides)
    try:
        return build(cls, data, renamed=RENAMED)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}" if path is not None else str(exc)) from None


def config_from_dict(data: dict[str, Any], overrides: Sequence[str] = ()) -> TrainConfig:
    """A TrainConfig from the plain data a checkpoint stores (older layouts are upgraded)."""
    return load_config(None, overrides, data=upgrade(data))


def resolve_paths(config: TrainConfig) -> TrainConfig:
    """The config with every map path made absolute (a relative one may name a bundled
    folder, see :func:`envs.resources.resolve_path`), ConfigError naming a missing one, and
    ``model.init_from`` too where it names an existing (or bundled) checkpoint; and
    ``env.image_size`` fixed (None: the largest training map, or the largest map the map stream
    draws if that is larger), as the network needs it."""
    def resolved(key: str, items: list[str]) -> list[str]:
        out = []
        for i, item in enumerate(items):
            path = resolve_path(item)
            if not path.exists():
                raise ConfigError(f"{key}[{i}]: {item}: no such file or folder")
            out.append(str(path))
        return out

    config.maps = resolved("maps", config.maps)
    if config.model.init_from is not None:  # a bundled checkpoint from any directory; a missing one is reported where it is read
        config.model.init_from = str(resolve_path(config.model.init_from))
    if config.env.image_size is None:
        try:
            shapes = [load_map(p).shape for p in find_maps(config.maps)] if config.maps else []
        except MapError as exc:
            raise ConfigError(f"maps: {exc}") from None
        if config.map_stream.enabled:
            shapes.append(config.map_stream.max_shape)
        config.env.image_size = (max(h for h, _ in shapes), max(w for _, w in shapes))
    if min(config.env.image_size) < MIN_IMAGE_SIZE:  # a training run builds the network from it
        raise ConfigError(f"env.image_size: the network (Table 3) needs at least {MIN_IMAGE_SIZE}x{MIN_IMAGE_SIZE}, "
                          f"got {list(config.env.image_size)}")
    config.logger.eval_maps = resolved("logger.eval_maps", config.logger.eval_maps) if config.logger.eval_every else \
        list(config.logger.eval_maps)
    return config


def load_train_config(path: str | Path | None, overrides: Sequence[str] = (),
                      stored: dict[str, Any] | None = None) -> TrainConfig:
    """The config of a training run: ``path`` (or a checkpoint's ``stored`` config) plus the
    overrides, with every path resolved (the one place paths are looked up)."""
    config = config_from_dict(stored, overrides) if stored is not None else load_config(path, overrides)
    missing = ray_missing("collector.backend=ray") if config.collector.backend == "ray" else None
    if missing:  # here, not in CollectorConfig: a checkpoint trained on Ray still loads for evaluation without it
        raise ConfigError(missing)
    config = resolve_paths(config)
    if config.collector.backend == "ray":
        workers = config.collector.workers or (len(find_maps(config.maps)) if config.maps else 1)
        if config.collector.ray.min_workers > workers:
            raise ConfigError(f"collector.ray.min_workers: {config.collector.ray.min_workers} is more than the run's "
                              f"{workers} workers (collector.workers)")
        if config.collector.ray.address is None:
            check_local_ray_cpus(config)
    return config


def check_local_ray_cpus(config: TrainConfig) -> None:
    """ConfigError unless a local Ray (``collector.ray.address`` null: this machine's cores) can
    place every worker: Ray would wait forever for the missing CPUs. (On a cluster the trainer
    counts the cluster's CPUs when it connects: docs/ray.md.)"""
    workers = config.collector.workers or (len(find_maps(config.maps)) if config.maps else 1)
    need, cores = workers * config.collector.ray.num_cpus, os.cpu_count() or 1
    if need > cores:
        raise ConfigError(f"collector.ray.num_cpus: {workers} workers x {config.collector.ray.num_cpus:g} CPUs need "
                          f"{need:g}, this machine (a local Ray) has {cores}: lower collector.ray.num_cpus or "
                          f"collector.workers, or join a cluster (collector.ray.address)")

