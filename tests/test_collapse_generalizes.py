"""Collapse detection on logs the way other tools write them: NaN as null, only SB3's default keys, a run broken
from its first point, a cumulative rate rounded to whole steps per second, and one log through both paths.

The logs are real runs of the labelled set (bench/collapse_logs); a test changes only how a log is written or
which of its keys are kept, never a value.
"""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path
from typing import Any

import pytest

from canary.cli import main as canary_main
from canary.client import CanaryClient
from canary.commands.doctor import diagnose, load_points
from canary.logreaders import Point, read_points
from rl.collapse import Monitor, RunContext, episodes_of

LOG_DIR = Path(__file__).resolve().parent.parent / "bench" / "collapse_logs"
# What Stable-Baselines3 logs by itself; the set's SAC runs add entropy, mean Q and saturation by a callback.
ADDED_BY_CALLBACK = ("losses/entropy", "losses/qf_mean_values", "train/action_saturation")

pytestmark = pytest.mark.skipif(not (LOG_DIR / "MANIFEST.json").exists(), reason="the labelled set is absent")


def real_log(name: str, *, default_keys_only: bool = False, after: int | None = None) -> list[Point]:
    """A run of the labelled set in step order, optionally without the callback's keys or its first stretch."""
    points = [
        p
        for p in read_points(LOG_DIR / f"{name}.jsonl.gz")
        if not (default_keys_only and p.key in ADDED_BY_CALLBACK) and (after is None or p.step > after)
    ]
    return sorted(points, key=lambda p: (p.step, p.key))


def found(points: list[Point], signature: str, **context: Any) -> list[Any]:
    return [a for a in diagnose(points, RunContext(**context)) if a.signature == signature]


def write_jsonl(path: Path, points: list[Point], *, nan_as: Any) -> Path:
    with path.open("w") as fh:
        for p in points:
            value: Any = p.value if math.isfinite(p.value) else nan_as(p.value)
            fh.write(
                json.dumps({"step": p.step, "wall_time": p.wall_time, "key": p.key, "value": value}) + "\n"
            )
    return path


def summary(alerts: list[Any]) -> list[tuple[str, str, int, int]]:
    return [(a.signature, a.severity, a.onset_step, a.detected_step) for a in alerts]


# -- non-finite values written as null or as words -------------------------------------------------------


@pytest.mark.parametrize(
    "spelling",
    [
        lambda v: None,  # pandas' to_json, JavaScript's JSON.stringify
        lambda v: "nan" if v != v else ("inf" if v > 0 else "-inf"),
        lambda v: "NAN" if v != v else ("INFINITY" if v > 0 else "-Infinity"),
    ],
    ids=["null", "lower", "upper"],
)
def test_a_null_or_spelled_nan_is_the_non_finite_point_it_stands_for(spelling: Any, tmp_path: Path) -> None:
    original = real_log("sb3_sac_pendulum_nan_reward_s1")
    assert any(not math.isfinite(p.value) for p in original)
    rewritten = load_points(write_jsonl(tmp_path / "run.jsonl", original, nan_as=spelling))
    assert summary(diagnose(rewritten)) == summary(diagnose(original))
    assert any(a.signature == "non_finite" for a in diagnose(rewritten))


def test_doctor_diagnoses_a_null_written_log_instead_of_refusing_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_jsonl(
        tmp_path / "run.jsonl", real_log("sb3_sac_pendulum_nan_reward_s1"), nan_as=lambda v: None
    )
    rc = canary_main(["doctor", str(log), "--json"])
    body = json.loads(capsys.readouterr().out)
    assert rc == 1
    nan_alert = next(a for a in body["alerts"] if a["signature"] == "non_finite")
    assert nan_alert["evidence"]["value"] == "NaN"  # non-finite numbers written as the API writes them


def test_a_csv_log_with_empty_and_spelled_non_finite_cells(tmp_path: Path) -> None:
    points = real_log("sb3_sac_pendulum_nan_reward_s1")
    path = tmp_path / "run.csv"
    with path.open("w") as fh:
        fh.write("step,wall_time,key,value\n")
        for i, p in enumerate(points):
            cell = repr(p.value) if math.isfinite(p.value) else ("" if i % 2 else "NaN")
            fh.write(f"{p.step},{p.wall_time},{p.key},{cell}\n")
    assert summary(diagnose(load_points(path))) == summary(diagnose(points))


# -- entropy collapse from alpha and its loss, when no entropy is logged -----------------------------------


def test_entropy_collapse_is_found_from_sb3s_default_keys_alone() -> None:
    """A target entropy dropped to -30 mid-run: SB3 logs no entropy, but ent_coef and ent_coef_loss give it away."""
    points = real_log("sb3_sac_pendulum_low_target_entropy_s1", default_keys_only=True)
    assert not {p.key for p in points} & set(ADDED_BY_CALLBACK)
    hits = found(points, "sac_entropy_collapse")
    assert hits, "alpha driven down by the tuner was not seen"
    first = hits[0]
    assert 5000 <= first.detected_step <= 5500  # within 5% of the run after the target changed at 5000
    assert first.onset_step == 5000
    assert first.evidence["entropy_minus_target"] > 3  # read back from (alpha, alpha loss)
    assert first.evidence["metric"] == "train/ent_coef"
    assert "logged_value" in first.evidence


def test_a_target_entropy_mis_set_from_the_first_logged_point_is_caught_by_alpha_alone() -> None:
    """Only the stretch after the target changed: no settled alpha to compare with, the bounds still hold."""
    points = real_log("sb3_sac_pendulum_low_target_entropy_s1", default_keys_only=True, after=5000)
    hits = found(points, "sac_entropy_collapse")
    assert hits
    assert hits[0].evidence["alpha"] < 1e-2


@pytest.mark.parametrize(
    "name",
    ["sb3_sac_pendulum_healthy_s2", "sb3_sac_invpendulum_healthy_s1", "sb3_sac_pendulum_noisy_lr3e3_s7"],
)
def test_healthy_alpha_with_default_keys_raises_no_entropy_alert(name: str) -> None:
    assert found(real_log(name, default_keys_only=True), "sac_entropy_collapse") == []


# -- critics broken from the first point: bounds that hold for any run ----------------------------------------


@pytest.mark.parametrize("name", ["sb3_sac_pendulum_tau1_lr_s9", "sb3_sac_pendulum_high_lr_s4"])
def test_a_critic_diverging_from_the_first_logged_point_is_caught_by_the_reward_bound(name: str) -> None:
    """No healthy stretch to compare with and no Q logged: the critic loss and the actor loss pass the bound."""
    points = real_log(name, default_keys_only=True, after=5000)
    hits = found(points, "q_divergence")
    assert hits
    assert hits[0].severity == "critical"
    assert hits[0].detected_step <= 5300  # within three log points of the first one
    assert hits[0].evidence["q_bound"] > 0


def test_the_q_bound_uses_the_configured_gamma() -> None:
    points = real_log("sb3_sac_pendulum_tau1_lr_s9", default_keys_only=True, after=5000)
    loose = found(points, "q_divergence", gamma=0.999)[0].evidence["q_bound"]
    default = found(points, "q_divergence")[0].evidence["q_bound"]
    assert loose > default


def test_sb3s_actor_loss_stands_in_for_q_in_a_sac_run() -> None:
    """|alpha log pi - Q| follows |Q|: a default-keys SAC log's Q divergence shows in train/actor_loss."""
    points = [
        p
        for p in real_log("sb3_sac_pendulum_tau1_lr_s9", default_keys_only=True)
        if p.key != "train/critic_loss"
    ]
    hits = found(points, "q_divergence")
    assert hits
    assert hits[0].key == "train/actor_loss"


# -- throughput read from the logged rate ------------------------------------------------------------------


def test_a_flat_cumulative_rate_rounded_to_whole_steps_raises_no_drop() -> None:
    """CleanRL's charts/SPS is int(steps / elapsed): 1,000 to 1,050 as it rounds and wobbles is a steady rate."""
    mon = Monitor(RunContext(total_timesteps=200_000))
    for i, step in enumerate(range(1_000, 200_001, 1_000)):
        sps = 1_000 + (50 if i % 3 == 0 else 0) + (i % 7)
        mon.feed("charts/SPS", step, float(int(sps)))
    assert [a for a in mon.alerts if a.signature == "throughput_drop"] == []


def test_a_real_drop_in_a_cumulative_rate_is_still_found() -> None:
    mon = Monitor(RunContext(total_timesteps=200_000))
    elapsed = 0.0
    for step in range(1_000, 200_001, 1_000):
        elapsed += 1_000 / (1_000.0 if step <= 120_000 else 200.0)
        mon.feed("charts/SPS", step, float(int(step / elapsed)))
    drops = [a for a in episodes_of(mon.alerts) if a.signature == "throughput_drop"]
    assert len(drops) == 1
    assert 110_000 <= drops[0].onset_step <= 121_000


# -- doctor as a CI gate --------------------------------------------------------------------------------


def test_doctor_fail_on_gates_by_severity(tmp_path: Path) -> None:
    """A warning-only log fails `--fail-on warning` and passes `--fail-on critical`."""
    lines = [
        {"step": s, "key": "train/return", "value": 100.0 * min(1.0, s / 40_000)}
        for s in range(0, 60_001, 500)
    ]
    lines += [{"step": s, "key": "train/return", "value": 5.0} for s in range(60_500, 63_000, 500)]
    log = tmp_path / "warn.jsonl"
    log.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    alerts = diagnose(load_points(log))
    assert alerts
    assert {a.severity for a in alerts} == {"warning"}
    assert canary_main(["doctor", str(log), "--fail-on", "critical"]) == 0
    assert canary_main(["doctor", str(log), "--fail-on", "warning"]) == 1
    assert canary_main(["doctor", str(log)]) == 1


# -- one log, two paths ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "without_rate"),
    [
        ("sb3_sac_pendulum_tau1_lr_s9", False),
        ("sb3_ppo_cartpole_epochs_lr_s1", False),
        (
            "sb3_sac_pendulum_healthy_s2",
            True,
        ),  # no time/fps: throughput drops from the wall times, both paths
    ],
)
def test_doctor_and_live_ingest_raise_the_same_alerts_on_one_log(
    name: str, without_rate: bool, module_live_server: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # One server for the three logs: each is imported under a project of its own and read back by it.
    live_server = module_live_server
    log = tmp_path / f"{name}.jsonl"
    with gzip.open(LOG_DIR / f"{name}.jsonl.gz", "rt") as src:
        lines = [ln for ln in src if not (without_rate and '"time/fps"' in ln)]
    log.write_text("".join(lines))
    assert canary_main(["doctor", str(log), "--json"]) in (0, 1)
    offline = json.loads(capsys.readouterr().out)["alerts"]
    assert offline
    code = canary_main(
        [
            "import",
            str(log),
            "--project",
            f"agree-{name}",
            "--server",
            live_server.url,
            "--token",
            live_server.token,
        ]
    )
    capsys.readouterr()
    assert code == 0
    with CanaryClient(live_server.url, live_server.token) as client:
        (run,) = [r for r in client.list_runs() if r["project"] == f"agree-{name}"]
        live = client.list_alerts(run["id"])

    def key(a: dict[str, Any]) -> tuple[Any, ...]:
        return (a["signature"], a["severity"], a["onset_step"], a["detected_step"])

    assert sorted(map(key, live)) == sorted(map(key, offline))


def test_a_target_changed_before_alpha_settled_is_caught_by_the_gap_jumping_open() -> None:
    """CleanRL-style SAC (alpha loss = -alpha x (log pi + target)): the target drops at 6,000 while alpha is
    still falling from 1; the gap between entropy and target jumps from about 1 nat to 28."""
    collapsed = sorted(
        read_points(LOG_DIR / "cleanrl_sac_hopper_low_target_entropy_s2"), key=lambda p: p.step
    )
    hits = found(collapsed, "sac_entropy_collapse")
    assert hits
    assert 6_000 <= hits[0].detected_step <= 7_000
    assert hits[0].onset_step == 6_000
    healthy = sorted(read_points(LOG_DIR / "cleanrl_sac_hopper_healthy_s1"), key=lambda p: p.step)
    assert found(healthy, "sac_entropy_collapse") == []
