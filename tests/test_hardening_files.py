"""Files the server or a worker touches because a request named them: only the run's own, never another's.

Checkpoint paths are confined to the run's artifact directory at registration (422 otherwise, a NUL byte
included), retention deletes only files it can prove are the run's, and a resume reads only a checkpoint
inside the artifact store, with an unpickler that builds no objects.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import pytest
import torch
from fastapi.testclient import TestClient

from rl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from server.models import Checkpoint, utcnow
from workers.child import describe_failure, run_training
from workers.claimed import ClaimedJob, TrainingTask
from workers.control import ControlFiles
from workers.sink import StopFlag


def make_run(client: TestClient, keep_last: int = 1) -> int:
    body = {"project": "p", "config": {"checkpoint": {"keep_last": keep_last}}}
    answer = client.post("/api/runs", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert answer.status_code == 201, answer.text
    return int(answer.json()["id"])


def register(client: TestClient, run_id: int, step: int, path: str) -> Any:
    return client.post(
        f"/api/runs/{run_id}/checkpoints",
        json={"step": step, "path": path},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )


def run_dir(settings: Any, run_id: int) -> Path:
    directory = Path(settings.artifacts) / "runs" / str(run_id)
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def test_a_checkpoint_path_outside_its_run_is_refused_with_422(client: TestClient, settings: Any) -> None:
    mine, other = make_run(client), make_run(client)
    theirs = run_dir(settings, other)
    (theirs / "ckpt_1.pt").write_bytes(b"theirs")
    for path in (
        str(theirs),
        str(theirs / "ckpt_1.pt"),
        f"../{other}/ckpt_1.pt",
        "../../../token",
        str(settings.artifacts),
        str(run_dir(settings, mine)),
        "/etc/passwd",
    ):
        answer = register(client, mine, 1, path)
        assert answer.status_code == 422, (path, answer.text)
        detail = answer.json()["detail"][0]
        assert detail["loc"] == ["body", "path"], detail
        assert "outside run" in detail["msg"], detail
    assert client.get(f"/api/runs/{mine}/checkpoints").json() == []


def test_retention_never_deletes_another_runs_files(client: TestClient, settings: Any) -> None:
    mine, other = make_run(client, keep_last=1), make_run(client)
    theirs = run_dir(settings, other)
    (theirs / "ckpt_1.pt").write_bytes(b"theirs")
    (theirs / "recordings").mkdir()
    # The request: a relative "runs/<id>" is taken inside this run's own directory now.
    assert register(client, mine, 1, f"runs/{other}").status_code == 201
    assert register(client, mine, 2, f"runs/{other}/ckpt_1.pt").status_code == 201
    for step in (3, 4):
        (run_dir(settings, mine) / f"ckpt_{step}.pt").write_bytes(b"mine")
        assert register(client, mine, step, f"ckpt_{step}.pt").status_code == 201
    assert [c["step"] for c in client.get(f"/api/runs/{mine}/checkpoints").json()] == [4]
    assert (theirs / "ckpt_1.pt").read_bytes() == b"theirs"
    assert (theirs / "recordings").is_dir()
    assert not (run_dir(settings, mine) / "ckpt_3.pt").exists()  # its own dropped file does go
    assert (run_dir(settings, mine) / "ckpt_4.pt").exists()


def test_a_symlink_out_of_the_run_directory_is_refused(client: TestClient, settings: Any) -> None:
    mine, other = make_run(client), make_run(client)
    target = run_dir(settings, other) / "ckpt_1.pt"
    target.write_bytes(b"theirs")
    os.symlink(target, run_dir(settings, mine) / "link.pt")
    os.symlink(run_dir(settings, other), run_dir(settings, mine) / "linked-dir")
    for path in ("link.pt", "linked-dir/ckpt_1.pt", str(run_dir(settings, mine) / "link.pt")):
        assert register(client, mine, 1, path).status_code == 422, path


def test_a_link_made_after_registration_is_not_followed_by_retention(
    client: TestClient, settings: Any
) -> None:
    mine, other = make_run(client, keep_last=1), make_run(client)
    precious = run_dir(settings, other) / "ckpt_1.pt"
    precious.write_bytes(b"theirs")
    path = run_dir(settings, mine) / "ckpt_1.pt"
    path.write_bytes(b"mine")
    assert register(client, mine, 1, str(path)).status_code == 201
    path.unlink()
    os.symlink(precious, path)  # swapped for a link once registered
    assert register(client, mine, 2, "ckpt_2.pt").status_code == 201
    assert precious.read_bytes() == b"theirs"


def test_a_nul_byte_is_a_422_and_later_registrations_still_work(client: TestClient, settings: Any) -> None:
    run_id = make_run(client, keep_last=1)
    answer = register(client, run_id, 1, "ckpt\x00.pt")
    assert answer.status_code == 422
    assert "NUL" in answer.json()["detail"][0]["msg"]
    assert register(client, run_id, 2, "ckpt_2.pt").status_code == 201
    assert register(client, run_id, 3, "ckpt_3.pt").status_code == 201


def test_rows_stored_before_paths_were_checked_do_not_break_retention(
    client: TestClient, settings: Any, tmp_path: Path
) -> None:
    run_id = make_run(client, keep_last=1)
    outside = tmp_path / "precious.pt"
    outside.write_bytes(b"keep me")
    with client.app.state.db.write() as session:  # type: ignore[attr-defined]
        for step, path in ((1, "bad\x00path"), (2, str(outside)), (3, str(tmp_path))):
            session.add(Checkpoint(run_id=run_id, step=step, path=path, metrics={}, created_at=utcnow()))
    assert register(client, run_id, 4, "ckpt_4.pt").status_code == 201
    assert register(client, run_id, 5, "ckpt_5.pt").status_code == 201
    assert [c["step"] for c in client.get(f"/api/runs/{run_id}/checkpoints").json()] == [5]
    assert outside.read_bytes() == b"keep me"
    assert tmp_path.is_dir()


def test_a_workers_own_shared_root_is_accepted_only_in_the_runs_layout(client: TestClient) -> None:
    run_id = make_run(client)
    assert register(client, run_id, 1, f"/mnt/shared/runs/{run_id}/ckpt_1.pt").status_code == 201
    for path in (f"/mnt/shared/runs/{run_id + 1}/ckpt_1.pt", "/mnt/shared/ckpt_1.pt", f"/mnt/runs/{run_id}"):
        assert register(client, run_id, 2, path).status_code == 422, path


def test_a_resume_reads_only_a_checkpoint_inside_the_artifact_store(tmp_path: Path) -> None:
    from rl.checkpoint import confined_checkpoint

    store = tmp_path / "artifacts"
    inside = save_checkpoint({"step": 3}, store / "runs" / "7" / "ckpt_3.pt")
    outside = save_checkpoint({"step": 3}, tmp_path / "elsewhere" / "ckpt_3.pt")
    os.symlink(outside, store / "runs" / "7" / "link.pt")
    assert confined_checkpoint(inside, [store]) == inside.resolve()
    for path in (outside, store / "runs" / "7" / "link.pt", store / "runs" / "7", store / "token"):
        with pytest.raises(CheckpointError, match="outside the artifact store"):
            confined_checkpoint(path, [store])
    job = ClaimedJob(id=1, run_id=7, config={}, artifact_dir=str(store / "runs" / "7"))
    assert job.under_artifact_root(tmp_path / "shared").artifact_stores() == [
        (tmp_path / "shared").resolve(),
        store,
    ]


def test_a_job_resuming_from_a_path_outside_the_store_cannot_start(tmp_path: Path) -> None:
    outside = save_checkpoint({"step": 3, "algo": "ppo"}, tmp_path / "elsewhere" / "ckpt_3.pt")
    store = tmp_path / "artifacts"
    job = {
        "id": 1,
        "run_id": 7,
        "config": {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 64},
        "artifact_dir": str(store / "runs" / "7"),
        "resume": {"checkpoint_id": 1, "path": str(outside), "step": 3},
    }
    files = ControlFiles(tmp_path / "control")
    files.directory.mkdir()
    payload = {"job": job, "server": "http://127.0.0.1:9", "token": "t", "control_dir": str(files.directory)}
    with pytest.raises(CheckpointError) as caught:
        run_training(TrainingTask.from_wire(payload), files=files, stop=StopFlag(files))
    code, text = describe_failure(caught.value)
    assert code == 2
    assert text.startswith("cannot start: checkpoint")
    assert "outside the artifact store" in text


class _Payload:
    """Pickles to a call of Path.write_text: loading it with a full unpickler writes a file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.marker, "code ran"))


def test_loading_a_checkpoint_never_runs_code_from_the_file(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "runs" / "1" / "ckpt.pt"
    path.parent.mkdir(parents=True)
    torch.save({"step": 1, "payload": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(path)
    assert not marker.exists()
    pickled = tmp_path / "plain.pt"
    pickled.write_bytes(pickle.dumps({"step": 1, "payload": _Payload(marker)}))
    with pytest.raises(CheckpointError):
        load_checkpoint(pickled)
    assert not marker.exists()


def test_a_real_checkpoint_with_numpy_rng_state_loads_with_the_safe_unpickler(tmp_path: Path) -> None:
    from rl.seeding import get_rng_state

    rng = get_rng_state()
    state = {"step": 2, "rng": rng, "env_state": b"opaque", "clock": {"rollout": 1.5}}
    loaded = load_checkpoint(save_checkpoint(state, tmp_path / "ckpt.pt"))
    assert loaded["rng"]["numpy"][0] == "MT19937"
    assert (loaded["rng"]["numpy"][1] == rng["numpy"][1]).all()
    assert loaded["env_state"] == b"opaque"
    assert torch.equal(loaded["rng"]["torch"], rng["torch"])
