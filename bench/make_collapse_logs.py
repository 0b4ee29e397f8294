"""Remake the labelled set of real training logs in bench/collapse_logs/ that the collapse benchmark replays.

Every log is a real Stable-Baselines3 training run. A collapsing run is made by a real intervention at a
known step (a reward change, a lower target entropy, tau = 1, a far higher learning rate, many more PPO
epochs, a NaN from the environment, a slowed-down step); that step is the labelled onset. Nothing here writes
a metric value that training did not produce.

    python bench/make_collapse_logs.py              # every run missing from the set (one process, 1 thread)
    python bench/make_collapse_logs.py --only NAME  # (re)make the named runs
    python bench/make_collapse_logs.py --list       # the runs and their labels

SB3 runs log through SB3's own logger: JSON Lines points {"step", "wall_time", "key", "value"} (gzip) through a
small output format, or SB3's TensorBoard format for the runs marked `tb`. SAC runs add a callback that
measures what SB3 does not log (policy entropy and mean Q on a replay batch, action saturation) under
Canary's metric names, as a user's own callback would. Canary runs are `canary train --log-jsonl` processes;
a Canary collapse resumes the run from its own checkpoint at the onset with a changed setting.
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from stable_baselines3.common.logger import KVWriter

OUT_DIR = Path(__file__).resolve().parent / "collapse_logs"


@dataclass(frozen=True)
class Intervention:
    """A change made to a live run at `at_step` environment steps."""

    kind: str  # target_entropy | lr | tau | n_epochs | reward_scale | reward_alive_penalty | nan_reward | slowdown
    at_step: int
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RunSpec:
    """One run of the set: how to train it and what it is labelled."""

    name: str
    algo: (
        str  # sac | ppo (Stable-Baselines3) | canary_sac | canary_ppo (Canary's own trainers, `canary train`)
    )
    env_id: str
    total_timesteps: int
    seed: int
    hparams: dict[str, Any]
    label: str  # healthy | collapse | excluded (the log shows neither: kept, not scored; the note says why)
    signatures: tuple[str, ...] = ()
    intervention: Intervention | None = None
    n_envs: int = 1
    log_every: int = 100  # SAC: env steps between logged points
    stats_window: int = 5  # episodes averaged in rollout/ep_*_mean
    tb: bool = False
    note: str = ""
    # "tuning": looked at while the detectors were first adjusted; "heldoutN": a batch specified and labelled
    # before it was trained and scored once with the detectors of that time (FIRST_SCORES)
    split: str = "tuning"


# Small networks keep each SAC run under a minute on one CPU thread; Pendulum still solves in ~5k steps.
_SAC_PENDULUM = {
    "learning_rate": 1e-3,
    "learning_starts": 500,
    "batch_size": 128,
    "policy_kwargs": {"net_arch": [64, 64]},
}
_SAC_INVPEND = _SAC_PENDULUM
_PPO_CARTPOLE = {
    "n_steps": 32,
    "batch_size": 256,
    "gae_lambda": 0.8,
    "gamma": 0.98,
    "n_epochs": 20,
    "ent_coef": 0.0,
    "learning_rate": 1e-3,
    "clip_range": 0.2,
}

# Canary's own SAC (`canary train`); a collapse is a resume from the run's own checkpoint with a changed config.
_CANARY_SAC = {
    "learning_starts": 500,
    "batch_size": 128,
    "hidden_sizes": [64, 64],
    "policy_lr": 1e-3,
    "q_lr": 1e-3,
    "q_layer_norm": False,
}

# Canary's own PPO on CartPole (configs/cartpole_ppo.yaml without the annealing, so a resume keeps its lr).
_CANARY_PPO = {
    "num_steps": 32,
    "learning_rate": 2e-3,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "num_minibatches": 1,
    "update_epochs": 4,
    "vf_coef": 1.0,
    "hidden_sizes": [64, 64],
}
_PPO_ACROBOT = {
    "n_steps": 256,
    "batch_size": 256,
    "gae_lambda": 0.94,
    "gamma": 0.99,
    "n_epochs": 4,
    "ent_coef": 0.0,
    "learning_rate": 1e-3,
}

RUNS: list[RunSpec] = [
    # --- healthy ---
    *[
        RunSpec(
            f"sb3_sac_pendulum_healthy_s{s}",
            "sac",
            "Pendulum-v1",
            10_000,
            s,
            _SAC_PENDULUM,
            "healthy",
            tb=(s == 1),
        )
        for s in (1, 2, 3)
    ],
    RunSpec(
        "sb3_sac_pendulum_noisy_batch16_s4",
        "sac",
        "Pendulum-v1",
        10_000,
        4,
        {**_SAC_PENDULUM, "batch_size": 16},
        "healthy",
        note="tiny batch: noisy losses and returns that dip and recover",
    ),
    *[
        RunSpec(
            f"sb3_sac_invpendulum_healthy_s{s}",
            "sac",
            "InvertedPendulum-v5",
            8_000,
            s,
            _SAC_INVPEND,
            "healthy",
        )
        for s in (1, 2)
    ],
    *[
        RunSpec(
            f"sb3_ppo_cartpole_healthy_s{s}",
            "ppo",
            "CartPole-v1",
            100_000,
            s,
            _PPO_CARTPOLE,
            "healthy",
            n_envs=8,
            stats_window=20,
            tb=(s == 1),
            note="zoo-style PPO; returns dip and recover",
        )
        for s in (1, 2, 3)
    ],
    # --- collapses by intervention ---
    *[
        RunSpec(
            f"sb3_sac_pendulum_low_target_entropy_s{s}",
            "sac",
            "Pendulum-v1",
            10_000,
            s,
            _SAC_PENDULUM,
            "collapse",
            ("sac_entropy_collapse",),
            Intervention("target_entropy", 5000, {"value": -30.0}),
            note="target entropy dropped from -1 to -30: the alpha loop drives alpha to zero",
        )
        for s in (1, 2)
    ],
    RunSpec(
        "sb3_sac_pendulum_tau1_lr_s1",
        "sac",
        "Pendulum-v1",
        10_000,
        1,
        _SAC_PENDULUM,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 5000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate",
    ),
    RunSpec(
        "sb3_sac_pendulum_high_lr_s2",
        "sac",
        "Pendulum-v1",
        10_000,
        2,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        Intervention("lr", 5000, {"value": 0.05}),
        tb=True,
        note="learning rate raised 50x for actor, critic and alpha: the policy collapsed; the critic did not diverge (|Q| 80 -> 190, inside the reward bound), so q_divergence is not among its labels",
    ),
    RunSpec(
        "sb3_sac_pendulum_reward_flip_s3",
        "sac",
        "Pendulum-v1",
        10_000,
        3,
        _SAC_PENDULUM,
        "healthy",
        (),
        Intervention("reward_scale", 5000, {"value": -1.0}),
        note="trained reward negated mid-run, but the replay buffer full of old-reward transitions dilutes the "
        "change: the return stayed near its best (-120 to -190) to the end, so it is labelled by that outcome",
    ),
    RunSpec(
        "sb3_sac_pendulum_reward_flip_resume_s3",
        "sac",
        "Pendulum-v1",
        10_000,
        3,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 5000, {"value": -1.0, "reset_buffer": 1.0}),
        note="reward negated and the replay buffer emptied at the onset, as a resume without the saved buffer "
        "onto a changed reward does; the logged return is the original task reward",
    ),
    RunSpec(
        "sb3_sac_invpendulum_reward_change_s1",
        "sac",
        "InvertedPendulum-v5",
        8_000,
        1,
        _SAC_INVPEND,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_alive_penalty", 4000, {"value": -1.0}),
        note="reward changed to -1 per step (an alive penalty) mid-run: the agent learns to fall; logged return is the original",
    ),
    RunSpec(
        "sb3_sac_pendulum_nan_reward_s1",
        "sac",
        "Pendulum-v1",
        6_000,
        1,
        _SAC_PENDULUM,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 3000),
        note="the environment returns one NaN reward; it poisons the critic through the replay buffer (distribution argument validation off, so training goes on with NaN losses instead of raising)",
    ),
    *[
        RunSpec(
            f"sb3_ppo_cartpole_epochs_lr_s{s}",
            "ppo",
            "CartPole-v1",
            100_000,
            s,
            _PPO_CARTPOLE,
            "collapse",
            ("episode_length_crash", "return_crash"),
            Intervention("n_epochs", 50_000, {"value": 100, "lr": 0.03}),
            n_envs=8,
            stats_window=20,
            note="PPO epochs 20 -> 100 and learning rate 1e-3 -> 3e-2 mid-run",
        )
        for s in (1, 2)
    ],
    RunSpec(
        "sb3_ppo_cartpole_reward_change_s3",
        "ppo",
        "CartPole-v1",
        100_000,
        3,
        _PPO_CARTPOLE,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_alive_penalty", 50_000, {"value": -1.0}),
        n_envs=8,
        stats_window=20,
        tb=True,
        note="reward changed to -1 per step mid-run; the logged return is the original +1 per step",
    ),
    RunSpec(
        "canary_sac_pendulum_healthy_s1",
        "canary_sac",
        "Pendulum-v1",
        10_000,
        1,
        _CANARY_SAC,
        "healthy",
        note="Canary's SAC trainer via canary train --log-jsonl",
    ),
    RunSpec(
        "canary_sac_pendulum_resume_fixed_alpha_s1",
        "canary_sac",
        "Pendulum-v1",
        10_000,
        1,
        _CANARY_SAC,
        "healthy",
        (),
        Intervention("resume_config", 5000, {"autotune": False, "alpha": 1e-6}),
        note="resumed from its step-5000 checkpoint asking for autotune off and alpha 1e-6; the trainer kept the "
        "checkpoint's alpha (0.185, now fixed), the return stayed near its best: labelled healthy by that outcome",
    ),
    RunSpec(
        "canary_sac_pendulum_resume_tau1_s1",
        "canary_sac",
        "Pendulum-v1",
        10_000,
        1,
        _CANARY_SAC,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("resume_config", 5000, {"tau": 1.0, "q_lr": 1e-2, "policy_lr": 1e-2}),
        note="resumed from its step-5000 checkpoint with tau = 1 and a 10x learning rate: |Q| 80 -> 2000, "
        "return -150 -> -1500",
    ),
    RunSpec(
        "sb3_ppo_cartpole_slowdown_s4",
        "ppo",
        "CartPole-v1",
        60_000,
        4,
        _PPO_CARTPOLE,
        "collapse",
        ("throughput_drop",),
        Intervention("slowdown", 30_000, {"sleep_s": 0.015}),
        n_envs=8,
        stats_window=20,
        note="each vector step sleeps 15 ms after the onset (about 3x slower), as if the machine slowed down",
    ),
]

# --- the first held-out batch: specified and labelled before they were trained, with seeds the first runs never
# used, and scored with the detectors as they were (commit 74ae512). Its first scoring showed one label wrong by
# the first outcome rule (sb3_sac_pendulum_tau1_s6, see `outcome`), so the rule gained its stretch test and every
# label was rechecked. The detectors changed after the second batch, looking at this one too.
HELDOUT_1: list[RunSpec] = [
    RunSpec("sb3_sac_pendulum_healthy_s5", "sac", "Pendulum-v1", 10_000, 5, _SAC_PENDULUM, "healthy"),
    RunSpec(
        "sb3_sac_pendulum_noisy_batch16_s6",
        "sac",
        "Pendulum-v1",
        10_000,
        6,
        {**_SAC_PENDULUM, "batch_size": 16},
        "healthy",
        note="tiny batch: noisy losses and returns that dip and recover",
    ),
    RunSpec(
        "sb3_sac_pendulum_noisy_lr3e3_s7",
        "sac",
        "Pendulum-v1",
        10_000,
        7,
        {**_SAC_PENDULUM, "learning_rate": 3e-3, "batch_size": 32},
        "healthy",
        note="3x learning rate and a small batch: a noisy run that still learns",
    ),
    RunSpec(
        "sb3_sac_invpendulum_healthy_s3", "sac", "InvertedPendulum-v5", 8_000, 3, _SAC_INVPEND, "healthy"
    ),
    *[
        RunSpec(
            f"sb3_ppo_cartpole_healthy_s{s}",
            "ppo",
            "CartPole-v1",
            100_000,
            s,
            _PPO_CARTPOLE,
            "healthy",
            n_envs=8,
            stats_window=20,
            note="zoo-style PPO; returns dip and recover",
        )
        for s in (5,)
    ],
    RunSpec(
        "sb3_ppo_cartpole_noisy_nsteps8_s6",
        "ppo",
        "CartPole-v1",
        100_000,
        6,
        {**_PPO_CARTPOLE, "n_steps": 8, "batch_size": 64},
        "healthy",
        n_envs=8,
        stats_window=20,
        note="4x shorter rollouts: noisier updates, returns that dip and recover",
    ),
    RunSpec(
        "sb3_ppo_acrobot_healthy_s1",
        "ppo",
        "Acrobot-v1",
        150_000,
        1,
        _PPO_ACROBOT,
        "healthy",
        n_envs=8,
        stats_window=20,
        note="an env where learning shortens episodes (they end on success)",
    ),
    RunSpec(
        "canary_ppo_cartpole_healthy_s1",
        "canary_ppo",
        "CartPole-v1",
        100_000,
        1,
        _CANARY_PPO,
        "healthy",
        n_envs=16,
        note="Canary's PPO trainer via canary train --log-jsonl",
    ),
    RunSpec(
        "sb3_sac_pendulum_low_target_entropy_s3",
        "sac",
        "Pendulum-v1",
        10_000,
        3,
        _SAC_PENDULUM,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 5000, {"value": -30.0}),
        note="target entropy dropped from -1 to -30: the alpha loop drives alpha to zero",
    ),
    RunSpec(
        "sb3_sac_pendulum_tau1_lr_s2",
        "sac",
        "Pendulum-v1",
        10_000,
        2,
        _SAC_PENDULUM,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 5000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate",
    ),
    RunSpec(
        "sb3_sac_pendulum_tau1_s6",
        "sac",
        "Pendulum-v1",
        10_000,
        6,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        Intervention("tau", 5000, {"value": 1.0}),
        note="tau = 1 alone (no target smoothing): the return fell to the random policy's level for 30% of the "
        "run and climbed back only at the end; |Q| grew 8x, under the 10x of a divergence, so q_divergence is "
        "not among its labels (first labelled healthy by the final-10% rule alone: see `outcome`)",
    ),
    RunSpec(
        "sb3_sac_pendulum_high_lr_s4",
        "sac",
        "Pendulum-v1",
        10_000,
        4,
        _SAC_PENDULUM,
        "collapse",
        ("q_divergence",),
        Intervention("lr", 5000, {"value": 0.05}),
        note="learning rate raised 50x for actor, critic and alpha, labelled return_crash before training; the "
        "critic diverged (|Q| 10^6-fold), alpha ran away and SB3 stopped at step 5654 on a NaN policy before "
        "the return had fallen: relabelled q_divergence by the outcome rule",
    ),
    RunSpec(
        "sb3_sac_pendulum_reward_flip_resume_s5",
        "sac",
        "Pendulum-v1",
        10_000,
        5,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 5000, {"value": -1.0, "reset_buffer": 1.0}),
        note="reward negated and the replay buffer emptied at the onset; the logged return is the original",
    ),
    RunSpec(
        "sb3_sac_invpendulum_reward_change_s2",
        "sac",
        "InvertedPendulum-v5",
        8_000,
        2,
        _SAC_INVPEND,
        "healthy",
        (),
        Intervention("reward_alive_penalty", 4000, {"value": -1.0}),
        note="reward changed to -1 per step (an alive penalty) mid-run, labelled collapse before training; by "
        "the end the episodes kept 81% of their length (the buffer's old rewards dilute the change): healthy",
    ),
    RunSpec(
        "sb3_ppo_cartpole_epochs_s4",
        "ppo",
        "CartPole-v1",
        100_000,
        4,
        _PPO_CARTPOLE,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("n_epochs", 50_000, {"value": 200}),
        n_envs=8,
        stats_window=20,
        note="PPO epochs 20 -> 200 mid-run (too many epochs on each rollout), learning rate unchanged",
    ),
    RunSpec(
        "sb3_ppo_cartpole_epochs_lr_s5",
        "ppo",
        "CartPole-v1",
        100_000,
        5,
        _PPO_CARTPOLE,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("n_epochs", 50_000, {"value": 100, "lr": 0.03}),
        n_envs=8,
        stats_window=20,
        note="PPO epochs 20 -> 100 and learning rate 1e-3 -> 3e-2 mid-run",
    ),
    RunSpec(
        "sb3_ppo_cartpole_reward_change_s6",
        "ppo",
        "CartPole-v1",
        100_000,
        6,
        _PPO_CARTPOLE,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_alive_penalty", 50_000, {"value": -1.0}),
        n_envs=8,
        stats_window=20,
        note="reward changed to -1 per step mid-run; the logged return is the original +1 per step",
    ),
    RunSpec(
        "sb3_ppo_acrobot_epochs_lr_s2",
        "ppo",
        "Acrobot-v1",
        150_000,
        2,
        _PPO_ACROBOT,
        "healthy",
        (),
        Intervention("n_epochs", 75_000, {"value": 100, "lr": 0.03}),
        n_envs=8,
        stats_window=20,
        note="PPO epochs 4 -> 100 and learning rate 1e-3 -> 3e-2 mid-run, labelled collapse before training; "
        "the return kept 99% of its progress (the clip range held the policy): healthy by outcome",
    ),
    RunSpec(
        "canary_ppo_cartpole_resume_epochs_lr_s2",
        "canary_ppo",
        "CartPole-v1",
        100_000,
        2,
        _CANARY_PPO,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("resume_config", 51_200, {"update_epochs": 100, "learning_rate": 0.05}),
        n_envs=16,
        note="resumed from its step-51200 checkpoint with 100 epochs per rollout and a 25x learning rate",
    ),
    RunSpec(
        "canary_sac_pendulum_resume_low_target_entropy_s2",
        "canary_sac",
        "Pendulum-v1",
        10_000,
        2,
        _CANARY_SAC,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("resume_config", 5000, {"target_entropy": -30.0}),
        note="resumed from its step-5000 checkpoint with target entropy -30 (default -1)",
    ),
]
RUNS += [replace(r, split="heldout1") for r in HELDOUT_1]


def _like(name: str, seed: int, **changes: Any) -> RunSpec:
    """A run made like an earlier one, with another seed (and the name that says so)."""
    base = next(r for r in RUNS if r.name == name)
    fields: dict[str, Any] = {"note": f"made as {name}, another seed", **changes}
    return replace(base, name=f"{name.rsplit('_s', 1)[0]}_s{seed}", seed=seed, tb=False, **fields)


# --- the second held-out batch: specified and labelled (checked by `outcome` as it stands) before they were
# trained, seeds no earlier run of their kind used, scored once with the detectors of the first batch; the
# detectors were then changed looking at it (commit 5219e6c).
HELDOUT_2: list[RunSpec] = [
    _like("sb3_sac_pendulum_healthy_s1", 8),
    _like("sb3_sac_pendulum_noisy_batch16_s4", 9),
    _like("sb3_sac_pendulum_noisy_lr3e3_s7", 10),
    _like("sb3_sac_invpendulum_healthy_s1", 4),
    _like("sb3_ppo_cartpole_healthy_s1", 7),
    _like("sb3_ppo_cartpole_noisy_nsteps8_s6", 8),
    _like("sb3_ppo_acrobot_healthy_s1", 3),
    _like("canary_sac_pendulum_healthy_s1", 3),
    _like(
        "canary_ppo_cartpole_healthy_s1",
        4,
        label="excluded",
        note="made as canary_ppo_cartpole_healthy_s1, another seed, and labelled healthy; with no intervention "
        "it collapsed on its own (the return ended at 22% of its progress: this PPO setting has no lr annealing), "
        "so it is neither healthy nor a collapse with a known onset, and is left out of the scores",
    ),
    _like("sb3_sac_pendulum_low_target_entropy_s1", 7),
    _like("sb3_sac_pendulum_tau1_lr_s1", 9),
    _like(
        "sb3_sac_pendulum_tau1_s6",
        10,
        label="healthy",
        signatures=(),
        note="made as sb3_sac_pendulum_tau1_s6, another seed, and labelled return_crash; by the outcome rule it "
        "did not collapse (the return kept 97% of its progress, |Q| grew 9x): healthy",
    ),
    _like(
        "sb3_sac_pendulum_high_lr_s2",
        8,
        signatures=("q_divergence",),
        note="made as sb3_sac_pendulum_high_lr_s2, another seed, and labelled return_crash; the critic diverged "
        "(|Q| 4x10^6-fold) and SB3 stopped at step 5647 on a NaN policy before the return had fallen: "
        "relabelled q_divergence by the outcome rule",
    ),
    _like("sb3_sac_pendulum_reward_flip_resume_s3", 8),
    _like("sb3_sac_pendulum_nan_reward_s1", 2),
    _like(
        "sb3_ppo_cartpole_epochs_s4",
        9,
        label="healthy",
        signatures=(),
        note="made as sb3_ppo_cartpole_epochs_s4, another seed, and labelled a collapse; 200 epochs did not "
        "collapse this seed (the return ended above its pre-onset best): healthy by outcome",
    ),
    _like("sb3_ppo_cartpole_epochs_lr_s1", 10),
    _like("sb3_ppo_cartpole_reward_change_s3", 9),
    _like("canary_ppo_cartpole_resume_epochs_lr_s2", 6),
    _like("canary_sac_pendulum_resume_tau1_s1", 4),
    _like("canary_sac_pendulum_resume_low_target_entropy_s2", 5),
]
RUNS += [replace(r, split="heldout2") for r in HELDOUT_2]

# --- the third held-out batch: specified and labelled before they were trained, after the detectors were
# changed in the light of the second batch's first score; seeds no earlier run of their kind used, scored once.
HELDOUT_3: list[RunSpec] = [
    _like("sb3_sac_pendulum_healthy_s1", 11),
    _like("sb3_sac_pendulum_noisy_batch16_s4", 12),
    _like("sb3_sac_pendulum_noisy_lr3e3_s7", 11),
    _like("sb3_sac_invpendulum_healthy_s1", 5),
    _like("sb3_ppo_cartpole_healthy_s1", 11),
    _like("sb3_ppo_cartpole_healthy_s1", 12),
    _like("sb3_ppo_cartpole_noisy_nsteps8_s6", 11),
    _like("sb3_ppo_acrobot_healthy_s1", 4),
    _like("canary_sac_pendulum_healthy_s1", 4),
    _like("sb3_sac_pendulum_low_target_entropy_s1", 11),
    _like("sb3_sac_pendulum_tau1_lr_s1", 11),
    _like(
        "sb3_sac_pendulum_high_lr_s2",
        11,
        signatures=("q_divergence",),
        note="made as sb3_sac_pendulum_high_lr_s2, another seed, and labelled return_crash; the critic diverged "
        "(|Q| 3x10^6-fold) and SB3 stopped at step 5645 on a NaN policy before the return had fallen: "
        "relabelled q_divergence by the outcome rule",
    ),
    _like("sb3_sac_pendulum_reward_flip_resume_s3", 11),
    _like("sb3_sac_pendulum_nan_reward_s1", 3),
    _like("sb3_sac_invpendulum_reward_change_s1", 3),
    _like("sb3_ppo_cartpole_epochs_lr_s1", 11),
    _like(
        "sb3_ppo_cartpole_reward_change_s3",
        12,
        label="healthy",
        signatures=(),
        note="made as sb3_ppo_cartpole_reward_change_s3, another seed, and labelled a collapse; by the end the "
        "episodes kept 73% of their length and never stayed low: healthy by outcome",
    ),
    _like("canary_ppo_cartpole_resume_epochs_lr_s2", 7),
    _like("canary_sac_pendulum_resume_tau1_s1", 5),
    _like("canary_sac_pendulum_resume_low_target_entropy_s2", 6),
]
RUNS += [replace(r, split="heldout3") for r in HELDOUT_3]

# --- the fourth held-out batch: more evidence for the detectors of the third (no change in between), specified
# and labelled before they were trained, seeds no earlier run of their kind used, scored once.
HELDOUT_4: list[RunSpec] = [
    _like("sb3_sac_pendulum_healthy_s1", 13),
    _like("sb3_sac_pendulum_noisy_batch16_s4", 13),
    _like("sb3_sac_pendulum_noisy_lr3e3_s7", 13),
    _like("sb3_sac_invpendulum_healthy_s1", 6),
    _like("sb3_ppo_cartpole_healthy_s1", 13),
    _like("sb3_ppo_cartpole_noisy_nsteps8_s6", 13),
    _like("sb3_ppo_acrobot_healthy_s1", 5),
    _like("canary_sac_pendulum_healthy_s1", 5),
    _like("canary_ppo_cartpole_healthy_s1", 5),
    _like("sb3_sac_invpendulum_healthy_s1", 7),
    _like("sb3_sac_pendulum_low_target_entropy_s1", 13),
    _like("sb3_sac_pendulum_tau1_lr_s1", 13),
    _like("sb3_sac_pendulum_reward_flip_resume_s3", 13),
    _like("sb3_sac_pendulum_nan_reward_s1", 4),
    _like(
        "sb3_sac_invpendulum_reward_change_s1",
        4,
        label="healthy",
        signatures=(),
        note="made as sb3_sac_invpendulum_reward_change_s1, another seed, and labelled a collapse; by the end "
        "the episodes kept 71% of their length and never stayed low: healthy by outcome",
    ),
    _like("sb3_ppo_cartpole_epochs_lr_s1", 14),
    _like("sb3_ppo_cartpole_epochs_s4", 14),
    _like("sb3_ppo_cartpole_reward_change_s3", 14),
    _like("canary_ppo_cartpole_resume_epochs_lr_s2", 8),
    _like("canary_sac_pendulum_resume_tau1_s1", 6),
]
RUNS += [replace(r, split="heldout4") for r in HELDOUT_4]


class _JsonlPoints(KVWriter):
    """An SB3 logger output format that writes every scalar as one JSON Lines point."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        now = time.time()
        for key, value in key_values.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                try:
                    value = float(value)  # numpy scalars
                except (TypeError, ValueError):
                    continue
            point = {"step": int(step), "wall_time": round(now, 4), "key": key, "value": float(value)}
            self.stream.write(json.dumps(point) + "\n")

    def close(self) -> None:
        self.stream.close()


def _make_env(spec: RunSpec, switch: dict[str, Any]) -> Any:
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    class RewardChange(gym.Wrapper):
        """Changes the reward the agent trains on once `switch["on"]`; Monitor inside keeps the original."""

        def step(self, action: Any) -> Any:
            obs, reward, terminated, truncated, info = self.env.step(action)
            if switch["on"]:
                kind = switch["kind"]
                if kind == "reward_scale":
                    reward = float(reward) * switch["value"]
                elif kind == "reward_alive_penalty":
                    reward = switch["value"]
                elif kind == "nan_reward" and not switch.get("fired"):
                    reward = float("nan")
                    switch["fired"] = True
            return obs, reward, terminated, truncated, info

    def factory() -> Any:
        env = gym.make(spec.env_id)
        env = Monitor(env)
        env = RewardChange(env)
        return env

    return factory


def _sac_diagnostics(model: Any) -> dict[str, float]:
    """Policy entropy, mean Q and action saturation on a replay batch (what SB3's SAC does not log)."""
    import torch as th

    if model.replay_buffer.size() < 256:
        return {}
    batch = model.replay_buffer.sample(256, env=model._vec_normalize_env)
    with th.no_grad():
        actions, log_prob = model.actor.action_log_prob(batch.observations)
        q = th.cat(model.critic(batch.observations, actions), dim=1)
    return {
        "losses/entropy": float(-log_prob.mean()),
        "losses/qf_mean_values": float(q.mean()),
        "train/action_saturation": float((actions.abs() > 0.99).float().mean()),
    }


def _train(spec: RunSpec, out_dir: Path) -> tuple[Path, str | None]:
    import numpy as np
    import torch as th
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat
    from stable_baselines3.common.vec_env import DummyVecEnv

    th.set_num_threads(1)
    # With argument validation on (the default), a NaN reaching the policy raises inside SB3 and kills training
    # before the next log dump, so the log never shows it; off, training goes on with NaN losses, as in
    # libraries that do not validate (and as python -O runs do).
    th.distributions.Distribution.set_default_validate_args(
        not (spec.intervention and spec.intervention.kind == "nan_reward")
    )
    switch: dict[str, Any] = {"on": False, "kind": spec.intervention.kind if spec.intervention else ""}
    if spec.intervention:
        switch.update(spec.intervention.params)
    venv = DummyVecEnv([_make_env(spec, switch) for _ in range(spec.n_envs)])
    cls = SAC if spec.algo == "sac" else PPO
    model = cls(
        "MlpPolicy", venv, seed=spec.seed, verbose=0, stats_window_size=spec.stats_window, **spec.hparams
    )

    tmp = Path(tempfile.mkdtemp(prefix="collapse_log_"))
    if spec.tb:
        fmt: Any = TensorBoardOutputFormat(str(tmp))
    else:
        fmt = _JsonlPoints(gzip.open(tmp / f"{spec.name}.jsonl.gz", "wt"))  # noqa: SIM115 - the logger closes it
    model.set_logger(Logger(str(tmp), [fmt]))

    class Driver(BaseCallback):
        """Applies the intervention at its step and, for SAC, logs at a fixed env-step cadence."""

        def __init__(self) -> None:
            super().__init__()
            self.next_log = spec.log_every
            self.start = time.time()

        def _intervene(self) -> None:
            iv = spec.intervention
            assert iv is not None
            switch["on"] = True
            new_lr = iv.params.get("lr") if iv.kind != "lr" else iv.params["value"]
            if iv.kind == "target_entropy":
                model.target_entropy = float(iv.params["value"])
            if iv.kind == "tau":
                model.tau = float(iv.params["value"])
            if iv.params.get("reset_buffer"):
                model.replay_buffer.reset()  # what a resume without the saved buffer starts from
            if iv.kind == "n_epochs":
                model.n_epochs = int(iv.params["value"])
            if new_lr is not None:
                lr = float(new_lr)
                model.learning_rate = lr
                model.lr_schedule = lambda _progress: lr  # SB3 resets optimizer lrs from this every update
                for opt in (
                    [model.policy.optimizer]
                    if spec.algo == "ppo"
                    else [
                        model.actor.optimizer,
                        model.critic.optimizer,
                        model.ent_coef_optimizer,
                    ]
                ):
                    if opt is not None:
                        for group in opt.param_groups:
                            group["lr"] = lr

        def _on_step(self) -> bool:
            iv = spec.intervention
            if iv and not switch["on"] and self.num_timesteps >= iv.at_step:
                self._intervene()
            if iv and iv.kind == "slowdown" and switch["on"]:
                time.sleep(iv.params["sleep_s"])
            if spec.algo == "sac" and self.num_timesteps >= self.next_log:
                self.next_log += spec.log_every
                for key, value in _sac_diagnostics(model).items():
                    self.logger.record(key, value)
                infos = list(model.ep_info_buffer)
                if infos:
                    self.logger.record("rollout/ep_rew_mean", float(np.mean([e["r"] for e in infos])))
                    self.logger.record("rollout/ep_len_mean", float(np.mean([e["l"] for e in infos])))
                elapsed = max(time.time() - self.start, 1e-9)
                self.logger.record(
                    "time/fps", int(self.num_timesteps / elapsed)
                )  # SB3's own (cumulative) fps
                self.logger.dump(self.num_timesteps)
            return True

    # SAC: the callback dumps every log_every steps; PPO: SB3 dumps after every rollout.
    log_interval = 10**9 if spec.algo == "sac" else 1
    ended: str | None = None
    try:
        model.learn(total_timesteps=spec.total_timesteps, callback=Driver(), log_interval=log_interval)
    except (
        ValueError
    ) as exc:  # a NaN that reached the policy: SB3's distribution refuses it and training dies
        ended = f"training stopped at step {model.num_timesteps}: {str(exc).splitlines()[0][:120]}"
    model.logger.close()
    venv.close()

    out_dir.mkdir(parents=True, exist_ok=True)
    if spec.tb:
        target = out_dir / spec.name
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir()
        for f in tmp.glob("events.out.tfevents.*"):
            shutil.copy(f, target / f.name)
    else:
        target = out_dir / f"{spec.name}.jsonl.gz"
        shutil.copy(tmp / f"{spec.name}.jsonl.gz", target)
    shutil.rmtree(tmp, ignore_errors=True)
    return target, ended


def _canary_train(config: dict[str, Any], workdir: Path, name: str, checkpoints: bool) -> Path:
    """One `canary train` process; returns its JSON Lines log."""
    import subprocess

    import yaml

    cfg_path = workdir / f"{name}.yaml"
    cfg_path.write_text(yaml.safe_dump(config))
    log = workdir / f"{name}.jsonl"
    cmd = [sys.executable, "-m", "canary.cli", "train", str(cfg_path), "--log-jsonl", str(log), "--quiet"]
    if checkpoints:
        cmd += ["--checkpoint-dir", str(workdir / "checkpoints")]
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parent.parent)
    return log


def _train_canary(spec: RunSpec, out_dir: Path) -> tuple[Path, str | None]:
    """A Canary run; a collapse resumes the same run's checkpoint at the onset with the changed settings."""
    tmp = Path(tempfile.mkdtemp(prefix="collapse_log_"))
    algo = spec.algo.removeprefix("canary_")
    base: dict[str, Any] = {
        "algo": algo,
        "env": {"id": spec.env_id, "num_envs": spec.n_envs},
        "total_timesteps": spec.total_timesteps,
        "seed": spec.seed,
        "torch_threads": 1,
        "device": "cpu",
        "log_every_steps": spec.log_every,
        algo: dict(spec.hparams),
        "eval": {"every_steps": 1000 if algo == "sac" else 5000, "episodes": 3},
    }
    iv = spec.intervention
    if iv is None:
        lines = _canary_train(base, tmp, spec.name, checkpoints=False).read_text().splitlines()
    else:
        first = {**base, "checkpoint": {"every_steps": iv.at_step, "keep_last": 5}}
        first_log = _canary_train(first, tmp, spec.name + "_a", checkpoints=True)
        ckpts = sorted((tmp / "checkpoints").glob("*.pt"))
        at = [c for c in ckpts if int(c.stem.split("_")[-1]) == iv.at_step]
        if not at:
            raise RuntimeError(f"no checkpoint at step {iv.at_step} (have {[c.name for c in ckpts]})")
        second = {**base, "resume_from": str(at[0]), algo: {**base[algo], **iv.params}}
        second_log = _canary_train(second, tmp, spec.name + "_b", checkpoints=False)
        # The run's history is the first run up to the checkpoint, then the resumed run.
        lines = [ln for ln in first_log.read_text().splitlines() if json.loads(ln)["step"] <= iv.at_step]
        lines += [ln for ln in second_log.read_text().splitlines() if json.loads(ln)["step"] > iv.at_step]
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{spec.name}.jsonl.gz"
    with gzip.open(target, "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return target, None


def _manifest_entry(spec: RunSpec, path: Path, seconds: float) -> dict[str, Any]:
    entry = asdict(spec)
    entry["file"] = path.name
    entry["onset_step"] = (
        spec.intervention.at_step if spec.intervention and spec.label == "collapse" else None
    )
    entry["signatures"] = list(spec.signatures)
    entry["command"] = f"python bench/make_collapse_logs.py --only {spec.name}"
    entry["train_seconds"] = round(seconds, 1)
    return entry


# Each held-out batch's first score (`python bench/bench_collapse.py` at the commit named), kept because later
# detector changes looked at the batch: the figures the detectors earned before anyone tuned them on it.
FIRST_SCORES = [
    "heldout1 (20 runs), detectors of commit 74ae512, labels by the final-10% rule: recall 0.89 (8 of 9), "
    "false alarms 3 of 11 healthy runs (2 critical), median delay 4.9% (baseline 5.0%); paired delay 4.9% vs "
    "5.2% over the 6 collapses both found. With the stretch rule's one relabel (sb3_sac_pendulum_tau1_s6): recall "
    "0.90, false alarms 2 of 10, median delay 6.3% (baseline 5.0%).",
    "heldout2 (21 runs, 1 excluded), the same detectors: recall 0.80 (8 of 10), false alarms 4 of 10 healthy runs "
    "(2 critical), median delay 2.9% (baseline 4.0%); paired delay 2.7% vs 4.0% over 7. The false alarms were "
    "return/length warnings on PPO CartPole runs with deep dips that recovered, and a tau = 1 SAC run whose "
    "return fell and climbed back; the detectors were then changed (commit 5219e6c).",
    "heldout3 (20 runs), detectors of commit 5219e6c (since then only made faster, with the same output on the "
    "whole set): recall 1.00 (10 of 10; baseline 0.90), "
    "false alarms 1 of 10 healthy runs (baseline 10 of 10): a noisy SAC run whose return fell back in early "
    "learning (steps 1,400-1,700 of 10,000); median delay 3.0% (baseline 4.0%); paired delay 3.0% vs 4.0% over "
    "the 9 collapses both found (Canary faster on 7, the baseline on 1).",
    "heldout4 (20 runs), the same detectors: recall 0.89 (8 of 9; baseline 0.67; the miss is a PPO run given 200 "
    "epochs that ended at 42% of its progress without ever staying low), false alarms 1 of 11 healthy runs, a "
    "warning (baseline 11 of 11): an SAC entropy warning on an InvertedPendulum run whose reward change lowered "
    "its entropy 0.7 nats, under the outcome rule's 1 nat; median delay 3.3% (baseline 4.0%); paired 3.3% vs "
    "4.0% over 6. Batches 3 and 4 together (19 collapses, 21 healthy): recall 0.95 (baseline 0.79), false "
    "alarms 2 of 21 (baseline 21 of 21), median delay 3.0% (baseline 4.0%), paired 3.0% vs 4.0% over 15 "
    "(Canary faster on 11, the baseline on 2).",
]


def write_manifest_md(manifest: dict[str, Any], path: Path) -> None:
    """A table of the runs for people; MANIFEST.json beside it is what the benchmark reads."""
    lines = [
        "# Labelled collapse logs",
        "",
        "Real training logs of Stable-Baselines3 and of Canary's own trainers (no value was written by hand). A",
        "collapsing run was made to collapse by an intervention at `onset_step`; its labelled signatures are the",
        "ones that intervention caused, checked against the log by one fixed rule",
        "(`python bench/make_collapse_logs.py --outcomes`; an intervention that did not collapse its run is",
        "labelled healthy by that outcome). `split`: `tuning` runs were looked at while the detectors were first",
        "adjusted; each `heldoutN` batch was specified and labelled before it was trained and scored once with the",
        "detectors of that time (its first score is below). heldout1 and heldout2 were looked at when the detectors",
        "changed after them (commit 5219e6c); heldout3 and heldout4 have not been. `excluded` runs: kept, not scored.",
        "Remake any run with its command (one CPU thread; SAC runs take one to three minutes on an idle core).",
        "Formats: `*.jsonl.gz` holds JSON Lines points; a directory holds SB3's TensorBoard event file.",
        "",
        "First scores of the held-out batches:",
        "",
        *[f"- {line}" for line in FIRST_SCORES],
        "",
        "| run | split | label | signatures | onset | steps | env | intervention | note | command |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, e in manifest["runs"].items():
        iv = e["intervention"]
        what = f"{iv['kind']} {iv['params']}" if iv else "-"
        lines.append(
            f"| {name} | {e.get('split', 'tuning')} | {e['label']} | {', '.join(e['signatures']) or '-'} | {e['onset_step'] or '-'} | "
            f"{e['total_timesteps']} | {e['env_id']} ({e['algo']}, {e['n_envs']} env) | {what} | {e['note'] or '-'} | "
            f"`{e['command']}` |"
        )
    path.write_text("\n".join(lines) + "\n")


def _series(points: list[Any], signal: str) -> list[tuple[int, float]]:
    """One canonical signal's finite points in step order, from its eval key where there is one."""
    import math

    from rl.collapse import names

    keys: dict[str, Any] = {}
    for p in points:
        sgl = names.signal_for(p.key)
        if sgl is not None and sgl.name == signal:
            keys[p.key] = sgl
    if not keys:
        return []
    key = sorted(keys, key=lambda k: keys[k].source != "eval")[0]
    sign = keys[key].sign
    return sorted((p.step, p.value * sign) for p in points if p.key == key and math.isfinite(p.value))


def outcome(entry: dict[str, Any], log_dir: Path) -> dict[str, Any]:
    """What a run's log shows happened, against its label: the check a label by intervention must pass.

    Performance (return; episode length where the label names it) "collapsed" when its median over the last
    10% of the run keeps less than half of the progress the run had made before the onset, or when it stayed
    below a quarter of the progress it had made so far for a stretch of at least 20% of the run (the issue's
    "far below the run's own best, and staying there"; a collapse the run climbed out of only near its end is
    still one). Progress: a 5-point running median above the median of the first 5% (or the first point, for
    sparse evals); the last 10% of its points, for a run that stopped early. The entropy "collapsed" when it
    ends more than 1 nat below its level before the onset and alpha ended at least ten-fold lower; Q "diverged"
    when a 3-point median of |Q| after the onset passes ten times its largest magnitude before; non-finite when
    a watched series (losses, Q, alpha, …) holds a NaN or infinity at or after the onset. A collapse
    label whose signature did not happen is relabelled by outcome (the MANIFEST notes say so for every such
    run). The first held-out batch was labelled by the final-10% rule alone, which called a run whose return
    sat at the random policy's level for 30% of the run healthy; the stretch rule was added then, and every
    label was rechecked with it (the second held-out batch was labelled by it from the start).
    """
    import math
    import statistics

    from canary.logreaders import read_points
    from rl.collapse import names

    points = list(read_points(log_dir / entry["file"]))
    total = max(p.step for p in points)
    onset = entry["onset_step"] or (entry["intervention"] or {}).get("at_step") or total
    out: dict[str, Any] = {"run": entry["name"], "label": entry["label"]}

    def retained(signal: str) -> tuple[float | None, float | None]:
        series = _series(points, signal)
        if len(series) < 10:
            return None, None
        early = [v for s, v in series if s <= 0.05 * total] or [series[0][1]]  # sparse evals: the first one
        base = statistics.median(early)
        before = [v for s, v in series if s <= onset]
        if len(before) < 5:
            return None, None
        best = max(statistics.median(before[i : i + 5]) for i in range(len(before) - 4))
        final = statistics.median(v for _, v in series[-max(1, len(series) // 10) :])
        # the longest stretch (fraction of the run) below a quarter of the progress made so far
        start = onset if onset < total else 0.05 * total
        running, since, longest = None, None, 0.0
        for i in range(4, len(series)):
            step = series[i][0]
            level = statistics.median(v for _, v in series[i - 4 : i + 1])
            running = level if running is None else max(running, level)
            low = step > start and running > base and (level - base) < 0.25 * (running - base)
            if low and since is None:
                since = step
            if since is not None:
                longest = max(longest, (step - since) / total)
            if not low:
                since = None
        return ((final - base) / (best - base) if best > base else None), longest

    (out["return_retained"], out["return_low_stretch"]) = retained(names.RETURN)
    (out["episode_len_retained"], out["episode_len_low_stretch"]) = retained(names.EPISODE_LEN)

    def crashed(kind: str) -> bool:
        r, stretch = out[f"{kind}_retained"], out[f"{kind}_low_stretch"]
        return (r is not None and r < 0.5) or (stretch is not None and stretch >= 0.2)

    entropy, alpha = _series(points, names.ENTROPY), _series(points, names.ALPHA)
    if [1 for s, _ in entropy if s <= onset] and [1 for s, _ in alpha if s <= onset]:
        h_before = statistics.median([v for s, v in entropy if s <= onset][-10:])
        h_after = statistics.median([v for _, v in entropy[-max(1, len(entropy) // 10) :]])
        a_before = statistics.median([v for s, v in alpha if s <= onset][-10:])
        a_after = statistics.median([v for _, v in alpha[-max(1, len(alpha) // 10) :]])
        out["entropy_drop_nats"] = h_before - h_after
        out["alpha_ratio"] = a_after / a_before if a_before > 0 else None
    q = _series(points, names.Q_VALUE)
    if [1 for s, _ in q if s <= onset]:
        q_before = max(abs(v) for s, v in q if s <= onset)
        after = [abs(v) for s, v in q if s > onset]
        peaks = [statistics.median(after[i : i + 3]) for i in range(max(0, len(after) - 2))]
        out["q_growth"] = max(peaks) / q_before if peaks and q_before > 0 else None
    happened = {
        "return_crash": crashed("return"),
        "episode_length_crash": crashed("episode_len"),
        "sac_entropy_collapse": out.get("entropy_drop_nats", 0) > 1.0
        and (out.get("alpha_ratio") or 1) <= 0.1,
        "q_divergence": (out.get("q_growth") or 0) >= 10,
        "non_finite": any(
            p.step >= onset and not math.isfinite(p.value) and names.watched_for_non_finite(p.key)
            for p in points
        ),
    }
    out["labelled"] = {s: happened.get(s) for s in entry["signatures"]}
    out["unlabelled_but_seen"] = [s for s, seen in happened.items() if seen and s not in entry["signatures"]]
    return out


def main(argv: list[str] | None = None) -> int:
    """Train the runs that are asked for (or missing) one after another and update the MANIFEST."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="run names to (re)make")
    parser.add_argument("--list", action="store_true", help="print the runs and their labels")
    parser.add_argument("--out", type=Path, default=OUT_DIR)
    parser.add_argument(
        "--outcomes", action="store_true", help="print what each run's log shows against its label, and exit"
    )
    args = parser.parse_args(argv)
    if args.outcomes:
        runs = json.loads((args.out / "MANIFEST.json").read_text())["runs"]
        for entry in runs.values():
            print(
                json.dumps(
                    {
                        k: (round(v, 3) if isinstance(v, float) else v)
                        for k, v in outcome(entry, args.out).items()
                    }
                )
            )
        return 0

    by_name = {r.name: r for r in RUNS}
    if args.list:
        for r in RUNS:
            onset = r.intervention.at_step if r.intervention else "-"
            print(f"{r.name:45s} {r.label:9s} {','.join(r.signatures) or '-':40s} onset={onset}")
        return 0
    unknown = [n for n in args.only or [] if n not in by_name]
    if unknown:
        print(f"unknown run(s): {', '.join(unknown)}", file=sys.stderr)
        return 2

    manifest_path = args.out / "MANIFEST.json"
    manifest: dict[str, Any] = (
        json.loads(manifest_path.read_text()) if manifest_path.exists() else {"runs": {}}
    )
    # Labels live in RUNS: refresh them (and the notes) in entries made earlier, keeping their measured fields.
    for spec in RUNS:
        old = manifest["runs"].get(spec.name)
        if old is not None:
            fresh = _manifest_entry(spec, args.out / old["file"], old["train_seconds"])
            manifest["runs"][spec.name] = {**fresh, "ended": old.get("ended", "completed")}
    manifest["runs"] = {r.name: manifest["runs"][r.name] for r in RUNS if r.name in manifest["runs"]}
    if manifest["runs"]:
        manifest_path.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
        write_manifest_md(manifest, args.out / "MANIFEST.md")
    # Cheapest first (PPO on CartPole takes seconds, SAC minutes), so an interrupted remake keeps the most runs.
    for spec in sorted(RUNS, key=lambda r: (r.algo != "ppo", r.algo.startswith("canary"))):
        exists = spec.name in manifest["runs"] and (args.out / manifest["runs"][spec.name]["file"]).exists()
        if args.only is not None and spec.name not in args.only:
            continue
        if args.only is None and exists:
            continue
        t0 = time.time()
        path, ended = (
            _train_canary(spec, args.out) if spec.algo.startswith("canary") else _train(spec, args.out)
        )
        seconds = time.time() - t0
        manifest["runs"][spec.name] = _manifest_entry(spec, path, seconds)
        manifest["runs"][spec.name]["ended"] = ended or "completed"
        manifest["runs"] = {r.name: manifest["runs"][r.name] for r in RUNS if r.name in manifest["runs"]}
        manifest_path.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
        write_manifest_md(manifest, args.out / "MANIFEST.md")
        print(f"{spec.name}: {seconds:.0f} s -> {path.name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
