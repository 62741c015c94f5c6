"""A vote of candidate-pointer policies (``pointer:ensemble=A.pt+B.pt``): the mixture's action
probabilities against the members' softmax averaged by hand, its mode, an ensemble of a policy
with itself driving that policy's episode, and the one-line refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import InteractionType, set_interaction_type

from envs import load_map
from envs.task import EMBEDDED_MAPS
from lags_rl.checkpoint import CheckpointError
from lags_rl.ensemble import mixture_policy
from lags_rl.evaluation.specs import parse_method_spec
from lags_rl.methods import EpisodeSettings, make_method
from lags_rl.methods.lags import SHIPPED
from lags_rl.team_env import make_team_env, team_key

PPO, ATTENTION = str(SHIPPED / "lags_pointer_ppo.pt"), str(SHIPPED / "lags_pointer_attention.pt")
MAP = EMBEDDED_MAPS / "test" / "gen_60x80_s1_0.png"


def loaded(checkpoint: str, **options):
    method = make_method("pointer", checkpoint=checkpoint, **options)
    method.load()
    return method


def test_the_mixture_gives_each_action_the_members_mean_probability_and_its_mode_acts():
    grid_map = load_map(MAP)
    first, second = loaded(PPO), loaded(ATTENTION)
    both = loaded(PPO, ensemble=ATTENTION)
    config = first.task_config(grid_map, [grid_map.random_start(np.random.default_rng(0))], EpisodeSettings())
    env = make_team_env(grid_map, config, seed=0)
    td = env.reset()
    with torch.no_grad(), set_interaction_type(InteractionType.MODE):
        for _ in range(6):  # a few decisions, so the mask and the candidates vary
            valid = td.get(team_key("action_mask")).bool()
            by_hand = sum(torch.softmax(m._policy(td.clone()).get(team_key("logits")).masked_fill(~valid, -torch.inf), -1)
                          for m in (first, second)) / 2
            out = both._policy(td.clone())
            mixture = torch.softmax(out.get(team_key("logits")).masked_fill(~valid, -torch.inf), -1)
            torch.testing.assert_close(mixture, by_hand, rtol=1e-5, atol=1e-6)
            assert torch.equal(out.get(team_key("action")), by_hand.argmax(-1))
            td.set(team_key("action"), out.get(team_key("action")))
            td = env.step(td)
            if bool(td.get(("next", "done")).any()):
                break
            td = td.get("next")
    env.close()
    assert mixture_policy([first._policy]) is first._policy


def test_an_ensemble_of_a_policy_with_itself_drives_its_episode():
    grid_map = load_map(MAP)
    settings = EpisodeSettings(max_steps=30)
    start = grid_map.random_start(np.random.default_rng(1))
    alone = loaded(ATTENTION, learned_stop=False).run(grid_map, [start], settings, np.random.default_rng(0))
    twice = loaded(ATTENTION, learned_stop=False, ensemble=ATTENTION).run(grid_map, [start], settings,
                                                                          np.random.default_rng(0))
    assert (twice.steps, twice.path_length, twice.explored_rate) == (alone.steps, alone.path_length, alone.explored_rate)
    other = loaded(ATTENTION, learned_stop=False, ensemble=PPO).run(grid_map, [start], settings, np.random.default_rng(0))
    assert other.explored_rate > 0.5


def test_an_ensemble_member_must_read_the_same_observation_and_exist():
    with pytest.raises(CheckpointError, match=r"lags_pointer\.pt: pointer: ensemble: its env\.candidate_source differs from"):
        loaded(PPO, ensemble=str(SHIPPED / "lags_pointer.pt"))  # frontier candidates, the others lattice
    with pytest.raises(CheckpointError, match="env.robots"):
        loaded(PPO, ensemble=str(SHIPPED / "multi_robot_team_attention.pt"))  # a team's, choosing in turn
    with pytest.raises(CheckpointError, match="nowhere.pt: no such checkpoint"):
        loaded(PPO, ensemble=f"{ATTENTION}+nowhere.pt")
    assert parse_method_spec(f"pointer:ensemble={ATTENTION}+{PPO}:learned_stop=false") == \
        ("pointer", {"ensemble": f"{ATTENTION}+{PPO}", "learned_stop": False})


def test_a_team_ensemble_of_a_policy_with_itself_drives_its_episode_in_turn():
    """The team's turn order masks the mixture's logits robot by robot: two votes of one team
    policy drive that policy's team episode."""
    grid_map = load_map(MAP)
    team = str(SHIPPED / "multi_robot_team_to_rho.pt")
    settings = EpisodeSettings(max_steps=20)
    starts = [(int(r), int(c)) for r, c in (grid_map.random_start(np.random.default_rng(s)) for s in (3, 4))]
    alone = loaded(team, learned_stop=False).run(grid_map, starts, settings, np.random.default_rng(0))
    twice = loaded(team, learned_stop=False, ensemble=team).run(grid_map, starts, settings, np.random.default_rng(0))
    assert alone.robots == 2 and alone.steps > 1
    assert (twice.steps, twice.makespan, twice.robot_path_lengths) == (alone.steps, alone.makespan, alone.robot_path_lengths)
