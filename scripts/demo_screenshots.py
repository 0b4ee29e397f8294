"""Run a real demo (SAC vs PPO on Pendulum-v1, 3 seeds each) and screenshot the Runs, Run and Compare pages.

    .venv/bin/python scripts/demo_screenshots.py [--out docs/screenshots] [--workers 2]

Starts `canary up` on a free loopback port with a fresh data directory, submits both configs through the
CLI, waits for every job to end, then drives Debian's headless Chromium (via playwright) over the pages.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
# The headless-browser settings live with the tests, not in an installed package.
sys.path.insert(0, str(ROOT))

from tests.headless import CHROMIUM, LAUNCH_ARGS  # noqa: E402


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_health(url: str, timeout: float = 120) -> None:
    """Poll /api/health until the server answers."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.5)
    raise SystemExit(f"the server at {url} did not come up within {timeout:.0f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", default="1,2,3")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    canary = str(Path(sys.executable).with_name("canary"))
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    data = tempfile.mkdtemp(prefix="canary-demo-")
    token = "demo-token"
    env = {**os.environ, "CANARY_TOKEN": token, "CANARY_SERVER": url}
    up = subprocess.Popen(
        [canary, "up", "--port", str(port), "--workers", str(args.workers), "--data", data],
        env=env,
        start_new_session=True,
    )
    try:
        wait_health(url)
        for config in ("configs/pendulum_sac.yaml", "configs/pendulum_ppo.yaml"):
            subprocess.run(
                [canary, "submit", str(ROOT / config), "--seeds", args.seeds, "--group", "demo", "--json"],
                env=env,
                check=True,
                stdout=subprocess.DEVNULL,
            )
        started = time.monotonic()
        while True:
            jobs = httpx.get(f"{url}/api/jobs", params={"limit": 100}, timeout=10).json()["jobs"]
            if all(j["status"] in ("succeeded", "failed", "cancelled") for j in jobs):
                break
            time.sleep(5)
        print(f"demo trained {len(jobs)} runs in {time.monotonic() - started:.0f} s", flush=True)
        runs = httpx.get(f"{url}/api/runs", params={"limit": 100}, timeout=10).json()["runs"]
        run_ids = ",".join(str(r["id"]) for r in runs)
        sac_run = next(r["id"] for r in runs if r.get("algo") == "sac")

        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"{url}/")
            page.wait_for_selector("table tbody tr")
            page.screenshot(path=str(out / "runs.png"), full_page=True)
            page.goto(f"{url}/runs/{sac_run}")
            page.wait_for_selector(".main-svg")
            page.wait_for_timeout(1500)
            page.screenshot(path=str(out / "run.png"), full_page=True)
            page.goto(
                f"{url}/compare?run_ids={run_ids}&group_by=algo&metric=eval/return&x=train_time&threshold=-200"
            )
            page.wait_for_selector("#compare-chart .main-svg")
            page.wait_for_timeout(1500)
            page.screenshot(path=str(out / "compare.png"), full_page=True)
            browser.close()
        print(f"screenshots in {out}")
        return 0
    finally:
        os.killpg(up.pid, signal.SIGINT)
        try:
            up.wait(timeout=180)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main())
