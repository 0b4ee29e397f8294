"""Wide logs (a column per metric): SB3's own progress.csv / progress.json, W&B and pandas exports, TensorBoard CSV.

The SB3 files here are written by SB3's own logger during a real (short) SAC run, so the test checks what SB3
writes, not what we think it writes.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from pathlib import Path

import pytest

from canary.cli import main
from canary.errors import CanaryError
from canary.logreaders import read_points
from tests.test_doctor_cli import crash_series, write_jsonl


@pytest.fixture(scope="module")
def sb3_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """progress.csv and progress.json of a 1,200-step SB3 SAC run on Pendulum, logged every episode.

    SB3's own learn loop and logger write them; only the training is cut to what the files need to show:
    one gradient step at each episode's end from the first on (learning_starts=100), so the first row has
    no train/ values and the later rows do. SB3's default, a gradient step per env step, took 900 of them
    (most of this module's time) and wrote the same columns and rows.
    """
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("sb3")
    model = SAC(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=100,
        train_freq=(1, "episode"),
        gradient_steps=1,
        batch_size=32,
        buffer_size=2_000,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
    )
    model.set_logger(configure(str(folder), ["csv", "json"]))
    model.learn(total_timesteps=1_200, log_interval=1)
    return folder


def test_sb3_progress_csv_reads_its_own_step_column(sb3_logs: Path) -> None:
    points = list(read_points(sb3_logs / "progress.csv"))
    keys = {p.key for p in points}
    assert {"rollout/ep_rew_mean", "train/critic_loss", "train/ent_coef", "time/fps"} <= keys
    assert "time/total_timesteps" not in keys  # it is the step, not a metric
    assert sorted({p.step for p in points}) == [200, 400, 600, 800, 1000, 1200]  # one row per episode
    # train/ keys are empty before learning starts: not logged there, not NaN
    assert all(math.isfinite(p.value) for p in points)
    assert min(p.step for p in points if p.key == "train/critic_loss") == 400


def test_sb3_progress_json_reads_the_same_points_as_its_csv(sb3_logs: Path) -> None:
    from_csv = {(p.step, p.key): p.value for p in read_points(sb3_logs / "progress.csv")}
    from_json = {(p.step, p.key): p.value for p in read_points(sb3_logs / "progress.json")}
    assert from_csv.keys() == from_json.keys()
    assert all(from_csv[k] == pytest.approx(from_json[k], rel=1e-6) for k in from_csv)


def test_doctor_diagnoses_an_sb3_progress_csv(sb3_logs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["doctor", str(sb3_logs / "progress.csv")])
    out = capsys.readouterr().out
    assert rc in (0, 1)  # a verdict, not an unreadable log (2)
    assert "progress.csv: " in out
    assert "steps 200..1200" in out
    assert "train/critic_loss" in out or "learning alert" in out


def _wide(series: list[tuple[str, int, float]]) -> list[dict[str, object]]:
    rows: dict[int, dict[str, object]] = {}
    for key, step, value in series:
        rows.setdefault(step, {"time/total_timesteps": step})[key] = value
    return [rows[s] for s in sorted(rows)]


def test_a_crash_in_a_wide_csv_alerts_as_in_the_long_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    series = crash_series()
    rc_long = main(["doctor", str(write_jsonl(tmp_path / "long.jsonl", series)), "--json"])
    long_alerts = json.loads(capsys.readouterr().out)["alerts"]
    rows = _wide(series)
    with (tmp_path / "progress.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(
            fh, fieldnames=["time/total_timesteps", "rollout/ep_rew_mean", "train/critic_loss"]
        )
        writer.writeheader()
        writer.writerows(rows)
    rc_wide = main(["doctor", str(tmp_path / "progress.csv"), "--json"])
    wide_alerts = json.loads(capsys.readouterr().out)["alerts"]
    assert rc_long == rc_wide == 1
    assert [(a["signature"], a["detected_step"]) for a in wide_alerts] == [
        (a["signature"], a["detected_step"]) for a in long_alerts
    ]


def test_wide_rows_spell_non_finite_values_and_leave_out_empty_cells(tmp_path: Path) -> None:
    path = tmp_path / "history.csv"
    path.write_text(
        "_step,_timestamp,_runtime,loss,q,run_name\n"
        "1,1700000000.5,0.5,1.0,,alpha\n"
        "2,1700000001.5,1.5,nan,3.0,alpha\n"
        "3,1700000002.5,2.5,-Infinity,inf,alpha\n"
    )
    points = list(read_points(path))
    assert [(p.step, p.key) for p in points if p.key in ("loss", "q")] == [
        (1, "loss"),
        (2, "loss"),
        (2, "q"),
        (3, "loss"),
        (3, "q"),
    ]
    by = {(p.step, p.key): p for p in points}
    assert math.isnan(by[2, "loss"].value)
    assert by[3, "loss"].value == -math.inf
    assert by[3, "q"].value == math.inf
    assert by[1, "loss"].wall_time == 1700000000.5  # W&B's _timestamp is the wall time
    # W&B's _runtime column is neither the step nor the wall time: it is read as an ordinary metric key
    assert "_runtime" in {p.key for p in points}
    assert "run_name" not in {p.key for p in points}  # text is a label, not a metric


def test_wide_json_lines_and_a_json_array_of_records(tmp_path: Path) -> None:
    records = [
        {"global_step": 10, "charts/episodic_return": 5.0, "losses/qf1_loss": None},
        {"global_step": 20, "charts/episodic_return": None, "losses/qf1_loss": float("nan")},
    ]
    lines = tmp_path / "metrics.jsonl"
    lines.write_text("\n".join(json.dumps(r) for r in records) + "\n")  # NaN token, as Python writes it
    array = tmp_path / "history.json.gz"
    with gzip.open(array, "wt") as fh:
        json.dump(records, fh)
    for path in (lines, array):
        points = list(read_points(path))
        assert [(p.step, p.key) for p in points] == [(10, "charts/episodic_return"), (20, "losses/qf1_loss")]
        assert points[0].value == 5.0
        assert math.isnan(points[1].value)


def test_a_tensorboard_csv_download_is_one_metric_named_by_its_file(tmp_path: Path) -> None:
    # TensorBoard names the download after the tag with "/" as "_": a tag the detectors read gets it back
    path = tmp_path / "run-sac_1-tag-losses_qf1_loss.csv"
    path.write_text("Wall time,Step,Value\n1700000000.0,100,0.5\n1700000001.0,200,0.25\n")
    points = list(read_points(path))
    assert [(p.step, p.key, p.value) for p in points] == [
        (100, "losses/qf1_loss", 0.5),
        (200, "losses/qf1_loss", 0.25),
    ]
    other = tmp_path / "run-sac_1-tag-my_custom_metric.csv"  # no known tag: the name as it is
    other.write_text("Wall time,Step,Value\n1700000000.0,100,0.5\n")
    assert [p.key for p in read_points(other)] == ["my_custom_metric"]


def test_a_wide_csv_without_a_step_column_names_what_it_needs(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    path.write_text("loss,q\n1.0,2.0\n")
    with pytest.raises(CanaryError, match=r"step column \(step, global_step, time/total_timesteps"):
        list(read_points(path))


def test_a_wide_json_row_without_a_step_names_what_it_needs(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    path.write_text(json.dumps({"loss": 1.0}) + "\n")
    with pytest.raises(CanaryError, match=r"line 1: a wide row needs a step field"):
        list(read_points(path))


def test_import_takes_an_sb3_folder_as_one_run(sb3_logs: Path) -> None:
    from canary.commands.import_logs import discover

    sources = discover(sb3_logs)
    assert [(s.kind, s.path.name) for s in sources] == [("jsonl", "progress.json")]


def test_a_byte_order_mark_before_the_header_is_not_part_of_it(tmp_path: Path) -> None:
    """Excel's 'CSV UTF-8' and Windows PowerShell write a byte-order mark first; it must not hide the step."""
    wide = tmp_path / "progress.csv"
    wide.write_bytes(b"\xef\xbb\xbftime/total_timesteps,rollout/ep_rew_mean\n100,1.5\n200,2.5\n")
    assert [(p.step, p.key, p.value) for p in read_points(wide)] == [
        (100, "rollout/ep_rew_mean", 1.5),
        (200, "rollout/ep_rew_mean", 2.5),
    ]
    long = tmp_path / "points.jsonl.gz"
    with gzip.open(long, "wb") as fh:
        fh.write(b'\xef\xbb\xbf{"step": 1, "key": "a", "value": 1}\n')
    assert [p.step for p in read_points(long)] == [1]


def test_a_wandb_chart_download_reads_its_metric_and_refuses_several_runs(tmp_path: Path) -> None:
    """W&B's chart 'Download CSV': columns "<run> - <metric>" with "__MIN"/"__MAX" envelopes, one per run."""
    path = tmp_path / "wandb_export.csv"
    path.write_text(
        '"Step","sac-hopper-1 - rollout/ep_rew_mean","sac-hopper-1 - rollout/ep_rew_mean__MIN",'
        '"sac-hopper-1 - rollout/ep_rew_mean__MAX"\n'
        "1000,10.5,10.5,10.5\n2000,20.5,20.5,20.5\n"
    )
    assert [(p.step, p.key, p.value) for p in read_points(path)] == [
        (1000, "rollout/ep_rew_mean", 10.5),
        (2000, "rollout/ep_rew_mean", 20.5),
    ]
    path.write_text('"Step","a - rollout/ep_rew_mean","b - rollout/ep_rew_mean"\n1000,1.0,2.0\n')
    with pytest.raises(
        CanaryError, match=r"a chart of 2 runs \(a, b\) has a rollout/ep_rew_mean column for each"
    ):
        list(read_points(path))


def test_a_long_log_may_name_its_metric_tag_as_tensorboard_exports_do(tmp_path: Path) -> None:
    """tbparse's `scalars.to_csv()` and TensorBoard's dataframes write step, tag, value (a point a row)."""
    path = tmp_path / "scalars.csv"
    path.write_text("step,tag,value\n100,rollout/ep_rew_mean,1.5\n200,rollout/ep_rew_mean,nan\n")
    points = list(read_points(path))
    assert [(p.step, p.key) for p in points] == [(100, "rollout/ep_rew_mean"), (200, "rollout/ep_rew_mean")]
    assert math.isnan(points[1].value)
    lines = tmp_path / "scalars.jsonl"
    lines.write_text(json.dumps({"step": 5, "tag": "train/critic_loss", "value": 2.0}) + "\n")
    assert [(p.step, p.key, p.value) for p in read_points(lines)] == [(5, "train/critic_loss", 2.0)]
    lines.write_text(json.dumps({"step": 5, "value": 2.0}) + "\n")
    with pytest.raises(CanaryError, match=r"line 1: missing field\(s\) key"):
        list(read_points(lines))
