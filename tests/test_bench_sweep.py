"""The sweep benchmark's verdict (bench/bench_sweep.py): the best-point check on sweeps as the API answers them.

The benchmark itself runs for half an hour; what decides its verdict is plain arithmetic over the two
sweeps' answers, checked here on hand-made ones.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    """bench/bench_sweep.py as a module (it imports its neighbour `servers` as the scripts do)."""
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("bench_sweep", BENCH / "bench_sweep.py")
        assert spec is not None
        assert spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_sweep"] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCH))
    return module


def point(lr: float, scores: list[float]) -> dict[str, Any]:
    """A point of a sweep's answer: its params, its told score (the mean) and its seeds' scores."""
    return {
        "params": {"ppo.learning_rate": lr},
        "score": sum(scores) / len(scores),
        "trials": [{"score": s} for s in scores],
    }


def sweep(points: list[dict[str, Any]], best: dict[str, Any]) -> dict[str, Any]:
    return {"points": points, "best": {"params": best["params"]}}


def test_interval_is_student_t_over_three_seeds(bench: ModuleType) -> None:
    mean, low, high = bench.interval(point(0.01, [10_000.0, 20_000.0, 30_000.0]))
    half = 4.303 * 10_000.0 / math.sqrt(3)  # t(0.975, 2 df) x sd / sqrt(n)
    assert mean == pytest.approx(20_000.0)
    assert (low, high) == (pytest.approx(20_000.0 - half), pytest.approx(20_000.0 + half))


def test_best_check_same_point_is_rank_one(bench: ModuleType) -> None:
    best = point(0.01, [11_000.0, 12_000.0, 13_000.0])
    full = sweep([point(0.001, [40_000.0] * 3), best, point(0.005, [20_000.0, 21_000.0, 22_000.0])], best)
    check = bench.best_check(full, sweep([], best))
    assert (check.same, check.within, check.rank, check.points) == (True, True, 1, 3)


def test_best_check_ranks_a_different_point_and_judges_it_on_the_full_best_interval(
    bench: ModuleType,
) -> None:
    best = point(0.01, [11_000.0, 12_000.0, 13_000.0])  # 12,000 +- 2,484
    close = point(0.0025, [13_000.0, 14_000.0, 15_000.0])  # mean 14,000: inside the best's interval
    far = point(0.005, [20_000.0, 21_000.0, 22_000.0])  # mean 21,000: outside it
    full = sweep([point(0.001, [40_000.0] * 3), best, close, far], best)

    found_close = bench.best_check(full, sweep([], close))
    assert (found_close.same, found_close.within, found_close.rank) == (False, True, 2)
    assert found_close.tied == 2  # the best and the close point

    found_far = bench.best_check(full, sweep([], far))
    assert (found_far.same, found_far.within, found_far.rank) == (False, False, 3)


def test_best_check_rank_counts_only_strictly_better_points(bench: ModuleType) -> None:
    best = point(0.01, [11_000.0, 12_000.0, 13_000.0])
    # Two points that never reached the threshold score their whole run alike; either found ranks after the
    # two better points, not by the order they were listed in.
    never_a, never_b = point(0.001, [40_960.0] * 3), point(0.0025, [40_960.0] * 3)
    full = sweep([never_a, point(0.005, [20_000.0] * 3), never_b, best], best)
    assert bench.best_check(full, sweep([], never_b)).rank == 3


def test_cost_text_splits_training_seconds_by_point_state(bench: ModuleType) -> None:
    answer = {
        "points": [
            {
                "state": "done",
                "trials": [{"run_id": 1, "last_step": 40_000}, {"run_id": 2, "last_step": 40_000}],
            },
            {"state": "pruned", "trials": [{"run_id": 3, "last_step": 10_000}]},
        ],
        "train_seconds": {"1": 20.0, "2": 28.0, "3": 3.0},  # string keys, as a saved run reads back from JSON
    }
    assert bench.cost_text(answer) == "done points 0.60, pruned points 0.30"
    assert bench.cost_text({"points": []}) is None  # a save from before the bench kept per-run seconds
