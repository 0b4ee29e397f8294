"""Sweeps over the API, in process (issue 15): trials are ordinary jobs, driven here by hand as a worker would.

No training: each test claims the sweep's jobs, logs the metric through POST /api/runs/{id}/metrics and
reports the jobs' ends, then runs the driver's pass itself (the background loop never fires in a test: the
`settings` fixture's reaper interval, which the driver shares, is an hour). That is enough to check what
Optuna is asked and told: the grid enumerated exactly, random and TPE draws inside their bounds, at most
max_parallel points at a time, a pruned point stopped with its reason, a collapse stop recorded, a restart
(even one between Optuna's ask and the jobs' commit) resumed, and cancel.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import optuna
import pytest
from fastapi.testclient import TestClient
from optuna.trial import TrialState

from rl.sweep_spec import parse_sweep_spec
from server.app import create_app
from server.settings import Settings
from server.sweeps import study as study_module
from server.sweeps.driver import SweepDriver

BASE: dict[str, Any] = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1"},
    "total_timesteps": 1000,
    "eval": {"every_steps": 100, "episodes": 1},
}
METRIC = "eval/return"


def spec(parameters: dict[str, Any], **fields: Any) -> dict[str, Any]:
    return {"base": BASE, "parameters": parameters, "metric": {"name": METRIC}, "seeds": 1, **fields}


@pytest.fixture
def api(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as client:
        yield client


def auth(client: TestClient) -> dict[str, str]:
    return {"Authorization": f"Bearer {client.app.state.token}"}  # type: ignore[attr-defined]


def post(client: TestClient, path: str, body: Any = None, status: int = 200) -> Any:
    response = client.post(path, json=body, headers=auth(client))
    assert response.status_code == status, response.text
    return response.json() if response.content else None


def driver(client: TestClient) -> SweepDriver:
    found: SweepDriver = client.app.state.sweeps  # type: ignore[attr-defined]
    return found


def advance(client: TestClient) -> dict[str, Any]:
    """One pass of the driver, then the sweep as the API shows it (the newest sweep)."""
    driver(client).run_once()
    newest = client.get("/api/sweeps").json()["sweeps"][0]["id"]
    answer: dict[str, Any] = client.get(f"/api/sweeps/{newest}").json()
    return answer


def claim_all(client: TestClient) -> list[dict[str, Any]]:
    """Claim every queued job, each by a worker of its own."""
    claimed: list[dict[str, Any]] = []
    for n in itertools.count():
        response = client.post("/api/workers/claim", json={"worker_id": f"w{n}"}, headers=auth(client))
        if response.status_code == 204:
            return claimed
        assert response.status_code == 200, response.text
        claimed.append({**response.json()["job"], "worker_id": f"w{n}"})
    return claimed


def log(client: TestClient, run_id: int, points: list[tuple[int, Any]], key: str = METRIC) -> None:
    body = {
        "keys": [key],
        "key": [0] * len(points),
        "step": [s for s, _ in points],
        "value": [v for _, v in points],
        "wall_time": [1.7e9 + s for s, _ in points],
    }
    post(client, f"/api/runs/{run_id}/metrics", body)


def complete(client: TestClient, job: dict[str, Any], *, stopped: bool = False) -> None:
    # A worker from before the `stopped` state reports a stop as a success marked stopped_early; the
    # server takes both, so this does not depend on which one this server's queue has.
    body = {"worker_id": job["worker_id"], "status": "succeeded", "summary": {"stopped_early": stopped}}
    post(client, f"/api/jobs/{job['id']}/complete", body)


def point_of(sweep: dict[str, Any], run_id: int) -> dict[str, Any]:
    return next(p for p in sweep["points"] if any(t["run_id"] == run_id for t in p["trials"]))


def finish_running(client: TestClient, score: Any) -> list[dict[str, Any]]:
    """Claim every queued trial, log its metric (`score(params)`) to the end, and report it done."""
    jobs = claim_all(client)
    sweep = client.get("/api/sweeps").json()["sweeps"][0]
    detail = client.get(f"/api/sweeps/{sweep['id']}").json()
    for job in jobs:
        params = point_of(detail, int(job["run_id"]))["params"]
        log(client, int(job["run_id"]), [(500, score(params) - 1), (1000, score(params))])
        complete(client, job)
    return jobs


def client_sweep(client: TestClient, sweep_id: int) -> dict[str, Any]:
    answer: dict[str, Any] = client.get(f"/api/sweeps/{sweep_id}").json()
    return answer


def optuna_study(client: TestClient, sweep_id: int) -> optuna.Study:
    from server.sweeps.tables import Sweep

    with client.app.state.db.read() as session:  # type: ignore[attr-defined]
        name = session.get(Sweep, sweep_id).study_name
    return optuna.load_study(study_name=name, storage=driver(client).storage)


# -- submission ---------------------------------------------------------------------------------------


def test_a_bad_parameter_path_or_value_is_a_422_naming_it(api: TestClient) -> None:
    response = api.post("/api/sweeps", json=spec({"sac.bach_size": {"values": [64]}}), headers=auth(api))
    assert response.status_code == 422
    (error,) = response.json()["detail"]
    assert error["loc"] == ["body", "parameters", "sac.bach_size"]
    assert "did you mean 'sac.batch_size'" in error["msg"]
    response = api.post(
        "/api/sweeps", json=spec({"env.id": {"values": ["Pendulum-v1", "NoSuchEnv-v9"]}}), headers=auth(api)
    )
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "parameters", "env.id", "values", 1]
    assert api.get("/api/sweeps").json()["total"] == 0  # nothing stored, nothing queued
    assert api.get("/api/jobs").json()["total"] == 0


def test_a_spec_is_taken_as_yaml_text_with_its_base_from_the_configs_folder(api: TestClient) -> None:
    text = (
        "base: configs/pendulum_sac.yaml\n"
        "parameters: {sac.batch_size: {values: [64, 512]}}\n"
        "seeds: [3, 4]\n"
        "metric: {name: eval/return}\n"
    )
    response = api.post(
        "/api/sweeps", content=text, headers={**auth(api), "Content-Type": "application/yaml"}
    )
    assert response.status_code == 201, response.text
    answer = response.json()
    assert answer["base_source"] == "configs/pendulum_sac.yaml"
    assert answer["spec"]["base"]["env"]["id"] == "Pendulum-v1"
    assert answer["seeds"] == [3, 4]
    bad = api.post("/api/sweeps", content="base: [", headers={**auth(api), "Content-Type": "text/yaml"})
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["msg"].startswith("not valid YAML at line")
    missing = dict(spec({"sac.batch_size": {"values": [64]}}), base="configs/no_such.yaml")
    refused = api.post("/api/sweeps", json=missing, headers=auth(api))
    assert refused.status_code == 422
    assert refused.json()["detail"][0]["loc"] == ["body", "base"]


def test_the_sweep_spec_schema_is_served(api: TestClient) -> None:
    schema = api.get("/api/schema/sweep-spec").json()
    assert {"base", "parameters", "seeds", "metric", "method", "max_trials", "early_stop"} <= set(
        schema["properties"]
    )


# -- search -------------------------------------------------------------------------------------------


def test_grid_enumerates_exactly_the_grid_with_at_most_max_parallel_points_at_once(api: TestClient) -> None:
    grid: dict[str, list[Any]] = {
        "sac.batch_size": [64, 256, 512],
        "sac.replay.kind": ["uniform", "prioritized"],
    }
    body = spec({k: {"values": v} for k, v in grid.items()}, seeds=2, max_parallel=2)
    sweep = post(api, "/api/sweeps", body, status=201)
    seen_running = []
    while sweep["state"] == "running":
        active = [p for p in sweep["points"] if p["state"] in ("running", "pruning")]
        seen_running.append(len(active))
        assert len(active) <= 2
        queued = api.get("/api/jobs", params={"status": "queued,running"}).json()["total"]
        assert queued <= 2 * 2
        finish_running(api, lambda p: float(p["sac.batch_size"]))
        sweep = advance(api)
    assert max(seen_running) == 2
    assert sweep["state"] == "finished"
    combos = sorted((p["params"]["sac.batch_size"], p["params"]["sac.replay.kind"]) for p in sweep["points"])
    assert combos == sorted(itertools.product([64, 256, 512], ["uniform", "prioritized"]))
    assert all(len(p["trials"]) == 2 for p in sweep["points"])
    assert {t["seed"] for p in sweep["points"] for t in p["trials"]} == {1, 2}
    assert sweep["best"]["params"]["sac.batch_size"] == 512
    assert sweep["best"]["metric"]["n"] == 2
    # Every run is an ordinary job, tagged with the sweep and grouped by point for Compare.
    run = api.get(f"/api/runs/{sweep['best']['run_ids'][0]}").json()
    assert sweep["tag"] in run["tags"]
    assert run["group"] == f"sweep-{sweep['id']}-point-{sweep['best']['number']}"
    assert sweep["importance"]["values"] is not None
    assert set(sweep["importance"]["values"]) == set(grid)


PARAMETERS: dict[str, Any] = {
    "sac.q_lr": {"distribution": "log_uniform", "low": 1e-4, "high": 1e-2},
    "sac.batch_size": {"distribution": "int", "low": 32, "high": 256, "step": 32},
    "sac.gamma": {"distribution": "uniform", "low": 0.9, "high": 0.999},
    "sac.hidden_sizes": {"distribution": "categorical", "choices": [[64, 64], [256, 256]]},
}


def inside_bounds(params: dict[str, Any]) -> bool:
    return (
        1e-4 <= params["sac.q_lr"] <= 1e-2
        and params["sac.batch_size"] in range(32, 257, 32)
        and 0.9 <= params["sac.gamma"] <= 0.999
        and params["sac.hidden_sizes"] in ([64, 64], [256, 256])
    )


@pytest.mark.parametrize("method", ["random", "tpe"])
def test_random_and_tpe_draw_inside_their_bounds(method: str) -> None:
    """Past TPE's 10 random start-up trials too: 24 asks, each told a score, as the driver asks and tells."""
    parsed = parse_sweep_spec(spec(PARAMETERS, method=method, max_trials=24))
    st = optuna.create_study(direction=study_module.direction(parsed))
    drawn = []
    for asked in range(24):
        st.sampler = study_module.sampler_for(parsed, asked=asked)
        trial = st.ask(study_module.distributions(parsed))
        params = study_module.decode_params(parsed, trial.params)
        drawn.append(params)
        st.tell(trial, -abs(params["sac.gamma"] - 0.95) - params["sac.q_lr"])
    assert all(inside_bounds(p) for p in drawn), drawn
    assert len({p["sac.q_lr"] for p in drawn}) == 24  # drawn anew each time, restarts or not
    assert {tuple(p["sac.hidden_sizes"]) for p in drawn} == {(64, 64), (256, 256)}


def test_a_random_sweeps_trials_run_the_drawn_values(api: TestClient) -> None:
    sweep = post(
        api, "/api/sweeps", spec(PARAMETERS, method="random", max_trials=3, max_parallel=3), status=201
    )
    assert len(sweep["points"]) == 3
    for point in sweep["points"]:
        assert inside_bounds(point["params"])
        config = api.get(f"/api/runs/{point['trials'][0]['run_id']}").json()["config"]
        assert config["sac"]["q_lr"] == point["params"]["sac.q_lr"]
        assert config["sac"]["hidden_sizes"] == point["params"]["sac.hidden_sizes"]


# -- early stopping -------------------------------------------------------------------------------------


@pytest.mark.backends  # on PostgreSQL the study lives in a schema of Canary's database
def test_a_pruned_point_is_stopped_through_the_queue_with_its_reason(api: TestClient) -> None:
    body = spec(
        {"sac.batch_size": {"values": [32, 64, 128, 256]}},
        max_parallel=4,
        early_stop={"pruner": "successive_halving", "min_resource": 200, "reduction_factor": 2},
    )
    sweep = post(api, "/api/sweeps", body, status=201)
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    by_number = {p["number"]: p["trials"][0]["run_id"] for p in sweep["points"]}
    # Successive halving is asynchronous: the first points at a rung go on while they lead it; the fourth,
    # far behind, is cut.
    for number, value in [(0, 10.0), (1, 11.0), (2, 12.0), (3, 1.0)]:
        log(api, by_number[number], [(100, value), (200, value)])
    pruned_run = by_number[3]
    job = api.get(f"/api/jobs/{jobs[pruned_run]['id']}").json()
    assert job["status"] == "stopping"
    reason = (
        "pruned at rung 1 (200 env steps): eval/return 1 is not in the best 1/2 of the 4 points that reached it "
        "(to go on it had to be above 11)"
    )
    assert job["events"][-1]["reason"] == reason
    beat = post(
        api, "/api/workers/heartbeat", {"worker_id": jobs[pruned_run]["worker_id"], "job_id": job["id"]}
    )
    assert beat["action"] == "stop"
    complete(api, jobs[pruned_run], stopped=True)
    for run_id in (by_number[0], by_number[1], by_number[2]):
        log(api, run_id, [(1000, 20.0)])
        complete(api, jobs[run_id])
    sweep = advance(api)
    pruned = point_of(sweep, pruned_run)
    assert pruned["state"] == "pruned"
    assert pruned["reason"] == reason
    assert pruned["rungs"] == [{"rung": 1, "resource": 200.0, "value": 1.0, "seeds": 1}]
    assert pruned["trials"][0]["pruned"] is True
    assert pruned["trials"][0]["reason"] == reason
    assert sweep["counts"]["trials"]["pruned"] == 1
    assert sweep["counts"]["points"]["done"] == 3
    assert sweep["state"] == "finished"
    states = {t.number: t.state for t in optuna_study(api, sweep["id"]).trials}
    assert states == {
        0: TrialState.COMPLETE,
        1: TrialState.COMPLETE,
        2: TrialState.COMPLETE,
        3: TrialState.PRUNED,
    }


@pytest.mark.parametrize(
    ("min_points", "cut"),
    [
        (None, [3]),  # the default, 4: the second and third points go on unjudged; the fourth is cut among 4
        (1, [1, 2, 3]),  # Optuna's own rule: the second must beat the first, the third both
    ],
)
def test_successive_halving_cuts_no_point_at_a_rung_until_min_points_have_reached_it(
    api: TestClient, min_points: int | None, cut: list[int]
) -> None:
    early_stop: dict[str, Any] = {"pruner": "successive_halving", "min_resource": 200, "reduction_factor": 2}
    if min_points is not None:
        early_stop["min_points"] = min_points
    body = spec({"sac.batch_size": {"values": [32, 64, 128, 256]}}, max_parallel=4, early_stop=early_stop)
    sweep = post(api, "/api/sweeps", body, status=201)
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    by_number = {p["number"]: p["trials"][0]["run_id"] for p in sweep["points"]}
    for number, value in [(0, 10.0), (1, 1.0), (2, 2.0), (3, 0.5)]:
        log(api, by_number[number], [(100, value), (200, value)])
    states = {n: api.get(f"/api/jobs/{jobs[run]['id']}").json()["status"] for n, run in by_number.items()}
    assert [n for n, status in states.items() if status == "stopping"] == cut
    assert all(status == "running" for n, status in states.items() if n not in cut)
    sweep = client_sweep(api, sweep["id"])
    last = {p["number"]: p for p in sweep["points"]}[3]
    assert last["state"] == "pruning"
    assert last["reason"].endswith("of the 4 points that reached it (to go on it had to be above 2)")


def test_min_early_stopping_rate_leaves_the_first_rung_uncut(api: TestClient) -> None:
    early_stop = {
        "pruner": "successive_halving",
        "min_resource": 200,
        "reduction_factor": 2,
        "min_early_stopping_rate": 1,
        "min_points": 1,
    }
    sweep = post(
        api, "/api/sweeps", spec({"sac.batch_size": {"values": [32, 64]}}, early_stop=early_stop), 201
    )
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    first, second = (p["trials"][0]["run_id"] for p in sorted(sweep["points"], key=lambda p: p["number"]))
    log(api, first, [(200, 10.0), (400, 10.0)])
    log(api, second, [(200, 1.0)])
    assert api.get(f"/api/jobs/{jobs[second]['id']}").json()["status"] == "running"
    log(api, second, [(400, 1.0)])
    job = api.get(f"/api/jobs/{jobs[second]['id']}").json()
    assert job["status"] == "stopping"
    assert job["events"][-1]["reason"].startswith("pruned at rung 2 (400 env steps): eval/return 1 is not in")


def test_the_median_pruner_cuts_a_point_below_the_completed_points_median_saying_so(api: TestClient) -> None:
    early_stop = {"pruner": "median", "min_resource": 200, "min_points": 3}
    body = spec({"sac.batch_size": {"values": [32, 64, 128, 256]}}, max_parallel=4, early_stop=early_stop)
    sweep = post(api, "/api/sweeps", body, status=201)
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    by_number = {p["number"]: p["trials"][0]["run_id"] for p in sweep["points"]}
    for number, value in [(0, 10.0), (1, 12.0)]:
        log(api, by_number[number], [(200, value), (1000, value)])
        complete(api, jobs[by_number[number]])
    advance(api)  # points 0 and 1 are told to Optuna: two completed points to compare with
    log(api, by_number[2], [(200, 5.0)])
    log(api, by_number[3], [(200, 11.5)])
    states = {n: api.get(f"/api/jobs/{jobs[by_number[n]]['id']}").json() for n in (2, 3)}
    assert states[3]["status"] == "running"
    assert states[2]["status"] == "stopping"
    assert states[2]["events"][-1]["reason"] == (
        "pruned at rung 1 (200 env steps): eval/return 5 is below the median of the 2 completed points there "
        "(to go on it had to be at least 11)"
    )


def test_a_pruner_setting_out_of_place_is_a_422_naming_it(api: TestClient) -> None:
    body = spec(
        {"sac.batch_size": {"values": [32, 64]}},
        early_stop={"pruner": "successive_halving", "min_resource": 200, "min_points": 5},
    )
    response = api.post("/api/sweeps", json=body, headers=auth(api))
    assert response.status_code == 422
    (error,) = response.json()["detail"]
    assert error["loc"] == ["body", "early_stop", "min_points"]
    assert "min_points (5) is more than the sweep's 2 points" in error["msg"]
    body["early_stop"] = {"pruner": "hyperband", "min_resource": 200, "min_early_stopping_rate": 1}
    response = api.post("/api/sweeps", json=body, headers=auth(api))
    assert response.status_code == 422
    assert "min_early_stopping_rate counts only with pruner: successive_halving" in response.text
    assert api.get("/api/sweeps").json()["total"] == 0


def test_a_collapse_stop_is_the_trials_reason_and_in_point_mode_stops_its_other_seeds(
    api: TestClient,
) -> None:
    body = spec({"sac.batch_size": {"values": [64]}}, seeds=2, early_stop={"collapse": "point"})
    sweep = post(api, "/api/sweeps", body, status=201)
    jobs = {int(j["run_id"]): j for j in claim_all(api)}
    first, second = (t["run_id"] for t in sweep["points"][0]["trials"])
    assert api.get(f"/api/runs/{first}").json()["config"]["collapse"]["on_collapse"] == "stop"
    for run_id in (first, second):
        log(api, run_id, [(100, -900.0), (200, -800.0)])
    log(api, first, [(600, 1.0), (700, "Infinity")], key="losses/qf_loss")  # the collapse watch stops it
    assert api.get(f"/api/jobs/{jobs[first]['id']}").json()["status"] == "stopping"
    sweep = advance(api)
    point = sweep["points"][0]
    assert point["trials"][0]["reason"] == "stopped: non-finite values (non_finite, critical, from step 700)"
    assert point["reason"].startswith("stopped: seed 1's non-finite values")
    assert api.get(f"/api/jobs/{jobs[second]['id']}").json()["status"] == "stopping"
    for run_id in (first, second):
        complete(api, jobs[run_id], stopped=True)
    sweep = advance(api)
    assert sweep["points"][0]["state"] == "done"  # what the seeds reached is a result, not an error
    assert sweep["points"][0]["score"] == pytest.approx(-800.0)


# -- restart and cancel ----------------------------------------------------------------------------------


@pytest.mark.backends
def test_a_restart_resumes_the_sweep_even_between_optunas_ask_and_the_jobs_commit(settings: Settings) -> None:
    grid = [64, 128, 256]
    with TestClient(create_app(settings)) as first:
        sweep = post(
            first, "/api/sweeps", spec({"sac.batch_size": {"values": grid}}, max_parallel=1), status=201
        )
        finish_running(first, lambda p: float(p["sac.batch_size"]))
        # The server dies right after asking Optuna for the next point, before its jobs were committed.
        orphan = study_module.load(
            driver(first).storage,
            driver(first).spec_of(_sweep_row(first, sweep["id"])),
            _sweep_row(first, sweep["id"]).study_name,
        )
        asked = orphan.ask(study_module.distributions(driver(first).spec_of(_sweep_row(first, sweep["id"]))))
    with TestClient(create_app(settings)) as second:
        sweep = advance(second)
        numbers = {p["number"]: p for p in sweep["points"]}
        assert numbers[0]["state"] == "done"
        assert numbers[asked.number]["params"] == asked.params  # adopted, with Optuna's params
        assert numbers[asked.number]["state"] == "running"
        assert len(sweep["points"]) == 2  # max_parallel 1: the adopted point is the one running
        while sweep["state"] == "running":
            finish_running(second, lambda p: float(p["sac.batch_size"]))
            sweep = advance(second)
        assert sorted(p["params"]["sac.batch_size"] for p in sweep["points"]) == grid
        assert sweep["best"]["params"] == {"sac.batch_size": 256}


def _sweep_row(client: TestClient, sweep_id: int) -> Any:
    from server.sweeps.tables import Sweep

    with client.app.state.db.read() as session:  # type: ignore[attr-defined]
        return session.get(Sweep, sweep_id)


def test_cancel_cancels_the_unfinished_trials_and_fails_the_open_optuna_trials(api: TestClient) -> None:
    sweep = post(
        api,
        "/api/sweeps",
        spec({"sac.batch_size": {"values": [64, 128, 256]}}, seeds=2, max_parallel=2),
        status=201,
    )
    running = post(api, "/api/workers/claim", {"worker_id": "w-one"})["job"]
    answer = post(api, f"/api/sweeps/{sweep['id']}/cancel")
    assert answer["state"] == "cancelled"
    assert answer["reason"] == "cancelled by user"
    assert {p["state"] for p in answer["points"]} == {"cancelled"}
    statuses = {t["job_id"]: t["status"] for p in answer["points"] for t in p["trials"]}
    assert statuses.pop(int(running["id"])) == "stopping"  # told at its next heartbeat; keeps what it logged
    assert set(statuses.values()) == {"cancelled"}
    assert {t.state for t in optuna_study(api, sweep["id"]).trials} == {TrialState.FAIL}
    again = api.post(f"/api/sweeps/{sweep['id']}/cancel", headers=auth(api))
    assert again.status_code == 409
    assert "already cancelled" in again.json()["detail"]
    assert api.post("/api/sweeps/999/cancel", headers=auth(api)).status_code == 404
    assert advance(api)["points"] == answer["points"]  # a cancelled sweep is not advanced


def test_a_trial_that_may_be_pruned_is_told_to_heartbeat_every_second(api: TestClient) -> None:
    pruned = spec(
        {"sac.batch_size": {"values": [32, 64]}},
        early_stop={"pruner": "successive_halving", "min_resource": 200, "min_points": 2},
    )
    post(api, "/api/sweeps", pruned, status=201)
    assert {j["heartbeat_seconds"] for j in claim_all(api)} == {1.0}
    post(api, "/api/sweeps", spec({"sac.batch_size": {"values": [32]}}), status=201)
    post(api, "/api/jobs", {"config": BASE}, status=201)
    # Without a pruner (a plain sweep, a plain run) the server's own interval stands.
    assert {j["heartbeat_seconds"] for j in claim_all(api)} == {5.0}
