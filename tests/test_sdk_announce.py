"""The SDK says where to look: `canary.init`, the SB3 callback and the TensorBoard drop-in name the run and its
dashboard URL on stderr once, and say nothing when asked to be quiet."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest

import canary
from canary.integrations.tensorboard import SummaryWriter


def fake_server() -> httpx.MockTransport:
    """A server that creates run 7 and takes every batch and finish."""

    def handler(request: httpx.Request) -> httpx.Response:
        if request.method == "POST" and request.url.path == "/api/runs":
            return httpx.Response(201, json={"id": 7})
        if request.url.path.endswith("/metrics"):
            return httpx.Response(200, json={"accepted": 1})
        return httpx.Response(200, json={"id": 7, "config": {}})

    return httpx.MockTransport(handler)


def announced(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("canary:") and "run" in line]


@pytest.fixture(autouse=True)
def not_quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CANARY_QUIET", raising=False)


def test_init_names_the_run_and_its_page_once(capsys: Any, tmp_path: Path) -> None:
    run = canary.init(
        "p",
        name="sac-1",
        server="http://canary.test:8000/",
        token="t",
        transport=fake_server(),
        spool_dir=tmp_path,
    )
    for step in range(50):
        run.log({"loss": 1.0 / (step + 1)}, step=step)
    run.finish()
    lines = announced(capsys.readouterr().err)
    assert len(lines) == 1, lines
    assert "run 7 (sac-1)" in lines[0]
    assert "http://canary.test:8000/runs/7" in lines[0]
    assert "CANARY_QUIET=1" in lines[0]  # how to hide it, said where it shows


def test_quiet_or_canary_quiet_says_nothing(
    capsys: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    canary.init(
        "p", server="http://canary.test", transport=fake_server(), spool_dir=tmp_path, quiet=True
    ).finish()
    assert announced(capsys.readouterr().err) == []
    monkeypatch.setenv("CANARY_QUIET", "1")
    canary.init("p", server="http://canary.test", transport=fake_server(), spool_dir=tmp_path).finish()
    assert announced(capsys.readouterr().err) == []
    # quiet=False speaks even where the environment says to be quiet.
    canary.init(
        "p", server="http://canary.test", transport=fake_server(), spool_dir=tmp_path, quiet=False
    ).finish()
    assert len(announced(capsys.readouterr().err)) == 1


def test_an_attached_or_disabled_run_is_not_announced(capsys: Any, tmp_path: Path) -> None:
    # A worker's training child attaches to the job's run: the one who submitted it was told already.
    canary.init(
        "p", server="http://canary.test", run_id=7, transport=fake_server(), spool_dir=tmp_path
    ).close()
    canary.init("p", mode="disabled").finish()
    assert announced(capsys.readouterr().err) == []


def test_an_offline_run_says_where_its_log_is_and_how_to_upload_it(capsys: Any, tmp_path: Path) -> None:
    run = canary.init("p", mode="offline", spool_dir=tmp_path)
    run.log({"x": 1.0})
    run.finish()
    (line,) = announced(capsys.readouterr().err)
    assert str(run.path) in line
    assert f"canary sync {run.path}" in line


def test_the_tensorboard_drop_in_announces_its_run_once(
    live_server: Any, capsys: Any, tmp_path: Path
) -> None:
    writer = SummaryWriter(
        str(tmp_path / "runs" / "cleanrl-1"),
        tensorboard=False,
        server=live_server.url,
        token=live_server.token,
    )
    for step in range(20):
        writer.add_scalar("charts/episodic_return", -100.0 + step, step)
    writer.close()
    assert writer.run is not None
    lines = announced(capsys.readouterr().err)
    assert len(lines) == 1, lines
    assert f"{live_server.url}/runs/{writer.run.id}" in lines[0]
    quiet = SummaryWriter(tensorboard=False, server=live_server.url, token=live_server.token, quiet=True)
    quiet.add_scalar("charts/episodic_return", 1.0, 0)
    quiet.close()
    assert announced(capsys.readouterr().err) == []


def test_the_sb3_callback_announces_its_run_once(live_server: Any, capsys: Any) -> None:
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from canary.integrations.sb3 import CanaryCallback

    torch.set_num_threads(1)
    model = sb3.PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, n_epochs=1, seed=1, device="cpu")
    callback = CanaryCallback(project="sb3-announce", server=live_server.url, token=live_server.token)
    model.learn(total_timesteps=128, callback=callback)
    assert callback.run is not None
    lines = announced(capsys.readouterr().err)
    assert len(lines) == 1, lines
    assert f"{live_server.url}/runs/{callback.run.id}" in lines[0]
    quiet = CanaryCallback(
        project="sb3-announce", server=live_server.url, token=live_server.token, quiet=True
    )
    model.learn(total_timesteps=64, callback=quiet)
    assert announced(capsys.readouterr().err) == []
