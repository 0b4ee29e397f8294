"""The shipped recording demo (configs/pendulum_sac_record.yaml) gives a new user a recording with frames."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import pytest
import yaml

from rl.config import RunConfig
from rl.recording import _frame_source

pytest.importorskip("rerun")
pytest.importorskip("pygame")  # Gymnasium's classic-control renderer; in requirements.txt
ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "configs" / "pendulum_sac_record.yaml"


def test_the_recording_demo_config_records_frames_without_noise(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEMO.read_text())
    RunConfig.model_validate(raw)  # the shipped file itself is valid
    assert raw["eval"]["record"] is True
    # The same config, cut to one evaluation so the test is short.
    raw.update(total_timesteps=600, env={**raw["env"], "num_envs": 2})
    raw["eval"].update(every_steps=600, episodes=1)
    config = tmp_path / "record.yaml"
    config.write_text(yaml.safe_dump(raw))
    env = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "PYGAME_HIDE_SUPPORT_PROMPT")}
    env.update(OMP_NUM_THREADS="1")
    done = subprocess.run(
        [
            str(Path(sys.executable).parent / "canary"),
            "train",
            str(config),
            "--checkpoint-dir",
            str(tmp_path / "ck"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    # pygame's display driver would complain of a missing display; rgb_array frames need none.
    assert "XDG_RUNTIME_DIR" not in done.stderr + done.stdout
    assert "pygame community" not in done.stdout
    notes = sorted((tmp_path / "ck" / "recordings").glob("eval_step*.json"))
    assert notes, "no recording written"
    last = json.loads(notes[-1].read_text())
    assert last["steps"] == 200  # one whole Pendulum episode
    assert last["frames"] == last["steps"]
    assert notes[-1].with_suffix(".rrd").stat().st_size > 0


class _NoRenderer:
    """A sub-env asked for rgb_array frames whose renderer's package is not installed."""

    render_mode = "rgb_array"
    calls = 0

    def render(self) -> None:
        self.calls += 1
        raise gym.error.DependencyNotInstalled("pygame is not installed")


def test_a_missing_renderer_records_without_frames_instead_of_ending_the_run() -> None:
    sub = _NoRenderer()
    envs = SimpleNamespace(_vec=SimpleNamespace(envs=[sub]))
    frame = _frame_source(envs)  # type: ignore[arg-type]
    assert frame is not None
    assert frame(0) is None
    assert frame(0) is None
    assert sub.calls == 1  # tried once, then frames are skipped
