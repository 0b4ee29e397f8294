"""A real Canary server (`python -m server`) on a free loopback port, started and stopped for a benchmark.

The benchmarks run as `python bench/X.py`, so Python puts this folder on sys.path and they `import servers`.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until_up(url: str, process: subprocess.Popen[bytes], timeout: float = 120.0) -> None:
    """Poll a URL until it answers 200, or fail if the process dies or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"server exited with {process.returncode} before answering {url}")
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer within {timeout} s")


def stop(process: subprocess.Popen[bytes]) -> None:
    """Terminate a server we started, and make sure it is gone."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=15)


def start_server(
    data_dir: Path,
    *,
    token: str,
    env: Mapping[str, str] | None = None,
    log: Path | None = None,
    timeout: float = 120.0,
) -> tuple[subprocess.Popen[bytes], str]:
    """Start a server on `data_dir` that enforces `token`; returns it and its URL once /api/health answers.

    `env` adds to the environment (e.g. CANARY_DATABASE_URL); the server's output goes to `log`, or nowhere.
    """
    port = free_port()
    out = log.open("wb") if log is not None else None
    process = subprocess.Popen(
        [sys.executable, "-m", "server", "--port", str(port), "--data", str(data_dir)],
        cwd=ROOT,
        env={**os.environ, "CANARY_TOKEN": token, **(env or {})},
        stdout=out if out is not None else subprocess.DEVNULL,
        stderr=subprocess.STDOUT if out is not None else subprocess.DEVNULL,
    )
    if out is not None:
        out.close()
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(f"{url}/api/health", process, timeout)
    except BaseException:
        stop(process)
        raise
    return process, url


def start_workers(url: str, count: int, logs: Path, *, token: str) -> list[subprocess.Popen[bytes]]:
    """`count` `canary worker` processes on `url`, one torch thread each, polling every 0.2 s; each one's
    output goes to logs/worker-<i>.log and their metric spool under logs/spool."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CANARY_QUIET": "1", "CANARY_SPOOL_DIR": str(logs / "spool")}
    workers = []
    for i in range(count):
        out = (logs / f"worker-{i}.log").open("wb")
        argv = [
            sys.executable,
            "-m",
            "canary.cli",
            "worker",
            "--server",
            url,
            "--token",
            token,
            "--poll",
            "0.2",
        ]
        workers.append(subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT))
        out.close()
    return workers


def stop_workers(workers: list[subprocess.Popen[bytes]]) -> None:
    """Terminate the workers start_workers started, and make sure they are gone."""
    for worker in workers:
        worker.terminate()
    for worker in workers:
        try:
            worker.wait(timeout=30)
        except subprocess.TimeoutExpired:
            worker.kill()
