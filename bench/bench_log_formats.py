"""Does a run diagnosed from SB3's text log raise the alerts its exact log raises?

    python bench/bench_log_formats.py           # the comparison and both scores
    python bench/bench_log_formats.py --runs    # plus every run whose alerts differ

SB3's `log` and `stdout` formats print each dump as a table with floats at three significant digits. Every
Stable-Baselines3 log of the labelled set (bench/collapse_logs: SB3's own progress files, its TensorBoard files,
and the JSON Lines points of SB3 runs) is written again as `log.txt` by SB3's own HumanOutputFormat, one table
per logged step, with the integers SB3 logs as integers (`time/*`, `train/n_updates`); the file is read back by
`canary doctor`'s reader and both versions are replayed through the detectors as `canary doctor` replays them.
Printed: how many runs raise the same alerts (signature, severity, onset and detection step), the runs that do
not, and recall / false alarms / median delay of both versions beside each other. The values are the runs'
own; only SB3's rounding stands between the two.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_collapse as bc  # noqa: E402

from canary.logreaders import Point, read_points  # noqa: E402
from rl.collapse import names as signal_names  # noqa: E402

SB3_GENERATORS = ("sb3", "sb3_default_keys", "sb3_native")
_INTEGER_KEYS = ("time/", "train/n_updates")  # what SB3 records as Python ints


def write_sb3_text(points: list[Point], path: Path) -> None:
    """The points as SB3's HumanOutputFormat writes them: one table per step, `time/total_timesteps` its step."""
    from stable_baselines3.common.logger import HumanOutputFormat

    by_step: dict[int, dict[str, Any]] = defaultdict(dict)
    for p in points:
        integral = p.key.startswith(_INTEGER_KEYS) and p.value == p.value and float(p.value).is_integer()
        by_step[p.step][p.key] = int(p.value) if integral else float(p.value)
    with path.open("w") as fh:
        writer = HumanOutputFormat(fh)
        for step in sorted(by_step):
            values = {**by_step[step], "time/total_timesteps": step}
            writer.write(values, dict.fromkeys(values), step)  # type: ignore[arg-type]  # SB3 reads None as "no format excluded"


def main(argv: list[str] | None = None) -> int:
    """Render, read back, replay and compare; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", action="store_true", help="list every run whose alerts differ")
    args = parser.parse_args(argv)
    manifest = json.loads((bc.LOG_DIR / "MANIFEST.json").read_text())["runs"]
    chosen = {
        n: e for n, e in manifest.items() if e.get("generator") in SB3_GENERATORS and e["label"] != "excluded"
    }
    exact = bc.replay_all(chosen, {"canary": bc.canary_detections})["canary"]
    rendered: list[bc.RunResult] = []
    differ: list[tuple[str, list[bc.Detection], list[bc.Detection]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for result in exact:
            entry = chosen[result.name]
            points, _ = bc._load(entry)
            text = Path(tmp) / f"{result.name}.log.txt"
            write_sb3_text(points, text)
            read = sorted(read_points(text), key=lambda p: (p.step, signal_names.feed_order(p.key)))
            detections = bc.canary_detections(read, max(p.step for p in read))
            rendered.append(bc.RunResult(**{**result.__dict__, "detections": detections}))
            if detections != result.detections:
                differ.append((result.name, result.detections, detections))
    print(
        f"{len(exact)} SB3 runs of the labelled set, each written again as SB3's log.txt (3 significant digits) "
        "and read back"
    )
    print(
        f"same alerts (signature, severity, onset, detection step): {len(exact) - len(differ)}/{len(exact)}"
    )
    learning_differ = [
        name
        for name, a, b in differ
        if [d for d in a if d.signature not in bc.INFRASTRUCTURE]
        != [d for d in b if d.signature not in bc.INFRASTRUCTURE]
    ]
    print(f"same learning alerts: {len(exact) - len(learning_differ)}/{len(exact)}")
    print()
    print(
        bc.HEADER.replace(f"{'canary':^41s}", f"{'exact log':^41s}").replace(
            f"{'baseline':^41s}", f"{'SB3 log.txt':^41s}"
        )
    )
    for title, pick in (
        ("all SB3 runs", lambda r: True),
        ("held out from the detectors", lambda r: r.split in bc.NOT_YET_LOOKED_AT),
    ):
        a = [r for r in exact if pick(r)]
        b = [r for r in rendered if pick(r)]
        print(bc._row(title, bc._counts(a), bc.score(a)["overall"], bc.score(b)["overall"]))
        print(f"  exact: {bc._tally(a)}; log.txt: {bc._tally(b)}")
    if args.runs and differ:
        print()
        for name, before, after in differ:
            print(name)
            for label, dets in (("exact", before), ("log.txt", after)):
                for d in dets:
                    print(
                        f"    {label:8s} {d.signature:22s} {d.severity:8s} onset={d.onset_step} detected={d.detected_step}"
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
