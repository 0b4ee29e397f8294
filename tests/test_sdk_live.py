"""The SDK against a real server process: a round trip of thousands of points, and a server outage (5 s; 30 s slow)."""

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
from canary.errors import ServerError

# The fault test is specified with a 30 s outage: back-off delays then grow to 16 s. The default run stops the
# server for 5 s (the same spool-and-replay path, with delays up to 4 s); `make test-slow` runs the 30 s one.
OUTAGE_S = 30.0
SHORT_OUTAGE_S = 5.0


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


def points_stored(client: CanaryClient, run_id: int, key: str) -> int:
    """How many points of one series the server holds (0 while it has none)."""
    try:
        return int(client.get_series(run_id, key, max_points=2)["points"])
    except ServerError as exc:  # a 404 until the key's first point arrives
        if exc.status == 404:
            return 0
        raise


def wait_until(condition: Any, what: str, *, polls: int = 1200) -> None:
    """Poll `condition` every 0.1 s; fail after `polls` tries, naming what never happened."""
    for _ in range(polls):
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"never happened: {what}")


@pytest.mark.parametrize(
    "outage_s",
    [pytest.param(SHORT_OUTAGE_S, id="5s"), pytest.param(OUTAGE_S, id="30s", marks=pytest.mark.slow)],
)
def test_server_stopped_mid_run_loses_no_point(live_server: Any, tmp_path: Path, outage_s: float) -> None:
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
    watcher = CanaryClient(live_server.url, live_server.token)
    try:
        assert child.stdout is not None
        run_id = int(child.stdout.readline())
        # Some points delivered before the outage.
        wait_until(lambda: points_stored(watcher, run_id, "a") > 0, "a first delivered point")
        live_server.stop()
        time.sleep(outage_s)  # the outage itself: the scenario, not a wait for something
        spooled = list(spool_dir.glob(f"run-{run_id}-*.spool"))
        assert spooled, "the logger kept its undelivered points on disk during the outage"
        live_server.start()
        time.sleep(1.5)  # and some logged after it
        # Over a thousand steps reached the server (the spool replayed), however slowly a busy machine logs.
        wait_until(lambda: points_stored(watcher, run_id, "a") > 1000, "over 1,000 points stored")
        stop_file.touch()
        out, err = child.communicate(timeout=150)
    finally:
        watcher.close()
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 0, err.decode()[-2000:]
    last = int(out.split()[-1])
    assert last > 1000  # it kept logging throughout (~ 200 steps/s)

    with CanaryClient(live_server.url, live_server.token) as client:
        for key, scale in (("a", 1.0), ("b", -1.0), ("c", 0.5), ("d", None)):
            points = series_points(client, run_id, key)
            steps = [s for s, _ in points]
            assert steps == list(range(last)), f"{key}: {len(steps)} points for {last} steps"
            if scale is not None:
                assert all(v == s * scale for s, v in points)
        assert client.get_run(run_id)["status"] == "succeeded"
    assert not list(spool_dir.glob("*.spool"))  # replayed and removed
