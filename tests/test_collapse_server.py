"""Collapse detection on ingest: state across batches and restarts, replay safety, escalation, the live stream."""

from __future__ import annotations

import json
import math
import random
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from rl.collapse import Monitor, RunContext, names
from rl.collapse.alerts import Alert as Finding
from rl.config import RunConfig
from server import collapse
from server.app import create_app
from server.models import Alert, DetectorState, Run
from server.settings import Settings

KEYS = [
    "eval/return",
    "losses/alpha",
    "losses/entropy",
    "losses/grad_norm",
    "losses/qf_loss",
    "time/rollout_time",
]


@pytest.fixture
def app_client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as client:
        client.headers.update({"Authorization": f"Bearer {settings.token}"})
        yield client


def new_run(client: TestClient, **body: Any) -> int:
    response = client.post("/api/runs", json={"project": "p", "name": "watched", **body})
    assert response.status_code in (200, 201), response.text
    return int(response.json()["id"])


def batch(points: list[tuple[str, int, float]]) -> dict[str, Any]:
    keys = sorted({k for k, _, _ in points})
    return {
        "keys": keys,
        "key": [keys.index(k) for k, _, _ in points],
        "step": [s for _, s, _ in points],
        "value": [
            v if math.isfinite(v) else str(v).replace("inf", "Infinity").replace("nan", "NaN")
            for *_, v in points
        ],
        "wall_time": [1.7e9 + s for _, s, _ in points],
    }


def send(client: TestClient, run_id: int, points: list[tuple[str, int, float]]) -> None:
    response = client.post(f"/api/runs/{run_id}/metrics", json=batch(points))
    assert response.status_code == 200, response.text


def series(steps: range, seed: int = 0) -> list[list[tuple[str, int, float]]]:
    """Per step, one point of every key: a healthy-looking noisy run."""
    rng = random.Random(seed)
    out = []
    for step in steps:
        out.append(
            [
                ("eval/return", step, -500 + step / 10 + rng.gauss(0, 20)),
                ("losses/alpha", step, 0.2 * math.exp(-step / 20_000) + rng.random() * 0.01),
                ("losses/entropy", step, -1 + rng.gauss(0, 0.1)),
                ("losses/grad_norm", step, 1 + rng.random()),
                ("losses/qf_loss", step, 1 + rng.random()),
                ("time/rollout_time", step, 0.1),
            ]
        )
    return out


def stored_state(settings: Settings, run_id: int) -> dict[str, Any]:
    from server.db import Database

    db = Database(settings.db_url)
    try:
        with db.read() as session:
            row = session.get(DetectorState, run_id)
            assert row is not None
            return row.state
    finally:
        db.dispose()


def alerts_of(client: TestClient, run_id: int) -> list[dict[str, Any]]:
    response = client.get(f"/api/runs/{run_id}/alerts")
    assert response.status_code == 200
    return response.json()


def test_detector_state_persists_across_batches_and_a_restart_exactly_as_one_uninterrupted_feed(
    settings: Settings,
) -> None:
    rows = series(range(100, 30_100, 100))
    thirds = [rows[:100], rows[100:200], rows[200:]]
    with TestClient(create_app(settings)) as client:
        client.headers.update({"Authorization": f"Bearer {settings.token}"})
        run_id = new_run(client)
        for part in thirds[:2]:
            send(client, run_id, [p for step in part for p in step])
    # a new server on the same database: nothing in memory, the state comes from detector_state
    with TestClient(create_app(settings)) as client:
        client.headers.update({"Authorization": f"Bearer {settings.token}"})
        send(client, run_id, [p for step in thirds[2] for p in step])
        served = alerts_of(client, run_id)

    direct = direct_feed(rows)
    expected = json.loads(json.dumps(direct.state_dict()))
    assert stored_state(settings, run_id)["monitor"] == expected
    assert [(a["signature"], a["onset_step"]) for a in served] == [
        (a.signature, a.onset_step) for a in reversed(direct.alerts)
    ]


def direct_feed(rows: list[list[tuple[str, int, float]]]) -> Monitor:
    """One Monitor fed every row as ingest feeds it: by step, then names.feed_order, with the batch's wall times."""
    monitor = Monitor(RunContext())
    for step in rows:
        for key, s, v in sorted(step, key=lambda p: (p[1], names.feed_order(p[0]))):
            if key != "time/rollout_time":
                monitor.feed(key, s, v, 1.7e9 + s)
    return monitor


def collapsing_series() -> list[list[tuple[str, int, float]]]:
    """`series` whose entropy falls to -15 nats from step 15,100 and whose critic loss is NaN at step 22,600."""
    rows = series(range(100, 30_100, 100))
    for row in rows:
        for i, (key, step, value) in enumerate(row):
            if key == "losses/entropy" and step > 15_000:
                row[i] = (key, step, value - 14)
            elif key == "losses/qf_loss" and step == 22_600:
                row[i] = (key, step, math.nan)
    return rows


def test_the_state_is_written_every_few_batches_and_a_load_catches_up_on_the_stored_points(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Between writes of the state, a second process (or a restart) reads it and feeds it the stored points it
    lacks: alerts and state end as one uninterrupted feed's, no alert twice; shutting down writes the rest."""
    monkeypatch.setattr(collapse, "STATE_EVERY_POINTS", 600)  # 250 watched points a batch: every third batch
    rows = collapsing_series()
    parts = [rows[i : i + 50] for i in range(0, 300, 50)]
    last_return = [part[-1][0][1] for part in parts]
    first, second = create_app(settings), create_app(settings)
    with TestClient(first) as one:
        one.headers.update({"Authorization": f"Bearer {settings.token}"})
        run_id = new_run(one)
        written = []
        for part in parts[:5]:
            send(one, run_id, [p for step in part for p in step])
            written.append(stored_state(settings, run_id)["monitor"]["last_step"]["eval/return"])
        # written with the batch that created it, then before 600 points are fed since: batches 1 and 4
        assert written == [last_return[0]] * 3 + [last_return[3]] * 2
        assert {a["signature"] for a in alerts_of(one, run_id)} >= {
            "non_finite"
        }  # raised in batch 5, unwritten
        with TestClient(second) as two:  # the other process catches up on batch 5 from the stored points
            two.headers.update({"Authorization": f"Bearer {settings.token}"})
            send(two, run_id, [p for step in parts[5] for p in step])
        served = alerts_of(one, run_id)
    direct = direct_feed(rows)
    assert {a.signature for a in direct.alerts} >= {"non_finite", "sac_entropy_collapse"}
    assert stored_state(settings, run_id)["monitor"] == json.loads(json.dumps(direct.state_dict()))
    assert [(a["signature"], a["onset_step"], a["severity"]) for a in served] == [
        (a.signature, a.onset_step, a.severity) for a in reversed(direct.alerts)
    ]


def test_the_state_is_written_once_its_interval_has_passed_however_few_points_came(
    app_client: TestClient, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(collapse, "STATE_EVERY_S", 0.0)
    rows = series(range(100, 3_100, 100))
    run_id = new_run(app_client)
    for part in (rows[:10], rows[10:20], rows[20:]):
        send(app_client, run_id, [p for step in part for p in step])
        assert stored_state(settings, run_id)["monitor"]["last_step"]["eval/return"] == part[-1][0][1]


def test_a_process_whose_monitor_another_moved_on_reads_the_state_again(settings: Settings) -> None:
    """Batches of one run alternating between two processes: each sees the other's batches, none is fed twice."""
    rows = collapsing_series()
    parts = [rows[i : i + 30] for i in range(0, 300, 30)]
    apps = [create_app(settings), create_app(settings)]
    with TestClient(apps[0]) as one, TestClient(apps[1]) as two:
        for client in (one, two):
            client.headers.update({"Authorization": f"Bearer {settings.token}"})
        run_id = new_run(one)
        for i, part in enumerate(parts):
            send((one, two)[i % 2], run_id, [p for step in part for p in step])
        served = alerts_of(one, run_id)
        # each batch found the other process's write: every batch wrote the state
        assert stored_state(settings, run_id)["monitor"]["last_step"]["eval/return"] == rows[-1][0][1]
    direct = direct_feed(rows)
    assert stored_state(settings, run_id)["monitor"] == json.loads(json.dumps(direct.state_dict()))
    assert [(a["signature"], a["onset_step"], a["severity"]) for a in served] == [
        (a.signature, a.onset_step, a.severity) for a in reversed(direct.alerts)
    ]


def test_a_catch_up_that_fails_leaves_ingest_and_later_batches_working(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = collapsing_series()
    with TestClient(create_app(settings)) as client:
        client.headers.update({"Authorization": f"Bearer {settings.token}"})
        run_id = new_run(client)
        send(client, run_id, [p for step in rows[:50] for p in step])
        first: collapse.CollapseWatch = client.app.state.collapse  # type: ignore[attr-defined]
        first._cache.clear()  # as after a restart: the next batch reads the state from the database

        def broken(*_args: Any) -> Any:
            raise RuntimeError("a detector failed on a stored point")

        monkeypatch.setattr(collapse.CollapseWatch, "_catch_up", broken)
        send(client, run_id, [p for step in rows[50:] for p in step])
        assert "non_finite" in {a["signature"] for a in alerts_of(client, run_id)}
        assert stored_state(settings, run_id)["monitor"]["last_step"]["eval/return"] == rows[-1][0][1]


def test_replayed_and_duplicated_points_never_duplicate_an_alert(
    app_client: TestClient, settings: Settings
) -> None:
    run_id = new_run(app_client)
    healthy = [p for step in series(range(100, 2100, 100)) for p in step]
    send(app_client, run_id, healthy)
    broken = [("losses/qf_loss", 2100, math.inf), ("losses/alpha", 2100, math.nan)]
    send(app_client, run_id, broken)
    first = alerts_of(app_client, run_id)
    assert [a["signature"] for a in first] == ["non_finite"]
    assert first[0]["severity"] == "critical"
    assert first[0]["onset_step"] == 2100
    assert first[0]["run_name"] == "watched"
    # the SDK retries the same batch, then a spool replays everything since the start
    send(app_client, run_id, broken)
    send(app_client, run_id, healthy + broken)
    # and a restarted server sees the replay once more
    with TestClient(create_app(settings)) as again:
        again.headers.update({"Authorization": f"Bearer {settings.token}"})
        send(again, run_id, healthy + broken)
        assert alerts_of(again, run_id) == first
    listed = app_client.get("/api/alerts").json()
    assert [a["id"] for a in listed] == [first[0]["id"]]


def test_a_detector_exception_never_fails_ingest(
    app_client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_id = new_run(app_client)

    def broken(*_args: Any, **_kwargs: Any) -> list[Any]:
        raise RuntimeError("detector bug")

    monkeypatch.setattr(Monitor, "feed", broken)
    send(app_client, run_id, [("losses/qf_loss", 10, math.nan), ("losses/qf_loss", 20, 1.0)])
    got = app_client.get(f"/api/runs/{run_id}/metrics", params={"key": "losses/qf_loss"}).json()
    assert [int(s) for s in got["buckets"]["step"]] == [10, 20]
    monkeypatch.undo()
    send(app_client, run_id, [("losses/qf_loss", 30, math.nan)])  # the next batch is watched again
    assert [a["detected_step"] for a in alerts_of(app_client, run_id)] == [30]


def test_unwatched_keys_create_no_detector_state(app_client: TestClient, settings: Settings) -> None:
    run_id = new_run(app_client)
    send(app_client, run_id, [("charts/learning_rate", 1, 0.1), ("time/rollout_time", 1, math.nan)])
    from server.db import Database

    db = Database(settings.db_url)
    try:
        with db.read() as session:
            assert session.get(DetectorState, run_id) is None
    finally:
        db.dispose()


def test_a_warning_that_escalates_updates_its_row(app_client: TestClient) -> None:
    run_id = new_run(app_client)
    watch: collapse.CollapseWatch = app_client.app.state.collapse  # type: ignore[attr-defined]
    warning = Finding("action_saturation", "warning", 500, 600, "train/action_saturation", {"frac": 0.9}, "a")
    critical = Finding(
        "action_saturation", "critical", 550, 900, "train/action_saturation", {"frac": 1.0}, "a"
    )
    with watch.db.write() as session:
        first = watch._save_alert(session, run_id, warning, False)
        second = watch._save_alert(session, run_id, critical, True)
        again = watch._save_alert(session, run_id, critical, True)
        assert first is not None
        assert second is not None
        assert again is None
        assert second.event == "alert.escalated"
        assert second.row.id == first.row.id
    rows = alerts_of(app_client, run_id)
    assert len(rows) == 1
    assert rows[0]["severity"] == "critical"
    assert rows[0]["onset_step"] == 500
    assert rows[0]["detected_step"] == 900
    assert rows[0]["updated_at"] is not None


def test_the_stream_replays_stored_alerts_after_an_id_then_ends_at_max_events(app_client: TestClient) -> None:
    run_id = new_run(app_client)
    send(app_client, run_id, [("losses/qf_loss", 10, math.nan)])
    send(app_client, run_id, [("eval/return", 20, math.inf)])
    with app_client.stream("GET", "/api/alerts/stream", params={"after_id": 0, "max_events": 1}) as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        text = "".join(response.iter_text())
    # the comment that says the stream is subscribed comes first, before the replay's database read
    assert text.startswith(": connected\n\nid: ")
    assert "event: alert.raised" in text
    data = json.loads(text.split("data: ", 1)[1].split("\n", 1)[0])
    assert data["run_id"] == run_id
    assert data["signature"] == "non_finite"
    assert data["detected_step"] == 10


def test_job_runs_get_their_context_from_the_config_and_sdk_runs_from_what_they_logged() -> None:
    config = RunConfig.model_validate(
        {
            "algo": "sac",
            "env": {"id": "Pendulum-v1"},
            "total_timesteps": 10_000,
            "sac": {"learning_starts": 500},
        }
    )
    run = Run(source="job", config=config.model_dump(mode="json"))
    ctx = collapse.context_for(run)
    assert (ctx.algo, ctx.action_dim, ctx.discrete, ctx.learning_starts) == ("sac", 1, False, 500)
    # an SDK or imported run: what its logged config says (the SB3 callback writes algo, sections, total)
    logged = {"algo": "SAC", "sac": {"gamma": 0.98}, "total_timesteps": 20_000}
    assert collapse.context_for(Run(source="sdk", config=logged)) == RunContext(
        algo="sac", gamma=0.98, total_timesteps=20_000
    )
    junk = {"algo": "dqn", "gamma": 7, "total_timesteps": "many", "hparams": [1]}
    assert collapse.context_for(Run(source="import", config=junk)) == RunContext()


def test_alert_rows_are_unique_per_generation(app_client: TestClient) -> None:
    run_id = new_run(app_client)
    watch: collapse.CollapseWatch = app_client.app.state.collapse  # type: ignore[attr-defined]
    nan = Finding("non_finite", "critical", 600, 600, "losses/qf_loss", {}, "a")
    with watch.db.write() as session:
        assert watch._save_alert(session, run_id, nan, False) is not None
        assert watch._save_alert(session, run_id, nan, False) is None
        assert watch._save_alert(session, run_id, nan, False, generation=1) is not None
        count = len(session.scalars(select(Alert).where(Alert.run_id == run_id)).all())
    assert count == 2


def test_two_apps_on_one_database_each_feed_their_own_watch(settings: Settings) -> None:
    """Each app's ingest feeds its own collapse watch: nothing is shared through a process-wide registry."""
    first, second = create_app(settings), create_app(settings)
    with TestClient(first) as one, TestClient(second) as two:
        one.headers.update({"Authorization": f"Bearer {settings.token}"})
        two.headers.update({"Authorization": f"Bearer {settings.token}"})
        watch_one: collapse.CollapseWatch = first.state.collapse
        watch_two: collapse.CollapseWatch = second.state.collapse
        assert watch_one is not watch_two
        with watch_one.hub.subscribe() as inbox_one, watch_two.hub.subscribe() as inbox_two:
            send(one, new_run(one), [("losses/qf_loss", 10, math.nan)])
            raised_one = watch_one.hub.drain(inbox_one)
            assert [e["event"] for e in raised_one] == ["alert.raised"]
            assert watch_two.hub.drain(inbox_two) == []
            send(two, new_run(two), [("losses/qf_loss", 10, math.nan)])
            assert [e["event"] for e in watch_two.hub.drain(inbox_two)] == ["alert.raised"]
            assert watch_one.hub.drain(inbox_one) == []
