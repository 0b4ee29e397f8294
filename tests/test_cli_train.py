"""`canary train`: trains in the foreground, writes every point to --log-jsonl, reports bad configs in one line."""

from __future__ import annotations

import json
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
    assert points and all(set(p) == {"step", "wall_time", "key", "value"} for p in points)
    keys = {p["key"] for p in points}
    assert {"losses/policy_loss", "eval/return", "time/sps"} <= keys
    assert max(p["step"] for p in points if p["key"] == "eval/return") == 128
    assert sorted(p.name for p in ckpts.iterdir()) == ["step_000000000064.pt", "step_000000000128.pt"]
    err = capsys.readouterr().err
    assert "128/128 steps" in err and "done:" in err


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
