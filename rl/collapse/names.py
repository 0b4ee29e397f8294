"""The one table that maps the metric names Canary, Stable-Baselines3 and CleanRL write to canonical signals.

A detector reads a canonical signal ("return", "entropy", "alpha", …), never a library's key, so a log from
any of those libraries is diagnosed the same way. `sign` flips a metric that is logged negated (SB3's PPO
writes `train/entropy_loss` = −entropy); `cumulative` marks a throughput that is an average since the start
(SB3's `time/fps`, CleanRL's `charts/SPS`), which the throughput detector turns back into a current rate.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Signal:
    """What a raw metric key means to the detectors."""

    name: str
    sign: float = 1.0
    cumulative: bool = False
    source: str = "train"  # eval | train: eval series are preferred where both exist


RETURN = "return"
SUCCESS = "success"
EPISODE_LEN = "episode_len"
ENTROPY = "entropy"
ALPHA = "alpha"
Q_VALUE = "q_value"
CRITIC_LOSS = "critic_loss"
SATURATION = "action_saturation"
THROUGHPUT = "throughput"
KL = "approx_kl"
CLIP_FRACTION = "clip_fraction"  # PPO: the share of samples the ratio clip cut, high when updates overshoot
ALPHA_LOSS = "alpha_loss"
ACTOR_LOSS = (
    "actor_loss"  # SAC's actor loss, alpha * log pi - Q: its magnitude follows |Q| when Q is not logged
)

# gamma where neither the run config nor the log's hyperparameters say (Stable-Baselines3's and CleanRL's default)
DEFAULT_GAMMA = 0.99

# How each alpha-loss key was computed, so the gap between the policy's entropy and its target can be read back
# from (alpha, alpha loss): with g = mean(log pi + target) = target - entropy, SB3 writes -log(alpha) * g and
# CleanRL and Canary write -alpha * g.
ALPHA_LOSS_FORM: dict[str, str] = {
    "train/ent_coef_loss": "log_alpha",
    "losses/alpha_loss": "alpha",
}

SIGNALS: dict[str, Signal] = {
    # Canary (ManiSkill/CleanRL style)
    "eval/return": Signal(RETURN, source="eval"),
    "eval/success_once": Signal(SUCCESS, source="eval"),
    "eval/success_at_end": Signal(SUCCESS, source="eval"),
    "eval/episode_len": Signal(EPISODE_LEN, source="eval"),
    "train/return": Signal(RETURN),
    "train/episode_len": Signal(EPISODE_LEN),
    "train/success_once": Signal(SUCCESS),
    "losses/entropy": Signal(ENTROPY),
    "losses/alpha": Signal(ALPHA),
    "losses/qf_mean_values": Signal(Q_VALUE),
    "losses/qf_loss": Signal(CRITIC_LOSS),
    "losses/approx_kl": Signal(KL),
    "losses/clipfrac": Signal(CLIP_FRACTION),
    "losses/clip_fraction": Signal(CLIP_FRACTION),
    "losses/alpha_loss": Signal(ALPHA_LOSS),
    "losses/actor_loss": Signal(ACTOR_LOSS),
    "train/action_saturation": Signal(SATURATION),
    "time/sps": Signal(THROUGHPUT),
    # Stable-Baselines3
    "rollout/ep_rew_mean": Signal(RETURN),
    "rollout/ep_len_mean": Signal(EPISODE_LEN),
    "rollout/success_rate": Signal(SUCCESS),
    "eval/mean_reward": Signal(RETURN, source="eval"),
    "eval/mean_ep_length": Signal(EPISODE_LEN, source="eval"),
    "eval/success_rate": Signal(SUCCESS, source="eval"),
    "train/ent_coef": Signal(ALPHA),
    "train/entropy_loss": Signal(ENTROPY, sign=-1.0),
    "train/critic_loss": Signal(CRITIC_LOSS),
    "train/approx_kl": Signal(KL),
    "train/clip_fraction": Signal(CLIP_FRACTION),
    "train/ent_coef_loss": Signal(ALPHA_LOSS),
    "train/actor_loss": Signal(ACTOR_LOSS),
    "time/fps": Signal(THROUGHPUT, cumulative=True),
    # Stable-Baselines3's Monitor files, one point per episode (canary/sb3_logs.py names them)
    "monitor/episode_reward": Signal(RETURN),
    "monitor/episode_length": Signal(EPISODE_LEN),
    "monitor/is_success": Signal(SUCCESS),
    # CleanRL
    "charts/episodic_return": Signal(RETURN),
    "charts/episodic_length": Signal(EPISODE_LEN),
    "losses/qf1_values": Signal(Q_VALUE),
    "losses/qf2_values": Signal(Q_VALUE),
    "losses/qf1_loss": Signal(CRITIC_LOSS),
    "charts/SPS": Signal(THROUGHPUT, cumulative=True),
    # ManiSkill baselines and the proposed diagnostics
    "eval/success_once_rate": Signal(SUCCESS, source="eval"),
    "diag/action_saturation_frac": Signal(SATURATION),
    "diag/policy_entropy": Signal(ENTROPY),
    "time/rollout_fps": Signal(THROUGHPUT),
}

# Substrings of keys whose values must be finite (every loss, Q value, coefficient, norm and normalizer).
NON_FINITE_WATCH = (
    "loss",
    "q",
    "alpha",
    "ent_coef",
    "entropy",
    "norm",
    "rms",
    "value",
    "return",
    "rew",
    "kl",
)
# Keys that are bookkeeping, never a learning signal.
NON_FINITE_SKIP_PREFIXES = ("time/",)


# Among the points of one step, causes before their effects: the tuner's and the critic's signals (alpha and its
# loss, Q, losses, KL, and every key no detector reads) first, the policy's state (entropy, saturation) next,
# performance last, so a leading indicator's shift at that step is on the board when what it explains is judged.
_FEED_RANK = {ENTROPY: 1, SATURATION: 1, RETURN: 2, SUCCESS: 2, EPISODE_LEN: 2}


def feed_order(key: str) -> tuple[int, str]:
    """Where a key's point goes among those of the same step (each rank by name); `canary doctor`, the
    benchmark and ingest all feed the detectors in (step, feed_order) order, so they raise the same alerts."""
    signal = SIGNALS.get(key)
    return (_FEED_RANK.get(signal.name, 0) if signal is not None else 0, key)


def signal_for(key: str) -> Signal | None:
    """The canonical signal a raw metric key feeds, or None when no detector reads it."""
    return SIGNALS.get(key)


def watched_for_non_finite(key: str) -> bool:
    """Whether a NaN/Inf in this key means the run is broken."""
    if key.startswith(NON_FINITE_SKIP_PREFIXES):
        return False
    low = key.lower()
    return key in SIGNALS or any(part in low for part in NON_FINITE_WATCH)
