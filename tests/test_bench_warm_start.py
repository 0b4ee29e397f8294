"""The warm-start benchmark (bench/bench_warm_start.py): its verdicts on hand-made Compare answers, and (slow) a
tiny end-to-end run on a real server with real workers.

The benchmark itself runs for half an hour; its verdict is arithmetic over Compare's answers, checked here.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    """bench/bench_warm_start.py as a module (it imports its neighbour `servers` as the scripts do)."""
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("bench_warm_start", BENCH / "bench_warm_start.py")
        assert spec is not None
        assert spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_warm_start"] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCH))
    return module


def threshold(per_run: dict[int, float | None]) -> dict[str, Any]:
    """A group's time_to_threshold as Compare answers it (the interval is not the point here)."""
    reached = [v for v in per_run.values() if v is not None]
    mean = sum(reached) / len(reached) if reached else None
    return {
        "reached": len(reached),
        "n_runs": len(per_run),
        "mean": mean,
        "low": None if mean is None else mean * 0.5,
        "high": None if mean is None else mean * 1.5,
        "per_run": [{"run_id": r, "x": v} for r, v in per_run.items()],
        "censored": [{"run_id": r, "at": 100.0} for r, v in per_run.items() if v is None],
    }


def answer(groups: dict[str, dict[int, float | None]]) -> dict[str, Any]:
    """A Compare answer with one group per label, its runs and their first x at the threshold."""
    return {
        "groups": [
            {"label": label, "run_ids": list(runs), "excluded": [], "time_to_threshold": threshold(runs)}
            for label, runs in groups.items()
        ]
    }


def saved(times: dict[str, dict[int, float | None]]) -> dict[str, Any]:
    """What a bench run saves, with the same first-crossing figures on both axes (x 100 for env steps)."""
    steps = {arm: {r: None if v is None else v * 100 for r, v in runs.items()} for arm, runs in times.items()}
    return {
        "arm_runs": {arm: list(runs) for arm, runs in times.items()},
        "compare": {"train_time": answer(times), "step": answer(steps)},
    }


def test_verdict_is_met_only_when_every_seed_reaches_within_half_the_cold_time(bench: ModuleType) -> None:
    rows = bench.arm_rows(
        saved(
            {
                "cold": {1: 40.0, 2: 60.0, 3: 50.0},  # mean 50
                "replay_from": {4: 20.0, 5: 25.0, 6: 30.0},  # mean 25: 0.5x
                "bc": {7: 10.0, 8: 12.0, 9: None},  # fast, but one seed never got there
                "init_from": {10: 30.0, 11: 30.0, 12: 30.0},  # 0.6x
            }
        )
    )
    by_arm = {row.arm: row for row in rows}
    assert [row.arm for row in rows] == ["cold", "replay_from", "bc", "init_from"]
    assert by_arm["cold"].verdict == "(the baseline)"
    assert by_arm["replay_from"].ratio == pytest.approx(0.5)
    assert by_arm["replay_from"].verdict == "met"
    assert by_arm["replay_from"].step_ratio == pytest.approx(0.5)
    assert by_arm["bc"].ratio == pytest.approx(11.0 / 50.0)
    assert by_arm["bc"].verdict == "not met: 1 of 3 seeds never reached it"
    assert by_arm["init_from"].ratio == pytest.approx(0.6)
    assert by_arm["init_from"].verdict == "not met"


def test_verdict_without_a_cold_mean_has_no_ratio(bench: ModuleType) -> None:
    rows = bench.arm_rows(saved({"cold": {1: None, 2: None}, "replay_from": {3: 5.0, 4: 6.0}}))
    warm = rows[1]
    assert warm.ratio is None
    assert warm.verdict == "not met: cold never reached it"


def test_arms_are_found_by_their_runs_not_by_group_order(bench: ModuleType) -> None:
    found = bench.arm_of_groups(
        answer({"warm_start={'bc': …}": {3: 1.0, 4: 2.0}, "warm_start={}": {1: 5.0, 2: 6.0}}),
        {"cold": [1, 2], "bc": [3, 4]},
    )
    assert found["cold"]["label"] == "warm_start={}"
    assert found["bc"]["label"] == "warm_start={'bc': …}"
    with pytest.raises(SystemExit, match="do not match the arms"):
        bench.arm_of_groups(answer({"all": {1: 5.0, 2: 6.0, 3: 1.0, 4: 2.0}}), {"cold": [1, 2], "bc": [3, 4]})


def test_bc_time_check_compares_the_pretraining_span_with_the_excess_at_first_eval(bench: ModuleType) -> None:
    figures = {
        "arm_runs": {"cold": [1, 2, 3], "bc": [4, 5, 6]},
        "first_eval": {"1": [504, 0.5], "2": [504, 0.7], "3": [504, 0.6], "4": [504, 3.6], "5": [504, 4.0]},
        "bc_span": {"4": 2.9, "5": 3.1, "6": None},
    }
    span, excess = bench.bc_time_check(figures)
    assert span == pytest.approx(3.0)
    assert excess == pytest.approx(3.8 - 0.6)
    assert bench.bc_time_check({**figures, "bc_span": {}}) is None


def test_per_seed_text_names_each_seed_and_where_a_censored_one_stopped(bench: ModuleType) -> None:
    t = threshold({7: 12.25, 8: None})
    assert bench.per_seed_text(t, {7: 1, 8: 2}, ".1f") == "s1: 12.2, s2: never (to 100.0)"


def test_paired_ratios_divide_by_the_cold_run_of_the_same_seed(bench: ModuleType) -> None:
    cold = threshold({1: 100.0, 2: 40.0, 3: None})
    warm = threshold({4: 50.0, 5: 30.0, 6: 10.0})
    seeds = {1: 1, 2: 2, 3: 3, 4: 1, 5: 2, 6: 3}
    assert bench.paired_ratios(warm, cold, seeds) == {1: pytest.approx(0.5), 2: pytest.approx(0.75)}


def test_seconds_per_kstep_is_the_median_over_whole_runs(bench: ModuleType) -> None:
    by_time = {"runs": [{"id": 1, "x_last": 150.0}, {"id": 2, "x_last": 100.0}, {"id": 3, "x_last": 50.0}]}
    by_step = {
        "runs": [{"id": 1, "x_last": 10_000}, {"id": 2, "x_last": 10_000}, {"id": 3, "x_last": 10_000}]
    }
    assert bench.seconds_per_kstep(by_time, by_step) == pytest.approx(10.0)


def test_after_text_gives_each_seed_its_worst_return_after_reaching_and_its_last(bench: ModuleType) -> None:
    after = {"7": {"worst": -648.4, "final": -159.0}, "8": {"worst": None, "final": -900.0}}
    text = bench.after_text(after, [8, 7], {7: 1, 8: 2})
    assert text == "; after reaching, worst / last eval return s1: -648 / -159, s2: — / -900"
    assert bench.after_text({}, [7], {7: 1}) == ""


@pytest.mark.slow
def test_quick_run_end_to_end(tmp_path: Path) -> None:
    """--quick on a real server with real workers: the teacher, its demos, two arms, Compare's answers saved."""
    out = tmp_path / "warm.json"
    argv = [sys.executable, str(BENCH / "bench_warm_start.py"), "--quick", "--workers", "1"]
    done = subprocess.run(
        [*argv, "--arms", "cold,replay_from,bc", "--save", str(out)],
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=1200,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    figures = json.loads(out.read_text())
    assert set(figures["arm_runs"]) == {"cold", "replay_from", "bc"}
    for x in ("train_time", "step"):
        groups = figures["compare"][x]["groups"]
        assert sorted(len(g["run_ids"]) for g in groups) == [2, 2, 2]
        assert all(g["time_to_threshold"]["n_runs"] == 2 for g in groups)
    assert all(
        figures["first_eval"][str(r)] is not None for runs in figures["arm_runs"].values() for r in runs
    )
    assert all(figures["bc_span"][str(r)] is not None for r in figures["arm_runs"]["bc"])
    assert all(
        figures["after"][str(r)]["final"] is not None for runs in figures["arm_runs"].values() for r in runs
    )
    assert "bc pre-training took" in done.stdout
    assert "verdict" in done.stdout
