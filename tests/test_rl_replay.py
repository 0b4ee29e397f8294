"""Replay buffers: uniform ring, sum-tree prioritized sampling and IS weights, hindsight relabelling."""

from __future__ import annotations

import pytest
import torch

from rl.replay import HindsightReplayBuffer, PrioritizedReplayBuffer, ReplayBuffer, SumTree


def _fill(buffer: ReplayBuffer, steps: int, num_envs: int, obs_dim: int = 2) -> None:
    for t in range(steps):
        # obs encodes (step, env) so a sampled row tells where it came from.
        obs = torch.stack([torch.full((num_envs,), float(t)), torch.arange(num_envs, dtype=torch.float32)], 1)
        buffer.add(
            obs, torch.zeros(num_envs, 1), torch.full((num_envs,), float(t)), obs + 0.5, torch.zeros(num_envs)
        )


def test_uniform_ring_keeps_the_latest_and_samples_consistent_rows() -> None:
    buffer = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=10, num_envs=3)
    assert buffer.capacity == 9
    assert buffer.steps_per_env == 3
    _fill(buffer, 5, 3)
    assert len(buffer) == 9
    batch = buffer.sample(500, generator=torch.Generator().manual_seed(0))
    steps = batch.obs[:, 0]
    assert set(steps.tolist()) == {2.0, 3.0, 4.0}  # steps 0 and 1 were overwritten
    torch.testing.assert_close(batch.rewards, steps)
    torch.testing.assert_close(batch.next_obs, batch.obs + 0.5)
    assert set(batch.obs[:, 1].tolist()) == {0.0, 1.0, 2.0}
    assert torch.equal(batch.weights, torch.ones(500))


def test_uniform_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="at least one step"):
        ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=2, num_envs=4)
    buffer = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=8, num_envs=2)
    with pytest.raises(RuntimeError, match="empty"):
        buffer.sample(4)
    with pytest.raises(ValueError, match=r"obs must be \[2, 2\]"):
        buffer.add(torch.zeros(3, 2), torch.zeros(2, 1), torch.zeros(2), torch.zeros(2, 2), torch.zeros(2))
    with pytest.raises(ValueError, match="actions must be"):
        buffer.add(torch.zeros(2, 2), torch.zeros(2, 3), torch.zeros(2), torch.zeros(2, 2), torch.zeros(2))


def test_uniform_state_dict_round_trip() -> None:
    a = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=12, num_envs=2)
    _fill(a, 8, 2)
    b = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=12, num_envs=2)
    b.load_state_dict(a.state_dict())
    ga, gb = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    torch.testing.assert_close(a.sample(64, generator=ga).obs, b.sample(64, generator=gb).obs)
    assert b.steps_added == 8
    other = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=20, num_envs=2)
    with pytest.raises(ValueError, match="capacity"):
        other.load_state_dict(a.state_dict())
    with pytest.raises(ValueError, match="replay state is for"):
        PrioritizedReplayBuffer(obs_dim=2, action_shape=(1,), capacity=12, num_envs=2).load_state_dict(
            a.state_dict()
        )


def test_sum_tree_sums_minima_and_search() -> None:
    tree = SumTree(5, torch.device("cpu"))
    tree.set(torch.arange(5), torch.tensor([1.0, 2.0, 3.0, 4.0, 0.5]))
    assert tree.total.item() == pytest.approx(10.5)
    assert tree.min.item() == pytest.approx(0.5)
    # Prefix sums: [0,1) → 0, [1,3) → 1, [3,6) → 2, [6,10) → 3, [10,10.5) → 4.
    found = tree.find(torch.tensor([0.0, 0.99, 1.0, 5.9, 6.0, 10.2]))
    assert found.tolist() == [0, 0, 1, 2, 3, 4]
    tree.set(torch.tensor([3, 3]), torch.tensor([7.0, 1.0]))  # duplicate index: the last write wins
    assert tree.total.item() == pytest.approx(7.5)


def test_prioritized_sampling_frequencies_follow_priorities() -> None:
    buffer = PrioritizedReplayBuffer(obs_dim=2, action_shape=(1,), capacity=8, num_envs=1, alpha=1.0)
    _fill(buffer, 4, 1)
    priorities = torch.tensor([1.0, 2.0, 3.0, 4.0])
    buffer.update_priorities(torch.arange(4), priorities - buffer.eps)
    generator = torch.Generator().manual_seed(0)
    counts = torch.zeros(4)
    draws = 0
    for _ in range(40):
        batch = buffer.sample(1000, generator=generator)
        counts += torch.bincount(batch.indices, minlength=4)[:4]
        draws += 1000
    torch.testing.assert_close(counts / draws, priorities / priorities.sum(), atol=0.01, rtol=0)


def test_prioritized_alpha_and_importance_weights() -> None:
    buffer = PrioritizedReplayBuffer(
        obs_dim=2, action_shape=(1,), capacity=4, num_envs=1, alpha=0.5, beta0=0.4, eps=1e-6
    )
    _fill(buffer, 4, 1)
    td = torch.tensor([0.0, 3.0, 8.0, 15.0])
    buffer.update_priorities(torch.arange(4), td)
    p = (td + 1e-6) ** 0.5
    probs = p / p.sum()
    buffer.anneal_beta(0.5)
    assert buffer.beta == pytest.approx(0.7)
    batch = buffer.sample(256, generator=torch.Generator().manual_seed(1))
    # w_i = (N P_i)^-β / max_j (N P_j)^-β, the max being at the smallest priority.
    expected = (probs[batch.indices] / probs.min()) ** -0.7
    torch.testing.assert_close(batch.weights, expected.float())
    assert batch.weights.max() <= 1.0
    buffer.anneal_beta(2.0)
    assert buffer.beta == 1.0


def test_prioritized_new_transitions_get_max_priority_and_state_round_trips() -> None:
    buffer = PrioritizedReplayBuffer(obs_dim=2, action_shape=(1,), capacity=6, num_envs=2)
    _fill(buffer, 1, 2)
    buffer.update_priorities(torch.tensor([0]), torch.tensor([9.0]))
    _fill(buffer, 1, 2)
    leaves = buffer.tree.get(torch.arange(4))
    assert leaves[2].item() == pytest.approx((9.0 + 1e-6) ** 0.6)
    assert leaves[3].item() == pytest.approx(leaves[2].item())
    copy = PrioritizedReplayBuffer(obs_dim=2, action_shape=(1,), capacity=6, num_envs=2)
    copy.load_state_dict(buffer.state_dict())
    torch.testing.assert_close(copy.tree.sums, buffer.tree.sums)
    with pytest.raises(ValueError, match=r"same shape|differ"):
        buffer.update_priorities(torch.tensor([0, 1]), torch.tensor([1.0]))


def test_prioritized_sampling_is_vectorized_at_large_batches() -> None:
    buffer = PrioritizedReplayBuffer(obs_dim=2, action_shape=(1,), capacity=100_000, num_envs=100)
    _fill(buffer, 1000, 100)
    batch = buffer.sample(8192, generator=torch.Generator().manual_seed(0))
    assert batch.obs.shape == (8192, 2)
    assert int(batch.indices.max()) < len(buffer)


# --- HER -----------------------------------------------------------------------------------------------
# Flat obs layout of the toy goal env: [observation (1), achieved goal (1), desired goal (1)].
ACHIEVED, DESIRED = slice(1, 2), slice(2, 3)


def _reach_reward(achieved: torch.Tensor, desired: torch.Tensor) -> torch.Tensor:
    return -(achieved - desired).abs().sum(-1).gt(0.01).float()


def _her(capacity: int, num_envs: int, strategy: str = "future", k: int = 4) -> HindsightReplayBuffer:
    return HindsightReplayBuffer(
        obs_dim=3,
        action_shape=(1,),
        capacity=capacity,
        num_envs=num_envs,
        achieved_goal=ACHIEVED,
        desired_goal=DESIRED,
        reward_fn=_reach_reward,
        k=k,
        strategy=strategy,
    )


def _episode_steps(
    buffer: HindsightReplayBuffer, lengths: list[int], env_count: int, first_step: int = 0
) -> int:
    """Add episodes of the given lengths to every env; achieved goal after step t is 100·episode + t."""
    step = first_step
    for episode, length in enumerate(lengths):
        for t in range(length):
            achieved_now = torch.full((env_count,), 100.0 * episode + t - 1)
            achieved_next = achieved_now + 1
            desired = torch.full((env_count,), -7.0)  # never reached: every stored reward is -1
            obs = torch.stack([torch.full((env_count,), float(step)), achieved_now, desired], 1)
            next_obs = torch.stack([torch.full((env_count,), float(step + 1)), achieved_next, desired], 1)
            done = torch.full((env_count,), t == length - 1)
            buffer.add(
                obs,
                torch.zeros(env_count, 1),
                -torch.ones(env_count),
                next_obs,
                torch.zeros(env_count),
                episode_done=done,
            )
            step += 1
    return step


def test_her_future_goals_come_from_the_same_episode_future_and_rewards_are_recomputed() -> None:
    buffer = _her(capacity=200, num_envs=2)
    _episode_steps(buffer, [5, 7, 4], 2)
    batch = buffer.sample(4000, generator=torch.Generator().manual_seed(0))
    achieved_next = batch.next_obs[:, 1]
    episode = torch.div(achieved_next, 100, rounding_mode="floor")
    goal = batch.obs[:, 2]
    relabelled = goal != -7.0
    assert relabelled.float().mean().item() == pytest.approx(0.8, abs=0.03)
    g = goal[relabelled]
    # Same episode, and at or after this transition's own achieved goal (inclusive future).
    assert torch.equal(torch.div(g, 100, rounding_mode="floor"), episode[relabelled])
    assert (g >= achieved_next[relabelled]).all()
    torch.testing.assert_close(batch.next_obs[relabelled, 2], g)
    # Rewards follow the new goal: 0 exactly where the goal is this step's achieved goal.
    expected = _reach_reward(batch.next_obs[:, 1:2], batch.next_obs[:, 2:3])
    torch.testing.assert_close(batch.rewards, expected)
    assert (batch.rewards[relabelled] == 0).any()
    assert (batch.rewards[relabelled] == -1).any()
    assert (batch.rewards[~relabelled] == -1).all()
    # The inclusive future draws the transition's own goal about 1/len of the time, never one from before.
    own = (g == achieved_next[relabelled]).float().mean().item()
    assert 0.1 < own < 0.5


def test_her_final_and_episode_strategies() -> None:
    final = _her(capacity=200, num_envs=1, strategy="final")
    _episode_steps(final, [5, 6], 1)
    batch = final.sample(2000, generator=torch.Generator().manual_seed(0))
    relabelled = batch.obs[:, 2] != -7.0
    episode = torch.div(batch.next_obs[:, 1], 100, rounding_mode="floor")
    last_goal = torch.where(episode == 0, torch.tensor(4.0), torch.tensor(105.0))
    torch.testing.assert_close(batch.obs[relabelled, 2], last_goal[relabelled])

    whole = _her(capacity=200, num_envs=1, strategy="episode")
    _episode_steps(whole, [8], 1)
    batch = whole.sample(3000, generator=torch.Generator().manual_seed(0))
    relabelled = batch.obs[:, 2] != -7.0
    goals = batch.obs[relabelled, 2]
    assert set(goals.tolist()) == {float(t) for t in range(8)}  # past goals too
    assert (goals < batch.next_obs[relabelled, 1]).any()


def test_her_running_episode_ends_at_latest_step_and_ring_wraps() -> None:
    buffer = _her(capacity=6, num_envs=1)
    # Episodes of 4 then a running one of 5 steps: the ring of 6 holds only the last 6 steps.
    _episode_steps(buffer, [4, 5], 1)
    batch = buffer.sample(3000, generator=torch.Generator().manual_seed(0))
    achieved_next = batch.next_obs[:, 1]
    assert set(achieved_next.tolist()) == {3.0, 100.0, 101.0, 102.0, 103.0, 104.0}
    relabelled = batch.obs[:, 2] != -7.0
    g = batch.obs[relabelled, 2]
    assert g.max().item() == 104.0  # the running episode's latest step bounds its future
    assert torch.equal(
        torch.div(g, 100, rounding_mode="floor"),
        torch.div(achieved_next[relabelled], 100, rounding_mode="floor"),
    )


def test_her_state_round_trip_and_bad_layout() -> None:
    a = _her(capacity=50, num_envs=2)
    _episode_steps(a, [3, 4], 2)
    b = _her(capacity=50, num_envs=2)
    b.load_state_dict(a.state_dict())
    ga, gb = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    torch.testing.assert_close(a.sample(100, generator=ga).obs, b.sample(100, generator=gb).obs)
    with pytest.raises(ValueError, match="same size"):
        HindsightReplayBuffer(
            obs_dim=4, action_shape=(1,), capacity=8, num_envs=1, achieved_goal=slice(0, 1),
            desired_goal=slice(1, 3), reward_fn=_reach_reward,
        )  # fmt: skip
    with pytest.raises(ValueError, match="does not fit"):
        HindsightReplayBuffer(
            obs_dim=2, action_shape=(1,), capacity=8, num_envs=1, achieved_goal=slice(0, 1),
            desired_goal=slice(2, 3), reward_fn=_reach_reward,
        )  # fmt: skip
    with pytest.raises(ValueError, match="strategy"):
        _her(capacity=8, num_envs=1, strategy="random")


def test_her_episodes_running_at_a_resume_without_env_state_end_there() -> None:
    """A resume that cannot restore the envs starts fresh episodes: the stored running ones end at their last
    step, so "future" goals never come from the episode that follows the resume."""
    before = _her(capacity=100, num_envs=1)
    _episode_steps(before, [6], 1)  # an episode of 6 steps, still running when the checkpoint is taken
    before.episode_end[:] = -1  # (the helper closes its last episode; at a checkpoint it is still running)
    before._current_start[:] = 0
    after = _her(capacity=100, num_envs=1)
    after.load_state_dict(before.state_dict())
    after.close_running_episodes()
    _episode_steps(after, [0, 5], 1)  # the fresh episode after the resume: achieved goals 100..104
    batch = after.sample(3000, generator=torch.Generator().manual_seed(0))
    relabelled = batch.obs[:, 2] != -7.0
    own = torch.div(batch.next_obs[relabelled, 1], 100, rounding_mode="floor")
    goal = torch.div(batch.obs[relabelled, 2], 100, rounding_mode="floor")
    assert (own == 0).any()
    assert (own == 1).any()
    assert torch.equal(goal, own)  # no goal crosses the resume


def test_her_relabelled_transitions_rebuild_their_terminal_flag_for_the_new_goal() -> None:
    """For a task that terminates on success, the stored flag belongs to the stored goal: a relabelled
    transition is terminal exactly where it reaches its new goal (bootstrap_at_done 'truncated')."""
    buffer = HindsightReplayBuffer(
        obs_dim=3, action_shape=(1,), capacity=100, num_envs=1, achieved_goal=ACHIEVED, desired_goal=DESIRED,
        reward_fn=_reach_reward, terminated_fn=lambda a, d: (a - d).abs().sum(-1) < 0.01,
    )  # fmt: skip
    for t in range(5):  # one episode that reaches its own goal (4.0) at its last step and terminates there
        done = torch.tensor([t == 4])
        obs = torch.tensor([[float(t), float(t - 1), 4.0]])
        next_obs = torch.tensor([[float(t + 1), float(t), 4.0]])
        buffer.add(
            obs, torch.zeros(1, 1), _reach_reward(next_obs[:, 1:2], next_obs[:, 2:3]), next_obs, done.float(),
            episode_done=done, terminated=done, truncated=torch.tensor([False]),
        )  # fmt: skip
    batch = buffer.sample(4000, generator=torch.Generator().manual_seed(0))
    relabelled = batch.obs[:, 2] != 4.0
    reached = (batch.next_obs[:, 1] - batch.obs[:, 2]).abs() < 0.01
    assert relabelled.any()
    assert (reached & relabelled).any()
    assert (~reached & relabelled).any()
    assert torch.equal(batch.stop_bootstrap[relabelled], reached[relabelled].float())
    kept = ~relabelled  # the stored goal: the stored flag, terminal only at the success step
    assert torch.equal(batch.stop_bootstrap[kept], (batch.next_obs[kept, 1] == 4.0).float())


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA: the batch moves to another device")
def test_prioritized_priorities_accept_a_batch_moved_to_another_device() -> None:
    """sac.buffer_device may differ from the training device: indices and TD errors come back from there."""
    buffer = PrioritizedReplayBuffer(obs_dim=1, action_shape=(1,), capacity=8, num_envs=1)
    for i in range(4):
        buffer.add(
            torch.tensor([[float(i)]]), torch.zeros(1, 1), torch.zeros(1), torch.zeros(1, 1), torch.zeros(1)
        )
    batch = buffer.sample(4, generator=torch.Generator().manual_seed(0))
    buffer.update_priorities(batch.indices.to("cuda"), torch.ones(4, device="cuda"))
    assert buffer.tree.get(batch.indices).allclose(
        torch.full((4,), (1.0 + buffer.eps) ** buffer.alpha, dtype=torch.float64)
    )
