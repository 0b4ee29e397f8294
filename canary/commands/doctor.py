"""`canary doctor LOG [--json]`: replay a finished training log through the collapse detectors and report."""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

from canary.errors import CanaryError
from canary.logreaders import Point, read_points
from rl.collapse import Alert, Monitor, RunContext
from rl.collapse import names as signal_names


def load_points(path: str | Path) -> list[Point]:
    """Every point of the log, in step order (stable, so each key keeps its own order)."""
    points = list(read_points(path))
    if not points:
        raise CanaryError(f"{path}: the log holds no metric points")
    points.sort(key=lambda p: p.step)
    return points


def diagnose(points: list[Point], context: RunContext | None = None) -> list[Alert]:
    """The alerts a finished run raises; the run's length is taken from its last step unless given."""
    ctx = context or RunContext()
    if ctx.total_timesteps is None:
        ctx.total_timesteps = max(p.step for p in points) or None
    monitor = Monitor(ctx)
    monitor.feed_many(points)
    return list(monitor.alerts)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _what_was_checked(points: list[Point]) -> list[str]:
    signals: dict[str, set[str]] = {}
    for key in {p.key for p in points}:
        signal = signal_names.signal_for(key)
        if signal is not None:
            signals.setdefault(signal.name, set()).add(key)
    return [f"{name} ({', '.join(sorted(keys))})" for name, keys in sorted(signals.items())]


def _evidence_line(alert: Alert) -> str:
    parts = [f"{k}={v}" for k, v in alert.evidence.items() if k != "metric" and v is not None]
    return ", ".join(parts)


def report(path: str | Path, points: list[Point], alerts: list[Alert]) -> str:
    """The plain-text report a person reads."""
    keys = Counter(p.key for p in points)
    first, last = points[0].step, points[-1].step
    lines = [f"{Path(path).name}: {len(points)} points, {len(keys)} metrics, steps {first}..{last}"]
    checked = _what_was_checked(points)
    if not alerts:
        lines.append("No collapse found.")
        lines.append(
            "Checked: non-finite values in every loss/value metric"
            + (f"; {'; '.join(checked)}" if checked else "")
        )
        if not checked:
            lines.append("None of the metric names is one the detectors read (see rl/collapse/names.py).")
        return "\n".join(lines)
    learning = [a for a in alerts if not a.infrastructure]
    infra = [a for a in alerts if a.infrastructure]
    lines.append(f"{len(learning)} learning alert(s), {len(infra)} infrastructure alert(s):")
    for alert in learning + infra:
        lines.append("")
        lines.append(f"[{alert.severity.upper()}] {alert.title} in {alert.key}")
        lines.append(f"  began near step {alert.onset_step}, detected at step {alert.detected_step}")
        lines.append(f"  why: {_evidence_line(alert)}")
        lines.append(f"  what to do: {alert.advice}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Read the log, replay it through the detectors, print the report; exit 1 when a learning alert fired."""
    points = load_points(args.log)
    alerts = diagnose(points)
    if args.json:
        body = {
            "alerts": [
                {
                    k: _json_safe(v)
                    for k, v in a.to_dict().items()
                    if k
                    in ("signature", "severity", "onset_step", "detected_step", "evidence", "advice", "key")
                }
                for a in alerts
            ]
        }
        print(json.dumps(body, indent=2))
    else:
        print(report(args.log, points, alerts))
    return 1 if any(not a.infrastructure for a in alerts) else 0
