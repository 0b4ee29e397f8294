"""Each collapse detector on hand-made series: it fires on the signature, stays quiet on healthy and noisy runs,
and places the onset where the change began."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rl.collapse import Alert, Monitor, RunContext
from rl.collapse.detectors import AlphaCollapse

STEP = 100
N = 200  # points per series: steps 100 .. 20000
TOTAL = STEP * N


def steps() -> list[int]:
    return [STEP * (i + 1) for i in range(N)]


def learning_curve(
    rng: np.random.Generator, lo: float, hi: float, noise: float, rise: int = 60
) -> np.ndarray:
    """A curve that climbs from lo to hi over `rise` points, then plateaus, with Gaussian noise."""
    t = np.arange(N)
    base = lo + (hi - lo) * np.clip(t / rise, 0, 1)
    return base + rng.normal(0, noise, N)


def crash_at(series: np.ndarray, index: int, level: float, over: int = 4) -> np.ndarray:
    """The same series after a drop to `level` that starts at `index` and takes `over` points."""
    out = series.copy()
    for j in range(index, N):
        w = min(1.0, (j - index + 1) / over)
        out[j] = (1 - w) * series[j] + w * (level + (series[j] - series[min(j, index)]) * 0.0)
    return out


def run(series: dict[str, np.ndarray | list[float]], context: RunContext | None = None) -> list[Alert]:
    """Feed series (interleaved by step, as a trainer logs them) and return all alerts."""
    mon = Monitor(context or RunContext(total_timesteps=TOTAL))
    for i, s in enumerate(steps()):
        for key, values in series.items():
            mon.feed(key, s, float(values[i]))
    return mon.alerts


def of(alerts: list[Alert], signature: str) -> list[Alert]:
    return [a for a in alerts if a.signature == signature]


# --- return / success / episode-length crash ------------------------------------------------------------------


def test_return_crash_fires_with_onset_at_the_drop() -> None:
    rng = np.random.default_rng(0)
    healthy = learning_curve(rng, -1200, -150, 30)
    crashed = crash_at(healthy, 120, -1150)
    found = of(run({"eval/return": crashed}), "return_crash")
    assert len(found) >= 1
    first = found[0]
    assert 118 * STEP <= first.onset_step <= 121 * STEP
    assert 121 * STEP <= first.detected_step <= 130 * STEP
    assert found[-1].severity == "critical"
    assert first.evidence["retained_fraction"] < 0.5
    assert "critic" in first.advice


def test_return_crash_is_quiet_on_a_noisy_healthy_run_with_dips_that_recover() -> None:
    rng = np.random.default_rng(1)
    series = learning_curve(rng, -1200, -150, 60)
    for start in (80, 130, 170):  # two-point dips to 40% of progress, then recovery
        series[start : start + 2] = -1200 + 0.4 * 1050
    assert of(run({"train/return": series}), "return_crash") == []


def test_a_long_dip_to_a_fifth_of_the_progress_that_recovers_is_not_a_crash() -> None:
    rng = np.random.default_rng(40)
    series = learning_curve(rng, 20, 500, 10)
    series[110:130] = 20 + 0.2 * 480 + rng.normal(0, 10, 20)  # 20 points at a fifth, as healthy PPO runs dip
    assert of(run({"train/return": series}), "return_crash") == []


def test_a_drop_to_the_untrained_level_warns_then_turns_critical_as_it_stays() -> None:
    rng = np.random.default_rng(41)
    series = learning_curve(rng, 20, 500, 10)
    series[110:] = 20 + rng.normal(0, 10, N - 110)  # back to the untrained policy's level, and staying there
    found = of(run({"train/return": series}), "return_crash")
    assert [a.severity for a in found] == ["warning", "critical"]
    assert found[0].detected_step - found[0].onset_step <= 5 * STEP
    assert found[1].detected_step - found[0].detected_step == 3 * STEP  # 6 points below instead of 3
    assert found[1].evidence["critical_after_points"] == 6


def test_return_crash_needs_real_progress_first() -> None:
    rng = np.random.default_rng(2)
    flat = -800 + rng.normal(0, 50, N)  # never learned: a low stretch is not a crash
    assert run({"train/return": flat}) == []


def test_success_crash_fires_after_a_real_success_level() -> None:
    rng = np.random.default_rng(3)
    success = np.clip(learning_curve(rng, 0.0, 0.9, 0.05), 0, 1)
    crashed = crash_at(success, 150, 0.02, over=2)
    found = of(run({"eval/success_once": crashed}), "success_crash")
    assert found
    assert 148 * STEP <= found[0].onset_step <= 151 * STEP


def test_success_crash_ignores_a_run_that_never_succeeded() -> None:
    rng = np.random.default_rng(4)
    low = np.clip(rng.normal(0.05, 0.05, N), 0, 1)
    assert run({"eval/success_once": low}) == []


def test_episode_length_crash_on_a_task_that_terminates_on_failure() -> None:
    rng = np.random.default_rng(5)
    lengths = np.clip(learning_curve(rng, 20, 500, 15), 1, 500)
    crashed = crash_at(lengths, 100, 18)
    found = of(run({"rollout/ep_len_mean": crashed}), "episode_length_crash")
    assert found
    assert 98 * STEP <= found[0].onset_step <= 101 * STEP
    assert found[0].detected_step - 100 * STEP <= 10 * STEP


def test_episode_length_is_not_a_crash_where_shorter_means_better() -> None:
    rng = np.random.default_rng(6)
    lengths = np.clip(learning_curve(rng, 200, 40, 5), 1, 200)  # terminates on success: lengths shrink
    assert run({"charts/episodic_length": lengths}) == []
    fixed = np.full(N, 200.0)  # fixed horizon (Pendulum)
    assert run({"rollout/ep_len_mean": fixed}) == []


def test_episode_length_crash_can_be_ruled_out_by_context() -> None:
    rng = np.random.default_rng(5)
    crashed = crash_at(np.clip(learning_curve(rng, 20, 500, 15), 1, 500), 100, 18)
    ctx = RunContext(total_timesteps=TOTAL, terminates_on_failure=False)
    assert of(run({"rollout/ep_len_mean": crashed}, ctx), "episode_length_crash") == []


# --- non-finite -------------------------------------------------------------------------------------------------


def test_one_nan_is_enough_and_onset_is_that_step() -> None:
    loss = [0.5] * N
    loss[77] = math.nan
    found = of(run({"losses/qf_loss": loss}), "non_finite")
    assert len(found) == 1
    assert found[0].severity == "critical"
    assert found[0].onset_step == found[0].detected_step == 78 * STEP
    assert found[0].evidence["metric"] == "losses/qf_loss"


def test_infinity_in_alpha_and_the_string_spelling_are_caught() -> None:
    mon = Monitor(RunContext(total_timesteps=TOTAL))
    assert of(mon.feed("losses/alpha", 10, "Infinity"), "non_finite")
    mon2 = Monitor()
    assert of(mon2.feed("train/obs_rms_var", 10, float("-inf")), "non_finite")


def test_non_finite_bookkeeping_is_not_a_collapse() -> None:
    assert Monitor().feed("time/sps", 10, math.nan) == []


# --- SAC entropy collapse and alpha runaway -------------------------------------------------------------------


def _sac_series(rng: np.random.Generator, collapse_at: int | None) -> dict[str, np.ndarray]:
    entropy = -6.0 + rng.normal(0, 0.3, N)
    log_alpha = np.log(0.1) + rng.normal(0, 0.05, N)
    if collapse_at is not None:
        k = np.arange(N - collapse_at)
        log_alpha[collapse_at:] = np.log(0.1) - 0.15 * k  # the tuner keeps lowering alpha
        entropy[collapse_at:] = -6.0 - np.minimum(8.0, 0.25 * k) + rng.normal(0, 0.3, N - collapse_at)
    return {"losses/entropy": entropy, "losses/alpha": np.exp(log_alpha)}


@pytest.mark.parametrize(
    "context",
    [
        RunContext(total_timesteps=TOTAL, algo="sac", action_dim=6),
        RunContext(total_timesteps=TOTAL, algo="sac", target_entropy=-6.0),
        RunContext(total_timesteps=TOTAL),  # no context: the settled level is the reference
    ],
)
def test_sac_entropy_collapse_fires_with_onset_near_the_start(context: RunContext) -> None:
    found = of(run(_sac_series(np.random.default_rng(7), 100), context), "sac_entropy_collapse")
    assert found, "entropy collapse not detected"
    assert 95 * STEP <= found[0].onset_step <= 104 * STEP
    assert found[0].detected_step <= 125 * STEP
    assert "alpha" in found[0].advice
    assert "target entropy" in found[0].advice


def test_sac_entropy_dip_that_alpha_pulls_back_is_healthy() -> None:
    rng = np.random.default_rng(8)
    series = _sac_series(rng, None)
    series["losses/entropy"][100:115] -= 2.5  # a dip below target ...
    series["losses/alpha"][100:115] *= np.exp(
        np.linspace(0, 1.5, 15)
    )  # ... that the tuner answers by raising alpha
    ctx = RunContext(total_timesteps=TOTAL, algo="sac", action_dim=6)
    assert of(run(series, ctx), "sac_entropy_collapse") == []
    assert run(_sac_series(np.random.default_rng(9), None), RunContext(total_timesteps=TOTAL)) == []


def test_sac_early_learning_entropy_fall_is_not_a_collapse() -> None:
    rng = np.random.default_rng(10)
    t = np.arange(N)
    # alpha falls from 1 to its settled level while entropy falls to the target: what every SAC run does
    alpha = np.exp(np.log(1.0) + (np.log(0.1) - np.log(1.0)) * np.clip(t / 40, 0, 1) + rng.normal(0, 0.03, N))
    entropy = 1.0 - 7.0 * np.clip(t / 40, 0, 1) + rng.normal(0, 0.3, N)
    assert of(run({"losses/entropy": entropy, "losses/alpha": alpha}), "sac_entropy_collapse") == []


def test_alpha_runaway() -> None:
    rng = np.random.default_rng(11)
    alpha = 0.1 * np.exp(rng.normal(0, 0.05, N))
    alpha[120:] = 0.1 * np.exp(0.2 * np.arange(N - 120))
    found = of(run({"train/ent_coef": alpha}), "alpha_runaway")
    assert found
    assert 118 * STEP <= found[0].onset_step <= 135 * STEP
    assert found[-1].severity == "critical"


# --- PPO entropy, saturation, Q divergence, throughput ----------------------------------------------------------


def test_ppo_entropy_collapse_while_performance_lags() -> None:
    rng = np.random.default_rng(12)
    entropy = np.concatenate([np.full(80, 2.8), np.linspace(2.8, -6.0, 40), np.full(N - 120, -6.0)])
    entropy = entropy + rng.normal(0, 0.05, N)
    ret = learning_curve(rng, 0, 100, 3, rise=40)
    ret[100:] = 20 + rng.normal(0, 3, N - 100)
    ctx = RunContext(total_timesteps=TOTAL, algo="ppo", action_dim=2, discrete=False)
    found = of(run({"train/entropy_loss": -entropy, "train/return": ret}, ctx), "ppo_entropy_collapse")
    assert found
    assert found[0].evidence["entropy"] < -3.0


def test_ppo_low_entropy_on_a_solved_task_is_fine() -> None:
    rng = np.random.default_rng(13)
    entropy = np.linspace(0.69, 0.01, N)  # CartPole: a solved policy is near-deterministic
    ret = learning_curve(rng, 20, 500, 5)
    ctx = RunContext(total_timesteps=TOTAL, algo="ppo", action_dim=2, discrete=True)
    assert run({"losses/entropy": entropy, "train/return": ret}, ctx) == []


def test_action_saturation_warns_when_performance_lags() -> None:
    rng = np.random.default_rng(14)
    sat = np.clip(0.05 + rng.normal(0, 0.02, N), 0, 1)
    sat[110:] = np.clip(0.95 + rng.normal(0, 0.02, N - 110), 0, 1)
    ret = learning_curve(rng, -1000, -200, 20)
    ret[110:] = -900 + rng.normal(0, 20, N - 110)
    found = of(run({"train/action_saturation": sat, "eval/return": ret}), "action_saturation")
    assert found
    assert found[0].severity == "warning"
    assert 105 * STEP <= found[0].onset_step <= 111 * STEP
    healthy = np.clip(0.3 + rng.normal(0, 0.05, N), 0, 1)  # bang-bang control on a solved task
    assert (
        of(
            run({"train/action_saturation": healthy, "eval/return": learning_curve(rng, -1000, -200, 20)}),
            "action_saturation",
        )
        == []
    )


def test_q_divergence_from_growth_and_from_the_reward_bound() -> None:
    rng = np.random.default_rng(15)
    q = learning_curve(rng, -1, -80, 3, rise=40)
    q[120:] = -80 * np.exp(0.4 * np.arange(N - 120))  # ten-fold within six points
    found = of(run({"losses/qf1_values": q}), "q_divergence")
    assert found
    assert 118 * STEP <= found[0].onset_step <= 135 * STEP
    assert found[-1].severity == "critical"
    # with returns and lengths known, |Q| beyond the bound is divergence even when it grew slowly; the bound is
    # max(r / (1 - gamma), max |return|) = max(5 / 0.01, 1000)
    slow = learning_curve(rng, -1, -5000, 10, rise=150)
    ret, length = np.full(N, -1000.0), np.full(N, 200.0)
    found = of(
        run({"losses/qf_mean_values": slow, "train/return": ret, "train/episode_len": length}), "q_divergence"
    )
    assert found
    assert found[0].evidence["bound"] == pytest.approx(1000.0)


def test_q_growing_to_its_level_early_is_healthy() -> None:
    rng = np.random.default_rng(16)
    q = learning_curve(rng, -0.1, -300, 5, rise=50)
    loss = np.abs(learning_curve(rng, 0.2, 5, 0.5))
    assert run({"losses/qf_mean_values": q, "losses/qf_loss": loss}) == []


def test_critic_loss_explosion_is_a_q_divergence_warning() -> None:
    rng = np.random.default_rng(17)
    loss = np.abs(1.0 + rng.normal(0, 0.2, N))
    loss[150:] = 1e4
    found = of(run({"train/critic_loss": loss}), "q_divergence")
    assert found
    assert found[0].severity == "warning"
    assert 149 * STEP <= found[0].onset_step <= 151 * STEP


def test_a_larger_critic_loss_explosion_is_believed_sooner_but_never_on_one_point() -> None:
    rng = np.random.default_rng(19)
    base = np.abs(1.0 + rng.normal(0, 0.2, N))
    huge = base.copy()
    huge[150:] = 1e5  # 10^5 x the reference: two points carry the evidence of three at 100x
    found = of(run({"train/critic_loss": huge}), "q_divergence")
    assert found
    assert found[0].detected_step == 152 * STEP
    assert found[0].onset_step == 150 * STEP
    assert found[0].evidence["evidence_log10"] >= 6
    bare = base.copy()
    bare[150:] = 150.0  # just above 100x: it takes the full three points
    found = of(run({"train/critic_loss": bare}), "q_divergence")
    assert found
    assert found[0].detected_step == 153 * STEP
    spikes = base.copy()
    spikes[[60, 100, 140]] = 1e8  # single enormous spikes, each followed by a normal point
    assert of(run({"train/critic_loss": spikes}), "q_divergence") == []


def test_throughput_drop_is_infrastructure_and_ignores_blips() -> None:
    rng = np.random.default_rng(18)
    sps = 200 + rng.normal(0, 10, N)
    sps[60] = sps[61] = 50  # a two-point blip
    sps[140:] = 60
    found = of(run({"time/sps": sps}), "throughput_drop")
    assert len(found) == 1
    assert found[0].infrastructure
    assert found[0].onset_step == 140 * STEP


def test_throughput_from_a_since_the_start_average() -> None:
    rng = np.random.default_rng(19)
    rate = 200 + rng.normal(0, 5, N)
    rate[140:] = 50
    elapsed = np.cumsum(STEP / rate)
    fps = np.array(steps()) / elapsed  # SB3's time/fps: steps since start / seconds since start
    found = of(run({"time/fps": fps}), "throughput_drop")
    assert found
    assert found[0].onset_step == 140 * STEP


def test_throughput_from_wall_times_when_no_rate_is_logged() -> None:
    mon = Monitor(RunContext(total_timesteps=TOTAL))
    wall = 0.0
    for i, s in enumerate(steps()):
        wall += STEP / (200.0 if i < 140 else 40.0)
        mon.feed("losses/qf_loss", s, 1.0, wall_time=wall)
    assert [a.onset_step for a in of(mon.alerts, "throughput_drop")] == [140 * STEP]


def test_a_collapsed_run_that_bounces_once_alerts_once() -> None:
    rng = np.random.default_rng(20)
    series = crash_at(learning_curve(rng, 20, 500, 10), 100, 30)
    series[140] = 400  # one good point in the middle of the collapse
    found = of(run({"rollout/ep_len_mean": series}), "episode_length_crash")
    assert [a.severity for a in found] in (["critical"], ["warning", "critical"])


def test_a_best_set_by_the_random_warm_up_policy_is_not_progress() -> None:
    rng = np.random.default_rng(21)
    # SAC on Pendulum: returns first get worse while the critic warms up, then improve
    t = np.arange(N)
    series = np.where(t < 30, -900 - 20 * t, -1500 + 20 * (t - 30)).clip(max=-150) + rng.normal(0, 20, N)
    ctx = RunContext(total_timesteps=TOTAL, learning_starts=2000)
    assert of(run({"rollout/ep_rew_mean": series}, ctx), "return_crash") == []


# --- leading indicators and agreement ----------------------------------------------------------------------------


def _lead_board(series: dict[str, np.ndarray]) -> dict:
    mon = Monitor(RunContext(total_timesteps=TOTAL))
    for i, s in enumerate(steps()):
        for key, values in series.items():
            mon.feed(key, s, float(values[i]))
    return mon.board.leads


def test_a_sudden_critic_loss_jump_is_a_leading_shift_with_onset_at_the_jump() -> None:
    rng = np.random.default_rng(30)
    loss = np.exp(rng.normal(0, 0.1, N))
    loss[120:] *= 20.0
    lead = _lead_board({"losses/qf_loss": loss})["losses/qf_loss"]
    assert lead[0] == "critic_loss"
    assert lead[3] == 1
    assert lead[1] == 120 * STEP
    assert lead[2] <= 123 * STEP


def test_a_slow_drift_is_not_a_leading_shift() -> None:
    rng = np.random.default_rng(31)
    # a critic loss that grows 100-fold over the run while the policy improves, and alpha's steady early fall
    loss = np.exp(np.linspace(0, math.log(100), N) + rng.normal(0, 0.1, N))
    alpha = np.exp(np.linspace(0, math.log(0.02), N) + rng.normal(0, 0.02, N))
    assert _lead_board({"losses/qf_loss": loss, "losses/alpha": alpha}) == {}


def _half_drop(rng: np.random.Generator) -> np.ndarray:
    ret = learning_curve(rng, -1200, -150, 20)
    return crash_at(
        ret, 120, -1200 + 0.35 * 1050, over=2
    )  # to 35% of the progress: below half, above a quarter


def test_a_drop_to_a_third_with_a_critic_shock_is_a_return_crash_placed_at_the_shock() -> None:
    rng = np.random.default_rng(32)
    ret = _half_drop(rng)
    loss = np.exp(rng.normal(0, 0.1, N))
    loss[116:] *= 30.0  # the critic jumps a few points before the return falls (a reward change)
    found = of(run({"train/return": ret, "losses/qf_loss": loss}), "return_crash")
    assert found
    assert found[0].severity == "warning"
    assert found[0].onset_step == 116 * STEP
    assert found[0].detected_step <= 124 * STEP
    assert found[0].evidence["agreeing_shift"]["signal"] == "critic_loss"


def test_the_same_drop_without_a_leading_shock_is_a_crash_only_once_it_has_lasted() -> None:
    """Healthy runs dip to a third of their progress and climb back; without a shock to confirm it, the drop is
    called a crash only by its length (the stretch rule), a fifth of the run after it began."""
    rng = np.random.default_rng(32)
    ret = _half_drop(rng)
    loss = np.exp(rng.normal(0, 0.1, N))
    found = of(run({"train/return": ret, "losses/qf_loss": loss}), "return_crash")
    assert found
    assert found[0].severity == "warning"
    assert found[0].evidence["agreeing_shift"] is None
    assert found[0].evidence["stretch"]["since_step"] >= 120 * STEP
    assert found[0].detected_step >= found[0].evidence["stretch"]["since_step"] + 0.2 * TOTAL
    assert found[0].onset_step <= 122 * STEP
    shorter = ret.copy()
    shorter[120 + int(0.15 * N) :] = ret[:120].max()  # the same drop, recovered after 15% of the run
    assert of(run({"train/return": shorter, "losses/qf_loss": loss}), "return_crash") == []


def test_a_shock_long_before_a_dip_does_not_confirm_it() -> None:
    rng = np.random.default_rng(33)
    ret = _half_drop(rng)
    loss = np.exp(rng.normal(0, 0.1, N))
    loss[60:80] *= 30.0  # a shock 40 points (20% of the run) before the dip: outside the agreement window
    found = of(run({"train/return": ret, "losses/qf_loss": loss}), "return_crash")
    # the drop stays to the end, so its length alone calls it a crash a fifth of the run on; the shock does not
    assert [a.evidence["agreeing_shift"] for a in found] == [None]
    assert found[0].evidence["stretch"] is not None or found[0].evidence["slide"] is not None
    assert found[0].detected_step >= 150 * STEP  # long after the drop at 120: its length, not the shock


def test_sac_alpha_falling_suddenly_with_the_entropy_is_an_early_entropy_collapse() -> None:
    rng = np.random.default_rng(34)
    entropy = -1.0 + rng.normal(0, 0.08, N)
    log_alpha = np.log(0.2) + rng.normal(0, 0.01, N)
    k = np.arange(N - 100)
    log_alpha[100:] = np.log(0.2) - 0.4 - 0.2 * k  # the target entropy dropped: the tuner cuts alpha at once
    entropy[100:] -= np.minimum(4.0, 0.15 * (k + 1))  # ... and the entropy follows
    found = of(run({"losses/entropy": entropy, "losses/alpha": np.exp(log_alpha)}), "sac_entropy_collapse")
    assert found
    assert found[0].severity == "warning"
    assert 99 * STEP <= found[0].onset_step <= 100 * STEP
    assert found[0].detected_step <= 106 * STEP
    assert "alpha_shift" in found[0].evidence


def test_sac_alpha_falling_while_the_entropy_holds_is_not_a_collapse() -> None:
    rng = np.random.default_rng(35)
    entropy = -1.0 + rng.normal(0, 0.08, N)
    log_alpha = np.log(0.2) + rng.normal(0, 0.01, N)
    log_alpha[100:] -= 0.6  # alpha lowered once (e.g. a resume with another alpha), entropy unchanged
    found = of(run({"losses/entropy": entropy, "losses/alpha": np.exp(log_alpha)}), "sac_entropy_collapse")
    assert found == []


def _target_entropy_drop(seed: int, *, alpha_rises: bool) -> list[Alert]:
    """SB3-style logs where the alpha loss jumps at point 100 (a lower target) and the entropy starts falling.

    Under SB3's names: its alpha loss is -log(alpha) x (target - entropy), so with alpha < 1 a target far below
    the entropy makes it large and negative, as here (CleanRL's and Canary's -alpha x (target - entropy) would be
    positive; under their names this series would say the entropy sits far below its target).
    """
    rng = np.random.default_rng(seed)
    entropy = -1.0 + rng.normal(0, 0.1, N)
    alpha = 0.2 * np.exp(rng.normal(0, 0.005, N))
    alpha_loss = -0.2 + rng.normal(0, 0.15, N)
    k = np.arange(N - 100)
    alpha_loss[100:] = -60.0 - 0.3 * k  # the tuner's error term jumps at once
    entropy[100:] -= np.minimum(3.0, 0.2 * (k + 1))
    # a slow decline, too gentle for a LeadingShift of alpha itself; or a rise (the tuner fighting a collapse)
    alpha[100:] *= np.exp((0.05 if alpha_rises else -0.02) * (k + 1))
    return run({"losses/entropy": entropy, "train/ent_coef": alpha, "train/ent_coef_loss": alpha_loss})


def test_an_alpha_loss_shock_with_the_entropy_falling_is_an_early_entropy_collapse() -> None:
    found = of(_target_entropy_drop(36, alpha_rises=False), "sac_entropy_collapse")
    assert found
    assert found[0].severity == "warning"
    assert 99 * STEP <= found[0].onset_step <= 100 * STEP
    assert found[0].detected_step <= 104 * STEP
    # first from the gap read back from (alpha, alpha loss), which jumped open at point 100; the entropy's own
    # reading (alpha shifted down as the entropy fell) agrees a point later, within the same episode
    assert found[0].evidence["rule"] == "alpha falling while the entropy stays far above its target"
    assert found[0].evidence["entropy_minus_target"] > AlphaCollapse.GAP_NATS


def test_an_alpha_loss_shock_while_alpha_rises_is_not_the_fast_entropy_collapse() -> None:
    found = of(_target_entropy_drop(36, alpha_rises=True), "sac_entropy_collapse")
    # the tuner raising alpha is doing its job: no fast alert (the slow rule needs alpha not rising either)
    assert all(a.detected_step > 104 * STEP or "alpha_shift" not in a.evidence for a in found)


def test_sac_entropy_pushed_down_while_alpha_keeps_falling_is_measured_from_the_last_settled_level() -> None:
    rng = np.random.default_rng(42)
    entropy = -1.0 + rng.normal(0, 0.08, N)
    alpha = 0.2 * np.exp(rng.normal(0, 0.01, N))
    k = np.arange(N - 100)
    alpha[100:] *= np.exp(-0.03 * (k + 1))  # a lower target: the tuner keeps lowering alpha, never settling
    entropy[100:] -= np.minimum(3.0, 0.04 * (k + 1))  # ... and the entropy sinks with it, slowly
    found = of(run({"losses/entropy": entropy, "losses/alpha": alpha}), "sac_entropy_collapse")
    assert found, "entropy collapse not detected"
    assert found[0].evidence["target_from"].startswith("level settled at step")
    # the last window still judged settled already holds the first points of the slow fall: a little lower
    assert -1.4 < found[0].evidence["target"] < -0.9


def test_q_divergence_keeps_its_prior_maximum_equal_to_a_full_scan() -> None:
    from rl.collapse.detectors import HISTORY, LAG, QDivergence

    rng = np.random.default_rng(43)
    det = QDivergence("losses/qf_mean_values")
    values = rng.normal(0, 1, 3 * HISTORY) * np.exp(rng.normal(0, 1, 3 * HISTORY))  # outliers come and go
    for i, v in enumerate(values):
        det._push(100 * (i + 1), float(v))
        if i % 3:  # not asked at every point: the points in between must be folded in too
            continue
        expected = max(abs(p[1]) for p in det.pts[: len(det.pts) - LAG]) if len(det.pts) > LAG else None
        assert det._prior_max() == expected


def test_a_slow_slide_is_a_crash_and_its_escalation_names_the_same_slide() -> None:
    """A smooth return (a 100-episode mean) that slides from its best to the untrained level over 80 points
    (40% of the run), never falling fast: the slide rule raises it once the slide has lasted a quarter of the
    run and is below 0.4 of the progress, and the critical that follows when it stays under a tenth names the
    slide that raised it. (A slide as noisy as its slope ends at each rise: the crash test catches it later.)"""
    rng = np.random.default_rng(40)
    ret = learning_curve(rng, -1200, -150, 2)
    ret[80:160] = np.linspace(-150, -1200, 80) + rng.normal(0, 2, 80)
    ret[160:] = -1200 + rng.normal(0, 2, N - 160)
    found = of(run({"train/return": ret}), "return_crash")
    assert [a.severity for a in found] == ["warning", "critical"]
    slides = [a.evidence["slide"] for a in found]
    assert slides[0] is not None
    assert slides[0]["since_step"] <= 82 * STEP
    assert found[0].detected_step >= slides[0]["since_step"] + 0.25 * TOTAL
    assert slides[1] == slides[0]


def test_the_noise_of_a_series_changes_is_the_robust_spread_of_its_distinct_changes() -> None:
    """DropFromBest's noise scale is exactly 1.4826 x the MAD of the changes between distinct successive
    values over sqrt 2, as the per-element definition computes it: repeats, odd and even counts, too few."""
    from itertools import pairwise

    from rl.collapse.detectors import _change_noise, _mad_scale

    def by_definition(values: list[float]) -> float:
        changes = [b - a for a, b in pairwise(values) if b != a]
        return _mad_scale(changes) / math.sqrt(2)

    rng = np.random.default_rng(7)
    series = [
        [],
        [1.0],
        [1.0, 1.0, 1.0],
        [1.0, 2.0],
        [1.0, 2.0, 4.0],
        [float(v) for v in np.repeat(rng.normal(0, 5, 64), 3)],  # a windowed mean logged thrice per episode
        [float(v) for v in rng.normal(100, 30, 255)],
        [float(v) for v in rng.normal(-1000, 1, 256)],
    ]
    for values in series:
        pts = [[100 * i, v] for i, v in enumerate(values)]
        assert _change_noise(pts) == by_definition(values)
    assert _change_noise([[0, 1.0], [1, 1.0], [2, 1.0]]) == 0.0


def test_a_drop_detector_keeps_its_sorted_changes_as_the_points_come_and_go_and_never_saves_them() -> None:
    """DropFromBest's sorted changes, kept point by point past HISTORY (repeats included), are those of its
    points; its state leaves them out, and a detector rebuilt from that state goes on exactly alike."""
    from itertools import pairwise

    from rl.collapse.detectors import HISTORY, Board, DropFromBest, RunContext

    rng = np.random.default_rng(11)
    values = [float(v) for v in np.repeat(rng.normal(0, 5, 2 * HISTORY), 2)]
    kept, board, ctx = DropFromBest("eval/return", "return_crash"), Board(), RunContext()
    for i, v in enumerate(values[: 3 * HISTORY]):
        kept.update(100 * i, v, ctx, board)
        pts = [p[1] for p in kept.pts]
        assert kept._changes == sorted(b - a for a, b in pairwise(pts) if b != a)
    state = json.loads(json.dumps(kept.state()))
    assert not [k for k in state if k.startswith("_")]
    rebuilt = DropFromBest.from_state(state)
    for i, v in enumerate(values[3 * HISTORY :], start=3 * HISTORY):
        assert rebuilt.update(100 * i, v, ctx, board) == kept.update(100 * i, v, ctx, board)
        assert rebuilt.noise == kept.noise
