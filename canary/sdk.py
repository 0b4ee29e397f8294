"""`canary.init()` and `Run`: log metrics from a training process without ever blocking it.

`run.log()` only appends to an in-memory columnar buffer. A background thread cuts the buffer into wire
batches (canary/batch.py) and hands them to a `Delivery` (canary/delivery.py), which sends them, retries
through outages, spools what is undelivered (canary/spool.py) and sets aside what the server refuses for
good. `mode="offline"` writes the same batches to a local log for `canary sync`.

The batch and delivery names are re-exported here, where they lived first, so `from canary.sdk import
Batch, Delivery, RetryPolicy` keeps working.
"""

from __future__ import annotations

import atexit
import json
import logging
import operator
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from canary.batch import (
    EMPTY_BATCH,
    KEY_PATTERN,
    MAX_KEY_LENGTH,
    MAX_STEP,
    Batch,
    isolate_refused,
    key_problem,
)
from canary.delivery import Delivery, MetricsTransport, OfflineWriter, RetryPolicy
from canary.errors import CanaryError, ServerError, ServerUnavailable
from canary.nonfinite import encode_nonfinite
from canary.spool import KIND_FINISH, KIND_HEADER, RecordFile, default_spool_dir

if TYPE_CHECKING:
    from canary.client import CanaryClient

__all__ = [
    "DEFAULT_SERVER",
    "EMPTY_BATCH",
    "KEY_PATTERN",
    "MAX_KEY_LENGTH",
    "MAX_STEP",
    "Batch",
    "Delivery",
    "MetricsTransport",
    "Mode",
    "OfflineWriter",
    "RetryPolicy",
    "Run",
    "init",
    "isolate_refused",
    "key_problem",
]

log = logging.getLogger("canary")

Mode = Literal["online", "offline", "disabled"]
DEFAULT_SERVER = "http://127.0.0.1:8000"


# -- the run --------------------------------------------------------------------------------------------

_live_runs: set[Run] = set()


def _dying_of_an_exception() -> bool:
    """Whether the interpreter is exiting because the script raised and nothing caught it.

    Python's top-level handler leaves the exception in sys.last_value; an interactive session (a REPL,
    IPython, Jupyter) sets it for every error it shows and goes on, so there it proves nothing.
    """
    interactive = hasattr(sys, "ps1") or bool(sys.flags.interactive) or "IPython" in sys.modules
    return not interactive and getattr(sys, "last_value", None) is not None


@atexit.register
def _finish_live_runs() -> None:
    """At interpreter exit, flush (and finish) every run the script forgot to finish: failed when the script
    is ending on an uncaught exception (as inside `with canary.init()`), else succeeded."""
    failed = _dying_of_an_exception()
    for run in list(_live_runs):
        try:
            run._at_exit(failed=failed)
        except Exception as exc:  # never turn a clean exit into a traceback because the server is away
            log.warning("canary: could not flush run %s at exit: %s", run.id, exc)


class Run:
    """One run being logged: `log()` from the training loop, `finish()` at the end (or use it as a context manager)."""

    def __init__(
        self,
        *,
        mode: Mode,
        run_id: int | None,
        attached: bool,
        client: CanaryClient | None,
        delivery: Delivery | OfflineWriter | None,
        offline_file: RecordFile | None = None,
        flush_interval: float = 0.5,
        batch_points: int = 10_000,
        finish_timeout: float = 60.0,
        http_timeout: float = 10.0,
    ) -> None:
        self.mode = mode
        self.id = run_id
        self.attached = attached
        self.path: Path | None = offline_file.path if offline_file is not None else None
        self.finished = False
        self._client = client
        self._delivery = delivery
        self._offline_file = offline_file
        self._flush_interval = flush_interval
        self._batch_points = batch_points
        self._finish_timeout = finish_timeout
        self._http_timeout = http_timeout
        # The buffer: flat columns, one entry per point for keys and values, one per log() call for
        # (step, wall time, count): no per-point objects, so log() stays around a microsecond.
        self._lock = threading.Lock()
        self._keys: list[str] = []
        self._key_index: dict[str, int] = {}
        self._idx: list[int] = []
        self._val: list[float] = []
        self._calls: list[tuple[int, float, int]] = []
        self._pending = 0
        # What the sender took from the buffer and has not yet cut into batches (its thread's alone): taking
        # everything at once keeps the lock short, cutting one batch at a time keeps one batch in flight, not
        # a copy of the whole backlog.
        self._staged = _Staged()
        self._step = 0
        self._wake = threading.Event()
        self._cond = threading.Condition()
        self._flush_requested = 0
        self._flush_done = 0
        self._stopping = False
        self._thread: threading.Thread | None = None
        if mode != "disabled":
            self._thread = threading.Thread(target=self._sender, name=f"canary-sender-{run_id}", daemon=True)
            self._thread.start()
            _live_runs.add(self)

    def __repr__(self) -> str:
        where = f"id={self.id}" if self.id is not None else f"path={self.path}"
        return f"<canary.Run {where} mode={self.mode}{' finished' if self.finished else ''}>"

    # -- the training-loop side --

    def log(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        """Record scalar metrics at `step` (default: one more than the last step logged); never blocks on I/O."""
        wall = time.time()
        if self.finished:
            raise CanaryError(f"run {self.id} is finished; log() after finish() is not kept")
        if step is None:
            step = self._step
        else:
            try:
                step = operator.index(step)
            except TypeError:
                raise CanaryError(f"step must be an integer, got {step!r}") from None
            if step < 0:
                raise CanaryError(f"step must be >= 0, got {step}")
        if step > MAX_STEP:
            raise CanaryError(f"step must be at most 2**53 (exact in a float64), got {step}")
        try:
            values = list(map(float, metrics.values()))
        except (TypeError, ValueError, RuntimeError, OverflowError):
            raise CanaryError(self._bad_value(metrics)) from None
        try:
            idx = list(map(self._key_index.__getitem__, metrics))
        except KeyError:
            idx = self._register_keys(metrics)
        n = len(values)
        self._step = step + 1
        if self.mode == "disabled" or not n:
            return
        with self._lock:
            self._idx.extend(idx)
            self._val.extend(values)
            self._calls.append((step, wall, n))
            self._pending += n
            full = self._pending >= self._batch_points
        if full:
            self._wake.set()

    def _register_keys(self, metrics: Mapping[str, Any]) -> list[int]:
        with self._lock:
            for key in metrics:
                if key in self._key_index:
                    continue
                problem = key_problem(key)
                if problem is not None:
                    raise CanaryError(problem)
                self._key_index[key] = len(self._keys)
                self._keys.append(key)
            return [self._key_index[k] for k in metrics]

    @staticmethod
    def _bad_value(metrics: Mapping[str, Any]) -> str:
        for key, value in metrics.items():
            try:
                float(value)
            except (TypeError, ValueError, RuntimeError, OverflowError):
                return f"metric {key!r} must be a number, got {type(value).__name__} {str(value)[:60]!r}"
        return "metrics must map names to numbers"

    # -- the end --

    def flush(self, timeout: float | None = None) -> bool:
        """Send everything logged so far; True when the server has it all within `timeout` seconds."""
        if self._thread is None or not self._thread.is_alive():
            return self._delivery is None or self._delivery.idle()
        with self._cond:
            self._flush_requested += 1
            target = self._flush_requested
        self._wake.set()
        with self._cond:
            return self._cond.wait_for(lambda: self._flush_done >= target, timeout)

    def finish(
        self,
        status: str | None = None,
        summary: Mapping[str, Any] | None = None,
        timeout: float | None = None,
    ) -> None:
        """Flush, wait for delivery (up to `timeout`, default finish_timeout), then mark the run finished."""
        if self.finished:
            return
        self._end(timeout, finish=True, status=status, summary=summary)

    def close(self, timeout: float | None = None) -> None:
        """Flush and stop without marking the run finished (for a run attached to a job the worker reports)."""
        if self.finished:
            return
        self._end(timeout, finish=False, status=None, summary=None)

    def __enter__(self) -> Run:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self.attached:
            self.close()
        else:
            self.finish(status="failed" if exc_type is not None else None)

    def _at_exit(self, *, failed: bool = False) -> None:
        # Exiting should not hang on an absent server: what is undelivered is already safe in the spool.
        timeout = min(self._finish_timeout, 10.0)
        if self.attached:
            self.close(timeout=timeout)
        else:
            self.finish(status="failed" if failed else None, timeout=timeout)

    def _end(
        self, timeout: float | None, *, finish: bool, status: str | None, summary: Mapping[str, Any] | None
    ) -> None:
        timeout = self._finish_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        delivered = self.flush(timeout)
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            # Wait out a request in flight (bounded by the HTTP timeout) so the spool is not closed under it.
            self._thread.join(max(deadline - time.monotonic(), self._http_timeout + 1.0))
        self.finished = True
        _live_runs.discard(self)
        end: dict[str, Any] = {}
        if status is not None:
            end["status"] = status
        if summary is not None:
            end["summary"] = encode_nonfinite(dict(summary))
        try:
            if self.mode == "offline":
                assert self._offline_file is not None
                if finish:
                    self._offline_file.append_json(KIND_FINISH, end)
                log.info(
                    "canary: offline run written to %s; upload it with `canary sync %s`", self.path, self.path
                )
            elif self.mode == "online":
                self._end_online(delivered, deadline, finish=finish, end=end)
        finally:
            if self._delivery is not None:
                self._delivery.close()
            if self._client is not None:
                self._client.close()

    def _end_online(self, delivered: bool, deadline: float, *, finish: bool, end: dict[str, Any]) -> None:
        assert isinstance(self._delivery, Delivery)
        assert self._client is not None
        spool_path = self._delivery.spool.path()
        if not delivered or not self._delivery.idle():
            if finish:
                # Keep the finish with the undelivered points so `canary sync` completes the run later:
                # behind every one of them (those still in memory go to the spool first), since sync
                # applies the records in order and a finished run takes no more points.
                self._delivery.spill()
                self._delivery.spool.append(json.dumps(end).encode(), kind=KIND_FINISH)
                spool_path = self._delivery.spool.path()
            log.warning(
                "canary: run %s finished with points not yet delivered (%s); they are kept in %s and are sent "
                "by the next process that attaches to the run, or by `canary sync %s`",
                self.id,
                self._delivery.stalled or "server unreachable",
                spool_path,
                spool_path,
            )
            return
        if not finish:
            return
        while True:
            try:
                assert self.id is not None
                self._client.finish_run(self.id, status=end.get("status"), summary=end.get("summary"))
                return
            except ServerUnavailable as exc:
                if time.monotonic() >= deadline:
                    log.warning("canary: could not mark run %s finished: %s", self.id, exc)
                    return
                time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
            except ServerError as exc:
                log.warning("canary: the server refused to finish run %s: %s", self.id, exc)
                return

    # -- the sender thread --

    def _take(self) -> None:
        """Move everything log() buffered to the sender's staging, behind what is staged already."""
        with self._lock:
            if not self._calls:
                return
            idx, val, calls = self._idx, self._val, self._calls
            self._idx, self._val, self._calls = [], [], []
            self._pending = 0
            keys = list(self._keys)
        self._staged.add(keys, idx, val, calls)

    def _next_batch(self) -> Batch | None:
        """The next batch of at most batch_points points in logged order, or None when nothing is left.

        A short batch goes out only when nothing more was logged: a tail is first topped up from the buffer.
        """
        if self._staged.points < self._batch_points:
            self._take()
        return self._staged.cut(self._batch_points)

    def _sender(self) -> None:
        assert self._delivery is not None
        delivery = self._delivery
        timeout = self._flush_interval
        forced = 0
        while True:
            self._wake.wait(timeout)
            self._wake.clear()
            with self._cond:
                requested = self._flush_requested
            try:
                if requested > forced:
                    delivery.retry_now()
                    forced = requested
                if not delivery.idle():
                    # A backlog (a spool, an earlier outage) goes first, and replaying it can take long: what
                    # was logged joins the delivery behind it now, where a finish that runs out of time spools
                    # it, instead of waiting in the buffer, which nothing spools.
                    while (batch := self._next_batch()) is not None:
                        delivery.put(batch)
                delay = delivery.pump()
                # One batch in flight at a time, cut just before it is sent. Full batches (a backlog) go out
                # back to back; a short one is all that was logged, and what is logged while it is sent waits
                # for the next wake: sending each few points logged meanwhile kept the sender (and the server)
                # busy beside the training loop, which ran 11-14% slower for it.
                while delivery.idle() and not self._stopping and (batch := self._next_batch()) is not None:
                    delivery.put(batch)
                    delay = delivery.pump()
                    if len(batch) < self._batch_points:
                        break
                if not delivery.idle() or self._stopping:
                    # The server is away (or time is up): everything logged goes to the delivery now, which
                    # spools it (at once while the server is away, at close otherwise), where no crash loses it.
                    while (batch := self._next_batch()) is not None:
                        delivery.put(batch)
                    if not self._stopping:  # a stopping run's finish spools what is left, without waiting
                        delay = delivery.pump()
                delivery.keep_alive()
            except Exception:  # a bug here must not kill the thread silently and lose every later point
                log.exception("canary: run %s: unexpected error while delivering metrics", self.id)
                delay = self._flush_interval
            idle = delivery.idle() and not self._staged.points and not self._calls
            if idle or delivery.stalled:
                with self._cond:
                    self._flush_done = max(self._flush_done, requested)
                    self._cond.notify_all()
            if self._stopping:
                return
            timeout = self._flush_interval if delay is None else min(self._flush_interval, delay)


class _Staged:
    """The points the sender took from a run's buffer, cut into wire batches from the front, in logged order.

    Columns as the buffer holds them: keys and values one entry per point, (step, wall time, count) one per
    log() call; a batch may end inside a call, so `used` counts the points of the first call already cut.
    """

    def __init__(self) -> None:
        self.keys: list[str] = []
        self.idx: list[int] = []
        self.val: list[float] = []
        self.calls: list[tuple[int, float, int]] = []
        self.pos = 0  # first point not yet cut
        self.call = 0  # its call
        self.used = 0  # points of that call already cut
        self.points = 0  # points staged and not yet cut

    def add(
        self, keys: list[str], idx: list[int], val: list[float], calls: list[tuple[int, float, int]]
    ) -> None:
        """Stage a buffer's columns behind what is left; `keys` names every index (the list only grows)."""
        self.keys = keys
        if self.points:
            # Only a tail shorter than a batch is left here: slid in front of the new columns in place, so
            # a large backlog is never held twice.
            idx[:0] = self.idx[self.pos :]
            val[:0] = self.val[self.pos :]
            calls[:0] = self.calls[self.call :]
        else:
            self.used = 0
        self.idx, self.val, self.calls = idx, val, calls
        self.pos = 0
        self.call = 0
        self.points = len(self.idx)

    def cut(self, size: int) -> Batch | None:
        """The next at most `size` points as a batch naming only the keys they use, or None when none is left."""
        if not self.points:
            return None
        start = self.pos
        stop = min(start + size, len(self.idx))
        steps: list[int] = []
        walls: list[float] = []
        # Bound extends of repeated tuples: the cut's cost is this loop over calls, so it is kept tight.
        add_steps, add_walls = steps.extend, walls.extend
        need = stop - start
        calls = self.calls
        c, used = self.call, self.used
        while need:
            step, wall, n = calls[c]
            k = n - used
            if k > need:  # the batch ends inside this call
                add_steps((step,) * need)
                add_walls((wall,) * need)
                used += need
                break
            add_steps((step,) * k)
            add_walls((wall,) * k)
            need -= k
            c += 1
            used = 0
        batch = Batch(self.keys, self.idx[start:stop], steps, self.val[start:stop], walls)
        self.call, self.used = c, used
        self.pos = stop
        self.points -= stop - start
        if not self.points:
            # Let go of the columns at once: they may hold a large backlog.
            self.idx, self.val, self.calls = [], [], []
            self.pos = self.call = self.used = 0
        return batch.compact()


# -- where to look ---------------------------------------------------------------------------------------

QUIET_ENV = "CANARY_QUIET"
# The runs this process has said where to find: a script that attaches to the same run twice hears it once.
_announced: set[tuple[str, int | str]] = set()


def quiet_from_env() -> bool:
    """Whether CANARY_QUIET asks the SDK to say nothing about where a run is (1, true, yes, on)."""
    return os.environ.get(QUIET_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def dashboard_url(server: str, run_id: int) -> str:
    """The run's page on the dashboard of `server`."""
    return f"{server.rstrip('/')}/runs/{run_id}"


def announce(run: Run, *, server: str | None, name: str | None, quiet: bool | None) -> None:
    """Say once, on stderr as W&B does, which run the script logs to and where its page is.

    `quiet=None` leaves it to CANARY_QUIET. A run in mode "disabled" is never announced, nor one attached to
    (a worker's training child, a resumed script): whoever created it was told already.
    """
    if (quiet_from_env() if quiet is None else quiet) or run.mode == "disabled" or run.attached:
        return
    if run.mode == "offline":
        assert run.path is not None
        key: tuple[str, int | str] = ("offline", str(run.path))
        line = f"canary: offline run, written to {run.path}; upload it with `canary sync {run.path}`"
    else:
        assert server is not None
        assert run.id is not None
        key = (server, run.id)
        label = f" ({name})" if name else ""
        line = f"canary: logging to run {run.id}{label}; view it at {dashboard_url(server, run.id)}"
    if key in _announced:
        return
    _announced.add(key)
    sys.stderr.write(f"{line}  (set {QUIET_ENV}=1 to hide this)\n")
    sys.stderr.flush()


# -- init -----------------------------------------------------------------------------------------------


def init(
    project: str,
    name: str | None = None,
    group: str | None = None,
    config: Mapping[str, Any] | Any = None,
    server: str | None = None,
    token: str | None = None,
    mode: Mode = "online",
    run_id: int | None = None,
    tags: Sequence[str] | None = None,
    *,
    spool_dir: str | os.PathLike[str] | None = None,
    flush_interval: float = 0.5,
    batch_points: int = 10_000,
    retry: RetryPolicy | None = None,
    init_timeout: float = 30.0,
    finish_timeout: float = 60.0,
    timeout: float = 10.0,
    keepalive: float = 60.0,
    transport: Any = None,
    quiet: bool | None = None,
) -> Run:
    """Start (or, with run_id, attach to) a run and return it; see the module docstring for delivery.

    The run's id and dashboard URL are written to stderr once (`quiet=True`, or CANARY_QUIET=1, says nothing).
    `transport` (an httpx transport) is for tests and custom networking; everything after `tags` is tuning.
    """
    if mode not in ("online", "offline", "disabled"):
        raise CanaryError(f"mode must be 'online', 'offline' or 'disabled', got {mode!r}")
    if not isinstance(project, str) or not project.strip():
        raise CanaryError(f"project must be a non-empty string, got {project!r}")
    if flush_interval <= 0:
        raise CanaryError(f"flush_interval must be positive, got {flush_interval}")
    if batch_points < 1:
        raise CanaryError(f"batch_points must be at least 1, got {batch_points}")
    if keepalive <= 0:
        raise CanaryError(f"keepalive must be positive, got {keepalive}")
    config_dict = _config_dict(config)
    tag_list = _tags(tags)
    for field, text in (
        ("project", project),
        ("name", name),
        ("group", group),
        *(("tag", t) for t in tag_list or ()),
    ):
        _check_text(field, text)
    directory = Path(spool_dir).expanduser() if spool_dir is not None else default_spool_dir()
    options: dict[str, Any] = {
        "flush_interval": flush_interval,
        "batch_points": batch_points,
        "finish_timeout": finish_timeout,
        "http_timeout": timeout,
    }

    if mode == "disabled":
        return Run(
            mode=mode, run_id=run_id, attached=run_id is not None, client=None, delivery=None, **options
        )

    if mode == "offline":
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        offline = RecordFile(directory / f"offline-{stamp}-{os.getpid()}-{os.urandom(3).hex()}.canary")
        offline.append_json(
            KIND_HEADER,
            {
                "format": 1,
                "offline": True,
                "project": project,
                "name": name,
                "group": group,
                "config": config_dict,
                "tags": tag_list,
                "run_id": run_id,
                "created": time.time(),
            },
        )
        run = Run(
            mode=mode,
            run_id=None,
            attached=False,
            client=None,
            delivery=OfflineWriter(offline),
            offline_file=offline,
            **options,
        )
        announce(run, server=None, name=name, quiet=quiet)
        return run

    from canary.client import CanaryClient

    server = server or os.environ.get("CANARY_SERVER") or DEFAULT_SERVER
    token = token if token is not None else os.environ.get("CANARY_TOKEN")
    client = CanaryClient(server, token, timeout=timeout, transport=transport)
    policy = retry or RetryPolicy()
    try:
        if run_id is None:
            run_id = _create_run(client, policy, init_timeout, project, name, group, config_dict, tag_list)
            attached = False
        else:
            run_id = _check_run_id(client, run_id)
            attached = True
    except BaseException:
        client.close()
        raise
    delivery = Delivery(
        client, run_id=run_id, server=client.server, spool_dir=directory, policy=policy, keepalive=keepalive
    )
    run = Run(mode=mode, run_id=run_id, attached=attached, client=client, delivery=delivery, **options)
    announce(run, server=client.server, name=name, quiet=quiet)
    return run


def _config_dict(config: Any) -> dict[str, Any] | None:
    """The run config as a JSON-ready dict, from a mapping or a pydantic model."""
    if config is None:
        return None
    if hasattr(config, "model_dump"):
        config = config.model_dump(mode="json")
    if not isinstance(config, Mapping):
        raise CanaryError(f"config must be a mapping (or a pydantic model), got {type(config).__name__}")
    config = encode_nonfinite(dict(config))
    try:
        # Encoded as UTF-8 too: a lone surrogate passes json.dumps as an escape but no server can store it.
        json.dumps(config, allow_nan=False, ensure_ascii=False).encode()
    except (TypeError, ValueError) as exc:
        raise CanaryError(f"config must be JSON-serializable text: {exc}") from None
    return config


def _check_text(field: str, text: object) -> None:
    """Refuse a string no server can store (a lone UTF-16 surrogate) before it is sent, naming the field."""
    if isinstance(text, str):
        try:
            text.encode()
        except UnicodeEncodeError as exc:
            raise CanaryError(
                f"{field} {text!r} holds a lone UTF-16 surrogate at position {exc.start}; it is not text"
            ) from None


def _tags(tags: Sequence[str] | None) -> list[str] | None:
    if tags is None:
        return None
    if isinstance(tags, str) or not all(isinstance(t, str) and t for t in tags):
        raise CanaryError(f"tags must be a list of non-empty strings, got {tags!r}")
    return list(tags)


def _create_run(
    client: CanaryClient,
    policy: RetryPolicy,
    init_timeout: float,
    project: str,
    name: str | None,
    group: str | None,
    config: dict[str, Any] | None,
    tags: list[str] | None,
) -> int:
    """Create the run, retrying a server that is starting up for up to init_timeout seconds."""
    deadline = time.monotonic() + init_timeout
    failures = 0
    while True:
        try:
            return client.create_run(project, name=name, group=group, config=config, tags=tags)
        except ServerUnavailable as exc:
            failures += 1
            left = deadline - time.monotonic()
            if left <= 0:
                raise CanaryError(
                    f"cannot create the run: {exc}. Start the server, or log with mode='offline' and "
                    "upload later with `canary sync`"
                ) from exc
            time.sleep(min(left, policy.delay(failures)))


def _check_run_id(client: CanaryClient, run_id: int) -> int:
    """Validate the id of a run to attach to; an unreachable server is fine (points get spooled)."""
    try:
        run_id = operator.index(run_id)
    except TypeError:
        raise CanaryError(f"run_id must be an integer, got {run_id!r}") from None
    try:
        client.get_run(run_id)
    except ServerUnavailable:
        log.warning("canary: server unreachable; attaching to run %s anyway (points are spooled)", run_id)
    except ServerError as exc:
        if exc.status == 404:
            raise CanaryError(f"run {run_id} does not exist on {client.server}") from exc
        raise
    return run_id
