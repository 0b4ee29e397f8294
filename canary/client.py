"""The HTTP client for Canary's REST API, shared by the SDK, the CLI and the worker.

One `CanaryClient` holds one keep-alive connection pool. Errors come in two kinds so callers can decide
what to do without parsing messages: `ServerError` (the server refused the request; retrying the same
request will not help) and `ServerUnavailable` (no answer, a timeout, 429 or 5xx; retry later).
Plain JSON has no NaN or infinity, so non-finite floats travel as the strings "NaN", "Infinity" and
"-Infinity" (canary/nonfinite.py) and are turned back into floats where the API returns numbers.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Mapping, Sequence
from typing import Any

import httpx

from canary.errors import CanaryError, LeaseLost, ServerError, ServerUnavailable

# encode_nonfinite is re-exported: it was first defined here, and callers import it from here.
from canary.nonfinite import decode_nonfinite, dumps
from canary.nonfinite import encode_nonfinite as encode_nonfinite
from canary.version import __version__

# Statuses worth trying again: the request was fine, the server was not ready for it.
_RETRYABLE_STATUS = {408, 425, 429, 500, 502, 503, 504}
# How a worker can report a job ended (stopped: early on request or by its collapse policy, training kept).
JOB_ENDS = ("succeeded", "stopped", "failed", "cancelled")


def _detail(response: httpx.Response) -> str:
    """The server's explanation of an error response, as one readable line."""
    try:
        payload = response.json()
    except ValueError:
        text = response.text.strip()
        return text[:300] if text else response.reason_phrase
    detail = payload.get("detail", payload) if isinstance(payload, dict) else payload
    if isinstance(detail, list):
        # FastAPI's 422: [{"loc": ["body", "config", "algo"], "msg": "..."}, ...]
        parts = []
        for item in detail:
            if isinstance(item, dict):
                loc = ".".join(str(p) for p in item.get("loc", []) if p != "body")
                msg = item.get("msg", "")
                parts.append(f"{loc}: {msg}" if loc else str(msg))
            else:
                parts.append(str(item))
        return "; ".join(parts)
    return detail if isinstance(detail, str) else json.dumps(detail)


def _raw_detail(response: httpx.Response) -> Any:
    """The `detail` of an error answer as the server sent it (None when it is not JSON)."""
    try:
        payload = response.json()
    except ValueError:
        return None
    return payload.get("detail") if isinstance(payload, dict) else None


def _items(payload: Any, name: str) -> list[dict[str, Any]]:
    """A list answer, whether the server sent a bare list or wrapped it as {name: [...]}."""
    if isinstance(payload, list):
        return payload
    if isinstance(payload, dict):
        for field in (name, "items"):
            if isinstance(payload.get(field), list):
                return payload[field]
    raise CanaryError(
        f"unexpected answer from the server: expected a list of {name}, got {type(payload).__name__}"
    )


def _decode_fields(record: dict[str, Any], fields: Sequence[str]) -> dict[str, Any]:
    """Decode non-finite numbers inside the named fields of one record, leaving names and labels alone."""
    for field in fields:
        if field in record:
            record[field] = decode_nonfinite(record[field])
    return record


class _Unset:
    """The type of UNSET: an argument left out, told apart from None (which clears a field)."""

    def __repr__(self) -> str:
        return "UNSET"


UNSET = _Unset()


class CanaryClient:
    """A typed wrapper over every Canary REST endpoint, with keep-alive and classified errors."""

    def __init__(
        self,
        server: str,
        token: str | None = None,
        timeout: float = 10,
        *,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        if not isinstance(server, str) or not server.startswith(("http://", "https://")):
            raise CanaryError(f"server URL {server!r} must start with http:// or https://")
        if timeout <= 0:
            raise CanaryError(f"timeout must be positive, got {timeout}")
        self.server = server.rstrip("/")
        self.token = token
        headers = {"User-Agent": f"canary-sdk/{__version__}", "Content-Type": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(base_url=self.server, headers=headers, timeout=timeout, transport=transport)

    # -- plumbing -------------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self) -> CanaryClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(
        self,
        method: str,
        path: str,
        *,
        body: Any = None,
        params: Mapping[str, Any] | None = None,
        content: bytes | None = None,
    ) -> httpx.Response:
        """Send one request; return a 2xx response or raise ServerError / ServerUnavailable."""
        if params is not None:
            params = {k: v for k, v in params.items() if v is not None}
        if body is not None:
            content = dumps(body)
        try:
            response = self._http.request(method, path, params=params, content=content)
        except httpx.TimeoutException as exc:
            raise ServerUnavailable(
                f"{method} {self.server}{path}: timed out ({type(exc).__name__})"
            ) from exc
        except httpx.TransportError as exc:
            raise ServerUnavailable(f"{method} {self.server}{path}: cannot reach the server ({exc})") from exc
        # httpx's response and its (already read) stream refer to each other, so the request and its body
        # (a metric batch: half a megabyte) would wait for the cyclic garbage collector, which a quiet
        # process runs rarely: the SDK held every batch it had sent. A plain stream of the content breaks
        # the cycle, and the body goes as soon as the caller lets go of the response.
        response.stream = httpx.ByteStream(response.content)
        status = response.status_code
        if status < 400:
            return response
        detail = _detail(response)
        message = f"{method} {path} -> {status}: {detail}"
        if status in _RETRYABLE_STATUS:
            raise ServerUnavailable(message, status=status, retry_after=_retry_after(response))
        if status in (401, 403):
            message += " (pass the server's API token with --token or CANARY_TOKEN)"
        raise ServerError(message, status=status, detail=_raw_detail(response))

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        response = self.request(method, path, **kwargs)
        if response.status_code == 204 or not response.content:
            return None
        try:
            return response.json()
        except ValueError as exc:
            raise CanaryError(
                f"{method} {self.server}{path} answered {response.status_code} with something that is not JSON; "
                "is this the URL of a Canary server?"
            ) from exc

    # -- service --------------------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        """Liveness and database check."""
        return self._json("GET", "/api/health")

    # -- jobs -----------------------------------------------------------------------------------------

    def submit_jobs(
        self,
        config: Mapping[str, Any],
        seeds: Sequence[int] | None = None,
        priority: int = 0,
        group: str | None = None,
    ) -> dict[str, Any]:
        """Queue one run and one job per seed; returns the server's answer `{jobs: [{id, run_id, status}]}`."""
        body: dict[str, Any] = {"config": dict(config), "priority": priority}
        if seeds is not None:
            body["seeds"] = list(seeds)
        if group is not None:
            body["group"] = group
        return self._json("POST", "/api/jobs", body=body)

    def list_jobs(self, status: str | None = None, **filters: Any) -> list[dict[str, Any]]:
        """Jobs in the queue, optionally only those in one status."""
        return _items(self._json("GET", "/api/jobs", params={"status": status, **filters}), "jobs")

    def get_job(self, job_id: int) -> dict[str, Any]:
        """One job."""
        return self._json("GET", f"/api/jobs/{int(job_id)}")

    def cancel_job(self, job_id: int) -> dict[str, Any]:
        """Ask for a job to be cancelled (cooperative: what it logged is kept)."""
        return self._json("POST", f"/api/jobs/{int(job_id)}/cancel")

    def requeue_job(self, job_id: int) -> dict[str, Any]:
        """Put a finished or failed job back in the queue."""
        return self._json("POST", f"/api/jobs/{int(job_id)}/requeue")

    # -- runs -----------------------------------------------------------------------------------------

    def list_runs(self, **filters: Any) -> list[dict[str, Any]]:
        """Runs matching the filters the API takes (status, group, tag, project, limit, …)."""
        runs = _items(self._json("GET", "/api/runs", params=filters), "runs")
        return [_decode_fields(run, ("summary",)) for run in runs]

    def get_run(self, run_id: int) -> dict[str, Any]:
        """One run with its config, status and summary."""
        return _decode_fields(self._json("GET", f"/api/runs/{int(run_id)}"), ("summary",))

    def create_run(
        self,
        project: str,
        name: str | None = None,
        group: str | None = None,
        config: Mapping[str, Any] | None = None,
        tags: Sequence[str] | None = None,
    ) -> int:
        """Create a run logged from outside the queue (the SDK's case); returns its id."""
        body: dict[str, Any] = {"project": project}
        if name is not None:
            body["name"] = name
        if group is not None:
            body["group"] = group
        if config is not None:
            body["config"] = dict(config)
        if tags is not None:
            body["tags"] = list(tags)
        answer = self._json("POST", "/api/runs", body=body)
        return int(answer["id"])

    def update_run(
        self,
        run_id: int,
        *,
        name: str | _Unset | None = UNSET,
        tags: Sequence[str] | _Unset = UNSET,
        notes: str | _Unset | None = UNSET,
    ) -> dict[str, Any]:
        """Rename a run, replace its tags or write its notes (None clears a name or notes); returns the run."""
        body: dict[str, Any] = {}
        if not isinstance(name, _Unset):
            body["name"] = name
        if not isinstance(tags, _Unset):
            if isinstance(tags, str):
                raise CanaryError(f"tags must be a list of strings, got the string {tags!r}")
            body["tags"] = list(tags)
        if not isinstance(notes, _Unset):
            body["notes"] = notes
        return _decode_fields(self._json("PATCH", f"/api/runs/{int(run_id)}", body=body), ("summary",))

    def log_metrics(self, run_id: int, batch: Mapping[str, Any]) -> int:
        """Send one columnar batch `{keys, key, step, value, wall_time}`; returns how many points were accepted."""
        answer = self._json("POST", f"/api/runs/{int(run_id)}/metrics", body=batch)
        return int(answer.get("accepted", 0)) if isinstance(answer, dict) else 0

    def log_metrics_raw(self, run_id: int, content: bytes) -> int:
        """Send a batch that is already serialized as strict JSON (the spool's replay path)."""
        response = self.request("POST", f"/api/runs/{int(run_id)}/metrics", content=content)
        try:
            answer = response.json()
        except ValueError:
            return 0
        return int(answer.get("accepted", 0)) if isinstance(answer, dict) else 0

    def finish_run(
        self, run_id: int, status: str | None = None, summary: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """Mark a run finished, with its final status and summary."""
        body: dict[str, Any] = {}
        if status is not None:
            body["status"] = status
        if summary is not None:
            body["summary"] = dict(summary)
        return self._json("POST", f"/api/runs/{int(run_id)}/finish", body=body) or {}

    def get_series(
        self, run_id: int, key: str, x: str = "step", max_points: int | None = None
    ) -> dict[str, Any]:
        """One metric series (downsampled on the server when max_points is given), non-finite values decoded."""
        if x not in ("step", "wall_time", "train_time"):
            raise CanaryError(f"x must be 'step', 'wall_time' or 'train_time', got {x!r}")
        answer = self._json(
            "GET", f"/api/runs/{int(run_id)}/metrics", params={"key": key, "x": x, "max_points": max_points}
        )
        if isinstance(answer, dict):
            # Decode every numeric column, whatever the server names them; leave the key itself alone.
            return {k: (v if k == "key" else decode_nonfinite(v)) for k, v in answer.items()}
        return {"points": decode_nonfinite(answer)}

    def compare(self, **params: Any) -> dict[str, Any]:
        """Groups of runs aggregated on a common x grid (the query parameters of GET /api/compare)."""
        return self._json("GET", "/api/compare", params=params)

    # -- workers --------------------------------------------------------------------------------------

    def list_workers(self) -> list[dict[str, Any]]:
        """Workers the server has heard from."""
        return _items(self._json("GET", "/api/workers"), "workers")

    def claim(
        self, worker_id: str, name: str | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any] | None:
        """Claim the next queued job; returns the job (with config and resume info) or None when the queue is empty.

        The claim also tells the server this process's host and pid (the Queue page lists them).
        """
        body: dict[str, Any] = {
            "worker_id": worker_id,
            "host": socket.gethostname()[:200],
            "pid": os.getpid(),
        }
        if name is not None:
            body["name"] = name
        if lease_seconds is not None:
            body["lease_seconds"] = lease_seconds
        answer = self._json("POST", "/api/workers/claim", body=body)
        if not answer:
            return None
        return answer.get("job", answer) if isinstance(answer, dict) else None

    def heartbeat(
        self, worker_id: str, job_id: int, step: int | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any]:
        """Renew a lease (for `lease_seconds`, else the server's length); returns `{action, lease_expires_at}`.

        Raises LeaseLost when the job was reclaimed.
        """
        body: dict[str, Any] = {"worker_id": worker_id, "job_id": int(job_id)}
        if step is not None:
            body["step"] = int(step)
        if lease_seconds is not None:
            body["lease_seconds"] = lease_seconds
        return self._lease_call("POST", "/api/workers/heartbeat", body)

    def complete_job(
        self,
        job_id: int,
        worker_id: str,
        status: str,
        error: str | None = None,
        summary: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Report a job's end (succeeded, failed or cancelled). Raises LeaseLost when the lease is not ours."""
        if status not in JOB_ENDS:
            raise CanaryError(
                f"job status must be {', '.join(JOB_ENDS[:-1])} or {JOB_ENDS[-1]}, got {status!r}"
            )
        body: dict[str, Any] = {"worker_id": worker_id, "status": status}
        if error is not None:
            body["error"] = error
        if summary is not None:
            body["summary"] = dict(summary)
        return self._lease_call("POST", f"/api/jobs/{int(job_id)}/complete", body)

    def release_job(self, job_id: int, worker_id: str, reason: str) -> dict[str, Any]:
        """Give a job back to the queue without counting an attempt (graceful shutdown)."""
        return self._lease_call(
            "POST", f"/api/jobs/{int(job_id)}/release", {"worker_id": worker_id, "reason": reason}
        )

    def _lease_call(self, method: str, path: str, body: dict[str, Any]) -> dict[str, Any]:
        try:
            return self._json(method, path, body=body) or {}
        except ServerError as exc:
            if exc.status == 409:
                raise LeaseLost(str(exc), status=409) from exc
            raise

    # -- checkpoints and alerts -----------------------------------------------------------------------

    def register_checkpoint(
        self, run_id: int, step: int, path: str, metrics: Mapping[str, Any], healthy: bool = True
    ) -> int:
        """Record a checkpoint written to the artifact store; returns its id (retention runs on the server)."""
        body = {"step": int(step), "path": str(path), "metrics": dict(metrics), "healthy": bool(healthy)}
        answer = self._json("POST", f"/api/runs/{int(run_id)}/checkpoints", body=body)
        return int(answer["id"])

    def list_checkpoints(self, run_id: int) -> list[dict[str, Any]]:
        """A run's checkpoints, oldest first as the server orders them."""
        items = _items(self._json("GET", f"/api/runs/{int(run_id)}/checkpoints"), "checkpoints")
        return [_decode_fields(item, ("metrics",)) for item in items]

    def list_alerts(self, run_id: int | None = None) -> list[dict[str, Any]]:
        """Collapse alerts of one run, or of all runs."""
        path = "/api/alerts" if run_id is None else f"/api/runs/{int(run_id)}/alerts"
        items = _items(self._json("GET", path), "alerts")
        return [_decode_fields(item, ("evidence",)) for item in items]


def _retry_after(response: httpx.Response) -> float | None:
    """Seconds the server asked us to wait (Retry-After in seconds), if it said."""
    value = response.headers.get("Retry-After")
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        return None
