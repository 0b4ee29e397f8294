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
    HELDOUT_7_ABOUT,
    HELDOUT_8_ABOUT,
    HELDOUT_9_ABOUT,
    HELDOUT_10_ABOUT,
    HELDOUT_11_ABOUT,
    HELDOUT_12_ABOUT,
    HELDOUT_13_ABOUT,
    HELDOUT_14_ABOUT,
    HELDOUT_15_ABOUT,
    HELDOUT_16_ABOUT,
    HELDOUT_17_ABOUT,
    HELDOUT_18_ABOUT,
    HELDOUT_19_ABOUT,
    HELDOUT_20_ABOUT,
    HELDOUT_21_ABOUT,
    HELDOUT_22_ABOUT,
    HELDOUT_23_ABOUT,
    HELDOUT_24_ABOUT,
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
# detector changes looked at the batch: the figures the detectors earned before anyone tuned them on it. Data,
# in FIRST_SCORES.json beside the logs; a new batch's first score is appended there when it is scored.
FIRST_SCORES_FILE = OUT_DIR / "FIRST_SCORES.json"


def first_scores() -> list[dict[str, Any]]:
    """The held-out batches' first scores, oldest first."""
    scores: list[dict[str, Any]] = json.loads(FIRST_SCORES_FILE.read_text())
    return scores


def _fraction(pair: list[int] | None) -> str:
    return "-" if pair is None else f"{pair[0]}/{pair[1]} ({pair[0] / pair[1]:.2f})"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value}%"  # a delay over no found collapse is none


def first_scores_md(scores: list[dict[str, Any]]) -> list[str]:
    """The first scores as a markdown table, each batch's note under it."""
    lines = [
        "| batch | runs | detectors | recall | false alarms | median delay | baseline recall | baseline false "
        "alarms | baseline delay | paired delay (both found) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in scores:
        canary, base, paired = s["canary"], s["baseline"], s.get("paired_delay_pct")
        base_recall = base.get("recall")
        lines.append(
            f"| {s['batch']} | {s['runs']}"
            + (f" ({s['excluded']} excluded)" if s.get("excluded") else "")
            + f" | {s['detectors']} | {_fraction(canary['recall'])} | {_fraction(canary['false_alarms'])} "
            f"| {_pct(canary['median_delay_pct'])} | {'-' if base_recall is None else base_recall} "
            f"| {_fraction(base.get('false_alarms'))} | {_pct(base['median_delay_pct'])} | "
            + (
                "-"
                if paired is None
                else f"{paired['canary']}% vs {paired['baseline']}% over {paired['collapses']}"
            )
            + " |"
        )
        again = s.get("relabelled")
        if again:  # the same detectors' figures once a fix of the labelling rule changed labels of the batch
            lines.append(
                f"| {s['batch']}, relabelled | | {s['detectors']} | {_fraction(again['canary']['recall'])} "
                f"| {_fraction(again['canary']['false_alarms'])} | {again['canary']['median_delay_pct']}% "
                f"| {again['baseline']['recall']} | {_fraction(again['baseline']['false_alarms'])} "
                f"| {again['baseline']['median_delay_pct']}% | - |"
            )
    lines.append("")
    lines += [
        f"- {s['batch']}: {s.get('about', '')} {s['note']}".replace(":  ", ": ")
        + (f" Relabelled since: {s['relabelled']['why']}." if s.get("relabelled") else "")
        for s in scores
    ]
    return lines


def _log_format(entry: dict[str, Any]) -> str:
    """How a run's log is stored, as MANIFEST.md names it."""
    if entry.get("native") == "monitor":
        what = "SB3's Monitor files (a folder, one per env)"
    elif entry.get("native") == "log":
        what = "SB3's own text log.txt (3 significant digits)"
    elif entry.get("native"):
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


# The later held-out batches in MANIFEST.md: each one's heading (as its lines) and its spec's description.
BATCH_SECTIONS: list[tuple[tuple[str, ...], list[str]]] = [
    (
        ("The fifth held-out batch (heldout5): families the set lacked, made by other generators:",),
        HELDOUT_5_ABOUT,
    ),
    (
        (
            "The sixth held-out batch (heldout6): SB3 runs logged by SB3's own writers, as its users' runs are:",
        ),
        HELDOUT_6_ABOUT,
    ),
    (
        (
            "The seventh held-out batch (heldout7): longer SB3 runs logged by SB3's own writers, new families, two",
            "CleanRL-style runs:",
        ),
        HELDOUT_7_ABOUT,
    ),
    (
        (
            "The eighth held-out batch (heldout8): the seventh batch's untrained runs, and more SB3 PPO logged by SB3's",
            "own writers:",
        ),
        HELDOUT_8_ABOUT,
    ),
    (
        (
            "The ninth held-out batch (heldout9): SAC on MuJoCo and PPO families no batch had, with healthy runs of the",
            "same envs:",
        ),
        HELDOUT_9_ABOUT,
    ),
    (
        (
            "The tenth held-out batch (heldout10): more SAC on MuJoCo and Box2D and PPO families no batch had:",
        ),
        HELDOUT_10_ABOUT,
    ),
    (
        (
            "The eleventh held-out batch (heldout11): CleanRL-style SAC on two MuJoCo tasks, NaN rewards in two more",
            "formats, a target entropy wrong from step 0, and PPO on HalfCheetah and InvertedPendulum:",
        ),
        HELDOUT_11_ABOUT,
    ),
    (
        (
            "The twelfth held-out batch (heldout12): hard negatives whose intervention ends after a tenth of the run or",
            "less, beside PPO on Walker2d and two more collapses:",
        ),
        HELDOUT_12_ABOUT,
    ),
    (
        (
            "The thirteenth held-out batch (heldout13): four envs no batch had (Reacher, InvertedDoublePendulum, Pusher,",
            "BipedalWalker), from every generator:",
        ),
        HELDOUT_13_ABOUT,
    ),
    (
        (
            "The fourteenth held-out batch (heldout14): collapses on the thirteenth's envs, healthy runs of two more:",
        ),
        HELDOUT_14_ABOUT,
    ),
    (
        ("The fifteenth held-out batch (heldout15): CleanRL-style SAC on envs and interventions it lacked:",),
        HELDOUT_15_ABOUT,
    ),
    (
        (
            "The sixteenth held-out batch (heldout16): SB3 hard negatives on envs and kinds the twelfth lacked, three",
            "collapses that stay, two healthy runs:",
        ),
        HELDOUT_16_ABOUT,
    ),
    (
        ("The seventeenth held-out batch (heldout17): a mix like the runs users bring, SB3 SAC and PPO:",),
        HELDOUT_17_ABOUT,
    ),
    (
        (
            "The eighteenth held-out batch (heldout18): families the set lacked, SB3 and CleanRL-style SAC, SB3 PPO:",
        ),
        HELDOUT_18_ABOUT,
    ),
    (
        (
            "The nineteenth held-out batch (heldout19): SB3 runs kept only as Monitor files or SB3's text log:",
        ),
        HELDOUT_19_ABOUT,
    ),
    (
        ("The twentieth held-out batch (heldout20): new families, mostly healthy runs and hard negatives:",),
        HELDOUT_20_ABOUT,
    ),
    (
        ("The twenty-first held-out batch (heldout21): two kinds of intervention no batch has:",),
        HELDOUT_21_ABOUT,
    ),
    (
        (
            "The twenty-second held-out batch (heldout22): the first scored with the gap's jump alarming at once:",
        ),
        HELDOUT_22_ABOUT,
    ),
    (
        (
            "The twenty-third held-out batch (heldout23): the first scored with the gap that jumps wider alarming:",
        ),
        HELDOUT_23_ABOUT,
    ),
    (
        ("The twenty-fourth held-out batch (heldout24): every run through SB3's own writers:",),
        HELDOUT_24_ABOUT,
    ),
]


def _batch_sections() -> list[str]:
    """MANIFEST.md's paragraph for each later held-out batch: its heading, then its description as a list."""
    lines: list[str] = []
    for heading, about in BATCH_SECTIONS:
        lines += [*heading, "", *[f"- {line}" for line in about], ""]
    return lines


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
        "looked at when the detectors changed after them (commit 5219e6c); heldout3 and heldout4 were looked at when",
        "two of their false alarms were removed (commits b1ad6ed, 6ddc85a), after their first scores below;",
        "heldout5 was scored once with the detectors of commit 2497b03 and looked at after; heldout6 and heldout7",
        "were each scored once with the detectors frozen before they were trained (first scores below), and looked",
        "at when the detectors changed after them (commit ac07237); heldout8 was scored once with those and looked",
        "at for the stretch and slide rules (commit a7a62f5); heldout9 was scored once with those and looked at",
        "when its false alarm was removed (commit 9b4866d); heldout10 was scored once with the detectors of",
        "8bc3309 and looked at for the weaker arming and the under rule (commit 2bd1ffc); heldout11 and",
        "heldout12 were scored once with those; heldout13 to heldout15 with the same alerts (commit 934be7e),",
        "and heldout15 was looked at for the length rules' unarmed-return agreement after (commit e0f0b05);",
        "heldout16 and heldout17 were scored once with the detectors of 6b5abab (the alerts of e0f0b05), heldout18",
        "with those of 8719acf (the same alerts), heldout19 with those of 4d98596, heldout20 with those of 2c9786c",
        "and heldout21 with those of ad48b78 (the same alerts); heldout22 with those of 9f9d97a (AlphaCollapse.K_JUMP",
        "1: the same alarms, 23 entropy alerts a log point sooner); heldout23 with those of cddcd7f (a gap already",
        "open that jumps wider alarms too); heldout24 with those of 656b8b8 (the alarms of cddcd7f).",
        "`excluded` runs: kept, not scored.",
        "Remake any run with its command (one CPU thread; SAC runs take one to three minutes on an idle core).",
        "`family` is env|algorithm|intervention kind; `generator` names what wrote the log: `sb3` (SB3's logger",
        "plus a callback logging entropy, mean Q and saturation under Canary's names), `sb3_default_keys` (only",
        "the keys SB3 logs itself), `sb3_native` (SB3's own writers at its own cadence: progress.csv,",
        "progress.json, log.txt), `sb3_monitor` (only SB3's Monitor files: each episode's return and length),",
        "`cleanrl_style` (bench/cleanrl_style_sac.py, CleanRL's TensorBoard names), `canary` (`canary train",
        "--log-jsonl`).",
        "",
        "First scores of the held-out batches:",
        "",
        *first_scores_md(first_scores()),
        "",
        *_batch_sections(),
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
