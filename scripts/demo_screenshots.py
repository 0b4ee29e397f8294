"""Run a real demo (SAC vs PPO on Pendulum-v1, 3 seeds each) and screenshot the Runs, Run and Compare pages.

    .venv/bin/python scripts/demo_screenshots.py [--out docs/screenshots] [--workers 2]
    .venv/bin/python scripts/demo_screenshots.py --server http://127.0.0.1:8000   # after the quickstart
    .venv/bin/python scripts/demo_screenshots.py --server URL --sweep 1          # one sweep's page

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


TERMINAL = ("succeeded", "stopped", "failed", "cancelled")


def run_demo(url: str, env: dict[str, str], canary: str, seeds: str) -> None:
    """Queue the README's quickstart (SAC and PPO on Pendulum-v1, group demo) and wait for every job to end."""
    for config in ("configs/pendulum_sac.yaml", "configs/pendulum_ppo.yaml"):
        subprocess.run(
            [canary, "submit", str(ROOT / config), "--seeds", seeds, "--group", "demo", "--json"],
            env=env,
            check=True,
            stdout=subprocess.DEVNULL,
        )
    started = time.monotonic()
    while True:
        jobs = httpx.get(f"{url}/api/jobs", params={"limit": 100}, timeout=10).json()["jobs"]
        if all(j["status"] in TERMINAL for j in jobs):
            break
        time.sleep(5)
    print(f"demo trained {len(jobs)} runs in {time.monotonic() - started:.0f} s", flush=True)


def screenshot(url: str, out: Path, threshold: float) -> None:
    """Runs, one SAC run's page, and Compare opened on the group `demo` with its defaults plus a threshold."""
    from playwright.sync_api import sync_playwright

    runs = httpx.get(f"{url}/api/runs", params={"group": "demo", "limit": 100}, timeout=10).json()["runs"]
    if not runs:
        raise SystemExit(f"no runs in group demo at {url}: run the quickstart first, or leave out --server")
    sac_run = next(r["id"] for r in runs if r.get("algo") == "sac")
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
        # the link `canary submit --group demo` prints, on training wall time, with the threshold the README quotes
        page.goto(f"{url}/compare?group=demo&x=train_time&threshold={threshold:g}")
        page.wait_for_selector("#compare-chart .main-svg")
        page.wait_for_timeout(1500)
        page.screenshot(path=str(out / "compare.png"), full_page=True)
        browser.close()
    print(f"screenshots in {out}")


def sweep_screenshot(url: str, sweep_id: int, out: Path) -> None:
    """One sweep's page (its trials table, parallel coordinates, effects and importance) as sweep.png."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"{url}/sweeps/{sweep_id}")
        page.wait_for_selector(".main-svg")
        page.wait_for_timeout(1500)
        page.screenshot(path=str(out / "sweep.png"), full_page=True)
        browser.close()
    print(f"screenshot in {out / 'sweep.png'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--threshold", type=float, default=-200.0)
    parser.add_argument(
        "--server",
        help="screenshot a server that already ran the quickstart (its group demo) instead of starting one",
    )
    parser.add_argument(
        "--sweep", type=int, help="with --server: screenshot this sweep's page instead (sweep.png)"
    )
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.sweep is not None:
        if not args.server:
            parser.error("--sweep needs --server (the server that ran the sweep)")
        sweep_screenshot(args.server.rstrip("/"), args.sweep, out)
        return 0
    if args.server:
        screenshot(args.server.rstrip("/"), out, args.threshold)
        return 0
    canary = str(Path(sys.executable).with_name("canary"))
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    data = tempfile.mkdtemp(prefix="canary-demo-")
    env = {**os.environ, "CANARY_TOKEN": "demo-token", "CANARY_SERVER": url}
    up = subprocess.Popen(
        [canary, "up", "--port", str(port), "--workers", str(args.workers), "--data", data],
        env=env,
        start_new_session=True,
    )
    try:
        wait_health(url)
        run_demo(url, env, canary, args.seeds)
        screenshot(url, out, args.threshold)
        return 0
    finally:
        os.killpg(up.pid, signal.SIGINT)
        try:
            up.wait(timeout=180)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main())
