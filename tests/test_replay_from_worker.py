"""How a worker reads a `run:ID` replay source (issue 16): the run's newest checkpoint, from the artifact store.

The server client is a stand-in that lists checkpoints as the API does; the checkpoint files are real.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from rl.checkpoint import CheckpointError, save_checkpoint
from rl.replay import ReplayBuffer
from workers.child import CannotStart, describe_failure, run_replay_reader
from workers.claimed import ClaimedJob


class ListingClient:
    """Answers list_checkpoints like the server: the run's checkpoints, oldest first."""

    def __init__(self, listed: dict[int, list[dict[str, Any]]]) -> None:
        self.listed = listed

    def list_checkpoints(self, run_id: int) -> list[dict[str, Any]]:
        return self.listed.get(run_id, [])


def replay_state(value: float) -> dict[str, Any]:
    buffer = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=4, num_envs=1)
    buffer.add(
        torch.full((1, 2), value), torch.zeros(1, 1), torch.zeros(1), torch.zeros(1, 2), torch.zeros(1)
    )
    return buffer.state_dict()


def job_in(store: Path) -> ClaimedJob:
    return ClaimedJob(id=1, run_id=50, config={}, artifact_dir=str(store / "runs" / "50"))


def test_the_reader_takes_the_newest_checkpoint_of_the_named_run(tmp_path: Path) -> None:
    store = tmp_path / "artifacts"
    old = save_checkpoint({"step": 10, "replay": replay_state(1.0)}, store / "runs" / "7" / "step_10.pt")
    new = save_checkpoint({"step": 20, "replay": replay_state(2.0)}, store / "runs" / "7" / "step_20.pt")
    client = ListingClient(
        {7: [{"id": 3, "step": 10, "path": str(old)}, {"id": 4, "step": 20, "path": str(new)}]}
    )
    read = run_replay_reader(client, job_in(store))  # type: ignore[arg-type]
    state = read(7)
    assert float(state["obs"][0, 0, 0]) == 2.0
    assert state["from_checkpoint"] == {"id": 4, "step": 20}


def test_the_reader_says_what_is_missing(tmp_path: Path) -> None:
    store = tmp_path / "artifacts"
    bare = save_checkpoint({"step": 5, "replay": None}, store / "runs" / "8" / "step_5.pt")
    outside = save_checkpoint({"step": 5, "replay": replay_state(1.0)}, tmp_path / "elsewhere" / "step_5.pt")
    client = ListingClient(
        {8: [{"id": 9, "step": 5, "path": str(bare)}], 9: [{"id": 10, "step": 5, "path": str(outside)}]}
    )
    read = run_replay_reader(client, job_in(store))  # type: ignore[arg-type]
    with pytest.raises(CannotStart, match="run 6 has no checkpoint left"):
        read(6)
    with pytest.raises(CannotStart, match=r"checkpoint 9 \(step 5\) holds no replay buffer") as caught:
        read(8)
    code, text = describe_failure(caught.value)
    assert code == 2  # the job cannot start: one line, not a traceback
    assert text.startswith("cannot start: replay_from 'run:8'")
    with pytest.raises(CheckpointError, match="outside the artifact store"):
        read(9)
