"""A run's recordings over the API: the list, downloads that never leave the artifact dir, the local viewer."""

from __future__ import annotations

import os
import socket
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

from server.services.recordings import ViewerPool, rerun_binary


def _run_with_recording(client: Any, artifacts: Path) -> tuple[int, Path]:
    run_id = int(client.post("/api/runs", json={"project": "p"}, headers=client.auth_headers).json()["id"])
    directory = artifacts / "runs" / str(run_id) / "recordings"
    directory.mkdir(parents=True)
    path = directory / "eval_step000000000500.rrd"
    path.write_bytes(b"RRF2-not-really")
    path.with_suffix(".json").write_text('{"step": 500, "reason": "evaluation", "episodes": 1, "frames": 3}')
    (directory / "notes.txt").write_text("not a recording")
    return run_id, path


def test_recordings_list_and_download(client: Any, settings: Any) -> None:
    run_id, path = _run_with_recording(client, settings.artifacts)
    listing = client.get(f"/api/runs/{run_id}/recordings").json()["recordings"]
    assert [r["name"] for r in listing] == ["eval_step000000000500.rrd"]
    item = listing[0]
    assert item["step"] == 500
    assert item["frames"] == 3
    assert item["bytes"] == path.stat().st_size
    download = client.get(item["download"])
    assert download.status_code == 200
    assert download.content == path.read_bytes()
    assert "attachment" in download.headers["content-disposition"]
    assert client.get("/api/runs/999/recordings").status_code == 404
    other = client.post("/api/runs", json={"project": "p"}, headers=client.auth_headers).json()["id"]
    assert client.get(f"/api/runs/{other}/recordings").json()["recordings"] == []


def test_path_traversal_is_refused(client: Any, settings: Any) -> None:
    run_id, _ = _run_with_recording(client, settings.artifacts)
    secret = settings.data_dir / "secret.txt"
    secret.write_text("do not serve")
    outside = settings.artifacts / "runs" / str(run_id) / "recordings" / "link.rrd"
    os.symlink(secret, outside)
    base = f"/api/runs/{run_id}/artifacts"
    for attempt in (
        f"{base}/..%2F..%2F..%2Fsecret.txt",
        f"{base}/%2E%2E/%2E%2E/%2E%2E/secret.txt",
        f"{base}/recordings/..%2F..%2F..%2F..%2Fsecret.txt",
        f"{base}/%2F{str(secret).lstrip('/')}",
        f"{base}/recordings/link.rrd",
        f"{base}/recordings",
    ):
        answer = client.get(attempt, follow_redirects=False)
        assert answer.status_code in (404, 422), attempt
        assert b"do not serve" not in answer.content
    for attempt in (
        f"/api/runs/{run_id}/recordings/link.rrd/viewer",
        f"/api/runs/{run_id}/recordings/..%2F..%2Fsecret.txt/viewer",
    ):
        answer = client.post(attempt, headers=client.auth_headers, follow_redirects=False)
        assert answer.status_code in (404, 422), attempt


@pytest.mark.skipif(rerun_binary() is None, reason="rerun-sdk is not installed")
def test_viewer_serves_on_loopback_and_stops(tmp_path: Path) -> None:
    import rerun as rr

    path = tmp_path / "r.rrd"
    rec = rr.RecordingStream("canary-test", send_properties=False)
    rec.save(path)
    rec.set_time("step", sequence=0)
    rec.log("x", rr.Scalars([1.0]))
    rec.flush()
    rec.disconnect()

    pool = ViewerPool(max_viewers=1, idle_s=60)
    try:
        url = pool.open(path)
        parsed = urlparse(url)
        assert parsed.hostname == "127.0.0.1"
        assert "rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in parsed.query
        assert pool.open(path) == url  # reused, not started twice
        with socket.create_connection(("127.0.0.1", parsed.port), timeout=5):
            pass
        assert pool.running() == 1
    finally:
        pool.close()
    assert pool.running() == 0
    with (
        pytest.raises(ConnectionRefusedError),
        socket.create_connection(("127.0.0.1", parsed.port), timeout=2),
    ):
        pass
