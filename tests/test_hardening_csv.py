"""Every CSV the server writes shows a formula-like text cell as text: `=HYPERLINK(…)` never runs in a
spreadsheet (OWASP "CSV Injection": a cell starting with = + - @ tab or CR gets a leading quote).
"""

from __future__ import annotations

import csv
import io
from typing import Any

from fastapi.testclient import TestClient
from metric_series import columnar_body

# Metric names cannot hold control characters (ingest refuses them), so tab and CR are checked directly below.
HOSTILE = [
    '=HYPERLINK("http://evil.example/?x="&A1,"click")',
    "+cmd|' /C calc'!A0",
    "-2+3",
    "@SUM(A1)",
]


def rows(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text)))


def test_run_export_escapes_metric_keys_a_spreadsheet_would_run(client: TestClient) -> None:
    headers = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "p"}, headers=headers).json()["id"]
    series = {key: [(1, -1.5)] for key in [*HOSTILE, "losses/qf_loss"]}
    assert (
        client.post(f"/api/runs/{run_id}/metrics", json=columnar_body(series), headers=headers).status_code
        == 200
    )
    table = rows(client.get(f"/api/runs/{run_id}/export").text)
    keys = {row[2]: row[3] for row in table[1:]}
    assert set(keys) == {"'" + key for key in HOSTILE} | {"losses/qf_loss"}
    assert set(keys.values()) == {"-1.5"}  # numbers the server wrote stay numbers


def test_compare_csv_escapes_labels_and_config_values(client: TestClient) -> None:
    headers = client.auth_headers  # type: ignore[attr-defined]
    for seed in (1, 2):
        body = {"project": "p", "group": HOSTILE[0], "config": {"algo": "sac", "note": HOSTILE[3]}}
        run_id = client.post("/api/runs", json=body, headers=headers).json()["id"]
        curve = {"eval/return": [(s * 10, float(s + seed)) for s in range(5)]}
        client.post(f"/api/runs/{run_id}/metrics", json=columnar_body(curve), headers=headers)
    params: dict[str, Any] = {"group": HOSTILE[0], "metric": "eval/return", "format": "csv", "threshold": 2.0}
    by_group = rows(client.get("/api/compare", params=params).text)
    assert by_group[1][0] == "'" + HOSTILE[0]
    by_note = rows(client.get("/api/compare", params={**params, "group_by": "note"}).text)
    assert by_note[1][:2] == ["note=" + HOSTILE[3], "'" + HOSTILE[3]]
    threshold_table = by_group[
        by_note.index(["label", "threshold", "direction", "reached", "n_runs", "mean", "low", "high"]) + 1
    ]
    assert threshold_table[0] == "'" + HOSTILE[0]
    for table in (by_group, by_note):
        cells = [cell for row in table for cell in row]
        assert not any(cell.startswith(("=", "+", "@", "\t", "\r")) for cell in cells), cells


def test_every_formula_start_owasp_names_is_escaped_and_nothing_else() -> None:
    from server.services.export import spreadsheet_text

    for start in ("=", "+", "-", "@", "\t", "\r"):
        assert spreadsheet_text(f"{start}1+1") == f"'{start}1+1"
    for plain in ("losses/qf_loss", "eval/return", "a=b", "", "'quoted"):
        assert spreadsheet_text(plain) == plain
