"""GET /api/runs/{id}/export: a run's series as CSV or Parquet (long format) that reads back to what was logged."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import pyarrow.parquet as pq


def _run_with_points(client: Any) -> int:
    run_id = client.post("/api/runs", json={"project": "p"}, headers=client.auth_headers).json()["id"]
    batch = {
        "keys": ["losses/qf_loss", "eval/return"],
        "key": [0, 1, 0, 0],
        "step": [10, 10, 20, 30],
        "value": [0.5, -150.25, "NaN", "Infinity"],
        "wall_time": [1.7e9, 1.7e9 + 0.5, 1.7e9 + 1, 1.7e9 + 2],
    }
    answer = client.post(f"/api/runs/{run_id}/metrics", json=batch, headers=client.auth_headers)
    assert answer.status_code == 200, answer.text
    return int(run_id)


def test_csv_round_trip(client: Any) -> None:
    run_id = _run_with_points(client)
    answer = client.get(f"/api/runs/{run_id}/export", params={"format": "csv"})
    assert answer.status_code == 200
    assert answer.headers["content-type"].startswith("text/csv")
    assert f'filename="run-{run_id}.csv"' in answer.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(answer.text)))
    assert [(r["key"], int(r["step"])) for r in rows] == [
        ("eval/return", 10),
        ("losses/qf_loss", 10),
        ("losses/qf_loss", 20),
        ("losses/qf_loss", 30),
    ]
    assert [r["value"] for r in rows] == ["-150.25", "0.5", "NaN", "Infinity"]
    assert float(rows[0]["wall_time"]) == 1.7e9 + 0.5


def test_parquet_round_trip_and_key_filter(client: Any) -> None:
    run_id = _run_with_points(client)
    answer = client.get(f"/api/runs/{run_id}/export", params={"format": "parquet", "keys": "losses/qf_loss"})
    assert answer.status_code == 200
    table = pq.read_table(io.BytesIO(answer.content))
    assert table.column_names == ["step", "wall_time", "key", "value"]
    data = table.to_pydict()
    assert data["step"] == [10, 20, 30]
    assert set(data["key"]) == {"losses/qf_loss"}
    assert data["value"][0] == 0.5
    assert math.isnan(data["value"][1])
    assert data["value"][2] == math.inf
    assert data["wall_time"] == [1.7e9, 1.7e9 + 1, 1.7e9 + 2]


def test_export_errors(client: Any) -> None:
    run_id = _run_with_points(client)
    assert client.get(f"/api/runs/{run_id}/export", params={"format": "xlsx"}).status_code == 422
    missing = client.get(f"/api/runs/{run_id}/export", params={"keys": "nope"})
    assert missing.status_code == 404
    assert "nope" in missing.json()["detail"]
    assert client.get("/api/runs/999/export").status_code == 404
    empty = client.post("/api/runs", json={"project": "p"}, headers=client.auth_headers).json()["id"]
    assert client.get(f"/api/runs/{empty}/export").text == "step,wall_time,key,value\n"


def test_comparison_csv_exists(client: Any) -> None:
    run_id = _run_with_points(client)
    answer = client.get(
        "/api/compare", params={"run_ids": str(run_id), "metric": "losses/qf_loss", "format": "csv"}
    )
    assert answer.status_code == 200
    assert answer.headers["content-type"].startswith("text/csv")
