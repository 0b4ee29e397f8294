"""Seeds paused at a rung until their point is decided (issue 15), over the API, driven by hand as a worker would.

A rung is decided once every live seed of the point has logged its metric past it. A seed that gets there
first is paused rather than left training past the rung on a point that may be cut: its job is cancelled (a
final checkpoint, its worker freed), and requeued if the point goes on, so that its next claim resumes it
from that checkpoint. These tests check the three promises: the resume is from the checkpoint at the rung,
not from step 0; a cut point's paused seeds end as pruned, not failed; and a server restart while seeds are
paused loses nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from optuna.trial import TrialState
from test_sweeps_api import auth, claim_all, client_sweep, driver, log, optuna_study, post, spec

from server.app import create_app
from server.settings import Settings

ONE_POINT_TWO_SEEDS = {
    "pruner": "successive_halving",
    "min_resource": 200,
    "reduction_factor": 2,
    "min_points": 1,
}


@pytest.fixture
def api(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as client:
        yield client


def job_of(client: TestClient, job: dict[str, Any]) -> dict[str, Any]:
    answer: dict[str, Any] = client.get(f"/api/jobs/{job['id']}").json()
    return answer


def heartbeat(client: TestClient, job: dict[str, Any], step: int) -> dict[str, Any]:
    body = {"worker_id": job["worker_id"], "job_id": job["id"], "step": step}
    answer: dict[str, Any] = post(client, "/api/workers/heartbeat", body)
    return answer


def checkpoint(client: TestClient, job: dict[str, Any], step: int) -> None:
    """Write and register the final checkpoint a child writes when it obeys a stop."""
    path = Path(job["artifact_dir"]) / f"ckpt_{step}.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"weights")
    post(client, f"/api/runs/{job['run_id']}/checkpoints", {"step": step, "path": str(path)}, status=201)


def obey_cancel(client: TestClient, job: dict[str, Any], step: int) -> None:
    """What a worker does when a heartbeat says cancel: the child checkpoints, the job is reported cancelled."""
    assert heartbeat(client, job, step)["action"] == "cancel"
    checkpoint(client, job, step)
    body = {"worker_id": job["worker_id"], "status": "cancelled", "summary": {}}
    post(client, f"/api/jobs/{job['id']}/complete", body)


def trial_of(client: TestClient, sweep_id: int, run_id: int) -> dict[str, Any]:
    sweep = client_sweep(client, sweep_id)
    return next(t for p in sweep["points"] for t in p["trials"] if t["run_id"] == run_id)


def test_a_seed_paused_at_a_rung_resumes_from_its_checkpoint_at_the_rung_not_from_0(api: TestClient) -> None:
    body = spec({"sac.batch_size": {"values": [64]}}, seeds=2, early_stop=ONE_POINT_TWO_SEEDS)
    sweep = post(api, "/api/sweeps", body, status=201)
    first, second = sorted(claim_all(api), key=lambda j: int(j["id"]))
    log(api, int(first["run_id"]), [(100, 1.0), (200, 2.0)])
    # The first seed is past rung 1 (200 env steps) while the second has logged nothing: it is paused.
    paused = job_of(api, first)
    assert paused["status"] == "stopping"
    assert paused["events"][-1]["reason"] == (
        "paused at rung 1 (200 env steps) until its point is decided: waiting for seed 2"
    )
    assert job_of(api, second)["status"] == "running"
    obey_cancel(api, first, 256)
    trial = trial_of(api, sweep["id"], int(first["run_id"]))
    assert trial["paused"] is True
    assert client_sweep(api, sweep["id"])["counts"]["trials"]["paused"] == 1
    driver(api).run_once()  # an undecided point with a paused seed is not told to Optuna
    assert client_sweep(api, sweep["id"])["points"][0]["state"] == "running"
    log(api, int(second["run_id"]), [(100, 1.5), (200, 2.5)])
    # The rung is decided (one point: it goes on) and the paused seed is back in the queue.
    point = client_sweep(api, sweep["id"])["points"][0]
    assert point["rungs"] == [{"rung": 1, "resource": 200.0, "value": 2.25, "seeds": 2}]
    assert job_of(api, first)["status"] == "queued"
    assert trial_of(api, sweep["id"], int(first["run_id"]))["reason"] is None
    (again,) = claim_all(api)
    assert again["id"] == first["id"]
    assert again["resume"]["step"] == 256


def test_a_sweep_with_pause_at_rungs_off_lets_a_seed_train_on_past_its_rung(api: TestClient) -> None:
    """For trials so short that a process restart costs more than the steps past a rung, the pause is off."""
    early = {**ONE_POINT_TWO_SEEDS, "pause_at_rungs": False}
    sweep = post(
        api, "/api/sweeps", spec({"sac.batch_size": {"values": [64]}}, seeds=2, early_stop=early), status=201
    )
    first, second = sorted(claim_all(api), key=lambda j: int(j["id"]))
    log(api, int(first["run_id"]), [(100, 1.0), (200, 2.0), (300, 2.5)])
    assert job_of(api, first)["status"] == "running"
    assert heartbeat(api, first, 300)["action"] == "continue"
    assert trial_of(api, sweep["id"], int(first["run_id"]))["paused"] is False
    log(api, int(second["run_id"]), [(100, 1.5), (200, 2.5)])
    point = client_sweep(api, sweep["id"])["points"][0]
    assert point["rungs"] == [{"rung": 1, "resource": 200.0, "value": 2.25, "seeds": 2}]


def test_pause_at_rungs_counts_only_with_a_pruner(api: TestClient) -> None:
    answer = post(
        api,
        "/api/sweeps",
        spec({"sac.batch_size": {"values": [64]}}, early_stop={"pause_at_rungs": False}),
        status=422,
    )
    assert "pause_at_rungs" in str(answer)


def test_a_cut_points_paused_seeds_end_as_pruned_not_failed(api: TestClient) -> None:
    body = spec(
        {"sac.batch_size": {"values": [32, 64, 128, 256]}},
        seeds=2,
        max_parallel=4,
        early_stop={"pruner": "successive_halving", "min_resource": 200, "reduction_factor": 2},
    )
    sweep = post(api, "/api/sweeps", body, status=201)
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    seeds = {p["number"]: [t["run_id"] for t in p["trials"]] for p in sweep["points"]}
    for number, value in [(0, 10.0), (1, 11.0), (2, 12.0)]:
        for run_id in seeds[number]:
            log(api, run_id, [(100, value), (200, value)])
    ahead, behind = seeds[3]
    log(api, ahead, [(100, 1.0), (200, 1.0)])
    obey_cancel(api, jobs[ahead], 256)  # paused at rung 1, its checkpoint written
    log(api, behind, [(100, 1.0), (200, 1.0)])
    assert job_of(api, jobs[behind])["status"] == "stopping"  # the point is cut: its running seed stops
    body = {"worker_id": jobs[behind]["worker_id"], "status": "stopped", "summary": {"stopped_early": True}}
    post(api, f"/api/jobs/{jobs[behind]['id']}/complete", body)
    driver(api).run_once()
    answer = client_sweep(api, sweep["id"])
    cut = next(p for p in answer["points"] if p["number"] == 3)
    assert cut["state"] == "pruned"
    assert cut["reason"].startswith("pruned at rung 1 (200 env steps)")
    for trial in cut["trials"]:
        assert trial["pruned"] is True
        assert trial["paused"] is False
        assert trial["reason"] == cut["reason"]
    assert answer["counts"]["trials"]["pruned"] == 2
    assert answer["counts"]["trials"]["failed"] == 0
    assert answer["counts"]["points"]["failed"] == 0
    assert cut["metric"]["n"] == 2  # the paused seed's curve up to the rung still counts for its point
    assert job_of(api, jobs[ahead])["status"] == "cancelled"  # ended there, never requeued
    assert optuna_study(api, sweep["id"]).trials[3].state == TrialState.PRUNED


def test_a_server_restart_while_seeds_are_paused_loses_nothing(settings: Settings) -> None:
    body = spec({"sac.batch_size": {"values": [64]}}, seeds=3, early_stop=ONE_POINT_TWO_SEEDS)
    with TestClient(create_app(settings)) as before:
        sweep = post(before, "/api/sweeps", body, status=201)
        first, second, third = sorted(claim_all(before), key=lambda j: int(j["id"]))
        log(before, int(first["run_id"]), [(200, 2.0)])
        obey_cancel(before, first, 256)  # paused, its checkpoint written, its job cancelled
        log(before, int(second["run_id"]), [(200, 3.0)])
        assert heartbeat(before, second, 240)["action"] == "cancel"  # paused, its cancel not yet obeyed
    with TestClient(create_app(settings)) as after:
        answer = client_sweep(after, sweep["id"])
        assert answer["counts"]["trials"]["paused"] == 2
        # The last seed reaches the rung: it is decided, the cancelled seed resumes at once.
        log(after, int(third["run_id"]), [(200, 4.0)])
        assert client_sweep(after, sweep["id"])["points"][0]["rungs"][0]["value"] == 3.0
        assert job_of(after, first)["status"] == "queued"
        # The second seed's worker obeys its cancel only now; the driver's next pass requeues it.
        checkpoint(after, second, 240)
        done = {"worker_id": second["worker_id"], "status": "cancelled", "summary": {}}
        post(after, f"/api/jobs/{second['id']}/complete", done)
        assert job_of(after, second)["status"] == "cancelled"
        driver(after).run_once()
        assert job_of(after, second)["status"] == "queued"
        resumed = {int(j["id"]): j["resume"]["step"] for j in claim_all(after)}
        assert resumed == {int(first["id"]): 256, int(second["id"]): 240}
        statuses = [t["status"] for t in client_sweep(after, sweep["id"])["points"][0]["trials"]]
        assert statuses == ["running", "running", "running"]
        assert "Authorization" in auth(after)


def test_a_seed_that_reaches_its_end_before_its_pause_is_obeyed_is_not_left_marked_paused(
    api: TestClient,
) -> None:
    body = spec({"sac.batch_size": {"values": [64]}}, seeds=2, early_stop=ONE_POINT_TWO_SEEDS)
    sweep = post(api, "/api/sweeps", body, status=201)
    first, second = sorted(claim_all(api), key=lambda j: int(j["id"]))
    log(api, int(first["run_id"]), [(200, 2.0)])
    assert job_of(api, first)["status"] == "stopping"  # paused, not yet heard by its worker
    # Its training ended before the cancel reached it: the worker reports it succeeded.
    log(api, int(first["run_id"]), [(1000, 5.0)])
    done = {"worker_id": first["worker_id"], "status": "succeeded", "summary": {}}
    post(api, f"/api/jobs/{first['id']}/complete", done)
    driver(api).run_once()
    trial = trial_of(api, sweep["id"], int(first["run_id"]))
    assert trial["status"] == "succeeded"
    assert trial["paused"] is False
    assert trial["reason"] is None
    assert client_sweep(api, sweep["id"])["counts"]["trials"]["paused"] == 0
    log(api, int(second["run_id"]), [(200, 3.0), (1000, 6.0)])
    post(api, f"/api/jobs/{second['id']}/complete", {**done, "worker_id": second["worker_id"]})
    answer = client_sweep(api, sweep["id"]) if driver(api).run_once() else {}
    assert answer["points"][0]["state"] == "done"
    assert answer["points"][0]["score"] == 5.5
