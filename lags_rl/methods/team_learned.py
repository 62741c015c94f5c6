"""``mr-learned``: a shared-parameter team policy trained by ``python -m lags_rl.train`` with
``model.kind=candidate``, as a team evaluation method; by default the best shipped team policy,
``checkpoints/multi_robot_team.pt`` (``configs/multi_robot_team.yaml``: turns, one team reward, a
centralised critic). The older ``checkpoints/multi_robot.pt`` (``configs/multi_robot.yaml``)
runs as ``mr-learned:checkpoint=checkpoints/multi_robot.pt``.

Every robot runs the same network on its own observation of the team task
(:mod:`envs.multi_robot`, through :func:`lags_rl.team_env.make_team_env`) and acts
deterministically: the mode of its masked categorical (a candidate, stop, or keep its target).
The task is the checkpoint's (candidates, reward settings), with the evaluation's sensor and
decision cap (:class:`EpisodeSettings`), the given starts, and an image as large as the map (the
network pools adaptively, so it runs on any map size). The observation and action shapes are
the same at every team size (:class:`lags_rl.team_env.TeamOfOne`), so a checkpoint trained with
any number of robots runs with 1..8: with one start it runs the single-robot task (the teammate
planes and flags are zero and "continue" is masked, a robot drives all the way to its target).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tensordict.nn import InteractionType

from envs import GridMap
from envs.resources import data_path, resolve_path

from ..checkpoint import CheckpointError, config_of, load_checkpoint, load_weights
from ..config import MIN_IMAGE_SIZE, TrainConfig, episode_on_map
from ..ensemble import mixture_policy
from ..rollout import drive_episode
from ..stop_classifier import BeliefStats, StopClassifier, load_stop_classifier
from ..team_env import make_team_agent, make_team_env, team_key
from .base import ANY_TEAM, ONE_ROBOT, Cell, EpisodeResult, EpisodeSettings, register_method

SHIPPED = data_path("checkpoints")
BEST_POINTER = "lags_pointer_ppo.pt"  # the best shipped single-robot policy: what `pointer` runs by default
IMAGES = ("map", "training")  # TeamLearned.image: the image the network sees, as large as the map or as in training
# the task settings that shape what a policy reads and chooses among: the members of an ensemble share them
SAME_OBSERVATION = ("max_candidates", "candidate_source", "candidate_options", "clearance_fallback", "candidate_plane",
                    "teammate_radius")


def load_team_agent(config: TrainConfig):
    """The candidate-pointer actor-critic of a ``model.kind=candidate`` run, in eval mode (its
    weights are loaded by the caller, :func:`lags_rl.checkpoint.load_weights`)."""
    agent = make_team_agent(config)
    agent.eval()
    return agent


@register_method("mr-learned", deprecated="pointer:checkpoint=checkpoints/multi_robot_team.pt")
@dataclass
class TeamLearned:
    """A trained shared-parameter team policy (``--methods mr-learned:checkpoint=PATH``).

    ``learned_stop=False`` (``mr-learned:learned_stop=false``) keeps the learned choice of targets
    but never lets a robot stop while it has anything else to do, as the baselines do.
    ``stop_threshold=p`` stops a robot once the policy gives stop a probability of at least ``p``
    (its softmax over the robot's valid actions), instead of when stop is the most probable action;
    below it the robot takes its most probable other action. Before the stop the episode is the
    one of ``learned_stop=false``, so a higher threshold stops later on the same path.
    ``stop_classifier=PATH`` stops instead when a classifier of belief statistics
    (:mod:`lags_rl.stop_classifier`, fitted by ``python -m lags_rl.fit_stop``) gives the map a
    probability of being explored past rho of at least its threshold (or ``stop_threshold``); the
    policy's own stop is then ignored, as with ``learned_stop=false``; with a team, it stops the
    whole team (its statistics are those of the shared belief and the team's path).

    ``image="training"`` shows the policy the map as it saw maps in training: in an image of the
    checkpoint's ``env.image_size``, a smaller map padded and a larger one downsampled (the
    default, ``"map"``, gives the network an image as large as the map: full resolution, no padding).

    ``ensemble=A.pt+B.pt`` adds policies that vote with the checkpoint's: the action probabilities
    of all of them are averaged (:func:`lags_rl.ensemble.mixture_policy`) and the mode of the
    mixture acts. Each must read the observation of the checkpoint's task (the same candidates,
    candidate count and image planes; :data:`SAME_OBSERVATION`) and choose in turn alike.

    ``stop_rule``, when set, is called at the start of every episode and returns that episode's
    stop test: called with the world before every decision, it stops the episode by returning
    True (``stop_classifier`` sets it; ``lags_rl.fit_stop`` collects its data through it).
    """

    checkpoint: str = str(SHIPPED / "multi_robot_team.pt")  # the best shipped team policy
    learned_stop: bool = True
    stop_threshold: float | None = None  # None: stop when stop is the most probable action (the mode)
    stop_classifier: str = ""  # a stop classifier file: it decides the stop (lags_rl.fit_stop)
    image: str = "map"  # "map": an image as large as the map; "training": the checkpoint's env.image_size
    ensemble: str = ""  # more checkpoints, joined by "+", whose policies vote with this one's (mean probabilities)
    team = True
    team_sizes = ANY_TEAM
    _policy: Any = field(default=None, init=False, repr=False)
    _config: TrainConfig | None = field(default=None, init=False, repr=False)
    stop_rule: Callable[[], Callable[[Any], bool]] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.image not in IMAGES:
            raise ValueError(f"{self.name}: image must be one of {', '.join(IMAGES)}, got {self.image!r}")
        if self.stop_threshold is not None:
            if isinstance(self.stop_threshold, bool) or not isinstance(self.stop_threshold, (int, float)) \
                    or not 0.0 < self.stop_threshold <= 1.0:
                raise ValueError(f"{self.name}: stop_threshold must be in (0, 1], got {self.stop_threshold!r}")
            if not self.learned_stop:
                raise ValueError(f"{self.name}: stop_threshold sets when the learned stop acts; "
                                 f"it cannot go with learned_stop=false")
        if self.stop_classifier:
            if not self.learned_stop:
                raise ValueError(f"{self.name}: stop_classifier is a learned stop; it cannot go with learned_stop=false")
            classifier = load_stop_classifier(self.stop_classifier)
            self.stop_rule = ClassifierStop(classifier, self.stop_threshold or classifier.threshold)

    @classmethod
    def from_policy(cls, policy, config: TrainConfig) -> "TeamLearned":
        """The method for a policy in memory (e.g. a periodic evaluation during training)."""
        method = cls(checkpoint="")
        method._policy, method._config = policy, config
        return method

    def load(self) -> None:
        config, policy = self._load_policy(self.checkpoint)
        policies = [policy]
        for path in (str(resolve_path(part)) for part in self.ensemble.split("+") if part.strip()):
            member, member_policy = self._load_policy(path)
            differ = [f"env.{key}" for key in SAME_OBSERVATION if getattr(member.env, key) != getattr(config.env, key)]
            differ += ["model.turn_order"] * (member.model.turn_order != config.model.turn_order)
            differ += ["env.robots (one robot or a team)"] * ((member.env.robots == 1) != (config.env.robots == 1))
            if differ:
                raise CheckpointError(f"{path}: {self.name}: ensemble: its {', '.join(differ)} "
                                      f"{'differs' if len(differ) == 1 else 'differ'} from "
                                      f"{self.checkpoint}'s; the members must read the same observation")
            policies.append(member_policy)
        self._config = config
        self._policy = mixture_policy(policies)

    def _load_policy(self, path: str):
        """(config, policy operator in eval mode) of a ``model.kind=candidate`` checkpoint."""
        state = load_checkpoint(path)
        config = config_of(state)
        if config.model.kind != "candidate":
            raise CheckpointError(f"{path}: {self.name} needs a model.kind=candidate checkpoint "
                                  f"(configs/multi_robot.yaml, configs/lags_pointer.yaml), this one is "
                                  f"model.kind={config.model.kind} (run it with lags or gs)")
        agent = load_team_agent(config)
        load_weights(agent, state["model"], path,
                     f"the network of its config (model.kind=candidate, model.hidden={config.model.hidden})")
        return config, agent.get_policy_operator()

    def task_config(self, grid_map: GridMap, starts: list[Cell], settings: EpisodeSettings) -> TrainConfig:
        """The checkpoint's config with this episode's team, starts, sensor, cap and image size
        (and never ``env.end_at_rho``)."""
        image_size = (max(grid_map.height, MIN_IMAGE_SIZE), max(grid_map.width, MIN_IMAGE_SIZE))
        if self.image == "training" and self._config.env.image_size is not None:
            image_size = tuple(self._config.env.image_size)  # padded or downsampled as in training
        env = dataclasses.replace(
            self._config.env, robots=len(starts), starts=starts, start=None, max_steps=settings.max_steps,
            sensor_radius=settings.sensor_radius, sensor_beams=settings.sensor_beams, rho=settings.rho,
            image_size=image_size, trace_cells=True,
            end_at_rho=False)  # an evaluation runs to the policy's stop (or the cap), whatever its training did
        return episode_on_map(self._config, env, grid_map.name)

    def run(self, grid_map: GridMap, starts: Sequence[Cell], settings: EpisodeSettings,
            rng: np.random.Generator) -> EpisodeResult:
        if self._policy is None:
            self.load()
        starts = [(int(c[0]), int(c[1])) for c in starts]
        config = self.task_config(grid_map, starts, settings)
        solo = len(starts) > 1 and self._config.env.robots == 1  # a single-robot policy drives each robot
        if solo:  # it cannot see teammates: candidates near a teammate's target are masked instead
            config = dataclasses.replace(config, env=dataclasses.replace(config.env, mask_teammate_targets=True))
        env = make_team_env(grid_map, config, seed=int(rng.integers(2**31)))
        stop_rule = self.stop_rule() if self.stop_rule is not None else None
        world = lambda: env.base_env._env.task.world  # noqa: E731

        def act(td):
            view = _as_solo_view(td) if solo else td.clone(False)
            stop = self._config.env.max_candidates
            if stop_rule is not None:  # the whole team stops when the rule says so
                _stop_robots(view, stop, torch.full(view.get(team_key("action_mask")).shape[:-1], stop_rule(world())))
            elif not self.learned_stop:
                _forbid_stop_while_moving(view, stop)
            elif self.stop_threshold is not None:
                _stop_at_threshold(self._policy, view, stop, self.stop_threshold)
            td.set(team_key("action"), self._policy(view).get(team_key("action")))
            return td

        try:
            steps, decide_s = drive_episode(env, act, InteractionType.MODE)
            task = env.base_env._env.task
            return EpisodeResult.from_world(task.world, steps, task.stop_reason or "max_steps", decide_s, settings.rho)
        finally:
            env.close()


@register_method("mr-pointer", deprecated="pointer")
@register_method("pointer")
@dataclass
class TeamPointer(TeamLearned):
    """The single-robot candidate-pointer policy (``lags-pointer``) driving every robot of a team
    with shared parameters (``--methods mr-pointer``): each robot sees its own single-robot
    observation of the shared belief, and candidates within ``teammate_radius`` of a teammate's
    current target are masked (``mask_teammate_targets``), its only coordination. By default the
    best shipped single-robot policy, ``checkpoints/lags_pointer_ppo.pt``
    (``configs/lags_pointer_ppo.yaml``); the first one, ``checkpoints/lags_pointer.pt``, runs as
    ``pointer:checkpoint=checkpoints/lags_pointer.pt``."""

    checkpoint: str = str(SHIPPED / BEST_POINTER)


@register_method("lags-pointer", deprecated="pointer")
@dataclass
class PointerMethod(TeamLearned):
    """The single-robot candidate-pointer policy: the network scores every candidate
    and stop itself (``--methods lags-pointer[:checkpoint=PATH]``, default the best shipped one,
    ``checkpoints/lags_pointer_ppo.pt``, trained by ``configs/lags_pointer_ppo.yaml``). A team
    checkpoint (``model.kind=candidate``, ``env.robots > 1``) also runs, on one robot."""

    checkpoint: str = str(SHIPPED / BEST_POINTER)
    team = False
    team_sizes = ONE_ROBOT

    def run(self, grid_map: GridMap, start: Cell, settings: EpisodeSettings,
            rng: np.random.Generator) -> EpisodeResult:
        return super().run(grid_map, [start], settings, rng)


@dataclass
class ClassifierStop:
    """Stop when ``classifier`` gives the belief a probability of at least ``threshold``."""

    classifier: StopClassifier
    threshold: float

    def __call__(self) -> Callable[[Any], bool]:
        """One episode's stop test (its own :class:`BeliefStats` history)."""
        stats = BeliefStats()
        return lambda world: bool(self.classifier.probability(stats(world)) >= self.threshold)


def _as_solo_view(td):
    """A team observation as a policy trained alone reads it: what it saw alone, a team of one
    (:class:`lags_rl.team_env.TeamOfOne`): the belief, own cell and candidate planes, empty
    teammate planes, no candidate near a teammate, and "continue" masked (so each robot decides
    anew at every team decision)."""
    view = td.clone(False)
    image = view.get(team_key("observation", "image")).clone()
    image[..., 3:, :, :] = 0.0
    view.set(team_key("observation", "image"), image)
    near = team_key("observation", "candidate_near_teammate")
    view.set(near, torch.zeros_like(view.get(near)))
    mask = view.get(team_key("action_mask")).clone()
    mask[..., -1] = False
    view.set(team_key("action_mask"), mask)
    return view


def _stop_at_threshold(policy, view, stop: int, threshold: float) -> None:
    """Leave only stop (index ``stop``, = K) valid for each robot whose stop probability under
    ``policy`` (the softmax of its logits over its valid actions) is at least ``threshold``; mask
    stop for the others while they have another valid action (:func:`_forbid_stop_while_moving`)."""
    mask = view.get(team_key("action_mask"))
    logits = policy(view.clone(False)).get(team_key("logits"))
    _stop_robots(view, stop, torch.softmax(logits.masked_fill(~mask.bool(), -torch.inf), -1)[..., stop] >= threshold)


def _stop_robots(view, stop: int, stops: torch.Tensor) -> None:
    """Leave only stop (index ``stop``, = K) valid for the robots where ``stops`` (bool, the mask's
    shape without its action axis) is True; mask stop for the others while they have another
    valid action (:func:`_forbid_stop_while_moving`)."""
    dtype = view.get(team_key("action_mask")).dtype
    _forbid_stop_while_moving(view, stop)
    valid = view.get(team_key("action_mask")).bool()
    valid[stops] = False
    valid[..., stop] |= stops
    view.set(team_key("action_mask"), valid.to(dtype))


def _forbid_stop_while_moving(view, stop: int) -> None:
    """Mask the stop action (index ``stop``, = K) of every robot that has another valid one."""
    mask = view.get(team_key("action_mask"))
    valid = mask.bool()
    others = valid.clone()
    others[..., stop] = False
    valid[..., stop] &= ~others.any(-1)
    view.set(team_key("action_mask"), valid.to(mask.dtype))
