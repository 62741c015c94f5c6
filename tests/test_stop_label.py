"""The candidate pointer's privileged stop label (loss.stop_label_coef, lags_rl.loss.StopLabel):
the term against a brute-force binary cross-entropy, and its pull on p(stop) in an update."""

from __future__ import annotations

import itertools
import types

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import MaskedCategorical

from kit import first_batch
from lags_rl.config import ConfigError, load_config
from lags_rl.learner import build_learner, update
from lags_rl.loss import StopLabel
from lags_rl.team_env import GROUP

K = 3  # candidates; then stop (slot K) and continue


def table(seed: int) -> tuple[torch.Tensor, torch.Tensor, TensorDict]:
    generator = torch.Generator().manual_seed(seed)
    logits = 3.0 * torch.randn(6, 2, K + 2, generator=generator)
    mask = torch.rand(6, 2, K + 2, generator=generator) > 0.4
    mask[..., K] = True  # stop is always valid
    mask[0, 0] = False
    mask[0, 0, K] = True  # stop alone: left out
    explored = torch.rand(6, 2, 1, generator=generator) * 0.2 + 0.85  # both sides of rho = 0.95
    data = TensorDict({GROUP: {"action_mask": mask, "observation": {"explored_rate": explored}}}, batch_size=[6])
    return logits, mask, data


def brute_force(logits: torch.Tensor, mask: torch.Tensor, explored: torch.Tensor, rho: float) -> float:
    total, n = 0.0, 0
    for index in itertools.product(*map(range, logits.shape[:-1])):
        valid = mask[index]
        if valid.sum() == 1:  # stop alone: no choice, left out
            continue
        p = torch.exp(logits[index][valid].double()) / torch.exp(logits[index][valid].double()).sum()
        p_stop = float(p[int(valid[:K].sum())])  # the stop slot among the valid ones
        stop = bool(explored[index][0] > rho)
        total -= float(torch.log(torch.tensor(p_stop if stop else 1.0 - p_stop)))
        n += 1
    return total / n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_term_is_the_binary_cross_entropy_of_p_stop_against_the_explored_rate_passing_rho(seed):
    logits, mask, data = table(seed)
    expected = brute_force(logits, mask, data.get((GROUP, "observation", "explored_rate")), 0.95)
    label = StopLabel(coef=2.0, rho=0.95, stop_slot=K, group=GROUP)
    masked, _ = label(MaskedCategorical(logits=logits, mask=mask), data)  # torchrl's masked logits
    raw, accuracy = label(types.SimpleNamespace(logits=logits), data)  # a team's raw logits, masked here
    assert masked.item() == pytest.approx(expected, rel=1e-5) and raw.item() == pytest.approx(expected, rel=1e-5)
    p = torch.softmax(logits.masked_fill(~mask, -torch.inf), -1)[..., K]
    stop = data.get((GROUP, "observation", "explored_rate"))[..., 0] > 0.95
    choice = mask.sum(-1) > 1
    assert accuracy.item() == pytest.approx(((p > 0.5) == stop)[choice].float().mean().item())


@pytest.fixture()
def label_config(tmp_path, test_maps_dir):
    return load_config(None, [
        f"maps=[{test_maps_dir / 'gen_60x80_s1_0.png'}]", "env.image_size=[60, 80]", "env.max_steps=20",
        "env.reward=path", "model.kind=candidate", "model.hidden=32", "model.privileged_critic=true",
        "collector.frames_per_batch=32", "collector.workers=1", "optim.total_frames=96", "optim.lr=1e-2",
        "loss.stop_label_coef=20", f"logger.log_dir={tmp_path / 'runs'}", "logger.eval_every=0", "logger.image_every=0",
    ])


def mean_p_stop(learner, batch) -> float:
    with torch.no_grad():
        out = learner.agent.get_policy_operator()(batch.clone())
    logits = out.get((GROUP, "logits")).masked_fill(~out.get((GROUP, "action_mask")).bool(), -torch.inf)
    return float(torch.softmax(logits, -1)[..., learner.loss.stop_label.stop_slot].mean())


def test_updates_pull_p_stop_toward_the_label(label_config):
    batch = first_batch(label_config)
    after = {}
    for finished in (True, False):
        data = batch.clone()
        key = (GROUP, "observation", "explored_rate")
        data.set(key, torch.full_like(data.get(key), 1.0 if finished else 0.5))
        learner = build_learner(label_config)  # the same seed: the same initial weights
        before = mean_p_stop(learner, data)
        for _ in range(10):
            stats = update(learner, data.clone(), 40.0)
        assert stats["loss_stop_label"] > 0 and 0.0 <= stats["stop_label_accuracy"] <= 1.0
        after[finished] = mean_p_stop(learner, data)
    assert after[True] > 2 * before and after[False] < before


@pytest.mark.parametrize("overrides, message", [
    (["loss.stop_label_coef=1"], "loss.stop_label_coef: only model.kind=candidate has a stop slot"),
    (["loss.stop_label_coef=-1", "model.kind=candidate"], "loss.stop_label_coef: must be >= 0"),
])
def test_the_setting_is_checked_when_read(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, overrides)
