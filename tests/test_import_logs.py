"""`canary import`: a folder of TensorBoard, JSON Lines and CSV logs becomes runs with configs and wall times."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from canary.cli import main as canary_main
from canary.client import CanaryClient
from canary.commands.import_logs import columnar, discover
from canary.errors import CanaryError
from canary.logreaders import Point, read_tensorboard_hparams


def _write_tree(root: Path) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(root / "cleanrl" / "run_a")) as writer:
        writer.add_text(
            "hyperparameters", "|param|value|\n|-|-|\n|env_id|Hopper-v4|\n|seed|7|\n|exp_name|td3|"
        )
        for step in range(0, 1000, 100):
            writer.add_scalar("charts/episodic_return", step / 10, step, walltime=1_700_000_000 + step)
    jsonl = root / "ppo_b" / "metrics.jsonl"
    jsonl.parent.mkdir(parents=True)
    lines = [
        {"step": s, "wall_time": 1_600_000_000.5 + s, "key": "losses/qf_loss", "value": 0.5}
        for s in range(10)
    ]
    lines[-1]["value"] = "NaN"
    lines.append({"step": 3, "wall_time": 1_600_000_003.5, "key": "eval/return", "value": 12.0})
    jsonl.write_text("\n".join(json.dumps(line) for line in lines) + "\n")
    (root / "ppo_b" / "config.yaml").write_text("algo: ppo\nenv: {id: CartPole-v1}\nseed: 2\n")
    csv_dir = root / "c"
    csv_dir.mkdir()
    (csv_dir / "log.csv").write_text("step,key,value\n1,train/return,1.5\n2,train/return,2.5\n")
    (csv_dir / "args.json").write_text(json.dumps({"env_id": "Ant-v4", "seed": 5, "exp_name": "sac_x"}))
    (root / "broken.jsonl").write_text('{"step": 1, "key": "a", "value": 1}\nnot json\n')


def test_discover_and_hparams(tmp_path: Path) -> None:
    _write_tree(tmp_path)
    sources = {s.name: s.kind for s in discover(tmp_path)}
    assert sources == {
        "cleanrl/run_a": "tensorboard",
        "broken.jsonl": "jsonl",
        "c/log.csv": "csv",
        "ppo_b/metrics.jsonl": "jsonl",
    }
    assert read_tensorboard_hparams(tmp_path / "cleanrl" / "run_a") == {
        "env_id": "Hopper-v4",
        "seed": 7,
        "exp_name": "td3",
    }
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CanaryError, match="found no TensorBoard"):
        discover(empty)


def test_columnar_dedupes_and_fills_wall_times() -> None:
    points = [
        Point(2, None, "a", 1.0),
        Point(1, 10.0, "b", 2.0),
        Point(2, 11.0, "a", 3.0),
        Point(3, None, "b", 4.0),
    ]
    keys, batches = columnar(points)
    assert keys == ["a", "b"]
    (batch,) = batches
    assert batch["step"] == [1, 2, 3]
    assert batch["value"] == [2.0, 3.0, 4.0]  # (a, 2) kept once, its last value
    assert batch["wall_time"] == [10.0, 11.0, 11.0]


def test_import_a_folder(live_server: Any, tmp_path: Path, capsys: Any) -> None:
    root = tmp_path / "logs"
    _write_tree(root)
    code = canary_main(
        ["import", str(root), "--group", "old", "--server", live_server.url, "--token", live_server.token]
    )
    out = capsys.readouterr().out
    assert code == 0  # the broken file's bad line is skipped and counted; its good line is imported
    assert "skipped 1 bad line(s); first: broken.jsonl line 2: not valid JSON" in out
    assert "4 run(s) imported" in out
    assert "0 failed" in out
    assert "non_finite in losses/qf_loss" in out

    with CanaryClient(live_server.url, live_server.token) as client:
        runs = {r["name"]: r for r in client.list_runs(group="old")}
        assert set(runs) == {"cleanrl/run_a", "ppo_b/metrics.jsonl", "c/log.csv", "broken.jsonl"}
        broken = client.get_run(runs["broken.jsonl"]["id"])
        assert broken["status"] == "succeeded"
        assert broken["summary"]["skipped_lines"] == 1
        tb = client.get_run(runs["cleanrl/run_a"]["id"])
        assert tb["config"]["algo"] == "td3"
        assert tb["config"]["env"]["id"] == "Hopper-v4"
        assert tb["config"]["seed"] == 7
        tb_series = client.get_series(tb["id"], "charts/episodic_return")["buckets"]
        assert tb_series["step"] == list(range(0, 1000, 100))
        assert tb_series["wall_time"] == [1_700_000_000 + s for s in range(0, 1000, 100)]
        ppo = client.get_run(runs["ppo_b/metrics.jsonl"]["id"])
        assert ppo["config"]["algo"] == "ppo"
        assert ppo["config"]["env"]["id"] == "CartPole-v1"
        assert ppo["status"] == "succeeded"
        loss = client.get_series(ppo["id"], "losses/qf_loss")["buckets"]
        assert loss["wall_time"][:2] == [1_600_000_000.5, 1_600_000_001.5]
        assert loss["last"][-1] != loss["last"][-1]  # NaN kept
        csv_run = client.get_run(runs["c/log.csv"]["id"])
        assert csv_run["config"]["env"]["id"] == "Ant-v4"
        assert csv_run["config"]["algo"] == "sac"
        assert client.get_series(csv_run["id"], "train/return")["buckets"]["last"] == [1.5, 2.5]


def test_import_into_a_named_project(live_server: Any, tmp_path: Path, capsys: Any) -> None:
    log = tmp_path / "run.jsonl"
    log.write_text('{"step": 1, "key": "train/return", "value": 2.0}\n')
    code = canary_main(
        [
            "import",
            str(log),
            "--project",
            "old-sweeps",
            "--server",
            live_server.url,
            "--token",
            live_server.token,
        ]
    )
    assert code == 0, capsys.readouterr()
    assert "into project 'old-sweeps'" in capsys.readouterr().out
    with CanaryClient(live_server.url, live_server.token) as client:
        assert [r["project"] for r in client.list_runs(project="old-sweeps")] == ["old-sweeps"]
        assert client.list_runs(project="import") == []


def test_import_of_a_missing_path_is_a_clear_error(capsys: Any, tmp_path: Path) -> None:
    code = canary_main(["import", str(tmp_path / "nope"), "--token", "x"])
    assert code == 2
    assert "no such file or directory" in capsys.readouterr().err


def test_import_of_a_log_with_no_good_line_creates_no_run(
    live_server: Any, tmp_path: Path, capsys: Any
) -> None:
    log = tmp_path / "bad.jsonl"
    log.write_text(
        'not json\n{"step": -1, "key": "a", "value": 1}\n{"step": 1, "key": "a\\ud800", "value": 1}\n'
    )
    code = canary_main(
        ["import", str(log), "--project", "nogood", "--server", live_server.url, "--token", live_server.token]
    )
    out = capsys.readouterr().out
    assert code == 1
    assert "the log holds no scalar points (3 bad line(s)" in out
    with CanaryClient(live_server.url, live_server.token) as client:
        assert [r for r in client.list_runs() if r.get("project") == "nogood"] == []


def test_import_reads_null_and_spelled_non_finite_values(
    live_server: Any, tmp_path: Path, capsys: Any
) -> None:
    """pandas and JavaScript write NaN as null: a null is a non-finite point, and the detectors see it."""
    lines = [json.dumps({"step": s, "key": "losses/qf_loss", "value": 1.0}) for s in range(0, 500, 50)]
    lines.append(json.dumps({"step": 500, "key": "losses/qf_loss", "value": None}))
    lines.append(json.dumps({"step": 550, "key": "losses/qf_loss", "value": "-INF"}))
    log = tmp_path / "nulls.jsonl"
    log.write_text("\n".join(lines) + "\n")
    code = canary_main(["import", str(log), "--server", live_server.url, "--token", live_server.token])
    out = capsys.readouterr().out
    assert code == 0
    assert "12 points" in out
    assert "non_finite in losses/qf_loss" in out


def test_a_config_file_that_is_not_valid_yaml_is_noted_and_the_log_still_imported(
    live_server: Any, tmp_path: Path, capsys: Any
) -> None:
    (tmp_path / "config.yaml").write_text("algo: [sac\n")  # an unclosed list
    log = tmp_path / "run.jsonl"
    log.write_text('{"step": 1, "key": "train/return", "value": 2.0}\n')
    code = canary_main(["import", str(log), "--server", live_server.url, "--token", live_server.token])
    captured = capsys.readouterr()
    assert code == 0
    assert "1 run(s) imported" in captured.out
    assert "config.yaml is not a readable config" in captured.err
