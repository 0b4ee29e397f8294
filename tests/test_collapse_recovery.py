"""Runs that dip and recover (hard negatives) against the collapses they resemble, on real logs of the labelled set.

Each test replays a real run of bench/collapse_logs as `canary doctor` does (no config, the run's length from its
last step) and checks one reason the detectors give for telling a recovering run from a collapsing one.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from canary.logreaders import read_points
from rl.collapse import Alert, Monitor, RunContext
from rl.collapse import names as signal_names
from rl.collapse.detectors import DropFromBest

LOG_DIR = Path(__file__).resolve().parent.parent / "bench" / "collapse_logs"

pytestmark = pytest.mark.skipif(not (LOG_DIR / "MANIFEST.json").exists(), reason="the labelled set is absent")


def replay(name: str) -> Monitor:
    """A Monitor fed a labelled run in the order `canary doctor` and ingest feed it."""
    points = sorted(
        read_points(LOG_DIR / f"{name}.jsonl.gz"), key=lambda p: (p.step, signal_names.feed_order(p.key))
    )
    monitor = Monitor(RunContext(total_timesteps=max(p.step for p in points)))
    monitor.feed_many(points)
    return monitor


def of(alerts: list[Alert], signature: str) -> list[Alert]:
    return [a for a in alerts if a.signature == signature]


def test_an_alpha_fall_that_brings_the_entropy_to_its_target_is_not_an_entropy_collapse() -> None:
    """InvertedPendulum given an alive penalty mid-run: alpha fell suddenly and the entropy 0.6 nats with it, but
    the alpha loss says the entropy then sat at its target (the tuner answering the reward change); healthy by
    the outcome rule (entropy down less than 1 nat)."""
    monitor = replay("sb3_sac_invpendulum_reward_change_s4")
    assert monitor.board.target_gap is not None  # the alpha loss was read back
    assert abs(monitor.board.target_gap[1]) < 1.0
    assert of(monitor.alerts, "sac_entropy_collapse") == []


def test_an_alpha_fall_chasing_a_target_far_below_the_policy_is_still_caught_at_once() -> None:
    """The target dropped from -1 to -30 at step 5000: the same fast path fires, the read-back gap wide open."""
    hits = of(replay("sb3_sac_pendulum_low_target_entropy_s2").alerts, "sac_entropy_collapse")
    assert hits
    first = hits[0]
    assert first.onset_step == 5000
    assert first.detected_step <= 5300
    # either fast path: the sudden alpha fall with the entropy below its level, or the read-back gap's jump
    assert first.evidence["rule"] in (
        "alpha fell suddenly while the entropy fell below its level before",
        "alpha falling while the entropy stays far above its target",
    )
    assert first.evidence["entropy_minus_target"] > 20


def test_the_read_back_gap_survives_a_saved_state() -> None:
    """Ingest persists the monitor between batches: the read-back gap must come back with it, and a state saved
    before the gap was kept must still load."""
    monitor = replay("sb3_sac_invpendulum_reward_change_s4")
    state = monitor.state_dict()
    assert Monitor.from_state(state).board.target_gap == monitor.board.target_gap
    del state["board"]["target_gap"]
    assert Monitor.from_state(state).board.target_gap is None


def test_returns_of_episodes_begun_during_warm_up_are_the_untrained_level_not_progress() -> None:
    """Pendulum SAC, 3x learning rate: the first return logged after the 500-step warm-up (-1158, up from -1386)
    is the mean of episodes the random warm-up policy played; early learning then fell below it and climbed to
    -150 (healthy). Measured from that best, the fall read as a crash at 14% of the run."""
    monitor = replay("sb3_sac_pendulum_noisy_lr3e3_s11")
    assert of(monitor.alerts, "return_crash") == []
    drop = monitor.detectors["return:rollout/ep_rew_mean"]
    assert isinstance(drop, DropFromBest)
    assert drop.warmup[-1] == pytest.approx(
        -1158.1, abs=0.1
    )  # the episode ending at step 600 began in warm-up
    assert drop.best is not None
    assert drop.best > -300  # its best is what it learned


def test_an_eval_return_is_not_held_back_by_the_episode_lag() -> None:
    """Evaluation episodes are played at the step they are logged at, by the current policy: no lag."""
    monitor = Monitor(RunContext(total_timesteps=10_000))
    for step in range(100, 2_001, 100):
        monitor.feed("train/episode_len", step, 1_000.0)
        monitor.feed("eval/return", step, float(step))
        monitor.feed("train/return", step, float(step))
    eval_drop = monitor.detectors["return:eval/return"]
    train_drop = monitor.detectors["return:train/return"]
    assert isinstance(eval_drop, DropFromBest)
    assert isinstance(train_drop, DropFromBest)
    assert len(eval_drop.warmup) == 4  # steps 100-400, before 5% of the run
    assert len(train_drop.warmup) == 14  # and the 1,000 steps an episode takes


def test_a_return_detector_saved_before_the_episode_lag_still_loads() -> None:
    """Ingest keeps detector state in the database: a state saved before lag_source existed has no lag."""
    monitor = replay("sb3_sac_pendulum_noisy_lr3e3_s11")
    state = monitor.state_dict()
    del state["detectors"]["return:rollout/ep_rew_mean"]["lag_source"]
    drop = Monitor.from_state(state).detectors["return:rollout/ep_rew_mean"]
    saved = monitor.detectors["return:rollout/ep_rew_mean"]
    assert isinstance(drop, DropFromBest)
    assert isinstance(saved, DropFromBest)
    assert drop.lag_source is None
    assert drop.base == saved.base  # nothing else changed
