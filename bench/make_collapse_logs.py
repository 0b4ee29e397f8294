"""Remake the labelled set of real training logs in bench/collapse_logs/ that the collapse benchmark replays.

Every log is a real training run: Stable-Baselines3 (bench/sb3_collapse_run.py), a CleanRL-style single-file
SAC of our own (bench/cleanrl_style_sac.py), or Canary's own trainers (bench/canary_collapse_run.py). A
collapsing run is made by a real intervention at a known step (a reward change, a lower target entropy, tau = 1,
a far higher learning rate, many more PPO epochs, a NaN from the environment, a slowed-down step), mid-run or
from step 0; that step is the labelled onset. Nothing here writes a metric value that training did not produce.
The runs and their labels are data (bench/collapse_runs.py); the labelling rule is `outcome`
(bench/collapse_outcome.py).

    python bench/make_collapse_logs.py              # every run missing from the set (one process, 1 thread)
    python bench/make_collapse_logs.py --only NAME  # (re)make the named runs
    python bench/make_collapse_logs.py --list       # the runs and their labels
    python bench/make_collapse_logs.py --outcomes   # what each run's log shows against its label

Two `--only` processes with disjoint names may run at once: each updates MANIFEST.json under a file lock,
re-reading it first, so neither loses the other's entries.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

# bench/ is not a package; its modules import one another by name, also when a test loads this file by path.
sys.path.insert(0, str(Path(__file__).resolve().parent))

from collapse_outcome import outcome
from collapse_runs import (
    HELDOUT_5_ABOUT,
    HELDOUT_6_ABOUT,
    RUNS,
    RunSpec,
    family,
    generator,
    truth_file,
)

__all__ = ["OUT_DIR", "RUNS", "main", "outcome"]

OUT_DIR = Path(__file__).resolve().parent / "collapse_logs"


def _manifest_entry(spec: RunSpec, path: Path, seconds: float) -> dict[str, Any]:
    entry = asdict(spec)
    entry["file"] = path.name
    entry["onset_step"] = (
        spec.intervention.at_step if spec.intervention and spec.label == "collapse" else None
    )
    entry["signatures"] = list(spec.signatures)
    entry["family"] = family(spec)
    entry["generator"] = generator(spec)
    entry["truth_file"] = truth_file(spec)
    entry["command"] = f"python bench/make_collapse_logs.py --only {spec.name}"
    entry["train_seconds"] = round(seconds, 1)
    return entry


# Each held-out batch's first score (`python bench/bench_collapse.py` at the commit named), kept because later
# detector changes looked at the batch: the figures the detectors earned before anyone tuned them on it.
FIRST_SCORES = [
    "heldout1 (20 runs), detectors of commit 74ae512, labels by the final-10% rule: recall 0.89 (8 of 9), "
    "false alarms 3 of 11 healthy runs (2 critical), median delay 4.9% (baseline 5.0%); paired delay 4.9% vs "
    "5.2% over the 6 collapses both found. With the stretch rule's one relabel (sb3_sac_pendulum_tau1_s6): recall "
    "0.90, false alarms 2 of 10, median delay 6.3% (baseline 5.0%).",
    "heldout2 (21 runs, 1 excluded), the same detectors: recall 0.80 (8 of 10), false alarms 4 of 10 healthy runs "
    "(2 critical), median delay 2.9% (baseline 4.0%); paired delay 2.7% vs 4.0% over 7. The false alarms were "
    "return/length warnings on PPO CartPole runs with deep dips that recovered, and a tau = 1 SAC run whose "
    "return fell and climbed back; the detectors were then changed (commit 5219e6c).",
    "heldout3 (20 runs), detectors of commit 5219e6c (since then only made faster, with the same output on the "
    "whole set): recall 1.00 (10 of 10; baseline 0.90), "
    "false alarms 1 of 10 healthy runs (baseline 10 of 10): a noisy SAC run whose return fell back in early "
    "learning (steps 1,400-1,700 of 10,000); median delay 3.0% (baseline 4.0%); paired delay 3.0% vs 4.0% over "
    "the 9 collapses both found (Canary faster on 7, the baseline on 1).",
    "heldout4 (20 runs), the same detectors: recall 0.89 (8 of 9; baseline 0.67; the miss is a PPO run given 200 "
    "epochs that ended at 42% of its progress without ever staying low), false alarms 1 of 11 healthy runs, a "
    "warning (baseline 11 of 11): an SAC entropy warning on an InvertedPendulum run whose reward change lowered "
    "its entropy 0.7 nats, under the outcome rule's 1 nat; median delay 3.3% (baseline 4.0%); paired 3.3% vs "
    "4.0% over 6. Batches 3 and 4 together (19 collapses, 21 healthy): recall 0.95 (baseline 0.79), false "
    "alarms 2 of 21 (baseline 21 of 21), median delay 3.0% (baseline 4.0%), paired 3.0% vs 4.0% over 15 "
    "(Canary faster on 11, the baseline on 2).",
    "heldout5 (28 runs, 1 excluded; 23 families none of the earlier batches has: SAC on HalfCheetah, Hopper, "
    "Walker2d, LunarLanderContinuous, MountainCarContinuous, PPO on LunarLander and Hopper, a CleanRL-style SAC, "
    "SB3 logs with only SB3's own keys, null- and CSV-written NaNs), detectors of commit 2497b03 (their learning "
    "rules as of b835513, frozen before the batch was trained): recall 0.83 (10 of 12; baseline 0.75), false "
    "alarms 2 of 15 healthy runs (baseline 4 of 15), median delay 8.1% (baseline 10.0%). Missed: an SB3 SAC "
    "Hopper run given an alive penalty (episode length and return), and an InvertedPendulum run whose 50x "
    "learning rate cut alpha 15-fold and the entropy 1.05 nats (just over the rule's 1 nat). False alarms: an "
    "entropy alert on an InvertedPendulum run whose target entropy was -30 from step 0 (alpha fell 1000-fold; "
    "the entropy stayed above the rule's -4 nats per dimension, so healthy by outcome), and a return crash on "
    "the CleanRL-style tau = 1 run, which fell at the intervention and recovered. Slow detections: the "
    "CleanRL-style entropy collapse (31% of the run: alpha had not settled before the target changed, so only "
    "the alpha-below-1e-3 rule fired), PPO LunarLander collapses that begin well after their intervention "
    "(10-18%), and HalfCheetah's 50x learning rate (23%). Whole set then (62 collapses, 68 healthy): recall "
    "0.94, false alarms 0.10, median delay 4.0%; leave-one-family-out pooled over 41 families the same (the "
    "shipped settings won on all but 3 families); baseline 0.79, 0.84, 4.3%.",
]


def _log_format(entry: dict[str, Any]) -> str:
    """How a run's log is stored, as MANIFEST.md names it."""
    if entry.get("native"):
        what = f"SB3's own progress.{entry['native']} (wide)"
    elif entry.get("tb"):
        what = "TensorBoard"
    elif entry.get("csv"):
        what = "CSV (non-finite as nan/inf)"
    elif entry.get("encoding") == "null":
        what = "JSON Lines (non-finite as null)"
    else:
        what = "JSON Lines"
    return what + (f" + truth file {entry['truth_file']}" if entry.get("truth_file") else "")


def write_manifest_md(manifest: dict[str, Any], path: Path) -> None:
    """A table of the runs for people; MANIFEST.json beside it is what the benchmark reads."""
    lines = [
        "# Labelled collapse logs",
        "",
        "Real training logs of Stable-Baselines3, of a CleanRL-style SAC script and of Canary's own trainers (no",
        "value was written by hand). A collapsing run was made to collapse by an intervention at `onset_step`",
        "(0: active from the first step); its labelled signatures are the ones that intervention caused, checked",
        "against the log by one fixed rule (`python bench/make_collapse_logs.py --outcomes`; an intervention that",
        "did not collapse its run is labelled by that outcome). `split`: `tuning` runs were looked at while the",
        "detectors were first adjusted; each `heldoutN` batch was specified and labelled before it was trained",
        "and scored once with the detectors of that time (its first score is below). heldout1 and heldout2 were",
        "looked at when the detectors changed after them (commit 5219e6c); heldout3 and heldout4 have not been;",
        "heldout5 was scored once with the detectors of commit 2497b03 (first score below). `excluded` runs: kept,",
        "not scored.",
        "Remake any run with its command (one CPU thread; SAC runs take one to three minutes on an idle core).",
        "`family` is env|algorithm|intervention kind; `generator` names what wrote the log: `sb3` (SB3's logger",
        "plus a callback logging entropy, mean Q and saturation under Canary's names), `sb3_default_keys` (only",
        "the keys SB3 logs itself), `cleanrl_style` (bench/cleanrl_style_sac.py, CleanRL's TensorBoard names),",
        "`canary` (`canary train --log-jsonl`).",
        "",
        "First scores of the held-out batches:",
        "",
        *[f"- {line}" for line in FIRST_SCORES],
        "",
        "The fifth held-out batch (heldout5): families the set lacked, made by other generators:",
        "",
        *[f"- {line}" for line in HELDOUT_5_ABOUT],
        "",
        "The sixth held-out batch (heldout6): SB3 runs logged by SB3's own writers, as its users' runs are:",
        "",
        *[f"- {line}" for line in HELDOUT_6_ABOUT],
        "",
        "| run | split | label | signatures | onset | steps | family | generator | format | intervention | note "
        "| command |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, e in manifest["runs"].items():
        iv = e["intervention"]
        what = f"{iv['kind']} {iv['params']}" if iv else "-"
        onset = "-" if e["onset_step"] is None else e["onset_step"]
        cells = [
            name,
            e.get("split", "tuning"),
            e["label"],
            ", ".join(e["signatures"]) or "-",
            str(onset),
            str(e["total_timesteps"]),
            f"{e['family']} ({e['n_envs']} env)",
            e["generator"],
            _log_format(e),
            what,
            e["note"] or "-",
            f"`{e['command']}`",
        ]
        # a bare | (families, |Q| in notes) would split a cell
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    path.write_text("\n".join(lines) + "\n")


@contextmanager
def _manifest(out: Path) -> Iterator[dict[str, Any]]:
    """MANIFEST.json read fresh under a lock and written back (with MANIFEST.md) when the block ends."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "MANIFEST.json"
    lock = os.open(out, os.O_RDONLY)  # the directory itself is the lock: no lock file lands in the set
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second `--only` process waits here instead of overwriting
        manifest: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {"runs": {}}
        yield manifest
        # Labels live in RUNS: refresh them (and the notes) in every entry, keeping its measured fields.
        for spec in RUNS:
            old = manifest["runs"].get(spec.name)
            if old is not None:
                fresh = _manifest_entry(spec, out / old["file"], old["train_seconds"])
                manifest["runs"][spec.name] = {**fresh, "ended": old.get("ended", "completed")}
        manifest["runs"] = {r.name: manifest["runs"][r.name] for r in RUNS if r.name in manifest["runs"]}
        if manifest["runs"]:
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
            os.replace(tmp, path)  # a reader never sees half a manifest
            write_manifest_md(manifest, out / "MANIFEST.md")
    finally:
        os.close(lock)  # closing the descriptor releases the lock


def _train_one(spec: RunSpec, out: Path) -> tuple[Path, str | None]:
    if spec.algo.startswith("canary"):
        from canary_collapse_run import train_canary

        return train_canary(spec, out)
    if spec.algo == "cleanrl_sac":
        from cleanrl_style_sac import train_spec

        return train_spec(spec, out)
    from sb3_collapse_run import train_sb3

    return train_sb3(spec, out)


def main(argv: list[str] | None = None) -> int:
    """Train the runs that are asked for (or missing) one after another and update the MANIFEST."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="run names to (re)make")
    parser.add_argument("--list", action="store_true", help="print the runs and their labels")
    parser.add_argument("--out", type=Path, default=OUT_DIR)
    parser.add_argument(
        "--outcomes", action="store_true", help="print what each run's log shows against its label, and exit"
    )
    parser.add_argument("--split", default=None, help="with --outcomes or --list: only this batch")
    args = parser.parse_args(argv)
    if args.outcomes:
        runs = json.loads((args.out / "MANIFEST.json").read_text())["runs"]
        for entry in runs.values():
            if args.split and entry.get("split") != args.split:
                continue
            print(
                json.dumps(
                    {
                        k: (round(v, 3) if isinstance(v, float) else v)
                        for k, v in outcome(entry, args.out).items()
                    }
                )
            )
        return 0

    by_name = {r.name: r for r in RUNS}
    if args.list:
        for r in RUNS:
            if args.split and r.split != args.split:
                continue
            onset = r.intervention.at_step if r.intervention else "-"
            print(f"{r.name:45s} {r.label:9s} {','.join(r.signatures) or '-':40s} onset={onset}  {family(r)}")
        return 0
    unknown = [n for n in args.only or [] if n not in by_name]
    if unknown:
        print(f"unknown run(s): {', '.join(unknown)}", file=sys.stderr)
        return 2

    with _manifest(args.out) as manifest:
        done = {n for n, e in manifest["runs"].items() if (args.out / e["file"]).exists()}
    # Cheapest first (PPO on CartPole takes seconds, SAC minutes), so an interrupted remake keeps the most runs.
    for spec in sorted(RUNS, key=lambda r: (r.algo != "ppo", r.algo.startswith("canary"))):
        if args.only is not None and spec.name not in args.only:
            continue
        if args.only is None and spec.name in done:
            continue
        t0 = time.time()
        path, ended = _train_one(spec, args.out)
        seconds = time.time() - t0
        with _manifest(args.out) as manifest:
            manifest["runs"][spec.name] = {
                **_manifest_entry(spec, path, seconds),
                "ended": ended or "completed",
            }
        print(f"{spec.name}: {seconds:.0f} s -> {path.name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
