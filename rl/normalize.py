"""Running statistics for observation and reward normalization (the PPO/SAC option), checkpointable exactly."""

from __future__ import annotations

from typing import Any

import torch


class RunningMeanStd:
    """Mean and variance of a stream of batches (parallel Welford/Chan update), kept in float64 on a device."""

    def __init__(
        self, shape: tuple[int, ...] = (), *, epsilon: float = 1e-4, device: torch.device | str = "cpu"
    ):
        self.mean = torch.zeros(shape, dtype=torch.float64, device=device)
        self.var = torch.ones(shape, dtype=torch.float64, device=device)
        # A small prior count keeps the first normalizations finite (same choice as Gymnasium and SB3).
        self.count = epsilon

    def update(self, batch: torch.Tensor) -> None:
        """Fold a batch [B, *shape] into the statistics."""
        batch = batch.to(torch.float64).reshape(-1, *self.mean.shape)
        batch_count = batch.shape[0]
        if batch_count == 0:
            return
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * (batch_count / total)
        m2 = (
            self.var * self.count
            + batch_var * batch_count
            + delta.square() * (self.count * batch_count / total)
        )
        self.var = m2 / total
        self.count = total

    def normalize(self, x: torch.Tensor, *, clip: float | None = 10.0, eps: float = 1e-8) -> torch.Tensor:
        """(x - mean) / std in x's dtype, clipped to ±clip (None: no clip)."""
        out = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + eps)
        return out.clamp(-clip, clip) if clip is not None else out

    def state_dict(self) -> dict[str, Any]:
        """Mean, variance and count (the count matters: it sets how fast the statistics move after a resume)."""
        return {"mean": self.mean.cpu().clone(), "var": self.var.cpu().clone(), "count": float(self.count)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore statistics written by state_dict."""
        if tuple(state["mean"].shape) != tuple(self.mean.shape):
            raise ValueError(
                f"normalizer shape mismatch: checkpoint has {tuple(state['mean'].shape)}, "
                f"this run has {tuple(self.mean.shape)}"
            )
        device = self.mean.device
        self.mean = state["mean"].to(device=device, dtype=torch.float64).clone()
        self.var = state["var"].to(device=device, dtype=torch.float64).clone()
        self.count = float(state["count"])


class ObsNormalizer:
    """Observation normalization: statistics updated from training observations, applied to every forward pass."""

    def __init__(self, obs_dim: int, *, clip: float = 10.0, device: torch.device | str = "cpu"):
        self.rms = RunningMeanStd((obs_dim,), device=device)
        self.clip = clip

    def update(self, obs: torch.Tensor) -> None:
        self.rms.update(obs)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        return self.rms.normalize(obs, clip=self.clip)

    def state_dict(self) -> dict[str, Any]:
        return {"rms": self.rms.state_dict(), "clip": self.clip}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rms.load_state_dict(state["rms"])
        self.clip = float(state["clip"])


class RewardNormalizer:
    """PPO-style reward scaling: divide rewards by the running std of the discounted return (mean not removed).

    The discounted return is tracked per env and zeroed where an episode ends, as Gymnasium's NormalizeReward and
    SB3's VecNormalize do; scaling (not centring) keeps the sign of the reward, which matters for survival tasks.
    """

    def __init__(
        self,
        num_envs: int,
        *,
        gamma: float,
        clip: float = 10.0,
        epsilon: float = 1e-8,
        device: torch.device | str = "cpu",
    ):
        self.rms = RunningMeanStd((), device=device)
        self.returns = torch.zeros(num_envs, dtype=torch.float64, device=device)
        self.gamma = gamma
        self.clip = clip
        self.epsilon = epsilon

    def __call__(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """Update the statistics with this step's rewards and return them scaled; `done` ends the tracked returns."""
        self.returns = self.returns * self.gamma + reward.to(torch.float64)
        self.rms.update(self.returns)
        self.returns = self.returns.masked_fill(done.bool(), 0.0)
        scaled = reward / torch.sqrt(self.rms.var.to(reward.dtype) + self.epsilon)
        return scaled.clamp(-self.clip, self.clip)

    def state_dict(self) -> dict[str, Any]:
        return {
            "rms": self.rms.state_dict(),
            "returns": self.returns.cpu().clone(),
            "gamma": self.gamma,
            "clip": self.clip,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rms.load_state_dict(state["rms"])
        if state["returns"].shape != self.returns.shape:
            raise ValueError(
                f"reward normalizer tracks {state['returns'].shape[0]} envs in the checkpoint, "
                f"this run has {self.returns.shape[0]}"
            )
        self.returns = state["returns"].to(self.returns.device, torch.float64).clone()
        self.gamma = float(state["gamma"])
        self.clip = float(state["clip"])
