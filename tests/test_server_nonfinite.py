"""The server's one codec for non-finite JSON (server/nonfinite.py), and every output that goes through it."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
from fastapi.testclient import TestClient

from server import nonfinite
from server.app import CanaryJSONResponse
from server.metrics.batch import validate_batch

SPELLED = [nonfinite.NAN, nonfinite.INFINITY, nonfinite.NEG_INFINITY]


def _refuse(token: str) -> float:
    raise AssertionError(f"bare {token} token in JSON")


def test_the_codec_spells_each_non_finite_float_one_way_and_leaves_the_rest_alone() -> None:
    assert [nonfinite.spell(v) for v in (math.nan, math.inf, -math.inf, 1.5)] == [*SPELLED, 1.5]
    assert nonfinite.spell_optional(None) is None
    assert nonfinite.spell_column(np.array([math.nan, 2.0, -math.inf])) == ["NaN", 2.0, "-Infinity"]
    nested = {"a": [math.inf, (math.nan, 1)], "b": {"c": -math.inf}, "d": "text", "e": None}
    assert nonfinite.encode_nonfinite(nested) == {
        "a": ["Infinity", ["NaN", 1]],
        "b": {"c": "-Infinity"},
        "d": "text",
        "e": None,
    }
    # Strict JSON: no bare NaN or Infinity token for a strict parser (or PostgreSQL) to refuse.
    assert json.loads(nonfinite.dumps(nested), parse_constant=_refuse) == nonfinite.encode_nonfinite(nested)
    assert (
        CanaryJSONResponse(nested).body
        == nonfinite.dumps(nested, ensure_ascii=False, separators=(",", ":")).encode()
    )


def test_what_ingest_reads_as_non_finite_is_what_the_codec_writes_and_its_other_spellings() -> None:
    spelled = [*SPELLED, "nan", "INF", "-inf", "infinity"]
    batch = validate_batch({"keys": ["q"], "key": [0] * 7, "step": list(range(7)), "value": spelled})
    expected = [*SPELLED, "NaN", "Infinity", "-Infinity", "Infinity"]
    assert [nonfinite.spell(float(v)) for v in batch.value] == expected
    for word in spelled:
        assert word.lower() in nonfinite.READ_SPELLINGS


def test_series_keys_summary_and_csv_export_spell_non_finite_values_as_the_codec_does(
    client: TestClient,
) -> None:
    auth = client.auth_headers  # type: ignore[attr-defined]
    run_id = client.post("/api/runs", json={"project": "codec"}, headers=auth).json()["id"]
    body = {"keys": ["q"], "key": [0, 0, 0, 0], "step": [1, 2, 3, 4], "value": [1.0, "nan", "inf", "-inf"]}
    assert client.post(f"/api/runs/{run_id}/metrics", json=body, headers=auth).status_code == 200
    series = client.get(f"/api/runs/{run_id}/metrics", params={"key": "q"}).json()
    assert series["buckets"]["last"] == [1.0, *SPELLED]
    (key,) = client.get(f"/api/runs/{run_id}/metrics/keys").json()["keys"]
    assert key["last_value"] == nonfinite.NEG_INFINITY
    finish = {"status": "succeeded", "summary": {"a": "NaN", "b": "-Infinity"}}
    assert client.post(f"/api/runs/{run_id}/finish", json=finish, headers=auth).status_code == 200
    assert client.get(f"/api/runs/{run_id}").json()["summary"] == {"a": "NaN", "b": "-Infinity"}
    exported = client.get(f"/api/runs/{run_id}/export", params={"format": "csv"}).text
    assert [row["value"] for row in csv.DictReader(io.StringIO(exported))] == ["1.0", *SPELLED]


def test_the_database_writer_takes_the_fast_path_only_for_values_it_writes_alike() -> None:
    """fast_writer's orjson path writes what the slow path would (read back equal); a value with a NaN or an
    infinity anywhere, or one orjson refuses, goes to the slow path, which spells or keeps it."""
    slow_calls: list[object] = []

    def slow(value: object) -> str:
        slow_calls.append(value)
        return nonfinite.dumps(value)

    write = nonfinite.fast_writer(slow)
    history = [[step, 0.1 * step] for step in range(300)]  # a detector's [step, value] pairs
    plain = {"pts": history, "flat": [1, 2.5, True], "words": ["a", "b"], "none": None, "n": {"1": [3]}}
    assert json.loads(write(plain)) == json.loads(json.dumps(plain))
    assert slow_calls == []
    hidden = [
        {"pts": [*history, [300, math.nan]]},  # in a list of pairs
        {"flat": [1.0, -math.inf]},
        {"deep": [[[math.inf]]]},
        {"rows": [{"1": math.nan}]},  # under a mapping inside a list: its keys are not its values
        {"x": (1, math.nan)},
        {"pairs": [(1.0, 2.0), [3.0, math.inf]]},
        {"mixed": [[1, {"a": math.nan}]]},  # a mapping inside a pair
        {"later": [[], [1.0], "text", [math.nan]]},
    ]
    for value in hidden:
        assert nonfinite.has_nonfinite(value), value
        assert json.loads(write(value), parse_constant=_refuse) == nonfinite.encode_nonfinite(value)
    assert len(slow_calls) == len(hidden)
    huge = {"n": 2**70}  # past orjson's 64-bit integers
    assert json.loads(write(huge)) == huge
    assert slow_calls[-1] is huge
    overflow = [1e308, 1e308]  # finite terms whose sum is not: the slow path, still right
    assert json.loads(write(overflow)) == overflow
