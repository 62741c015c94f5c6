"""The candidate pointer's critic settings (model.privileged_area, model.critic_hidden,
model.critic_detached, loss.critic_warmup_frames): the true area still to explore reaches the
value and never the actor, an MLP value, an embedding the value loss does not train, a warm-up
that moves the critic only, and the checks of the settings."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from kit import first_batch
from lags_rl.checkpoint import CheckpointError
from lags_rl.config import ConfigError, load_config
from lags_rl.learner import build_learner, update
from lags_rl.models import AREA_SCALE, RobotValue, TeamValue
from lags_rl.team_env import GROUP, team_key
from lags_rl.train import train


def critic_overrides(tmp_path, test_maps_dir) -> list[str]:
    return [f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.image_size=[60, 80]", "env.max_steps=20",
            "env.reward=path", "model.kind=candidate", "model.hidden=32", "model.privileged_critic=true",
            "collector.frames_per_batch=32", "collector.workers=1", "optim.total_frames=64",
            f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=critic", "logger.eval_every=0",
            "logger.image_every=0"]


def parameters(module) -> dict[str, torch.Tensor]:
    return {name: p.detach().clone() for name, p in module.named_parameters()}


def changed(before: dict[str, torch.Tensor], module) -> set[str]:
    return {name for name, p in module.named_parameters() if not torch.equal(before[name], p.detach())}


@pytest.mark.parametrize("team", [[], ["env.robots=2", "model.centralised_critic=true", "env.reward=team"]],
                         ids=["one robot", "a team's centralised critic"])
def test_the_value_reads_the_unexplored_area_and_the_actor_never_does(tmp_path, test_maps_dir, team):
    """V = w . [embedding, e, u / 1000] + b: moving the unexplored cells u by 500 moves every
    robot's value by exactly w_u / 2 and leaves the actor's logits as they were."""
    config = load_config(None, critic_overrides(tmp_path, test_maps_dir) + ["model.privileged_area=true"] + team)
    learner = build_learner(config)
    critic, policy = learner.agent.get_value_operator(), learner.agent.get_policy_operator()
    head = next(m for m in learner.agent.modules() if isinstance(m, (RobotValue, TeamValue)))
    td = first_batch(config)[0]
    area_key = team_key("observation", "unexplored_cells")
    assert td.get(area_key).min() > 0  # the env fills it: a start sees only part of the map
    values, logits = [], []
    with torch.no_grad():
        for cells in (1000.0, 1500.0):
            probe = td.clone()
            probe.set(area_key, torch.full_like(probe.get(area_key), cells))
            values.append(critic(probe.clone()).get(team_key("state_value")))
            logits.append(policy(probe.clone()).get(team_key("logits")))
    assert torch.equal(logits[0], logits[1])
    weight_u = head.linear.weight[0, -1].item()
    assert weight_u != 0
    assert torch.allclose(values[1] - values[0], torch.full_like(values[0], 500.0 / AREA_SCALE * weight_u),
                          rtol=1e-4, atol=1e-6)


def test_a_detached_mlp_critic_warms_up_without_moving_the_actor(tmp_path, test_maps_dir):
    """During loss.critic_warmup_frames only the critic's term is applied: with a detached
    embedding the actor (encoder and head) is bit for bit unchanged and the MLP value moved;
    without the detach the value loss trains the shared encoder but still not the head; after
    the warm-up the actor learns."""
    config = load_config(None, critic_overrides(tmp_path, test_maps_dir) + [
        "model.privileged_area=true", "model.critic_hidden=16", "model.critic_detached=true",
        "loss.critic_warmup_frames=32"])
    batch = first_batch(config)
    learner = build_learner(config)
    actor, critic = learner.agent.get_policy_operator(), learner.agent.get_value_operator()
    head = next(m for m in learner.agent.modules() if isinstance(m, RobotValue))
    assert head.layer_name == "mlp" and len([m for m in head.mlp if isinstance(m, torch.nn.Linear)]) == 3
    actor_before, critic_before = parameters(actor), parameters(critic)
    stats = update(learner, batch.clone(), config.loss.max_grad_norm, frames=0)
    assert changed(actor_before, actor) == set()
    assert changed(critic_before, critic) == {name for name in critic_before if "mlp" in name}
    assert stats["loss_total"] == pytest.approx(stats["loss_critic"])

    attached = dataclasses.replace(config, model=dataclasses.replace(config.model, critic_detached=False))
    learner = build_learner(attached)
    actor = learner.agent.get_policy_operator()
    actor_before = parameters(actor)
    update(learner, batch.clone(), config.loss.max_grad_norm, frames=0)
    moved = changed(actor_before, actor)
    assert moved and all(name.startswith("module.0.") for name in moved)  # the encoder, never the head

    update(learner, batch.clone(), config.loss.max_grad_norm, frames=32)  # warm-up over
    assert any(not name.startswith("module.0.") for name in changed(actor_before, actor))


def test_a_resume_that_changes_the_critic_names_the_setting(tmp_path, test_maps_dir):
    config = load_config(None, critic_overrides(tmp_path, test_maps_dir) + ["model.critic_hidden=16"])
    assert train(config, progress=False)["status"] == "finished"
    checkpoint = str(tmp_path / "runs" / "critic" / "checkpoint.pt")
    linear = dataclasses.replace(config, model=dataclasses.replace(config.model, critic_hidden=0),
                                 optim=dataclasses.replace(config.optim, total_frames=96))
    with pytest.raises(CheckpointError, match="model.critic_hidden=0"):
        train(linear, resume=checkpoint, progress=False)


@pytest.mark.parametrize("overrides, message", [
    (["model.kind=candidate", "model.privileged_area=true"], "model.privileged_area: needs model.privileged_critic"),
    (["model.critic_hidden=-1"], "model.critic_hidden: must be >= 0"),
    (["model.critic_hidden=64"], "model.critic_hidden: needs model.kind=candidate"),
    (["model.critic_detached=true"], "model.critic_detached: needs model.kind=candidate"),
    (["loss.critic_warmup_frames=-5"], "loss.critic_warmup_frames: must be >= 0"),
])
def test_the_critic_settings_are_checked_when_read(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides)
