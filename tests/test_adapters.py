"""Adapter conformance: the same reset / step / seed / spec checks against every env adapter.

Every adapter over :class:`envs.task.ExplorationTask` is one entry of :data:`ADAPTERS`: a
factory that builds the env on a small kit map and wraps it in an :class:`Adapter`, a uniform
face of callables (seeded reset, step, a random valid action, the observation as numpy arrays,
the spec check, the masks, the way on after an episode ended). Every check below is
parametrised over that list.

The adapters: the Gymnasium env (``envs.gym_env``, through ``gymnasium.make``), the TorchRL env
(``envs.torchrl_env``): ``group="single-robot"``; and the PettingZoo
``ParallelEnv`` (``envs.multi_robot``, two robots) bare and through torchrl's
``PettingZooWrapper`` (group ``"robot"``): ``group="multi-robot"``. A team adapter's observation
flattens to ``{"<agent>/<key>": array}``, ``masks`` returns one entry per robot, its action is one
per robot (``task_action`` a tuple), its reward the team's sum (``rewards``: one per robot), and
the reference episode is the bare task driven through ``reset_team`` / ``step_team``; adapters
only replay episodes of their own group. The mask contract is the task's for every kind: the
filled candidate slots, stop, and with several robots "continue" while the robot has a target
(int8 for PettingZoo, bool elsewhere). The library checkers and the generic conformance checks
(same seed same rollout, bad actions refused, masks) are the reusable suite ``envs.testing``
(``check_gym_env``, ``check_torchrl_env``, ``check_parallel_env``: gymnasium's ``check_env``,
torchrl's ``check_env_specs``, ``pettingzoo.test``); after an episode
ended a Gymnasium caller must call ``reset()``, while a TorchRL caller just goes on: ``rollout``
(``step_and_maybe_reset``: ``step``, ``step_mdp``, ``maybe_reset``) resets where ``done`` is set.
The suite runs in a few seconds: a 12 x 30 map, frontier candidates, episodes of <= 6 steps.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils import seeding
from kit import two_rooms
from torchrl.envs.utils import step_mdp

from envs.gym_env import ENV_ID, ExplorationGymEnv
from envs.maps import GridMap
from envs.multi_robot import INFO_KEYS, MultiRobotExplorationEnv
from envs.task import ExplorationTask, TaskConfig
from envs.testing import assert_refused, check_gym_env, check_parallel_env, check_torchrl_env
from envs.torchrl_env import ExplorationEnv

K = 5  # candidate slots: few, but the kit map still leaves some of them empty most of the time
MAX_STEPS = 6  # short episodes: every run below ends by truncation at the latest
TEAM = 2  # robots of the multi-robot adapters
STOP_PROBABILITY = 0.1  # of a random valid action; the rest drive to a random valid candidate
TASK_KEYS = frozenset({"image", "position", "candidate_points", "candidate_mi", "candidate_distance",
                       "candidate_clearance", "candidate_is_local", "candidate_mask", "action_mask",
                       "explored_rate"})  # the observation of ExplorationTask, shared by every adapter


def task_config() -> TaskConfig:
    # image_size explicit (else the image is the map's): 20 rows, 8 of padding below the 12-row map,
    # as a network's image of at least 20 x 20 (TrainConfig takes no smaller one)
    return TaskConfig(candidate_source="frontier", max_candidates=K, max_steps=MAX_STEPS,
                      sensor_radius=4, sensor_beams=90, image_size=(20, 30))


def team_config() -> TaskConfig:
    return replace(task_config(), robots=TEAM)


def task_map() -> GridMap:
    """12 x 30: two 10 x 13 rooms and a 2-row door; radius 4 needs many decisions to explore it."""
    return two_rooms(10, 13, wall=2, door=2)


@dataclass
class Step:
    obs: Any  # the adapter's native observation (dict of arrays, TensorDict, ...)
    reward: float
    terminated: bool
    truncated: bool
    # the ExplorationTask action this step took (candidate index, K = stop); a team adapter: a
    # tuple, one per robot
    task_action: int | tuple[int, ...]
    rewards: tuple[float, ...] = ()  # one per robot (a team adapter's reward is their sum)

    def __post_init__(self) -> None:
        if not self.rewards:
            self.rewards = (self.reward,)

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def as_team(task_action: int | tuple[int, ...]) -> tuple[int, ...]:
    """The per-robot task actions of a step (one for a single-robot adapter)."""
    return task_action if isinstance(task_action, tuple) else (task_action,)


def single_robot(observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The task's observations (one per robot) under a single-robot adapter's names."""
    (obs,) = observations
    return dict(obs)


def team_names(agents: list[str]) -> Callable[[list[dict[str, np.ndarray]]], dict[str, np.ndarray]]:
    """The task's observations under a team adapter's names, ``"<agent>/<key>"``."""
    return lambda observations: {f"{agent}/{key}": value for agent, obs in zip(agents, observations)
                                 for key, value in obs.items()}


@dataclass
class Adapter:
    """One env behind a uniform face; built fresh by each factory in ADAPTERS."""

    name: str
    env: Any
    task: ExplorationTask  # the task behind the env, for white-box checks
    reset: Callable[[int | None], Any]  # reset(seed) -> native observation (None: keep the RNG going)
    step: Callable[[Any], Step]  # step(action) -> Step
    random_valid_action: Callable[[Any, np.random.Generator], Any]  # (native obs, rng) -> action
    action_in_space: Callable[[Any], bool]  # the action lies in the declared action space
    observation_keys: frozenset[str]  # the keys of arrays(obs), from the declared space / spec
    arrays: Callable[[Any], dict[str, np.ndarray]]  # native observation -> flat numpy dict
    in_spec: Callable[[Any], bool]  # the observation (and flags, reward) lies in the declared space / spec
    # per robot: (action_mask, candidate_points) of the observation and the task's candidate points
    masks: Callable[[Any], list[tuple[np.ndarray, np.ndarray, np.ndarray]]]
    next_episode: Callable[[], Any]  # after a done step: the library's documented way on -> first observation
    library_check: Callable[[], None]  # the library's own env checker
    # the action taking task action i (a team adapter: a tuple, one per robot); None: not drivable so
    from_task_action: Callable[[Any], Any] | None
    action_kind: str = "discrete"  # adapters of one kind (and group) can replay each other's actions
    group: str = "single-robot"  # adapters of one group must give the same episode for a seed
    mask_dtype: Any = np.bool_  # of the action masks masks() returns
    # False: the library overwrites the action masks of an episode's last step (torchrl's
    # PettingZooWrapper marks every action valid once no agent is left to act)
    done_masks: bool = True
    # valid action -> bad variants of it (a float, a bool, out of range ...) the env must refuse; and
    # integer forms of it (other dtypes) it must take as that action; None: not an index action
    bad_actions: Callable[[Any], list] | None = None
    integer_forms: Callable[[Any], list] | None = None
    flatten_task: Callable[[list[dict[str, np.ndarray]]], dict[str, np.ndarray]] = single_robot  # task obs -> arrays()


def random_discrete(obs: dict[str, np.ndarray], rng: np.random.Generator) -> int:
    """Stop (the last action) with STOP_PROBABILITY or when nothing is valid, else a valid candidate."""
    valid = np.flatnonzero(np.asarray(obs["action_mask"])[:-1])
    if len(valid) == 0 or rng.random() < STOP_PROBABILITY:
        return K
    return int(rng.choice(valid))


def random_team(masks: list[np.ndarray], rng: np.random.Generator) -> list[int]:
    """Per robot: stop with STOP_PROBABILITY or when nothing else is valid (a stopped robot),
    else a valid candidate or "continue"."""
    actions = []
    for mask in masks:
        valid = np.flatnonzero(np.asarray(mask))
        moves = valid[valid != K]
        actions.append(K if len(moves) == 0 or rng.random() < STOP_PROBABILITY else int(rng.choice(moves)))
    return actions


# ------------------------------------------------------------------------------ the adapters
def gymnasium_adapter() -> Adapter:
    env = gym.make(ENV_ID, maps=task_map(), config=task_config())
    raw: ExplorationGymEnv = env.unwrapped

    def reset(seed):
        return env.reset(seed=seed)[0]

    def step(action):
        obs, reward, terminated, truncated, info = env.step(action)
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        assert np.array_equal(info["action_mask"], obs["action_mask"])
        return Step(obs, reward, terminated, truncated, int(action))

    def masks(obs):
        return [(obs["action_mask"], obs["candidate_points"], raw.task.candidates.points)]

    return Adapter(
        name="gymnasium",
        env=env,
        task=raw.task,
        reset=reset,
        step=step,
        random_valid_action=random_discrete,
        action_in_space=env.action_space.contains,
        observation_keys=frozenset(env.observation_space.spaces),
        arrays=lambda obs: {key: np.array(value) for key, value in obs.items()},
        in_spec=env.observation_space.contains,
        masks=masks,
        next_episode=lambda: env.reset()[0],  # gymnasium: after terminated/truncated the caller resets
        library_check=lambda: check_gym_env(lambda: gym.make(ENV_ID, maps=task_map(), config=task_config())),
        from_task_action=int,
        bad_actions=lambda action: [1.0, np.float32(action), 1.5, True, "0", -1, K + 1],
        integer_forms=lambda action: [np.int64(action), np.int8(action), np.array(action)],
    )


def torchrl_adapter(make: Callable[[], ExplorationEnv], name: str) -> Adapter:
    """An Adapter over a TorchRL env (bare or transformed) from ``make()``."""
    env = make()
    base = env.base_env if hasattr(env, "base_env") else env
    keys = frozenset(env.observation_spec.keys(True, True))
    # "root": the TensorDict the next action is written into; "pending": the step_mdp of the last
    # step, reset (where done) only when the next action or episode needs it, so that a done
    # step's observation can still be checked against the task it came from
    state: dict[str, Any] = {"root": None, "pending": None}

    def root():
        if state["pending"] is not None:
            # torchrl: what rollout / step_and_maybe_reset do between two steps
            state["root"], state["pending"] = env.maybe_reset(state["pending"]), None
        return state["root"]

    def reset(seed):
        if seed is not None:
            env.set_seed(seed)
        state["root"], state["pending"] = env.reset(), None
        return state["root"]

    def step(action):
        td = root().clone()
        td.set("action", action)
        stepped = env.step(td)
        state["pending"] = step_mdp(stepped)
        nxt = stepped.get("next")
        task_action = int(action.item())
        return Step(nxt, float(nxt["reward"].item()), bool(nxt["terminated"].item()),
                    bool(nxt["truncated"].item()), task_action)

    def in_spec(td):
        ok = env.observation_spec.is_in(td.select(*keys)) and env.full_done_spec.is_in(
            td.select(*env.full_done_spec.keys(True, True)))
        if "reward" in td.keys():
            ok = ok and env.full_reward_spec.is_in(td.select(*env.full_reward_spec.keys(True, True)))
        return bool(ok)

    def masks(td):
        return [(td["action_mask"].numpy(), td["candidate_points"].numpy(), base.task.candidates.points)]

    def random_action(td, rng):
        return torch.tensor(random_discrete({"action_mask": td["action_mask"].numpy()}, rng), dtype=torch.int64)

    def action_in_space(action):
        return bool(env.action_spec.is_in(action))

    def next_episode():
        td = root()  # torchrl resets where "done" is set: the caller just goes on stepping
        assert not td["done"].item()
        return td

    def library_check():
        report = check_torchrl_env(make, steps=2 * MAX_STEPS)
        assert report.bad_actions_refused == 6 * 2 * MAX_STEPS
        # rollout goes on across episodes: the step after a done one starts a fresh episode
        env.set_seed(0)
        rollout = env.rollout(2 * MAX_STEPS + 1, drive_policy, break_when_any_done=False)
        done = rollout["next", "done"].reshape(-1)
        assert done.any() and rollout.batch_size[0] == 2 * MAX_STEPS + 1
        t = int(done.nonzero()[0])
        assert rollout[t]["next", "path_length"].item() > 0  # the ended episode drove somewhere
        assert rollout[t + 1]["path_length"].item() == 0.0 and not rollout[t + 1]["done"].item()
        assert rollout[t + 1]["stop_reason"].item() == 0

    def drive_policy(td):
        """Never stops: the first valid candidate."""
        return td.update({"action": td["action_mask"].to(torch.int64).argmax(-1)})

    return Adapter(
        name=name,
        env=env,
        task=base.task,
        reset=reset,
        step=step,
        random_valid_action=random_action,
        action_in_space=action_in_space,
        observation_keys=keys,
        arrays=lambda td: {key: td[key].numpy().copy() for key in keys},
        in_spec=in_spec,
        masks=masks,
        next_episode=next_episode,
        library_check=library_check,
        from_task_action=lambda i: torch.tensor(i, dtype=torch.int64),
        action_kind="discrete",
        bad_actions=lambda action: [
            torch.tensor(1.5), action.to(torch.float32), torch.tensor(True), torch.tensor(-1), torch.tensor(K + 1)],
        integer_forms=lambda action: [
            action.to(torch.int32), action.to(torch.uint8), action.to(torch.int16)],
    )


def pettingzoo_adapter() -> Adapter:
    """The multi-robot ParallelEnv with TEAM robots, through PettingZoo's own API."""
    env = MultiRobotExplorationEnv(task_map(), team_config())
    agents = env.possible_agents

    def reset(seed):
        observations, infos = env.reset(seed=seed)
        assert env.agents == agents and set(infos) == set(agents)
        assert all(tuple(info) == INFO_KEYS for info in infos.values())
        return observations

    def step(actions):
        observations, rewards, terminations, truncations, infos = env.step(actions)
        assert set(observations) == set(rewards) == set(terminations) == set(truncations) == set(infos) == set(agents)
        # a team episode: every robot is done together, then all leave at once
        assert len(set(terminations.values())) == 1 and len(set(truncations.values())) == 1
        done = terminations[agents[0]] or truncations[agents[0]]
        assert env.agents == ([] if done else agents)
        assert all(tuple(info) == INFO_KEYS for info in infos.values())  # the reset's keys, numeric
        assert all(isinstance(r, float) for r in rewards.values())
        team = tuple(rewards[a] for a in agents)
        return Step(observations, sum(team), terminations[agents[0]], truncations[agents[0]],
                    tuple(int(actions[a]) for a in agents), rewards=team)

    def masks(observations):
        return [(observations[a]["action_mask"], observations[a]["candidate_points"], env.task.team_candidates[i].points)
                for i, a in enumerate(agents)]

    def library_check():
        report = check_parallel_env(lambda **kw: MultiRobotExplorationEnv(task_map(), team_config(), **kw),
                                    num_cycles=4 * MAX_STEPS)
        assert "pettingzoo.test.render_test" in report.checkers and report.bad_actions_refused == 7 * 4 * MAX_STEPS

    def next_episode():
        assert env.agents == []  # pettingzoo: the episode is over for everybody; the caller resets
        return env.reset()[0]

    return Adapter(
        name="pettingzoo",
        env=env,
        task=env.task,
        reset=reset,
        step=step,
        random_valid_action=lambda obs, rng: dict(zip(agents, random_team([obs[a]["action_mask"] for a in agents], rng))),
        action_in_space=lambda actions: set(actions) == set(agents) and all(
            env.action_space(a).contains(actions[a]) for a in agents),
        observation_keys=frozenset(f"{a}/{key}" for a in agents for key in env.observation_space(a).spaces),
        arrays=lambda obs: {f"{a}/{key}": np.array(value) for a in agents for key, value in obs[a].items()},
        in_spec=lambda obs: set(obs) == set(agents) and all(env.observation_space(a).contains(obs[a]) for a in agents),
        masks=masks,
        next_episode=next_episode,
        library_check=library_check,
        from_task_action=lambda actions: dict(zip(agents, actions)),
        action_kind="team-discrete",
        group="multi-robot",
        mask_dtype=np.int8,
        flatten_task=team_names(agents),
        bad_actions=lambda actions: [{**actions, agents[-1]: bad}
                                     for bad in (1.0, np.float32(actions[agents[-1]]), 1.5, True, "0", -1, K + 2)],
        integer_forms=lambda actions: [{a: form(v) for a, v in actions.items()} for form in (np.int64, np.int8, np.array)],
    )


def pettingzoo_torchrl_adapter() -> Adapter:
    """The multi-robot ParallelEnv through torchrl's ``PettingZooWrapper``: one group "robot"
    (tensors ``[TEAM, ...]``), the mask at ("robot", "action_mask"), the state at "state".
    Seeding: ``reset(seed=s)`` reaches the ParallelEnv's ``reset(seed=s)`` (``set_seed(s)``
    resets once itself, so the rollout after it starts the second episode of that seed)."""
    from torchrl.envs import PettingZooWrapper

    def make(raw: MultiRobotExplorationEnv | None = None):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
            return PettingZooWrapper(env=raw or MultiRobotExplorationEnv(task_map(), team_config()), return_state=True)

    raw = MultiRobotExplorationEnv(task_map(), team_config())
    env = make(raw)
    agents = raw.possible_agents
    assert env.group_map == {"robot": agents}
    spec_keys = [key if isinstance(key, tuple) else (key,) for key in env.observation_spec.keys(True, True)]
    state: dict[str, Any] = {"root": None, "pending": None}  # as in torchrl_adapter

    def name(key: tuple, agent: str) -> str:
        if key[0] != "robot":
            return "/".join(key)  # "state": one for the team
        inner = key[2:] if key[1] == "observation" else key[1:]  # ("robot", "observation", k) -> k
        return "/".join((agent,) + inner)

    def arrays(td):
        out = {}
        for key in spec_keys:
            value = td.get(key).numpy()
            if key[0] == "robot":
                out.update({name(key, a): value[i].copy() for i, a in enumerate(agents)})
            else:
                out[name(key, agents[0])] = value.copy()
        return out

    def root():
        if state["pending"] is not None:
            state["root"], state["pending"] = env.maybe_reset(state["pending"]), None
        return state["root"]

    def reset(seed):
        state["root"], state["pending"] = (env.reset() if seed is None else env.reset(seed=seed)), None
        return state["root"]

    def step(action):
        td = root().clone()
        td.set(("robot", "action"), action)
        stepped = env.step(td)
        state["pending"] = step_mdp(stepped)
        nxt = stepped.get("next")
        assert (nxt["robot", "done"] == nxt["done"]).all()  # the team is done together
        team = tuple(float(r) for r in nxt["robot", "reward"].reshape(-1).tolist())
        return Step(nxt, sum(team), bool(nxt["terminated"].item()), bool(nxt["truncated"].item()),
                    tuple(int(a) for a in action.tolist()), rewards=team)

    def in_spec(td):
        ok = env.observation_spec.is_in(td.select(*spec_keys)) and env.full_done_spec.is_in(
            td.select(*env.full_done_spec.keys(True, True)))
        if ("robot", "reward") in td.keys(True, True):
            ok = ok and env.full_reward_spec.is_in(td.select(*env.full_reward_spec.keys(True, True)))
        return bool(ok)

    def masks(td):
        if td["done"].item():
            return []  # torchrl marks every action valid once no agent acts (the episode's last step)
        return [(td["robot", "action_mask"][i].numpy(), td["robot", "observation", "candidate_points"][i].numpy(),
                 raw.task.team_candidates[i].points) for i in range(len(agents))]

    def random_action(td, rng):
        return torch.tensor(random_team(list(td["robot", "action_mask"].numpy()), rng), dtype=torch.int64)

    def next_episode():
        td = root()  # torchrl resets where "done" is set: the caller just goes on stepping
        assert not td["done"].item()
        return td

    def library_check():
        report = check_torchrl_env(make, steps=2 * MAX_STEPS)
        assert report.bad_actions_refused == 6 * 2 * MAX_STEPS
        env.set_seed(0)
        # never stops: the first valid action of each robot (a candidate while it has one)
        drive = lambda td: td.update({("robot", "action"): td["robot", "action_mask"].to(torch.int64).argmax(-1)})  # noqa: E731
        rollout = env.rollout(2 * MAX_STEPS + 1, drive, break_when_any_done=False)
        assert rollout["robot"].batch_size == (2 * MAX_STEPS + 1, TEAM)  # every robot at every step
        done = rollout["next", "done"].reshape(-1)
        assert done.any()
        t = int(done.nonzero()[0])
        assert (rollout[t]["next", "robot", "info", "path_length"] > 0).all()  # the ended episode drove
        assert (rollout[t + 1]["robot", "info", "path_length"] == 0).all() and not rollout[t + 1]["done"].item()

    return Adapter(
        name="pettingzoo-torchrl",
        env=env,
        task=raw.task,
        reset=reset,
        step=step,
        random_valid_action=random_action,
        action_in_space=lambda action: bool(env.full_action_spec["robot", "action"].is_in(action)),
        observation_keys=frozenset(name(key, a) for key in spec_keys for a in agents),
        arrays=arrays,
        in_spec=in_spec,
        masks=masks,
        next_episode=next_episode,
        library_check=library_check,
        from_task_action=lambda actions: torch.tensor(actions, dtype=torch.int64),
        action_kind="team-discrete",
        group="multi-robot",
        flatten_task=team_names(agents),
        done_masks=False,
        bad_actions=lambda action: [action.to(torch.float32), torch.full_like(action, 1.5, dtype=torch.float32),
                                    action.to(torch.bool), torch.full_like(action, -1), torch.full_like(action, K + 2)],
        integer_forms=lambda action: [action.to(torch.int32), action.to(torch.uint8)],
    )


# Every adapter, by name: a factory building a fresh env over task_map() / task_config()
# (team_config() for the multi-robot ones).
ADAPTERS: dict[str, Callable[[], Adapter]] = {
    "gymnasium": gymnasium_adapter,
    "torchrl": lambda: torchrl_adapter(lambda: ExplorationEnv(task_map(), task_config()), "torchrl"),
    "pettingzoo": pettingzoo_adapter,
    "pettingzoo-torchrl": pettingzoo_torchrl_adapter,
}


@pytest.fixture(params=list(ADAPTERS))
def make_adapter(request) -> Callable[[], Adapter]:
    return ADAPTERS[request.param]


# ------------------------------------------------------------------------------ helpers
@dataclass
class Record:
    """One observation of a run and the step that led to it (None for the reset)."""

    obs: dict[str, np.ndarray]
    reward: float | None = None
    terminated: bool = False
    truncated: bool = False
    task_action: int | tuple[int, ...] | None = None
    filled: tuple[int, ...] = ()  # candidate slots the task filled, per robot
    rewards: tuple[float, ...] = ()  # per robot (empty for the reset)

    def drove(self) -> bool:
        """Some robot was sent to a candidate (not only stopped or kept its target)."""
        return self.task_action is not None and min(as_team(self.task_action)) < K


def filled_slots(adapter: Adapter, obs: Any) -> tuple[int, ...]:
    return tuple(len(filled) for _, _, filled in adapter.masks(obs))


def check_observation(adapter: Adapter, obs: Any) -> None:
    """The per-step contract: declared keys (every robot's hold the task's), inside the spec,
    masks = filled slots + stop (+ "continue" while the robot has a target, with several robots)."""
    assert set(adapter.arrays(obs)) == adapter.observation_keys
    assert {key.rpartition("/")[2] for key in adapter.observation_keys} >= TASK_KEYS
    assert adapter.in_spec(obs), f"{adapter.name}: observation outside the declared space/spec"
    task = adapter.task
    for robot, (action_mask, points, filled) in enumerate(adapter.masks(obs)):
        n = len(filled)
        keep_going = [] if task.continue_action is None else [task.targets[robot] is not None
                                                               and not task.stopped[robot]]
        assert action_mask.dtype == adapter.mask_dtype and action_mask.shape == (task.n_actions,)
        # stop always valid
        assert action_mask.tolist() == [True] * n + [False] * (K - n) + [True] + keep_going, robot
        np.testing.assert_array_equal(points[:n], filled)
        assert not points[n:].any()  # empty slots are zero


def run(adapter: Adapter, seed: int | None, actions: list | None = None,
        action_seed: int = 0) -> tuple[list[Record], list]:
    """Reset with ``seed``, then step until done (at most MAX_STEPS): replay ``actions`` or draw
    random valid ones from ``np.random.default_rng(action_seed)``. Every observation is checked
    (check_observation) and every action against the action space. Returns records and actions."""
    rng = np.random.default_rng(action_seed)
    obs = adapter.reset(seed)
    check_observation(adapter, obs)
    records, taken = [Record(adapter.arrays(obs), filled=filled_slots(adapter, obs))], []
    for t in range(MAX_STEPS):
        action = actions[t] if actions is not None else adapter.random_valid_action(obs, rng)
        assert adapter.action_in_space(action)
        step = adapter.step(action)
        check_observation(adapter, step.obs)
        taken.append(action)
        records.append(Record(adapter.arrays(step.obs), step.reward, step.terminated, step.truncated,
                              step.task_action, filled_slots(adapter, step.obs), step.rewards))
        obs = step.obs
        if step.done:
            break
    return records, taken


def assert_same_run(a: list[Record], b: list[Record], keys=None, rel: float = 0.0, done_masks: bool = True) -> None:
    """Same observations (``keys``, default all), flags, actions and rewards; ``done_masks=False``
    leaves out the action masks of a done step (see Adapter.done_masks)."""
    assert len(a) == len(b)
    for t, (ra, rb) in enumerate(zip(a, b)):
        for key in keys if keys is not None else ra.obs:
            if not done_masks and (ra.terminated or ra.truncated) and key.endswith("action_mask"):
                continue
            np.testing.assert_array_equal(ra.obs[key], rb.obs[key], err_msg=f"step {t}: {key}")
        assert (ra.terminated, ra.truncated, ra.task_action) == (rb.terminated, rb.truncated, rb.task_action), t
        if ra.reward is None:
            assert rb.reward is None
        else:
            assert ra.reward == pytest.approx(rb.reward, rel=rel, abs=rel * 0.1), t
            assert ra.rewards == pytest.approx(rb.rewards, rel=rel, abs=rel * 0.1), t


def same_obs(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


# ------------------------------------------------------------------------------ the checks
def test_library_checker(make_adapter):
    adapter = make_adapter()
    adapter.library_check()
    # the checker left the env usable: a seeded episode still runs and conforms
    records, _ = run(adapter, seed=0)
    assert len(records) >= 2


def test_same_seed_same_reset(make_adapter):
    adapter = make_adapter()
    first = adapter.arrays(adapter.reset(7))
    run(adapter, seed=3)  # another episode in between must leave nothing behind
    again = adapter.arrays(adapter.reset(7))
    fresh = make_adapter()
    assert same_obs(first, again)
    assert same_obs(first, fresh.arrays(fresh.reset(7)))


def test_same_seed_and_actions_same_trajectory(make_adapter):
    adapter = make_adapter()
    records, actions = run(adapter, seed=3, action_seed=11)
    assert len(records) >= 3 and any(r.reward != 0 for r in records[1:])
    assert any(r.drove() for r in records[1:])  # a robot drove somewhere
    replay, _ = run(adapter, seed=3, actions=actions)
    assert_same_run(records, replay)
    other, _ = run(make_adapter(), seed=3, actions=actions)
    assert_same_run(records, other)


def test_different_seeds_give_different_episodes(make_adapter):
    adapter = make_adapter()
    runs = [run(adapter, seed, action_seed=11)[0] for seed in range(4)]
    starts = [r[0].obs for r in runs]
    assert all(not same_obs(starts[i], starts[j]) for i in range(4) for j in range(i))  # four distinct starts


def test_observation_and_masks_conform_every_step(make_adapter):
    """run() checks keys, spec and masks at every observation; here over several episodes, so
    that partly filled candidate lists (some slots valid, some not) are among them, and for a
    team adapter a robot on its way ("continue" valid) and a stopped one (stop only)."""
    adapter = make_adapter()
    task = adapter.task
    filled, on_its_way, stopped = [], False, False
    for seed in range(12):
        records, _ = run(adapter, seed, action_seed=seed)
        filled += [n for r in records for n in r.filled]
        for r in records:
            masks = [v for key, v in r.obs.items() if key.endswith("action_mask")]
            if task.continue_action is not None and not (r.terminated or r.truncated):
                on_its_way |= any(m[task.continue_action] for m in masks)
                stopped |= any(m.tolist() == [0] * K + [1, 0] for m in masks)
        if seed >= 2 and (task.continue_action is None or (on_its_way and stopped)):
            break
    assert len(filled) >= 6
    assert any(0 < n < K for n in filled)  # the mask check saw valid and invalid candidate slots
    if task.continue_action is not None:
        assert on_its_way and stopped


def test_after_the_episode_ended(make_adapter):
    adapter = make_adapter()
    records, _ = run(adapter, seed=5, action_seed=2)
    last = records[-1]
    assert last.terminated or last.truncated  # MAX_STEPS bounds every episode
    obs = adapter.next_episode()
    check_observation(adapter, obs)
    task = adapter.task
    assert task.steps == 0 and task.stop_reason == "" and task.world.path_length == 0.0
    fresh, arrays = adapter.flatten_task(task.observations()), adapter.arrays(obs)
    assert fresh.keys() <= arrays.keys()
    for key in fresh:
        np.testing.assert_array_equal(arrays[key], fresh[key], err_msg=key)  # the new episode's start
    step = adapter.step(adapter.random_valid_action(obs, np.random.default_rng(0)))
    check_observation(adapter, step.obs)
    assert task.steps == 1 and all(a in range(task.n_actions) for a in as_team(step.task_action))


def test_every_adapter_gives_the_same_episode(make_adapter):
    """The episode of one adapter (its random actions, seed 21) is the episode of the bare task
    (``reset_team`` / ``step_team``, which with one robot are ``reset`` / ``step``) and of every
    other adapter of the group driven by the same task actions.

    Seeding: ExplorationGymEnv draws from gymnasium's ``seeding.np_random(seed)`` and the TorchRL
    envs from ``np.random.default_rng(seed)`` (``set_seed``); both are PCG64(SeedSequence(seed)),
    so the public seeding APIs agree and the bare ExplorationTask is driven with
    ``np.random.default_rng(seed)`` as the reference.
    """
    seed = 21
    assert seeding.np_random(seed)[0].bit_generator.state == np.random.default_rng(seed).bit_generator.state
    leader = make_adapter()
    records, leader_actions = run(leader, seed, action_seed=4)
    task_actions = [r.task_action for r in records[1:]]
    assert len(task_actions) >= 3 and any(r.drove() for r in records[1:])

    # the reference: the bare task with an explicit generator, its observations under the
    # adapter's names
    task = ExplorationTask(task_map(), replace(task_config(), robots=leader.task.n_robots))
    rng = np.random.default_rng(seed)
    reference = [Record(leader.flatten_task(task.reset_team(rng)))]
    for action in task_actions:
        observations, rewards, terminated, truncated, _ = task.step_team(list(as_team(action)), rng)
        reference.append(Record(leader.flatten_task(observations), sum(rewards), terminated, truncated, action,
                                rewards=tuple(rewards)))
    keys = set(reference[0].obs)  # the task's observation (TASK_KEYS with one robot)
    assert keys >= TASK_KEYS or leader.group == "multi-robot"
    # torchrl carries rewards as float32
    assert_same_run(records, reference, keys=keys, rel=1e-6, done_masks=leader.done_masks)

    compared = []
    for make in ADAPTERS.values():
        if make is make_adapter:
            continue
        follower = make()
        if follower.group != leader.group:
            continue
        if follower.from_task_action is not None:  # driven by the task's actions
            replay, _ = run(follower, seed, actions=[follower.from_task_action(a) for a in task_actions])
        elif follower.action_kind == leader.action_kind:  # driven by the leader's own actions
            replay, _ = run(follower, seed, actions=leader_actions)
        else:
            continue
        assert_same_run(records, replay, keys=keys, rel=1e-6, done_masks=leader.done_masks and follower.done_masks)
        compared.append(follower.name)
    assert compared, f"no other adapter could replay the {leader.name} episode"


def test_bad_actions_are_refused_and_change_nothing(make_adapter):
    """A float (even one holding a valid index), a bool, a string or an index out of range is
    refused with one line naming it, in the adapter's own action form; the episode then goes on
    exactly as without the attempt. Integers of other dtypes (numpy, 0-d or one-element tensors)
    are the action they hold."""
    adapter = make_adapter()
    if adapter.bad_actions is None:
        pytest.skip(f"{adapter.name}: continuous (omega, stop) actions, not an index")
    records, actions = run(adapter, seed=3, action_seed=11)
    assert len(actions) >= 2
    adapter.reset(3)
    for t, action in enumerate(actions):
        steps_before = adapter.task.steps
        for bad in adapter.bad_actions(action):
            part = bad[adapter.env.possible_agents[-1]] if isinstance(bad, dict) else bad  # the bad entry
            assert_refused(adapter.step, bad, f"{adapter.name} step {t}: ", part)
            assert adapter.task.steps == steps_before  # nothing happened
        step = adapter.step(action)
        check_observation(adapter, step.obs)
        np.testing.assert_equal(adapter.arrays(step.obs), records[t + 1].obs)
        assert step.reward == records[t + 1].reward
    for form in adapter.integer_forms(actions[0]):
        adapter.reset(3)
        step = adapter.step(form)
        assert step.task_action == records[1].task_action and step.reward == records[1].reward, form
        np.testing.assert_equal(adapter.arrays(step.obs), records[1].obs)


def test_envs_testing_is_importable_and_loads_each_library_only_when_its_check_runs():
    import subprocess
    import sys

    code = ("import sys, envs.testing as t; "
            "print(sorted(m for m in ('torch', 'torchrl', 'gymnasium', 'pettingzoo', 'matplotlib') if m in sys.modules)); "
            "print(sorted(n for n in dir(t) if n.startswith('check_')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out == ["[]", "['check_gym_env', 'check_parallel_env', 'check_torchrl_env']"]


def test_the_suite_catches_an_adapter_that_rounds_floats_or_ignores_the_seed():
    """envs.testing fails where an adapter is wrong: a float action rounded instead of refused
    (what int(action) used to do), a reset that ignores its seed, the same start for every seed."""

    class Rounding(gym.Wrapper):
        def step(self, action):
            return self.env.step(int(action))

    class Unseeded(gym.Wrapper):
        def reset(self, *, seed=None, options=None):
            return self.env.reset(options=options)

    class RoundingTorchRL(ExplorationEnv):
        def discrete_action(self, tensordict):
            return int(tensordict.get("action").item())

    def make():
        return gym.make(ENV_ID, maps=task_map(), config=task_config())

    with pytest.raises(AssertionError, match=r"bad action 1\.0 \(float\) was accepted"):
        check_gym_env(lambda: Rounding(make()), steps=4)
    with pytest.raises(AssertionError, match="different rollouts"):
        check_gym_env(lambda: Unseeded(make()), steps=4)
    with pytest.raises(AssertionError, match="bad action .* was accepted"):
        check_torchrl_env(lambda: RoundingTorchRL(task_map(), task_config()), steps=4)
    fixed = replace(task_config(), start=(3, 3))  # one map, one start: every seed begins alike
    with pytest.raises(AssertionError, match="give the same first observation"):
        check_gym_env(lambda: gym.make(ENV_ID, maps=task_map(), config=fixed), steps=4)
    assert check_gym_env(lambda: gym.make(ENV_ID, maps=task_map(), config=fixed), steps=4, seeds_differ=False).steps
