"""A run's artifacts on disk: the recordings list, safe file lookup, and local Rerun web viewers.

Files are only ever served from inside the run's artifact directory: a requested path is resolved (symlinks
too) and refused unless it stays inside. A viewer is `rerun --serve-web` on 127.0.0.1 for one file:

- started only by an authorized POST (a page on another site cannot make a GET spend a core on it),
- reused while it lives; stopped once nobody has opened it for `idle_s` (an idle viewer still burns CPU),
- at most `max_viewers` at once: a new file replaces the least recently opened viewer only once that one
  has been idle `replace_after_s`; before that the request is answered 429, so alternating requests never
  kill and restart viewers,
- and it dies with the server: stopped at shutdown, and on Linux its parent-death signal (PR_SET_PDEATHSIG,
  set by the long-lived thread that starts every viewer) ends it when the server is killed outright.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import importlib.util
import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from server.errors import InvalidInputError, NotFoundError, ServiceError
from server.services.workers import run_artifact_dir

log = logging.getLogger("canary.server")

RECORDINGS = "recordings"
LOOPBACK = "127.0.0.1"


_PR_SET_PDEATHSIG = 1


class ViewerUnavailable(ServiceError):
    """The Rerun viewer cannot be started here (rerun-sdk missing, or it did not come up)."""

    status_code = 503


class ViewersBusy(ServiceError):
    """Every viewer slot holds a viewer opened too recently to be replaced; try again later."""

    status_code = 429

    def __init__(self, message: str, *, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def recordings_dir(artifact_root: Path, run_id: int) -> Path:
    """Where a run's evaluation recordings (.rrd) are written."""
    return run_artifact_dir(artifact_root, run_id) / RECORDINGS


def list_recordings(artifact_root: Path, *, run_id: int) -> list[dict[str, Any]]:
    """The run's .rrd files, oldest step first, each with its size, time and the recorder's notes (if any)."""
    directory = recordings_dir(artifact_root, run_id)
    if not directory.is_dir():
        return []
    out = []
    for path in sorted(directory.glob("*.rrd")):
        if not path.is_file():
            continue
        stat = path.stat()
        meta: dict[str, Any] = {}
        sidecar = path.with_suffix(".json")
        if sidecar.is_file():
            try:
                loaded = json.loads(sidecar.read_text(encoding="utf-8"))
                meta = loaded if isinstance(loaded, dict) else {}
            except (OSError, ValueError):
                meta = {}
        out.append(
            {
                "name": path.name,
                "path": f"{RECORDINGS}/{path.name}",
                "bytes": stat.st_size,
                "modified": stat.st_mtime,
                "step": meta.get("step"),
                "reason": meta.get("reason"),
                "episodes": meta.get("episodes"),
                "frames": meta.get("frames"),
                "metrics": meta.get("metrics"),
            }
        )
    out.sort(key=lambda r: (r["step"] is None, r["step"] or 0, r["name"]))
    return out


def artifact_file(artifact_root: Path, *, run_id: int, relpath: str) -> Path:
    """The file at `relpath` inside the run's artifact dir; NotFoundError for anything else (no traversal)."""
    base = run_artifact_dir(artifact_root, run_id).resolve()
    if not relpath or "\x00" in relpath or Path(relpath).is_absolute():
        raise NotFoundError("artifact", repr(relpath))
    target = (base / relpath).resolve()
    if not target.is_relative_to(base) or target == base or not target.is_file():
        raise NotFoundError("artifact", f"{relpath!r} of run {run_id}")
    return target


def recording_file(artifact_root: Path, *, run_id: int, name: str) -> Path:
    """One recording of the run by file name (a bare name only)."""
    if "/" in name or "\\" in name or not name.endswith(".rrd"):
        raise InvalidInputError(f"{name!r} is not a recording name (NAME.rrd)", loc=("path", "name"))
    return artifact_file(artifact_root, run_id=run_id, relpath=f"{RECORDINGS}/{name}")


def rerun_binary() -> str | None:
    """The Rerun executable: the real binary inside rerun_cli where installed, else a `rerun` on PATH."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        candidate = Path(spec.origin).parent / "rerun"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    return shutil.which("rerun")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((LOOPBACK, port)) == 0


@dataclass
class Viewer:
    """One running `rerun --serve-web` for one file."""

    path: Path
    process: subprocess.Popen[bytes]
    web_port: int
    grpc_port: int
    opened: float

    @property
    def url(self) -> str:
        """Where the browser goes: the web viewer, told to load the file from the viewer's own gRPC proxy."""
        source = quote(f"rerun+http://{LOOPBACK}:{self.grpc_port}/proxy", safe="")
        return f"http://{LOOPBACK}:{self.web_port}/?url={source}"

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self) -> None:
        """Stop the viewer and anything it started (its whole process group)."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=5)


def _dying_with(parent_pid: int) -> Callable[[], None]:
    """A `preexec_fn`: the child gets SIGKILL when the thread that started it (and so the server) is gone."""
    libc = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None

    def setup() -> None:
        if libc is not None:
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent_pid:  # the server died before prctl ran
            os._exit(1)

    return setup


class ViewerPool:
    """Local Rerun web viewers: at most `max_viewers`, each stopped after `idle_s` without an open."""

    def __init__(
        self,
        *,
        max_viewers: int = 2,
        idle_s: float = 600.0,
        replace_after_s: float | None = None,
        start_timeout_s: float = 20.0,
        binary: str | None = None,
    ) -> None:
        """`replace_after_s` defaults to a tenth of `idle_s`, at most a minute; `binary` to rerun_binary()."""
        self.max_viewers = max_viewers
        self.idle_s = idle_s
        self.replace_after_s = min(60.0, idle_s / 10) if replace_after_s is None else replace_after_s
        self.start_timeout_s = start_timeout_s
        self.binary = binary
        self._viewers: dict[Path, Viewer] = {}
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._reaper: threading.Thread | None = None
        self._exit_hook = False
        # PR_SET_PDEATHSIG fires when the *thread* that forked the child ends, and request threads come and
        # go: every viewer is started from this one thread, which lives as long as the pool.
        self._spawner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="canary-rerun-spawn")

    def open(self, path: Path, *, now: float | None = None) -> str:
        """The URL of a viewer showing `path`, starting one if none runs for it (ViewersBusy when full)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._closed.is_set():
                raise ViewerUnavailable("the server is shutting down")
            self.expire(now, locked=True)
            viewer = self._viewers.get(path)
            if viewer is not None:
                viewer.opened = now
                return viewer.url
            if len(self._viewers) >= self.max_viewers:
                oldest = min(self._viewers.values(), key=lambda v: v.opened)
                idle = now - oldest.opened
                if idle < self.replace_after_s:
                    wait = self.replace_after_s - idle
                    raise ViewersBusy(
                        f"all {self.max_viewers} Rerun viewers are in use (the least recently opened "
                        f"{idle:.0f} s ago); try again in {wait:.0f} s, or close one",
                        retry_after_s=wait,
                    )
                oldest.stop()
                del self._viewers[oldest.path]
            viewer = self._start(path, now)
            self._viewers[path] = viewer
            self._ensure_reaper()
            if not self._exit_hook:
                # An app served without its lifespan never closes the pool: its viewers still end at exit.
                atexit.register(self.close)
                self._exit_hook = True
            return viewer.url

    def _start(self, path: Path, now: float) -> Viewer:
        binary = self.binary or rerun_binary()
        if binary is None:
            raise ViewerUnavailable("the Rerun viewer is not installed on the server (pip install rerun-sdk)")
        web_port, grpc_port = _free_port(), _free_port()
        command = [
            binary,
            "--serve-web",
            "--bind",
            LOOPBACK,
            "--web-viewer-port",
            str(web_port),
            "--port",
            str(grpc_port),
            str(path),
        ]
        process = self._spawner.submit(
            subprocess.Popen,
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group, so stop() ends it and all it spawns
            preexec_fn=_dying_with(os.getpid()),
        ).result()
        viewer = Viewer(path, process, web_port, grpc_port, now)
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if not viewer.alive():
                raise ViewerUnavailable(f"the Rerun viewer exited at start (code {process.returncode})")
            if _listening(web_port) and _listening(grpc_port):
                return viewer
            time.sleep(0.1)
        viewer.stop()
        raise ViewerUnavailable(f"the Rerun viewer did not start within {self.start_timeout_s:.0f} s")

    def expire(self, now: float | None = None, *, locked: bool = False) -> int:
        """Stop the viewers that exited or sat idle past `idle_s`; returns how many are left."""
        now = time.monotonic() if now is None else now
        with contextlib.nullcontext() if locked else self._lock:
            for key, viewer in list(self._viewers.items()):
                if not viewer.alive() or now - viewer.opened > self.idle_s:
                    viewer.stop()
                    del self._viewers[key]
            return len(self._viewers)

    def _ensure_reaper(self) -> None:
        if self._reaper is not None and self._reaper.is_alive():
            return

        def loop() -> None:
            interval = max(1.0, min(60.0, self.idle_s / 4))
            while not self._closed.wait(interval):
                if self.expire() == 0:
                    return

        self._reaper = threading.Thread(target=loop, name="canary-rerun-viewers", daemon=True)
        self._reaper.start()

    def running(self) -> int:
        """How many viewers are up."""
        with self._lock:
            return sum(1 for v in self._viewers.values() if v.alive())

    def pids(self) -> list[int]:
        """The process ids of the viewers up now."""
        with self._lock:
            return [v.process.pid for v in self._viewers.values() if v.alive()]

    def close(self) -> None:
        """Stop every viewer (server shutdown)."""
        self._closed.set()
        with self._lock:
            for viewer in self._viewers.values():
                viewer.stop()
            self._viewers.clear()
        self._spawner.shutdown(wait=False)
