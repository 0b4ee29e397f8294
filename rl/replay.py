"""Replay buffers for SAC: uniform, prioritized (sum tree) and hindsight relabelling (HER).

All storage is preallocated tensors on the training device, laid out per environment as a ring of
`capacity // num_envs` steps × `num_envs` columns: every vector-env step writes one row, so an episode of env e
is a contiguous run (mod the ring) of column e, which is what HER needs to find an episode's future.
Sampling is vectorized: a batch of 8,192 is a handful of tensor ops, never a Python loop per item.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch


def stop_bootstrap_flag(terminated: torch.Tensor, truncated: torch.Tensor, mode: str) -> torch.Tensor:
    """1.0 where the bootstrap from the next state is cut, per `bootstrap_at_done` (truncated|always|never)."""
    if mode == "truncated":
        return terminated.float()
    if mode == "always":
        return torch.zeros_like(terminated, dtype=torch.float32)
    if mode == "never":
        return (terminated | truncated).float()
    raise ValueError(f"bootstrap_at_done must be truncated, always or never, got {mode!r}")


@dataclass
class Batch:
    """One sampled batch. `weights` are PER importance-sampling weights (ones otherwise); `indices` address
    the sampled transitions for `update_priorities`."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    stop_bootstrap: torch.Tensor
    weights: torch.Tensor
    indices: torch.Tensor


class ReplayBuffer:
    """Uniform replay over the last `capacity` transitions (rounded down to a multiple of num_envs)."""

    def __init__(
        self,
        *,
        obs_dim: int,
        action_shape: tuple[int, ...],
        capacity: int,
        num_envs: int,
        device: torch.device | str = "cpu",
        action_dtype: torch.dtype = torch.float32,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if capacity < num_envs:
            raise ValueError(
                f"replay capacity ({capacity}) must hold at least one step of all {num_envs} envs"
            )
        if obs_dim < 1:
            raise ValueError(f"obs_dim must be positive, got {obs_dim}")
        self.device = torch.device(device)
        self.num_envs = num_envs
        self.steps_per_env = capacity // num_envs
        self.capacity = self.steps_per_env * num_envs
        self.obs_dim = obs_dim
        self.action_shape = tuple(action_shape)
        self.action_dtype = action_dtype
        t, n = self.steps_per_env, num_envs
        self.obs = torch.zeros(t, n, obs_dim, device=self.device)
        self.next_obs = torch.zeros(t, n, obs_dim, device=self.device)
        self.actions = torch.zeros(t, n, *self.action_shape, dtype=action_dtype, device=self.device)
        self.rewards = torch.zeros(t, n, device=self.device)
        self.stop_bootstrap = torch.zeros(t, n, device=self.device)
        self.steps_added = 0  # vector-env steps written since creation (never wraps)

    @property
    def rows(self) -> int:
        """How many rows (vector-env steps) currently hold data."""
        return min(self.steps_added, self.steps_per_env)

    def __len__(self) -> int:
        return self.rows * self.num_envs

    def _check_add(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor) -> None:
        n = self.num_envs
        if obs.shape != (n, self.obs_dim):
            raise ValueError(f"obs must be [{n}, {self.obs_dim}], got {list(obs.shape)}")
        if tuple(actions.shape) != (n, *self.action_shape):
            raise ValueError(f"actions must be {[n, *self.action_shape]}, got {list(actions.shape)}")
        if rewards.shape != (n,):
            raise ValueError(f"rewards must be [{n}], got {list(rewards.shape)}")

    def add(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop_bootstrap: torch.Tensor,
    ) -> int:
        """Store one vector-env step (one transition per env); returns the ring row written."""
        self._check_add(obs, actions, rewards)
        row = self.steps_added % self.steps_per_env
        self.obs[row] = obs
        self.next_obs[row] = next_obs
        self.actions[row] = actions
        self.rewards[row] = rewards
        self.stop_bootstrap[row] = stop_bootstrap
        self.steps_added += 1
        return row

    def _draw(self, batch_size: int, generator: torch.Generator | None) -> torch.Tensor:
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        if len(self) == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        return torch.randint(len(self), (batch_size,), device=self.device, generator=generator)

    def _gather(self, flat: torch.Tensor) -> Batch:
        row, env = flat // self.num_envs, flat % self.num_envs
        return Batch(
            obs=self.obs[row, env],
            actions=self.actions[row, env],
            rewards=self.rewards[row, env],
            next_obs=self.next_obs[row, env],
            stop_bootstrap=self.stop_bootstrap[row, env],
            weights=torch.ones(flat.shape[0], device=self.device),
            indices=flat,
        )

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None) -> Batch:
        """Draw `batch_size` transitions uniformly with replacement."""
        return self._gather(self._draw(batch_size, generator))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: the filled rows and the write position."""
        rows = self.rows
        return {
            "kind": type(self).__name__,
            "capacity": self.capacity,
            "num_envs": self.num_envs,
            "steps_added": self.steps_added,
            "obs": self.obs[:rows].cpu().clone(),
            "next_obs": self.next_obs[:rows].cpu().clone(),
            "actions": self.actions[:rows].cpu().clone(),
            "rewards": self.rewards[:rows].cpu().clone(),
            "stop_bootstrap": self.stop_bootstrap[:rows].cpu().clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by `state_dict` of a buffer with the same shape."""
        if state.get("kind") != type(self).__name__:
            raise ValueError(
                f"replay state is for {state.get('kind')!r}, this buffer is {type(self).__name__}"
            )
        if state["capacity"] != self.capacity or state["num_envs"] != self.num_envs:
            raise ValueError(
                f"replay state has capacity {state['capacity']} × {state['num_envs']} envs; "
                f"this buffer has {self.capacity} × {self.num_envs}"
            )
        self.steps_added = int(state["steps_added"])
        rows = self.rows
        for name in ("obs", "next_obs", "actions", "rewards", "stop_bootstrap"):
            stored = state[name]
            if stored.shape[0] != rows:
                raise ValueError(f"replay state field {name!r} has {stored.shape[0]} rows, expected {rows}")
            getattr(self, name)[:rows] = stored.to(self.device)


class SumTree:
    """A complete binary tree of priorities with sums and minima at the nodes, updated and searched level by
    level in vectorized form (float64, so millions of small priorities still add up exactly enough)."""

    def __init__(self, size: int, device: torch.device) -> None:
        if size < 1:
            raise ValueError(f"sum tree size must be positive, got {size}")
        self.size = size
        self.leaves = 1 << max(0, (size - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self.sums = torch.zeros(2 * self.leaves, dtype=torch.float64, device=device)
        self.mins = torch.full((2 * self.leaves,), float("inf"), dtype=torch.float64, device=device)

    @property
    def total(self) -> torch.Tensor:
        return self.sums[1]

    @property
    def min(self) -> torch.Tensor:
        return self.mins[1]

    def set(self, indices: torch.Tensor, values: torch.Tensor) -> None:
        """Set leaf priorities (duplicates: the last write wins) and refresh their ancestors."""
        node = indices.long() + self.leaves
        values = values.to(torch.float64)
        self.sums[node] = values
        self.mins[node] = values
        for _ in range(self.depth):
            node = torch.unique(node // 2)
            left, right = 2 * node, 2 * node + 1
            self.sums[node] = self.sums[left] + self.sums[right]
            self.mins[node] = torch.minimum(self.mins[left], self.mins[right])

    def get(self, indices: torch.Tensor) -> torch.Tensor:
        return self.sums[indices.long() + self.leaves]

    def find(self, mass: torch.Tensor) -> torch.Tensor:
        """For each cumulative mass in [0, total), the leaf whose prefix-sum interval holds it."""
        node = torch.ones_like(mass, dtype=torch.long)
        mass = mass.to(torch.float64).clone()
        for _ in range(self.depth):
            left = 2 * node
            left_sum = self.sums[left]
            # `>=` so a zero-mass left subtree is never entered.
            go_right = mass >= left_sum
            mass = torch.where(go_right, mass - left_sum, mass)
            node = left + go_right.long()
        return (node - self.leaves).clamp_(max=self.size - 1)


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay (Schaul et al. 2015): P(i) ∝ p_i^α, IS weights (N·P(i))^-β / max.

    New transitions get the largest priority seen so far, so each is replayed at least about once before its
    TD error is known. β is set by the trainer (annealed linearly to 1 over training).
    """

    def __init__(
        self,
        *,
        obs_dim: int,
        action_shape: tuple[int, ...],
        capacity: int,
        num_envs: int,
        device: torch.device | str = "cpu",
        action_dtype: torch.dtype = torch.float32,
        alpha: float = 0.6,
        beta0: float = 0.4,
        eps: float = 1e-6,
    ) -> None:
        super().__init__(
            obs_dim=obs_dim,
            action_shape=action_shape,
            capacity=capacity,
            num_envs=num_envs,
            device=device,
            action_dtype=action_dtype,
        )
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"PER alpha must be in [0, 1], got {alpha}")
        if not 0.0 <= beta0 <= 1.0:
            raise ValueError(f"PER beta0 must be in [0, 1], got {beta0}")
        if eps <= 0:
            raise ValueError(f"PER eps must be positive, got {eps}")
        self.alpha = alpha
        self.beta0 = beta0
        self.beta = beta0
        self.eps = eps
        self.tree = SumTree(self.capacity, self.device)
        self.max_priority = torch.ones((), dtype=torch.float64, device=self.device)
        self._row_offsets = torch.arange(num_envs, device=self.device)

    def anneal_beta(self, progress: float) -> float:
        """Set β for a training progress in [0, 1]: linear from beta0 to 1."""
        progress = min(max(progress, 0.0), 1.0)
        self.beta = self.beta0 + (1.0 - self.beta0) * progress
        return self.beta

    def add(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop_bootstrap: torch.Tensor,
    ) -> int:
        row = super().add(obs, actions, rewards, next_obs, stop_bootstrap)
        flat = row * self.num_envs + self._row_offsets
        self.tree.set(flat, self.max_priority.expand(self.num_envs) ** self.alpha)
        return row

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None) -> Batch:
        """Draw proportionally to priority, one draw per equal slice of the total mass (stratified)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        size = len(self)
        if size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        total = self.tree.total
        u = torch.rand(batch_size, dtype=torch.float64, device=self.device, generator=generator)
        mass = (torch.arange(batch_size, dtype=torch.float64, device=self.device) + u) * (total / batch_size)
        flat = self.tree.find(mass.clamp_(max=total * (1 - 1e-12))).clamp_(max=size - 1)
        probs = self.tree.get(flat) / total
        min_prob = self.tree.min / total
        weights = (probs / min_prob).pow(-self.beta).to(torch.float32)
        batch = self._gather(flat)
        batch.weights = weights
        return batch

    def update_priorities(self, indices: torch.Tensor, td_errors: torch.Tensor) -> None:
        """Set the priorities of sampled transitions to |TD error| + eps."""
        if indices.shape != td_errors.shape:
            raise ValueError(
                f"indices {list(indices.shape)} and td_errors {list(td_errors.shape)} differ in shape"
            )
        # The batch may have moved to the training device (sac.buffer_device differs); the tree lives here.
        indices = indices.to(self.device)
        priority = td_errors.detach().to(self.device, torch.float64).abs() + self.eps
        self.max_priority = torch.maximum(self.max_priority, priority.max())
        self.tree.set(indices, priority**self.alpha)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state.update(
            priorities=self.tree.get(torch.arange(len(self), device=self.device)).cpu().clone(),
            max_priority=self.max_priority.cpu().clone(),
            beta=self.beta,
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.tree = SumTree(self.capacity, self.device)
        count = len(self)
        if count:
            self.tree.set(torch.arange(count, device=self.device), state["priorities"].to(self.device))
        self.max_priority = state["max_priority"].to(self.device)
        self.beta = float(state["beta"])


RewardFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _check_goal_slices(achieved: slice, desired: slice, obs_dim: int) -> tuple[slice, slice]:
    """Normalise the goal slices to explicit bounds inside the obs, or raise naming the bad one."""
    out = []
    for name, part in (("achieved_goal", achieved), ("desired_goal", desired)):
        start, stop, step = part.indices(obs_dim)
        if step != 1 or stop <= start or (part.stop is not None and part.stop > obs_dim):
            raise ValueError(f"HER: the {name} slice {part} does not fit an observation of size {obs_dim}")
        out.append(slice(start, stop))
    if out[0].stop - out[0].start != out[1].stop - out[1].start:
        raise ValueError("HER: achieved_goal and desired_goal must have the same size")
    return out[0], out[1]


class HindsightReplayBuffer(ReplayBuffer):
    """Hindsight Experience Replay (Andrychowicz et al. 2017) over flat goal-conditioned observations.

    A sampled transition keeps its own goal with probability 1/(k+1); otherwise its desired goal (in obs and
    next_obs) is replaced by a goal the same episode achieved: "future" draws uniformly from this step to the
    episode's end, inclusive (so k = 4 relabels 80%); "final" takes the episode's last achieved goal; "episode"
    draws from the whole episode. Rewards of relabelled transitions are recomputed with `reward_fn(achieved
    next goal, new desired goal)`. So is whether a relabelled transition ends its episode, where the env says
    (`terminated_fn`, Gymnasium-Robotics' `compute_terminated`): a task that terminates on success stored a
    terminal flag for its own goal, which says nothing of the new one (and a step that reaches the new goal is
    terminal under it); the stop-bootstrap flag is then rebuilt with the run's `bootstrap_at_done`. Without
    a `terminated_fn` the stored flag is kept (goal envs usually never terminate). An episode still running
    ends, for relabelling, at its latest stored step; `close_running_episodes` ends them all there (a resume
    that could not restore the envs starts fresh episodes, which must not continue the stored ones).
    """

    def __init__(
        self,
        *,
        obs_dim: int,
        action_shape: tuple[int, ...],
        capacity: int,
        num_envs: int,
        achieved_goal: slice,
        desired_goal: slice,
        reward_fn: RewardFn,
        device: torch.device | str = "cpu",
        action_dtype: torch.dtype = torch.float32,
        k: int = 4,
        strategy: str = "future",
        terminated_fn: RewardFn | None = None,
        bootstrap_at_done: str = "truncated",
    ) -> None:
        super().__init__(
            obs_dim=obs_dim,
            action_shape=action_shape,
            capacity=capacity,
            num_envs=num_envs,
            device=device,
            action_dtype=action_dtype,
        )
        if k < 1:
            raise ValueError(f"HER k must be at least 1, got {k}")
        if strategy not in ("future", "final", "episode"):
            raise ValueError(f"HER strategy must be future, final or episode, got {strategy!r}")
        self.achieved_goal, self.desired_goal = _check_goal_slices(achieved_goal, desired_goal, obs_dim)
        self.reward_fn = reward_fn
        self.terminated_fn = terminated_fn
        stop_bootstrap_flag(
            torch.zeros(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool), bootstrap_at_done
        )
        self.bootstrap_at_done = bootstrap_at_done
        self.k = k
        self.strategy = strategy
        self.relabel_fraction = 1.0 - 1.0 / (k + 1)
        t, n = self.steps_per_env, num_envs
        # Absolute step numbers (not ring rows) of each stored transition's episode start and end; -1 = running.
        self.episode_start = torch.zeros(t, n, dtype=torch.long, device=self.device)
        self.episode_end = torch.full((t, n), -1, dtype=torch.long, device=self.device)
        self._current_start = torch.zeros(n, dtype=torch.long, device=self.device)
        self._env_index = torch.arange(n, device=self.device)
        # Why each stored step ended (if it did), so a relabelled transition's flag can be rebuilt.
        self.terminated = torch.zeros(t, n, dtype=torch.bool, device=self.device)
        self.truncated = torch.zeros(t, n, dtype=torch.bool, device=self.device)

    def add(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop_bootstrap: torch.Tensor,
        *,
        episode_done: torch.Tensor | None = None,
        terminated: torch.Tensor | None = None,
        truncated: torch.Tensor | None = None,
    ) -> int:
        """Store one step; `episode_done` [N] (terminated | truncated) closes those envs' episodes, and
        `terminated`/`truncated` [N] say which of the two (what a relabelled flag is rebuilt from)."""
        step = self.steps_added
        row = super().add(obs, actions, rewards, next_obs, stop_bootstrap)
        self.episode_start[row] = self._current_start
        self.episode_end[row] = -1
        self.terminated[row] = False if terminated is None else terminated.to(self.device, torch.bool)
        self.truncated[row] = False if truncated is None else truncated.to(self.device, torch.bool)
        if episode_done is not None:
            done = episode_done.to(device=self.device, dtype=torch.bool)
            if done.shape != (self.num_envs,):
                raise ValueError(f"episode_done must be [{self.num_envs}], got {list(done.shape)}")
            envs = self._env_index[done]
            if envs.numel():
                self._close_episodes(envs, step)
                self._current_start[envs] = step + 1
        return row

    def close_running_episodes(self) -> None:
        """End every env's running episode at its latest stored step; the next step added starts new ones."""
        latest = self.steps_added - 1
        running = self._env_index[self._current_start <= latest]
        if latest >= 0 and running.numel():
            self._close_episodes(running, latest)
        self._current_start[:] = self.steps_added

    def _close_episodes(self, envs: torch.Tensor, step: int) -> None:
        oldest = max(0, self.steps_added - self.steps_per_env)
        starts = self._current_start[envs].clamp(min=oldest)
        longest = int(step - starts.min().item()) + 1
        back = torch.arange(longest, device=self.device).unsqueeze(1)  # [L, 1] steps back from `step`
        absolute = step - back  # [L, 1]
        inside = absolute >= starts.unsqueeze(0)  # [L, E]
        rows = (absolute % self.steps_per_env).expand_as(inside)[inside]
        cols = envs.unsqueeze(0).expand_as(inside)[inside]
        self.episode_end[rows, cols] = step

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None) -> Batch:
        flat = self._draw(batch_size, generator)
        batch = self._gather(flat)
        row, env = flat // self.num_envs, flat % self.num_envs
        t = self.steps_per_env
        oldest = max(0, self.steps_added - t)
        latest = self.steps_added - 1
        # Absolute step of each sampled row: rows at or after the write head belong to the previous lap.
        head = self.steps_added % t
        lap_start = self.steps_added - head
        absolute = torch.where(row < head, lap_start + row, lap_start - t + row)
        end = self.episode_end[row, env]
        end = torch.where(end < 0, torch.full_like(end, latest), end)
        start = self.episode_start[row, env].clamp(min=oldest)
        u = torch.rand(batch_size, device=self.device, generator=generator)
        if self.strategy == "future":
            goal_step = absolute + (u * (end - absolute + 1)).long()
        elif self.strategy == "final":
            goal_step = end
        else:
            goal_step = start + (u * (end - start + 1)).long()
        goal_step = torch.minimum(goal_step, end)
        relabel = torch.rand(batch_size, device=self.device, generator=generator) < self.relabel_fraction
        # The goal a step achieved is read from its next observation (the state after acting).
        new_goal = self.next_obs[goal_step % t, env][:, self.achieved_goal]
        desired = torch.where(relabel.unsqueeze(1), new_goal, batch.obs[:, self.desired_goal])
        batch.obs = batch.obs.clone()
        batch.next_obs = batch.next_obs.clone()
        batch.obs[:, self.desired_goal] = desired
        batch.next_obs[:, self.desired_goal] = desired
        recomputed = self.reward_fn(batch.next_obs[:, self.achieved_goal], desired).to(batch.rewards.dtype)
        batch.rewards = torch.where(relabel, recomputed, batch.rewards)
        if self.terminated_fn is not None:
            ends = self.terminated_fn(batch.next_obs[:, self.achieved_goal], desired).to(
                self.device, torch.bool
            )
            rebuilt = stop_bootstrap_flag(ends, self.truncated[row, env], self.bootstrap_at_done)
            batch.stop_bootstrap = torch.where(
                relabel, rebuilt.to(batch.stop_bootstrap.dtype), batch.stop_bootstrap
            )
        return batch

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        rows = self.rows
        state.update(
            episode_start=self.episode_start[:rows].cpu().clone(),
            episode_end=self.episode_end[:rows].cpu().clone(),
            current_start=self._current_start.cpu().clone(),
            terminated=self.terminated[:rows].cpu().clone(),
            truncated=self.truncated[:rows].cpu().clone(),
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        rows = self.rows
        self.episode_start[:rows] = state["episode_start"].to(self.device)
        self.episode_end[:rows] = state["episode_end"].to(self.device)
        self._current_start = state["current_start"].to(self.device)
        # states saved before the two flags were kept: a stored stop flag is the best reading of a termination
        self.terminated[:rows] = (
            state["terminated"].to(self.device) if "terminated" in state else self.stop_bootstrap[:rows] > 0
        )
        self.truncated[:rows] = state["truncated"].to(self.device) if "truncated" in state else False
