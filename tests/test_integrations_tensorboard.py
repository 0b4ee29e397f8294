"""The TensorBoard drop-in: a CleanRL-style script changes one import and its series land in Canary."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

from canary.client import CanaryClient
from canary.integrations.tensorboard import canary_config
from canary.logreaders import parse_markdown_table

REPO_ROOT = Path(__file__).resolve().parent.parent

# A CleanRL-shaped script (argparse-like args, the hyperparameters table, add_scalar per episode and per
# update) whose only Canary-specific line is the SummaryWriter import.
SCRIPT = textwrap.dedent(
    """
    import time
    from types import SimpleNamespace

    import gymnasium as gym
    import numpy as np

    from canary.integrations.tensorboard import SummaryWriter

    args = SimpleNamespace(exp_name="sac_continuous_action", env_id="Pendulum-v1", seed=3,
                           total_timesteps=600, learning_rate=3e-4, autotune=True)
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text(
        "hyperparameters",
        "|param|value|\\n|-|-|\\n%s" % ("\\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
    )
    env = gym.wrappers.RecordEpisodeStatistics(gym.make(args.env_id))
    env.action_space.seed(args.seed)
    obs, _ = env.reset(seed=args.seed)
    for global_step in range(args.total_timesteps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if "episode" in info:
            writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)
            writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)
        if terminated or truncated:
            obs, _ = env.reset()
        if global_step % 100 == 0:
            writer.add_scalar("losses/qf1_loss", np.float32(1.0 / (global_step + 1)), global_step)
            writer.add_scalars("charts/debug", {"a": 1.0, "b": 2.0}, global_step)
            writer.add_histogram("actions", np.zeros(3), global_step)
    writer.close()
    """
)


def test_markdown_table_and_config() -> None:
    table = parse_markdown_table(
        "|param|value|\n|-|-|\n|env_id|Hopper-v4|\n|seed|1|\n|lr|0.0003|\n|cuda|True|"
    )
    assert table == {"env_id": "Hopper-v4", "seed": 1, "lr": 0.0003, "cuda": True}
    config = canary_config({**table, "exp_name": "ppo_continuous_action", "total_timesteps": 1000})
    assert config["algo"] == "ppo"
    assert config["env"] == {"id": "Hopper-v4"}
    assert config["seed"] == 1
    assert config["total_timesteps"] == 1000
    assert config["hparams"]["cuda"] is True


def test_cleanrl_style_script_logs_its_series(live_server: Any, tmp_path: Path) -> None:
    script = tmp_path / "sac_continuous_action.py"
    script.write_text(SCRIPT)
    env = {
        **os.environ,
        "CANARY_SERVER": live_server.url,
        "CANARY_TOKEN": live_server.token,
        "CANARY_PROJECT": "cleanrl",
        "CANARY_SPOOL_DIR": str(tmp_path / "spool"),
        "PYTHONPATH": str(REPO_ROOT),
    }
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert list((tmp_path / "runs").rglob("events.out.tfevents.*"))  # the real event file is still written

    with CanaryClient(live_server.url, live_server.token) as client:
        runs = client.list_runs(project="cleanrl")
        assert len(runs) == 1
        run = client.get_run(runs[0]["id"])
        assert run["status"] == "succeeded"
        assert run["name"].startswith("Pendulum-v1__sac_continuous_action__3__")
        config = run["config"]
        assert config["algo"] == "sac"
        assert config["env"]["id"] == "Pendulum-v1"
        assert config["seed"] == 3
        assert config["total_timesteps"] == 600
        assert config["hparams"]["learning_rate"] == 3e-4
        keys = {k["key"] for k in client.request("GET", f"/api/runs/{run['id']}/metrics/keys").json()["keys"]}
        assert keys == {
            "charts/episodic_return",
            "charts/episodic_length",
            "losses/qf1_loss",
            "charts/debug/a",
            "charts/debug/b",
        }
        lengths = client.get_series(run["id"], "charts/episodic_length")["buckets"]
        assert lengths["step"] == [199, 399, 599]
        assert lengths["last"] == [200.0, 200.0, 200.0]
        losses = client.get_series(run["id"], "losses/qf1_loss")["buckets"]
        assert losses["step"] == [0, 100, 200, 300, 400, 500]
        assert abs(losses["last"][1] - 1 / 101) < 1e-7
