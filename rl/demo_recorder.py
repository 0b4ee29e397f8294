"""Recording demonstrations: a trained policy (a SAC or PPO checkpoint) run for N episodes into rl.demos' format.

The env is the checkpoint's own (its config's env section) with `reward_scale` 1, so the file holds the env's
own rewards; the evaluation variant of the env is used (no staggered first episodes), and only whole
episodes are kept. Actions are stored as the agent gave them to Canary's env, in [-1, 1] for a Box
(clipped, as the env clips them); the metadata keeps the Box's bounds, so `low + (a + 1) / 2 · (high − low)`
gives the env's own action.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rl.config import PPOConfig, RunConfig, SACConfig
from rl.demos import Demos
from rl.envs import VecEnv, make_envs
from rl.normalize import ObsNormalizer
from rl.seeding import seed_everything

Policy = Callable[[torch.Tensor], torch.Tensor]


def checkpoint_config(state: dict[str, Any]) -> RunConfig:
    """The run config a checkpoint was written with; ValueError when it has none Canary can read."""
    try:
        return RunConfig.model_validate(state.get("config") or {})
    except ValueError as exc:
        raise ValueError(f"the checkpoint's run config cannot be read: {exc}") from None


def _normalizer(
    state: dict[str, Any], enabled: bool, obs_dim: int, device: torch.device
) -> ObsNormalizer | None:
    if not enabled:
        return None
    saved = (state.get("normalizers") or {}).get("obs")
    if saved is None:
        raise ValueError("the checkpoint's config normalizes observations but it holds no statistics")
    normalizer = ObsNormalizer(obs_dim, device=device)
    normalizer.load_state_dict(saved)
    return normalizer


def checkpoint_policy(
    state: dict[str, Any], envs: VecEnv, *, stochastic: bool, device: torch.device
) -> Policy:
    """The acting function of a SAC or PPO checkpoint's policy: its mode, or a sample when `stochastic`."""
    config = checkpoint_config(state)
    discrete = envs.is_discrete
    section = config.algo_config
    normalizer = _normalizer(state, section.obs_normalization, envs.obs_dim, device)
    models = state.get("models") or {}
    act: Policy
    if config.algo == "sac":
        from rl.sac import SACAgent

        assert isinstance(section, SACConfig)
        agent = SACAgent(
            section, obs_dim=envs.obs_dim, action_dim=envs.action_dim, discrete=discrete, device=device
        )
        agent.actor.load_state_dict(models["actor"])
        act = agent.actor.explore if stochastic else agent.actor.deterministic
    else:
        from rl.ppo import PPOAgent

        assert isinstance(section, PPOConfig)
        ppo = PPOAgent(envs.obs_dim, envs.action_dim, discrete=discrete, cfg=section).to(device)
        ppo.load_state_dict(models["agent"])

        def act(x: torch.Tensor) -> torch.Tensor:
            return ppo.sample(x)[0] if stochastic else ppo.deterministic_action(x)

    @torch.no_grad()
    def policy(obs: torch.Tensor) -> torch.Tensor:
        actions = act(normalizer(obs) if normalizer is not None else obs)
        # What the env acts on: a Box action is clipped to [-1, 1] there, so the file says what really acted.
        return actions if discrete else actions.clamp(-1.0, 1.0)

    return policy


def observation_metadata(envs: VecEnv) -> dict[str, Any]:
    """Where a goal-conditioned observation's parts sit in the flat vector (empty for a plain one)."""
    layout = envs.goal_layout
    if layout is None:
        return {}
    parts = {"observation": layout.observation, "achieved_goal": layout.achieved_goal}
    parts["desired_goal"] = layout.desired_goal
    return {"goal_layout": {name: [part.start, part.stop] for name, part in parts.items()}}


def action_metadata(envs: VecEnv) -> dict[str, Any]:
    """How the stored actions map to the env's: a Box's bounds, or a Discrete's number of choices."""
    space = envs.single_action_space
    if isinstance(space, spaces.Discrete):
        return {"discrete": True, "n": int(space.n)}
    assert isinstance(space, spaces.Box)
    return {
        "discrete": False,
        "stored_range": [-1.0, 1.0],
        "env_low": np.asarray(space.low, dtype=np.float64).reshape(-1).tolist(),
        "env_high": np.asarray(space.high, dtype=np.float64).reshape(-1).tolist(),
    }


def record_episodes(envs: VecEnv, policy: Policy, *, episodes: int, seed: int) -> Demos:
    """Run `policy` in `envs` until `episodes` whole episodes have ended; the first to end are kept."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    n = envs.num_envs
    running: list[dict[str, Any]] = [_empty() for _ in range(n)]
    finished: list[dict[str, Any]] = []
    obs = envs.reset(seed=seed)
    for i, row in enumerate(obs.cpu().numpy()):
        running[i]["obs"].append(row)
    while len(finished) < episodes:
        actions = policy(obs)
        result = envs.step(actions)
        acted = actions.cpu().numpy()
        rewards = result.reward.cpu().numpy()
        terms = result.terminated.cpu().numpy().astype(bool)
        truncs = result.truncated.cpu().numpy().astype(bool)
        final = result.final_obs.cpu().numpy()
        reset = result.obs.cpu().numpy()
        done = np.flatnonzero(terms | truncs)
        records = result.episodes if len(result.episodes) == done.size else [{} for _ in done]
        for i in range(n):
            episode = running[i]
            episode["actions"].append(acted[i])
            episode["rewards"].append(rewards[i])
            episode["terminations"].append(terms[i])
            episode["truncations"].append(truncs[i])
        for env, record in zip(done.tolist(), records, strict=True):
            episode = running[env]
            episode["obs"].append(final[env])
            episode["record"] = record
            finished.append(episode)
            running[env] = _empty()
            running[env]["obs"].append(reset[env])
        for env in np.flatnonzero(~(terms | truncs)).tolist():
            running[env]["obs"].append(reset[env])
        obs = result.obs
    kept = finished[:episodes]
    demos = Demos(
        observations=np.concatenate([np.stack(e["obs"]) for e in kept]).astype(np.float32),
        actions=np.concatenate([np.stack(e["actions"]) for e in kept]),
        rewards=np.concatenate([np.asarray(e["rewards"], dtype=np.float32) for e in kept]),
        terminations=np.concatenate([np.asarray(e["terminations"], dtype=bool) for e in kept]),
        truncations=np.concatenate([np.asarray(e["truncations"], dtype=bool) for e in kept]),
        episode_lengths=np.asarray([len(e["actions"]) for e in kept], dtype=np.int64),
    )
    if all("success_once" in e["record"] for e in kept):
        demos.success_once = np.asarray([bool(e["record"]["success_once"]) for e in kept])
        demos.success_at_end = np.asarray([bool(e["record"]["success_at_end"]) for e in kept])
    return demos


def _empty() -> dict[str, Any]:
    return {"obs": [], "actions": [], "rewards": [], "terminations": [], "truncations": [], "record": {}}


def record_demos(
    state: dict[str, Any],
    *,
    episodes: int,
    stochastic: bool = False,
    seed: int = 0,
    num_envs: int = 1,
    device: torch.device | str = "cpu",
    source: dict[str, Any] | None = None,
) -> Demos:
    """Record `episodes` episodes of a checkpoint's policy in its own env; the metadata says what made them.

    `source` is merged into the metadata's `source` (where the checkpoint came from, the Canary version).
    """
    config = checkpoint_config(state)
    env_cfg = config.env.model_copy(update={"reward_scale": 1.0, "staggered_reset": False})
    device = torch.device(device)
    seed_everything(seed)
    envs = make_envs(env_cfg, num_envs=num_envs, seed=seed, device=device, for_eval=True)
    try:
        policy = checkpoint_policy(state, envs, stochastic=stochastic, device=device)
        demos = record_episodes(envs, policy, episodes=episodes, seed=seed)
        demos.metadata = {
            "env": env_cfg.model_dump(mode="json"),
            "observation": observation_metadata(envs),
            "action": action_metadata(envs),
            "source": {
                "kind": "policy",
                "algo": config.algo,
                "policy": "stochastic" if stochastic else "deterministic",
                "checkpoint_step": int(state.get("step", 0)),
                **(source or {}),
            },
            "seed": seed,
            "num_envs": num_envs,
            "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        }
    finally:
        envs.close()
    return demos
