"""The claim loop driven with fakes: no network, no child process, no real time passing."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Mapping
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from canary.errors import LeaseLost, ServerError, ServerUnavailable
from workers.claimed import ClaimedJob, ClaimError, Resume
from workers.loop import ChildExit, Worker, decide_report, heartbeat_interval_for


class Clock:
    """A fake monotonic clock; sleeping advances it and lets the fake child make progress."""

    def __init__(self) -> None:
        self.now = 0.0
        self.on_sleep: list[Callable[[float], None]] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        for hook in self.on_sleep:
            hook(self.now)


class FakeExecution:
    """A child that trains for `duration` fake seconds, obeys stops after `stop_delay`, or ignores them."""

    def __init__(
        self,
        clock: Clock,
        *,
        duration: float = 10.0,
        returncode: int = 0,
        stderr: str = "",
        obeys: bool = True,
        stop_delay: float = 1.0,
    ) -> None:
        self.clock = clock
        self.started = clock.now
        self.duration = duration
        self.final_code = returncode
        self.stderr = stderr
        self.obeys = obeys
        self.stop_delay = stop_delay
        self.requests: list[str] = []
        self.stop_at: float | None = None
        self.killed = False
        self.code: int | None = None
        self.outcome = "finished"

    def poll(self) -> int | None:
        if self.code is not None:
            return self.code
        if self.stop_at is not None and self.clock.now >= self.stop_at:
            self.code, self.outcome = 0, self.requests[-1]
        elif self.clock.now - self.started >= self.duration:
            self.code = self.final_code
        return self.code

    def request_stop(self, reason: str) -> None:
        self.requests.append(reason)
        if self.obeys:
            self.stop_at = self.clock.now + self.stop_delay

    def kill(self) -> None:
        self.killed = True
        if self.code is None:
            self.code = -signal.SIGKILL

    def last_step(self) -> int | None:
        return int((self.clock.now - self.started) * 100)

    def collect(self) -> ChildExit:
        assert self.code is not None
        result = None
        if self.code == 0:
            result = {
                "outcome": self.outcome,
                "step": self.last_step(),
                "summary": {"final_step": self.last_step()},
            }
        return ChildExit(returncode=self.code, result=result, stderr_tail=self.stderr)


class FakeExecutor:
    def __init__(self, clock: Clock, **child: Any) -> None:
        self.clock = clock
        self.child = child
        self.started: list[ClaimedJob] = []
        self.executions: list[FakeExecution] = []

    def start(self, job: ClaimedJob) -> FakeExecution:
        self.started.append(job)
        execution = FakeExecution(self.clock, **self.child)
        self.executions.append(execution)
        return execution


class FakeClient:
    """A queue of jobs and a scripted heartbeat; records every report."""

    def __init__(
        self, jobs: list[dict[str, Any]], heartbeat: Callable[[int], dict[str, Any]] | None = None
    ) -> None:
        self.jobs = list(jobs)
        self.heartbeat_script = heartbeat or (lambda n: {"action": "continue"})
        self.beats: list[tuple[int, int | None]] = []
        self.leases: list[float | None] = []  # what each claim and heartbeat asked for
        self.completed: list[dict[str, Any]] = []
        self.released: list[tuple[int, str]] = []
        self.claims = 0
        self.claim_errors: list[Exception] = []
        self.complete_errors: list[Exception] = []

    def claim(
        self, worker_id: str, name: str | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any] | None:
        self.leases.append(lease_seconds)
        self.claims += 1
        if self.claim_errors:
            raise self.claim_errors.pop(0)
        return self.jobs.pop(0) if self.jobs else None

    def heartbeat(
        self, worker_id: str, job_id: int, step: int | None = None, lease_seconds: float | None = None
    ) -> dict[str, Any]:
        self.beats.append((job_id, step))
        self.leases.append(lease_seconds)
        return self.heartbeat_script(len(self.beats))

    def complete_job(
        self,
        job_id: int,
        worker_id: str,
        status: str,
        error: str | None = None,
        summary: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        if self.complete_errors:
            raise self.complete_errors.pop(0)
        self.completed.append(
            {"id": job_id, "status": status, "error": error, "summary": dict(summary or {})}
        )
        return {"id": job_id, "status": status}

    def release_job(self, job_id: int, worker_id: str, reason: str) -> dict[str, Any]:
        self.released.append((job_id, reason))
        return {"id": job_id, "status": "queued"}


def job(job_id: int, **extra: Any) -> dict[str, Any]:
    return {"id": job_id, "run_id": 100 + job_id, "attempt": 1, "config": {}, "resume": None, **extra}


def make(
    client: FakeClient, clock: Clock, *, lease_seconds: float | None = None, **child: Any
) -> tuple[Worker, FakeExecutor]:
    executor = FakeExecutor(clock, **child)
    worker = Worker(
        client,
        executor,
        worker_id="w1",
        burst=True,
        heartbeat_interval=2.0,
        tick=0.5,
        stop_grace=5.0,
        clock=clock,
        sleep=clock.sleep,
        lease_seconds=lease_seconds,
    )
    return worker, executor


def test_job_that_finishes_is_completed_succeeded_with_heartbeats_carrying_the_step() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    worker, executor = make(client, clock, duration=7.0)
    assert worker.run() == 0
    assert [c["status"] for c in client.completed] == ["succeeded"]
    assert client.completed[0]["summary"]["final_step"] == 700
    steps = [step for _, step in client.beats]
    assert len(steps) == 3
    assert steps == sorted(steps)
    assert steps[0] == 200
    assert client.claims == 2  # the second claim found the queue empty, and burst exited
    assert executor.executions[0].requests == []


def test_heartbeats_renew_for_the_lease_the_worker_claimed_with() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    worker, _ = make(client, clock, duration=7.0, lease_seconds=120.0)
    assert worker.run() == 0
    assert len(client.beats) == 3
    assert client.leases == [120.0] * 5  # 2 claims, 3 heartbeats


def test_training_error_fails_the_job_with_the_stderr_tail() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    tail = 'Traceback (most recent call last):\n  File "ppo.py", line 9\nRuntimeError: loss is NaN'
    worker, _ = make(client, clock, duration=3.0, returncode=1, stderr=tail)
    worker.run()
    assert client.completed == [{"id": 1, "status": "failed", "error": tail, "summary": {}}]


def test_cancel_from_heartbeat_is_passed_to_the_child_and_reported_cancelled() -> None:
    clock = Clock()
    client = FakeClient([job(1)], heartbeat=lambda n: {"action": "cancel" if n >= 2 else "continue"})
    worker, executor = make(client, clock, duration=100.0)
    worker.run()
    assert executor.executions[0].requests == ["cancel"]
    assert [c["status"] for c in client.completed] == ["cancelled"]
    assert clock.now < 10  # it did not train to the end


def test_stop_is_reported_stopped_and_marked_stopped_early() -> None:
    clock = Clock()
    client = FakeClient([job(1)], heartbeat=lambda n: {"action": "stop"})
    worker, _ = make(client, clock, duration=100.0)
    worker.run()
    assert client.completed[0]["status"] == "stopped"
    assert client.completed[0]["summary"]["stopped_early"] is True


def test_a_child_ignoring_a_stop_is_killed_after_the_grace_period_and_reported_stopped() -> None:
    clock = Clock()
    client = FakeClient([job(1)], heartbeat=lambda n: {"action": "stop"})
    worker, executor = make(client, clock, duration=100.0, obeys=False)
    worker.run()
    assert executor.executions[0].killed
    assert client.completed[0]["status"] == "stopped"
    assert client.completed[0]["summary"] == {"stopped_early": True, "killed_after_grace": True}


def test_a_cancel_overrides_an_earlier_stop() -> None:
    clock = Clock()
    client = FakeClient([job(1)], heartbeat=lambda n: {"action": "stop" if n == 1 else "cancel"})
    worker, executor = make(client, clock, duration=100.0, obeys=False)
    worker.run()
    assert executor.executions[0].requests == ["stop", "cancel"]
    assert client.completed[0]["status"] == "cancelled"


def test_lease_lost_kills_the_child_and_reports_nothing() -> None:
    clock = Clock()

    def beat(n: int) -> dict[str, Any]:
        if n == 2:
            raise LeaseLost("POST /api/workers/heartbeat -> 409: lost", status=409)
        return {"action": "continue"}

    client = FakeClient([job(1)], heartbeat=beat)
    worker, executor = make(client, clock, duration=100.0)
    worker.run()
    assert executor.executions[0].killed
    assert client.completed == []
    assert client.released == []
    assert worker.reports[0][1].kind == "none"


def test_heartbeat_outage_keeps_training() -> None:
    clock = Clock()

    def beat(n: int) -> dict[str, Any]:
        if n in (1, 2):
            raise ServerUnavailable("cannot reach the server")
        return {"action": "continue"}

    client = FakeClient([job(1)], heartbeat=beat)
    worker, executor = make(client, clock, duration=9.0)
    worker.run()
    assert not executor.executions[0].killed
    assert client.completed[0]["status"] == "succeeded"


def test_shutdown_mid_job_asks_the_child_to_release_then_releases_the_job_and_exits() -> None:
    clock = Clock()
    client = FakeClient([job(1), job(2)])
    worker, executor = make(client, clock, duration=100.0)
    worker.burst = False
    clock.on_sleep.append(lambda now: worker.request_shutdown() if now == 3.0 else None)
    assert worker.run() == 0
    assert executor.executions[0].requests == ["release"]
    assert client.released == [(1, "worker shutting down")]
    assert client.completed == []
    assert client.claims == 1  # job 2 stays queued for another worker


def test_second_shutdown_request_kills_a_child_that_is_slow_to_stop_and_still_releases() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    worker, executor = make(client, clock, duration=100.0, obeys=False)
    clock.on_sleep.append(lambda now: worker.request_shutdown() if now in (1.0, 2.0) else None)
    worker.run()
    assert executor.executions[0].killed
    assert client.released == [(1, "worker shutting down (training did not stop in time)")]


def test_child_ignoring_a_cancel_is_killed_after_the_grace_period() -> None:
    clock = Clock()
    client = FakeClient([job(1)], heartbeat=lambda n: {"action": "cancel"})
    worker, executor = make(client, clock, duration=100.0, obeys=False)
    worker.run()
    assert executor.executions[0].killed
    assert client.completed[0]["status"] == "cancelled"
    assert client.completed[0]["summary"] == {"killed_after_grace": True}


def test_rollback_restarts_the_child_from_the_checkpoint_the_heartbeat_names() -> None:
    clock = Clock()
    target = {"checkpoint_id": 7, "path": "/ckpt_2000.pt", "step": 2000}
    client = FakeClient(
        [job(1)],
        heartbeat=lambda n: (
            {"action": "rollback", "rollback_to": target} if n == 2 else {"action": "continue"}
        ),
    )
    worker, executor = make(client, clock, duration=12.0)
    worker.run()
    assert len(executor.started) == 2
    assert executor.executions[0].requests == ["rollback"]
    assert executor.started[1].resume == Resume(**target)
    assert executor.started[1].rollbacks == 1
    assert [c["status"] for c in client.completed] == ["succeeded"]
    assert client.released == []


def test_child_killed_by_a_signal_we_did_not_send_fails_the_job_naming_it() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    worker, _ = make(client, clock, duration=2.0, returncode=-signal.SIGKILL)
    worker.run()
    assert client.completed[0]["status"] == "failed"
    assert "killed by SIGKILL" in client.completed[0]["error"]
    assert "out-of-memory" in client.completed[0]["error"]


def test_max_jobs_stops_after_that_many() -> None:
    clock = Clock()
    client = FakeClient([job(1), job(2), job(3)])
    worker, _ = make(client, clock, duration=1.0)
    worker.burst, worker.max_jobs = False, 2
    worker.run()
    assert [c["id"] for c in client.completed] == [1, 2]
    assert len(client.jobs) == 1


def test_without_burst_an_empty_queue_is_polled_until_a_job_arrives() -> None:
    clock = Clock()
    client = FakeClient([])
    worker, _ = make(client, clock, duration=1.0)
    worker.burst, worker.max_jobs = False, 1
    clock.on_sleep.append(lambda now: client.jobs.append(job(5)) if now == 3.0 else None)
    worker.run()
    assert client.claims == 4
    assert [c["id"] for c in client.completed] == [5]


def test_claim_outage_backs_off_and_retries() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    client.claim_errors = [ServerUnavailable("down"), ServerUnavailable("down")]
    worker, _ = make(client, clock, duration=1.0)
    worker.run()
    assert client.claims == 4
    assert client.completed[0]["status"] == "succeeded"


def test_report_is_retried_while_the_server_is_unreachable() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    client.complete_errors = [ServerUnavailable("down"), ServerUnavailable("down")]
    worker, _ = make(client, clock, duration=1.0)
    worker.run()
    assert [c["status"] for c in client.completed] == ["succeeded"]


def test_refused_claim_is_an_error_not_a_retry() -> None:
    clock = Clock()
    client = FakeClient([job(1)])
    client.claim_errors = [ServerError("POST /api/workers/claim -> 401: invalid token", status=401)]
    worker, _ = make(client, clock)
    with pytest.raises(ServerError, match="invalid token"):
        worker.run()


def test_sigterm_requests_shutdown_and_handlers_are_restored() -> None:
    clock = Clock()
    worker, _ = make(FakeClient([]), clock)
    before = signal.getsignal(signal.SIGTERM)
    restore = worker.install_signal_handlers()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert worker._shutdown
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) == before


def test_decide_report_for_clean_outcomes_and_bad_ones() -> None:
    def clean(outcome: str) -> ChildExit:
        return ChildExit(0, {"outcome": outcome, "summary": {}}, "")

    assert (
        decide_report(clean("release"), requested="release", lease_lost=False, killed=False).kind == "release"
    )
    assert (
        decide_report(clean("finished"), requested="cancel", lease_lost=False, killed=False).status
        == "succeeded"
    )
    weird = decide_report(clean("exploded"), requested=None, lease_lost=False, killed=False)
    assert weird.status == "failed"
    assert "exploded" in (weird.error or "")
    silent = decide_report(ChildExit(0, None, ""), requested=None, lease_lost=False, killed=False)
    assert silent.status == "failed"
    assert "without reporting" in (silent.error or "")
    bare = decide_report(ChildExit(3, None, ""), requested=None, lease_lost=False, killed=False)
    assert bare.error == "training process exited with code 3"
    long_tail = decide_report(
        ChildExit(1, None, "x" * 10_000), requested=None, lease_lost=False, killed=False
    )
    assert len(long_tail.error or "") == 4000
    assert (long_tail.error or "").startswith("…")


def test_heartbeat_interval_fits_three_beats_in_a_short_lease() -> None:
    now = datetime(2025, 1, 1, tzinfo=UTC)
    assert heartbeat_interval_for(ClaimedJob.from_claim(job(1)), 5.0) == 5.0
    assert heartbeat_interval_for(ClaimedJob.from_claim(job(1, heartbeat_seconds=2)), 5.0) == 2.0
    expires = (now + timedelta(seconds=6)).isoformat()
    in_six = ClaimedJob.from_claim(job(1, lease_expires_at=expires))
    assert heartbeat_interval_for(in_six, 5.0, now=now) == 2.0
    naive = ClaimedJob.from_claim(job(1, lease_expires_at=expires.removesuffix("+00:00")))
    assert heartbeat_interval_for(naive, 5.0, now=now) == 2.0  # a lease without a zone is UTC
    skewed = ClaimedJob.from_claim(job(1, lease_expires_at=(now - timedelta(hours=5)).isoformat()))
    assert heartbeat_interval_for(skewed, 5.0, now=now) == 5.0


def test_bad_settings_are_refused_by_name() -> None:
    clock = Clock()
    with pytest.raises(ValueError, match="max_jobs"):
        Worker(FakeClient([]), FakeExecutor(clock), max_jobs=0)
    with pytest.raises(ValueError, match="heartbeat_interval"):
        Worker(FakeClient([]), FakeExecutor(clock), heartbeat_interval=0)


def test_a_claim_answer_is_typed_once_and_a_malformed_one_is_refused_naming_the_field() -> None:
    clock = Clock()
    worker, executor = make(
        FakeClient([job(1, lease_expires_at="2025-01-01T00:00:06Z", unknown="ignored")]), clock
    )
    worker.run()
    claimed = executor.started[0]
    assert isinstance(claimed, ClaimedJob)
    assert claimed.id == 1
    assert claimed.run_id == 101
    assert claimed.lease_expires_at == datetime(2025, 1, 1, 0, 0, 6, tzinfo=UTC)
    broken, _ = make(FakeClient([{"id": "one", "run_id": 1, "config": {}}]), clock)
    with pytest.raises(ClaimError, match=r"claim answer .*id: "):
        broken.run()


def test_the_training_task_reaches_the_child_as_one_json_object_and_back() -> None:
    import json

    from workers.claimed import TrainingTask

    claimed = ClaimedJob.from_claim(
        job(
            3,
            artifact_dir="/data/runs/103",
            resume={"checkpoint_id": 2, "path": "/data/runs/103/c.pt", "step": 9},
        )
    ).under_artifact_root("/mnt/shared")
    task = TrainingTask(
        job=claimed,
        server="http://127.0.0.1:9",
        token="t",
        control_dir="/data/runs/103/attempts/a",
        parent_pid=7,
    )
    wire = json.loads(json.dumps(task.to_wire()))
    assert TrainingTask.from_wire(wire) == task
    assert wire["job"]["artifact_dir"] == "/mnt/shared/runs/103"
    assert wire["job"]["server_artifact_dir"] == "/data/runs/103"
    with pytest.raises(ClaimError, match="control_dir"):
        TrainingTask.from_wire({"job": wire["job"], "server": "http://127.0.0.1:9"})


def test_a_rollback_naming_no_usable_checkpoint_restarts_from_the_start() -> None:
    clock = Clock()
    client = FakeClient(
        [job(1)],
        heartbeat=lambda n: (
            {"action": "rollback", "rollback_to": {"step": 5}} if n == 2 else {"action": "continue"}
        ),
    )
    worker, executor = make(client, clock, duration=12.0)
    worker.run()
    assert len(executor.started) == 2
    assert executor.started[1].resume is None
    assert executor.started[1].rollbacks == 1
