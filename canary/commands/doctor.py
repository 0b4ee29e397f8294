"""`canary doctor LOG [--json] [--fail-on warning|critical]`: replay a finished training log through the collapse
detectors and report.

Exit status: 0 when nothing fired that the run should fail on, 1 when it did (by default any learning alert;
with `--fail-on critical` only a critical one), 2 when the log cannot be read.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

from canary import sb3_logs
from canary.errors import CanaryError
from canary.integrations.tensorboard import canary_config
from canary.logpoints import TornOnly
from canary.logreaders import Point, detect_format, event_directories, read_points, read_tensorboard_hparams
from canary.nonfinite import to_text
from rl.collapse import Alert, Monitor, RunContext, episodes_of
from rl.collapse import names as signal_names
from rl.collapse.alerts import SEVERITY_RANK


def load_points(path: str | Path, left_out: list[str] | None = None) -> list[Point]:
    """Every point of the log in the order the server's detectors see them: by step, then `names.feed_order`.

    Ingest feeds each batch's points to the detectors in that order too, so a log diagnosed here and the same
    log streamed to the server raise the same alerts. A log whose writer stopped mid-write (a run that died)
    ends in a torn line: it is left out and its reason appended to `left_out`; any other bad line is an error.
    """
    torn = TornOnly()
    points = list(read_points(path, skipped=torn))
    if left_out is not None:
        left_out.extend(torn)
    if not points:
        raise CanaryError(f"{path}: the log holds no metric points")
    points.sort(key=lambda p: (p.step, signal_names.feed_order(p.key)))
    return points


def diagnose(points: list[Point], context: RunContext | None = None) -> list[Alert]:
    """The alerts a finished run raises, one per episode as the server stores them (an escalation to critical
    folded into its warning); the run's length is taken from its last step unless given."""
    ctx = context or RunContext()
    if ctx.total_timesteps is None:
        ctx.total_timesteps = max(p.step for p in points) or None
    monitor = Monitor(ctx)
    monitor.feed_many(points)
    return episodes_of(monitor.alerts)


def context_from_log(path: str | Path, *, algo: str | None = None, gamma: float | None = None) -> RunContext:
    """What the log's own hyperparameters say (TensorBoard hparams, CleanRL's table, the RL Zoo's saved
    config.yml and args.yml beside the run), overridden by flags."""
    directory = Path(path) if Path(path).is_dir() else Path(path).parent
    hparams: dict[str, Any] = {}
    if detect_format(path) == "tensorboard":
        runs = event_directories(path)  # one: the folder may hold the run's folder (SB3's tensorboard_log)
        hparams = read_tensorboard_hparams(runs[0] if len(runs) == 1 else directory)
    hparams = {**sb3_logs.zoo_hyperparameters(directory), **hparams}
    ctx = RunContext.from_logged_config(canary_config(hparams) if hparams else {})
    if algo is not None:
        ctx.algo = algo
    if gamma is not None:
        ctx.gamma = gamma
    return ctx


def _what_was_checked(points: list[Point]) -> list[str]:
    signals: dict[str, set[str]] = {}
    for key in {p.key for p in points}:
        signal = signal_names.signal_for(key)
        if signal is not None:
            signals.setdefault(signal.name, set()).add(key)
    return [f"{name} ({', '.join(sorted(keys))})" for name, keys in sorted(signals.items())]


def _evidence_line(alert: Alert) -> str:
    """The evidence as `name=value` pairs; a nested part (the rule or shift that fired) as `part.name=value`."""
    parts = []
    for k, v in alert.evidence.items():
        if k == "metric" or v is None:
            continue
        if isinstance(v, dict):
            parts += [f"{k}.{kk}={vv}" for kk, vv in v.items() if vv is not None]
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts)


def report(
    path: str | Path, points: list[Point], alerts: list[Alert], left_out: list[str] | None = None
) -> str:
    """The plain-text report a person reads."""
    keys = Counter(p.key for p in points)
    first, last = points[0].step, points[-1].step
    lines = [f"{Path(path).name}: {len(points)} points, {len(keys)} metrics, steps {first}..{last}"]
    lines += [f"Left out: {note}" for note in left_out or []]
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


def should_fail(alerts: list[Alert], fail_on: str | None) -> bool:
    """Whether the alerts fail the run: any learning alert by default, else those at or above `fail_on`."""
    floor = SEVERITY_RANK[fail_on] if fail_on else SEVERITY_RANK["warning"]
    return any(not a.infrastructure and SEVERITY_RANK[a.severity] >= floor for a in alerts)


def run(args: argparse.Namespace) -> int:
    """Read the log, replay it through the detectors, print the report; exit 1 when an alert fails the run."""
    left_out: list[str] = []
    points = load_points(args.log, left_out)
    gamma = getattr(args, "gamma", None)
    if gamma is not None and not 0.0 <= gamma < 1.0:
        raise CanaryError(f"--gamma must be in [0, 1), got {gamma}")
    alerts = diagnose(points, context_from_log(args.log, algo=getattr(args, "algo", None), gamma=gamma))
    if args.json:
        body = {
            "alerts": [
                {
                    k: v
                    for k, v in a.to_dict().items()
                    if k
                    in ("signature", "severity", "onset_step", "detected_step", "evidence", "advice", "key")
                }
                for a in alerts
            ],
            "left_out": left_out,  # a torn end of the log (a write that stopped), not read
        }
        # non-finite numbers as the API writes them ("NaN", "Infinity", "-Infinity"): plain JSON has none
        print(to_text(body, indent=2))
    else:
        print(report(args.log, points, alerts, left_out))
    return 1 if should_fail(alerts, getattr(args, "fail_on", None)) else 0
