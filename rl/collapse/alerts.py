"""What a detection looks like to the rest of Canary: the Alert record, the signatures and their advice."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

Severity = Literal["warning", "critical"]
SEVERITY_RANK: dict[str, int] = {"warning": 1, "critical": 2}

NON_FINITE = "non_finite"
SAC_ENTROPY_COLLAPSE = "sac_entropy_collapse"
ALPHA_RUNAWAY = "alpha_runaway"
PPO_ENTROPY_COLLAPSE = "ppo_entropy_collapse"
ACTION_SATURATION = "action_saturation"
Q_DIVERGENCE = "q_divergence"
EPISODE_LENGTH_CRASH = "episode_length_crash"
RETURN_CRASH = "return_crash"
SUCCESS_CRASH = "success_crash"
THROUGHPUT_DROP = "throughput_drop"

# Infrastructure signatures say the machine slowed, not that learning failed; policies and the benchmark
# keep them apart from the learning ones.
INFRASTRUCTURE: frozenset[str] = frozenset({THROUGHPUT_DROP})

TITLES: dict[str, str] = {
    NON_FINITE: "non-finite value (NaN/Inf)",
    SAC_ENTROPY_COLLAPSE: "SAC entropy collapse",
    ALPHA_RUNAWAY: "SAC alpha runaway",
    PPO_ENTROPY_COLLAPSE: "PPO entropy collapse",
    ACTION_SATURATION: "action saturation",
    Q_DIVERGENCE: "Q-value divergence",
    EPISODE_LENGTH_CRASH: "episode-length crash",
    RETURN_CRASH: "return crash",
    SUCCESS_CRASH: "success crash",
    THROUGHPUT_DROP: "throughput drop (infrastructure)",
}

ADVICE: dict[str, str] = {
    NON_FINITE: (
        "A loss, Q value or coefficient became NaN/Inf and training cannot recover from it. Roll back to the last "
        "healthy checkpoint; lower the learning rate, clip gradients (max_grad_norm), and check the environment "
        "for NaN observations or rewards — one bad transition in the replay buffer poisons every later update."
    ),
    SAC_ENTROPY_COLLAPSE: (
        "The entropy tuner drove alpha toward zero and the policy became near-deterministic; a small bias is then "
        "reinforced by the critic until the actions saturate at full lock. Raise the target entropy or floor alpha "
        "(sac.alpha_floor), and roll back to a checkpoint from before the onset."
    ),
    ALPHA_RUNAWAY: (
        "alpha keeps growing: the target entropy cannot be reached (a target that does not fit the action space, "
        "e.g. a continuous-style target on discrete actions, or a wrong action dimension). Check target_entropy "
        "against the action space, lower alpha_lr, or cap alpha."
    ),
    PPO_ENTROPY_COLLAPSE: (
        "The policy stopped exploring before it solved the task. Add an entropy bonus (ppo.ent_coef 0.001-0.01), "
        "lower the learning rate or the number of update epochs, or set target_kl to bound each update."
    ),
    ACTION_SATURATION: (
        "Most action components sit at the bounds (|a| > 0.99): the tanh is saturated and its gradient vanishes. "
        "Often the end of an entropy collapse — floor alpha or raise the target entropy; check the action scaling."
    ),
    Q_DIVERGENCE: (
        "The critic's values are growing beyond what the rewards can support: bootstrapping is compounding its own "
        "errors. Use LayerNorm in the critic (sac.q_layer_norm), lower q_lr, use a smaller tau (0.005), take the "
        "min over more critics, or clip gradients; roll back to a checkpoint from before the onset."
    ),
    RETURN_CRASH: (
        "Performance fell far below the run's own best and stayed there. If the reward or environment changed "
        "(e.g. on resume), the critic is calibrated to the old reward: reset or re-warm the critic. If bad episodes "
        "fill the replay buffer, a smaller buffer flushes them sooner. Otherwise roll back to the best checkpoint "
        "and lower the learning rate (PPO: fewer epochs or a target_kl)."
    ),
    SUCCESS_CRASH: (
        "The success rate fell far below the run's own best and stayed there. Roll back to the best checkpoint; "
        "if the reward changed, reset or re-warm the critic; lower the learning rate; check for replay poisoning "
        "(a smaller buffer) and for an entropy collapse before the drop."
    ),
    EPISODE_LENGTH_CRASH: (
        "Episodes now end far earlier than they did: on a task that terminates on failure, the agent fails fast. "
        "After a reward change the critic is calibrated to the old reward (in the SAC study episodes fell from 131 "
        "to 18 steps within 3k steps): reset or re-warm the critic. If every episode ends at the same place, the "
        "buffer never sees what lies beyond (termination starvation): consider non-terminal penalties."
    ),
    THROUGHPUT_DROP: (
        "Training throughput fell well below its recent level. This is an infrastructure signal, not a learning "
        "one: look for a slower or shared machine, swapping, a slow environment, logger or disk."
    ),
}


@dataclass
class Alert:
    """One detection: what broke, how badly, where it began, where it was seen, why, and what to do."""

    signature: str
    severity: Severity
    onset_step: int
    detected_step: int
    key: str
    evidence: dict[str, Any] = field(default_factory=dict)
    advice: str = ""

    @property
    def title(self) -> str:
        """A short human name for the signature."""
        return TITLES.get(self.signature, self.signature)

    @property
    def infrastructure(self) -> bool:
        """Whether this alert is about the machine rather than learning."""
        return self.signature in INFRASTRUCTURE

    def to_dict(self) -> dict[str, Any]:
        """The JSON form the doctor prints and the server stores."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Alert:
        """Rebuild an alert from its JSON form."""
        return cls(**data)
