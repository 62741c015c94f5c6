"""Conformance checks for an exploration env adapter, as ``pettingzoo.test`` is for PettingZoo envs.

Three entry points, one per library; each takes a *factory* (the same-seed checks need fresh
envs), runs the library's own checker and then this project's checks, raises ``AssertionError``
naming the first failure, and returns a :class:`Report` of what it ran:

* :func:`check_gym_env` -- a ``gymnasium.Env``: ``gymnasium.utils.env_checker.check_env``
  (render check included when the env has a ``render_mode``), same seed -> same rollout, bad
  actions refused, masks respected.
* :func:`check_parallel_env` -- a PettingZoo ``ParallelEnv``: ``pettingzoo.test.parallel_api_test``
  (its findings are warnings: any is a failure), ``parallel_seed_test``, ``render_test`` (through
  ``parallel_to_aec``, when ``metadata["render_modes"]`` is declared; the factory then takes
  ``render_mode=``), then the same project checks per agent.
* :func:`check_torchrl_env` -- a torchrl ``EnvBase``: ``torchrl.envs.utils.check_env_specs``,
  same seed (``set_seed``) -> same rollout, bad actions refused (for every ``Categorical`` action
  key of an integer dtype: an index), masks respected.

The project's checks:

* **same seed, same rollout**: two fresh envs and the first one again, reset with ``seed`` and
  driven for ``steps`` steps by the same seeded random valid actions (uniform over the action
  mask when there is one; an ended episode is followed by ``reset()`` without a seed, or
  torchrl's ``step_and_maybe_reset``), give identical observations, rewards, flags and infos;
  another seed gives another first observation (``seeds_differ=False`` for an env whose first
  observation does not depend on the seed).
* **bad actions refused**: out of range (``-1``, ``n``), floats (``1.0``, ``np.float32(2)``,
  ``1.5`` -- never rounded), a bool and a string are each refused with a ``ValueError`` or
  ``TypeError`` whose message is one line naming the value; a refused action changes nothing (the
  rollout with bad actions tried before every step equals the clean one); numpy and 0-d integers
  of other dtypes are accepted as actions.
* **masks respected**: where the observation holds an ``action_mask`` (``mask_key``), it has one
  entry per action, a bool or integer 0/1 dtype, and at least one valid action at every step
  before the end, and actions drawn from it are accepted.

Usage, for this project's envs (from the repo root) or a third-party adapter built the same way::

    import gymnasium as gym
    from envs import TaskConfig
    from envs.testing import check_gym_env, check_parallel_env, check_torchrl_env
    from envs.gym_env import ENV_ID
    from envs.multi_robot import MultiRobotExplorationEnv
    from envs.torchrl_env import ExplorationEnv

    config = TaskConfig(max_candidates=5, max_steps=6, sensor_radius=4, sensor_beams=90)
    check_gym_env(lambda: gym.make(ENV_ID, maps="maps/train", config=config))
    check_torchrl_env(lambda: ExplorationEnv("maps/train", config))
    team = TaskConfig(robots=2, max_candidates=5, max_steps=6, sensor_radius=4, sensor_beams=90)
    report = check_parallel_env(lambda **kw: MultiRobotExplorationEnv("maps/train", team, **kw))
    print(report)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

MASK_KEY = "action_mask"


@dataclass
class Report:
    """What a check ran: steps taken (all rollouts), episodes ended, bad actions refused, checkers run."""

    steps: int = 0
    episodes: int = 0
    bad_actions_refused: int = 0
    checkers: list[str] = field(default_factory=list)


def bad_actions(n: int) -> list[Any]:
    """Actions every adapter of a ``Discrete(n)`` space must refuse (in numpy / Python form)."""
    return [-1, n, 1.0, np.float32(2), 1.5, True, "0"]


def good_integer_forms(action: int) -> list[Any]:
    """The same valid action in the integer forms every adapter must accept."""
    return [int(action), np.int64(action), np.int32(action), np.array(action), np.uint8(action)]


def _named(value: Any) -> str:
    """The text a refusal must contain to name ``value``."""
    if hasattr(value, "numel"):  # a torch tensor filled with one bad value (one per agent): that value
        value = value.reshape(-1)[0].item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value) if not isinstance(value, str) else repr(value)


def assert_refused(step: Callable[[Any], Any], value: Any, where: str = "", bad: Any = None) -> None:
    """``step(value)`` raises a ValueError / TypeError with a one-line message naming the bad
    value (``bad``, by default ``value`` itself; e.g. one agent's entry of a dict of actions)."""
    bad = value if bad is None else bad
    try:
        step(value)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        assert "\n" not in message.strip(), f"{where}bad action {value!r}: the error is not one line: {message!r}"
        assert _named(bad) in message, f"{where}bad action {value!r}: the error does not name {bad!r}: {message!r}"
        return
    raise AssertionError(f"{where}bad action {value!r} ({type(value).__name__}) was accepted")


def valid_actions(mask: Any) -> np.ndarray:
    """The indices a mask marks valid, checked to be a 0/1 vector."""
    mask = np.asarray(mask)
    assert mask.ndim == 1 and (mask.dtype == np.bool_ or mask.dtype.kind in "iu"), \
        f"action mask: expected a bool or 0/1 integer vector, got {mask.dtype} of shape {mask.shape}"
    assert np.isin(mask, (0, 1)).all(), "action mask: values other than 0 and 1"
    valid = np.flatnonzero(mask)
    assert len(valid), "action mask: no valid action before the episode ended"
    return valid


def _equal(a: Any, b: Any) -> bool:
    """Nested dicts / tuples / lists of arrays and numbers, exactly equal (gymnasium's test)."""
    from gymnasium.utils.env_checker import data_equivalence

    return data_equivalence(a, b)


def _same_seed_same_rollout(rollout: Callable[..., Any], make_env: Callable[..., Any], env: Any, seed: int,
                            equal: Callable[[Any, Any], bool] = _equal) -> Any:
    """``rollout(env, seed, try_bad=False)`` of ``env`` equals that of a fresh env, of ``env``
    again, and of a fresh env with bad actions tried before every step; returns the first."""
    first = rollout(env, seed)
    for other, what in ((rollout(make_env(), seed), "two fresh envs"), (rollout(env, seed), "one env reset twice"),
                        (rollout(make_env(), seed, try_bad=True), "a fresh env after refused bad actions")):
        assert equal(first, other), f"same seed, same actions: different rollouts from {what}"
    return first


# ------------------------------------------------------------------------------ gymnasium
def check_gym_env(make_env: Callable[[], Any], *, seed: int = 0, steps: int = 40, mask_key: str = MASK_KEY,
                  seeds_differ: bool = True) -> Report:
    """The gymnasium checks (module docstring) on envs from ``make_env()``."""
    from gymnasium import spaces
    from gymnasium.utils.env_checker import check_env

    report = Report()
    env = make_env()
    check_env(env.unwrapped, skip_render_check=env.render_mode is None)
    report.checkers.append("gymnasium.utils.env_checker.check_env")

    def rollout(env, seed, try_bad=False):
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        out = [(obs, info)]
        for _ in range(steps):
            if try_bad and isinstance(env.action_space, spaces.Discrete):
                for bad in bad_actions(int(env.action_space.n)):
                    assert_refused(env.step, bad, "gymnasium: ")
                    report.bad_actions_refused += 1
            action = _gym_action(env, obs, info, rng, mask_key)
            obs, reward, terminated, truncated, info = env.step(action)
            out.append((obs, reward, terminated, truncated, info))
            report.steps += 1
            if terminated or truncated:
                report.episodes += 1
                obs, info = env.reset()  # the next episode, from the same generator
                out.append((obs, info))
        return out

    first = _same_seed_same_rollout(rollout, make_env, env, seed)
    assert not seeds_differ or not _equal(first[0][0], make_env().reset(seed=seed + 1)[0]), \
        f"seeds {seed} and {seed + 1} give the same first observation"
    if isinstance(env.action_space, spaces.Discrete):
        obs, info = env.reset(seed=seed)
        for action in good_integer_forms(int(_gym_action(env, obs, info, np.random.default_rng(seed), mask_key))):
            env.reset(seed=seed)
            env.step(action)  # numpy / 0-d integers are actions too
    env.close()
    return report


def _gym_action(env, obs, info, rng: np.random.Generator, mask_key: str):
    mask = obs.get(mask_key) if isinstance(obs, dict) else None
    if mask is None and isinstance(info, dict):
        mask = info.get(mask_key)
    if mask is None:
        return env.action_space.sample()
    assert len(mask) == env.action_space.n, f"{mask_key}: {len(mask)} entries for {env.action_space}"
    return int(rng.choice(valid_actions(mask)))


# ------------------------------------------------------------------------------ PettingZoo
def check_parallel_env(make_env: Callable[..., Any], *, seed: int = 0, num_cycles: int = 40, seeds_differ: bool = True,
                       mask_key: str = MASK_KEY) -> Report:
    """The PettingZoo checks (module docstring) on ParallelEnvs from ``make_env()``."""
    from pettingzoo.test import parallel_api_test, parallel_seed_test, render_test
    from pettingzoo.utils.conversions import parallel_to_aec

    report = Report()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(make_env(), num_cycles=num_cycles)
    findings = [str(w.message) for w in caught if "pettingzoo" in w.filename]
    assert not findings, f"pettingzoo.test.parallel_api_test: {findings[0]}"
    parallel_seed_test(make_env, num_cycles=num_cycles)
    report.checkers += ["pettingzoo.test.parallel_api_test", "pettingzoo.test.parallel_seed_test"]
    env = make_env()
    if env.metadata.get("render_modes"):
        render_test(lambda render_mode=None: parallel_to_aec(make_env(render_mode=render_mode)))
        report.checkers.append("pettingzoo.test.render_test")

    def rollout(env, seed, try_bad=False):
        rng = np.random.default_rng(seed)
        observations, infos = env.reset(seed=seed)
        out = [(observations, infos)]
        for _ in range(num_cycles):
            if not env.agents:  # the episode ended: the next one, from the same generator
                report.episodes += 1
                observations, infos = env.reset()
                out.append((observations, infos))
            actions = {agent: _agent_action(env, agent, observations[agent], rng, mask_key) for agent in env.agents}
            if try_bad:
                agent = env.agents[-1]
                for bad in bad_actions(int(env.action_space(agent).n)):
                    assert_refused(lambda a: env.step({**actions, agent: a}), bad, f"pettingzoo {agent}: ")
                    report.bad_actions_refused += 1
            step = env.step(actions)
            out.append(step)
            observations = step[0]
            report.steps += 1
        return out

    first = _same_seed_same_rollout(rollout, make_env, env, seed)
    assert not seeds_differ or not _equal(first[0][0], make_env().reset(seed=seed + 1)[0]), \
        f"seeds {seed} and {seed + 1} give the same first observations"
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    chosen = {agent: _agent_action(env, agent, observations[agent], rng, mask_key) for agent in env.agents}
    for form in range(len(good_integer_forms(0))):
        env.reset(seed=seed)
        env.step({agent: good_integer_forms(int(a))[form] for agent, a in chosen.items()})
    env.close()
    return report


def _agent_action(env, agent: str, obs, rng: np.random.Generator, mask_key: str):
    space = env.action_space(agent)
    mask = obs.get(mask_key) if isinstance(obs, dict) else None
    if mask is None:
        return space.sample()
    assert len(mask) == space.n, f"{agent} {mask_key}: {len(mask)} entries for {space}"
    return int(rng.choice(valid_actions(mask)))


# ------------------------------------------------------------------------------ TorchRL
def check_torchrl_env(make_env: Callable[[], Any], *, seed: int = 0, steps: int = 40, seeds_differ: bool = True) -> Report:
    """The TorchRL checks (module docstring) on envs from ``make_env()``; the action mask of an
    action key ``(..., "action")`` is ``(..., "action_mask")`` when the observation has one."""
    import torch
    from torchrl.data import Categorical
    from torchrl.envs.utils import check_env_specs

    report = Report()
    env = make_env()
    check_env_specs(env, seed=seed)
    report.checkers.append("torchrl.envs.utils.check_env_specs")
    categorical = [key for key in env.action_keys if isinstance(env.full_action_spec[key], Categorical)
                   and not env.full_action_spec[key].dtype.is_floating_point]  # index actions (not a float Binary)

    def rollout(env, seed, try_bad=False):
        generator = torch.Generator().manual_seed(seed)
        env.set_seed(seed)
        td, out = env.reset(), []
        for _ in range(steps):
            td = _torchrl_action(env, td, generator)
            if try_bad:
                for key in categorical:
                    for bad in bad_actions(int(env.full_action_spec[key].n)):
                        if isinstance(bad, str):
                            continue  # a TensorDict holds no strings
                        value = torch.full_like(td[key], bad, dtype=torch.float32 if isinstance(
                            bad, (float, np.floating)) else torch.bool if isinstance(bad, bool) else torch.int64)
                        assert_refused(lambda v: env.step(td.clone().set(key, v)), value, f"torchrl {key}: ")
                        report.bad_actions_refused += 1
            stepped, td = env.step_and_maybe_reset(td)
            out.append(stepped)
            report.steps += 1
            report.episodes += int(stepped["next", "done"].any())
        return torch.stack(out)

    first = _same_seed_same_rollout(rollout, make_env, env, seed, equal=lambda a, b: bool((a == b).all()))
    env.set_seed(seed + 1)
    observed = list(env.observation_spec.keys(True, True))
    assert not seeds_differ or not (env.reset().select(*observed) == first[0].select(*observed)).all(), \
        f"seeds {seed} and {seed + 1} give the same first observation"
    env.close()
    return report


def _torchrl_action(env, td, generator):
    """A random action for every action key: uniform over the valid ones where the observation has
    the key's mask, else the spec's own random draw (with a generator from ``generator``)."""
    import torch
    from torchrl.data import Categorical

    for key in env.action_keys:
        spec = env.full_action_spec[key]
        mask_key = (key[:-1] + (MASK_KEY,)) if isinstance(key, tuple) else MASK_KEY
        if isinstance(spec, Categorical) and mask_key in td.keys(True, True):
            mask = td[mask_key].to(torch.float32)
            assert mask.shape[-1] == spec.n, f"{mask_key}: {mask.shape[-1]} entries for {spec.n} actions"
            assert ((mask == 0) | (mask == 1)).all() and (mask.sum(-1) > 0).all(), f"{mask_key}: no valid action"
            flat = torch.multinomial(mask.reshape(-1, spec.n), 1, generator=generator)
            td.set(key, flat.reshape(mask.shape[:-1]).to(spec.dtype))
        else:
            low = torch.randint(0, 2**31 - 1, (1,), generator=generator).item()
            with torch.random.fork_rng():
                torch.manual_seed(low)
                td.set(key, spec.rand())
    return td
