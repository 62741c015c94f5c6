"""PPO for the candidate pointer (loss.algorithm=ppo, lags_rl.loss.ppo_objective): the clipped
surrogate against one computed by hand from the policy's log-probabilities, the minibatches of
an update (every decision once per pass, the teacher's labels on the same rows), an update's
steps, a training run from the command line, and the config's checks."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from kit import first_batch
from lags_rl.config import ConfigError, load_config
from lags_rl.learner import build_learner, minibatches, update
from lags_rl.loss import with_trunk
from lags_rl.team_env import GROUP
from lags_rl.train import main


def ppo_overrides(tmp_path, test_maps_dir) -> list[str]:
    return [f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.image_size=[60, 80]", "env.max_steps=20",
            "env.reward=path", "model.kind=candidate", "model.hidden=32", "collector.frames_per_batch=32",
            "collector.workers=1", "optim.total_frames=64", "loss.algorithm=ppo", "loss.ppo_epochs=2",
            "loss.ppo_minibatches=4", f"logger.log_dir={tmp_path / 'runs'}", "logger.run_name=ppo",
            "logger.eval_every=0", "logger.image_every=0"]


@pytest.fixture()
def ppo_config(tmp_path, test_maps_dir):
    return load_config(None, ppo_overrides(tmp_path, test_maps_dir))


def test_the_objective_is_the_clipped_surrogate_of_the_group_s_ratios(ppo_config):
    batch = first_batch(ppo_config)
    learner = build_learner(ppo_config)
    with torch.no_grad():
        learner.advantage(batch)
        log_prob = learner.agent.get_policy_operator().get_dist(batch.clone()).log_prob(batch.get((GROUP, "action")))
    shift = torch.linspace(-0.6, 0.6, log_prob.numel()).reshape(log_prob.shape)  # ratios e^-0.6 .. e^0.6
    batch.set((GROUP, "action_log_prob"), log_prob - shift)  # as if an older policy had collected it
    out = learner.loss(with_trunk(learner.agent, batch)[0])
    ratio = shift.exp()
    advantage = batch.get((GROUP, "advantage"))[..., 0]
    eps = ppo_config.loss.clip_epsilon
    surrogate = torch.minimum(ratio * advantage, ratio.clamp(1 - eps, 1 + eps) * advantage)
    assert out["loss_objective"].item() == pytest.approx(-surrogate.mean().item(), rel=1e-5, abs=1e-6)
    clipped = ((ratio - 1).abs() > eps).float().mean().item()
    assert out["clip_fraction"].item() == pytest.approx(clipped, abs=1e-6)
    value = learner.agent.get_value_operator()(batch.clone()).get((GROUP, "state_value"))
    target = batch.get((GROUP, "value_target"))
    expected_critic = ppo_config.loss.critic_coeff * ((value - target) ** 2).mean()
    assert out["loss_critic"].item() == pytest.approx(expected_critic.item(), rel=1e-5)


def test_each_pass_visits_every_decision_once_with_its_own_teacher_label():
    batch = TensorDict({"row": torch.arange(24).reshape(2, 12)}, batch_size=[2, 12])  # [workers, T]
    labelled = TensorDict({"row": torch.arange(24)}, batch_size=[24])  # the teacher labels the flat batch
    parts = list(minibatches(batch, labelled, 3, 5))
    assert len(parts) == 15
    for epoch in range(3):
        rows = [part["row"] for part, _ in parts[5 * epoch: 5 * epoch + 5]]
        assert sorted(torch.cat(rows).tolist()) == list(range(24))
        assert max(len(r) for r in rows) - min(len(r) for r in rows) <= 1
    assert all(torch.equal(part["row"], labels["row"]) for part, labels in parts)
    assert [p["row"].tolist() for p, _ in parts[:5]] != [p["row"].tolist() for p, _ in parts[5:10]]  # reshuffled
    (whole, same), = minibatches(batch, labelled, 1, 1)  # A2C: the batch itself, as collected
    assert whole is batch and same is labelled


TEAM = ["env.robots=2", "model.turn_order=true", "model.centralised_critic=true", "env.reward=team"]


@pytest.mark.parametrize("team", [[], TEAM], ids=["one robot", "a team of two"])
def test_an_update_takes_a_step_per_minibatch_and_reports_torchrl_s_diagnostics(tmp_path, test_maps_dir, team):
    ppo_config = load_config(None, ppo_overrides(tmp_path, test_maps_dir) + team)
    batch = first_batch(ppo_config)
    learner = build_learner(ppo_config)
    stats = update(learner, batch, ppo_config.loss.max_grad_norm)
    steps = {int(state["step"]) for state in learner.optimizer.state.values()}
    assert steps == {ppo_config.loss.ppo_epochs * ppo_config.loss.ppo_minibatches}
    assert learner.scheduler.last_epoch == 1  # the rate decays per batch, as with A2C
    assert {"loss_objective", "loss_critic", "loss_entropy", "clip_fraction", "kl_approx", "ESS"} <= set(stats)
    assert 0.0 <= stats["clip_fraction"] <= 1.0


def test_a_ppo_run_trains_from_the_command_line(tmp_path, test_maps_dir):
    assert main(["--quiet", *ppo_overrides(tmp_path, test_maps_dir)]) == 0
    assert (tmp_path / "runs" / "ppo" / "checkpoint.pt").is_file()


@pytest.mark.parametrize("overrides, message", [
    (["loss.algorithm=trpo"], "loss.algorithm: must be one of a2c, ppo"),
    (["loss.algorithm=ppo"], "loss.algorithm: ppo trains the candidate pointer"),
    (["loss.algorithm=ppo", "model.kind=candidate", "loss.ppo_minibatches=64", "collector.frames_per_batch=32"],
     "loss.ppo_minibatches: 64 minibatches"),
    (["loss.clip_epsilon=1.5"], "loss.clip_epsilon: must be in"),
    (["loss.ppo_epochs=0"], "loss.ppo_epochs: must be >= 1"),
])
def test_the_settings_are_checked_when_read(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides)
