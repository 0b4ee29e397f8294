"""GET /api/compare over runs created through the API: the numbers, the grouping, CSV, and every bad input."""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from metric_series import columnar_body
from scipy import stats


def make_run(
    client: TestClient, name: str, group: str | None, config: dict[str, Any], tags: list[str] | None = None
) -> int:
    body = {"project": "compare-tests", "name": name, "group": group, "config": config, "tags": tags or []}
    r = client.post("/api/runs", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def log(client: TestClient, run_id: int, series: dict[str, list[tuple[int, float]]]) -> None:
    body = columnar_body(series)
    r = client.post(f"/api/runs/{run_id}/metrics", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert r.status_code == 200, r.text


@pytest.fixture
def runs(client: TestClient) -> dict[str, list[int]]:
    """sac: 3 seeds of a linear curve (seed 3 stops early); ppo: 2 seeds; one lone run without a group."""
    out: dict[str, list[int]] = {"sac": [], "ppo": []}
    for seed, (slope, last) in enumerate([(1.0, 100), (2.0, 100), (3.0, 50)], start=1):
        rid = make_run(
            client,
            f"sac-{seed}",
            "g-sac",
            {"algo": "sac", "env": {"id": "Pendulum-v1"}, "sac": {"batch_size": 256}},
        )
        steps = range(0, last + 1, 10)
        log(
            client,
            rid,
            {
                "eval/return": [(s, slope * s) for s in steps],
                "time/rollout_time": [(s, s / 10) for s in steps],
                "time/update_time": [(s, s / 10) for s in steps],
            },
        )
        out["sac"].append(rid)
    for seed in (1, 2):
        rid = make_run(
            client, f"ppo-{seed}", "g-ppo", {"algo": "ppo", "env": {"id": "Pendulum-v1"}}, tags=["baseline"]
        )
        log(client, rid, {"eval/return": [(s, 0.5 * s + seed) for s in range(0, 101, 20)]})
        out["ppo"].append(rid)
    out["lone"] = [make_run(client, "lone", None, {"algo": "sac"})]
    log(client, out["lone"][0], {"eval/return": [(0, 1.0), (100, 2.0)]})
    return out


def get(client: TestClient, **params: Any) -> Any:
    return client.get("/api/compare", params=params)


def test_mean_and_t_interval_per_grid_point_with_n_falling_where_runs_end(
    client: TestClient, runs: dict
) -> None:
    ids = ",".join(map(str, runs["sac"]))
    r = get(client, run_ids=ids, metric="eval/return", points=11)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["method"]["center"] == "mean"
    assert body["method"]["band"] == "t95"
    (g,) = body["groups"]
    assert g["label"] == "g-sac"
    assert g["run_ids"] == runs["sac"]
    assert g["n_runs"] == 3
    assert g["x"] == pytest.approx(list(np.linspace(0, 100, 11)))
    assert g["n"] == [3] * 6 + [2] * 5
    x = 40.0
    vals = np.array([1.0, 2.0, 3.0]) * x
    lo, hi = stats.t.interval(0.95, df=2, loc=vals.mean(), scale=stats.sem(vals))
    i = g["x"].index(x)
    assert g["center"][i] == pytest.approx(vals.mean())
    assert (g["low"][i], g["high"][i]) == pytest.approx((lo, hi))
    # Past seed 3's end only seeds 1 and 2 count: nothing is extrapolated.
    assert g["center"][-1] == pytest.approx(150.0)
    assert "n = 3 seeds" in g["warning"]


def test_group_by_config_path_and_group_statistics_do_not_depend_on_other_groups(
    client: TestClient, runs: dict
) -> None:
    every = ",".join(map(str, runs["sac"] + runs["ppo"]))
    both = get(client, run_ids=every, metric="eval/return", group_by="algo", center="iqm", points=21).json()
    assert [g["label"] for g in both["groups"]] == ["algo=ppo", "algo=sac"]
    assert both["groups"][1]["key"] == {"algo": "sac"}
    assert both["method"]["band"] == "bootstrap95"
    assert both["method"]["resamples"] == 2000
    alone = get(
        client,
        run_ids=",".join(map(str, runs["sac"])),
        metric="eval/return",
        group_by="algo",
        center="iqm",
        points=21,
    ).json()
    assert alone["groups"][0] == both["groups"][1]


def test_train_time_axis_and_time_to_threshold(client: TestClient, runs: dict) -> None:
    ids = ",".join(map(str, runs["sac"]))
    body = get(client, run_ids=ids, metric="eval/return", x="train_time", threshold=60, points=5).json()
    (g,) = body["groups"]
    # train_time = rollout + update = step / 5 seconds.
    assert g["x"][0] == 0
    assert g["x"][-1] == pytest.approx(20.0)
    t = g["time_to_threshold"]
    # First logged point with value >= 60: step 60, 30, 20 -> 12, 6, 4 seconds.
    assert [p["x"] for p in t["per_run"]] == pytest.approx([12.0, 6.0, 4.0])
    reached = np.array([12.0, 6.0, 4.0])
    lo, hi = stats.t.interval(0.95, df=2, loc=reached.mean(), scale=stats.sem(reached))
    assert (t["reached"], t["n_runs"]) == (3, 3)
    # The t interval's lower end is below 0 here; a time is not, so it is cut at 0 and says so.
    assert lo < 0
    assert (t["mean"], t["low"], t["high"]) == pytest.approx((reached.mean(), 0.0, hi))
    assert (t["low_clipped"], t["low_unbounded"]) == (True, pytest.approx(lo))
    assert body["threshold"] == {"value": 60.0, "direction": "above", "x": "train_time"}


def test_runs_without_timing_are_left_out_of_train_time_with_a_reason(client: TestClient, runs: dict) -> None:
    ids = ",".join(map(str, runs["sac"][:1] + runs["ppo"]))
    body = get(client, run_ids=ids, metric="eval/return", x="train_time").json()
    ppo = next(g for g in body["groups"] if g["label"] == "g-ppo")
    assert ppo["n_runs"] == 0
    assert len(ppo["excluded"]) == 2
    assert "time/rollout_time" in ppo["excluded"][0]["reason"]
    only_ppo = get(client, run_ids=",".join(map(str, runs["ppo"])), metric="eval/return", x="train_time")
    assert only_ppo.status_code == 422
    assert "time/rollout_time" in only_ppo.text


def test_filters_single_run_groups_and_traces(client: TestClient, runs: dict) -> None:
    by_tag = get(client, tag="baseline", metric="eval/return", traces="true", points=6).json()
    (g,) = by_tag["groups"]
    assert g["run_ids"] == runs["ppo"]
    assert len(g["traces"]) == 2
    assert g["traces"][0]["y"] == pytest.approx([1.0 + 0.5 * x for x in g["x"]])
    lone = get(client, run_ids=str(runs["lone"][0]), metric="eval/return").json()["groups"][0]
    assert lone["label"] == "lone"
    assert lone["low"][0] is None
    assert "single run" in lone["warning"]


def test_csv_has_the_same_numbers(client: TestClient, runs: dict) -> None:
    ids = ",".join(map(str, runs["sac"]))
    as_json = get(client, run_ids=ids, metric="eval/return", points=5, threshold=60).json()["groups"][0]
    r = get(client, run_ids=ids, metric="eval/return", points=5, threshold=60, format="csv")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == ["label", "group", "x", "center", "low", "high", "n"]
    curve = rows[1:6]
    assert {row[0] for row in curve} == {"g-sac"}
    assert [float(row[-5]) for row in curve] == pytest.approx(as_json["x"])
    assert [float(row[-4]) for row in curve] == pytest.approx(as_json["center"])
    assert [int(row[-1]) for row in curve] == as_json["n"]
    header = rows.index(["label", "threshold", "direction", "reached", "n_runs", "mean", "low", "high"])
    assert rows[header + 1][:5] == ["g-sac", "60.0", "above", "3", "3"]


@pytest.mark.parametrize(
    ("params", "status", "needle"),
    [
        ({"run_ids": "1", "metric": " "}, 422, "metric is blank"),
        ({"metric": "eval/return"}, 422, "choose runs"),
        ({"metric": "eval/return", "run_ids": "1,x"}, 422, "'x' is not one"),
        ({"metric": "eval/return", "run_ids": "999,998"}, 404, "runs 999, 998 not found"),
        ({"metric": "eval/return", "group": "nope"}, 404, "no runs match group='nope'"),
        ({"metric": "eval/retrun", "group": "g-sac"}, 422, "did you mean eval/return"),
        ({"metric": "eval/return", "group": "g-sac", "x": "time"}, 422, "not an axis"),
        ({"metric": "eval/return", "group": "g-sac", "center": "median"}, 422, "use mean or iqm"),
        (
            {"metric": "eval/return", "group": "g-sac", "center": "iqm", "band": "t95"},
            422,
            "interval for the mean",
        ),
        ({"metric": "eval/return", "group": "g-sac", "band": "sd"}, 422, "band='sd' is unknown"),
        ({"metric": "eval/return", "group": "g-sac", "points": 1}, 422, "points must be between"),
        (
            {"metric": "eval/return", "group": "g-sac", "group_by": "sac.batch_sise"},
            422,
            "did you mean sac.batch_size",
        ),
        ({"metric": "eval/return", "group": "g-sac", "format": "xml"}, 422, "use json or csv"),
        (
            {"metric": "eval/return", "group": "g-sac", "direction": "up", "threshold": 1},
            422,
            "use above or below",
        ),
        ({"metric": "eval/return", "group": "g-sac", "threshold": "nan"}, 422, "finite"),
    ],
)
def test_bad_input_gets_a_clear_4xx(
    client: TestClient, runs: dict, params: dict, status: int, needle: str
) -> None:
    r = get(client, **params)
    assert r.status_code == status, r.text
    assert needle in r.text


def test_the_tag_and_group_filters_select_exactly_the_runs_the_runs_list_does(client: TestClient) -> None:
    """Compare applies the Runs page's own filters: a tag matches whole tags only, never a substring."""
    tagged = {
        "a": (["seed", "sac"], "g"),
        "b": (["seed1"], "g"),
        "c": ([], "g"),
        "d": (["seed"], "h"),
    }
    ids = {}
    for name, (tags, group) in tagged.items():
        ids[name] = make_run(client, name, group, {"algo": "sac"}, tags=tags)
        log(client, ids[name], {"eval/return": [(0, 1.0), (10, 2.0)]})
    for params in ({"tag": "seed"}, {"tag": "seed", "group": "g"}, {"tag": "seed1"}, {"group": "g"}):
        listed = client.get("/api/runs", params=params).json()["runs"]
        compared = get(client, metric="eval/return", group_by="name", **params).json()["groups"]
        assert sorted(r["id"] for r in listed) == sorted(i for g in compared for i in g["run_ids"]), params
    assert get(client, metric="eval/return", tag="see").status_code == 404
