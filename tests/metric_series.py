"""Metric series as the columnar ingest body of POST /api/runs/{id}/metrics, for tests that log runs."""

from __future__ import annotations

from typing import Any


def columnar_body(
    series: dict[str, list[tuple[int, float]]], *, t0: float = 1.7e9, steps_per_second: float = 1.0
) -> dict[str, list[Any]]:
    """The body for series {key: [(step, value)]}, each point's wall_time t0 + step / steps_per_second."""
    body: dict[str, list[Any]] = {"keys": list(series), "key": [], "step": [], "value": [], "wall_time": []}
    for k, points in enumerate(series.values()):
        for step, value in points:
            body["key"].append(k)
            body["step"].append(step)
            body["value"].append(value)
            body["wall_time"].append(t0 + step / steps_per_second)
    return body
