"""Fault test: 8 concurrent writers of 100,000 points each against a real server lose nothing and never lock."""

from __future__ import annotations

import json
import threading
from collections import Counter
from typing import Any

import httpx
import pytest

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

WRITERS = 8
POINTS_PER_WRITER = 100_000
BATCH = 10_000


def encoded_batches(writer: int) -> list[bytes]:
    """One writer's points as ready-to-send bodies (encoded up front so the server, not JSON, is the contention)."""
    bodies = []
    for start in range(0, POINTS_PER_WRITER, BATCH):
        steps = list(range(start, start + BATCH))
        bodies.append(
            json.dumps(
                {
                    # Two series per writer, interleaved, so batches touch several keys as real ones do.
                    "keys": [f"w{writer}/loss", f"w{writer}/q"],
                    "key": [i % 2 for i in range(BATCH)],
                    "step": [s // 2 for s in steps],
                    "value": [float(s % 97) for s in steps],
                    "wall_time": [1.7e9 + s * 1e-3 for s in steps],
                }
            ).encode()
        )
    return bodies


def test_eight_concurrent_writers_store_every_point_without_lock_errors(live_server: Any) -> None:
    headers = {**live_server.headers, "Content-Type": "application/json"}
    with httpx.Client(base_url=live_server.url, timeout=60) as setup:
        run_ids = [
            setup.post("/api/runs", json={"project": "concurrency"}, headers=headers).json()["id"]
            for _ in range(2)
        ]
    bodies = [encoded_batches(w) for w in range(WRITERS)]
    statuses: Counter[int] = Counter()
    errors: list[str] = []
    lock = threading.Lock()
    start = threading.Barrier(WRITERS + 1)
    done = threading.Event()

    def write(writer: int) -> None:
        run_id = run_ids[writer % 2]
        with httpx.Client(base_url=live_server.url, timeout=120) as client:
            start.wait()
            for body in bodies[writer]:
                try:
                    response = client.post(f"/api/runs/{run_id}/metrics", content=body, headers=headers)
                except httpx.HTTPError as exc:
                    with lock:
                        errors.append(f"writer {writer}: {exc!r}")
                    return
                with lock:
                    statuses[response.status_code] += 1
                    if response.status_code != 200:
                        errors.append(f"writer {writer}: {response.status_code} {response.text[:200]}")

    def read() -> None:
        # Readers run against the same file during the writes (WAL): they must neither block nor fail.
        with httpx.Client(base_url=live_server.url, timeout=60) as client:
            start.wait()
            while not done.is_set():
                for run_id in run_ids:
                    response = client.get(f"/api/runs/{run_id}/metrics/keys")
                    with lock:
                        statuses[response.status_code] += 1
                        if response.status_code != 200:
                            errors.append(f"reader: {response.status_code} {response.text[:200]}")

    threads = [threading.Thread(target=write, args=(w,)) for w in range(WRITERS)]
    reader = threading.Thread(target=read)
    for t in [*threads, reader]:
        t.start()
    for t in threads:
        t.join(timeout=600)
    done.set()
    reader.join(timeout=60)

    assert errors == []
    assert set(statuses) == {200}
    with httpx.Client(base_url=live_server.url, timeout=60) as client:
        counts = {}
        for run_id in run_ids:
            for entry in client.get(f"/api/runs/{run_id}/metrics/keys").json()["keys"]:
                counts[entry["key"]] = entry["count"]
        assert counts == {
            f"w{w}/{name}": POINTS_PER_WRITER // 2 for w in range(WRITERS) for name in ("loss", "q")
        }
        assert sum(counts.values()) == WRITERS * POINTS_PER_WRITER
        series = client.get(
            f"/api/runs/{run_ids[1]}/metrics", params={"key": "w3/q", "max_points": 100}
        ).json()
        assert series["points"] == POINTS_PER_WRITER // 2
        assert series["buckets"]["step"][-1] == POINTS_PER_WRITER // 2 - 1
    log = live_server.log_path.read_text()
    assert "database is locked" not in log
    assert "Traceback" not in log
