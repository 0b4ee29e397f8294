"""The critic reset a reward change (or a rollback) can ask for: back to initial weights, the actor held."""

from __future__ import annotations

import torch

from rl.config import RunConfig, SACConfig
from rl.sac import SACAgent
from workers.child import wants_critic_reset


def _config(**collapse: object) -> RunConfig:
    return RunConfig.model_validate(
        {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000, "collapse": collapse}
    )


def test_reset_critic_restores_the_initial_weights_and_clears_the_optimizer() -> None:
    torch.manual_seed(0)
    agent = SACAgent(
        SACConfig(hidden_sizes=[16]), obs_dim=3, action_dim=1, discrete=False, device=torch.device("cpu")
    )
    initial = {k: v.clone() for k, v in agent.critic.state_dict().items()}
    obs, actions = torch.randn(32, 3), torch.rand(32, 1) * 2 - 1
    q = agent.critic(torch.cat([obs, actions], dim=1)).sum()
    agent.critic_optimizer.zero_grad()
    q.backward()
    agent.critic_optimizer.step()
    moved = any(not torch.equal(initial[k], v) for k, v in agent.critic.state_dict().items())
    assert moved
    assert agent.critic_optimizer.state

    agent.reset_critic()
    for k, v in agent.critic.state_dict().items():
        assert torch.equal(v, initial[k])
        assert torch.equal(agent.critic_target.state_dict()[k], initial[k])
    assert not agent.critic_optimizer.state


def test_critic_reset_only_when_asked_and_the_start_is_a_rollback_or_a_reward_change() -> None:
    asked = _config(mitigation={"reset_critic": True})
    same_reward = {"config": asked.model_dump(mode="json")}
    changed = asked.model_copy(deep=True)
    changed.env.reward_scale = 10.0
    other_reward = {"config": changed.model_dump(mode="json")}

    assert not wants_critic_reset(_config(), other_reward, rollback=True)  # not asked
    assert wants_critic_reset(asked, same_reward, rollback=True)
    assert not wants_critic_reset(asked, same_reward, rollback=False)  # a plain resume keeps the critic
    assert wants_critic_reset(asked, other_reward, rollback=False)
