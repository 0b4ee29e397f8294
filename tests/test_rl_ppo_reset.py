"""PPO on resume: the config's learning rate takes effect, and a critic reset relearns the value function first."""

from __future__ import annotations

import copy

import pytest
import torch

from rl.config import PPOConfig, RunConfig
from rl.ppo import REWARM_ITERATIONS, PPOAgent
from rl.sink import MemorySink
from rl.train import train


def test_reset_critic_gives_the_critic_fresh_weights_and_moments_and_keeps_the_actor() -> None:
    torch.manual_seed(0)
    agent = PPOAgent(3, 2, discrete=True, cfg=PPOConfig(hidden_sizes=[8, 8]))
    optimizer = torch.optim.Adam(agent.parameters(), lr=1e-2)
    obs = torch.randn(16, 3)
    for _ in range(3):
        logits, value = agent(obs)
        optimizer.zero_grad()
        (logits.square().mean() + value.square().mean()).backward()
        optimizer.step()
    before = copy.deepcopy(agent.state_dict())
    actor_moments = [optimizer.state[w]["exp_avg"][0].clone() for w, _ in agent._hidden]

    agent.reset_critic(optimizer)

    for weight, bias in agent._hidden:
        assert not torch.equal(weight[1], before[_name(agent, weight)][1])  # critic tower re-drawn
        assert torch.equal(weight[0], before[_name(agent, weight)][0])  # actor tower kept
        assert torch.count_nonzero(bias[1]) == 0
        assert torch.count_nonzero(optimizer.state[weight]["exp_avg"][1]) == 0
        assert torch.count_nonzero(optimizer.state[weight]["exp_avg_sq"][1]) == 0
    for moment, (weight, _) in zip(actor_moments, agent._hidden, strict=True):
        assert torch.equal(optimizer.state[weight]["exp_avg"][0], moment)
    assert torch.equal(agent.actor_head.weight, before["actor_head.weight"])
    assert not torch.equal(agent.critic_head.weight, before["critic_head.weight"])
    assert torch.count_nonzero(optimizer.state[agent.critic_head.weight]["exp_avg"]) == 0


def _name(agent: PPOAgent, param: torch.nn.Parameter) -> str:
    return next(name for name, p in agent.named_parameters() if p is param)


def _config(**ppo: object) -> RunConfig:
    return RunConfig.model_validate(
        {
            "algo": "ppo",
            "env": {"id": "CartPole-v1", "num_envs": 4},
            "total_timesteps": 4 * 16 * 10,
            "seed": 5,
            "ppo": {"num_steps": 16, "num_minibatches": 1, "update_epochs": 2, **ppo},
            "eval": {"every_steps": 10_000, "episodes": 1},
            "checkpoint": {"every_steps": 4 * 16 * 4},
        }
    )


def test_a_resume_uses_the_configs_learning_rate_not_the_checkpoints() -> None:
    first = MemorySink()
    train(_config(learning_rate=1e-3), first)
    _, state, _ = first.checkpoints[0]
    resumed = MemorySink()
    train(_config(learning_rate=4e-2), resumed, resume=copy.deepcopy(state))
    lrs = {v for _, k, v in resumed.points if k == "train/learning_rate"}
    assert lrs == {4e-2}


def test_a_critic_reset_holds_the_policy_while_the_value_function_relearns() -> None:
    first = MemorySink()
    train(_config(), first)
    step, state, _ = first.checkpoints[0]
    state = copy.deepcopy(state)
    state["reset_critic"] = True
    resumed = MemorySink()
    train(_config(), resumed, resume=state)
    policy = [(s, v) for s, k, v in resumed.points if k == "losses/policy_loss" and s > step]
    value = [(s, v) for s, k, v in resumed.points if k == "losses/value_loss" and s > step]
    assert len(policy) > REWARM_ITERATIONS
    # zero advantages: no policy gradient during the re-warm, the normal surrogate after it
    assert all(v == 0.0 for _, v in policy[:REWARM_ITERATIONS])
    assert any(v != 0.0 for _, v in policy[REWARM_ITERATIONS:])
    assert all(v > 0.0 for _, v in value[:REWARM_ITERATIONS])
    # the next checkpoint carries where the hold ends, so a resume inside it keeps holding
    later = [s for s, st, _ in resumed.checkpoints if st["policy_hold_until"] > 0]
    assert later


def test_a_reset_critic_learns_at_a_fresh_adams_pace_not_the_shared_step_counts() -> None:
    """The critic's slices share an Adam step count with the actor; after a reset they must move exactly as a
    brand-new Adam would move a separate critic (before the fix the first update was ~3x the learning rate)."""
    torch.manual_seed(1)
    agent = PPOAgent(3, 2, discrete=False, cfg=PPOConfig(hidden_sizes=[8, 8]))
    optimizer = torch.optim.Adam(agent.parameters(), lr=1e-3, eps=1e-5)
    obs = torch.randn(32, 3)
    for _ in range(200):  # an old shared step count, as a mid-run reset has
        mean, value = agent(obs)
        optimizer.zero_grad()
        (mean.square().mean() + (value - 1.0).square().mean()).backward()
        optimizer.step()
    agent.reset_critic(optimizer)

    critic = [p[1].detach().clone().requires_grad_(True) for w, b in agent._hidden for p in (w, b)]
    fresh = torch.optim.Adam(critic, lr=1e-3, eps=1e-5)
    for i in range(5):
        _, value = agent(obs)
        optimizer.zero_grad()
        fresh.zero_grad()
        (value - 3.0).square().mean().backward()
        for mine, param in zip(critic, (p for w, b in agent._hidden for p in (w, b)), strict=True):
            mine.grad = param.grad[1].clone()
        before = [p[1].clone() for w, b in agent._hidden for p in (w, b)]
        optimizer.step()
        agent.correct_fresh_critic(optimizer)
        fresh.step()
        for got, want, was in zip(
            (p[1] for w, b in agent._hidden for p in (w, b)), critic, before, strict=True
        ):
            assert torch.allclose(got, want, atol=1e-6), (got - want).abs().max()
            if i == 0:  # a fresh Adam's first step moves each weight by at most lr (the bug: ~3x lr)
                assert (got - was).abs().max() <= 1e-3 * 1.01


def test_a_ppo_resume_without_the_normalisers_statistics_is_refused() -> None:
    first = MemorySink()
    train(_config(), first)
    _, state, _ = first.checkpoints[0]
    state = copy.deepcopy(state)
    state["normalizers"]["obs"] = None  # a checkpoint of a run trained without observation normalisation
    with pytest.raises(ValueError, match=r"ppo\.obs_normalization .* no obs normaliser statistics"):
        train(_config(obs_normalization=True), MemorySink(), resume=state)
