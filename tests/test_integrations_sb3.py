"""Stable-Baselines3 → Canary: a real SAC run on Pendulum logs SB3's series; its TensorBoard log imports the same."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from canary.cli import main as canary_main
from canary.client import CanaryClient
from canary.integrations.sb3 import CanaryCallback, scalar_value

pytest.importorskip("stable_baselines3")
from stable_baselines3 import SAC

SB3_KEYS = {
    "train/actor_loss",
    "train/critic_loss",
    "train/ent_coef",
    "train/ent_coef_loss",
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "time/fps",
}


def _sac(tb_dir: Path | None, **kwargs: Any) -> SAC:
    torch.set_num_threads(1)
    return SAC(
        "MlpPolicy",
        kwargs.pop("env", "Pendulum-v1"),
        learning_starts=kwargs.pop("learning_starts", 200),
        batch_size=64,
        buffer_size=10_000,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
        tensorboard_log=str(tb_dir) if tb_dir else None,
        device="cpu",
        verbose=0,
        **kwargs,
    )


def _series(client: CanaryClient, run_id: int, key: str) -> tuple[list[int], np.ndarray]:
    columns = client.get_series(run_id, key)["buckets"]
    return columns["step"], np.asarray(columns["last"], dtype=np.float64)


def test_scalar_value_takes_numbers_only() -> None:
    assert scalar_value(3) == 3.0
    assert scalar_value(np.float32(0.5)) == 0.5
    assert scalar_value(np.array(2.0)) == 2.0
    assert scalar_value(True) == 1.0
    assert scalar_value("text") is None
    assert scalar_value(np.zeros(3)) is None


def test_sac_run_logs_sb3_series_and_its_tensorboard_import_matches(
    module_live_server: Any, tmp_path: Path
) -> None:
    # The module's shared server: this test reads back only its own run and the "tb-import" group.
    live_server = module_live_server
    tb_dir = tmp_path / "tb"
    model = _sac(tb_dir)
    callback = CanaryCallback(
        project="sb3-test", name="sac-pendulum", server=live_server.url, token=live_server.token
    )
    model.learn(total_timesteps=1600, callback=callback, log_interval=2)
    assert callback.run is not None
    assert callback.run.finished
    run_id = callback.run.id
    assert run_id is not None

    with CanaryClient(live_server.url, live_server.token) as client:
        run = client.get_run(run_id)
        assert run["config"]["algo"] == "sac"
        assert run["config"]["env"]["id"] == "Pendulum-v1"
        assert run["config"]["sac"]["batch_size"] == 64
        live_keys = {
            k["key"] for k in client.request("GET", f"/api/runs/{run_id}/metrics/keys").json()["keys"]
        }
        assert live_keys >= SB3_KEYS
        assert {"episode/return", "episode/length"} <= live_keys
        steps, returns = _series(client, run_id, "episode/return")
        assert steps == [200 * i for i in range(1, 9)]  # one point per finished 200-step episode
        assert np.all(returns < 0)
        assert _series(client, run_id, "rollout/ep_rew_mean")[0] == [400, 800, 1200, 1600]

        # The same training's TensorBoard log, imported, gives the same series.
        code = canary_main(
            [
                "import",
                str(tb_dir),
                "--group",
                "tb-import",
                "--server",
                live_server.url,
                "--token",
                live_server.token,
            ]
        )
        assert code == 0
        imported = client.list_runs(group="tb-import")
        assert len(imported) == 1
        imported_id = imported[0]["id"]
        tb_keys = {
            k["key"] for k in client.request("GET", f"/api/runs/{imported_id}/metrics/keys").json()["keys"]
        }
        assert SB3_KEYS - {"time/fps"} <= tb_keys  # SB3 keeps time/fps out of TensorBoard
        assert tb_keys <= live_keys
        for key in sorted(tb_keys):
            live_steps, live_values = _series(client, run_id, key)
            tb_steps, tb_values = _series(client, imported_id, key)
            assert tb_steps == live_steps, key
            # TensorBoard stores float32
            np.testing.assert_allclose(tb_values, live_values, rtol=1e-6, atol=1e-30, err_msg=key)


class _FakeAlerts:
    """Answers the callback's alert polls: nothing for the first `quiet` polls, then one critical alert."""

    def __init__(self, quiet: int, real: CanaryClient) -> None:
        self.quiet = quiet
        self.polls = 0
        self.real = real

    def get_run(self, run_id: int) -> dict[str, Any]:
        return self.real.get_run(run_id)

    def list_alerts(self, run_id: int) -> list[dict[str, Any]]:
        self.polls += 1
        if self.polls <= self.quiet:
            return []
        return [
            {"signature": "throughput_drop", "severity": "critical", "onset_step": 1},
            {"signature": "q_divergence", "severity": "critical", "onset_step": 50},
        ]

    def close(self) -> None:
        self.real.close()


class _RewardBlowup(gym.Wrapper):  # type: ignore[type-arg]
    """Multiplies rewards by 1e9 after `after` steps: the critic's targets explode, a Q-divergence collapse."""

    def __init__(self, env: gym.Env, after: int) -> None:  # type: ignore[type-arg]
        super().__init__(env)
        self.after = after
        self.t = 0

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return obs, reward * 1e9 if self.t > self.after else reward, terminated, truncated, info


def test_collapse_policy_and_a_collapsing_run(module_live_server: Any, tmp_path: Path, capsys: Any) -> None:
    import canary

    # The module's shared server: this test reads back only the runs it started.
    live_server = module_live_server

    # on_collapse=stop from the callback's argument: the 21st poll sees a learning alert and learn() ends there.
    model = _sac(None, learning_starts=10_000)  # no gradient steps: only the callback's behaviour matters
    callback = CanaryCallback(
        project="sb3-test",
        server=live_server.url,
        token=live_server.token,
        on_collapse="stop",
        poll_every_s=0,
    )
    fake = _FakeAlerts(quiet=20, real=CanaryClient(live_server.url, live_server.token))
    callback._client = fake  # type: ignore[assignment]
    model.learn(total_timesteps=5000, callback=callback)
    assert callback.stopped_by is not None
    assert callback.stopped_by["signature"] == "q_divergence"
    assert model.num_timesteps == 21  # the throughput alert alone never stops it
    assert callback.run is not None
    assert callback.run.finished
    with CanaryClient(live_server.url, live_server.token) as client:
        stopped = client.get_run(callback.run.id)
    assert stopped["config"]["collapse"]["on_collapse"] == "stop"
    assert stopped["summary"]["stopped_by_alert"] == "q_divergence"
    assert stopped["status"] == "stopped"  # cut short by its policy, not succeeded
    assert stopped["summary"]["stop_reason"] == "collapse policy: q_divergence; stopping"

    # on_collapse=notify from the run's own config: no polling, training runs to its end.
    run = canary.init(
        "sb3-test",
        config={"collapse": {"on_collapse": "notify"}},
        server=live_server.url,
        token=live_server.token,
    )
    model = _sac(None, learning_starts=10_000)
    callback = CanaryCallback(run=run, server=live_server.url, token=live_server.token, poll_every_s=0)
    fake = _FakeAlerts(quiet=0, real=CanaryClient(live_server.url, live_server.token))
    callback._client = fake  # type: ignore[assignment]
    model.learn(total_timesteps=300, callback=callback)
    assert model.num_timesteps == 300
    assert fake.polls == 0
    assert not run.finished  # a run the script started is the script's to finish
    run.finish()

    # A real run made to collapse: 20-step episodes (so SB3 dumps often), rewards blown up after step 300.
    tb_dir = tmp_path / "tb"
    model = _sac(
        tb_dir, env=_RewardBlowup(gym.make("Pendulum-v1", max_episode_steps=20), 300), learning_starts=100
    )
    callback = CanaryCallback(
        project="sb3-test",
        server=live_server.url,
        token=live_server.token,
        on_collapse="stop",
        poll_every_s=0,
    )
    model.learn(total_timesteps=800, callback=callback, log_interval=1)
    assert callback.run is not None
    assert callback.run.id is not None
    with CanaryClient(live_server.url, live_server.token) as client:
        live_alerts = client.list_alerts(callback.run.id)
    # The server ran the detectors on the live run's points as they arrived: the collapse raised its alert.
    assert any(a["signature"] == "q_divergence" for a in live_alerts), live_alerts
    acted_on = [a for a in live_alerts if a["severity"] == "critical" and not a.get("infrastructure")]
    if acted_on:  # the callback stops only on critical learning alerts
        assert callback.stopped_by is not None
        assert model.num_timesteps < 800
    capsys.readouterr()
    code = canary_main(
        [
            "import",
            str(tb_dir),
            "--group",
            "collapsed",
            "--server",
            live_server.url,
            "--token",
            live_server.token,
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert "q_divergence in train/critic_loss" in out
