"""SAC's maths against hand-computed values: critic targets, the ensemble subset min, losses, alpha, Polyak."""

from __future__ import annotations

import math

import pytest
import torch

from rl.config import SACConfig
from rl.sac import (
    SACAgent,
    clamp_log_alpha,
    discrete_sac_actor_loss,
    discrete_sac_critic_target,
    draw_critics,
    polyak_update,
    sac_actor_loss,
    sac_alpha_loss,
    sac_critic_loss,
    sac_critic_target,
    stop_bootstrap_flag,
    update_alpha,
)


def test_stop_flag_per_bootstrap_mode() -> None:
    terminated = torch.tensor([True, False, False])
    truncated = torch.tensor([False, True, False])
    assert stop_bootstrap_flag(terminated, truncated, "truncated").tolist() == [1.0, 0.0, 0.0]
    assert stop_bootstrap_flag(terminated, truncated, "never").tolist() == [1.0, 1.0, 0.0]
    assert stop_bootstrap_flag(terminated, truncated, "always").tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="bootstrap_at_done"):
        stop_bootstrap_flag(terminated, truncated, "sometimes")


def test_critic_target_cuts_bootstrap_at_termination_not_truncation() -> None:
    # Three transitions: a termination, a time-limit truncation, an ordinary step.
    terminated = torch.tensor([True, False, False])
    truncated = torch.tensor([False, True, False])
    stop = stop_bootstrap_flag(terminated, truncated, "truncated")
    rewards = torch.tensor([1.0, 2.0, -0.5])
    next_q = torch.tensor([[10.0, 4.0, 3.0], [8.0, 6.0, 5.0]])  # two target critics
    next_log_prob = torch.tensor([0.5, -1.0, 2.0])
    target = sac_critic_target(rewards, stop, next_q, next_log_prob, alpha=0.2, gamma=0.9)
    # By hand: min over critics, minus alpha*logp, discounted, cut only for the terminated one.
    expected = [
        1.0,
        2.0 + 0.9 * (4.0 - 0.2 * -1.0),
        -0.5 + 0.9 * (3.0 - 0.2 * 2.0),
    ]
    assert target.tolist() == pytest.approx(expected)


def test_discrete_target_is_expectation_over_actions() -> None:
    rewards = torch.tensor([1.0])
    stop = torch.tensor([0.0])
    next_q = torch.tensor([[[2.0, 4.0]], [[3.0, 1.0]]])  # [2 critics, 1 sample, 2 actions]
    probs = torch.tensor([[0.25, 0.75]])
    log_probs = probs.log()
    target = discrete_sac_critic_target(rewards, stop, next_q, probs, log_probs, alpha=0.5, gamma=0.99)
    soft = 0.25 * (2.0 - 0.5 * math.log(0.25)) + 0.75 * (1.0 - 0.5 * math.log(0.75))
    assert target.item() == pytest.approx(1.0 + 0.99 * soft)


def test_draw_critics_is_a_uniform_subset_without_repeats() -> None:
    assert draw_critics(2, 2) is None  # all critics: no draw needed
    generator = torch.Generator().manual_seed(0)
    counts = torch.zeros(5)
    for _ in range(2000):
        members = draw_critics(5, 2, generator)
        assert members is not None
        assert members.numel() == 2
        assert members[0] != members[1]
        counts[members] += 1
    # Each of the 5 critics is in the subset 2/5 of the time.
    assert (counts / 2000).tolist() == pytest.approx([0.4] * 5, abs=0.05)
    with pytest.raises(ValueError, match="min_q"):
        draw_critics(2, 3)


def test_target_uses_min_over_the_drawn_subset_only() -> None:
    cfg = SACConfig(num_q=4, min_q=2, hidden_sizes=[8], q_layer_norm=False)
    agent = SACAgent(cfg, obs_dim=3, action_dim=2, discrete=False, device=torch.device("cpu"))
    x = torch.randn(6, 5)
    members = torch.tensor([3, 1])
    all_q = agent.critic_target(x).squeeze(-1)
    subset_q = agent.critic_target(x, members).squeeze(-1)
    torch.testing.assert_close(subset_q, all_q[[3, 1]])
    target = sac_critic_target(torch.zeros(6), torch.zeros(6), subset_q, torch.zeros(6), alpha=0.0, gamma=1.0)
    torch.testing.assert_close(target, torch.minimum(all_q[3], all_q[1]))


def test_critic_loss_sums_critics_and_weights_samples() -> None:
    q = torch.tensor([[1.0, 2.0], [3.0, 0.0]])
    target = torch.tensor([0.0, 1.0])
    loss, td = sac_critic_loss(q, target)
    assert loss.item() == pytest.approx((1 + 1) / 2 + (9 + 1) / 2)
    assert td.tolist() == pytest.approx([2.0, 1.0])  # |TD| averaged over critics
    weighted, _ = sac_critic_loss(q, target, torch.tensor([1.0, 0.0]))
    assert weighted.item() == pytest.approx(1 / 2 + 9 / 2)


def test_actor_losses() -> None:
    log_prob = torch.tensor([0.5, -1.0])
    q = torch.tensor([[2.0, 4.0], [0.0, 2.0]])
    assert sac_actor_loss(log_prob, q, 0.1).item() == pytest.approx(((0.05 - 1.0) + (-0.1 - 3.0)) / 2)
    probs = torch.tensor([[0.5, 0.5]])
    qd = torch.tensor([[[1.0, 3.0]], [[3.0, 1.0]]])
    loss = discrete_sac_actor_loss(probs, probs.log(), qd, 1.0)
    assert loss.item() == pytest.approx(math.log(0.5) - 2.0)


@pytest.mark.parametrize(("log_prob", "direction"), [(2.0, +1), (-3.0, -1)])
def test_alpha_moves_toward_target_entropy(log_prob: float, direction: int) -> None:
    # Target entropy -1: logπ = 2 means entropy -2 (too low) → alpha up; logπ = -3 (entropy 3) → alpha down.
    log_alpha = torch.tensor(0.0, requires_grad=True)
    optimizer = torch.optim.Adam([log_alpha], lr=0.1)
    update_alpha(log_alpha, optimizer, torch.full((8,), log_prob), target_entropy=-1.0)
    assert (log_alpha.item() > 0) == (direction > 0)
    loss = sac_alpha_loss(torch.tensor(0.0), torch.full((8,), log_prob), -1.0)
    assert loss.item() == pytest.approx(-(log_prob - 1.0))


def test_alpha_floor_clamps() -> None:
    log_alpha = torch.tensor(math.log(0.01), requires_grad=True)
    optimizer = torch.optim.Adam([log_alpha], lr=1.0)
    for _ in range(5):  # entropy far above target: alpha is pushed down, the floor stops it
        update_alpha(log_alpha, optimizer, torch.full((4,), -10.0), target_entropy=-1.0, alpha_floor=0.005)
    assert log_alpha.exp().item() == pytest.approx(0.005)
    clamp_log_alpha(log_alpha, None)  # no floor: unchanged
    assert log_alpha.exp().item() == pytest.approx(0.005)


def test_fixed_alpha_respects_floor() -> None:
    cfg = SACConfig(autotune=False, alpha=0.01, alpha_floor=0.05, hidden_sizes=[8])
    agent = SACAgent(cfg, obs_dim=2, action_dim=1, discrete=False, device=torch.device("cpu"))
    assert agent.alpha.item() == pytest.approx(0.05)
    assert agent.update_alpha(torch.zeros(4)).item() == 0.0
    assert agent.alpha.item() == pytest.approx(0.05)


def test_default_target_entropy() -> None:
    cont = SACAgent(
        SACConfig(hidden_sizes=[8]), obs_dim=3, action_dim=6, discrete=False, device=torch.device("cpu")
    )
    assert cont.target_entropy == -6.0
    disc = SACAgent(
        SACConfig(hidden_sizes=[8], target_entropy_scale=0.7),
        obs_dim=4,
        action_dim=2,
        discrete=True,
        device=torch.device("cpu"),
    )
    assert disc.target_entropy == pytest.approx(0.7 * math.log(2))


def test_polyak_update() -> None:
    target = [torch.zeros(3), torch.ones(2)]
    online = [torch.ones(3), torch.zeros(2)]
    polyak_update(target, online, 0.25)
    assert target[0].tolist() == [0.25] * 3
    assert target[1].tolist() == [0.75] * 2


def test_actor_step_leaves_critic_untouched() -> None:
    cfg = SACConfig(hidden_sizes=[16])
    agent = SACAgent(cfg, obs_dim=3, action_dim=2, discrete=False, device=torch.device("cpu"))
    before = [p.clone() for p in agent.critic.parameters()]
    agent.actor_step(torch.randn(32, 3))
    for p, b in zip(agent.critic.parameters(), before, strict=True):
        assert torch.equal(p, b)
        assert p.grad is None


def test_critic_step_reduces_td_error_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[32, 32], q_lr=1e-2)
    agent = SACAgent(cfg, obs_dim=3, action_dim=1, discrete=False, device=torch.device("cpu"))
    obs, actions = torch.randn(64, 3), torch.rand(64, 1) * 2 - 1
    rewards, next_obs, stop = torch.randn(64), torch.randn(64, 3), torch.ones(64)  # stop: target = reward
    first = agent.critic_step(obs, actions, rewards, next_obs, stop, None, None)[0].item()
    for _ in range(50):
        last = agent.critic_step(obs, actions, rewards, next_obs, stop, None, None)[0].item()
    assert last < 0.5 * first


def test_restored_agent_takes_learning_rates_and_floor_from_the_config() -> None:
    source = SACAgent(
        SACConfig(hidden_sizes=[8], alpha=0.01),
        obs_dim=2,
        action_dim=1,
        discrete=False,
        device=torch.device("cpu"),
    )
    source.actor_step(torch.randn(4, 2))
    mitigated = SACConfig(hidden_sizes=[8], policy_lr=1e-5, q_lr=2e-5, alpha_floor=0.1)
    restored = SACAgent(mitigated, obs_dim=2, action_dim=1, discrete=False, device=torch.device("cpu"))
    restored.load_state_dict(source.state_dict())
    assert restored.actor_optimizer.param_groups[0]["lr"] == 1e-5
    assert restored.critic_optimizer.param_groups[0]["lr"] == 2e-5
    assert restored.alpha.item() == pytest.approx(0.1)
    for name, tensor in source.actor.state_dict().items():
        assert torch.equal(tensor, restored.actor.state_dict()[name])
