"""The SDK against a real server process: a round trip of thousands of points, and a 30 s server outage."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

import canary
from canary.client import CanaryClient

OUTAGE_S = 30.0  # the figure the fault test is specified with


def series_points(client: CanaryClient, run_id: int, key: str) -> list[tuple[int, float]]:
    """Every (step, value) of one series, as the server returns it without downsampling."""
    answer: dict[str, Any] = client.get_series(run_id, key)
    # Without max_points every bucket holds one point, so its `last` is that point's value.
    buckets = answer["buckets"]
    steps, values = buckets["step"], buckets["last"]
    assert not answer["downsampled"]
    assert set(buckets["count"]) <= {1}
    assert answer["points"] == len(steps)
    return list(zip(steps, values, strict=True))


def test_thousands_of_points_round_trip(live_server: Any, tmp_path: Path) -> None:
    run = canary.init(
        "sdk-live",
        name="round-trip",
        config={"algo": "sac"},
        server=live_server.url,
        token=live_server.token,
        spool_dir=tmp_path / "spool",
    )
    for step in range(1500):
        run.log(
            {
                "losses/qf_loss": 1.0 / (step + 1),
                "eval/return": float(step),
                "losses/alpha": math.nan if step == 700 else 0.2,
            },
            step=step,
        )
    run.finish(status="succeeded", summary={"eval/return": 1499.0})
    assert run.id is not None

    with CanaryClient(live_server.url, live_server.token) as client:
        returns = series_points(client, run.id, "eval/return")
        assert returns == [(s, float(s)) for s in range(1500)]
        qf = series_points(client, run.id, "losses/qf_loss")
        assert [s for s, _ in qf] == list(range(1500))
        assert qf[9][1] == pytest.approx(0.1)
        alpha = dict(series_points(client, run.id, "losses/alpha"))
        assert math.isnan(alpha[700])
        assert alpha[699] == 0.2
        info = client.get_run(run.id)
        assert info["status"] == "succeeded"
    assert not list((tmp_path / "spool").glob("*"))  # nothing was left behind


LOGGER = textwrap.dedent(
    """
    import os, sys, time
    import canary

    stop_file = sys.argv[1]
    run = canary.init("sdk-live", name="outage", flush_interval=0.2)
    print(run.id, flush=True)
    step = 0
    while not os.path.exists(stop_file):
        run.log({"a": step, "b": -step, "c": step * 0.5, "d": 1.0}, step=step)
        step += 1
        time.sleep(0.005)
    run.finish(status="succeeded", timeout=120)
    print(step, flush=True)
    """
)


def test_server_stopped_30s_mid_run_loses_no_point(live_server: Any, tmp_path: Path) -> None:
    spool_dir = tmp_path / "spool"
    stop_file = tmp_path / "stop"
    env = {
        **os.environ,
        "CANARY_SERVER": live_server.url,
        "CANARY_TOKEN": live_server.token,
        "CANARY_SPOOL_DIR": str(spool_dir),
    }
    child = subprocess.Popen(
        [sys.executable, "-c", LOGGER, str(stop_file)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert child.stdout is not None
        run_id = int(child.stdout.readline())
        time.sleep(1.5)  # some points delivered before the outage
        live_server.stop()
        time.sleep(OUTAGE_S)
        spooled = list(spool_dir.glob(f"run-{run_id}-*.spool"))
        assert spooled, "the logger kept its undelivered points on disk during the outage"
        live_server.start()
        time.sleep(1.5)  # and some logged after it
        stop_file.touch()
        out, err = child.communicate(timeout=150)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 0, err.decode()[-2000:]
    last = int(out.split()[-1])
    assert last > 1000  # it kept logging throughout (~ 200 steps/s for ~ 33 s)

    with CanaryClient(live_server.url, live_server.token) as client:
        for key, scale in (("a", 1.0), ("b", -1.0), ("c", 0.5), ("d", None)):
            points = series_points(client, run_id, key)
            steps = [s for s, _ in points]
            assert steps == list(range(last)), f"{key}: {len(steps)} points for {last} steps"
            if scale is not None:
                assert all(v == s * scale for s, v in points)
        assert client.get_run(run_id)["status"] == "succeeded"
    assert not list(spool_dir.glob("*.spool"))  # replayed and removed
