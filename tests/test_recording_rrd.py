"""Evaluation recordings: an .rrd written at evaluation passes `rerun rrd verify` and holds what was seen."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rl.config import RunConfig
from rl.envs import make_envs
from rl.evaluation import evaluate
from rl.recording import eval_recorder, record_evaluation, recording_dir

pytest.importorskip("rerun")
RERUN = Path(sys.executable).parent / "rerun"
EPISODE = 12
ENV_ID = "CanaryBlink-v0"


class Blink(gym.Env):  # type: ignore[type-arg]
    """A tiny env that renders rgb_array frames (a square whose brightness follows the step) and reports success."""

    # A class attribute: gymnasium reads it off the class, before any instance exists.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        obs = np.array([self.t / EPISODE, float(action[0])], np.float32)
        return obs, 1.0, False, False, {"success": self.t >= EPISODE - 2}

    def render(self) -> np.ndarray:
        frame = np.zeros((16, 16, 3), np.uint8)
        frame[4:12, 4:12] = 20 * self.t
        return frame


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=Blink, max_episode_steps=EPISODE)


def _config(record: bool) -> RunConfig:
    return RunConfig.model_validate(
        {
            "algo": "sac",
            "env": {"id": ENV_ID, "kwargs": {"render_mode": "rgb_array"}},
            "total_timesteps": 1000,
            "eval": {"record": record, "episodes": 2},
        }
    )


def _policy(obs: torch.Tensor) -> torch.Tensor:
    return torch.full((obs.shape[0], 1), 0.5)


def _stats(path: Path) -> str:
    done = subprocess.run([str(RERUN), "rrd", "stats", str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_an_evaluation_recording_verifies_and_holds_the_episode(tmp_path: Path) -> None:
    sink = SimpleNamespace(checkpoint_dir=tmp_path / "runs" / "1")
    envs = make_envs(_config(True).env, num_envs=2, seed=0, device="cpu", for_eval=True)
    try:
        plain = evaluate(_policy, envs, 2, seed=0)
        recorder = eval_recorder(_config(True), sink, step=500)
        assert recorder is not None
        recorded = evaluate(_policy, envs, 2, seed=0, recorder=recorder)
    finally:
        envs.close()
    assert recorded == plain  # recording changes nothing about the evaluation
    path = tmp_path / "runs" / "1" / "recordings" / "eval_step000000000500.rrd"
    assert recorder.path == path
    assert path.is_file()

    notes = json.loads(path.with_suffix(".json").read_text())
    assert notes["step"] == 500
    assert notes["episodes"] == 1
    assert notes["steps"] == EPISODE
    assert notes["frames"] == EPISODE  # the first observation's frame, then one per step but the last
    assert notes["metrics"]["eval/return"] == float(EPISODE)
    assert notes["finished"][0]["success_once"] == 1.0

    verify = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )
    assert verify.returncode == 0, verify.stderr
    assert "1 file verified without error" in verify.stdout + verify.stderr

    stats = _stats(path)
    entities = set(re.findall(r"^(/env_0/\w+): \d+$", stats, flags=re.MULTILINE))
    assert entities == {
        "/env_0/action",
        "/env_0/reward",
        "/env_0/return",
        "/env_0/observation",
        "/env_0/success",
        "/env_0/episode_end",
        "/env_0/frame",
    }
    # observation: the first + one per step; action, reward, return, frame: one per step; success, end: one each
    rows = int(re.search(r"^num_rows = (\d+)$", stats, flags=re.MULTILINE).group(1))  # type: ignore[union-attr]
    assert rows == (EPISODE + 1) + 4 * EPISODE + 2
    for timeline in ("step", "episode"):
        assert re.search(rf"^{timeline}: \d+$", stats, flags=re.MULTILINE)


def test_recording_is_asked_for_by_the_config_or_the_sink(tmp_path: Path) -> None:
    sink = SimpleNamespace(checkpoint_dir=tmp_path)
    assert eval_recorder(_config(False), sink, step=1) is None
    assert eval_recorder(_config(True), SimpleNamespace(), step=1) is None  # nowhere to write
    assert (
        recording_dir(SimpleNamespace(recording_dir=tmp_path / "r", checkpoint_dir=tmp_path))
        == tmp_path / "r"
    )

    requests = ["after-alert"]
    asking = SimpleNamespace(
        checkpoint_dir=tmp_path, take_recording_request=lambda: requests.pop() if requests else None
    )
    recorder = eval_recorder(_config(False), asking, step=7)
    assert recorder is not None
    assert recorder.reason == "after-alert"
    assert recorder.path.name == "eval_step000000000007_after-alert.rrd"
    assert eval_recorder(_config(False), asking, step=8) is None  # one request, one recording

    envs = make_envs(_config(False).env, num_envs=1, seed=0, device="cpu", for_eval=True)
    try:
        path = record_evaluation(_policy, envs, tmp_path / "now", step=9, reason="after-alert")
    finally:
        envs.close()
    assert path is not None
    assert path.name == "eval_step000000000009_after-alert.rrd"
    assert json.loads(path.with_suffix(".json").read_text())["reason"] == "after-alert"
