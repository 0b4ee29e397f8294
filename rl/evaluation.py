"""Evaluation: the deterministic policy on separate eval envs, a fixed number of episodes, unbiased by length."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np
import torch

from rl.envs import StepResult, VecEnv

PolicyFn = Callable[[torch.Tensor], torch.Tensor]


class Recorder(Protocol):
    """What `evaluate` tells a recorder of its episodes (rl.recording.EpisodeRecorder writes them to Rerun)."""

    def start(self, envs: VecEnv, obs: torch.Tensor) -> None:
        """The eval envs were reset to `obs`; the recording begins."""

    def on_step(self, actions: torch.Tensor, result: StepResult) -> None:
        """One evaluation step: the actions taken and what the envs returned."""

    def close(self, metrics: Mapping[str, float] | None = None) -> object:
        """The evaluation ended (with these metrics, or None when it raised)."""


def episode_quota(episodes: int, num_envs: int) -> np.ndarray:
    """How many episodes each eval env contributes, so that short episodes do not crowd out long ones.

    Taking the first `episodes` to finish across parallel envs over-samples short (often failed) episodes;
    giving each env a fixed share, as SB3's evaluate_policy does, removes that bias.
    """
    return np.array([(episodes + i) // num_envs for i in range(num_envs)], dtype=np.int64)


@torch.no_grad()
def evaluate(
    policy_fn: PolicyFn,
    eval_envs: VecEnv,
    episodes: int,
    *,
    seed: int | None = None,
    max_steps: int | None = None,
    recorder: Recorder | None = None,
) -> dict[str, float]:
    """Run `episodes` episodes with `policy_fn` (obs -> action, deterministic) and return the eval/* means.

    The eval envs are reset first (with `seed` when given, which makes an evaluation repeatable), so each
    evaluation starts from fresh episodes. eval/success_once and eval/success_at_end appear only where the env
    reports success. `max_steps` bounds the loop for envs that never end (default: 100 horizons). A
    `recorder` (rl.recording.EpisodeRecorder) writes the episodes it covers to a Rerun file; the metrics are
    the same with it.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    quota = episode_quota(episodes, eval_envs.num_envs)
    obs = eval_envs.reset(seed=seed)
    horizon = eval_envs.max_episode_steps or 1000
    limit = max_steps if max_steps is not None else 100 * horizon * max(1, int(quota.max()))
    if recorder is None:
        return _run_episodes(policy_fn, eval_envs, obs, quota, limit, None)
    recorder.start(eval_envs, obs)
    metrics: dict[str, float] | None = None
    try:
        metrics = _run_episodes(policy_fn, eval_envs, obs, quota, limit, recorder)
        return metrics
    finally:
        recorder.close(metrics)


def _run_episodes(
    policy_fn: PolicyFn,
    eval_envs: VecEnv,
    obs: torch.Tensor,
    quota: np.ndarray,
    limit: int,
    recorder: Recorder | None,
) -> dict[str, float]:
    """Step the eval envs until every env has finished its quota of episodes; the eval/* means."""
    taken = np.zeros_like(quota)
    records: list[dict[str, float]] = []
    for _ in range(limit):
        actions = policy_fn(obs)
        result = eval_envs.step(actions)
        if recorder is not None:
            recorder.on_step(actions, result)
        obs = result.obs
        if result.episodes:
            done = (result.terminated | result.truncated).cpu().numpy()
            for env_index, record in zip(np.flatnonzero(done), result.episodes, strict=False):
                if taken[env_index] < quota[env_index]:
                    taken[env_index] += 1
                    records.append(record)
            if (taken >= quota).all():
                break
    if not records:
        raise RuntimeError(f"evaluation finished no episode within {limit} steps")
    metrics = {
        "eval/return": float(np.mean([r["return"] for r in records])),
        "eval/episode_len": float(np.mean([r["length"] for r in records])),
    }
    for key in ("success_once", "success_at_end"):
        values = [r[key] for r in records if key in r]
        if values:
            metrics[f"eval/{key}"] = float(np.mean(values))
    return metrics
