"""Replay the labelled training logs in bench/collapse_logs/ through the collapse detectors and a naive baseline.

    python bench/bench_collapse.py            # the table, per signature and overall
    python bench/bench_collapse.py --runs     # plus every run's alerts
    python bench/bench_collapse.py --json     # the figures as JSON
    python bench/bench_collapse.py --speed    # Monitor.feed points per second over the set
    python bench/bench_collapse.py --lofo     # plus the leave-one-family-out table (replays the set per grid point)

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
- lead time: over the collapses whose performance fell below half of its pre-onset progress, how often the
  first true detection came before that fall, and by how much (% of the run, median over those flagged first):
  the compute an alert can save; and the median delay from that fall over every found collapse that fell;
- leave one family out (--lofo): a family is env x algorithm x intervention kind. For every family, the
  detectors' tunable settings (TUNABLE) are chosen on all the other families (the grid point with the best
  recall - 2 x false-alarm rate, then the lowest median delay; the shipped settings win ties) and scored on
  the family left out; the pooled left-out figures say how the detectors generalize to a family nobody
  tuned them on, not how well they fit.
Throughput (an infrastructure signal) is scored on its own and kept out of the learning false-alarm rate.
Each run's `split` in the MANIFEST names its batch: "tuning" (looked at while the detectors were first
adjusted) or "heldoutN" (specified and labelled before it was trained, scored once; MANIFEST.md keeps that
first score); LOOKED_AT lists the batches the detectors as they stand were adjusted against. The table gives
each batch and their union.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from canary.logreaders import Point, read_points  # noqa: E402
from rl.collapse import INFRASTRUCTURE, Monitor, RunContext  # noqa: E402
from rl.collapse import names as signal_names  # noqa: E402
from rl.collapse.detectors import AlphaCollapse, DropFromBest, QDivergence  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from collapse_outcome import signal_series  # noqa: E402

LOG_DIR = Path(__file__).resolve().parent / "collapse_logs"
SPLITS = (
    "tuning",
    "heldout1",
    "heldout2",
    "heldout3",
    "heldout4",
    "heldout5",
    "heldout6",
    "heldout7",
    "heldout8",
    "heldout9",
    "heldout10",
    "heldout11",
    "heldout12",
    "heldout13",
    "heldout14",
    "heldout15",
    "heldout16",
    "heldout17",
    "heldout18",
    "heldout19",
    "heldout20",
    "heldout21",
    "heldout22",
    "heldout23",
    "heldout24",
)
# Batches not yet looked at: a new held-out batch is named here (and in SPLITS) until its first score has been
# recorded and the detectors are changed in its light (MANIFEST.md keeps each first score); every other batch
# is one the detectors as they stand were adjusted against.
# heldout3 and heldout4 joined when the false alarms on their runs sb3_sac_pendulum_noisy_lr3e3_s11 (a best set
# by warm-up episodes) and sb3_sac_invpendulum_reward_change_s4 (an alpha fall to the target) were looked at;
# heldout6 and heldout7 when their misses and slow detections (sparse PPO logs, a target entropy moved 9 nats)
# were looked at for the detectors of ac07237; heldout8 when its PPO falls that stopped at a third of their
# progress were looked at for the stretch rule; heldout9 when its false alarm (a healthy Walker2d run's episode
# length, by the stretch rule) was looked at for the length rules' return agreement; heldout10 when its miss
# and slowest finds (LunarLanderContinuous SAC returns of little progress) were looked at for the weaker arming
# and the under rule; heldout15 when its false alarm (a healthy LunarLanderContinuous run's episode length,
# with its return unarmed) was looked at for the length rules' unarmed-return agreement.
# AlphaCollapse.K_JUMP went from 2 to 1 after the twenty-first batch was scored, chosen over all the batches: it
# raised or removed no alarm and moved 23 runs' entropy alerts one log point sooner (two of them in heldout14
# and heldout20); the twenty-second batch is the first scored with it. heldout22 joined when its slowest find (a
# target moved while the read-back gap was already wide) was looked at for the gap that jumps wider.
NOT_YET_LOOKED_AT: tuple[str, ...] = (
    "heldout11",
    "heldout12",
    "heldout13",
    "heldout14",
    "heldout16",
    "heldout17",
    "heldout18",
    "heldout19",
    "heldout20",
    "heldout21",
    "heldout23",
    "heldout24",
)
LOOKED_AT = tuple(split for split in SPLITS if split not in NOT_YET_LOOKED_AT)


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
    family: str = ""
    generator: str = ""
    fall_step: int | None = None  # first step after the onset where performance kept < half its progress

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


def family_of(entry: dict[str, Any]) -> str:
    """env x algorithm x intervention kind ("none" for a run left alone), as the MANIFEST names it or from its spec."""
    if entry.get("family"):
        return str(entry["family"])
    kind = (entry.get("intervention") or {}).get("kind") or "none"
    return f"{entry['env_id']}|{entry['algo']}|{kind}"


def performance_fall(points: list[Point], onset: int | None) -> int | None:
    """The first step after `onset` where performance (return, or success) keeps under half its pre-onset progress.

    Progress as the labelling rule measures it: a 5-point running median above the median of the run's first
    5% of points (its untrained level), against the best such median before the onset.
    """
    if onset is None:
        return None
    for signal in (signal_names.RETURN, signal_names.SUCCESS):
        series = signal_series(points, signal)  # the labelling rule's reading of the signal
        if len(series) < 10:
            continue
        total = series[-1][0] or 1
        base = statistics.median([v for s, v in series if s <= 0.05 * total] or [series[0][1]])
        medians = [
            (series[i][0], statistics.median(v for _, v in series[i - 4 : i + 1]))
            for i in range(4, len(series))
        ]
        before = [m for s, m in medians if s <= onset]
        if not before or max(before) <= base:
            continue
        half = base + 0.5 * (max(before) - base)
        return next((s for s, m in medians if s > onset and m < half), None)
    return None


def replay_all(
    manifest: dict[str, dict[str, Any]],
    sets: dict[str, Callable[[list[Point], int], list[Detection]]] | None = None,
) -> dict[str, list[RunResult]]:
    """Detector sets (default: Canary's and the baseline) over every scored run of a MANIFEST's "runs"."""
    sets = sets or {"canary": canary_detections, "baseline": baseline_detections}
    results: dict[str, list[RunResult]] = {name: [] for name in sets}
    for name, entry, points, total in _scored(manifest):
        fall = performance_fall(points, entry["onset_step"]) if entry["label"] == "collapse" else None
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
                    family_of(entry),
                    entry.get("generator", ""),
                    fall,
                )
            )
    return results


_LOADED: dict[str, tuple[list[Point], int]] = {}


def _scored(manifest: dict[str, dict[str, Any]]) -> list[tuple[str, dict[str, Any], list[Point], int]]:
    """The scored runs (those labelled "excluded" left out) with their points, read once per process."""
    out = []
    for name, entry in manifest.items():
        if entry["label"] == "excluded":
            continue
        if entry["file"] not in _LOADED:
            _LOADED[entry["file"]] = _load(entry)
        out.append((name, entry, *_LOADED[entry["file"]]))
    return out


def _load(entry: dict[str, Any]) -> tuple[list[Point], int]:
    # the order `canary doctor` and ingest feed the detectors in
    points = sorted(
        read_points(LOG_DIR / entry["file"]), key=lambda p: (p.step, signal_names.feed_order(p.key))
    )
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
    overall.update(lead_time(learning_collapse))
    return {"per_signature": per_signature, "overall": overall}


def lead_time(collapses: list[RunResult]) -> dict[str, Any]:
    """How often, and how far ahead, a collapse was flagged before its performance fell below half its progress."""
    fell = [r for r in collapses if r.fall_step is not None]
    leads = []
    from_fall = []  # detection minus the fall, over every found collapse that fell (negative: flagged before it)
    for r in fell:
        h = r.hit()
        if h is None or r.fall_step is None:
            continue
        from_fall.append(100.0 * (h.detected_step - r.fall_step) / r.total)
        if h.detected_step <= r.fall_step:
            leads.append(100.0 * (r.fall_step - h.detected_step) / r.total)
    return {
        "runs_whose_performance_fell": len(fell),
        "flagged_before_fall": len(leads) / len(fell) if fell else None,
        "median_lead_pct": statistics.median(leads) if leads else None,
        "median_delay_from_fall_pct": statistics.median(from_fall) if from_fall else None,
    }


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


# The detectors' settings the leave-one-family-out evaluation may choose among: (what it is, the class attributes
# it sets, the values tried; the first is what ships).
TUNABLE: list[tuple[str, list[tuple[type, str]], tuple[float, ...]]] = [
    (
        "return/length crash below this fraction of the progress",
        [(DropFromBest, "WARN_BELOW"), (DropFromBest, "CRITICAL_BELOW")],
        (0.1, 0.2),
    ),
    ("points a crash must hold", [(DropFromBest, "K")], (3, 2)),
    (
        "share of the run a fall below 0.4 of the progress must last",
        [(DropFromBest, "STRETCH_SHARE")],
        (0.2, 0.15),
    ),
    (
        "share of the run a slide to below 0.4 of the progress must last",
        [(DropFromBest, "SLIDE_SHARE")],
        (0.25, 0.2),
    ),
    ("Q above this many times the reward bound", [(QDivergence, "SOFT_FACTOR")], (2.0, 4.0)),
    (
        "entropy this many nats above its target while alpha falls",
        [(AlphaCollapse, "GAP_NATS")],
        (3.0, 2.0, 5.0),
    ),
]


def grid(
    tunable: list[tuple[str, list[tuple[type, str]], tuple[float, ...]]] = TUNABLE,
) -> list[dict[str, float]]:
    """Every combination of the tunable settings, the shipped one first, as {"Class.ATTR": value}."""
    out = []
    for values in itertools.product(*(t[2] for t in tunable)):
        setting: dict[str, float] = {}
        for (_, attrs, _), value in zip(tunable, values, strict=True):
            for cls, attr in attrs:
                setting[f"{cls.__name__}.{attr}"] = value
        out.append(setting)
    return out


@contextmanager
def patched(setting: dict[str, float]) -> Iterator[None]:
    """The detectors with `setting`'s class attributes for the duration of the block."""
    classes = {cls.__name__: cls for _, attrs, _ in TUNABLE for cls, _ in attrs}
    saved = {}
    for name, value in setting.items():
        cls_name, attr = name.split(".")
        saved[name] = getattr(classes[cls_name], attr)
        setattr(classes[cls_name], attr, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            cls_name, attr = name.split(".")
            setattr(classes[cls_name], attr, value)


def _objective(figures: dict[str, Any]) -> tuple[float, float]:
    """What the tuning maximizes: recall - 2 x false-alarm rate, then the lowest median delay."""
    o = figures["overall"]
    return ((o["recall"] or 0.0) - 2.0 * (o["false_alarm_rate"] or 0.0), -(o["median_delay_pct"] or 100.0))


def leave_one_family_out(
    manifest: dict[str, dict[str, Any]], settings: list[dict[str, float]] | None = None
) -> dict[str, Any]:
    """For each family: settings chosen on the other families, scored on it; and the left-out runs pooled."""
    settings = settings if settings is not None else grid()
    per_setting = []
    for setting in settings:
        with patched(setting):
            per_setting.append(replay_all(manifest, {"canary": canary_detections})["canary"])
    baseline = replay_all(manifest, {"baseline": baseline_detections})["baseline"]
    families = sorted({r.family for r in per_setting[0]})
    left_out: list[RunResult] = []
    base_left_out: list[RunResult] = []
    rows = []
    for family in families:
        best, best_key = 0, None
        for i, results in enumerate(per_setting):
            key = _objective(score([r for r in results if r.family != family]))
            if best_key is None or key > best_key:
                best, best_key = i, key
        mine = [r for r in per_setting[best] if r.family == family]
        theirs = [r for r in baseline if r.family == family]
        left_out += mine
        base_left_out += theirs
        rows.append(
            {
                "family": family,
                "collapses": sum(1 for r in mine if r.label == "collapse"),
                "healthy": sum(1 for r in mine if r.label == "healthy"),
                "setting": best,
                "canary": score(mine)["overall"],
                "baseline": score(theirs)["overall"],
            }
        )
    return {
        "settings": settings,
        "families": rows,
        "pooled": score(left_out),
        "pooled_baseline": score(base_left_out),
        "paired": paired_delays(left_out, base_left_out),
        "left_out_runs": left_out,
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


def critical_only(results: list[RunResult]) -> list[RunResult]:
    """The same results, keeping only critical alerts: what a run's stop or rollback policy acts on by default
    (`collapse.min_severity: critical`), where a warning only notifies."""
    return [replace(r, detections=[d for d in r.detections if d.severity == "critical"]) for r in results]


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
    return [replace(r, detections=[d for d in r.detections if d.signature not in noisy]) for r in results]


def _fmt(x: Any, pct: bool = False) -> str:
    if x is None:
        return "-"
    return f"{x:.1f}%" if pct else f"{x:.2f}"


def _row(title: str, runs: int | str, c: dict[str, Any], b: dict[str, Any]) -> str:
    """One line of the comparison: recall, false alarms, median delay and lead time for both sets."""

    def cells(o: dict[str, Any]) -> str:
        return (
            f"{_fmt(o['recall']):>6s} {_fmt(o['false_alarm_rate']):>6s} {_fmt(o['median_delay_pct'], True):>6s} "
            f"{_fmt(o['flagged_before_fall']):>6s} {_fmt(o['median_lead_pct'], True):>6s} "
            f"{_fmt(o.get('median_delay_from_fall_pct'), True):>6s}"
        )

    return f"{title:52s} {runs!s:>7s} | {cells(c)} | {cells(b)}"


HEADER = (
    f"{'':52s} {'runs':>7s} | {'recall':>6s} {'f.a.':>6s} {'delay':>6s} {'early':>6s} {'lead':>6s} {'fall':>6s} | "
    f"{'recall':>6s} {'f.a.':>6s} {'delay':>6s} {'early':>6s} {'lead':>6s} {'fall':>6s}\n"
    f"{'':52s} {'c/h':>7s} | {'canary':^41s} | {'baseline':^41s}"
)


def _counts(results: list[RunResult]) -> str:
    collapses = sum(1 for r in results if r.label == "collapse" and not set(r.signatures) <= INFRASTRUCTURE)
    return f"{collapses}/{sum(1 for r in results if r.label == 'healthy')}"


def _tally(results: list[RunResult]) -> str:
    """The counts behind a row's recall and false-alarm rate, which the table rounds."""
    learning = [r for r in results if r.label == "collapse" and not set(r.signatures) <= INFRASTRUCTURE]
    healthy = [r for r in results if r.label == "healthy"]
    found = sum(1 for r in learning if r.hit(None) is not None)
    alarms = sum(1 for r in healthy if r.learning())
    return f"found {found}/{len(learning)}, false alarms {alarms}/{len(healthy)}"


def main(argv: list[str] | None = None) -> int:
    """Score Canary's detectors and the baseline on the labelled set and print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", action="store_true", help="print every run's alerts")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--speed", action="store_true", help="measure Monitor.feed points/s and exit")
    parser.add_argument("--lofo", action="store_true", help="add the leave-one-family-out table")
    args = parser.parse_args(argv)

    manifest = json.loads((LOG_DIR / "MANIFEST.json").read_text())["runs"]
    if args.speed:
        n, rate = feed_speed(list(manifest.values()))
        print(f"Monitor.feed: {n} points of {len(manifest)} logs, {rate:,.0f} points/s (best of 3)")
        return 0
    excluded = [name for name, entry in manifest.items() if entry["label"] == "excluded"]
    results = replay_all(manifest)
    canary, baseline = results["canary"], results["baseline"]
    generators = sorted({r.generator for r in canary if r.generator})
    report: dict[str, Any] = {}
    for set_name, res in results.items():
        report[set_name] = score(res)
        for split in SPLITS:
            report[f"{set_name}_{split}"] = score([r for r in res if r.split == split])
        for gen in generators:
            report[f"{set_name}_generator_{gen}"] = score([r for r in res if r.generator == gen])
        report[f"{set_name}_quiet"] = score(quiet_signatures_only(res))
        report[f"{set_name}_critical"] = score(critical_only(res))
        report[f"{set_name}_unseen_critical"] = score(
            critical_only([r for r in res if r.split not in LOOKED_AT])
        )
    report["paired"] = paired_delays(canary, baseline)
    for split in SPLITS:
        report[f"paired_{split}"] = paired_delays(
            [r for r in canary if r.split == split], [r for r in baseline if r.split == split]
        )
    lofo = leave_one_family_out(manifest) if args.lofo else None
    if lofo is not None:
        report["lofo"] = {k: v for k, v in lofo.items() if k != "left_out_runs"}
    if args.json:
        print(json.dumps(report, indent=1, default=str))
        return 0

    unseen = [r for r in canary if r.split not in LOOKED_AT]
    print(
        f"{len(canary)} runs: {_counts(canary)} learning collapses/healthy "
        f"({len(canary) - len(unseen)} looked at while tuning the detectors as they stand, {len(unseen)} held out"
        f" from them); {len({r.family for r in canary})} families (env x algorithm x intervention kind)"
    )
    print(f"left out: {', '.join(excluded)} (labelled 'excluded': see MANIFEST.md)\n" if excluded else "")
    print(
        "recall, false alarms (healthy runs with any learning alert), median delay (% of the run), early = share\n"
        "of the collapses whose performance fell below half its progress that were flagged before that fall, lead =\n"
        "median % of the run by which they were, fall = median delay from that fall rather than from the onset\n"
        "(negative: flagged before it)\n"
    )
    print(HEADER)
    print("per signature")
    for sig_name in sorted(report["canary"]["per_signature"]):
        c, b = report["canary"]["per_signature"][sig_name], report["baseline"]["per_signature"][sig_name]
        print(
            f"  {sig_name:50s} {c['runs']:7d} | {_fmt(c['recall']):>6s} {'':>6s} "
            f"{_fmt(c['median_delay_pct'], True):>6s} {'':>13s} | {_fmt(b['recall']):>6s} {'':>6s} "
            f"{_fmt(b['median_delay_pct'], True):>6s}"
        )
    print("per batch")
    for split in SPLITS:
        part = [r for r in canary if r.split == split]
        if part:
            seen = "seen" if split in LOOKED_AT else "unseen"
            print(
                _row(
                    f"  {split} ({seen})",
                    _counts(part),
                    report[f"canary_{split}"]["overall"],
                    report[f"baseline_{split}"]["overall"],
                )
            )
    unseen_base = [r for r in baseline if r.split not in LOOKED_AT]
    if unseen:
        print(
            _row(
                "  all held out from the detectors",
                _counts(unseen),
                score(unseen)["overall"],
                score(unseen_base)["overall"],
            )
        )
    if generators:
        print("per generator")
        for gen in generators:
            part = [r for r in canary if r.generator == gen]
            print(
                _row(
                    f"  {gen}",
                    _counts(part),
                    report[f"canary_generator_{gen}"]["overall"],
                    report[f"baseline_generator_{gen}"]["overall"],
                )
            )
    print(_row("whole set", _counts(canary), report["canary"]["overall"], report["baseline"]["overall"]))
    print(f"  canary: {_tally(canary)}; baseline: {_tally(baseline)}")
    c, b = report["canary_quiet"]["overall"], report["baseline_quiet"]["overall"]
    print(_row("whole set, quiet signatures only", _counts(canary), c, b))
    print(
        "  (only signatures that stay quiet on >= 90% of healthy runs count: the baseline's entropy and return"
        "\n   trip-wires fire on most healthy runs, so their 'delay' above says nothing about a collapse)"
    )
    print("critical alerts only (what stop and rollback act on by default; a warning only notifies)")
    for title, results_c, key in (
        ("  whole set", canary, "critical"),
        ("  all held out from the detectors", unseen, "unseen_critical"),
    ):
        if results_c:
            print(
                _row(
                    title,
                    _counts(results_c),
                    report[f"canary_{key}"]["overall"],
                    report[f"baseline_{key}"]["overall"],
                )
            )
            print(f"    canary: {_tally(critical_only(results_c))}")
    pd = report["paired"]
    print(
        f"paired delay over the {pd['runs']} collapses both found: canary {_fmt(pd['first_median_delay_pct'], True)}, "
        f"baseline {_fmt(pd['second_median_delay_pct'], True)} (faster: canary {pd['first_faster']}, "
        f"baseline {pd['second_faster']})"
    )
    if lofo is not None:
        print(
            f"\nleave one family out: settings chosen on the other families from {len(lofo['settings'])} grid points"
        )
        print(HEADER)
        for row in lofo["families"]:
            print(
                _row(
                    f"  {row['family']} [{row['setting']}]",
                    f"{row['collapses']}/{row['healthy']}",
                    row["canary"],
                    row["baseline"],
                )
            )
        print(
            _row(
                "every family, left out, pooled",
                _counts(lofo["left_out_runs"]),
                lofo["pooled"]["overall"],
                lofo["pooled_baseline"]["overall"],
            )
        )
        print(f"  canary: {_tally(lofo['left_out_runs'])}")
        lp = lofo["paired"]
        print(
            f"  paired delay over the {lp['runs']} both found: canary {_fmt(lp['first_median_delay_pct'], True)}, "
            f"baseline {_fmt(lp['second_median_delay_pct'], True)}"
        )
        print(
            "  grid points: [0] is what ships; "
            + "; ".join(
                f"[{i}] " + ", ".join(f"{k}={v:g}" for k, v in setting.items() if v != lofo["settings"][0][k])
                for i, setting in enumerate(lofo["settings"])
                if i and any(row["setting"] == i for row in lofo["families"])
            )
        )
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
