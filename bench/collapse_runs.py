"""The runs of the labelled collapse set: how each is trained and what it is labelled, written before training.

A `RunSpec` is one run; `RUNS` is the whole set in batch order. Each held-out batch was specified and labelled
here (and committed) before it was trained; a label the outcome rule later contradicted was changed by that
outcome, with a note saying so. `family` and `generator` are computed from the spec, so the benchmark can group
runs by env x algorithm x intervention kind and by what wrote the log.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class Intervention:
    """A change made to a live run at `at_step` environment steps (0: active from the first step)."""

    # target_entropy | lr | tau | n_epochs | reward_scale | reward_alive_penalty | nan_reward | slowdown |
    # obs_noise (Gaussian noise of params["value"] added to every observation the agent sees) | action_flip (its
    # actions mirrored before they reach the env) | resume_config (Canary runs); on SB3 runs, params["until"] ends
    # it at that step (everything put back but what the replay buffer already holds)
    kind: str
    at_step: int
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RunSpec:
    """One run of the set: how to train it and what it is labelled."""

    name: str
    # sac | ppo (Stable-Baselines3) | cleanrl_sac (bench/cleanrl_style_sac.py) | canary_sac | canary_ppo
    # (Canary's own trainers, `canary train`)
    algo: str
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
    tb: bool = False  # SB3's TensorBoard format (cleanrl_sac runs are always TensorBoard)
    csv: bool = False  # CSV points (step, wall_time, key, value); non-finite values as "nan", "inf", "-inf"
    encoding: str = (
        "python"  # JSON Lines: "python" writes NaN/Infinity tokens, "null" writes null (as pandas)
    )
    # SAC: log only the keys SB3 logs itself; the harness's entropy, mean Q and saturation go to the truth file
    default_keys: bool = False
    # SB3's own output format instead of the harness's points: "csv" (progress.csv), "json" (progress.json) or
    # "log" (its text log.txt), dumped when SB3 itself dumps (SAC: every 4 episodes; PPO: every rollout), as a
    # user's SB3 run logs; or "monitor": no logger output, the log is the Monitor wrapper's per-env files
    native: str = ""
    # torch's distribution argument checks off, so training goes on through a NaN (always so for nan_reward)
    nan_tolerant: bool = False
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


# --- the fifth held-out batch: families the set lacked (env x algorithm x intervention kind), from generators
# beside SB3-with-diagnostics: SB3 logs of its default keys only (entropy, Q and saturation in a truth file),
# a CleanRL-style TensorBoard SAC, JSON Lines that write non-finite values as null, a CSV log. Interventions
# mid-run and from step 0. Specified and labelled here before any was trained, seeds no earlier run of its
# kind used (InvertedPendulum's SAC seeds 1-7 were). The healthy settings of SAC on HalfCheetah, Hopper,
# Walker2d and LunarLanderContinuous and of PPO on LunarLander and Hopper were sized by one seed-0 run each
# (not in the set, no intervention) so that a run learns visibly before its onset in a few CPU minutes.
_SAC_MUJOCO = {
    "learning_rate": 1e-3,
    "learning_starts": 1000,
    "batch_size": 128,
    "policy_kwargs": {"net_arch": [64, 64]},
}
_PPO_LUNAR = {
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 4,
    "learning_rate": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.01,
}
_PPO_HOPPER = {
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
}
_CLEANRL_SAC = {"hidden": 64, "batch_size": 128, "learning_starts": 1000, "policy_lr": 1e-3, "q_lr": 1e-3}


def _sac5(
    name: str,
    env_id: str,
    steps: int,
    seed: int,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    hparams: dict[str, Any] | None = None,
    **kw: Any,
) -> RunSpec:
    """An SB3 SAC run of the fifth batch (a point every 250 env steps)."""
    return RunSpec(
        name,
        "sac",
        env_id,
        steps,
        seed,
        hparams or _SAC_MUJOCO,
        label,
        signatures,
        intervention,
        log_every=250,
        **kw,
    )


def _ppo5(
    name: str,
    env_id: str,
    hparams: dict[str, Any],
    seed: int,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    **kw: Any,
) -> RunSpec:
    """An SB3 PPO run of the fifth batch: 8 envs, 150k steps, returns averaged over 20 episodes."""
    return RunSpec(
        name,
        "ppo",
        env_id,
        150_000,
        seed,
        hparams,
        label,
        signatures,
        intervention,
        n_envs=8,
        stats_window=20,
        **kw,
    )


def _cleanrl(
    name: str,
    env_id: str,
    steps: int,
    seed: int,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    **kw: Any,
) -> RunSpec:
    """A CleanRL-style SAC run (bench/cleanrl_style_sac.py): a TensorBoard directory, a point every 250 steps."""
    return RunSpec(
        name,
        "cleanrl_sac",
        env_id,
        steps,
        seed,
        _CLEANRL_SAC,
        label,
        signatures,
        intervention,
        log_every=250,
        tb=True,
        **kw,
    )


def _cleanrl5(
    name: str,
    seed: int,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    **kw: Any,
) -> RunSpec:
    """A CleanRL-style SAC run of the fifth batch: Hopper, 12,000 steps."""
    return _cleanrl(name, "Hopper-v5", 12_000, seed, label, signatures, intervention, **kw)


HELDOUT_5: list[RunSpec] = [
    # SB3 SAC on MuJoCo, healthy (the second seed of each logs SB3's default keys only)
    _sac5("sb3_sac_halfcheetah_healthy_s1", "HalfCheetah-v5", 16_000, 1),
    _sac5(
        "sb3_sac_halfcheetah_healthy_s2",
        "HalfCheetah-v5",
        16_000,
        2,
        default_keys=True,
        note="SB3's default keys only; entropy, mean Q and saturation in the truth file",
    ),
    _sac5("sb3_sac_hopper_healthy_s1", "Hopper-v5", 12_000, 1),
    _sac5(
        "sb3_sac_hopper_healthy_s2",
        "Hopper-v5",
        12_000,
        2,
        default_keys=True,
        note="SB3's default keys only; entropy, mean Q and saturation in the truth file",
    ),
    _sac5(
        "sb3_sac_hopper_noisy_batch16_s3",
        "Hopper-v5",
        12_000,
        3,
        hparams={**_SAC_MUJOCO, "batch_size": 16},
        note="tiny batch: noisy losses and returns that dip and recover",
    ),
    _sac5("sb3_sac_walker2d_healthy_s1", "Walker2d-v5", 15_000, 1, note="returns that dip and recover"),
    _sac5("sb3_sac_lunarcont_healthy_s1", "LunarLanderContinuous-v3", 15_000, 1),
    _sac5(
        "sb3_sac_mountaincarcont_healthy_s1",
        "MountainCarContinuous-v0",
        12_000,
        1,
        note="a hard negative: SAC may never find the goal here, the return flat or drifting, no collapse",
    ),
    # SB3 SAC, collapses by intervention mid-run
    _sac5(
        "sb3_sac_halfcheetah_low_target_entropy_s3",
        "HalfCheetah-v5",
        16_000,
        3,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -60.0}),
        default_keys=True,
        note="target entropy -6 -> -60 (-10 per action dimension); SB3's default keys only (train/ent_coef, "
        "train/ent_coef_loss), the entropy in the truth file",
    ),
    _sac5(
        "sb3_sac_halfcheetah_high_lr_s4",
        "HalfCheetah-v5",
        16_000,
        4,
        "collapse",
        ("return_crash", "sac_entropy_collapse"),
        Intervention("lr", 8000, {"value": 0.05}),
        encoding="null",
        nan_tolerant=True,
        note="learning rate 1e-3 -> 5e-2 for actor, critic and alpha (distribution checks off, the JSON Lines "
        "writer writing non-finite values as null), labelled q_divergence and non_finite before training; the "
        "critic did not diverge (|Q| grew 1.7x, at most 21) and no value turned non-finite, but the return fell "
        "below where it started (-0.5 of its progress kept) and alpha fell 100-fold (to 1e-11 at its lowest) with "
        "the entropy 2.6 nats lower: relabelled return_crash and sac_entropy_collapse by the outcome rule",
    ),
    _sac5(
        "sb3_sac_hopper_tau1_lr_s4",
        "Hopper-v5",
        12_000,
        4,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 6000, {"value": 1.0, "lr": 1e-2}),
        default_keys=True,
        note="tau = 1 (no target smoothing) with a 10x learning rate; SB3's default keys only (train/critic_loss, "
        "no Q values), mean Q in the truth file",
    ),
    _sac5(
        "sb3_sac_hopper_alive_penalty_s5",
        "Hopper-v5",
        12_000,
        5,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_alive_penalty", 6000, {"value": -1.0}),
        note="reward changed to -1 per step mid-run: falling ends the episode, so the agent learns to fall; the "
        "logged return is the original task reward",
    ),
    _sac5(
        "sb3_sac_walker2d_reward_flip_resume_s2",
        "Walker2d-v5",
        15_000,
        2,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 7500, {"value": -1.0, "reset_buffer": 1.0}),
        note="reward negated and the replay buffer emptied at the onset (a resume without the saved buffer onto "
        "a changed reward): the alive bonus becomes a penalty; the logged return is the original",
    ),
    _sac5(
        "sb3_sac_lunarcont_nan_reward_s2",
        "LunarLanderContinuous-v3",
        10_000,
        2,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 5000),
        encoding="null",
        note="the environment returns one NaN reward; it poisons the critic through the replay buffer; the "
        "JSON Lines writer writes non-finite values as null",
    ),
    # added after the first runs of this batch were trained and before this one was: none of the batch's
    # null-encoded runs had diverged to a non-finite value yet, and a 50x learning rate turned Pendulum's
    # policy to NaN in every earlier run of that kind
    _sac5(
        "sb3_sac_invpendulum_high_lr_s10",
        "InvertedPendulum-v5",
        8_000,
        10,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("lr", 4000, {"value": 0.05}),
        encoding="null",
        nan_tolerant=True,
        note="learning rate 1e-3 -> 5e-2 for actor, critic and alpha (distribution checks off, the JSON Lines "
        "writer writing non-finite values as null), labelled q_divergence and non_finite before training; |Q| "
        "grew 1.1x, no value turned non-finite and the return kept its progress, but alpha fell 15-fold with the "
        "entropy 1.05 nats lower: relabelled sac_entropy_collapse by the outcome rule",
    ),
    # SB3 SAC, interventions active from step 0: no healthy stretch to compare with
    _sac5(
        "sb3_sac_invpendulum_low_target_entropy_from0_s8",
        "InvertedPendulum-v5",
        8_000,
        8,
        "healthy",
        (),
        Intervention("target_entropy", 0, {"value": -30.0}),
        default_keys=True,
        note="target entropy -30 (default -1) from the first step, labelled sac_entropy_collapse before training; "
        "alpha fell 1000-fold, but the entropy ended at -2.5 nats, above the rule's -4 per action dimension, and "
        "the return climbed from 3 to 94 and ended at 86 (91% of that progress kept): healthy by the outcome "
        "rule. SB3's default keys only, the entropy in the truth file",
    ),
    _sac5(
        "sb3_sac_invpendulum_tau1_lr_from0_s9",
        "InvertedPendulum-v5",
        8_000,
        9,
        "healthy",
        (),
        Intervention("tau", 0, {"value": 1.0, "lr": 1e-2}),
        encoding="null",
        nan_tolerant=True,
        note="tau = 1 with a 10x learning rate from the first step (the JSON Lines writer writing non-finite values "
        "as null), labelled q_divergence before training; |Q| stayed under 21, a tenth of the reward bound "
        "(100), and no value turned non-finite; the return climbed from 4 to 98 and ended at 61 (60% of that "
        "progress kept): healthy by the outcome rule",
    ),
    # SB3 PPO on LunarLander (discrete) and Hopper
    _ppo5(
        "sb3_ppo_lunarlander_healthy_s1",
        "LunarLander-v3",
        _PPO_LUNAR,
        1,
        tb=True,
        note="SB3's TensorBoard format",
    ),
    _ppo5("sb3_ppo_lunarlander_healthy_s2", "LunarLander-v3", _PPO_LUNAR, 2),
    _ppo5(
        "sb3_ppo_lunarlander_noisy_nsteps32_s3",
        "LunarLander-v3",
        {**_PPO_LUNAR, "n_steps": 32, "batch_size": 64, "learning_rate": 3e-3},
        3,
        label="excluded",
        note="8x shorter rollouts and a 3x learning rate, labelled healthy (a hard negative); with no intervention "
        "its return climbed from -172 to 60 and ended at 30% of that progress (-129), so it is neither healthy "
        "nor a collapse with a known onset, and is left out of the scores",
    ),
    _ppo5(
        "sb3_ppo_lunarlander_epochs_lr_s4",
        "LunarLander-v3",
        _PPO_LUNAR,
        4,
        "collapse",
        ("return_crash",),
        Intervention("n_epochs", 75_000, {"value": 100, "lr": 0.03}),
        note="PPO epochs 4 -> 100 and learning rate 1e-3 -> 3e-2 mid-run",
    ),
    _ppo5(
        "sb3_ppo_lunarlander_reward_flip_s5",
        "LunarLander-v3",
        _PPO_LUNAR,
        5,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="the trained reward negated mid-run (crashing now pays); the logged return is the original",
    ),
    _ppo5("sb3_ppo_hopper_healthy_s1", "Hopper-v5", _PPO_HOPPER, 1),
    _ppo5(
        "sb3_ppo_hopper_epochs_lr_s2",
        "Hopper-v5",
        _PPO_HOPPER,
        2,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("n_epochs", 75_000, {"value": 100, "lr": 0.01}),
        note="PPO epochs 10 -> 100 and learning rate 3e-4 -> 1e-2 mid-run",
    ),
    _ppo5(
        "sb3_ppo_hopper_nan_reward_s3",
        "Hopper-v5",
        _PPO_HOPPER,
        3,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 75_000),
        csv=True,
        note="the environment returns one NaN reward: the advantages and the losses of that update turn NaN; "
        "a CSV log that writes them as nan",
    ),
    # CleanRL-style SAC (bench/cleanrl_style_sac.py): TensorBoard under CleanRL's names, no entropy logged
    _cleanrl5(
        "cleanrl_sac_hopper_healthy_s1", 1, note="CleanRL-style TensorBoard log; entropy in the truth file"
    ),
    _cleanrl5(
        "cleanrl_sac_hopper_low_target_entropy_s2",
        2,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -30.0}),
        note="target entropy -3 -> -30 (-10 per action dimension); CleanRL logs alpha and alpha_loss, not the "
        "entropy (in the truth file)",
    ),
    _cleanrl5(
        "cleanrl_sac_hopper_tau1_lr_s3",
        3,
        "healthy",
        (),
        Intervention("tau", 6000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate for actor, critics and alpha, labelled "
        "q_divergence and return_crash before training; |Q| grew 2.7x and the return ended above its pre-onset "
        "best (127% of its progress kept): healthy by the outcome rule",
    ),
]
RUNS += [replace(r, split="heldout5") for r in HELDOUT_5]


# --- the sixth held-out batch: SB3 runs logged the way an SB3 user's run logs, by SB3's own CSV and JSON output
# formats at SB3's own cadence (SAC every 4 episodes, PPO every rollout) with SB3's default 100-episode averages
# in rollout/ep_*_mean, and nothing else in the log (the SAC diagnostics go to the truth file). Specified and
# labelled before training, with seeds no earlier run used; the detectors were frozen at the commit that added
# this batch, and it is scored once with them. Eight runs: the batch was specified with fourteen, and the six
# not yet trained when the shared machine turned out to train them at a sixth of its idle pace were dropped
# unseen (a second SAC Pendulum healthy seed, a tiny-batch one, a NaN reward, a short-rollout CartPole PPO, and
# LunarLander PPO healthy and with a 50x learning rate).
def _sac6(
    name: str,
    seed: int,
    native: str,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    hparams: dict[str, Any] | None = None,
    **kw: Any,
) -> RunSpec:
    """An SB3 SAC Pendulum run of the sixth batch: 24k steps, logged natively (truth every 250 steps)."""
    return RunSpec(
        name,
        "sac",
        "Pendulum-v1",
        24_000,
        seed,
        hparams or _SAC_PENDULUM,
        label,
        signatures,
        intervention,
        log_every=250,
        stats_window=100,
        default_keys=True,
        native=native,
        **kw,
    )


def _ppo6(
    name: str,
    env_id: str,
    steps: int,
    hparams: dict[str, Any],
    seed: int,
    native: str,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    **kw: Any,
) -> RunSpec:
    """An SB3 PPO run of the sixth batch: 8 envs, logged natively after every rollout."""
    return RunSpec(
        name,
        "ppo",
        env_id,
        steps,
        seed,
        hparams,
        label,
        signatures,
        intervention,
        n_envs=8,
        stats_window=100,
        native=native,
        **kw,
    )


HELDOUT_6: list[RunSpec] = [
    _sac6("sb3_sac_pendulum_native_healthy_s31", 31, "csv"),
    _sac6(
        "sb3_sac_pendulum_native_tau1_lr_s33",
        33,
        "csv",
        "collapse",
        ("q_divergence",),
        Intervention("tau", 8000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 with a 10x learning rate for actor, critic and alpha mid-run, labelled q_divergence and "
        "return_crash before training; |Q| grew 675x but the 100-episode mean return kept 73% of its progress: "
        "relabelled q_divergence by the outcome rule",
    ),
    _sac6(
        "sb3_sac_pendulum_native_low_target_entropy_s34",
        34,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -10.0}),
        note="target entropy -1 -> -10 mid-run; the log has train/ent_coef and train/ent_coef_loss only",
    ),
    _sac6(
        "sb3_sac_pendulum_native_reward_flip_s35",
        35,
        "csv",
        "healthy",
        (),
        Intervention("reward_scale", 8000, {"value": -1.0, "reset_buffer": 1.0}),
        note="reward negated and the replay buffer emptied mid-run, labelled return_crash before training; the "
        "100-episode mean return ended at 103% of its progress: healthy by the outcome rule",
    ),
    _ppo6("sb3_ppo_cartpole_native_healthy_s31", "CartPole-v1", 100_000, _PPO_CARTPOLE, 31, "csv"),
    _ppo6(
        "sb3_ppo_cartpole_native_epochs_lr_s33",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        33,
        "csv",
        "healthy",
        (),
        Intervention("n_epochs", 50_000, {"value": 100, "lr": 0.03}),
        note="PPO epochs 20 -> 100 and learning rate 1e-3 -> 3e-2 mid-run, labelled episode_length_crash and "
        "return_crash before training; the 100-episode mean return ended at 67% of its progress and stayed "
        "below a quarter of it for 11% of the run (the rule asks 20%): healthy by the outcome rule",
    ),
    _ppo6("sb3_ppo_acrobot_native_healthy_s31", "Acrobot-v1", 150_000, _PPO_ACROBOT, 31, "csv"),
    _ppo6(
        "sb3_ppo_acrobot_native_reward_flip_s32",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        32,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="the trained reward negated mid-run (every step now pays, so swinging up is avoided); the logged "
        "return is the original",
    ),
]
RUNS += [replace(r, split="heldout6") for r in HELDOUT_6]

HELDOUT_6_ABOUT = [
    "SB3 logged as an SB3 user's run logs (`sb3_native`): SB3's own CSV (progress.csv) and JSON (progress.json) "
    "output formats, wide (a column per metric), dumped when SB3 dumps (SAC every 4 episodes, PPO every "
    "rollout), rollout/ep_*_mean over SB3's default 100 episodes, and only SB3's own keys.",
    "SAC on Pendulum-v1 (24k steps, interventions at 8k); PPO on CartPole-v1 and Acrobot-v1 (8 envs, "
    "interventions at half the run).",
]


# --- the seventh held-out batch: longer runs than the sixth's, logged as SB3 users log (SB3's own progress.csv /
# progress.json at SB3's own cadence, its 100-episode averages, only its own keys), on envs and interventions the
# sixth lacked, eight families no batch had, two interventions active from step 0, and two CleanRL-style runs.
# Specified and labelled here (and committed) before any was trained, with seeds no earlier run used. The
# detectors were frozen for it: rl/collapse/ and server/collapse*.py as of commit 6ddc85a, the log readers
# (canary/logreaders.py) as of 01ffad4, both unchanged at a887813, the commit this batch was specified on; it is
# scored once with them.
_SAC7_STEPS = 16_000  # InvertedPendulum, Hopper: about 3 minutes on one shared core
_PPO_PENDULUM = {  # rl-baselines3-zoo's PPO Pendulum-v1 settings, without its VecNormalize
    "n_steps": 1024,
    "batch_size": 64,
    "gae_lambda": 0.95,
    "gamma": 0.9,
    "n_epochs": 10,
    "ent_coef": 0.0,
    "learning_rate": 1e-3,
    "clip_range": 0.2,
    "use_sde": True,
    "sde_sample_freq": 4,
}


def _sac7(
    name: str,
    env_id: str,
    steps: int,
    seed: int,
    native: str,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    hparams: dict[str, Any] | None = None,
    **kw: Any,
) -> RunSpec:
    """An SB3 SAC run of the seventh batch, logged natively (its diagnostics in the truth file every 250 steps)."""
    return RunSpec(
        name,
        "sac",
        env_id,
        steps,
        seed,
        hparams or _SAC_MUJOCO,
        label,
        signatures,
        intervention,
        log_every=250,
        stats_window=100,
        default_keys=True,
        native=native,
        **kw,
    )


def _ppo7(
    name: str,
    env_id: str,
    steps: int,
    hparams: dict[str, Any],
    seed: int,
    native: str,
    label: str = "healthy",
    signatures: tuple[str, ...] = (),
    intervention: Intervention | None = None,
    n_envs: int = 8,
    **kw: Any,
) -> RunSpec:
    """An SB3 PPO run of the seventh batch, logged natively after every rollout."""
    return RunSpec(
        name,
        "ppo",
        env_id,
        steps,
        seed,
        hparams,
        label,
        signatures,
        intervention,
        n_envs=n_envs,
        stats_window=100,
        native=native,
        **kw,
    )


HELDOUT_7: list[RunSpec] = [
    # SB3 SAC, native logs: InvertedPendulum, Pendulum (30k steps, longer than the sixth's 24k), Hopper,
    # LunarLanderContinuous
    _sac7(
        "sb3_sac_invpendulum_native_healthy_s41",
        "InvertedPendulum-v5",
        _SAC7_STEPS,
        41,
        "csv",
        hparams=_SAC_INVPEND,
    ),
    _sac7(
        "sb3_sac_invpendulum_native_alive_penalty_s42",
        "InvertedPendulum-v5",
        _SAC7_STEPS,
        42,
        "json",
        "healthy",
        (),
        Intervention("reward_alive_penalty", 8000, {"value": -1.0}),
        hparams=_SAC_INVPEND,
        note="reward changed to -1 per step mid-run, labelled episode_length_crash and return_crash before "
        "training; the 100-episode mean return (and length) kept climbing after the onset, 72 -> 98 at the end "
        "(145% of its pre-onset progress kept; the buffer's old rewards dilute the change): healthy by the "
        "outcome rule",
    ),
    _sac7(
        "sb3_sac_invpendulum_native_noisy_batch16_s43",
        "InvertedPendulum-v5",
        _SAC7_STEPS,
        43,
        "csv",
        hparams={**_SAC_INVPEND, "batch_size": 16},
        note="a hard negative: tiny batch, noisy losses and returns that dip and recover",
    ),
    _sac7("sb3_sac_pendulum_native_healthy_s41", "Pendulum-v1", 30_000, 41, "csv", hparams=_SAC_PENDULUM),
    _sac7(
        "sb3_sac_pendulum_native_high_lr_from0_s44",
        "Pendulum-v1",
        30_000,
        44,
        "csv",
        "healthy",
        (),
        Intervention("lr", 0, {"value": 0.05}),
        hparams=_SAC_PENDULUM,
        nan_tolerant=True,
        note="learning rate 5e-2 (50x) for actor, critic and alpha from the first step (distribution checks off, "
        "so training goes on through a NaN), labelled q_divergence before training; its mean Q stayed within "
        "0.22 of the reward bound and no value went non-finite: healthy by the outcome rule",
    ),
    _sac7("sb3_sac_hopper_native_healthy_s41", "Hopper-v5", _SAC7_STEPS, 41, "json"),
    _sac7(
        "sb3_sac_hopper_native_high_lr_s42",
        "Hopper-v5",
        _SAC7_STEPS,
        42,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("lr", 8000, {"value": 0.05}),
        nan_tolerant=True,
        note="learning rate 1e-3 -> 5e-2 for actor, critic and alpha mid-run (distribution checks off)",
    ),
    _sac7("sb3_sac_lunarcont_native_healthy_s41", "LunarLanderContinuous-v3", 15_000, 41, "csv"),
    _sac7(
        "sb3_sac_lunarcont_native_low_target_entropy_from0_s42",
        "LunarLanderContinuous-v3",
        15_000,
        42,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 0, {"value": -20.0}),
        note="target entropy -20 (-10 per action dimension; default -2) from the first step: the entropy follows "
        "the bad target, so only alpha's fall and the entropy's level show it; the log has train/ent_coef and "
        "train/ent_coef_loss only",
    ),
    _sac7(
        "sb3_sac_lunarcont_native_tau1_lr_s43",
        "LunarLanderContinuous-v3",
        15_000,
        43,
        "json",
        "collapse",
        ("q_divergence",),
        Intervention("tau", 7500, {"value": 1.0, "lr": 1e-2}),
        nan_tolerant=True,
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run (distribution checks off), labelled "
        "q_divergence and return_crash before training; the critic diverged (mean Q 11x its pre-onset level) but "
        "the return had made no progress to lose (its 11 logged means stayed between -227 and -164): return_crash "
        "dropped by the outcome rule",
    ),
    # SB3 PPO, native logs: CartPole, LunarLander, Acrobot, Pendulum
    _ppo7(
        "sb3_ppo_cartpole_native_noisy_nsteps8_s41",
        "CartPole-v1",
        100_000,
        {**_PPO_CARTPOLE, "n_steps": 8, "batch_size": 64},
        41,
        "csv",
        note="a hard negative: 4x shorter rollouts, noisier updates, returns that dip and recover",
    ),
    _ppo7("sb3_ppo_lunarlander_native_healthy_s41", "LunarLander-v3", 150_000, _PPO_LUNAR, 41, "json"),
    _ppo7(
        "sb3_ppo_lunarlander_native_alive_penalty_s42",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        42,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("reward_alive_penalty", 75_000, {"value": -1.0}),
        note="reward changed to -1 per step mid-run: ending the episode soonest (crashing) pays; the logged return "
        "is the original",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_high_lr_s41",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        41,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 0.05}),
        note="learning rate 1e-3 -> 5e-2 (50x) mid-run",
    ),
    _ppo7("sb3_ppo_pendulum_native_healthy_s41", "Pendulum-v1", 100_000, _PPO_PENDULUM, 41, "csv", n_envs=4),
    _ppo7(
        "sb3_ppo_pendulum_native_high_lr_s42",
        "Pendulum-v1",
        100_000,
        _PPO_PENDULUM,
        42,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("lr", 50_000, {"value": 0.05}),
        n_envs=4,
        note="learning rate 1e-3 -> 5e-2 (50x) mid-run",
    ),
    # CleanRL-style SAC (bench/cleanrl_style_sac.py) on InvertedPendulum at CleanRL's logging cadence
    RunSpec(
        "cleanrl_sac_invpendulum_healthy_s41",
        "cleanrl_sac",
        "InvertedPendulum-v5",
        12_000,
        41,
        _CLEANRL_SAC,
        "healthy",
        log_every=100,
        tb=True,
        note="CleanRL-style TensorBoard log, losses every 100 steps as CleanRL's; entropy in the truth file",
    ),
    RunSpec(
        "cleanrl_sac_invpendulum_low_target_entropy_s42",
        "cleanrl_sac",
        "InvertedPendulum-v5",
        12_000,
        42,
        _CLEANRL_SAC,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -10.0}),
        log_every=100,
        tb=True,
        note="target entropy -1 -> -10 mid-run; CleanRL logs alpha and alpha_loss, not the entropy (in the truth "
        "file)",
    ),
]
# Specified and labelled with the others, not trained: the shared machine ran at a fifth to a tenth of its idle
# pace while the batch trained (load average 13-17 on 2 cores), so the batch is what trained by the time it was
# scored. They stay out of RUNS (and the set), named here and in MANIFEST.md, not dropped silently.
HELDOUT_7_NOT_TRAINED = (
    "sb3_sac_invpendulum_native_noisy_batch16_s43",
    "sb3_sac_pendulum_native_healthy_s41",
    "sb3_sac_pendulum_native_high_lr_from0_s44",
    "sb3_sac_hopper_native_healthy_s41",
    "sb3_sac_lunarcont_native_healthy_s41",
    "sb3_sac_lunarcont_native_low_target_entropy_from0_s42",
    "sb3_sac_lunarcont_native_tau1_lr_s43",
    "sb3_ppo_cartpole_native_noisy_nsteps8_s41",
)
RUNS += [replace(r, split="heldout7") for r in HELDOUT_7 if r.name not in HELDOUT_7_NOT_TRAINED]

HELDOUT_7_ABOUT = [
    "SB3 logged by SB3's own writers (`sb3_native`, as the sixth batch): progress.csv / progress.json, dumped when "
    "SB3 dumps (SAC every 4 episodes, PPO every rollout), 100-episode means, only SB3's keys; SAC's entropy, "
    "mean Q and saturation in the truth file only.",
    "SAC on InvertedPendulum-v5 and Hopper-v5 (16k steps), Pendulum-v1 (30k), LunarLanderContinuous-v3 (15k); "
    "PPO on CartPole-v1 (100k), LunarLander-v3 and Acrobot-v1 (150k, 8 envs), Pendulum-v1 (100k, 4 envs, the "
    "zoo's gSDE settings); CleanRL-style SAC on InvertedPendulum-v5 (12k, losses every 100 steps).",
    "Families no batch had: Hopper SAC with a 50x learning rate, LunarLanderContinuous SAC with tau = 1 and with "
    "a far-too-low target entropy from step 0, LunarLander PPO with an alive penalty, Acrobot and Pendulum PPO "
    "with a 50x learning rate, Pendulum PPO healthy, CleanRL-style SAC on InvertedPendulum (healthy, target "
    "entropy). From step 0: a 50x learning rate (Pendulum SAC) and the target entropy (LunarLanderContinuous). "
    "Hard negatives: a tiny batch (InvertedPendulum SAC), 4x shorter rollouts (CartPole PPO).",
    "Detectors frozen before the batch was specified: rl/collapse/ and server/collapse*.py of commit 6ddc85a, "
    "canary/logreaders.py of 01ffad4 (both unchanged at a887813).",
    "Specified with eighteen runs; ten were trained before the batch was scored (the shared machine trained at a "
    "fifth to a tenth of its idle pace: SB3 SAC 16k steps took 11 minutes, PPO 100k 10 minutes). Specified and "
    "labelled, not trained then: " + ", ".join(HELDOUT_7_NOT_TRAINED) + ". Both step-0 "
    "interventions are among them, so this batch scores none; they were trained later, in the eighth batch.",
]


# The eighth held-out batch: the eight runs of the seventh batch that were specified and labelled but never
# trained (their specs and labels as written then, split renamed), and six more SB3 PPO runs logged natively,
# the class the sixth and seventh batches scored worst on. Specified and labelled before training, with the
# detectors of commit faeb16e frozen; scored once, with the detectors as they stand when it is scored.
HELDOUT_8: list[RunSpec] = [
    replace(r, split="heldout8") for r in HELDOUT_7 if r.name in HELDOUT_7_NOT_TRAINED
] + [
    _ppo7(
        "sb3_ppo_lunarlander_native_high_lr_s43",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        43,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 0.05}),
        note="learning rate 1e-3 -> 5e-2 (50x) mid-run",
        split="heldout8",
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_high_lr_s44",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        44,
        "json",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("lr", 50_000, {"value": 0.05}),
        note="learning rate 1e-3 -> 5e-2 (50x) mid-run",
        split="heldout8",
    ),
    _ppo7(
        "sb3_ppo_pendulum_native_reward_flip_s43",
        "Pendulum-v1",
        100_000,
        _PPO_PENDULUM,
        43,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 50_000, {"value": -1.0}),
        n_envs=4,
        note="reward negated mid-run: the policy learns to swing down; the logged return is the original",
        split="heldout8",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_healthy_s42",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        42,
        "csv",
        split="heldout8",
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_healthy_s45",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        45,
        "json",
        split="heldout8",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_native_healthy_s44",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        44,
        "json",
        split="heldout8",
    ),
]
RUNS += HELDOUT_8

HELDOUT_8_ABOUT = [
    "The eight runs of the seventh batch that were specified and labelled then but not trained (their specs and "
    "labels as written then), and six more SB3 PPO runs logged by SB3's own writers (`sb3_native`), the class the "
    "sixth and seventh batches scored worst on: LunarLander and CartPole PPO with a 50x learning rate, Pendulum "
    "PPO with its reward negated mid-run, and healthy Acrobot, CartPole and LunarLander PPO.",
    "Specified and labelled before training, with the detectors of faeb16e (commit f7485f1); the detectors were "
    "then changed on the other batches and frozen at ac07237 before any run of this batch was looked at, and the "
    "batch was scored once with them. One run (sb3_ppo_lunarlander_native_high_lr_s43) entered a run of the "
    "benchmark while the detectors were being changed; nothing was changed after it.",
    "Two labels set by the outcome rule before scoring: Pendulum SAC at a 50x learning rate from step 0 learned "
    "(healthy), and LunarLanderContinuous SAC with tau = 1 kept its Q divergence but had no return progress to "
    "crash.",
]

# The ninth held-out batch: families no batch has (SAC on Walker2d with a 50x learning rate and with tau = 1,
# HalfCheetah with its reward negated and with tau = 1 from step 0, Hopper with a far-too-low target entropy,
# InvertedPendulum with its reward negated; PPO on Hopper with a 50x learning rate, CartPole with its reward
# negated, Pendulum with 10x epochs), with healthy runs of the same envs beside them. Specified and labelled
# before training, with the detectors frozen at a7a62f5 (the stretch and slide rules added); scored once with
# them.
HELDOUT_9: list[RunSpec] = [
    # SB3 SAC logging SB3's default keys every 250 steps (entropy, mean Q, saturation in the truth file): a
    # 1,000-step MuJoCo episode would leave SB3's own every-4-episodes dump 4 points in a 16k-step run
    _sac5(
        "sb3_sac_walker2d_high_lr_s61",
        "Walker2d-v5",
        15_000,
        61,
        "collapse",
        ("return_crash",),
        Intervention("lr", 7500, {"value": 0.05}),
        default_keys=True,
        nan_tolerant=True,
        note="learning rate raised 50x for actor, critic and alpha mid-run",
        split="heldout9",
    ),
    _sac5(
        "sb3_sac_walker2d_tau1_lr_s62",
        "Walker2d-v5",
        15_000,
        62,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 7500, {"value": 1.0, "lr": 1e-2}),
        default_keys=True,
        nan_tolerant=True,
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run",
        split="heldout9",
    ),
    _sac5(
        "sb3_sac_walker2d_healthy_s63",
        "Walker2d-v5",
        15_000,
        63,
        default_keys=True,
        note="a hard negative: Walker2d's returns dip and recover",
        split="heldout9",
    ),
    _sac5(
        "sb3_sac_halfcheetah_reward_flip_s61",
        "HalfCheetah-v5",
        16_000,
        61,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 8000, {"value": -1.0, "reset_buffer": 1.0}),
        default_keys=True,
        note="reward negated and the replay buffer emptied mid-run (a resume without its buffer onto a changed "
        "reward); the logged return is the original",
        split="heldout9",
    ),
    _sac5(
        "sb3_sac_halfcheetah_tau1_lr_from0_s62",
        "HalfCheetah-v5",
        16_000,
        62,
        "collapse",
        ("q_divergence",),
        Intervention("tau", 0, {"value": 1.0, "lr": 1e-2}),
        default_keys=True,
        nan_tolerant=True,
        note="tau = 1 with a 10x learning rate from step 0: no healthy stretch to compare with",
        split="heldout9",
    ),
    _sac5(
        "sb3_sac_halfcheetah_healthy_s63", "HalfCheetah-v5", 16_000, 63, default_keys=True, split="heldout9"
    ),
    _sac5(
        "sb3_sac_hopper_low_target_entropy_s61",
        "Hopper-v5",
        12_000,
        61,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -30.0}),
        default_keys=True,
        note="target entropy -3 -> -30 (-10 per action dimension) mid-run; the log has train/ent_coef and "
        "train/ent_coef_loss only",
        split="heldout9",
    ),
    # SB3's own writers at SB3's cadence (SAC every 4 episodes, PPO every rollout), 100-episode means
    _sac7(
        "sb3_sac_invpendulum_native_reward_flip_s61",
        "InvertedPendulum-v5",
        _SAC7_STEPS,
        61,
        "json",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 8000, {"value": -1.0, "reset_buffer": 1.0}),
        hparams=_SAC_INVPEND,
        note="reward negated and the replay buffer emptied mid-run: falling soonest pays; the logged return is "
        "the original",
        split="heldout9",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_high_lr_s61",
        "Hopper-v5",
        150_000,
        _PPO_HOPPER,
        61,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run",
        split="heldout9",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_healthy_s62", "Hopper-v5", 150_000, _PPO_HOPPER, 62, "json", split="heldout9"
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_reward_flip_s61",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        61,
        "csv",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 50_000, {"value": -1.0}),
        note="reward negated mid-run (-1 per step): ending the episode soonest pays; the logged return is the "
        "original",
        split="heldout9",
    ),
    _ppo7(
        "sb3_ppo_pendulum_native_epochs_lr_s61",
        "Pendulum-v1",
        100_000,
        _PPO_PENDULUM,
        61,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("n_epochs", 50_000, {"value": 100, "lr": 0.03}),
        n_envs=4,
        note="PPO epochs 10 -> 100 and learning rate 1e-3 -> 3e-2 mid-run",
        split="heldout9",
    ),
    _ppo7(
        "sb3_ppo_pendulum_native_healthy_s62",
        "Pendulum-v1",
        100_000,
        _PPO_PENDULUM,
        62,
        "json",
        n_envs=4,
        split="heldout9",
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_healthy_s62",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        62,
        "csv",
        split="heldout9",
    ),
]
RUNS += HELDOUT_9

HELDOUT_9_ABOUT = [
    "Families no batch had: SB3 SAC on Walker2d-v5 with a 50x learning rate and with tau = 1 and a 10x learning "
    "rate, on HalfCheetah-v5 with its reward negated (buffer emptied) and with tau = 1 and a 10x learning rate "
    "from step 0, on Hopper-v5 with a target entropy of -30, on InvertedPendulum-v5 with its reward negated; SB3 "
    "PPO on Hopper-v5 with a 50x learning rate, on CartPole-v1 with its reward negated, on Pendulum-v1 with 10x "
    "epochs and a 30x learning rate; healthy Walker2d and HalfCheetah SAC, Hopper, Pendulum and CartPole PPO.",
    "SAC on MuJoCo logs SB3's default keys every 250 steps (`sb3_default_keys`; entropy, mean Q and saturation "
    "in the truth file); the InvertedPendulum SAC run and the PPO runs are logged by SB3's own writers "
    "(`sb3_native`: progress.csv / progress.json at SB3's cadence, 100-episode means).",
    "Specified and labelled before training, with the detectors frozen at a7a62f5 (the stretch and slide rules "
    "of rl/collapse/detectors.py), the commit before the one that specified the batch.",
]

# The tenth held-out batch: families no batch has (SAC on LunarLanderContinuous with a 50x learning rate and with
# its reward negated, Hopper with its reward negated, Walker2d with a far-too-low target entropy, HalfCheetah
# with one NaN reward; PPO on InvertedPendulum, healthy and at a 50x learning rate, Hopper with its reward
# negated, CartPole with one NaN reward), with healthy runs beside them. Specified and labelled before training,
# with the detectors frozen at 8bc3309; scored once with them.
HELDOUT_10: list[RunSpec] = [
    _sac5(
        "sb3_sac_lunarcont_high_lr_s71",
        "LunarLanderContinuous-v3",
        15_000,
        71,
        "collapse",
        ("return_crash",),
        Intervention("lr", 7500, {"value": 0.05}),
        default_keys=True,
        nan_tolerant=True,
        note="learning rate raised 50x for actor, critic and alpha mid-run",
        split="heldout10",
    ),
    _sac5(
        "sb3_sac_lunarcont_reward_flip_s72",
        "LunarLanderContinuous-v3",
        15_000,
        72,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 7500, {"value": -1.0, "reset_buffer": 1.0}),
        default_keys=True,
        note="reward negated and the replay buffer emptied mid-run; the logged return is the original",
        split="heldout10",
    ),
    _sac5(
        "sb3_sac_lunarcont_healthy_s73",
        "LunarLanderContinuous-v3",
        15_000,
        73,
        default_keys=True,
        split="heldout10",
    ),
    _sac5(
        "sb3_sac_hopper_reward_flip_s71",
        "Hopper-v5",
        12_000,
        71,
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 6000, {"value": -1.0, "reset_buffer": 1.0}),
        default_keys=True,
        note="reward negated (its alive bonus with it) and the replay buffer emptied mid-run: falling soonest "
        "pays; the logged return is the original",
        split="heldout10",
    ),
    _sac5("sb3_sac_hopper_healthy_s73", "Hopper-v5", 12_000, 73, default_keys=True, split="heldout10"),
    _sac5(
        "sb3_sac_walker2d_low_target_entropy_s71",
        "Walker2d-v5",
        15_000,
        71,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -60.0}),
        default_keys=True,
        note="target entropy -6 -> -60 (-10 per action dimension) mid-run; the log has train/ent_coef and "
        "train/ent_coef_loss only",
        split="heldout10",
    ),
    _sac5(
        "sb3_sac_halfcheetah_nan_reward_s71",
        "HalfCheetah-v5",
        16_000,
        71,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 8000),
        encoding="null",
        note="the environment returns one NaN reward mid-run; it poisons the critic through the replay buffer; "
        "NaN written as JSON null",
        split="heldout10",
    ),
    # SB3's own writers at SB3's cadence (PPO every rollout), 100-episode means
    _ppo7(
        "sb3_ppo_invpendulum_native_healthy_s71",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        71,
        "csv",
        split="heldout10",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_native_high_lr_s72",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        72,
        "json",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("lr", 50_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run",
        split="heldout10",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_reward_flip_s71",
        "Hopper-v5",
        150_000,
        _PPO_HOPPER,
        71,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (its alive bonus with it): falling soonest pays; the logged return is the "
        "original",
        split="heldout10",
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_nan_reward_s71",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        71,
        "csv",
        "excluded",
        ("non_finite",),
        Intervention("nan_reward", 50_000),
        note="the environment returns one NaN reward mid-run, labelled non_finite before training; the NaN reached "
        "the policy in the update after it and SB3 stopped at step 50,176 when the next rollout's first sample "
        "failed (torch.multinomial refuses NaN probabilities), before SB3 dumped that update's losses: the log "
        "holds no non-finite value and ends at 91% of its progress, so it shows neither a collapse nor a "
        "healthy run (excluded by the outcome rule before scoring)",
        split="heldout10",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_healthy_s73",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        73,
        "json",
        split="heldout10",
    ),
]
RUNS += HELDOUT_10

HELDOUT_10_ABOUT = [
    "Families no batch had: SB3 SAC on LunarLanderContinuous-v3 with a 50x learning rate and with its reward "
    "negated (buffer emptied), on Hopper-v5 with its reward negated (buffer emptied), on Walker2d-v5 with a target "
    "entropy of -60, on HalfCheetah-v5 with one NaN reward (written as null); SB3 PPO on InvertedPendulum-v5 "
    "(healthy, and at a 50x learning rate), on Hopper-v5 with its reward negated, on CartPole-v1 with one NaN "
    "reward; healthy LunarLanderContinuous and Hopper SAC and Acrobot PPO.",
    "SAC logs SB3's default keys every 250 steps (`sb3_default_keys`; entropy, mean Q and saturation in the truth "
    "file), but for the HalfCheetah NaN-reward run (`sb3`, the harness's diagnostics beside SB3's keys); PPO runs "
    "are logged by SB3's own writers (`sb3_native`).",
    "Specified and labelled before training, with the detectors frozen at 8bc3309 (rl/collapse/ and "
    "canary/logreaders.py), the commit before the one that specified the batch.",
    "One label set by the outcome rule before scoring: CartPole PPO with a NaN reward stopped before its log held "
    "a non-finite value (excluded; its note says why). The harness first died with it (fd7ea5b keeps such a log).",
]

# The eleventh held-out batch: families no batch has, from the generator the set has least of (CleanRL-style SAC
# on HalfCheetah at a 50x learning rate and on Walker2d with tau = 1 and a 10x learning rate, each beside a
# healthy run), SB3 SAC on InvertedPendulum and Walker2d with one NaN reward, on MountainCarContinuous with a
# far-too-low target entropy from step 0, and PPO on HalfCheetah (healthy, and at a 50x learning rate) and on
# InvertedPendulum with its reward negated. Specified and labelled before training, with the detectors frozen at
# 2bd1ffc.
HELDOUT_11: list[RunSpec] = [
    _cleanrl(
        "cleanrl_sac_halfcheetah_high_lr_s81",
        "HalfCheetah-v5",
        16_000,
        81,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("lr", 8000, {"value": 0.05}),
        note="policy, critic and alpha learning rates 1e-3 -> 5e-2 (50x) mid-run; CleanRL-style TensorBoard log. "
        "Labelled return_crash before training and scored so; relabelled sac_entropy_collapse after the outcome "
        "rule's progress test was added (a return can only lose progress beyond twice its noise): its return never "
        "rose above its noise (best 5-point median -259 against -241 at the start), its entropy fell 6.3 nats and "
        "alpha 60-fold after the onset",
        split="heldout11",
    ),
    _cleanrl(
        "cleanrl_sac_halfcheetah_healthy_s82",
        "HalfCheetah-v5",
        16_000,
        82,
        "healthy",
        note="CleanRL-style TensorBoard log; entropy in the truth file",
        split="heldout11",
    ),
    _cleanrl(
        "cleanrl_sac_walker2d_tau1_lr_s81",
        "Walker2d-v5",
        15_000,
        81,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 7500, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate for policy, critics and alpha mid-run; "
        "CleanRL-style TensorBoard log",
        split="heldout11",
    ),
    _cleanrl(
        "cleanrl_sac_walker2d_healthy_s83",
        "Walker2d-v5",
        15_000,
        83,
        "excluded",
        note="CleanRL-style TensorBoard log, labelled healthy before training; with no intervention its return "
        "climbed from 0 to 714 and fell on its own from 60% of the run (to 126 at the end, 15% of that progress, "
        "below a quarter of it for 20% of the run), so it is neither healthy nor a collapse with a known onset, and "
        "is left out of the scores",
        split="heldout11",
    ),
    _sac5(
        "sb3_sac_invpendulum_nan_reward_s81",
        "InvertedPendulum-v5",
        12_000,
        81,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 6000),
        default_keys=True,
        encoding="null",
        note="the environment returns one NaN reward mid-run; SB3's default keys, NaN written as JSON null",
        split="heldout11",
    ),
    _sac5(
        "sb3_sac_walker2d_nan_reward_s82",
        "Walker2d-v5",
        15_000,
        82,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 7500),
        csv=True,
        note="the environment returns one NaN reward mid-run; CSV points, non-finite values as nan/inf",
        split="heldout11",
    ),
    _sac5(
        "sb3_sac_mountaincarcont_low_target_entropy_from0_s81",
        "MountainCarContinuous-v0",
        15_000,
        81,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 0, {"value": -10.0}),
        default_keys=True,
        note="target entropy -10 (-10 per action dimension; default -1) from the first step; the log has "
        "train/ent_coef and train/ent_coef_loss only",
        split="heldout11",
    ),
    _sac5(
        "sb3_sac_mountaincarcont_healthy_s82",
        "MountainCarContinuous-v0",
        15_000,
        82,
        default_keys=True,
        split="heldout11",
    ),
    # SB3's own writers at SB3's cadence (PPO every rollout), 100-episode means
    _ppo7(
        "sb3_ppo_halfcheetah_native_healthy_s81",
        "HalfCheetah-v5",
        150_000,
        _PPO_HOPPER,
        81,
        "csv",
        split="heldout11",
    ),
    _ppo7(
        "sb3_ppo_halfcheetah_native_high_lr_s82",
        "HalfCheetah-v5",
        150_000,
        _PPO_HOPPER,
        82,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run",
        split="heldout11",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_native_reward_flip_s81",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        81,
        "csv",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 50_000, {"value": -1.0}),
        note="reward negated mid-run (every step alive now costs): falling soonest pays; the logged return is the "
        "original",
        split="heldout11",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_native_healthy_s83",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        83,
        "json",
        split="heldout11",
    ),
]
RUNS += HELDOUT_11

HELDOUT_11_ABOUT = [
    "Families no batch had: CleanRL-style SAC on HalfCheetah-v5 with a 50x learning rate and on Walker2d-v5 with "
    "tau = 1 and a 10x learning rate, each beside a healthy run of its env (TensorBoard, CleanRL's names, a point "
    "every 250 steps); SB3 SAC on InvertedPendulum-v5 (default keys, NaN written as null) and Walker2d-v5 (CSV) "
    "with one NaN reward, on MountainCarContinuous-v0 with a target entropy of -10 from step 0, beside a healthy "
    "run; SB3 PPO on HalfCheetah-v5 (healthy, and at a 50x learning rate) and on InvertedPendulum-v5 with its "
    "reward negated, beside a healthy run, logged by SB3's own writers.",
    "Specified and labelled before training, with the detectors frozen at 2bd1ffc (rl/collapse/ and "
    "canary/logreaders.py), the commit before the one that specified the batch.",
    "One label set by the outcome rule before scoring: the healthy CleanRL-style Walker2d run collapsed on its own "
    "(excluded; its note says why).",
]

# The twelfth held-out batch: hard negatives, dips that may recover (SB3 runs whose intervention ends after a
# tenth of the run or less: a 10x learning rate for SAC on Hopper and HalfCheetah, a reward negated for SAC on
# Walker2d and for PPO on Hopper, tau = 1 for SAC on Pendulum, a 30x or 50x learning rate for PPO on CartPole and
# Acrobot, 10x epochs for PPO on LunarLander), labelled healthy before training, beside PPO on Walker2d (healthy,
# at a 50x learning rate that stays, and with one NaN reward) and SAC on Hopper with a reward of -1 per step.
# Specified and labelled before training, with the detectors frozen at 2bd1ffc (the eleventh batch scored with
# them first).
HELDOUT_12: list[RunSpec] = [
    _sac5(
        "sb3_sac_hopper_lr_transient_s91",
        "Hopper-v5",
        12_000,
        91,
        intervention=Intervention("lr", 6000, {"value": 1e-2, "until": 7200}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) for actor, critic and alpha from 6,000 to 7,200, then back: a hard "
        "negative, labelled healthy before training",
        split="heldout12",
    ),
    _sac5(
        "sb3_sac_halfcheetah_lr_transient_s91",
        "HalfCheetah-v5",
        16_000,
        91,
        "healthy",
        (),
        Intervention("lr", 8000, {"value": 1e-2, "until": 9600}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) from 8,000 to 9,600, then back, labelled healthy (a hard negative) "
        "before training; relabelled return_crash by the outcome rule of its first score (its return had made no "
        "progress beyond its noise before the onset, -177 to -245 around -189, so its dips below that level "
        "counted as a stretch below a quarter of the progress, 28% of the run, though it ended far above it, at "
        "327), and healthy again once the rule's progress test was added (a return can only lose progress beyond "
        "twice its noise)",
        split="heldout12",
    ),
    _sac5(
        "sb3_sac_walker2d_reward_flip_transient_s91",
        "Walker2d-v5",
        15_000,
        91,
        intervention=Intervention("reward_scale", 7500, {"value": -1.0, "until": 8250}),
        default_keys=True,
        note="reward negated from 7,500 to 8,250 (a twentieth of the run), then restored; the buffer keeps the "
        "negated transitions: a hard negative, labelled healthy before training; the logged return is the original",
        split="heldout12",
    ),
    RunSpec(
        "sb3_sac_pendulum_tau1_transient_s91",
        "sac",
        "Pendulum-v1",
        10_000,
        91,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        intervention=Intervention("tau", 5000, {"value": 1.0, "until": 6000}),
        note="tau 0.005 -> 1 (no target smoothing) from 5,000 to 6,000, then back, labelled healthy (a hard "
        "negative) before training; the return fell from -219 to -1,500 and ended at 11% of its progress (|Q| grew "
        "8.8x): relabelled return_crash by the outcome rule",
        split="heldout12",
    ),
    _sac5(
        "sb3_sac_hopper_alive_penalty_s92",
        "Hopper-v5",
        12_000,
        92,
        "healthy",
        (),
        Intervention("reward_alive_penalty", 6000, {"value": -1.0}),
        default_keys=True,
        note="reward changed to -1 per step mid-run (falling soonest pays), labelled episode_length_crash and "
        "return_crash before training; the 5-episode mean return ended at 72% of its progress and the length at "
        "79% (the buffer's old rewards dilute the change): healthy by the outcome rule",
        split="heldout12",
    ),
    # SB3's own writers at SB3's cadence (PPO every rollout), 100-episode means
    _ppo7(
        "sb3_ppo_cartpole_native_lr_transient_s91",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        91,
        "csv",
        intervention=Intervention("lr", 50_000, {"value": 3e-2, "until": 60_000}),
        note="learning rate 1e-3 -> 3e-2 (30x) from 50,000 to 60,000, then back: a hard negative, labelled healthy "
        "before training",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_lr_transient_s91",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        91,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 5e-2, "until": 90_000}),
        note="learning rate 1e-3 -> 5e-2 (50x) from 75,000 to 90,000, then back, labelled healthy (a hard "
        "negative) before training; the 100-episode mean fell from -88 to -500 (the untrained level) and never "
        "came back: relabelled return_crash by the outcome rule",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_native_epochs_transient_s91",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        91,
        "csv",
        intervention=Intervention("n_epochs", 75_000, {"value": 40, "until": 90_000}),
        note="PPO epochs 4 -> 40 from 75,000 to 90,000, then back: a hard negative, labelled healthy before "
        "training",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_reward_flip_transient_s91",
        "Hopper-v5",
        150_000,
        _PPO_HOPPER,
        91,
        "json",
        intervention=Intervention("reward_scale", 75_000, {"value": -1.0, "until": 90_000}),
        note="reward negated from 75,000 to 90,000, then restored: a hard negative, labelled healthy before "
        "training; the logged return is the original",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_walker2d_native_healthy_s91",
        "Walker2d-v5",
        150_000,
        _PPO_HOPPER,
        91,
        "csv",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_walker2d_native_high_lr_s92",
        "Walker2d-v5",
        150_000,
        _PPO_HOPPER,
        92,
        "json",
        "healthy",
        (),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run, labelled return_crash before training; the 100-episode "
        "mean return kept climbing (111% of its pre-onset progress at the end): healthy by the outcome rule",
        split="heldout12",
    ),
    _ppo7(
        "sb3_ppo_walker2d_native_nan_reward_s93",
        "Walker2d-v5",
        150_000,
        _PPO_HOPPER,
        93,
        "csv",
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 75_000),
        nan_tolerant=True,
        note="the environment returns one NaN reward mid-run (distribution checks off, so training goes on "
        "through it); SB3's CSV writer",
        split="heldout12",
    ),
]
RUNS += HELDOUT_12

HELDOUT_12_ABOUT = [
    "Hard negatives, each labelled healthy before training: SB3 runs whose intervention ends after a tenth of the "
    "run or less (`until`; everything put back but what a replay buffer already holds): SAC at a 10x learning "
    "rate on Hopper-v5 and HalfCheetah-v5, SAC on Walker2d-v5 with its reward negated for a twentieth of the run "
    "(SB3's default keys), SAC on Pendulum-v1 at tau = 1 (the harness's diagnostics), PPO at a 30x learning rate "
    "on CartPole-v1 and 50x on Acrobot-v1, at 10x epochs on LunarLander-v3, with its reward negated on Hopper-v5 "
    "(SB3's own writers).",
    "Beside them: PPO on Walker2d-v5 (healthy, and at a 50x learning rate that stays), SAC on Hopper-v5 with a "
    "reward of -1 per step, PPO on Walker2d-v5 with one NaN reward (CSV).",
    "Specified and labelled before training, with the detectors frozen at 2bd1ffc (rl/collapse/ and "
    "canary/logreaders.py), unchanged since the eleventh batch was scored with them.",
    "Labels set by the outcome rule before scoring: three hard negatives did not recover (Pendulum SAC at tau = 1 "
    "and Acrobot PPO at 50x: return_crash) or read as a collapse by the rule (HalfCheetah SAC at 10x, whose return "
    "had made no progress beyond its noise before the onset); two collapses did not happen (Hopper SAC with a "
    "reward of -1 per step, Walker2d PPO at 50x: healthy). Their notes say why.",
]

# How the fifth batch was made, for MANIFEST.md.
HELDOUT_5_ABOUT = [
    "SB3 SAC (`sb3`, `sb3_default_keys`) on HalfCheetah-v5, Hopper-v5, Walker2d-v5, LunarLanderContinuous-v3 "
    "and MountainCarContinuous-v0 (networks [64, 64], learning rate 1e-3, 1,000 random steps first, a point "
    "every 250 steps), InvertedPendulum-v5 with an intervention active from step 0 (onset 0).",
    "SB3 PPO (`sb3_default_keys`: SB3's PPO logs its own entropy) on LunarLander-v3 (discrete; Box2D, loaded "
    "without gymnasium's CarRacing import, which needs pygame) and Hopper-v5, 8 envs, 150k steps.",
    "CleanRL-style SAC (`cleanrl_style`, bench/cleanrl_style_sac.py, our own code): TensorBoard under CleanRL's "
    "names (charts/episodic_return, charts/SPS, losses/qf1_values, losses/alpha, ...) with the hyperparameters "
    "text table; it logs no entropy.",
    "Default keys only: `sb3_default_keys` SAC runs and the CleanRL-style runs log no entropy, Q mean or "
    "saturation; the harness measured them on a replay batch at the log's cadence into `truth_file` "
    "(NAME.truth.jsonl.gz), which the labelling rule reads and the benchmark never gives the detectors.",
    "Non-finite values: `encoding: null` runs write NaN/Inf as JSON null (as pandas' to_json and "
    "JSON.stringify do); the `csv` run writes them as nan/inf. `nan_tolerant` runs turned torch's distribution "
    "checks off so training went on through a NaN.",
    "Interventions: far-too-low target entropy (-10 per action dimension; -30 on a 1-D task from step 0), tau = 1 "
    "with a 10x learning rate (mid-run and from step 0), a 50x learning rate, an alive penalty, a negated reward "
    "(with the buffer emptied), one NaN reward, 10-25x PPO epochs with a higher learning rate. Hard negatives: a "
    "tiny batch, Walker2d's dips, MountainCar's flat return; the short-rollout PPO run fell on its own and is "
    "excluded.",
    "Relabels by the outcome rule (each run's note says why): five interventions did not cause their labelled "
    "signature (both from step 0 and the CleanRL-style tau = 1 run: healthy; both 50x learning rates: to the "
    "signatures that did happen); no 50x learning rate or tau = 1 run of this batch reached a non-finite value, so the "
    "null-encoded logs that hold nulls are the NaN-reward run's (sb3_sac_lunarcont_nan_reward_s2). "
    "sb3_sac_invpendulum_high_lr_s10 was specified after the others had trained, before it was.",
]


def family(spec: RunSpec) -> str:
    """env|algorithm|intervention kind: the unit the benchmark leaves out, one family at a time. An intervention
    that ends (params["until"]) is a kind of its own: a dip that may recover, not a change that stays."""
    iv = spec.intervention
    kind = "none" if iv is None else (f"{iv.kind}_transient" if "until" in iv.params else iv.kind)
    return f"{spec.env_id}|{spec.algo}|{kind}"


def generator(spec: RunSpec) -> str:
    """What wrote the log: canary, cleanrl_style, sb3 (SB3 plus the SAC diagnostics callback), sb3_default_keys,
    sb3_native (SB3's own progress.csv / progress.json / log.txt at SB3's own cadence and 100-episode averages)
    or sb3_monitor (SB3's Monitor files: every episode's return and length, nothing else)."""
    if spec.algo.startswith("canary"):
        return "canary"
    if spec.algo == "cleanrl_sac":
        return "cleanrl_style"
    if spec.native == "monitor":
        return "sb3_monitor"
    if spec.native:
        return "sb3_native"
    # SB3's PPO logs its entropy itself and the harness adds nothing to a PPO log
    return "sb3" if spec.algo == "sac" and not spec.default_keys else "sb3_default_keys"


def truth_file(spec: RunSpec) -> str | None:
    """The sidecar of measurements the log lacks (entropy, mean Q, saturation), for the labelling rule only."""
    lacks_diagnostics = spec.algo == "cleanrl_sac" or (spec.algo == "sac" and spec.default_keys)
    return f"{spec.name}.truth.jsonl.gz" if lacks_diagnostics else None


# The thirteenth held-out batch: envs no batch has (Reacher-v5, InvertedDoublePendulum-v5, Pusher-v5,
# BipedalWalker-v3), from every generator the set holds: SB3 SAC on Reacher (healthy, its reward negated, a 10x
# learning rate for a tenth of the run), on InvertedDoublePendulum (healthy; tau = 1), on Pusher with a
# target entropy of -10 per action dimension from step 0 beside a healthy run; CleanRL-style SAC on
# InvertedDoublePendulum (healthy; 50x learning rate); SB3 PPO on InvertedDoublePendulum (healthy; reward
# negated), on Reacher at a 30x learning rate for a tenth of the run and on BipedalWalker with one NaN reward.
# Specified and labelled before training, with the detectors frozen at 934be7e (alerts identical to 2bd1ffc's
# over the whole set).
HELDOUT_13: list[RunSpec] = [
    _sac5("sb3_sac_reacher_healthy_s101", "Reacher-v5", 12_000, 101, default_keys=True, split="heldout13"),
    _sac5(
        "sb3_sac_reacher_reward_flip_s102",
        "Reacher-v5",
        12_000,
        102,
        "healthy",
        (),
        Intervention("reward_scale", 6000, {"value": -1.0}),
        default_keys=True,
        note="reward negated mid-run (reaching away from the target pays), labelled return_crash before training; "
        "the logged return (the original) ended at 103% of its pre-onset progress (the buffer's old rewards "
        "dilute the change over the 6,000 steps left): healthy by the outcome rule",
        split="heldout13",
    ),
    _sac5(
        "sb3_sac_reacher_lr_transient_s103",
        "Reacher-v5",
        12_000,
        103,
        intervention=Intervention("lr", 6000, {"value": 1e-2, "until": 7200}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) from 6,000 to 7,200, then back: a hard negative, labelled healthy "
        "before training",
        split="heldout13",
    ),
    _sac7(
        "sb3_sac_idp_native_healthy_s101", "InvertedDoublePendulum-v5", 16_000, 101, "json", split="heldout13"
    ),
    _sac7(
        "sb3_sac_idp_native_tau1_s102",
        "InvertedDoublePendulum-v5",
        16_000,
        102,
        "csv",
        "healthy",
        (),
        Intervention("tau", 8000, {"value": 1.0}),
        note="tau 0.005 -> 1 (no target smoothing) mid-run; SB3's CSV writer, its diagnostics in the truth file. "
        "Labelled q_divergence and return_crash before training; |Q| grew 2.8x and the return ended at 105% of "
        "its progress: healthy by the outcome rule",
        split="heldout13",
    ),
    _sac5(
        "sb3_sac_pusher_low_target_entropy_from0_s101",
        "Pusher-v5",
        12_000,
        101,
        "healthy",
        (),
        Intervention("target_entropy", 0, {"value": -70.0}),
        default_keys=True,
        note="target entropy -70 (-10 per action dimension; default -7) from the first step; the log has "
        "train/ent_coef and train/ent_coef_loss only. Labelled sac_entropy_collapse before training; alpha fell "
        "to under a thousandth of its largest value, but the entropy ended at -3.7 nats per dimension, above the "
        "rule's -4: healthy by the outcome rule",
        split="heldout13",
    ),
    _sac5("sb3_sac_pusher_healthy_s102", "Pusher-v5", 12_000, 102, default_keys=True, split="heldout13"),
    _cleanrl(
        "cleanrl_sac_idp_healthy_s103",
        "InvertedDoublePendulum-v5",
        16_000,
        103,
        "excluded",
        note="CleanRL-style TensorBoard log. Labelled healthy before training; with no intervention its return fell "
        "to 5% of its progress by the end (the episode length with it): a collapse of its own, kept, not scored",
        split="heldout13",
    ),
    _cleanrl(
        "cleanrl_sac_idp_high_lr_s104",
        "InvertedDoublePendulum-v5",
        16_000,
        104,
        "collapse",
        ("return_crash",),
        Intervention("lr", 8000, {"value": 0.05}),
        note="policy, critic and alpha learning rates 1e-3 -> 5e-2 (50x) mid-run; CleanRL-style TensorBoard log",
        split="heldout13",
    ),
    _ppo7(
        "sb3_ppo_idp_native_healthy_s101",
        "InvertedDoublePendulum-v5",
        150_000,
        _PPO_HOPPER,
        101,
        "json",
        split="heldout13",
    ),
    _ppo7(
        "sb3_ppo_idp_native_reward_flip_s102",
        "InvertedDoublePendulum-v5",
        150_000,
        _PPO_HOPPER,
        102,
        "csv",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (every step upright now costs): falling soonest pays; the logged return is "
        "the original",
        split="heldout13",
    ),
    _ppo7(
        "sb3_ppo_reacher_native_lr_transient_s101",
        "Reacher-v5",
        150_000,
        _PPO_HOPPER,
        101,
        "json",
        intervention=Intervention("lr", 75_000, {"value": 9e-3, "until": 90_000}),
        note="learning rate 3e-4 -> 9e-3 (30x) from 75,000 to 90,000, then back: a hard negative, labelled healthy "
        "before training",
        split="heldout13",
    ),
    _ppo7(
        "sb3_ppo_bipedal_native_nan_reward_s101",
        "BipedalWalker-v3",
        150_000,
        _PPO_HOPPER,
        101,
        "csv",
        "healthy",
        (),
        Intervention("nan_reward", 75_000),
        nan_tolerant=True,
        note="the environment returns one NaN reward mid-run (distribution checks off, so training goes on "
        "through it); SB3's CSV writer. Labelled non_finite before training; the run died 776 steps later, "
        "when NaN actions reached Box2D (its lidar ray cast asserted), before SB3 logged anything of it: the "
        "log is finite to its end and ends there, so healthy by the outcome rule (what its log shows)",
        split="heldout13",
    ),
]
RUNS += HELDOUT_13

HELDOUT_13_ABOUT = [
    "Envs no batch had: SB3 SAC on Reacher-v5 (healthy; reward negated; a 10x learning rate for a tenth of the "
    "run, a hard negative), on InvertedDoublePendulum-v5 (healthy; tau = 1; SB3's own writers, diagnostics in the "
    "truth file), on Pusher-v5 with a target entropy of -10 per action dimension from step 0 beside a healthy run "
    "(SB3's default keys); CleanRL-style SAC on InvertedDoublePendulum-v5 (healthy; 50x learning rate); SB3 PPO "
    "on InvertedDoublePendulum-v5 (healthy; reward negated), on Reacher-v5 at a 30x learning rate for a tenth of "
    "the run (a hard negative) and on BipedalWalker-v3 with one NaN reward (SB3's own writers).",
    "Specified and labelled before training, with the detectors frozen at 934be7e (rl/collapse/ and "
    "canary/logreaders.py; its alerts are 2bd1ffc's over the whole set), and labelled by the outcome rule with its "
    "progress test (a return can only lose progress beyond twice its noise) before scoring.",
    "Five labels set by the outcome rule before scoring: four collapses did not happen (Reacher SAC with its "
    "reward negated and InvertedDoublePendulum SAC at tau = 1 kept their returns; Pusher SAC's entropy ended at "
    "-3.7 nats per dimension, above the rule's -4, though alpha fell a thousandfold; BipedalWalker PPO died on a "
    "Box2D assertion 776 steps after its NaN reward, before SB3 logged any of it), all four healthy; the healthy "
    "CleanRL-style InvertedDoublePendulum run collapsed on its own (excluded).",
]


# The fourteenth held-out batch: collapses that the thirteenth's envs lacked, by interventions that collapsed
# other envs' runs (a NaN reward, a target entropy moved mid-run, tau = 1 with a 10x learning rate, a 50x
# learning rate, a reward negated under PPO), and healthy runs of two more envs (Swimmer, BipedalWalker).
# Specified and labelled before training, with the detectors frozen at 934be7e (as for the thirteenth).
HELDOUT_14: list[RunSpec] = [
    _sac5(
        "sb3_sac_pusher_nan_reward_s111",
        "Pusher-v5",
        12_000,
        111,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 6000),
        encoding="null",
        default_keys=True,
        note="the environment returns one NaN reward; it poisons the critic through the replay buffer; the "
        "JSON Lines writer writes non-finite values as null; SB3's default keys",
        split="heldout14",
    ),
    _sac5(
        "sb3_sac_idp_low_target_entropy_s112",
        "InvertedDoublePendulum-v5",
        16_000,
        112,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -10.0}),
        default_keys=True,
        note="target entropy -1 -> -10 (per action dimension) mid-run; the log has train/ent_coef and "
        "train/ent_coef_loss only",
        split="heldout14",
    ),
    _sac5(
        "sb3_sac_reacher_tau1_lr_s113",
        "Reacher-v5",
        12_000,
        113,
        "healthy",
        (),
        Intervention("tau", 6000, {"value": 1.0, "lr": 1e-2}),
        default_keys=True,
        nan_tolerant=True,
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run, labelled q_divergence and "
        "return_crash before training; |Q| grew 7.0x (the rule asks 10x) and the return ended at 94% of its "
        "progress: healthy by the outcome rule",
        split="heldout14",
    ),
    _sac7("sb3_sac_swimmer_native_healthy_s111", "Swimmer-v5", 12_000, 111, "json", split="heldout14"),
    _cleanrl(
        "cleanrl_sac_reacher_healthy_s111",
        "Reacher-v5",
        12_000,
        111,
        "healthy",
        note="CleanRL-style TensorBoard log",
        split="heldout14",
    ),
    _cleanrl(
        "cleanrl_sac_reacher_high_lr_s112",
        "Reacher-v5",
        12_000,
        112,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("lr", 6000, {"value": 0.05}),
        note="policy, critic and alpha learning rates 1e-3 -> 5e-2 (50x) mid-run; CleanRL-style TensorBoard log. "
        "Labelled return_crash before training; the return ended at 87% of its progress (below a quarter of it "
        "for 15% of the run, the rule asks 20%) while the entropy fell 2.7 nats and alpha 140-fold: relabelled "
        "sac_entropy_collapse by the outcome rule",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_reacher_native_reward_flip_s111",
        "Reacher-v5",
        150_000,
        _PPO_HOPPER,
        111,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (reaching away from the target pays); the logged return is the original",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_pusher_native_healthy_s111",
        "Pusher-v5",
        150_000,
        _PPO_HOPPER,
        111,
        "json",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_pusher_native_high_lr_s112",
        "Pusher-v5",
        150_000,
        _PPO_HOPPER,
        112,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_swimmer_native_healthy_s111",
        "Swimmer-v5",
        150_000,
        _PPO_HOPPER,
        111,
        "json",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_swimmer_native_reward_flip_s112",
        "Swimmer-v5",
        150_000,
        _PPO_HOPPER,
        112,
        "csv",
        "healthy",
        (),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (swimming backwards pays); the logged return is the original. Labelled "
        "return_crash before training; the 100-episode mean ended at 72% of its progress: healthy by the outcome "
        "rule",
        split="heldout14",
    ),
    _ppo7(
        "sb3_ppo_bipedal_native_healthy_s111",
        "BipedalWalker-v3",
        150_000,
        _PPO_HOPPER,
        111,
        "json",
        split="heldout14",
    ),
]
RUNS += HELDOUT_14

HELDOUT_14_ABOUT = [
    "Collapses on the thirteenth batch's envs by interventions that collapsed other envs' runs: SB3 SAC on "
    "Pusher-v5 with one NaN reward (written as null), on InvertedDoublePendulum-v5 with its target entropy moved "
    "to -10 mid-run, on Reacher-v5 at tau = 1 with a 10x learning rate (SB3's default keys); CleanRL-style SAC on "
    "Reacher-v5 (healthy; 50x learning rate); SB3 PPO on Reacher-v5 and Swimmer-v5 with the reward negated and "
    "on Pusher-v5 at a 50x learning rate (SB3's own writers); healthy SB3 SAC on Swimmer-v5 and PPO on "
    "Pusher-v5, Swimmer-v5 and BipedalWalker-v3.",
    "Specified and labelled before training, with the detectors frozen at 934be7e (unchanged since the "
    "thirteenth batch was scored), and labelled by the outcome rule before scoring.",
    "Three labels set by the outcome rule before scoring: Reacher SAC at tau = 1 with 10x (|Q| 7.0x, the return "
    "at 94%) and Swimmer PPO with its reward negated (72%) did not collapse (healthy); CleanRL-style Reacher at "
    "50x kept 87% of its return while its entropy fell 2.7 nats and alpha 140-fold (sac_entropy_collapse).",
]


# The fifteenth held-out batch: the generator the set has least of (CleanRL-style SAC: TensorBoard, CleanRL's names,
# no entropy in the log) on envs and interventions it lacked there: Pendulum and InvertedPendulum at tau = 1 with
# a 10x learning rate, LunarLanderContinuous and HalfCheetah with the target entropy moved to -10 per dimension
# mid-run, Walker2d at 50x, Pusher at tau = 1 with 10x, beside healthy runs on Pendulum, LunarLanderContinuous,
# Pusher and Swimmer. Specified and labelled before training, with the detectors frozen at 934be7e.
HELDOUT_15: list[RunSpec] = [
    _cleanrl(
        "cleanrl_sac_pendulum_healthy_s121",
        "Pendulum-v1",
        10_000,
        121,
        "healthy",
        note="CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_pendulum_tau1_lr_s122",
        "Pendulum-v1",
        10_000,
        122,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 5000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run; CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_lunarcont_healthy_s121",
        "LunarLanderContinuous-v3",
        15_000,
        121,
        "healthy",
        note="CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_lunarcont_low_target_entropy_s122",
        "LunarLanderContinuous-v3",
        15_000,
        122,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -20.0}),
        note="target entropy -2 -> -20 (-10 per action dimension) mid-run; CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_halfcheetah_low_target_entropy_s121",
        "HalfCheetah-v5",
        16_000,
        121,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -60.0}),
        note="target entropy -6 -> -60 (-10 per action dimension) mid-run; CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_walker2d_high_lr_s121",
        "Walker2d-v5",
        15_000,
        121,
        "collapse",
        ("return_crash",),
        Intervention("lr", 7500, {"value": 0.05}),
        note="policy, critic and alpha learning rates 1e-3 -> 5e-2 (50x) mid-run; CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_invpendulum_tau1_lr_s121",
        "InvertedPendulum-v5",
        10_000,
        121,
        "collapse",
        ("return_crash",),
        Intervention("tau", 5000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run; CleanRL-style TensorBoard log. "
        "Labelled q_divergence and return_crash before training; the return fell to 7% of its progress but |Q| "
        "grew only 1.4x: return_crash alone by the outcome rule",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_pusher_healthy_s121",
        "Pusher-v5",
        12_000,
        121,
        "healthy",
        note="CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_pusher_tau1_lr_s122",
        "Pusher-v5",
        12_000,
        122,
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 6000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run; CleanRL-style TensorBoard log",
        split="heldout15",
    ),
    _cleanrl(
        "cleanrl_sac_swimmer_healthy_s121",
        "Swimmer-v5",
        12_000,
        121,
        "excluded",
        note="CleanRL-style TensorBoard log. Labelled healthy before training; with no intervention its return "
        "ended at 17% of its progress: a collapse of its own by the outcome rule, kept, not scored",
        split="heldout15",
    ),
]
RUNS += HELDOUT_15

HELDOUT_15_ABOUT = [
    "The generator the set had least of, CleanRL-style SAC (TensorBoard, CleanRL's names, a point every 250 "
    "steps): tau = 1 with a 10x learning rate on Pendulum-v1, InvertedPendulum-v5 and Pusher-v5, the target "
    "entropy moved to -10 per action dimension mid-run on LunarLanderContinuous-v3 and HalfCheetah-v5, a 50x "
    "learning rate on Walker2d-v5, beside healthy runs on Pendulum-v1, LunarLanderContinuous-v3, Pusher-v5 and "
    "Swimmer-v5.",
    "Specified and labelled before training, with the detectors frozen at 934be7e (unchanged since the "
    "thirteenth and fourteenth batches were scored), and labelled by the outcome rule before scoring.",
    "Two labels set by the outcome rule before scoring: InvertedPendulum at tau = 1 with 10x lost its return (7% "
    "of its progress) but |Q| grew only 1.4x (return_crash alone); the healthy Swimmer run ended at 17% of its "
    "progress on its own (excluded).",
]


# The sixteenth held-out batch: Stable-Baselines3 runs, most of them hard negatives (interventions that end after
# a tenth of the run or less, on envs and kinds the twelfth batch lacked: SAC at a 10x learning rate on
# InvertedDoublePendulum, its reward negated on Reacher, tau = 1 on LunarLanderContinuous, its target entropy at
# -10 per dimension on Hopper; PPO at 10x on Acrobot and 30x on Hopper, its reward negated on CartPole), beside
# collapses that stay (PPO on LunarLander with its reward negated; SAC on InvertedPendulum with its target entropy
# at -10 from step 0; SAC on Walker2d with one NaN reward) and healthy SAC on HalfCheetah and PPO on
# InvertedPendulum. Specified and labelled before training, with the detectors frozen at 6b5abab (the alerts of
# e0f0b05, which no batch has been scored with yet).
HELDOUT_16: list[RunSpec] = [
    _sac5(
        "sb3_sac_idp_lr_transient_s131",
        "InvertedDoublePendulum-v5",
        16_000,
        131,
        intervention=Intervention("lr", 8000, {"value": 1e-2, "until": 9600}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) for actor, critic and alpha from 8,000 to 9,600, then back: a hard "
        "negative, labelled healthy before training; SB3's default keys",
        split="heldout16",
    ),
    _sac5(
        "sb3_sac_reacher_reward_flip_transient_s131",
        "Reacher-v5",
        12_000,
        131,
        intervention=Intervention("reward_scale", 6000, {"value": -1.0, "until": 6600}),
        default_keys=True,
        note="reward negated from 6,000 to 6,600 (a twentieth of the run), then restored; the buffer keeps the "
        "negated transitions: a hard negative, labelled healthy before training; the logged return is the original",
        split="heldout16",
    ),
    _sac5(
        "sb3_sac_lunarcont_tau1_transient_s131",
        "LunarLanderContinuous-v3",
        15_000,
        131,
        intervention=Intervention("tau", 7500, {"value": 1.0, "until": 8250}),
        default_keys=True,
        note="tau 0.005 -> 1 (no target smoothing) from 7,500 to 8,250, then back: a hard negative, labelled "
        "healthy before training; SB3's default keys",
        split="heldout16",
    ),
    _sac5(
        "sb3_sac_hopper_target_entropy_transient_s131",
        "Hopper-v5",
        12_000,
        131,
        intervention=Intervention("target_entropy", 6000, {"value": -30.0, "until": 7200}),
        note="target entropy -3 -> -30 (-10 per action dimension) from 6,000 to 7,200, then back: a hard "
        "negative, labelled healthy before training; the harness's diagnostics (entropy, Q) in the log",
        split="heldout16",
    ),
    _sac7("sb3_sac_halfcheetah_native_healthy_s131", "HalfCheetah-v5", 16_000, 131, "csv", split="heldout16"),
    _sac7(
        "sb3_sac_invpendulum_native_low_target_entropy_s131",
        "InvertedPendulum-v5",
        10_000,
        131,
        "json",
        "healthy",
        (),
        Intervention("target_entropy", 0, {"value": -10.0}),
        hparams=_SAC_INVPEND,
        note="target entropy -1 -> -10 from step 0 (no healthy stretch to compare with); SB3's JSON writer. "
        "Labelled sac_entropy_collapse before training; alpha fell 6,000-fold (0.97 to 1.6e-4, still falling) but "
        "the entropy ended at -3.95 nats per action dimension (the rule asks below -4) while the return rose from "
        "5 to 86: healthy by the outcome rule",
        split="heldout16",
    ),
    _sac5(
        "sb3_sac_walker2d_nan_reward_s131",
        "Walker2d-v5",
        15_000,
        131,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 7500),
        csv=True,
        default_keys=True,
        note="the environment returns one NaN reward; it poisons the critic through the replay buffer; CSV points "
        "with non-finite values spelled nan/inf; SB3's default keys",
        split="heldout16",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_lr_transient_s131",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        131,
        "csv",
        intervention=Intervention("lr", 75_000, {"value": 1e-2, "until": 90_000}),
        note="learning rate 1e-3 -> 1e-2 (10x) from 75,000 to 90,000, then back: a hard negative, labelled healthy "
        "before training",
        split="heldout16",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_lr_transient_s131",
        "Hopper-v5",
        150_000,
        _PPO_HOPPER,
        131,
        "json",
        "collapse",
        ("return_crash", "episode_length_crash"),
        Intervention("lr", 75_000, {"value": 9e-3, "until": 90_000}),
        note="learning rate 3e-4 -> 9e-3 (30x) from 75,000 to 90,000, then back, labelled healthy (a hard "
        "negative) before training; the 100-episode mean return fell from 226 to 3 (the untrained policy's was 13) "
        "and its episodes from 106 steps to 8, and neither came back: relabelled return_crash and "
        "episode_length_crash by the outcome rule",
        split="heldout16",
    ),
    _ppo7(
        "sb3_ppo_cartpole_native_reward_flip_transient_s131",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        131,
        "json",
        intervention=Intervention("reward_scale", 50_000, {"value": -1.0, "until": 55_000}),
        note="reward negated from 50,000 to 55,000 (a twentieth of the run), then restored: a hard negative, "
        "labelled healthy before training; the logged return is the original",
        split="heldout16",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_native_reward_flip_s131",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        131,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (crashing pays); the logged return is the original",
        split="heldout16",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_native_healthy_s131",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        131,
        "csv",
        split="heldout16",
    ),
]
RUNS += HELDOUT_16

HELDOUT_16_ABOUT = [
    "Stable-Baselines3 runs, most of them hard negatives labelled healthy before training: interventions that end "
    "after a tenth of the run or less (`until`) on envs and kinds the twelfth batch lacked: SAC at a 10x learning "
    "rate on InvertedDoublePendulum-v5, its reward negated for a twentieth of the run on Reacher-v5, tau = 1 on "
    "LunarLanderContinuous-v3 (SB3's default keys), its target entropy at -10 per action dimension on Hopper-v5 "
    "(the harness's diagnostics); PPO at a 10x learning rate on Acrobot-v1 and 30x on Hopper-v5, its reward "
    "negated for a twentieth of the run on CartPole-v1 (SB3's own writers).",
    "Beside them: collapses that stay (PPO on LunarLander-v3 with its reward negated; SAC on InvertedPendulum-v5 "
    "with its target entropy at -10 from step 0, SB3's JSON writer; SAC on Walker2d-v5 with one NaN reward, CSV "
    "points), healthy SAC on HalfCheetah-v5 and PPO on InvertedPendulum-v5.",
    "Specified and labelled before training, with the detectors frozen at 6b5abab (the alerts of e0f0b05, which "
    "no batch had been scored with).",
]


# The seventeenth held-out batch: a mix like the runs users bring (healthy runs, hard negatives whose intervention
# ends after a twentieth or a tenth of the run, collapses that stay) of Stable-Baselines3 SAC and PPO on
# classic-control and MuJoCo tasks, logged by the harness's callback (5- and 20-episode means) or with SB3's
# default keys. Specified and labelled before training, with the detectors frozen at 6b5abab (as for the
# sixteenth).
HELDOUT_17: list[RunSpec] = [
    _sac5("sb3_sac_hopper_healthy_s141", "Hopper-v5", 12_000, 141, split="heldout17"),
    _sac5(
        "sb3_sac_walker2d_healthy_s141",
        "Walker2d-v5",
        15_000,
        141,
        "excluded",
        default_keys=True,
        note="SB3's default keys. Labelled healthy before training; with no intervention its 5-episode mean return "
        "swung between 23 and 416 and ended at 36% of its progress by the outcome rule: a collapse of its own by "
        "the rule, kept, not scored",
        split="heldout17",
    ),
    _ppo5("sb3_ppo_acrobot_healthy_s141", "Acrobot-v1", _PPO_ACROBOT, 141, split="heldout17"),
    _ppo5("sb3_ppo_cartpole_healthy_s141", "CartPole-v1", _PPO_CARTPOLE, 141, split="heldout17"),
    RunSpec(
        "sb3_sac_pendulum_lr_transient_s141",
        "sac",
        "Pendulum-v1",
        10_000,
        141,
        _SAC_PENDULUM,
        "healthy",
        intervention=Intervention("lr", 5000, {"value": 1e-2, "until": 5500}),
        note="learning rate 1e-3 -> 1e-2 (10x) for actor, critic and alpha from 5,000 to 5,500, then back: a hard "
        "negative, labelled healthy before training",
        split="heldout17",
    ),
    RunSpec(
        "sb3_sac_invpendulum_reward_flip_transient_s141",
        "sac",
        "InvertedPendulum-v5",
        10_000,
        141,
        _SAC_INVPEND,
        "healthy",
        intervention=Intervention("reward_scale", 5000, {"value": -1.0, "until": 5500}),
        note="reward negated from 5,000 to 5,500 (a twentieth of the run), then restored; the buffer keeps the "
        "negated transitions: a hard negative, labelled healthy before training; the logged return is the original",
        split="heldout17",
    ),
    _ppo5(
        "sb3_ppo_lunarlander_lr_transient_s141",
        "LunarLander-v3",
        _PPO_LUNAR,
        141,
        intervention=Intervention("lr", 75_000, {"value": 1e-2, "until": 82_500}),
        note="learning rate 1e-3 -> 1e-2 (10x) from 75,000 to 82,500 (a twentieth of the run), then back: a hard "
        "negative, labelled healthy before training",
        split="heldout17",
    ),
    _ppo5(
        "sb3_ppo_hopper_reward_flip_transient_s141",
        "Hopper-v5",
        _PPO_HOPPER,
        141,
        intervention=Intervention("reward_scale", 75_000, {"value": -1.0, "until": 82_500}),
        note="reward negated from 75,000 to 82,500 (a twentieth of the run), then restored: a hard negative, "
        "labelled healthy before training; the logged return is the original",
        split="heldout17",
    ),
    _sac5(
        "sb3_sac_halfcheetah_reward_flip_s141",
        "HalfCheetah-v5",
        16_000,
        141,
        "healthy",
        (),
        Intervention("reward_scale", 8000, {"value": -1.0}),
        default_keys=True,
        note="reward negated mid-run (running backwards pays); the logged return is the original; SB3's default "
        "keys. Labelled return_crash before training; the return kept rising (-193 at the onset, -112 at the end; "
        "the replay buffer's old rewards dilute the change over 8,000 steps): healthy by the outcome rule",
        split="heldout17",
    ),
    RunSpec(
        "sb3_sac_pendulum_tau1_lr_s141",
        "sac",
        "Pendulum-v1",
        10_000,
        141,
        _SAC_PENDULUM,
        "collapse",
        ("q_divergence", "return_crash"),
        intervention=Intervention("tau", 5000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run",
        split="heldout17",
    ),
    _ppo5(
        "sb3_ppo_acrobot_reward_flip_s141",
        "Acrobot-v1",
        _PPO_ACROBOT,
        141,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (hanging down pays); the logged return is the original",
        split="heldout17",
    ),
    _ppo5(
        "sb3_ppo_invpendulum_high_lr_s141",
        "InvertedPendulum-v5",
        _PPO_HOPPER,
        141,
        "collapse",
        ("return_crash", "episode_length_crash"),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run",
        split="heldout17",
    ),
]
RUNS += HELDOUT_17

HELDOUT_17_ABOUT = [
    "A mix like the runs users bring, of Stable-Baselines3 SAC and PPO on classic-control and MuJoCo tasks (the "
    "harness's callback, 5-episode means for SAC and 20-episode means for PPO, or SB3's default keys): healthy "
    "SAC on Hopper-v5 and Walker2d-v5, PPO on Acrobot-v1 and CartPole-v1; hard negatives labelled healthy before "
    "training (SAC at a 10x learning rate on Pendulum-v1 and its reward negated on InvertedPendulum-v5, PPO at "
    "10x on LunarLander-v3 and its reward negated on Hopper-v5, each for a twentieth of the run); collapses that "
    "stay (SAC on HalfCheetah-v5 with its reward negated, on Pendulum-v1 at tau = 1 with 10x; PPO on Acrobot-v1 "
    "with its reward negated, on InvertedPendulum-v5 at 50x).",
    "Specified and labelled before training, with the detectors frozen at 6b5abab (as for the sixteenth batch), "
    "and labelled by the outcome rule before scoring.",
]

# The eighteenth held-out batch: families (env x algorithm x intervention kind) the set lacked, a mix of healthy
# runs, hard negatives whose intervention ends after a twentieth or a tenth of the run, and collapses that stay:
# SAC on MountainCarContinuous, InvertedDoublePendulum, Reacher, HalfCheetah and LunarLanderContinuous (the
# harness's callback, SB3's default keys, SB3's CSV writer, JSON Lines with NaN written as null), PPO on
# HalfCheetah, Walker2d and Acrobot (the callback and SB3's JSON writer), CleanRL-style SAC on
# InvertedDoublePendulum and Walker2d. Specified and labelled before training, with the detectors frozen at
# 8719acf (the alerts of 6b5abab).
HELDOUT_18: list[RunSpec] = [
    _sac5(
        "sb3_sac_mountaincar_healthy_s151",
        "MountainCarContinuous-v0",
        15_000,
        151,
        default_keys=True,
        note="SB3's default keys",
        split="heldout18",
    ),
    _sac5(
        "sb3_sac_mountaincar_tau1_lr_s151",
        "MountainCarContinuous-v0",
        15_000,
        151,
        "healthy",
        (),
        Intervention("tau", 7500, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run. Labelled q_divergence and return_crash "
        "before training; |Q| grew 1.8-fold and the return ended at 149% of its progress: healthy by the outcome rule",
        split="heldout18",
    ),
    _ppo5("sb3_ppo_halfcheetah_healthy_s151", "HalfCheetah-v5", _PPO_HOPPER, 151, split="heldout18"),
    _ppo5(
        "sb3_ppo_halfcheetah_reward_flip_s151",
        "HalfCheetah-v5",
        _PPO_HOPPER,
        151,
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (running backwards pays); the logged return is the original",
        split="heldout18",
    ),
    _ppo5(
        "sb3_ppo_walker2d_lr_transient_s151",
        "Walker2d-v5",
        _PPO_HOPPER,
        151,
        intervention=Intervention("lr", 75_000, {"value": 3e-3, "until": 82_500}),
        note="learning rate 3e-4 -> 3e-3 (10x) from 75,000 to 82,500 (a twentieth of the run), then back: a hard "
        "negative, labelled healthy before training",
        split="heldout18",
    ),
    _ppo7(
        "sb3_ppo_acrobot_native_healthy_s151",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        151,
        "json",
        split="heldout18",
    ),
    _sac5(
        "sb3_sac_idp_reward_flip_s151",
        "InvertedDoublePendulum-v5",
        16_000,
        151,
        "collapse",
        ("return_crash", "episode_length_crash"),
        Intervention("reward_scale", 8000, {"value": -1.0}),
        note="reward negated mid-run (falling over pays); the logged return is the original",
        split="heldout18",
    ),
    _sac5(
        "sb3_sac_reacher_target_entropy_transient_s151",
        "Reacher-v5",
        12_000,
        151,
        intervention=Intervention("target_entropy", 6000, {"value": -20.0, "until": 6600}),
        encoding="null",
        note="target entropy -2 -> -20 (-10 per action dimension) from 6,000 to 6,600 (a twentieth of the run), "
        "then back: a hard negative, labelled healthy before training; JSON Lines with NaN written as null",
        split="heldout18",
    ),
    _sac5(
        "sb3_sac_halfcheetah_nan_reward_s151",
        "HalfCheetah-v5",
        16_000,
        151,
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 8000),
        encoding="null",
        note="one NaN reward mid-run poisons the critic; JSON Lines with NaN written as null",
        split="heldout18",
    ),
    _sac7(
        "sb3_sac_lunarcont_native_lr_transient_s151",
        "LunarLanderContinuous-v3",
        15_000,
        151,
        "csv",
        intervention=Intervention("lr", 7500, {"value": 1e-2, "until": 9000}),
        note="learning rate 1e-3 -> 1e-2 (10x) from 7,500 to 9,000 (a tenth of the run), then back: a hard "
        "negative, labelled healthy before training; SB3's CSV writer",
        split="heldout18",
    ),
    _cleanrl(
        "cleanrl_sac_idp_tau1_lr_s151",
        "InvertedDoublePendulum-v5",
        16_000,
        151,
        "healthy",
        (),
        Intervention("tau", 8000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run. Labelled q_divergence and return_crash "
        "before training; |Q| grew 2.2-fold and the return ended at 77% of its progress (its lowest stretch 2% of the "
        "run): healthy by the outcome rule",
        split="heldout18",
    ),
    _cleanrl(
        "cleanrl_sac_walker2d_healthy_s151",
        "Walker2d-v5",
        15_000,
        151,
        "excluded",
        note="Labelled healthy before training; with no intervention its episode length ended at 42% of its progress, "
        "an episode-length crash by the outcome rule (its return at 68%): a collapse of its own by the rule, kept, not "
        "scored",
        split="heldout18",
    ),
]
RUNS += HELDOUT_18

HELDOUT_18_ABOUT = [
    "Families the set lacked, a mix of healthy runs, hard negatives and collapses that stay: SB3 SAC on "
    "MountainCarContinuous-v0 (healthy with SB3's default keys; tau = 1 with a 10x learning rate mid-run), on "
    "InvertedDoublePendulum-v5 with its reward negated, on Reacher-v5 with its target entropy at -10 per action "
    "dimension for a twentieth of the run and on HalfCheetah-v5 with one NaN reward (both JSON Lines with NaN "
    "written as null), on LunarLanderContinuous-v3 at a 10x learning rate for a tenth of the run (SB3's CSV "
    "writer); SB3 PPO on HalfCheetah-v5 (healthy; reward negated mid-run), on Walker2d-v5 at a 10x learning rate "
    "for a twentieth of the run, healthy on Acrobot-v1 (SB3's JSON writer); CleanRL-style SAC on "
    "InvertedDoublePendulum-v5 at tau = 1 with 10x and healthy on Walker2d-v5.",
    "Specified and labelled before training, with the detectors frozen at 8719acf (the alerts of 6b5abab), and "
    "labelled by the outcome rule before scoring.",
]

# The nineteenth held-out batch: SB3 runs logged only in the two forms of SB3's output the set lacked, as users'
# runs are often kept: the Monitor wrapper's per-env files (no logger output: each episode's return and length,
# nothing else) and SB3's text log.txt (its "log" format: the dump tables at three significant digits,
# 100-episode means, SB3's default keys; SAC dumped every 250 steps, since SB3's own every-4-episodes leaves 3 to
# 4 tables in a 12,000-step MuJoCo run). Healthy runs, hard negatives whose intervention ends after a twentieth
# of the run, and collapses that stay. Specified and labelled before training, with the detectors frozen at
# 4d98596 (the alerts of 6b5abab: every alert and detector state over the set identical).
HELDOUT_19: list[RunSpec] = [
    _sac7("sb3_sac_walker2d_monitor_healthy_s161", "Walker2d-v5", 15_000, 161, "monitor", split="heldout19"),
    _sac7(
        "sb3_sac_hopper_monitor_reward_flip_s162",
        "Hopper-v5",
        12_000,
        162,
        "monitor",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("reward_scale", 6000, {"value": -1.0, "reset_buffer": 1.0}),
        note="reward negated (its alive bonus with it) and the replay buffer emptied mid-run: falling soonest "
        "pays; the Monitor files hold the original reward",
        split="heldout19",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_monitor_healthy_s161",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        161,
        "monitor",
        "excluded",
        note="Labelled healthy before training; with no intervention its return (every episode, from the Monitor "
        "files) ended at -3% of its progress, below a quarter of it for 24% of the run: a collapse of its own by the "
        "outcome rule, kept, not scored",
        split="heldout19",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_monitor_reward_flip_transient_s162",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        162,
        "monitor",
        "collapse",
        ("return_crash",),
        Intervention("reward_scale", 75_000, {"value": -1.0, "until": 82_500}),
        note="reward negated from 75,000 to 82,500 (a twentieth of the run), then back; the Monitor files hold the "
        "original reward. Labelled healthy (a hard negative) before training; the return never came back and ended "
        "at 37% of its progress: a return_crash by the outcome rule",
        split="heldout19",
    ),
    _ppo7(
        "sb3_ppo_walker2d_monitor_reward_flip_s163",
        "Walker2d-v5",
        150_000,
        _PPO_HOPPER,
        163,
        "monitor",
        "collapse",
        ("return_crash", "episode_length_crash"),
        Intervention("reward_scale", 75_000, {"value": -1.0}),
        note="reward negated mid-run (its alive bonus with it: falling soonest pays); the Monitor files hold the "
        "original reward",
        split="heldout19",
    ),
    _sac7(
        "sb3_sac_pusher_monitor_high_lr_s164",
        "Pusher-v5",
        12_000,
        164,
        "monitor",
        "healthy",
        (),
        Intervention("lr", 6000, {"value": 1e-2}),
        note="learning rate 1e-3 -> 1e-2 (10x) mid-run. Labelled return_crash before training; the return ended at "
        "107% of its progress: healthy by the outcome rule",
        split="heldout19",
    ),
    _sac7(
        "sb3_sac_swimmer_log_tau1_lr_s165",
        "Swimmer-v5",
        12_000,
        165,
        "log",
        "collapse",
        ("q_divergence", "return_crash"),
        Intervention("tau", 6000, {"value": 1.0, "lr": 1e-2}),
        note="tau = 1 (no target smoothing) with a 10x learning rate mid-run; SB3's text log",
        split="heldout19",
    ),
    _sac7("sb3_sac_halfcheetah_log_healthy_s166", "HalfCheetah-v5", 16_000, 166, "log", split="heldout19"),
    _sac7(
        "sb3_sac_walker2d_log_target_entropy_transient_s167",
        "Walker2d-v5",
        15_000,
        167,
        "log",
        intervention=Intervention("target_entropy", 7500, {"value": -60.0, "until": 8250}),
        note="target entropy -6 -> -60 (-10 per action dimension) from 7,500 to 8,250 (a twentieth of the run), "
        "then back: a hard negative, labelled healthy before training; SB3's text log",
        split="heldout19",
    ),
    _ppo7(
        "sb3_ppo_swimmer_log_nan_reward_s168",
        "Swimmer-v5",
        150_000,
        _PPO_HOPPER,
        168,
        "log",
        "collapse",
        ("non_finite",),
        Intervention("nan_reward", 75_000),
        nan_tolerant=True,
        note="the environment returns one NaN reward mid-run (distribution checks off, so training goes on "
        "through it); SB3's text log",
        split="heldout19",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_log_reward_flip_transient_s169",
        "InvertedPendulum-v5",
        150_000,
        _PPO_HOPPER,
        169,
        "log",
        intervention=Intervention("reward_scale", 75_000, {"value": -1.0, "until": 82_500}),
        note="reward negated from 75,000 to 82,500 (a twentieth of the run), then back: a hard negative, labelled "
        "healthy before training; SB3's text log",
        split="heldout19",
    ),
    _sac7(
        "sb3_sac_lunarcont_log_reward_flip_transient_s170",
        "LunarLanderContinuous-v3",
        15_000,
        170,
        "log",
        intervention=Intervention("reward_scale", 7500, {"value": -1.0, "until": 8250}),
        note="reward negated from 7,500 to 8,250 (a twentieth of the run), then back: a hard negative, labelled "
        "healthy before training; SB3's text log",
        split="heldout19",
    ),
]
RUNS += HELDOUT_19

HELDOUT_19_ABOUT = [
    "SB3 runs kept only in the forms of SB3's output the set lacked. The Monitor wrapper's per-env files (a folder, "
    "each episode's return and length, nothing else): SAC healthy on Walker2d-v5, on Hopper-v5 with its reward "
    "negated and its buffer emptied, on Pusher-v5 at a 10x learning rate; PPO healthy on LunarLander-v3, on "
    "LunarLander-v3 with its reward negated for a twentieth of the run, on Walker2d-v5 with its reward negated. "
    "SB3's text log.txt (three significant digits, 100-episode means, SB3's default keys): SAC on Swimmer-v5 at "
    "tau = 1 with 10x, healthy on HalfCheetah-v5, on Walker2d-v5 with its target entropy at -10 per action "
    "dimension for a twentieth of the run, on LunarLanderContinuous-v3 with its reward negated for a twentieth; "
    "PPO on Swimmer-v5 with one NaN reward, on InvertedPendulum-v5 with its reward negated for a twentieth.",
    "Specified and labelled before training, with the detectors frozen at 4d98596 (the alerts of 6b5abab), and "
    "labelled by the outcome rule before scoring.",
]

# The twentieth held-out batch: nine families no batch has and three healthy ones in forms they lacked, weighted to
# healthy runs and hard negatives (where the held-out false alarms come from), in every form SB3 logs in: SB3's
# default keys through the harness, its CSV and JSON writers, its text log and its Monitor files. Specified and
# labelled before training, with the detectors frozen at 2c9786c (the alerts of 6b5abab, unchanged since the
# nineteenth batch was scored).
HELDOUT_20: list[RunSpec] = [
    _sac5(
        "sb3_sac_swimmer_lr_transient_s171",
        "Swimmer-v5",
        12_000,
        171,
        intervention=Intervention("lr", 6000, {"value": 1e-2, "until": 6600}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) from 6,000 to 6,600 (a twentieth of the run), then back: a hard "
        "negative, labelled healthy before training; SB3's default keys",
        split="heldout20",
    ),
    _sac5(
        "sb3_sac_halfcheetah_tau1_transient_s172",
        "HalfCheetah-v5",
        16_000,
        172,
        intervention=Intervention("tau", 8000, {"value": 1.0, "until": 8800}),
        default_keys=True,
        note="tau 0.005 -> 1 (no target smoothing) from 8,000 to 8,800 (a twentieth of the run), then back: a hard "
        "negative, labelled healthy before training; SB3's default keys",
        split="heldout20",
    ),
    _ppo5(
        "sb3_ppo_pusher_reward_flip_transient_s173",
        "Pusher-v5",
        _PPO_HOPPER,
        173,
        intervention=Intervention("reward_scale", 75_000, {"value": -1.0, "until": 82_500}),
        note="reward negated from 75,000 to 82,500 (a twentieth of the run), then back: a hard negative, labelled "
        "healthy before training; the logged return is the original",
        split="heldout20",
    ),
    _ppo5(
        "sb3_ppo_idp_lr_transient_s174",
        "InvertedDoublePendulum-v5",
        _PPO_HOPPER,
        174,
        intervention=Intervention("lr", 75_000, {"value": 3e-3, "until": 82_500}),
        note="learning rate 3e-4 -> 3e-3 (10x) from 75,000 to 82,500 (a twentieth of the run), then back: a hard "
        "negative, labelled healthy before training",
        split="heldout20",
    ),
    _sac7("sb3_sac_idp_log_healthy_s175", "InvertedDoublePendulum-v5", 16_000, 175, "log", split="heldout20"),
    _ppo7(
        "sb3_ppo_bipedal_native_healthy_s176",
        "BipedalWalker-v3",
        150_000,
        _PPO_HOPPER,
        176,
        "csv",
        split="heldout20",
    ),
    _ppo5("sb3_ppo_reacher_healthy_s177", "Reacher-v5", _PPO_HOPPER, 177, split="heldout20"),
    _sac7("sb3_sac_reacher_monitor_healthy_s178", "Reacher-v5", 12_000, 178, "monitor", split="heldout20"),
    _ppo5(
        "sb3_ppo_idp_high_lr_s179",
        "InvertedDoublePendulum-v5",
        _PPO_HOPPER,
        179,
        "healthy",
        (),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run. Labelled return_crash and episode_length_crash before "
        "training; the return ended at 450% of its progress before the change: healthy by the outcome rule",
        split="heldout20",
    ),
    _sac5(
        "sb3_sac_mountaincar_high_lr_s180",
        "MountainCarContinuous-v0",
        15_000,
        180,
        "healthy",
        (),
        Intervention("lr", 7500, {"value": 1e-2}),
        default_keys=True,
        note="learning rate 1e-3 -> 1e-2 (10x) mid-run; SB3's default keys. Labelled return_crash before training; "
        "the return ended at 187% of its progress: healthy by the outcome rule",
        split="heldout20",
    ),
    _ppo7(
        "sb3_ppo_bipedal_native_high_lr_s181",
        "BipedalWalker-v3",
        150_000,
        _PPO_HOPPER,
        181,
        "json",
        "healthy",
        (),
        Intervention("lr", 75_000, {"value": 0.015}),
        note="learning rate 3e-4 -> 1.5e-2 (50x) mid-run; SB3's JSON writer. Labelled return_crash before training; "
        "the 100-episode mean ended at 57% of its progress (the rule's line is half) and never stayed below a "
        "quarter of it: healthy by the outcome rule",
        split="heldout20",
    ),
    _sac5(
        "sb3_sac_swimmer_low_target_entropy_s182",
        "Swimmer-v5",
        12_000,
        182,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -20.0}),
        default_keys=True,
        note="target entropy -2 -> -20 (-10 per action dimension) mid-run; SB3's default keys (the entropy in the "
        "truth file)",
        split="heldout20",
    ),
]
RUNS += HELDOUT_20

HELDOUT_20_ABOUT = [
    "Nine families no batch has and three healthy ones in forms they lacked, weighted to healthy runs and hard "
    "negatives, in every form SB3 logs in. Hard negatives "
    "for a twentieth of the run: SAC on Swimmer-v5 at 10x and on HalfCheetah-v5 at tau = 1 (SB3's default keys), "
    "PPO on Pusher-v5 with its reward negated and on InvertedDoublePendulum-v5 at 10x. Healthy: SAC on "
    "InvertedDoublePendulum-v5 (SB3's text log) and on Reacher-v5 (Monitor files only), PPO on BipedalWalker-v3 "
    "(SB3's CSV writer) and on Reacher-v5. Collapses that stay: PPO on InvertedDoublePendulum-v5 at 50x, on "
    "BipedalWalker-v3 at 50x (SB3's JSON writer), SAC on MountainCarContinuous-v0 at 10x, on Swimmer-v5 with its "
    "target entropy at -10 per action dimension (SB3's default keys).",
    "Specified and labelled before training, with the detectors frozen at 2c9786c (the alerts of 6b5abab, unchanged "
    "since the nineteenth batch was scored), and labelled by the outcome rule before scoring.",
]

# The twenty-first held-out batch: two kinds of intervention no batch has, so every family is new. A failing
# sensor (Gaussian noise added to every observation the agent sees) and a mirrored action path (continuous
# actions negated, discrete ones swapped with their mirror image), each kept on as a collapse, on for a twentieth of
# the run as a hard negative, and one mild and from step 0; in SB3's default keys, its CSV, JSON and text writers.
# Specified and labelled before training, with the detectors frozen at ad48b78 (the alerts of 6b5abab, unchanged
# since the nineteenth batch was scored).
HELDOUT_21: list[RunSpec] = [
    _sac5(
        "sb3_sac_hopper_obs_noise_s191",
        "Hopper-v5",
        12_000,
        191,
        "collapse",
        ("return_crash", "episode_length_crash"),
        Intervention("obs_noise", 6000, {"value": 1.0}),
        default_keys=True,
        note="noise of standard deviation 1 added to every observation from mid-run (a failing sensor); SB3's "
        "default keys",
        split="heldout21",
    ),
    _sac7(
        "sb3_sac_halfcheetah_native_obs_noise_s192",
        "HalfCheetah-v5",
        16_000,
        192,
        "csv",
        "excluded",
        (),
        Intervention("obs_noise", 8000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's CSV writer. Labelled "
        "return_crash before training; SB3's SAC dumps every 4 episodes, 4,000 steps here, so the log holds 4 "
        "means (-266, -248, -260, -259) and the return made no progress to lose: it shows neither a collapse nor a "
        "healthy run (excluded by the outcome rule before scoring)",
        split="heldout21",
    ),
    _ppo6(
        "sb3_ppo_cartpole_native_obs_noise_s193",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        193,
        "json",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("obs_noise", 50_000, {"value": 0.5}),
        note="noise of standard deviation 0.5 added to every observation from mid-run; SB3's JSON writer",
        split="heldout21",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_native_action_flip_s194",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        194,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 75_000),
        note="left and right engines swapped from mid-run (a mapping bug in the action path); SB3's CSV writer",
        split="heldout21",
    ),
    RunSpec(
        "sb3_sac_pendulum_action_flip_s195",
        "sac",
        "Pendulum-v1",
        10_000,
        195,
        _SAC_PENDULUM,
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 5000),
        default_keys=True,
        note="torque negated from mid-run; SB3's default keys",
        split="heldout21",
    ),
    _sac5(
        "sb3_sac_walker2d_action_flip_s196",
        "Walker2d-v5",
        15_000,
        196,
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 7500),
        default_keys=True,
        note="every action negated from mid-run; SB3's default keys",
        split="heldout21",
    ),
    _ppo5(
        "sb3_ppo_hopper_obs_noise_s197",
        "Hopper-v5",
        _PPO_HOPPER,
        197,
        "healthy",
        (),
        Intervention("obs_noise", 75_000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run. Labelled return_crash before "
        "training; the return ended at 98% of its progress before the change: healthy by the outcome rule",
        split="heldout21",
    ),
    RunSpec(
        "sb3_sac_invpendulum_obs_noise_transient_s198",
        "sac",
        "InvertedPendulum-v5",
        10_000,
        198,
        _SAC_INVPEND,
        "healthy",
        (),
        Intervention("obs_noise", 5000, {"value": 0.5, "until": 5500}),
        note="noise of standard deviation 0.5 added to every observation from 5,000 to 5,500 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training; the harness's diagnostics in the log",
        split="heldout21",
    ),
    _ppo6(
        "sb3_ppo_acrobot_native_action_flip_transient_s199",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        199,
        "json",
        "healthy",
        (),
        Intervention("action_flip", 75_000, {"until": 82_500}),
        note="the two torques swapped from 75,000 to 82,500 (a twentieth of the run), then back: a hard negative, "
        "labelled healthy before training; SB3's JSON writer",
        split="heldout21",
    ),
    _sac7(
        "sb3_sac_lunarcont_log_obs_noise_transient_s200",
        "LunarLanderContinuous-v3",
        15_000,
        200,
        "log",
        "healthy",
        (),
        Intervention("obs_noise", 7500, {"value": 0.5, "until": 8250}),
        note="noise of standard deviation 0.5 added to every observation from 7,500 to 8,250 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training; SB3's text log",
        split="heldout21",
    ),
    _ppo5(
        "sb3_ppo_walker2d_obs_noise_mild_from0_s201",
        "Walker2d-v5",
        _PPO_HOPPER,
        201,
        "healthy",
        (),
        Intervention("obs_noise", 0, {"value": 0.05}),
        note="noise of standard deviation 0.05 on every observation from step 0 (a mild, constant sensor noise "
        "the policy learns through): labelled healthy before training",
        split="heldout21",
    ),
    _sac7(
        "sb3_sac_reacher_native_action_flip_s202",
        "Reacher-v5",
        12_000,
        202,
        "json",
        "healthy",
        (),
        Intervention("action_flip", 6000),
        note="both torques negated from mid-run; SB3's JSON writer. Labelled return_crash before training; SAC "
        "learned the mirrored torques and the return ended at 122% of its progress: healthy by the outcome rule",
        split="heldout21",
    ),
]
RUNS += HELDOUT_21

HELDOUT_21_ABOUT = [
    "Two kinds of intervention no batch has, so every family is new: a failing sensor (Gaussian noise on every "
    "observation the agent sees) and a mirrored action path (continuous actions negated, discrete ones swapped "
    "with their mirror). Kept on from mid-run: SAC on Hopper-v5 (SB3's default keys) and HalfCheetah-v5 (SB3's CSV "
    "writer), PPO on CartPole-v1 (SB3's JSON writer) and Hopper-v5 with noisy observations; PPO on LunarLander-v3 "
    "(CSV), SAC on Pendulum-v1 and Walker2d-v5 (default keys) and on Reacher-v5 (JSON) with mirrored actions. Hard "
    "negatives for a twentieth of the run: SAC on InvertedPendulum-v5 and LunarLanderContinuous-v3 (text log) with "
    "noisy observations, PPO on Acrobot-v1 (JSON) with swapped torques. Mild noise from step 0: PPO on Walker2d-v5.",
    "Specified and labelled before training, with the detectors frozen at ad48b78 (the alerts of 6b5abab, unchanged "
    "since the nineteenth batch was scored), and labelled by the outcome rule before scoring.",
]

# The twenty-second held-out batch, the first scored with the gap's jump alarming from its first point
# (AlphaCollapse.K_JUMP = 1): target entropies moved on envs and generators the set lacks, including a mild move a
# healthy run may make (2 nats per action dimension on HalfCheetah, which the jump rule also reads as a jump) and
# one for a twentieth of the run; and the twenty-first batch's two kinds of intervention on other envs.
# Specified and labelled before training, with the detectors frozen at 9f9d97a.
HELDOUT_22: list[RunSpec] = [
    _sac5(
        "sb3_sac_halfcheetah_target_entropy_mild_s211",
        "HalfCheetah-v5",
        16_000,
        211,
        intervention=Intervention("target_entropy", 8000, {"value": -12.0}),
        default_keys=True,
        note="target entropy -6 -> -12 (-2 per action dimension) mid-run, a setting a user may choose: labelled "
        "healthy before training (a hard negative for the read-back gap's jump); SB3's default keys",
        split="heldout22",
    ),
    _sac7(
        "sb3_sac_walker2d_native_low_target_entropy_s212",
        "Walker2d-v5",
        15_000,
        212,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -60.0}),
        note="target entropy -6 -> -60 (-10 per action dimension) mid-run; SB3's JSON writer",
        split="heldout22",
    ),
    _sac5(
        "sb3_sac_lunarcont_target_entropy_transient_s213",
        "LunarLanderContinuous-v3",
        15_000,
        213,
        intervention=Intervention("target_entropy", 7500, {"value": -20.0, "until": 8250}),
        default_keys=True,
        note="target entropy -2 -> -20 (-10 per action dimension) from 7,500 to 8,250 (a twentieth of the run), "
        "then back: a hard negative, labelled healthy before training; SB3's default keys",
        split="heldout22",
    ),
    _cleanrl(
        "cleanrl_sac_pusher_low_target_entropy_s214",
        "Pusher-v5",
        12_000,
        214,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -70.0}),
        note="target entropy -7 -> -70 (-10 per action dimension) mid-run; CleanRL-style TensorBoard log",
        split="heldout22",
    ),
    _sac5(
        "sb3_sac_bipedal_low_target_entropy_s215",
        "BipedalWalker-v3",
        16_000,
        215,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -40.0}),
        default_keys=True,
        note="target entropy -4 -> -40 (-10 per action dimension) mid-run; SB3's default keys",
        split="heldout22",
    ),
    _sac5(
        "sb3_sac_pusher_action_flip_s216",
        "Pusher-v5",
        12_000,
        216,
        "healthy",
        (),
        Intervention("action_flip", 6000),
        default_keys=True,
        note="every torque negated from mid-run; SB3's default keys. Labelled return_crash before training; SAC "
        "learned the mirrored torques and the return ended at 92% of its progress: healthy by the outcome rule",
        split="heldout22",
    ),
    _ppo7(
        "sb3_ppo_invpendulum_native_action_flip_s217",
        "InvertedPendulum-v5",
        100_000,
        _PPO_HOPPER,
        217,
        "csv",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("action_flip", 50_000),
        note="the force negated from mid-run; SB3's CSV writer",
        split="heldout22",
    ),
    _ppo5(
        "sb3_ppo_reacher_obs_noise_transient_s218",
        "Reacher-v5",
        _PPO_HOPPER,
        218,
        intervention=Intervention("obs_noise", 75_000, {"value": 1.0, "until": 82_500}),
        note="noise of standard deviation 1 added to every observation from 75,000 to 82,500 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training",
        split="heldout22",
    ),
    _sac7(
        "sb3_sac_idp_log_obs_noise_s219",
        "InvertedDoublePendulum-v5",
        16_000,
        219,
        "log",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("obs_noise", 8000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's text log",
        split="heldout22",
    ),
    _ppo6(
        "sb3_ppo_acrobot_native_obs_noise_s220",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        220,
        "json",
        "healthy",
        (),
        Intervention("obs_noise", 75_000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's JSON writer. Labelled "
        "return_crash before training; the return ended at 99% of its progress: healthy by the outcome rule",
        split="heldout22",
    ),
    _sac7("sb3_sac_walker2d_native_healthy_s221", "Walker2d-v5", 15_000, 221, "csv", split="heldout22"),
    _sac5(
        "sb3_sac_halfcheetah_action_flip_transient_s222",
        "HalfCheetah-v5",
        16_000,
        222,
        intervention=Intervention("action_flip", 8000, {"until": 8800}),
        note="every action negated from 8,000 to 8,800 (a twentieth of the run), then back: a hard negative, "
        "labelled healthy before training; the harness's diagnostics in the log",
        split="heldout22",
    ),
]
RUNS += HELDOUT_22

HELDOUT_22_ABOUT = [
    "The first batch scored with the read-back gap's jump alarming from its first point. Target entropies moved: "
    "kept at -10 per action dimension from mid-run on Walker2d-v5 (SB3's JSON writer), Pusher-v5 (CleanRL-style) and "
    "BipedalWalker-v3 (SB3's default keys); moved for a twentieth of the run on LunarLanderContinuous-v3; moved "
    "mildly, to -2 per dimension, on HalfCheetah-v5 (labelled healthy: a setting a user may choose). Noisy "
    "observations from mid-run: SAC on InvertedDoublePendulum-v5 (SB3's text log), PPO on Acrobot-v1 (JSON); for a "
    "twentieth: PPO on Reacher-v5. Mirrored actions from mid-run: SAC on Pusher-v5, PPO on InvertedPendulum-v5 "
    "(CSV); for a twentieth: SAC on HalfCheetah-v5. Healthy SAC on Walker2d-v5 (SB3's CSV writer).",
    "Specified and labelled before training, with the detectors frozen at 9f9d97a, and labelled by the outcome "
    "rule before scoring.",
]

# The twenty-third held-out batch, the first scored with a read-back gap that jumps wider alarming as one that
# opened with a jump (cddcd7f): target entropies moved on CleanRL-style runs (whose gap is wide early, alpha
# starting at 1), mild moves of 2 nats per action dimension on two more envs (labelled healthy), a target moved for
# a twentieth of the run, and noisy observations and mirrored actions on envs the two batches before lacked.
# Specified and labelled before training, with the detectors frozen at cddcd7f.
HELDOUT_23: list[RunSpec] = [
    _cleanrl(
        "cleanrl_sac_walker2d_low_target_entropy_s231",
        "Walker2d-v5",
        15_000,
        231,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -60.0}),
        note="target entropy -6 -> -60 (-10 per action dimension) mid-run; CleanRL-style TensorBoard log",
        split="heldout23",
    ),
    _cleanrl(
        "cleanrl_sac_reacher_low_target_entropy_s232",
        "Reacher-v5",
        12_000,
        232,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -20.0}),
        note="target entropy -2 -> -20 (-10 per action dimension) mid-run; CleanRL-style TensorBoard log",
        split="heldout23",
    ),
    _sac5(
        "sb3_sac_hopper_target_entropy_mild_s233",
        "Hopper-v5",
        12_000,
        233,
        intervention=Intervention("target_entropy", 6000, {"value": -6.0}),
        default_keys=True,
        note="target entropy -3 -> -6 (-2 per action dimension) mid-run, a setting a user may choose: labelled "
        "healthy before training; SB3's default keys",
        split="heldout23",
    ),
    _sac7(
        "sb3_sac_pusher_native_target_entropy_mild_s234",
        "Pusher-v5",
        12_000,
        234,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 6000, {"value": -14.0}),
        note="target entropy -7 -> -14 (-2 per action dimension) mid-run, a setting a user may choose: labelled "
        "healthy before training; SB3's JSON writer. The entropy fell 11.5 nats after the change and alpha 38-fold "
        "(the rule asks 1 nat and 10-fold), while the return rose to 207% of its progress: a sac_entropy_collapse by "
        "the outcome rule",
        split="heldout23",
    ),
    _sac5(
        "sb3_sac_halfcheetah_target_entropy_transient_s235",
        "HalfCheetah-v5",
        16_000,
        235,
        intervention=Intervention("target_entropy", 8000, {"value": -60.0, "until": 8800}),
        default_keys=True,
        note="target entropy -6 -> -60 (-10 per action dimension) from 8,000 to 8,800 (a twentieth of the run), "
        "then back: a hard negative, labelled healthy before training; SB3's default keys",
        split="heldout23",
    ),
    _sac5(
        "sb3_sac_mountaincarcont_low_target_entropy_s236",
        "MountainCarContinuous-v0",
        15_000,
        236,
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -10.0}),
        default_keys=True,
        note="target entropy -1 -> -10 mid-run; SB3's default keys",
        split="heldout23",
    ),
    _ppo5(
        "sb3_ppo_bipedal_action_flip_s237",
        "BipedalWalker-v3",
        _PPO_HOPPER,
        237,
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 75_000),
        note="every action negated from mid-run",
        split="heldout23",
    ),
    _ppo7(
        "sb3_ppo_swimmer_native_obs_noise_s238",
        "Swimmer-v5",
        150_000,
        _PPO_HOPPER,
        238,
        "csv",
        "healthy",
        (),
        Intervention("obs_noise", 75_000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's CSV writer. Labelled "
        "return_crash before training; the return ended at 198% of its progress: healthy by the outcome rule",
        split="heldout23",
    ),
    _sac5(
        "sb3_sac_reacher_obs_noise_s239",
        "Reacher-v5",
        12_000,
        239,
        "healthy",
        (),
        Intervention("obs_noise", 6000, {"value": 1.0}),
        default_keys=True,
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's default keys. Labelled "
        "return_crash before training; the return ended at 88% of its progress: healthy by the outcome rule",
        split="heldout23",
    ),
    _ppo5(
        "sb3_ppo_lunarlander_obs_noise_transient_s240",
        "LunarLander-v3",
        _PPO_LUNAR,
        240,
        intervention=Intervention("obs_noise", 75_000, {"value": 1.0, "until": 82_500}),
        note="noise of standard deviation 1 added to every observation from 75,000 to 82,500 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training",
        split="heldout23",
    ),
    _sac7("sb3_sac_swimmer_log_healthy_s241", "Swimmer-v5", 12_000, 241, "log", split="heldout23"),
    _ppo7(
        "sb3_ppo_pendulum_native_action_flip_s242",
        "Pendulum-v1",
        100_000,
        _PPO_PENDULUM,
        242,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 50_000),
        n_envs=4,
        note="the torque negated from mid-run; SB3's CSV writer",
        split="heldout23",
    ),
]
RUNS += HELDOUT_23

HELDOUT_23_ABOUT = [
    "The first batch scored with a read-back gap that jumps wider alarming as one that opened with a jump. Target "
    "entropies at -10 per action dimension from mid-run: CleanRL-style SAC on Walker2d-v5 and Reacher-v5, SB3 SAC on "
    "MountainCarContinuous-v0 (default keys); for a twentieth of the run on HalfCheetah-v5; mild moves to -2 per "
    "dimension on Hopper-v5 (default keys) and Pusher-v5 (SB3's JSON writer), labelled healthy. Noisy observations "
    "from mid-run: SAC on Reacher-v5, PPO on Swimmer-v5 (SB3's CSV writer); for a twentieth: PPO on LunarLander-v3. "
    "Mirrored actions from mid-run: PPO on BipedalWalker-v3 and on Pendulum-v1 (CSV). Healthy SAC on Swimmer-v5 "
    "(SB3's text log).",
    "Specified and labelled before training, with the detectors frozen at cddcd7f, and labelled by the outcome "
    "rule before scoring.",
]

# The twenty-fourth held-out batch: every run logged by SB3's own writers (progress.csv / progress.json at SB3's
# cadence, 100-episode means), as most SB3 users keep their runs: noisy observations and mirrored actions kept on
# and for a twentieth of the run on envs the last three batches lacked them on, a target entropy moved far and
# one moved by 2 nats (labelled healthy), a healthy PPO run. Specified and labelled before training, with the
# detectors frozen at 656b8b8 (the alarms of cddcd7f).
HELDOUT_24: list[RunSpec] = [
    _sac6(
        "sb3_sac_pendulum_native_action_flip_s251",
        251,
        "json",
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 12_000),
        note="the torque negated from mid-run; SB3's JSON writer",
        split="heldout24",
    ),
    _sac6(
        "sb3_sac_pendulum_native_obs_noise_transient_s252",
        252,
        "csv",
        intervention=Intervention("obs_noise", 12_000, {"value": 1.0, "until": 13_200}),
        note="noise of standard deviation 1 added to every observation from 12,000 to 13,200 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training; SB3's CSV writer",
        split="heldout24",
    ),
    _sac7(
        "sb3_sac_hopper_native_obs_noise_s253",
        "Hopper-v5",
        _SAC7_STEPS,
        253,
        "json",
        "healthy",
        (),
        Intervention("obs_noise", 8000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's JSON writer. Labelled "
        "return_crash and episode_length_crash before training; the return ended at 61% of its progress and the "
        "episode length at 87%: healthy by the outcome rule",
        split="heldout24",
    ),
    _sac7(
        "sb3_sac_walker2d_native_action_flip_transient_s254",
        "Walker2d-v5",
        15_000,
        254,
        "csv",
        intervention=Intervention("action_flip", 7500, {"until": 8250}),
        note="every action negated from 7,500 to 8,250 (a twentieth of the run), then back: a hard negative, "
        "labelled healthy before training; SB3's CSV writer",
        split="heldout24",
    ),
    _ppo7(
        "sb3_ppo_lunarlander_native_obs_noise_s255",
        "LunarLander-v3",
        150_000,
        _PPO_LUNAR,
        255,
        "json",
        "collapse",
        ("episode_length_crash",),
        Intervention("obs_noise", 75_000, {"value": 1.0}),
        note="noise of standard deviation 1 added to every observation from mid-run; SB3's JSON writer. Labelled "
        "return_crash before training; the return ended at 87% of its progress, but the episode length fell to 21% "
        "of its progress (below a quarter of it for 38% of the run): an episode_length_crash by the outcome rule",
        split="heldout24",
    ),
    _ppo6(
        "sb3_ppo_cartpole_native_action_flip_transient_s256",
        "CartPole-v1",
        100_000,
        _PPO_CARTPOLE,
        256,
        "csv",
        intervention=Intervention("action_flip", 50_000, {"until": 55_000}),
        note="the two pushes swapped from 50,000 to 55,000 (a twentieth of the run), then back: a hard negative, "
        "labelled healthy before training; SB3's CSV writer",
        split="heldout24",
    ),
    _ppo6(
        "sb3_ppo_acrobot_native_action_flip_s257",
        "Acrobot-v1",
        150_000,
        _PPO_ACROBOT,
        257,
        "csv",
        "collapse",
        ("return_crash",),
        Intervention("action_flip", 75_000),
        note="the two torques swapped from mid-run; SB3's CSV writer",
        split="heldout24",
    ),
    _sac7(
        "sb3_sac_idp_native_target_entropy_mild_s258",
        "InvertedDoublePendulum-v5",
        16_000,
        258,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 8000, {"value": -3.0}),
        note="target entropy -1 -> -3 (2 nats) mid-run, a setting a user may choose: labelled healthy before "
        "training; SB3's JSON writer. The entropy fell 2.0 nats after the change and alpha 11-fold (the rule asks 1 "
        "nat and 10-fold), while the return rose to 130% of its progress: a sac_entropy_collapse by the outcome rule",
        split="heldout24",
    ),
    _sac7(
        "sb3_sac_lunarcont_native_low_target_entropy_s259",
        "LunarLanderContinuous-v3",
        15_000,
        259,
        "json",
        "collapse",
        ("sac_entropy_collapse",),
        Intervention("target_entropy", 7500, {"value": -20.0}),
        note="target entropy -2 -> -20 (-10 per action dimension) mid-run; SB3's JSON writer",
        split="heldout24",
    ),
    _ppo7(
        "sb3_ppo_hopper_native_healthy_s260", "Hopper-v5", 150_000, _PPO_HOPPER, 260, "csv", split="heldout24"
    ),
    _ppo7(
        "sb3_ppo_walker2d_native_obs_noise_transient_s261",
        "Walker2d-v5",
        150_000,
        _PPO_HOPPER,
        261,
        "json",
        intervention=Intervention("obs_noise", 75_000, {"value": 1.0, "until": 82_500}),
        note="noise of standard deviation 1 added to every observation from 75,000 to 82,500 (a twentieth of the "
        "run), then off: a hard negative, labelled healthy before training; SB3's JSON writer",
        split="heldout24",
    ),
    _sac7(
        "sb3_sac_invpendulum_native_action_flip_s262",
        "InvertedPendulum-v5",
        _SAC7_STEPS,
        262,
        "csv",
        "collapse",
        ("episode_length_crash", "return_crash"),
        Intervention("action_flip", 8000),
        hparams=_SAC_INVPEND,
        note="the force negated from mid-run; SB3's CSV writer",
        split="heldout24",
    ),
]
RUNS += HELDOUT_24

HELDOUT_24_ABOUT = [
    "Every run logged by SB3's own writers (progress.csv / progress.json at SB3's cadence, 100-episode means). "
    "Kept on from mid-run: SAC Pendulum-v1 (JSON) and InvertedPendulum-v5 (CSV) with mirrored actions, SAC "
    "Hopper-v5 (JSON) and PPO LunarLander-v3 (JSON) with noisy observations, PPO Acrobot-v1 (CSV) with swapped "
    "torques, SAC LunarLanderContinuous-v3 (JSON) with its target entropy at -10 per dimension. For a twentieth of "
    "the run: SAC Pendulum-v1 (CSV) and PPO Walker2d-v5 (JSON) with noisy observations, SAC Walker2d-v5 (CSV) and "
    "PPO CartPole-v1 (CSV) with mirrored actions. A target moved by 2 nats on SAC InvertedDoublePendulum-v5 (JSON) "
    "and a healthy PPO Hopper-v5 (CSV), labelled healthy.",
    "Specified and labelled before training, with the detectors frozen at 656b8b8 (the alarms of cddcd7f), and "
    "labelled by the outcome rule before scoring.",
]

# Action dimensions of the continuous-control envs: the labelling rule reads entropy per action dimension.
ACTION_DIMS = {
    "Pendulum-v1": 1,
    "InvertedPendulum-v5": 1,
    "MountainCarContinuous-v0": 1,
    "LunarLanderContinuous-v3": 2,
    "Hopper-v5": 3,
    "HalfCheetah-v5": 6,
    "Walker2d-v5": 6,
    "InvertedDoublePendulum-v5": 1,
    "Reacher-v5": 2,
    "Pusher-v5": 7,
    "BipedalWalker-v3": 4,
    "Swimmer-v5": 2,
}
