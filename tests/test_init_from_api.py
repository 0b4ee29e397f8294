"""`warm_start.init_from` at submission and in the worker (issue 16).

POST /api/jobs refuses a `run:ID` the worker could not start from, with a 422 saying what is missing or
different (both sides named); the worker reads the run's best checkpoint (as the server marks it), else its
newest, through the same code that reads replay_from's `run:ID`. Compare groups runs by the weights they
started from.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from fastapi.testclient import TestClient
from metric_series import columnar_body

from rl.checkpoint import save_checkpoint
from server.settings import Settings
from workers.child import CannotStart, describe_failure, run_weights_reader
from workers.claimed import ClaimedJob


def sac(env_id: str = "Pendulum-v1", **top: Any) -> dict[str, Any]:
    section = {"learning_starts": 100, "buffer_size": 1000, **top.pop("sac", {})}
    return {"algo": "sac", "env": {"id": env_id}, "total_timesteps": 1000, "sac": section, **top}


def submit(client: TestClient, config: dict[str, Any]) -> Any:
    return client.post("/api/jobs", json={"config": config}, headers=client.auth_headers)  # type: ignore[attr-defined]


def refusal(answer: Any) -> str:
    assert answer.status_code == 422, answer.text
    return str(answer.json())


def run_of(client: TestClient, config: dict[str, Any]) -> int:
    answer = submit(client, config)
    assert answer.status_code == 201, answer.text
    return int(answer.json()["jobs"][0]["run_id"])


def register_checkpoint(
    client: TestClient,
    settings: Settings,
    run_id: int,
    step: int = 1000,
    metrics: dict[str, float] | None = None,
) -> dict[str, Any]:
    path = Path(settings.artifacts) / "runs" / str(run_id) / f"step_{step:012d}.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"checkpoint")
    answer = client.post(
        f"/api/runs/{run_id}/checkpoints",
        json={"step": step, "path": str(path), "metrics": metrics or {}},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert answer.status_code == 201, answer.text
    return dict(answer.json())


def warm(run_id: int | str, **top: Any) -> dict[str, Any]:
    return sac(warm_start={"init_from": f"run:{run_id}"}, **top)


def test_a_source_is_refused_saying_what_is_missing_or_other(client: TestClient, settings: Settings) -> None:
    assert "init_from 'run:999999': no such run" in refusal(submit(client, warm(999999)))
    ppo = run_of(client, {"algo": "ppo", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000})
    register_checkpoint(client, settings, ppo)
    assert f"init_from 'run:{ppo}' is a PPO run, this run is SAC" in refusal(submit(client, warm(ppo)))
    bare = run_of(client, sac())
    text = refusal(submit(client, warm(bare)))
    assert f"run {bare} has no checkpoint on disk to take its weights from" in text
    assert "'warm_start', 'init_from'" in text  # the field is named where pydantic would name it
    register_checkpoint(client, settings, bare)
    answer = submit(client, warm(bare, sac={"policy_lr": 1e-4, "buffer_size": 5000, "alpha": 0.1}, seed=5))
    assert answer.status_code == 201, answer.text
    run = client.get(f"/api/runs/{answer.json()['jobs'][0]['run_id']}").json()
    assert run["config"]["warm_start"]["init_from"] == f"run:{bare}"  # the run records where it started


def test_a_warm_start_from_a_run_with_a_different_observation_normaliser_is_refused_at_submission(
    client: TestClient, settings: Settings
) -> None:
    normalised = run_of(client, sac(sac={"obs_normalization": True}))
    register_checkpoint(client, settings, normalised)
    text = refusal(submit(client, warm(normalised)))
    assert (
        f"init_from 'run:{normalised}' was trained with sac.obs_normalization true, this run has "
        "sac.obs_normalization false" in text
    )


def test_a_source_of_other_shapes_or_networks_is_refused_naming_both(
    client: TestClient, settings: Settings
) -> None:
    other = run_of(client, sac("MountainCarContinuous-v0"))
    register_checkpoint(client, settings, other)
    text = refusal(submit(client, warm(other)))
    assert (
        f"init_from 'run:{other}' trained on MountainCarContinuous-v0 with observations [2] and actions [1]"
        in text
    )
    assert "this run's env Pendulum-v1 has observations [3] and actions [1]" in text
    small = run_of(client, sac(sac={"hidden_sizes": [64]}))
    register_checkpoint(client, settings, small)
    text = refusal(submit(client, warm(small)))
    assert (
        f"init_from 'run:{small}' has sac.hidden_sizes [64], this run has sac.hidden_sizes [256, 256]" in text
    )


def test_compare_groups_runs_by_the_weights_they_started_from(client: TestClient, settings: Settings) -> None:
    source = run_of(client, sac())
    register_checkpoint(client, settings, source)
    cold = [run_of(client, sac(seed=seed)) for seed in (1, 2)]
    warmed = [run_of(client, warm(source, seed=seed)) for seed in (1, 2)]
    for rid in cold + warmed:
        body = columnar_body({"eval/return": [(0, -1000.0), (1000, -200.0 if rid in warmed else -800.0)]})
        answer = client.post(f"/api/runs/{rid}/metrics", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
        assert answer.status_code == 200, answer.text
    ids = ",".join(str(r) for r in cold + warmed)
    answer = client.get(f"/api/compare?run_ids={ids}&group_by=warm_start.init_from&metric=eval/return")
    assert answer.status_code == 200, answer.text
    groups = {g["label"]: sorted(g["run_ids"]) for g in answer.json()["groups"]}
    # A cold run's config leaves init_from out (it reads as before warm starts existed): Compare's dash.
    assert groups == {"warm_start.init_from=—": cold, f"warm_start.init_from=run:{source}": warmed}
    # Asked for nothing, Compare finds the field that differs on its own.
    default = client.get(f"/api/compare?run_ids={ids}&metric=eval/return").json()
    assert sorted(sorted(g["run_ids"]) for g in default["groups"]) == sorted([cold, warmed])


# The worker's reader -------------------------------------------------------------------------------------


class ListingClient:
    """Answers list_checkpoints like the server: the run's checkpoints, oldest first, with kept_reason."""

    def __init__(self, listed: dict[int, list[dict[str, Any]]]) -> None:
        self.listed = listed

    def list_checkpoints(self, run_id: int) -> list[dict[str, Any]]:
        return self.listed.get(run_id, [])


def job_in(store: Path) -> ClaimedJob:
    return ClaimedJob(id=1, run_id=50, config={}, artifact_dir=str(store / "runs" / "50"))


def test_the_worker_takes_the_best_checkpoint_the_server_marks_else_the_newest(tmp_path: Path) -> None:
    store = tmp_path / "artifacts"
    paths = {
        step: save_checkpoint({"step": step, "models": {"actor": {"w": torch.full((1,), float(step))}}},
                              store / "runs" / "7" / f"step_{step}.pt")
        for step in (10, 20, 30)
    }  # fmt: skip
    rows = [
        {"id": 1, "step": 10, "path": str(paths[10]), "kept_reason": None},
        {"id": 2, "step": 20, "path": str(paths[20]), "kept_reason": "best"},
        {"id": 3, "step": 30, "path": str(paths[30]), "kept_reason": "latest"},
    ]
    listing = ListingClient({7: rows, 8: [{**r, "kept_reason": "latest"} for r in rows]})
    read = run_weights_reader(listing, job_in(store))  # type: ignore[arg-type]
    state = read(7)
    assert float(state["models"]["actor"]["w"][0]) == 20.0
    assert state["from_checkpoint"] == {"id": 2, "step": 20, "kept_reason": "best"}
    assert read(8)["from_checkpoint"]["id"] == 3  # no best recorded (no eval metric): the newest
    with pytest.raises(CannotStart) as caught:
        read(9)
    assert describe_failure(caught.value) == (
        2,
        "cannot start: init_from 'run:9': run 9 has no checkpoint left",
    )


def test_the_server_marks_the_best_checkpoint_by_eval_return(client: TestClient, settings: Settings) -> None:
    # What the worker's reader relies on: the listing says which checkpoint is the run's best.
    run_id = run_of(client, sac())
    for step, value in ((1000, -900.0), (2000, -150.0), (3000, -400.0)):
        register_checkpoint(client, settings, run_id, step=step, metrics={"eval/return": value})
    listed = client.get(f"/api/runs/{run_id}/checkpoints").json()
    best = [c["step"] for c in listed if "best" in (c["kept_reason"] or "")]
    assert best == [2000]
