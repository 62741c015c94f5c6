"""Team decisions taken in turn (lags_rl.turns.TurnOrderedCategorical), against a plain Python
reference that walks the turns robot by robot."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from lags_rl.turns import TurnOrderedCategorical

K = 4  # candidates; actions 0..K-1, K stop, K + 1 continue


def reference_masks(actions, mask, points, step, radius):
    """The mask each robot chose under, one decision, by hand: turn t is robot (step + t) % N."""
    n = len(actions)
    masks = [row.copy() for row in mask]
    for t in range(n):
        robot = (step + t) % n
        a = actions[robot]
        if a >= K:
            continue
        target = points[robot][a]
        for later in range(t + 1, n):
            other = (step + later) % n
            kept = [masks[other][k] and np.abs(points[other][k] - target).max() > radius for k in range(K)]
            if any(kept):
                masks[other][:K] = kept
    return masks


def reference_log_prob(actions, logits, mask, points, step, radius):
    masks = reference_masks(actions, mask, points, step, radius)
    total = 0.0
    for robot, a in enumerate(actions):
        z = np.where(masks[robot], logits[robot], -np.inf)
        total += z[a] - np.log(np.exp(z - z.max()).sum()) - z.max()
    return total


def random_decision(rng, n, shared=True):
    logits = rng.normal(size=(n, K + 2))
    mask = rng.random((n, K + 2)) < 0.7
    mask[:, K] = True  # stop: always valid
    points = rng.integers(0, 12, size=(n, K, 2))
    if shared:  # the team's candidates: every robot's table holds the same cells
        points[:] = points[0]
    return logits, mask, points


@pytest.mark.parametrize("n", [1, 2, 3])
def test_the_joint_log_prob_is_the_reference_and_sums_to_one(n):
    rng = np.random.default_rng(n)
    for case in range(6):
        logits, mask, points = random_decision(rng, n, shared=case % 2 == 0)
        step, radius = int(rng.integers(10)), float(rng.integers(0, 4))
        dist = TurnOrderedCategorical(torch.tensor(logits)[None], torch.tensor(mask)[None], torch.tensor(points)[None],
                                      torch.tensor([[step]]), radius=radius)
        total = 0.0
        for actions in itertools.product(range(K + 2), repeat=n):
            expected = reference_log_prob(actions, logits, mask, points, step, radius)
            if not np.isfinite(expected):
                continue
            got = dist.log_prob(torch.tensor([actions]))[0].sum().item()
            assert got == pytest.approx(expected, abs=1e-9), (actions, step, radius)
            total += np.exp(expected)
        assert total == pytest.approx(1.0, abs=1e-9)


def test_sampled_teams_never_share_a_target_and_follow_the_log_prob():
    """Shared candidates, radius 0, as many candidates as robots: no two robots of a decision
    drive to the same cell; the joint actions' frequencies are exp(log_prob)."""
    rng = np.random.default_rng(0)
    n = 3
    logits, mask, points = random_decision(rng, n)
    mask[:] = True
    mask[:, K + 1] = False
    points[0] = np.arange(2 * K).reshape(K, 2)  # distinct cells
    points[:] = points[0]
    torch.manual_seed(0)
    draws = 20000
    dist = TurnOrderedCategorical(torch.tensor(logits).expand(draws, n, K + 2), torch.tensor(mask).expand(draws, -1, -1),
                                  torch.tensor(points).expand(draws, -1, -1, -1), torch.full((draws, 1), 1), radius=0)
    actions = dist.sample()
    for row in actions.tolist():
        chosen = [a for a in row if a < K]
        assert len(chosen) == len(set(chosen)), row
    joint, counts = np.unique(actions.numpy(), axis=0, return_counts=True)
    for row, count in zip(joint, counts):
        expected = np.exp(reference_log_prob(tuple(row), logits, mask, points, 1, 0))
        assert count / draws == pytest.approx(expected, abs=0.012), row


def test_the_order_rotates_with_the_team_decision():
    """Every robot prefers the same cell: at decision s robot s % N has the first turn and gets it."""
    n = 3
    logits = torch.zeros(1, n, K + 2)
    logits[..., 0] = 5.0
    mask = torch.ones(1, n, K + 2, dtype=torch.bool)
    points = torch.arange(2 * K).reshape(1, 1, K, 2).expand(1, n, K, 2)
    for step in range(7):
        mode = TurnOrderedCategorical(logits, mask, points, torch.tensor([[step]]), radius=0).mode[0]
        assert mode.tolist().index(0) == step % n
        assert sorted(mode.tolist()) == [0, 1, 2]  # the others take the next best cells


def test_a_robot_left_without_candidates_keeps_the_envs_mask():
    """Every candidate is within the radius of the first robot's choice: the second robot's mask
    is left as the env gave it (it may then share the target), rather than forcing a stop."""
    logits = torch.zeros(1, 2, K + 2)
    logits[0, 0, 1] = 4.0
    mask = torch.zeros(1, 2, K + 2, dtype=torch.bool)
    mask[..., :K] = mask[..., K] = True
    points = torch.zeros(1, 2, K, 2, dtype=torch.long)  # all in one cell
    dist = TurnOrderedCategorical(logits, mask, points, radius=1)
    actions = torch.tensor([[1, 1]])
    assert torch.equal(dist.masks_for(actions)[0, 1], mask[0, 1])
    assert torch.isfinite(dist.log_prob(actions)).all()
    # one cell farther than the radius is kept
    points[0, :, 3] = torch.tensor([0, 2])
    masks = TurnOrderedCategorical(logits, mask, points, radius=1).masks_for(actions)
    assert masks[0, 1, :K].tolist() == [False, False, False, True]


def test_the_entropy_is_that_of_the_conditionals_of_the_scored_actions():
    rng = np.random.default_rng(3)
    logits, mask, points = random_decision(rng, 3)
    dist = TurnOrderedCategorical(torch.tensor(logits)[None], torch.tensor(mask)[None], torch.tensor(points)[None],
                                  torch.tensor([[2]]), radius=2)
    actions = dist.sample()
    dist.log_prob(actions)
    masks = reference_masks(actions[0].tolist(), mask, points, 2, 2)
    for robot in range(3):
        z = np.where(masks[robot], logits[robot], -np.inf)
        p = np.exp(z - z.max())
        p /= p.sum()
        expected = -(p[p > 0] * np.log(p[p > 0])).sum()
        assert dist.entropy()[0, robot].item() == pytest.approx(expected, abs=1e-9)
