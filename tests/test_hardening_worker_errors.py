"""A failed job's error is what the training child reported, never whatever a library printed on stderr.

On a fresh machine a library's first-run notice (matplotlib's "generated new fontManager") reached stderr
before the child's one-line reason and became part of the job's error. The child now writes its failure in
`result.json`; stderr is only the fallback for a child that died before it could.
"""

from __future__ import annotations

import stat
import sys
from pathlib import Path

from workers.claimed import ClaimedJob
from workers.executors.local import LocalExecutor
from workers.loop import ChildExit, decide_report

NOISE = "INFO matplotlib.font_manager: generated new fontManager"


def noisy_python(tmp_path: Path) -> str:
    """A Python that prints a library's log line on stderr before it runs anything, as a first run does."""
    script = tmp_path / "noisy-python"
    script.write_text(f'#!/bin/sh\necho "{NOISE}" >&2\nexec "{sys.executable}" "$@"\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return str(script)


def test_a_child_that_prints_noise_before_it_cannot_start_fails_with_its_own_one_line(tmp_path: Path) -> None:
    executor = LocalExecutor(server="http://127.0.0.1:9", token="t", python=noisy_python(tmp_path))
    job = {
        "id": 1,
        "run_id": 1,
        "attempt": 1,
        "config": {"algo": "nope"},
        "artifact_dir": str(tmp_path / "runs" / "1"),
    }
    execution = executor.start(ClaimedJob.from_claim(job))
    exit = execution.collect()
    assert exit.returncode == 2
    assert NOISE in exit.stderr_tail  # the noise did reach stderr
    report = decide_report(exit, requested=None, lease_lost=False, killed=False)
    assert report.status == "failed"
    assert report.error is not None
    assert report.error.startswith("cannot start: invalid run config: algo")
    assert NOISE not in report.error
    assert "\n" not in report.error


def test_a_training_error_is_reported_from_the_childs_result_not_the_stderr_tail() -> None:
    traceback = 'Traceback (most recent call last):\n  File "ppo.py", line 9\nRuntimeError: loss is NaN'
    noisy = ChildExit(1, {"outcome": "failed", "exit_code": 1, "error": traceback}, f"{NOISE}\n{traceback}")
    report = decide_report(noisy, requested=None, lease_lost=False, killed=False)
    assert report.status == "failed"
    assert report.error == traceback


def test_a_child_that_died_without_reporting_still_fails_with_its_stderr_tail() -> None:
    crashed = ChildExit(1, None, "Segmentation fault")
    assert (
        decide_report(crashed, requested=None, lease_lost=False, killed=False).error == "Segmentation fault"
    )
