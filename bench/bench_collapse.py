"""Replay the labelled training logs in bench/collapse_logs/ through the collapse detectors and a naive baseline.

    python bench/bench_collapse.py            # the table, per signature and overall
    python bench/bench_collapse.py --runs     # plus every run's alerts
    python bench/bench_collapse.py --json     # the figures as JSON
    python bench/bench_collapse.py --speed    # Monitor.feed points per second over the set

Both are given only what `canary doctor` knows: the log itself, its last step as the run's length, no config.
Figures, for each detector set:
- recall: collapsing runs where a labelled signature fires at or after the labelled onset, and had not fired
  before it (a trip-wire already tripped before the collapse began tells the user nothing new about it);
- false alarms: healthy runs with any learning alert (any severity; critical-only beside it);
- early alarms: collapsing runs with a learning alert before the labelled onset;
- delay: detection step minus labelled onset, as % of the run's length (median over those true detections
  only; read the baseline's beside its false-alarm rate: a detector that fires on every run is "fast");
- onset error: |estimated onset - labelled onset| as % of the run's length (median);
- paired delay: the two delays over the collapsing runs both sets detect, the like-for-like comparison (each
  set's own median above is over the runs it found, and a set that finds the hard runs pays for them there).
Throughput (an infrastructure signal) is scored on its own and kept out of the learning false-alarm rate.
Each run's `split` in the MANIFEST names its batch: "tuning" (looked at while the detectors were first
adjusted) or "heldoutN" (specified and labelled before it was trained, scored once; MANIFEST.md keeps that
first score); LOOKED_AT lists the batches the detectors as they stand were adjusted against. The table gives
each batch and their union.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from canary.logreaders import Point, read_points  # noqa: E402
from rl.collapse import INFRASTRUCTURE, Monitor, RunContext  # noqa: E402
from rl.collapse import names as signal_names  # noqa: E402

LOG_DIR = Path(__file__).resolve().parent / "collapse_logs"
SPLITS = ("tuning", "heldout1", "heldout2", "heldout3", "heldout4")
# Batches the detectors as they stand were adjusted against (a held-out batch joins this list once its first
# score has been recorded and the detectors are changed in its light; MANIFEST.md keeps each first score).
LOOKED_AT = ("tuning", "heldout1", "heldout2")


@dataclass
class Detection:
    """One alert reduced to what the benchmark scores."""

    signature: str
    severity: str
    onset_step: int
    detected_step: int


def canary_detections(points: list[Point], total: int) -> list[Detection]:
    """Canary's detectors, as `canary doctor` runs them."""
    monitor = Monitor(RunContext(total_timesteps=total))
    monitor.feed_many(points)
    return [Detection(a.signature, a.severity, a.onset_step, a.detected_step) for a in monitor.alerts]


def _tripwire(
    points: list[Point],
    signal: str,
    cond: Callable[[float, dict[str, float]], bool],
    k: int,
    signature: str,
    warmup: int,
) -> list[Detection]:
    run = 0
    seen: dict[str, float] = {}
    for p in points:
        sgl = signal_names.signal_for(p.key)
        if sgl is None or sgl.name != signal or not math.isfinite(p.value):
            continue
        x = p.value * sgl.sign
        seen["max"] = max(seen.get("max", x), x)
        run = run + 1 if p.step >= warmup and cond(x, seen) else 0
        if run >= k:
            return [Detection(signature, "critical", p.step, p.step)]
    return []


def baseline_detections(points: list[Point], total: int) -> list[Detection]:
    """Naive absolute trip-wires of the kind a user writes by hand (rlwatch-style defaults)."""
    warmup = int(0.05 * total)
    out: list[Detection] = []
    for p in points:
        if not math.isfinite(p.value) and signal_names.watched_for_non_finite(p.key):
            out.append(Detection("non_finite", "critical", p.step, p.step))
            break
    out += _tripwire(points, signal_names.ENTROPY, lambda x, s: x < 1.0, 50, "sac_entropy_collapse", warmup)
    out += _tripwire(points, signal_names.ENTROPY, lambda x, s: x < 1.0, 50, "ppo_entropy_collapse", warmup)
    out += _tripwire(
        points, signal_names.RETURN, lambda x, s: x < s["max"] - 100.0, 5, "return_crash", warmup
    )
    out += _tripwire(
        points, signal_names.SUCCESS, lambda x, s: s["max"] >= 0.5 and x < 0.5, 3, "success_crash", warmup
    )
    out += _tripwire(
        points,
        signal_names.EPISODE_LEN,
        lambda x, s: s["max"] > 100 and x < 50,
        5,
        "episode_length_crash",
        warmup,
    )
    out += _tripwire(points, signal_names.Q_VALUE, lambda x, s: abs(x) > 1000.0, 3, "q_divergence", warmup)
    out += _tripwire(points, signal_names.CRITIC_LOSS, lambda x, s: x > 100.0, 3, "q_divergence", warmup)
    out += _tripwire(points, signal_names.SATURATION, lambda x, s: x > 0.5, 10, "action_saturation", warmup)
    out += _tripwire(points, signal_names.ALPHA, lambda x, s: x > 100.0, 3, "alpha_runaway", warmup)
    out += _tripwire(points, signal_names.THROUGHPUT, lambda x, s: x < 100.0, 3, "throughput_drop", warmup)
    return out


@dataclass
class RunResult:
    """How one detector set did on one labelled run."""

    name: str
    label: str
    signatures: list[str]
    onset: int | None
    total: int
    detections: list[Detection]
    split: str = "tuning"

    def learning(self) -> list[Detection]:
        return [d for d in self.detections if d.signature not in INFRASTRUCTURE]

    def hit(self, signature: str | None = None) -> Detection | None:
        """The first labelled detection at or after the onset (for one signature, or any labelled one)."""
        wanted = [signature] if signature else self.signatures
        if self.onset is None:
            return None
        tripped_early = {d.signature for d in self.detections if d.detected_step < self.onset}
        hits = [
            d
            for d in self.detections
            if d.signature in wanted and d.signature not in tripped_early and d.detected_step >= self.onset
        ]
        return min(hits, key=lambda d: d.detected_step) if hits else None

    def early(self) -> bool:
        return self.onset is not None and any(d.detected_step < self.onset for d in self.learning())


def replay_all(manifest: dict[str, dict[str, Any]]) -> dict[str, list[RunResult]]:
    """Both detector sets over every scored run of a MANIFEST's "runs" (those labelled "excluded" left out)."""
    sets = {"canary": canary_detections, "baseline": baseline_detections}
    results: dict[str, list[RunResult]] = {name: [] for name in sets}
    for name, entry in manifest.items():
        if entry["label"] == "excluded":
            continue
        points, total = _load(entry)
        for set_name, fn in sets.items():
            results[set_name].append(
                RunResult(
                    name,
                    entry["label"],
                    entry["signatures"],
                    entry["onset_step"],
                    total,
                    fn(points, total),
                    entry.get("split", "tuning"),
                )
            )
    return results


def _load(entry: dict[str, Any]) -> tuple[list[Point], int]:
    points = sorted(read_points(LOG_DIR / entry["file"]), key=lambda p: p.step)
    return points, max(p.step for p in points)


def score(results: list[RunResult]) -> dict[str, Any]:
    """Per-signature and overall figures for one detector set."""
    collapse = [r for r in results if r.label == "collapse"]
    learning_collapse = [r for r in collapse if not set(r.signatures) <= INFRASTRUCTURE]
    healthy = [r for r in results if r.label == "healthy"]

    def block(runs: list[RunResult], signature: str | None) -> dict[str, Any]:
        hits = [(r, r.hit(signature)) for r in runs]
        found = [(r, h) for r, h in hits if h is not None]
        delays = [100.0 * (h.detected_step - r.onset) / r.total for r, h in found if r.onset is not None]
        errors = [100.0 * abs(h.onset_step - r.onset) / r.total for r, h in found if r.onset is not None]
        return {
            "runs": len(runs),
            "recall": len(found) / len(runs) if runs else None,
            "median_delay_pct": statistics.median(delays) if delays else None,
            "median_onset_error_pct": statistics.median(errors) if errors else None,
        }

    per_signature = {}
    for s in sorted({s for r in collapse for s in r.signatures}):
        per_signature[s] = block([r for r in collapse if s in r.signatures], s)
    overall = block(learning_collapse, None)
    overall["false_alarm_rate"] = (
        (sum(1 for r in healthy if r.learning()) / len(healthy)) if healthy else None
    )
    overall["false_alarm_rate_critical"] = (
        sum(1 for r in healthy if any(d.severity == "critical" for d in r.learning())) / len(healthy)
        if healthy
        else None
    )
    overall["healthy_runs"] = len(healthy)
    overall["early_alarm_rate"] = (
        sum(1 for r in learning_collapse if r.early()) / len(learning_collapse) if learning_collapse else None
    )
    overall["healthy_runs_with_infrastructure_alerts"] = sum(
        1 for r in healthy if any(d.signature in INFRASTRUCTURE for d in r.detections)
    )
    return {"per_signature": per_signature, "overall": overall}


def delay_pct(result: RunResult) -> float | None:
    """Detection delay of a run's first true hit, as % of its length (None when it was not found)."""
    h = result.hit()
    if h is None or result.onset is None:
        return None
    return 100.0 * (h.detected_step - result.onset) / result.total


def paired_delays(first: list[RunResult], second: list[RunResult]) -> dict[str, Any]:
    """Median delays of two detector sets over the learning collapses both of them found."""
    pairs = [
        (delay_pct(a), delay_pct(b))
        for a, b in zip(first, second, strict=True)
        if a.label == "collapse" and not set(a.signatures) <= INFRASTRUCTURE
    ]
    both = [(x, y) for x, y in pairs if x is not None and y is not None]
    return {
        "runs": len(both),
        "first_median_delay_pct": statistics.median(x for x, _ in both) if both else None,
        "second_median_delay_pct": statistics.median(y for _, y in both) if both else None,
        "first_faster": sum(1 for x, y in both if x < y),
        "second_faster": sum(1 for x, y in both if y < x),
    }


def feed_speed(entries: list[dict[str, Any]], repeats: int = 3) -> tuple[int, float]:
    """Points and the best points/s of Monitor.feed over every labelled log (each run a fresh Monitor)."""
    runs = [_load(e) for e in entries]
    n = sum(len(points) for points, _ in runs)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for points, total in runs:
            monitor = Monitor(RunContext(total_timesteps=total))
            for p in points:
                monitor.feed(p.key, p.step, p.value, p.wall_time)
        best = min(best, time.perf_counter() - t0)
    return n, n / best


def quiet_signatures_only(results: list[RunResult]) -> list[RunResult]:
    """The same results, keeping only alerts of signatures that stay quiet on at least 90% of healthy runs.

    A rule that fires on most healthy runs carries no information when it fires on a collapsing one, however
    soon after the onset that happens; this is the honest view of the baseline's recall and delay.
    """
    healthy = [r for r in results if r.label == "healthy"]
    noisy = {
        s
        for s in {d.signature for r in healthy for d in r.detections}
        if sum(1 for r in healthy if any(d.signature == s for d in r.detections)) > 0.1 * len(healthy)
    }
    return [
        RunResult(
            r.name,
            r.label,
            r.signatures,
            r.onset,
            r.total,
            [d for d in r.detections if d.signature not in noisy],
            r.split,
        )
        for r in results
    ]


def _fmt(x: Any, pct: bool = False) -> str:
    if x is None:
        return "-"
    return f"{x:.1f}%" if pct else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
    """Score Canary's detectors and the baseline on the labelled set and print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", action="store_true", help="print every run's alerts")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--speed", action="store_true", help="measure Monitor.feed points/s and exit")
    args = parser.parse_args(argv)

    manifest = json.loads((LOG_DIR / "MANIFEST.json").read_text())["runs"]
    if args.speed:
        n, rate = feed_speed(list(manifest.values()))
        print(f"Monitor.feed: {n} points of {len(manifest)} logs, {rate:,.0f} points/s (best of 3)")
        return 0
    excluded = [name for name, entry in manifest.items() if entry["label"] == "excluded"]
    results = replay_all(manifest)
    report: dict[str, Any] = {}
    for set_name, res in results.items():
        report[set_name] = score(res)
        for split in SPLITS:
            report[f"{set_name}_{split}"] = score([r for r in res if r.split == split])
        report[f"{set_name}_quiet"] = score(quiet_signatures_only(res))
    report["paired"] = paired_delays(results["canary"], results["baseline"])
    for split in SPLITS:
        report[f"paired_{split}"] = paired_delays(
            [r for r in results["canary"] if r.split == split],
            [r for r in results["baseline"] if r.split == split],
        )
    if args.json:
        print(json.dumps(report, indent=1))
        return 0

    scored = [e for e in manifest.values() if e["label"] != "excluded"]
    labels = [e["label"] for e in scored]
    splits = [e.get("split", "tuning") for e in scored]
    print(
        f"{len(scored)} runs: {labels.count('collapse')} collapsing, {labels.count('healthy')} healthy "
        f"({sum(1 for s in splits if s in LOOKED_AT)} looked at while tuning the detectors as they stand, "
        f"{sum(1 for s in splits if s not in LOOKED_AT)} held out from them)"
    )
    print(f"left out: {', '.join(excluded)} (labelled 'excluded': see MANIFEST.md)\n" if excluded else "")
    print(
        f"{'signature':24s} {'runs':>4s} | {'recall':>7s} {'delay':>7s} {'onset err':>9s} | "
        f"{'recall':>7s} {'delay':>7s} {'onset err':>9s}"
    )
    print(f"{'':24s} {'':>4s} | {'canary':^25s} | {'baseline':^25s}")
    sigs = sorted(report["canary"]["per_signature"])
    for s in sigs:
        c, b = report["canary"]["per_signature"][s], report["baseline"]["per_signature"][s]
        print(
            f"{s:24s} {c['runs']:4d} | {_fmt(c['recall']):>7s} {_fmt(c['median_delay_pct'], True):>7s} "
            f"{_fmt(c['median_onset_error_pct'], True):>9s} | {_fmt(b['recall']):>7s} "
            f"{_fmt(b['median_delay_pct'], True):>7s} {_fmt(b['median_onset_error_pct'], True):>9s}"
        )
    for tag in ("", *(f"_{split}" for split in SPLITS)):
        c, b = report[f"canary{tag}"]["overall"], report[f"baseline{tag}"]["overall"]
        if not c["runs"]:
            continue
        title = f"{tag[1:]} split" if tag else "all (learning)"
        print(
            f"{title:24s} {c['runs']:4d} | {_fmt(c['recall']):>7s} {_fmt(c['median_delay_pct'], True):>7s} "
            f"{_fmt(c['median_onset_error_pct'], True):>9s} | {_fmt(b['recall']):>7s} "
            f"{_fmt(b['median_delay_pct'], True):>7s} {_fmt(b['median_onset_error_pct'], True):>9s}"
        )
        print(
            f"{'  false alarms (any/crit)':24s} {c['healthy_runs']:4d} | "
            f"{_fmt(c['false_alarm_rate']):>7s} {_fmt(c['false_alarm_rate_critical']):>7s} {'':>9s} | "
            f"{_fmt(b['false_alarm_rate']):>7s} {_fmt(b['false_alarm_rate_critical']):>7s}"
        )
        print(
            f"{'  early alarms':24s} {'':4s} | {_fmt(c['early_alarm_rate']):>7s} {'':>17s} | "
            f"{_fmt(b['early_alarm_rate']):>7s}"
        )
    c, b = report["canary_quiet"]["overall"], report["baseline_quiet"]["overall"]
    print(
        f"{'quiet signatures only':24s} {c['runs']:4d} | {_fmt(c['recall']):>7s} "
        f"{_fmt(c['median_delay_pct'], True):>7s} {_fmt(c['median_onset_error_pct'], True):>9s} | "
        f"{_fmt(b['recall']):>7s} {_fmt(b['median_delay_pct'], True):>7s} "
        f"{_fmt(b['median_onset_error_pct'], True):>9s}"
    )
    print(
        "  (only signatures that stay quiet on >= 90% of healthy runs count: the baseline's entropy and return"
        "\n   trip-wires fire on most healthy runs, so their 'delay' above says nothing about a collapse)"
    )
    for tag in ("", *(f"_{split}" for split in SPLITS)):
        pd = report[f"paired{tag}"]
        if not pd["runs"]:
            continue
        title = f"paired, {tag[1:]}" if tag else "paired delay, all"
        print(
            f"{title:24s} {pd['runs']:4d} | {'':>7s} {_fmt(pd['first_median_delay_pct'], True):>7s} "
            f"{'':>9s} | {'':>7s} {_fmt(pd['second_median_delay_pct'], True):>7s}   "
            f"(faster: canary {pd['first_faster']}, baseline {pd['second_faster']})"
        )
    print("  (median delays over the collapses both sets found)")
    c, b = report["canary"]["overall"], report["baseline"]["overall"]
    print(
        f"\nhealthy runs with an infrastructure (throughput) alert: canary {c['healthy_runs_with_infrastructure_alerts']}"
        f", baseline {b['healthy_runs_with_infrastructure_alerts']} (the machine is shared; these may be real)"
    )
    if args.runs:
        for set_name, res in results.items():
            print(f"\n== {set_name}")
            for r in res:
                print(
                    f"{r.name} [{r.label}{' ' + ','.join(r.signatures) if r.signatures else ''}"
                    f"{' onset=' + str(r.onset) if r.onset is not None else ''}, T={r.total}]"
                )
                for d in r.detections:
                    print(
                        f"    {d.signature:22s} {d.severity:8s} onset={d.onset_step} detected={d.detected_step}"
                    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
