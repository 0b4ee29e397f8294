"""The Monitor: state round trips, replay safety, deduplication per episode, names and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rl.collapse import Monitor, RunContext, replay
from rl.collapse import names as signal_names

STEP = 100
N = 200


def crashing_run(seed: int = 0) -> list[tuple[str, int, float, float]]:
    """A run with a return crash, a NaN and a throughput drop: (key, step, value, wall_time) in logging order."""
    rng = np.random.default_rng(seed)
    t = np.arange(N)
    ret = -1200 + 1050 * np.clip(t / 60, 0, 1) + rng.normal(0, 30, N)
    ret[120:] = -1150 + rng.normal(0, 30, N - 120)
    loss = np.abs(1 + rng.normal(0, 0.1, N))
    loss[170] = math.nan
    sps = 200 + rng.normal(0, 5, N)
    sps[150:] = 50
    points = []
    wall = 0.0
    for i in range(N):
        step = STEP * (i + 1)
        wall += STEP / sps[i]
        points += [
            ("eval/return", step, float(ret[i]), wall),
            ("losses/qf_loss", step, float(loss[i]), wall),
            ("time/sps", step, float(sps[i]), wall),
        ]
    return points


def signatures(alerts: list) -> list[tuple[str, str, int, int]]:
    return [(a.signature, a.severity, a.onset_step, a.detected_step) for a in alerts]


def test_a_run_raises_each_signature_once_per_episode() -> None:
    alerts = replay(crashing_run(), RunContext(total_timesteps=N * STEP))
    sigs = [a.signature for a in alerts]
    assert sigs.count("non_finite") == 1
    assert sigs.count("throughput_drop") == 1
    # a return crash may be reported twice: first as a warning, then once more when it escalates to critical
    crash = [a for a in alerts if a.signature == "return_crash"]
    assert [a.severity for a in crash] in (["critical"], ["warning", "critical"])


@pytest.mark.parametrize("cut", [1, 150, 365, 450, 599])
def test_state_round_trip_mid_stream_gives_the_same_alerts(cut: int) -> None:
    points = crashing_run()
    ctx = RunContext(total_timesteps=N * STEP)
    one_pass = replay(points, ctx)
    first = Monitor(ctx)
    first.feed_many(points[:cut])
    saved = json.dumps(first.state_dict(), allow_nan=False)  # must be strict JSON for the server
    second = Monitor.from_state(json.loads(saved))
    second.feed_many(points[cut:])
    assert signatures(second.alerts) == signatures(one_pass)


def test_replayed_and_duplicated_points_never_duplicate_an_alert() -> None:
    points = crashing_run()
    mon = Monitor(RunContext(total_timesteps=N * STEP))
    once = mon.feed_many(points)
    assert once
    assert mon.feed_many(points) == []  # the whole log again
    assert mon.feed_many(points[300:400]) == []  # a retried batch
    assert signatures(mon.alerts) == signatures(once)


def test_an_overlapping_batch_alerts_as_a_single_pass_would() -> None:
    points = crashing_run(seed=3)
    ctx = RunContext(total_timesteps=N * STEP)
    mon = Monitor(ctx)
    got = []
    for start in range(0, len(points), 50):
        got += mon.feed_many(points[max(0, start - 20) : start + 50])  # each batch repeats 20 old points
    assert signatures(got) == signatures(replay(points, ctx))


def test_a_new_episode_alerts_again_only_after_the_condition_cleared_and_the_cooldown() -> None:
    ctx = RunContext(total_timesteps=N * STEP)
    mon = Monitor(ctx)
    steps = [STEP * (i + 1) for i in range(N)]
    for i, s in enumerate(steps):
        value = math.nan if i in (10, 11, 12, 14, 150) else 1.0
        mon.feed("losses/qf_loss", s, value)
    nan_alerts = [a for a in mon.alerts if a.signature == "non_finite"]
    # 10-14 is one episode (it never stayed clear for 3 points); 150 is a new one after the cooldown
    assert [a.onset_step for a in nan_alerts] == [11 * STEP, 151 * STEP]


def test_disabled_signatures_stay_silent() -> None:
    ctx = RunContext(total_timesteps=N * STEP, disabled=["throughput_drop", "non_finite"])
    alerts = replay(crashing_run(), ctx)
    assert {a.signature for a in alerts} == {"return_crash"}


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="unknown run context field"):
        Monitor({"algo": "sac", "action_dims": 3})
    with pytest.raises(ValueError, match="unknown signature"):
        Monitor(RunContext(disabled=["entropy"]))
    mon = Monitor()
    with pytest.raises(ValueError, match="losses/qf_loss: value must be a number"):
        mon.feed("losses/qf_loss", 1, "lots")
    with pytest.raises(ValueError, match="step must be an integer"):
        mon.feed("losses/qf_loss", 1.5, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="non-empty string"):
        mon.feed("", 1, 1.0)
    with pytest.raises(ValueError, match="not a collapse monitor state"):
        Monitor.from_state({"version": 99})


def test_alerts_carry_what_the_server_and_doctor_need() -> None:
    alert = replay(crashing_run(), RunContext(total_timesteps=N * STEP))[0]
    body = alert.to_dict()
    assert set(body) >= {"signature", "severity", "onset_step", "detected_step", "evidence", "advice", "key"}
    assert body["onset_step"] <= body["detected_step"]
    json.dumps(body, allow_nan=False)


def test_names_map_every_library_to_the_same_signals() -> None:
    assert signal_names.signal_for("train/entropy_loss").sign == -1.0  # SB3 PPO logs -entropy
    assert signal_names.signal_for("time/fps").cumulative
    assert signal_names.signal_for("charts/SPS").cumulative
    for key in ("eval/return", "rollout/ep_rew_mean", "charts/episodic_return"):
        assert signal_names.signal_for(key).name == signal_names.RETURN
    for key in ("losses/alpha", "train/ent_coef"):
        assert signal_names.signal_for(key).name == signal_names.ALPHA
    for key in ("losses/qf_mean_values", "losses/qf1_values", "losses/qf2_values"):
        assert signal_names.signal_for(key).name == signal_names.Q_VALUE
    assert signal_names.signal_for("my/custom") is None
    assert signal_names.watched_for_non_finite("losses/actor_loss")
    assert not signal_names.watched_for_non_finite("time/update_time")


def test_sb3_ppo_entropy_loss_is_read_as_entropy() -> None:
    mon = Monitor(RunContext(algo="ppo", action_dim=1, discrete=False, total_timesteps=N * STEP))
    for i in range(N):
        h = 1.4 if i < 100 else -4.0
        mon.feed("train/entropy_loss", STEP * (i + 1), -h)
    found = [a for a in mon.alerts if a.signature == "ppo_entropy_collapse"]
    assert found
    assert found[0].evidence["entropy"] == pytest.approx(-4.0)


def test_context_from_a_run_config() -> None:
    from rl.config import RunConfig

    cfg = RunConfig.model_validate(
        {
            "algo": "sac",
            "env": {"id": "PickCube-v1", "ignore_terminations": True},
            "total_timesteps": 50_000,
            "sac": {"learning_starts": 2000, "target_entropy": -4.0, "gamma": 0.8},
            "collapse": {"disabled": ["throughput_drop"]},
        }
    )
    ctx = RunContext.from_run_config(cfg, action_dim=4, discrete=False)
    assert (ctx.algo, ctx.action_dim, ctx.target_entropy, ctx.gamma) == ("sac", 4, -4.0, 0.8)
    assert ctx.warmup_step() == 2500
    assert ctx.terminates_on_failure is False
    mon = Monitor(ctx)
    assert mon.context.disabled == ["throughput_drop"]
    assert Monitor.from_state(json.loads(json.dumps(mon.state_dict()))).context == ctx
