"""PPO's named maths against hand-computed values: GAE with truncation bootstrapping, and the clipped loss."""

from __future__ import annotations

import math

import pytest
import torch

from rl.ppo import compute_gae, explained_variance, ppo_loss


def test_gae_matches_hand_computation_without_episode_end() -> None:
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    values = torch.tensor([[0.5], [1.0], [1.5]])
    next_values = torch.tensor([[1.0], [1.5], [2.0]])
    none = torch.zeros(3, 1, dtype=torch.bool)
    adv, ret = compute_gae(rewards, values, next_values, none, none, gamma=0.9, gae_lambda=0.8)
    d2 = 3 + 0.9 * 2.0 - 1.5
    d1 = 2 + 0.9 * 1.5 - 1.0
    d0 = 1 + 0.9 * 1.0 - 0.5
    a2 = d2
    a1 = d1 + 0.72 * a2
    a0 = d0 + 0.72 * a1
    assert adv.squeeze(1).tolist() == pytest.approx([a0, a1, a2])
    assert ret.squeeze(1).tolist() == pytest.approx([a0 + 0.5, a1 + 1.0, a2 + 1.5])


def test_gae_bootstraps_true_final_value_at_truncation_but_not_at_termination() -> None:
    # Two envs, two steps. Step 0 ends both episodes: env 0 by a time limit, env 1 by a termination.
    rewards = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    values = torch.tensor([[2.0, 2.0], [3.0, 3.0]])
    # next_values[0] is V(final observation) = 10 for both (not V of the reset observation, 3).
    next_values = torch.tensor([[10.0, 10.0], [4.0, 4.0]])
    terminated = torch.tensor([[False, True], [False, False]])
    ended = torch.tensor([[True, True], [False, False]])
    gamma, lam = 0.5, 0.9
    adv, _ = compute_gae(rewards, values, next_values, terminated, ended, gamma=gamma, gae_lambda=lam)
    # Step 1 (no end): delta = 1 + 0.5*4 - 3 = 0.
    assert adv[1].tolist() == pytest.approx([0.0, 0.0])
    # Truncated env 0: bootstrap from the final observation, no trace from the next episode.
    assert adv[0, 0].item() == pytest.approx(1 + gamma * 10.0 - 2.0)
    # Terminated env 1: no bootstrap at all.
    assert adv[0, 1].item() == pytest.approx(1 - 2.0)


def test_gae_trace_is_cut_at_episode_end() -> None:
    rewards = torch.tensor([[0.0], [5.0]])
    values = torch.zeros(2, 1)
    next_values = torch.zeros(2, 1)
    ended = torch.tensor([[True], [False]])
    adv, _ = compute_gae(rewards, values, next_values, ended, ended, gamma=0.99, gae_lambda=0.95)
    assert adv[0].item() == 0.0  # the 5 of the next episode does not leak back
    assert adv[1].item() == 5.0


def _loss(clip_vloss: bool):
    old_logprob = torch.tensor([0.0, 0.0, 0.0, 0.0])
    new_logprob = torch.log(torch.tensor([1.5, 0.5, 1.1, 0.9]))  # ratios
    advantages = torch.tensor([1.0, 1.0, -1.0, -1.0])
    new_values = torch.tensor([1.0, 2.0, 0.0, 3.0])
    old_values = torch.tensor([0.0, 2.0, 0.0, 2.5])
    returns = torch.tensor([2.0, 2.0, 1.0, 3.0])
    entropy = torch.tensor([0.5, 0.5, 1.0, 1.0])
    return ppo_loss(
        new_logprob,
        old_logprob,
        advantages,
        new_values,
        old_values,
        returns,
        entropy,
        clip_coef=0.2,
        clip_vloss=clip_vloss,
        vf_coef=0.5,
        ent_coef=0.01,
    )


def test_ppo_loss_on_a_hand_made_batch() -> None:
    terms = _loss(clip_vloss=False)
    # Per sample: max(-A r, -A clip(r, 0.8, 1.2)).
    # r=1.5,A=1: max(-1.5, -1.2) = -1.2; r=0.5,A=1: max(-0.5, -0.8) = -0.5;
    # r=1.1,A=-1: max(1.1, 1.1) = 1.1;   r=0.9,A=-1: max(0.9, 0.9) = 0.9.
    policy = (-1.2 - 0.5 + 1.1 + 0.9) / 4
    value = 0.5 * (1.0 + 0.0 + 1.0 + 0.0) / 4
    entropy = 0.75
    assert terms.policy_loss.item() == pytest.approx(policy)
    assert terms.value_loss.item() == pytest.approx(value)
    assert terms.entropy.item() == pytest.approx(entropy)
    assert terms.loss.item() == pytest.approx(policy + 0.5 * value - 0.01 * entropy)
    ratios = [1.5, 0.5, 1.1, 0.9]
    kl = sum((r - 1) - math.log(r) for r in ratios) / 4
    assert terms.approx_kl.item() == pytest.approx(kl, rel=1e-5)
    assert terms.clip_fraction.item() == pytest.approx(0.5)  # 1.5 and 0.5 lie outside [0.8, 1.2]


def test_ppo_value_clipping_takes_the_pessimistic_error() -> None:
    terms = _loss(clip_vloss=True)
    # V_clipped = V_old + clip(V - V_old, ±0.2): [0.2, 2.0, 0.0, 2.7]; errors vs returns:
    # unclipped² [1, 0, 1, 0], clipped² [3.24, 0, 1, 0.09] -> max [3.24, 0, 1, 0.09].
    assert terms.value_loss.item() == pytest.approx(0.5 * (3.24 + 0 + 1 + 0.09) / 4)


def test_policy_gradient_is_zero_for_clipped_samples() -> None:
    new_logprob = torch.log(torch.tensor([1.5])).requires_grad_(True)
    terms = ppo_loss(
        new_logprob,
        torch.zeros(1),
        torch.ones(1),
        torch.zeros(1),
        torch.zeros(1),
        torch.zeros(1),
        torch.zeros(1),
        clip_coef=0.2,
        clip_vloss=False,
        vf_coef=0.0,
        ent_coef=0.0,
    )
    terms.loss.backward()
    assert new_logprob.grad is not None
    assert new_logprob.grad.item() == 0.0


def test_explained_variance() -> None:
    target = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(target, target) == pytest.approx(1.0)
    assert explained_variance(torch.full((4,), 2.5), target) == pytest.approx(0.0)
    assert math.isnan(explained_variance(target, torch.ones(4)))
