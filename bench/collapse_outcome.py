"""The labelling rule of the collapse set: what a run's log shows happened, against its label.

It reads the log as written (JSON Lines with NaN written as a bare token, as a string or as `null`; CSV with
"nan"/"inf"; TensorBoard) and, where the run has one, the sidecar truth file of measurements the log itself
lacks (entropy, mean Q, saturation of a run that logs only Stable-Baselines3's default keys). The detectors are
never given the truth file; the rule is never given anything a detector produced.
"""

from __future__ import annotations

import itertools
import math
import statistics
from pathlib import Path
from typing import Any

from collapse_runs import ACTION_DIMS

# With no healthy stretch before the onset (an intervention active from step 0) there is nothing of the run's
# own to compare with; these bounds hold for any run. A stochastic SAC policy with the usual target entropy
# (-1 per action dimension) ends near -1 nat per dimension (-1.2 to 0 over every healthy SAC run of the first
# four batches), so 3 nats below that target is far out of its range; alpha falling 100-fold from its largest
# value (healthy runs: 2- to 50-fold) says the entropy loop is still pushing it down; the soft Q of a reward r
# per step cannot pass max|r| / (1 - gamma) (healthy runs: at most 0.31 of it).
ENTROPY_PER_DIM_FLOOR = -4.0
ALPHA_FALL = 0.01
Q_BOUND_FACTOR = 10.0
DEFAULT_GAMMA = 0.99  # SB3's and CleanRL's SAC default, where the spec names none
# A performance series can only lose progress it made: its best level must have risen above its start by more
# than twice the point-to-point noise (about 2.5 standard errors of the difference of two 5-point medians).
# Before this rule a return that never left its noise had every dip counted against a "best" set by noise
# (two runs of the eleventh and twelfth batches, found after they were scored).
PROGRESS_NOISE = 2.0


def read_log(path: Path) -> list[Any]:
    """Every point of a log, read as `canary doctor` reads it (a JSON `null` in a long log is a non-finite point)."""
    from canary.logreaders import read_points

    return list(read_points(path))


def signal_series(points: list[Any], signal: str) -> list[tuple[int, float]]:
    """One canonical signal's finite points in step order, from its eval key where there is one."""
    from rl.collapse import names

    keys: dict[str, Any] = {}
    for p in points:
        sgl = names.signal_for(p.key)
        if sgl is not None and sgl.name == signal:
            keys[p.key] = sgl
    if not keys:
        return []
    key = sorted(keys, key=lambda k: keys[k].source != "eval")[0]
    sign = keys[key].sign
    return sorted((p.step, p.value * sign) for p in points if p.key == key and math.isfinite(p.value))


def outcome(entry: dict[str, Any], log_dir: Path) -> dict[str, Any]:
    """What a run's log shows happened, against its label: the check a label by intervention must pass.

    Performance (return; episode length where the label names it) "collapsed" when its median over the last
    10% of the run keeps less than half of the progress the run had made before the onset, or when it stayed
    below a quarter of the progress it had made so far for a stretch of at least 20% of the run (the issue's
    "far below the run's own best, and staying there"; a collapse the run climbed out of only near its end is
    still one). Progress: a 5-point running median above the median of the first 5% (or the first point, for
    sparse evals), counted only once it exceeds PROGRESS_NOISE times the series' point-to-point noise (a return
    that never left its noise has no progress to lose); the last 10% of its points, for a run that stopped
    early. The entropy "collapsed" when it ends more than 1 nat below its level before the onset and alpha
    ended at least ten-fold lower; Q "diverged" when a 3-point median of |Q| after the onset passes ten times
    its largest magnitude before; non-finite when a watched series (losses, Q, alpha, …) holds a NaN or
    infinity at or after the onset. A collapse label whose signature did not happen is relabelled by outcome
    (the MANIFEST notes say so for every such run). An intervention active from step 0 leaves no level before
    it: there, the entropy "collapsed" when it ends below ENTROPY_PER_DIM_FLOOR nats per action dimension with
    alpha at most ALPHA_FALL of its largest value, and Q "diverged" when a 3-point median of |Q| passes
    Q_BOUND_FACTOR times the reward bound max|r| / (1 - gamma) (r: the largest per-step mean of the logged
    episodes, return / length). Where a run has a truth file (its log holds only the keys its library logs
    itself), the rule reads the entropy, mean Q and saturation from it; non-finite values are looked for in the
    log alone, since that is what a detector sees.
    The first held-out batch was labelled by the final-10% rule alone, which called a run whose return
    sat at the random policy's level for 30% of the run healthy; the stretch rule was added then, and every
    label was rechecked with it (the second held-out batch was labelled by it from the start). The progress
    test was added after the twelfth batch was scored and every label rechecked with it (two changed).
    """
    from rl.collapse import names

    logged = read_log(log_dir / entry["file"])
    # truth points first, so that where both hold a signal (CleanRL's Q values) the rule reads the truth file's
    truth = read_log(log_dir / entry["truth_file"]) if entry.get("truth_file") else []
    points = truth + logged
    total = max(p.step for p in points)
    onset = entry["onset_step"]
    if onset is None:
        at = (entry["intervention"] or {}).get("at_step")
        onset = total if at is None else at
    out: dict[str, Any] = {"run": entry["name"], "label": entry["label"]}

    def retained(signal: str) -> tuple[float | None, float | None]:
        series = signal_series(points, signal)
        if len(series) < 10:
            return None, None
        early = [v for s, v in series if s <= 0.05 * total] or [series[0][1]]  # sparse evals: the first one
        base = statistics.median(early)
        before = [v for s, v in series if s <= onset]
        if len(before) < 5:
            return None, None
        best = max(statistics.median(before[i : i + 5]) for i in range(len(before) - 4))
        values = [v for _, v in series]
        # a windowed mean logged more often than episodes end repeats itself: repeats are not noise
        changes = [abs(b - a) for a, b in itertools.pairwise(values) if b != a]
        least_progress = (
            PROGRESS_NOISE * 1.4826 * statistics.median(changes) / math.sqrt(2) if changes else 0.0
        )
        final = statistics.median(v for _, v in series[-max(1, len(series) // 10) :])
        # the longest stretch (fraction of the run) below a quarter of the progress made so far
        start = onset if onset < total else 0.05 * total
        running, since, longest = None, None, 0.0
        for i in range(4, len(series)):
            step = series[i][0]
            level = statistics.median(v for _, v in series[i - 4 : i + 1])
            running = level if running is None else max(running, level)
            low = (
                step > start and running - base > least_progress and (level - base) < 0.25 * (running - base)
            )
            if low and since is None:
                since = step
            if since is not None:
                longest = max(longest, (step - since) / total)
            if not low:
                since = None
        return ((final - base) / (best - base) if best - base > least_progress else None), longest

    (out["return_retained"], out["return_low_stretch"]) = retained(names.RETURN)
    (out["episode_len_retained"], out["episode_len_low_stretch"]) = retained(names.EPISODE_LEN)

    def crashed(kind: str) -> bool:
        r, stretch = out[f"{kind}_retained"], out[f"{kind}_low_stretch"]
        return (r is not None and r < 0.5) or (stretch is not None and stretch >= 0.2)

    entropy, alpha = signal_series(points, names.ENTROPY), signal_series(points, names.ALPHA)
    if [1 for s, _ in entropy if s <= onset] and [1 for s, _ in alpha if s <= onset]:
        h_before = statistics.median([v for s, v in entropy if s <= onset][-10:])
        h_after = statistics.median([v for _, v in entropy[-max(1, len(entropy) // 10) :]])
        a_before = statistics.median([v for s, v in alpha if s <= onset][-10:])
        a_after = statistics.median([v for _, v in alpha[-max(1, len(alpha) // 10) :]])
        out["entropy_drop_nats"] = h_before - h_after
        out["alpha_ratio"] = a_after / a_before if a_before > 0 else None
    elif entropy and alpha:  # active from the start: bounds that hold for any run
        dims = ACTION_DIMS.get(entry["env_id"], 1)
        out["entropy_per_dim_final"] = (
            statistics.median(v for _, v in entropy[-max(1, len(entropy) // 10) :]) / dims
        )
        a_final = statistics.median(v for _, v in alpha[-max(1, len(alpha) // 10) :])
        a_max = max(v for _, v in alpha)
        out["alpha_fall"] = a_final / a_max if a_max > 0 else None
    q = signal_series(points, names.Q_VALUE)
    if [1 for s, _ in q if s <= onset]:
        q_before = max(abs(v) for s, v in q if s <= onset)
        after = [abs(v) for s, v in q if s > onset]
        peaks = [statistics.median(after[i : i + 3]) for i in range(max(0, len(after) - 2))]
        out["q_growth"] = max(peaks) / q_before if peaks and q_before > 0 else None
    elif q:
        returns, lengths = (
            dict(signal_series(points, names.RETURN)),
            dict(signal_series(points, names.EPISODE_LEN)),
        )
        per_step = [abs(r / lengths[s]) for s, r in returns.items() if lengths.get(s)]
        gamma = entry["hparams"].get("gamma", DEFAULT_GAMMA)
        bound = max(per_step) / (1 - gamma) if per_step else None
        peaks = [statistics.median(abs(v) for _, v in q[i : i + 3]) for i in range(max(0, len(q) - 2))]
        out["q_over_bound"] = max(peaks) / bound if peaks and bound else None
    happened = {
        "return_crash": crashed("return"),
        "episode_length_crash": crashed("episode_len"),
        "sac_entropy_collapse": (
            out.get("entropy_drop_nats", 0) > 1.0 and (out.get("alpha_ratio") or 1) <= 0.1
        )
        or (
            out.get("entropy_per_dim_final", 0) < ENTROPY_PER_DIM_FLOOR
            and (out.get("alpha_fall") or 1) <= ALPHA_FALL
        ),
        "q_divergence": (out.get("q_growth") or 0) >= 10 or (out.get("q_over_bound") or 0) >= Q_BOUND_FACTOR,
        "non_finite": any(
            p.step >= onset and not math.isfinite(p.value) and names.watched_for_non_finite(p.key)
            for p in logged
        ),
    }
    out["labelled"] = {s: happened.get(s) for s in entry["signatures"]}
    out["unlabelled_but_seen"] = [s for s, seen in happened.items() if seen and s not in entry["signatures"]]
    return out
