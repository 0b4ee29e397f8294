"""`canary doctor` on JSON Lines, CSV and TensorBoard logs, and the log readers' handling of bad input."""

from __future__ import annotations

import csv
import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest

from canary.cli import main
from canary.errors import CanaryError
from canary.logreaders import Point, detect_format, read_points

STEP = 100
N = 150


def crash_series() -> list[tuple[str, int, float]]:
    """Returns that climb, then crash at step 10100 and stay down; a steady critic loss beside them."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(N):
        step = STEP * (i + 1)
        ret = -1200 + 1050 * min(1.0, i / 50) + rng.normal(0, 25)
        if i >= 100:
            ret = -1150 + rng.normal(0, 25)
        out.append(("rollout/ep_rew_mean", step, float(ret)))
        out.append(("train/critic_loss", step, float(abs(1 + rng.normal(0, 0.1)))))
    return out


def healthy_series() -> list[tuple[str, int, float]]:
    return [(k, s, v) for k, s, v in crash_series() if s <= 100 * STEP]


def write_jsonl(path: Path, series: list[tuple[str, int, float]], *, gz: bool = False) -> Path:
    opener = gzip.open if gz else open
    with opener(path, "wt") as fh:
        for key, step, value in series:
            fh.write(
                json.dumps({"step": step, "wall_time": 1.7e9 + step / 100, "key": key, "value": value}) + "\n"
            )
    return path


def doctor_json(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict]:
    rc = main(["doctor", str(path), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_doctor_json_on_a_jsonl_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, body = doctor_json(write_jsonl(tmp_path / "run.jsonl", crash_series()), capsys)
    assert rc == 1  # a learning alert fired
    crash = [a for a in body["alerts"] if a["signature"] == "return_crash"]
    assert crash
    alert = crash[0]
    assert set(alert) >= {"signature", "severity", "onset_step", "detected_step", "evidence", "advice"}
    assert 99 * STEP <= alert["onset_step"] <= 101 * STEP
    assert alert["detected_step"] >= alert["onset_step"]
    assert alert["evidence"]["metric"] == "rollout/ep_rew_mean"


def test_doctor_on_a_gzip_jsonl_and_a_csv_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, from_gz = doctor_json(write_jsonl(tmp_path / "run.jsonl.gz", crash_series(), gz=True), capsys)
    csv_path = tmp_path / "run.csv"
    with csv_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["step", "wall_time", "key", "value"])
        for key, step, value in crash_series():
            writer.writerow([step, 1.7e9 + step / 100, key, repr(value)])
    _, from_csv = doctor_json(csv_path, capsys)
    strip = [(a["signature"], a["onset_step"], a["detected_step"]) for a in from_csv["alerts"]]
    assert strip == [(a["signature"], a["onset_step"], a["detected_step"]) for a in from_gz["alerts"]]
    assert strip


def test_doctor_on_a_tensorboard_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    logdir = tmp_path / "tb" / "run_1"
    writer = SummaryWriter(str(logdir))
    for key, step, value in crash_series():
        writer.add_scalar(key, value, step)
    writer.close()
    # the folder SB3's tensorboard_log names holds the run's folder: its tags read as logged from either
    points = list(read_points(tmp_path / "tb"))
    assert {p.key for p in points} == {"rollout/ep_rew_mean", "train/critic_loss"}
    for where in (logdir, tmp_path / "tb"):
        rc, body = doctor_json(where, capsys)
        assert rc == 1
        assert any(
            a["signature"] == "return_crash" and 99 * STEP <= a["onset_step"] <= 101 * STEP
            for a in body["alerts"]
        )
    # two runs in it (a second learn() call makes run_2): one log each, so doctor asks which
    writer = SummaryWriter(str(tmp_path / "tb" / "run_2"))
    writer.add_scalar("rollout/ep_rew_mean", 1.0, 100)
    writer.close()
    assert main(["doctor", str(tmp_path / "tb")]) == 2
    err = capsys.readouterr().err
    assert "holds 2 TensorBoard run folders (run_1, run_2): diagnose one (canary doctor" in err


def test_doctor_plain_report_says_what_when_why_and_what_to_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    main(["doctor", str(write_jsonl(tmp_path / "run.jsonl", crash_series()))])
    out = capsys.readouterr().out
    assert "return crash" in out
    assert "began near step" in out
    assert "why:" in out
    assert "what to do:" in out


def test_doctor_on_a_healthy_log_says_what_it_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["doctor", str(write_jsonl(tmp_path / "ok.jsonl", healthy_series()))])
    out = capsys.readouterr().out
    assert rc == 0
    assert "No collapse found" in out
    assert "return (rollout/ep_rew_mean)" in out


def test_doctor_reports_nan_written_by_python_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    series = [*healthy_series(), ("train/critic_loss", 101 * STEP, math.nan)]
    _, body = doctor_json(write_jsonl(tmp_path / "nan.jsonl", series), capsys)
    assert [a["signature"] for a in body["alerts"]] == ["non_finite"]
    assert body["alerts"][0]["evidence"]["value"] == "NaN"  # spelled as the API spells it


def _refuse_bare_tokens(token: str) -> float:
    raise AssertionError(f"bare {token} in the output: not strict JSON, and not how the API spells it")


def test_doctor_json_spells_nonfinite_evidence_as_the_api_does(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Whatever floats a detector leaves in its evidence, --json writes "NaN"/"Infinity"/"-Infinity"."""
    from canary.commands import doctor
    from rl.collapse import Alert

    alert = Alert(
        signature="q_divergence",
        severity="critical",
        onset_step=100,
        detected_step=200,
        key="train/critic_loss",
        evidence={"value": math.inf, "floor": -math.inf, "slope": math.nan, "band": [1.5, math.inf]},
    )
    monkeypatch.setattr(doctor, "diagnose", lambda points, context=None: [alert])
    rc = main(["doctor", str(write_jsonl(tmp_path / "run.jsonl", healthy_series())), "--json"])
    out = capsys.readouterr().out
    evidence = json.loads(out, parse_constant=_refuse_bare_tokens)["alerts"][0]["evidence"]
    assert rc == 1
    assert evidence == {"value": "Infinity", "floor": "-Infinity", "slope": "NaN", "band": [1.5, "Infinity"]}


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "holds no metric points"),
        ("not json\n", "line 1: not valid JSON"),
        ('{"step": 1, "key": "a"}\n', "missing field(s) value"),
        ('{"step": "x", "key": "a", "value": 1}\n', "step must be an integer"),
        ('{"step": 1, "key": "a", "value": "lots"}\n', "value must be a number"),
        ("[1, 2]\n", "expected a JSON object"),
    ],
)
def test_unreadable_jsonl_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, message: str
) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(content)
    assert main(["doctor", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("canary doctor:")
    assert message in err
    assert "\n" not in err


def test_missing_paths_bad_csv_and_empty_tensorboard_dirs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["doctor", str(tmp_path / "nope.jsonl")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("time,metric\n1,2\n")
    assert main(["doctor", str(bad_csv)]) == 2
    assert "CSV header needs step, key (or tag) and value columns" in capsys.readouterr().err
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    assert main(["doctor", str(empty)]) == 2
    assert "no TensorBoard event files" in capsys.readouterr().err


def test_readers_accept_non_finite_spellings_and_detect_formats(tmp_path: Path) -> None:
    path = tmp_path / "points"
    path.write_text('{"step": 1, "key": "a", "value": "Infinity"}\n{"step": 2, "key": "a", "value": NaN}\n')
    assert detect_format(path) == "jsonl"
    points = list(read_points(path))
    assert points[0] == Point(1, None, "a", math.inf)
    assert math.isnan(points[1].value)
    with pytest.raises(CanaryError, match="no such file"):
        detect_format(tmp_path / "missing.csv")


def test_doctor_plain_report_spells_a_nested_part_of_the_evidence_by_name(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A return that slides for half the run and stays low: the plain report names the rule that fired and where
    its stretch of the log began as `slide.since_step=…`, not as a Python dict."""
    rng = np.random.default_rng(3)
    series = []
    for i in range(N):
        step = STEP * (i + 1)
        level = -1200 + 1050 * min(1.0, i / 30)
        if i >= 60:
            level = -150 - 1050 * min(1.0, (i - 60) / 60)
        series.append(("rollout/ep_rew_mean", step, float(level + rng.normal(0, 2))))
    path = write_jsonl(tmp_path / "slide.jsonl", series)
    main(["doctor", str(path)])
    out = capsys.readouterr().out
    assert "{" not in out
    assert "slide.since_step=" in out or "stretch.since_step=" in out


def test_the_folder_holding_one_tensorboard_run_reads_its_hyperparameters(tmp_path: Path) -> None:
    import shutil

    from canary.commands.doctor import context_from_log

    source = (
        Path(__file__).resolve().parent.parent / "bench" / "collapse_logs" / "cleanrl_sac_hopper_tau1_lr_s3"
    )
    if not source.is_dir():
        pytest.skip("the labelled log set is not present")
    shutil.copytree(source, tmp_path / "runs" / "hopper")
    inner = context_from_log(tmp_path / "runs" / "hopper")
    assert (inner.gamma, inner.total_timesteps) == (0.99, 12_000)  # CleanRL's hyperparameters table
    assert context_from_log(tmp_path / "runs") == inner
