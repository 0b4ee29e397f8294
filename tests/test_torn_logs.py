"""A log whose writer stopped mid-write (a run killed, a disk full) ends in a torn line: the rest is diagnosed.

A torn end is a line without its newline, a TensorBoard record cut short or an SB3 table never closed; it is
left out and named, in every reader, while any other bad line stays an error that names it.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from canary.cli import main
from canary.errors import CanaryError
from canary.logreaders import read_points
from tests.test_doctor_cli import crash_series, write_jsonl

LOG_DIR = Path(__file__).resolve().parent.parent / "bench" / "collapse_logs"


def _cut(path: Path, drop: int) -> None:
    """The file without its last `drop` bytes, as a writer that stopped mid-write leaves it."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - drop])


def test_a_torn_last_json_line_is_left_out_and_the_crash_still_found(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_jsonl(tmp_path / "run.jsonl", crash_series())
    _cut(path, 20)  # the last record loses its end and its newline
    assert main(["doctor", str(path)]) == 1
    out = capsys.readouterr().out
    assert "Left out: run.jsonl line 300: not valid JSON" in out
    assert "cut short by a write that stopped" in out
    assert "[CRITICAL] return crash in rollout/ep_rew_mean" in out
    assert main(["doctor", str(path), "--json"]) == 1
    body = json.loads(capsys.readouterr().out)
    assert len(body["left_out"]) == 1
    assert [a["signature"] for a in body["alerts"]] == ["return_crash"]


def test_a_bad_line_that_is_not_the_last_is_still_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.jsonl"
    path.write_text(
        '{"step": 1, "key": "a", "value": 1}\n{"step": 2, "key": "a", "val\n{"step": 3, "key": "a", "value": 2}\n'
    )
    assert main(["doctor", str(path)]) == 2
    assert "run.jsonl line 2: not valid JSON" in capsys.readouterr().err
    gz = tmp_path / "torn.jsonl.gz"
    with gzip.open(gz, "wt") as fh:
        fh.write('{"step": 1, "key": "a", "value": 1}\n{"step": 2, "key": "a", "va')
    assert [p.step for p in read_points(gz)] == [1]  # gzip alike


def test_csv_rows_cut_short(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.csv"
    path.write_text("step,key,value\n1,a,1.0\n2,a,1.5\n3,a")
    assert [(p.step, p.value) for p in read_points(path)] == [(1, 1.0), (2, 1.5)]
    # a short row inside the file is no NaN: its value cell is missing, not empty
    path.write_text("step,key,value\n1,a,1.0\n2,a\n3,a,2.0\n")
    assert main(["doctor", str(path)]) == 2
    assert "run.csv row 3: the row ends before its value cell(s)" in capsys.readouterr().err
    path.write_text("step,key,value\n1,a,1.0\n2,a,\n")  # an empty cell is a NaN, as pandas writes one
    assert [p.value != p.value for p in read_points(path)] == [False, True]
    skipped: list[str] = []
    path.write_text("step,key,value\n1,a,1.0\n2,a\n3,a,2.0\n")
    assert [p.step for p in read_points(path, skipped=skipped)] == [1, 3]  # import: skipped and counted
    assert skipped == ["run.csv row 3: the row ends before its value cell(s)"]


def test_a_tensorboard_file_cut_in_a_record_is_read_up_to_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = LOG_DIR / "cleanrl_sac_hopper_tau1_lr_s3"
    if not source.is_dir():
        pytest.skip("the labelled log set is not present")
    run = tmp_path / "run"
    run.mkdir()
    [event_file] = list(source.glob("events.out.tfevents.*"))
    whole = len(list(read_points(source)))
    torn = run / event_file.name
    torn.write_bytes(event_file.read_bytes())
    _cut(torn, 7)
    assert 0 < len(list(read_points(run))) < whole
    assert main(["doctor", str(run)]) == 1
    assert "has truncated record" in capsys.readouterr().out
    torn.write_bytes(b"\x00" * 64)  # not an event file at all: still an error
    assert main(["doctor", str(run)]) == 2


def test_sb3_text_and_monitor_files_cut_mid_write(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    from tests.test_sb3_logs import write_sb3_tables

    log = tmp_path / "log.txt"
    write_sb3_tables(
        log, [{"time/total_timesteps": s, "rollout/ep_rew_mean": float(s)} for s in (100, 200, 300)]
    )
    text = log.read_text()
    log.write_text(text[: text.rindex("|") - 3])  # the last table never closed
    assert [p.step for p in read_points(log)] == [100, 200]
    notes: list[str] = []
    list(read_points(log, skipped=notes))
    assert "not closed by a dashed line" in notes[0]

    monitor = tmp_path / "0.monitor.csv"
    monitor.write_text('#{"t_start": 1700000000.0, "env_id": "X"}\nr,l,t\n1.5,10,0.1\n2.5,10,0.2\n3.5,')
    assert [p.step for p in read_points(monitor) if p.key == "monitor/episode_length"] == [10, 20]
    monitor.write_text('#{"t_start": 1700000000.0, "env_id": "X"}\nr,l,t\n1.5,10,0.1\n3.5,,0.2\n2.5,10,0.3\n')
    with pytest.raises(CanaryError, match=r"0.monitor.csv row 4"):
        list(read_points(monitor))


def test_the_labelled_set_has_no_torn_log() -> None:
    """Every log of the benchmark set reads whole: a torn end there would shorten what it scores."""
    manifest_path = LOG_DIR / "MANIFEST.json"
    if not manifest_path.exists():
        pytest.skip("the labelled log set is not present")
    for name, entry in json.loads(manifest_path.read_text())["runs"].items():
        notes: list[str] = []
        list(read_points(LOG_DIR / entry["file"], skipped=notes))
        assert notes == [], (name, notes)
