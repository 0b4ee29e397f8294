"""POST /api/jobs checks `warm_start.replay_from` (issue 16): what a worker could not use is a 422 that says why.

A demos file whose observation or action shapes are not the env's is refused naming both shapes; a `run:ID`
that is unknown, not SAC, saved no replay buffer, or has no checkpoint left is refused saying what is missing.
A run records the data it started from in its config, and Compare groups by it ("cold vs warm").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from metric_series import columnar_body

from rl.demos import Demos, save_demos
from server.settings import Settings


def demos_file(path: Path, *, obs_dim: int, action_shape: tuple[int, ...] = (1,)) -> Path:
    """Two 3-step episodes with the given shapes."""
    return save_demos(
        Demos(
            observations=np.zeros((8, obs_dim), dtype=np.float32),
            actions=np.zeros((6, *action_shape), dtype=np.float32 if action_shape else np.int64),
            rewards=np.zeros(6, dtype=np.float32),
            terminations=np.zeros(6, dtype=bool),
            truncations=np.asarray([False, False, True] * 2),
            episode_lengths=np.asarray([3, 3]),
            metadata={"env": {"id": "Recorded-v0"}},
        ),
        path,
    )


def sac(env_id: str = "Pendulum-v1", **top: Any) -> dict[str, Any]:
    return {
        "algo": "sac",
        "env": {"id": env_id},
        "total_timesteps": 1000,
        "sac": {"learning_starts": 100, "buffer_size": 1000},
        **top,
    }


def submit(client: TestClient, config: dict[str, Any]) -> Any:
    return client.post("/api/jobs", json={"config": config}, headers=client.auth_headers)  # type: ignore[attr-defined]


def refusal(answer: Any) -> str:
    assert answer.status_code == 422, answer.text
    return str(answer.json())


def test_demos_that_fit_the_env_are_accepted_and_the_run_records_them(
    client: TestClient, tmp_path: Path
) -> None:
    path = demos_file(tmp_path / "pendulum.npz", obs_dim=3)
    answer = submit(client, sac(warm_start={"replay_from": [f"demos:{path}"], "replay_mix": "preload"}))
    assert answer.status_code == 201, answer.text
    run = client.get(f"/api/runs/{answer.json()['jobs'][0]['run_id']}").json()
    assert run["config"]["warm_start"] == {"replay_from": [f"demos:{path}"], "replay_mix": "preload"}


def test_demos_of_other_shapes_are_refused_naming_both_shapes(client: TestClient, tmp_path: Path) -> None:
    path = demos_file(tmp_path / "other.npz", obs_dim=2)
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"demos:{path}"]})))
    assert "observation shape [2] in the file, [3] in the env" in text
    assert "recorded on Recorded-v0" in text
    assert "'warm_start', 'replay_from', 0" in text  # the entry is named where pydantic would name it
    cartpole = demos_file(tmp_path / "cart.npz", obs_dim=4, action_shape=())
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"demos:{cartpole}"]})))
    assert (
        "observation shape [4] in the file, [3] in the env; action shape [] in the file, [1] in the env"
        in text
    )


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("demos:relative/pendulum.npz", "give the file's absolute path"),
        ("demos:/nowhere/pendulum.npz", "demos file not found: /nowhere/pendulum.npz"),
    ],
)
def test_a_demos_source_the_server_cannot_read_is_refused(
    client: TestClient, source: str, message: str
) -> None:
    assert message in refusal(submit(client, sac(warm_start={"replay_from": [source]})))


def test_a_file_that_is_not_demos_is_refused(client: TestClient, tmp_path: Path) -> None:
    (tmp_path / "notes.npz").write_text("not a zip")
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"demos:{tmp_path / 'notes.npz'}"]})))
    assert "not a NumPy .npz" in text


def run_of(client: TestClient, config: dict[str, Any]) -> int:
    answer = submit(client, config)
    assert answer.status_code == 201, answer.text
    return int(answer.json()["jobs"][0]["run_id"])


def register_checkpoint(client: TestClient, settings: Settings, run_id: int) -> None:
    path = Path(settings.artifacts) / "runs" / str(run_id) / "step_000000001000.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"checkpoint")
    answer = client.post(
        f"/api/runs/{run_id}/checkpoints",
        json={"step": 1000, "path": str(path), "metrics": {}},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert answer.status_code == 201, answer.text


def test_a_run_source_is_refused_saying_what_it_lacks(client: TestClient, settings: Settings) -> None:
    assert "replay_from 'run:999999': no such run" in refusal(
        submit(client, sac(warm_start={"replay_from": ["run:999999"]}))
    )
    ppo = run_of(client, {"algo": "ppo", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000})
    assert f"run {ppo} is a PPO run" in refusal(
        submit(client, sac(warm_start={"replay_from": [f"run:{ppo}"]}))
    )
    no_replay = run_of(client, sac())
    register_checkpoint(client, settings, no_replay)
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"run:{no_replay}"]})))
    assert f"run {no_replay} saved no replay buffer (its checkpoint.save_replay is false)" in text
    saving = run_of(client, sac(checkpoint={"save_replay": True}))
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"run:{saving}"]})))
    assert f"run {saving} has no checkpoint on disk to read its replay buffer from" in text
    register_checkpoint(client, settings, saving)
    assert submit(client, sac(warm_start={"replay_from": [f"run:{saving}"]})).status_code == 201


def test_a_run_source_of_another_env_is_refused_naming_both_shapes(
    client: TestClient, settings: Settings
) -> None:
    other = run_of(client, sac("MountainCarContinuous-v0", checkpoint={"save_replay": True}))
    register_checkpoint(client, settings, other)
    text = refusal(submit(client, sac(warm_start={"replay_from": [f"run:{other}"]})))
    assert f"run {other} trained on MountainCarContinuous-v0 with observations [2] and actions [1]" in text
    assert "the env has observations [3] and actions [1]" in text


def test_compare_groups_cold_and_warm_runs_by_the_data_they_started_from(
    client: TestClient, tmp_path: Path
) -> None:
    path = demos_file(tmp_path / "pendulum.npz", obs_dim=3)
    cold = [run_of(client, sac(seed=seed)) for seed in (1, 2)]
    warm = [run_of(client, sac(seed=seed, warm_start={"replay_from": [f"demos:{path}"]})) for seed in (1, 2)]
    for rid in cold + warm:
        body = columnar_body({"eval/return": [(0, -1000.0), (1000, -200.0 if rid in warm else -800.0)]})
        answer = client.post(f"/api/runs/{rid}/metrics", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
        assert answer.status_code == 200, answer.text
    ids = ",".join(str(r) for r in cold + warm)
    answer = client.get(f"/api/compare?run_ids={ids}&group_by=warm_start.replay_from&metric=eval/return")
    assert answer.status_code == 200, answer.text
    groups = {g["label"]: sorted(g["run_ids"]) for g in answer.json()["groups"]}
    assert groups == {"warm_start.replay_from=[]": cold, f'warm_start.replay_from=["demos:{path}"]': warm}
    # Asked for nothing, Compare finds the field that differs on its own.
    default = client.get(f"/api/compare?run_ids={ids}&metric=eval/return").json()
    assert sorted(sorted(g["run_ids"]) for g in default["groups"]) == sorted([cold, warm])
