"""Offline data for SAC (`warm_start.replay_from`): a buffer of its own that online data never overwrites.

Each source becomes transitions in one `OfflineReplay`, loaded once when training starts (and again on a
resume: the sources are files and saved buffers, so they are not copied into checkpoints):

- `demos:FILE` — a demos file (rl.demos). Its rewards are the env's own, so they are multiplied by this run's
  `env.reward_scale`; the stop-bootstrap flags are rebuilt from its terminations and truncations with this
  run's `sac.bootstrap_at_done`.
- `run:ID` — that run's replay buffer as its checkpoint saved it (`checkpoint.save_replay`), read through the
  `RunReplay` callable the caller passes (the worker asks the server which checkpoint; `canary train` has no
  server and refuses). Its rewards and flags are kept as that run stored them.

`MixedSampler` draws the batches: `symmetric` (RLPD, Ball et al. 2023) takes half of every batch from the
offline buffer and half from the online one whatever their sizes; `preload` samples both as one buffer,
uniformly over all their transitions, as if the offline data had been copied into the online ring at the
start and pinned there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rl.config import RunConfig
from rl.demos import EnvShapes, load_fitting_demos
from rl.replay import Batch, ReplayBuffer, stop_bootstrap_flag

RunReplay = Callable[[int], dict[str, Any]]
"""Given a run id, that run's saved replay state (ReplayBuffer.state_dict); raises ValueError saying why not."""

REPLAY_FIELDS = ("obs", "actions", "rewards", "next_obs", "stop_bootstrap")


class OfflineReplay:
    """Fixed transitions, sampled uniformly with replacement; written once, at construction, and never again."""

    def __init__(
        self,
        *,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        stop_bootstrap: torch.Tensor,
        sources: list[dict[str, Any]] | None = None,
    ) -> None:
        count = obs.shape[0]
        for name, tensor in (
            ("actions", actions),
            ("rewards", rewards),
            ("next_obs", next_obs),
            ("stop_bootstrap", stop_bootstrap),
        ):
            if tensor.shape[0] != count:
                raise ValueError(f"offline {name} has {tensor.shape[0]} rows, obs has {count}")
        if count == 0:
            raise ValueError("offline replay needs at least one transition")
        self.obs, self.actions, self.rewards = obs, actions, rewards
        self.next_obs, self.stop_bootstrap = next_obs, stop_bootstrap
        self.device = obs.device
        self.sources = list(sources or [])
        """What each source gave: its spec and how many transitions (recorded in checkpoints)."""

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def gather(self, index: torch.Tensor) -> Batch:
        """The transitions at `index` (indices in the batch are -1 - row, so they never address online data)."""
        return Batch(
            obs=self.obs[index],
            actions=self.actions[index],
            rewards=self.rewards[index],
            next_obs=self.next_obs[index],
            stop_bootstrap=self.stop_bootstrap[index],
            weights=torch.ones(index.shape[0], device=self.device),
            indices=-1 - index,
        )

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None) -> Batch:
        """Draw `batch_size` transitions uniformly with replacement."""
        index = torch.randint(len(self), (batch_size,), device=self.device, generator=generator)
        return self.gather(index)


def _concat(online: Batch, offline: Batch) -> Batch:
    """One batch of the online part followed by the offline part (on the online buffer's device)."""
    device = online.obs.device
    parts = [(getattr(online, name), getattr(offline, name).to(device)) for name in vars(online)]
    return Batch(*(torch.cat(pair) for pair in parts))


class MixedSampler:
    """Batches that mix an online buffer with an offline one, per `warm_start.replay_mix`."""

    def __init__(self, online: ReplayBuffer, offline: OfflineReplay, mix: str) -> None:
        if mix not in ("symmetric", "preload"):
            raise ValueError(f"replay_mix must be symmetric or preload, got {mix!r}")
        self.online = online
        self.offline = offline
        self.mix = mix

    def offline_count(self, batch_size: int, generator: torch.Generator | None = None) -> int:
        """How many of a batch come from the offline buffer."""
        if len(self.online) == 0:
            return batch_size
        if self.mix == "symmetric":
            return batch_size // 2
        # preload: each of the batch_size draws lands offline with probability offline / (offline + online)
        total = len(self.offline) + len(self.online)
        draws = torch.randint(total, (batch_size,), generator=generator)
        return int((draws < len(self.offline)).sum())

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None) -> Batch:
        """A batch: online transitions first, then offline ones."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        offline = self.offline_count(batch_size, generator)
        if offline == batch_size:
            batch = self.offline.sample(batch_size, generator=generator)
            return Batch(*(t.to(self.online.device) for t in vars(batch).values()))
        online = self.online.sample(batch_size - offline, generator=generator)
        if offline == 0:
            return online
        return _concat(online, self.offline.sample(offline, generator=generator))


def _demos_transitions(
    path: str, *, config: RunConfig, obs_dim: int, action_shape: tuple[int, ...], discrete: bool
) -> dict[str, np.ndarray]:
    demos = load_fitting_demos(
        path,
        env=config.env,
        shapes=EnvShapes((obs_dim,), action_shape),
        discrete=discrete,
        source=f"replay_from 'demos:{path}'",
    )
    assert config.sac is not None
    steps = demos.transitions()
    stop = stop_bootstrap_flag(
        torch.from_numpy(steps["terminations"]),
        torch.from_numpy(steps["truncations"]),
        config.sac.bootstrap_at_done,
    )
    return {
        "obs": steps["obs"],
        "actions": steps["actions"].astype(np.int64 if discrete else np.float32),
        "rewards": steps["rewards"] * np.float32(config.env.reward_scale),
        "next_obs": steps["next_obs"],
        "stop_bootstrap": stop.numpy(),
    }


def _run_transitions(
    run_id: int, state: dict[str, Any], *, obs_dim: int, action_shape: tuple[int, ...]
) -> dict[str, np.ndarray]:
    missing = [name for name in REPLAY_FIELDS if name not in state]
    if missing:
        raise ValueError(f"replay_from 'run:{run_id}': its saved replay lacks {', '.join(missing)}")
    obs = state["obs"]
    if obs.ndim != 3 or obs.shape[-1] != obs_dim or tuple(state["actions"].shape[2:]) != action_shape:
        raise ValueError(
            f"replay_from 'run:{run_id}' does not fit the run's env: its replay holds observations "
            f"{list(obs.shape[2:])} and actions {list(state['actions'].shape[2:])}, the env has observations "
            f"[{obs_dim}] and actions {list(action_shape)}"
        )
    # [rows, envs, …] → [rows × envs, …]: the ring's order does not matter to uniform sampling.
    return {name: state[name].flatten(0, 1).cpu().numpy() for name in REPLAY_FIELDS}


def load_offline_replay(
    config: RunConfig,
    *,
    obs_dim: int,
    action_shape: tuple[int, ...],
    discrete: bool,
    device: torch.device,
    run_replay: RunReplay | None = None,
) -> OfflineReplay | None:
    """The offline buffer of `config.warm_start.replay_from` (None when it names nothing), checked against
    the env's observation and action shapes; a ValueError names the source that does not fit or is missing."""
    sources = config.warm_start.replay_from
    if not sources:
        return None
    parts: list[dict[str, np.ndarray]] = []
    described: list[dict[str, Any]] = []
    for spec in sources:
        kind, _, rest = spec.partition(":")
        if kind == "demos":
            part = _demos_transitions(
                rest, config=config, obs_dim=obs_dim, action_shape=action_shape, discrete=discrete
            )
        else:
            if run_replay is None:
                raise ValueError(
                    f"replay_from '{spec}' names a run: only a worker of the server that holds it can read "
                    "its replay (`canary submit`), not a training without a server"
                )
            state = run_replay(int(rest))
            part = _run_transitions(int(rest), state, obs_dim=obs_dim, action_shape=action_shape)
        if part["obs"].shape[0] == 0:
            raise ValueError(f"replay_from '{spec}' holds no transitions")
        parts.append(part)
        entry: dict[str, Any] = {"source": spec, "transitions": int(part["obs"].shape[0])}
        if kind == "run" and isinstance(state.get("from_checkpoint"), dict):
            entry["checkpoint"] = dict(state["from_checkpoint"])  # which of the run's checkpoints it was
        described.append(entry)
    action_dtype = torch.long if discrete else torch.float32
    joined = {name: np.concatenate([p[name] for p in parts]) for name in REPLAY_FIELDS}
    return OfflineReplay(
        obs=torch.as_tensor(joined["obs"], dtype=torch.float32, device=device),
        actions=torch.as_tensor(joined["actions"], device=device).to(action_dtype),
        rewards=torch.as_tensor(joined["rewards"], dtype=torch.float32, device=device),
        next_obs=torch.as_tensor(joined["next_obs"], dtype=torch.float32, device=device),
        stop_bootstrap=torch.as_tensor(joined["stop_bootstrap"], dtype=torch.float32, device=device),
        sources=described,
    )
