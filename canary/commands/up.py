"""`canary up`: the server and N local workers on the embedded default, until Ctrl-C or SIGTERM.

The server and the workers run in their own sessions, so a Ctrl-C in the terminal reaches only this
process, which then stops them in order: workers first (each checkpoints and releases its job while the
server can still hear it), then the server. They also get SIGTERM if this process dies. A worker that exits
on its own is started again (its job, if it held one, comes back to the queue when its lease runs out), after
a back-off that doubles while it keeps dying quickly; after RESTART_GIVE_UP quick deaths in a row it is left
down, and said so.

While it runs it records its URL and data directory (canary/commands/up_state.py), so `canary token`,
`canary submit` and the rest, run from anywhere by the same user, find this server without flags.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

import httpx

from canary.commands.server import check_port_free
from canary.commands.token import data_dir, read_token
from canary.commands.up_state import UpState, clear_state, write_state
from canary.errors import CanaryError
from canary.lifetime import new_session_dying_with_parent

HEALTH_TIMEOUT_SECONDS = 120.0
WORKER_STOP_SECONDS = 150.0  # a worker waits up to 120 s for its child's final checkpoint
SERVER_STOP_SECONDS = 15.0
RESTART_FIRST_DELAY = 1.0  # seconds before a dead worker is started again; doubles per quick death
RESTART_MAX_DELAY = 60.0
QUICK_DEATH_SECONDS = 60.0  # a worker that lived longer than this starts the back-off afresh
RESTART_GIVE_UP = 5  # quick deaths in a row after which a worker is left down


def _spawn(argv: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(argv, env=env, preexec_fn=new_session_dying_with_parent)


def wait_for_health(url: str, server: subprocess.Popen[bytes], timeout: float) -> None:
    """Poll GET /api/health until it answers 200; raise if the server exits or time runs out."""
    deadline = time.monotonic() + timeout
    with httpx.Client(timeout=2.0) as http:
        while True:
            if server.poll() is not None:
                raise CanaryError(
                    f"the server exited with code {server.returncode} before it was ready (see above)"
                )
            try:
                if http.get(f"{url}/api/health").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() >= deadline:
                raise CanaryError(f"the server did not answer {url}/api/health within {timeout:.0f} s")
            time.sleep(0.2)


def _stop(processes: list[subprocess.Popen[bytes]], sig: int, timeout: float) -> None:
    """Send `sig` to each live process and wait for all, killing whichever outlives `timeout`."""
    for proc in processes:
        if proc.poll() is None:
            proc.send_signal(sig)
    deadline = time.monotonic() + timeout
    for proc in processes:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run(args: argparse.Namespace) -> int:
    host = args.host or "127.0.0.1"
    if args.workers < 0:
        raise CanaryError(f"--workers must be 0 or more, got {args.workers}")
    directory: Path = data_dir(args.data)
    check_port_free(host, args.port)
    directory.mkdir(parents=True, exist_ok=True)

    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    url = f"http://{shown}:{args.port}"
    env = dict(os.environ)
    server = _spawn(
        [sys.executable, "-m", "server", "--host", host, "--port", str(args.port), "--data", str(directory)],
        env,
    )
    workers: list[subprocess.Popen[bytes]] = []
    stopping = {"count": 0}
    state = UpState(url=url, data_dir=directory.resolve(), pid=os.getpid())

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopping["count"] += 1
        if stopping["count"] > 1:
            # A second Ctrl-C: workers skip the final checkpoint (their jobs still go back to the queue).
            for proc in workers:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            wait_for_health(url, server, HEALTH_TIMEOUT_SECONDS)
        except CanaryError:
            _stop([server], signal.SIGTERM, SERVER_STOP_SECONDS)
            raise
        token = os.environ.get("CANARY_TOKEN") or read_token(directory)
        if token is None:
            raise CanaryError(f"the server started but left no token in {directory}")
        worker_env = {
            **env,
            "CANARY_TOKEN": token,
            "CANARY_SPOOL_DIR": str(directory / "spool"),
        }

        def start_worker(i: int) -> subprocess.Popen[bytes]:
            # The worker program itself (what `canary worker` runs), as a process: the CLI never imports it.
            argv = [sys.executable, "-m", "workers", "--server", url, "--name", f"local-{i + 1}"]
            return _spawn(argv, worker_env)

        started = [time.monotonic()] * args.workers
        quick_deaths = [0] * args.workers
        restart_at: dict[int, float] = {}  # worker index -> when to start it again
        for i in range(args.workers):
            workers.append(start_worker(i))
        for problem in write_state(state):
            print(f"canary up: {problem}", file=sys.stderr)
        print(f"Canary is up: {args.workers} worker(s), data in {directory}")
        print(f"  dashboard  {url}/")
        print(f"  API token  {token}")
        print("Submit runs with `canary submit CONFIG.yaml`; Ctrl-C stops everything.", flush=True)

        given_up: set[int] = set()
        while stopping["count"] == 0:
            if server.poll() is not None:
                print(
                    f"canary up: the server exited with code {server.returncode}; stopping", file=sys.stderr
                )
                _stop(workers, signal.SIGTERM, WORKER_STOP_SECONDS)
                return 1
            now = time.monotonic()
            for i, proc in enumerate(workers):
                if i in given_up:
                    continue
                if i in restart_at:
                    if now >= restart_at[i]:
                        del restart_at[i]
                        workers[i], started[i] = start_worker(i), now
                        print(f"canary up: worker local-{i + 1} started again", file=sys.stderr)
                    continue
                if proc.poll() is None:
                    continue
                quick_deaths[i] = quick_deaths[i] + 1 if now - started[i] < QUICK_DEATH_SECONDS else 1
                if quick_deaths[i] >= RESTART_GIVE_UP:
                    given_up.add(i)
                    print(
                        f"canary up: worker local-{i + 1} exited with code {proc.returncode}, the "
                        f"{quick_deaths[i]}th time in a row within {QUICK_DEATH_SECONDS:.0f} s of starting; "
                        "leaving it down (its output above says why)",
                        file=sys.stderr,
                    )
                    continue
                delay = min(RESTART_MAX_DELAY, RESTART_FIRST_DELAY * 2 ** (quick_deaths[i] - 1))
                restart_at[i] = now + delay
                print(
                    f"canary up: worker local-{i + 1} exited with code {proc.returncode}; "
                    f"starting it again in {delay:.0f} s",
                    file=sys.stderr,
                )
            time.sleep(0.5)
        print("stopping: workers checkpoint and release their jobs, then the server stops", file=sys.stderr)
        _stop(workers, signal.SIGTERM, WORKER_STOP_SECONDS)
        _stop([server], signal.SIGTERM, SERVER_STOP_SECONDS)
        return 0
    finally:
        clear_state(state)
        for sig, old in previous.items():
            signal.signal(sig, old)
        # Whatever path got us here, nothing we started outlives us.
        _stop([*workers, server], signal.SIGTERM, SERVER_STOP_SECONDS)
