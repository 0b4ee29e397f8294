"""GET /api/runs?config=…: the config fields asked for are read by the database's JSON functions, and say
exactly what config_subset says of the whole config (a key with dots in it, JSON null, arrays, non-finite
numbers, text the SQL path syntax cannot spell), on SQLite and on PostgreSQL."""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event

from server.db import Database
from server.services import runs as service

# Each database test runs on SQLite and on PostgreSQL (see tests/conftest.py).
pytestmark = pytest.mark.backends

CONFIGS: list[dict[str, Any]] = [
    {
        "algo": "sac",
        "sac": {"batch_size": 512, "tau": 0.005, "policy_lr": 0.1 + 0.2},
        "env": {"id": "Pendulum-v1"},
    },
    {"algo": "ppo", "ppo": {"clip": 0.2}, "env": {"id": "CartPole-v1", "num_envs": 8, "kwargs": {}}},
    # A key holding dots, beside and instead of the nested field of the same path.
    {"sac.batch_size": 64, "a.b": {"c": 1}, "a": {"b.c": 2}, "x": {"y.z": None}},
    {
        "sac": {"batch_size": None, "hidden_sizes": [256, 256], "flag": True},
        "env": [1, 2, 3],
        "seed": 123456789,
    },
    {"sac": {"batch_size": "1024", "note": 'quote " and \\ backslash, ünïcode'}, "env": {"id": None}},
    {"env": {"num_envs": {"deep": {"er": [1, {"x": 2}]}}}, "sac": "not a mapping"},
    {},
]
NOW = datetime(2026, 1, 1, tzinfo=UTC)
PATHS = [
    "sac.batch_size",
    "sac.tau",
    "sac.policy_lr",
    "sac.hidden_sizes",
    "sac.hidden_sizes.0",
    "sac.flag",
    "sac.note",
    "env",
    "env.id",
    "env.num_envs",
    "env.0",
    "env.num_envs.deep.er",
    "a.b.c",
    "x.y.z",
    "seed",
    "nope",
    "ppo.clip",
]


@pytest.fixture
def listed(client: TestClient) -> tuple[list[int], dict[int, dict[str, Any]]]:
    """The CONFIGS as runs, and each run's whole config as the list returns it."""
    ids = []
    for config in CONFIGS:
        body = {"project": "config-columns", "config": config}
        answer = client.post("/api/runs", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
        assert answer.status_code == 201, answer.text
        ids.append(int(answer.json()["id"]))
    whole = client.get("/api/runs", params={"project": "config-columns"}).json()["runs"]
    return ids, {run["id"]: run["config"] for run in whole}


def configs_listed(client: TestClient, paths: list[str]) -> dict[int, dict[str, Any]]:
    runs = client.get(
        "/api/runs", params={"project": "config-columns", "config": ",".join(paths), "latest": ""}
    ).json()["runs"]
    return {run["id"]: run["config"] for run in runs}


def test_config_columns_read_in_sql_match_config_subset_of_the_whole_config(
    client: TestClient, listed: tuple[list[int], dict[int, dict[str, Any]]]
) -> None:
    ids, whole = listed
    assert [whole[i] for i in ids] == CONFIGS  # stored and listed in full as sent
    for paths in ([p] for p in PATHS):
        assert configs_listed(client, paths) == {i: service.config_subset(whole[i], paths) for i in ids}, (
            paths
        )
    assert configs_listed(client, PATHS) == {i: service.config_subset(whole[i], PATHS) for i in ids}
    assert configs_listed(client, ["sac.batch_size"])[ids[2]] == {"sac.batch_size": 64}
    assert configs_listed(client, ["a.b.c"])[ids[2]] == service.config_subset(CONFIGS[2], ["a.b.c"])
    assert configs_listed(client, ["x.y.z"])[ids[2]] == {"x": {"y.z": None}}  # null is a value, not absence
    assert configs_listed(client, ["sac.hidden_sizes.0", "env.0"])[ids[3]] == {}  # keys never index arrays


def test_config_paths_sql_cannot_spell_are_read_in_python_to_the_same_answer(
    client: TestClient, listed: tuple[list[int], dict[int, dict[str, Any]]]
) -> None:
    ids, whole = listed
    for paths in (
        ['sac."x'],
        ["sac\\x"],
        ["sac.\x00x"],
        ["sac.$[0]*'x", "env.i d", "é.ü", "sac.batch_size"],
        ["a..b", "sac.batch_size"],
        ["a.b.c.d.e.f.g"],
        [f"k{i}.a.b.c.d" for i in range(20)],
    ):
        assert configs_listed(client, paths) == {i: service.config_subset(whole[i], paths) for i in ids}


def test_a_stored_config_holding_a_non_finite_number_is_listed_like_the_others(db: Database) -> None:
    # SQLite's JSON functions refuse the bare NaN that Python's json stores there; the list must still answer.
    config = {"sac": {"alpha": math.nan, "tau": 0.5}, "algo": "sac"}
    with db.write() as session:
        for project in ("nonfinite", "nonfinite"):
            service.create_run(
                session, project=project, name=None, group=None, config=config, tags=[], source="sdk", now=NOW
            )
        service.create_run(
            session,
            project="nonfinite",
            name=None,
            group=None,
            config={"sac": {"tau": 1}},
            tags=[],
            source="sdk",
            now=NOW,
        )
    with db.read() as session:
        rows, _ = service.list_runs(
            session, project="nonfinite", config_paths=["sac.tau", "algo", "sac.alpha"]
        )
    configs = sorted((r["config"] for r in rows), key=lambda c: len(c))
    assert configs[0] == {"sac": {"tau": 1}}
    for listed_config in configs[1:]:
        assert listed_config["sac"]["tau"] == 0.5
        assert listed_config["algo"] == "sac"
        alpha = listed_config["sac"]["alpha"]
        assert alpha == "NaN" or math.isnan(alpha)  # PostgreSQL's rows hold it spelled, SQLite's bare


def test_the_list_with_config_paths_never_reads_whole_configs(db: Database) -> None:
    with db.write() as session:
        for i in range(5):
            config = {"algo": "sac", "sac": {"batch_size": 2**i, "tau": 0.005}, "env": {"id": "Pendulum-v1"}}
            service.create_run(
                session, project="p", name=None, group=None, config=config, tags=[], source="sdk", now=NOW
            )
    statements: list[str] = []

    def record(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        statements.append(statement)

    event.listen(db.engine, "before_cursor_execute", record)
    try:
        with db.read() as session:
            rows, total = service.list_runs(
                session, config_paths=["sac.batch_size", "env.id"], latest_keys=[]
            )
    finally:
        event.remove(db.engine, "before_cursor_execute", record)
    assert total == 5
    assert sorted(r["config"]["sac"]["batch_size"] for r in rows) == [1, 2, 4, 8, 16]
    assert {r["config"]["env"]["id"] for r in rows} == {"Pendulum-v1"}
    # The config column appears only inside the JSON functions, never as a selected column of its own.
    whole_config = re.compile(r"(^SELECT|,)\s+runs\.config\s*(,|$)")
    for statement in statements:
        assert not whole_config.search(statement.split(" FROM ")[0]), statement
