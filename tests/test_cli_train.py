"""`canary train`: trains in the foreground, writes every point to --log-jsonl, reports bad configs in one line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from canary.cli import main

CONFIG = """
algo: ppo
env: {id: CartPole-v1, num_envs: 2}
total_timesteps: 128
ppo: {num_steps: 16, num_minibatches: 2, update_epochs: 1}
eval: {every_steps: 64, episodes: 1}
"""


def test_train_writes_jsonl_points_and_checkpoints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "run.yaml"
    config.write_text(CONFIG)
    log = tmp_path / "log.jsonl"
    ckpts = tmp_path / "ckpts"
    rc = main(["train", str(config), "--log-jsonl", str(log), "--checkpoint-dir", str(ckpts), "--seed", "4"])
    assert rc == 0
    points = [json.loads(line) for line in log.read_text().splitlines()]
    assert points
    assert all(set(p) == {"step", "wall_time", "key", "value"} for p in points)
    keys = {p["key"] for p in points}
    assert {"losses/policy_loss", "eval/return", "time/sps"} <= keys
    assert max(p["step"] for p in points if p["key"] == "eval/return") == 128
    assert sorted(p.name for p in ckpts.iterdir()) == ["step_000000000064.pt", "step_000000000128.pt"]
    err = capsys.readouterr().err
    assert "128/128 steps" in err
    assert "done:" in err


def test_bad_config_is_one_line_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "bad.yaml"
    config.write_text(CONFIG.replace("update_epochs: 1", "update_epoch: 1"))
    assert main(["train", str(config), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "ppo.update_epoch" in err


def test_unknown_env_and_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "env.yaml"
    config.write_text(CONFIG.replace("CartPole-v1", "CartPol-v1"))
    assert main(["train", str(config), "--quiet"]) == 2
    assert "unknown env id 'CartPol-v1'" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "nope.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err


def _refuse_bare_tokens(token: str) -> float:
    raise AssertionError(f"bare {token} in the log: not strict JSON, and not how the API spells it")


def test_log_jsonl_spells_nonfinite_values_as_the_api_does(tmp_path: Path) -> None:
    """A diverging run's NaN and infinities reach --log-jsonl as "NaN"/"Infinity"/"-Infinity", which
    `canary doctor` and `canary import` read back and the server takes."""
    from canary.commands.train import ForegroundSink
    from canary.logreaders import read_points

    log = tmp_path / "log.jsonl"
    with log.open("w") as fh:
        sink = ForegroundSink(total_steps=10, jsonl=fh, checkpoint_dir=None, keep_last=1, progress=None)
        sink.log({"losses/qf_loss": math.nan, "losses/qf_mean_values": math.inf, "losses/alpha": 0.5}, step=1)
        sink.log({"losses/qf_mean_values": -math.inf}, step=2)
    rows = [json.loads(line, parse_constant=_refuse_bare_tokens) for line in log.read_text().splitlines()]
    assert [(r["key"], r["value"]) for r in rows] == [
        ("losses/qf_loss", "NaN"),
        ("losses/qf_mean_values", "Infinity"),
        ("losses/alpha", 0.5),
        ("losses/qf_mean_values", "-Infinity"),
    ]
    values = [p.value for p in read_points(log)]
    assert math.isnan(values[0])
    assert values[1:] == [math.inf, 0.5, -math.inf]
