"""The learner runs the shared trunk once per step (lags_rl.loss.with_trunk) and the losses hold the
heads only: the loss terms and every parameter's gradient must equal torchrl's own loss over the
two operators (each running the trunk), for the LSTM (omega, stop) network, the candidate
pointer's A2C and its PPO; the teacher's cloning term the same through the head as through the
whole actor; and a batch that skipped the trunk is refused instead of training the heads alone."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torchrl.objectives import A2CLoss, ClipPPOLoss

from kit import first_batch, write_training_maps
from lags_rl.config import load_config
from lags_rl.learner import build_learner
from lags_rl.loss import CompositeA2CLoss, with_trunk

TERMS = ("loss_objective", "loss_critic", "loss_entropy")


def pointer_config(tmp_path, test_maps_dir, *extra):
    return load_config(None, [
        f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.image_size=[60, 80]", "env.max_steps=20",
        "env.reward=path", "model.kind=candidate", "model.hidden=32", "collector.frames_per_batch=32",
        "collector.workers=1", "optim.total_frames=64", f"logger.log_dir={tmp_path / 'runs'}",
        "logger.eval_every=0", "logger.image_every=0", *extra])


def lstm_config(tmp_path):
    write_training_maps(tmp_path)
    return load_config(None, [
        f"maps=[{tmp_path / 'maps'}]", "env.image_size=[40, 40]", "env.max_steps=12", "env.sensor_radius=6",
        "env.sensor_beams=120", "env.max_candidates=6", "model.hidden=32", "collector.frames_per_batch=16",
        "collector.workers=1", "optim.total_frames=32", f"logger.log_dir={tmp_path / 'runs'}",
        "logger.eval_every=0", "logger.image_every=0"])


def two_operator_loss(learner, config):
    """torchrl's way, for reference: the same loss class over the whole actor and value operators."""
    agent, settings = learner.agent, config.loss
    common = dict(entropy_coeff=settings.entropy_coeff, critic_coeff=settings.critic_coeff, loss_critic_type="l2")
    actor, critic = agent.get_policy_operator(), agent.get_value_operator()
    if settings.algorithm == "ppo":
        loss = ClipPPOLoss(actor, critic, clip_epsilon=settings.clip_epsilon, normalize_advantage=False, **common)
    elif config.model.kind == "candidate":
        loss = A2CLoss(actor, critic, **common)
    else:
        loss = CompositeA2CLoss(actor, critic, omega_matters_key=learner.loss.omega_matters_key, **common)
    loss.set_keys(**dataclasses.asdict(learner.loss.tensor_keys))
    return loss


def terms_and_gradients(agent, loss, batch):
    agent.zero_grad(set_to_none=True)
    out = loss(batch)
    sum(out[name] for name in TERMS).backward()
    return ({name: out[name].detach() for name in TERMS},
            {name: p.grad.clone() for name, p in agent.named_parameters() if p.grad is not None})


@pytest.mark.parametrize("kind", ["lstm", "pointer", "pointer_ppo"])
def test_one_trunk_pass_gives_the_terms_and_gradients_of_two_operators(kind, tmp_path, test_maps_dir):
    config = {"lstm": lambda: lstm_config(tmp_path),
              "pointer": lambda: pointer_config(tmp_path, test_maps_dir),
              "pointer_ppo": lambda: pointer_config(tmp_path, test_maps_dir, "loss.algorithm=ppo")}[kind]()
    batch = first_batch(config)
    learner = build_learner(config)
    with torch.no_grad():
        learner.advantage(batch)
    once, once_grads = terms_and_gradients(learner.agent, learner.loss, with_trunk(learner.agent, batch)[0])
    twice, twice_grads = terms_and_gradients(learner.agent, two_operator_loss(learner, config), batch.clone())
    for name in TERMS:
        torch.testing.assert_close(once[name], twice[name], rtol=1e-5, atol=1e-6)
    assert once_grads.keys() == twice_grads.keys()
    trunk = [name for name, _ in learner.agent.module[0].named_parameters()]
    assert trunk and all(f"module.0.{name}" in once_grads for name in trunk)  # the encoder learns from the loss
    for name, grad in twice_grads.items():
        torch.testing.assert_close(once_grads[name], grad, rtol=1e-4, atol=1e-6)
    assert any(once_grads[f"module.0.{name}"].abs().sum() > 0 for name in trunk)


def test_the_cloning_term_through_the_head_equals_it_through_the_whole_actor(tmp_path, test_maps_dir):
    config = pointer_config(tmp_path, test_maps_dir, "teacher.rule=lags-fixed", "teacher.imitation_frames=64")
    batch = first_batch(config)
    learner = build_learner(config)
    labelled = learner.teacher.label(batch)
    embedded, through_head = with_trunk(learner.agent, batch, labelled)
    head_ce, head_agreement = learner.teacher.cross_entropy(through_head, embedded=True)
    whole_ce, whole_agreement = learner.teacher.cross_entropy(labelled)
    torch.testing.assert_close(head_ce, whole_ce)
    assert head_agreement == whole_agreement
    learner.agent.zero_grad(set_to_none=True)
    head_ce.backward()
    encoder = learner.agent.module[0]
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


def test_a_batch_that_skipped_the_trunk_is_refused(tmp_path, test_maps_dir):
    config = pointer_config(tmp_path, test_maps_dir)
    batch = first_batch(config)
    learner = build_learner(config)
    with torch.no_grad():
        learner.advantage(batch)
    with pytest.raises(ValueError, match="with_trunk"):  # the collector's embedding has no gradient
        learner.loss(batch)
    with torch.no_grad():  # no gradient wanted: the stored embedding is the current weights' anyway
        learner.loss(batch)
