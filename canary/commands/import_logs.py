"""`canary import PATH [--group G]`: TensorBoard, CSV and JSON Lines logs become Canary runs.

A directory is searched recursively: each directory holding TensorBoard event files is one run (named by its
path under PATH), and each `.csv`, `.jsonl` or `.ndjson` file is one run, in the long layout or the wide one
(Stable-Baselines3's `progress.json` / `progress.csv`, W&B and pandas exports: see canary.logreaders); SB3's
`progress.csv` beside its `progress.json` is the same run and is passed over, as is its `log.txt` (the same
values rounded), which is a run where it is the folder's only logger output, and SB3's logger files beside
its own event files (one run, written by SB3's logger in two formats). A folder of SB3 Monitor files
(`0.monitor.csv`, ...) and EvalCallback's `evaluations.npz` with no logger output or event files beside them,
as `make_vec_env(monitor_dir=...)` and the RL Zoo leave it, is one run (see canary.sb3_logs). A run's config
comes from the hyperparameters in its event files, the RL Zoo's saved `<env>/config.yml` and `args.yml`, and a
`config.yaml`, `args.json` or similar file beside the log (or one level up). Points keep their wall times and go up in columnar batches; then the collapse detectors look
at every run. Where the server already runs them on ingest, the run's alerts are read back from the API;
otherwise the detectors are replayed here. An unreadable file is reported and the rest still imported.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from canary import sb3_logs
from canary.client import CanaryClient
from canary.commands.runs import format_table
from canary.commands.token import connect
from canary.errors import CanaryError
from canary.logreaders import (
    Point,
    detect_format,
    event_directories,
    read_csv,
    read_jsonl,
    read_sb3_run,
    read_tensorboard_hparams,
    read_tensorboard_run,
)
from rl.collapse import names

BATCH_POINTS = 50_000
DEFAULT_PROJECT = "import"
CONFIG_FILES = ("config.yaml", "config.yml", "args.json", "config.json", "hparams.yaml", "params.json")
POINT_SUFFIXES = (".csv", ".jsonl", ".ndjson")
SB3_JSON_LOGS = ("progress.json", "progress.json.gz")  # Stable-Baselines3's JSON logger: JSON Lines, wide


@dataclass
class Source:
    """One run to import: a directory of event files, or one CSV / JSON Lines file."""

    # tensorboard | csv | jsonl | sb3_text | sb3_run (a folder of SB3's Monitor/evaluation files), or for one
    # file named alone: monitor | evaluations
    kind: str
    path: Path
    name: str

    def points(self, skipped: list[str] | None = None) -> Iterator[Point]:
        """The source's points, in file order; bad lines are left out and named in `skipped` when it is given."""
        if self.kind == "tensorboard":
            return read_tensorboard_run(self.path, skipped=skipped)
        if self.kind == "csv":
            return read_csv(self.path, skipped=skipped)
        if self.kind == "sb3_text":
            return sb3_logs.read_sb3_text(self.path, skipped=skipped)
        if self.kind == "sb3_run":
            return read_sb3_run(self.path, skipped=skipped)
        if self.kind == "monitor":  # one Monitor file named alone: its own env's steps
            return sb3_logs.read_monitor(self.path, skipped=skipped)
        if self.kind == "evaluations":
            return sb3_logs.read_evaluations(self.path)
        return read_jsonl(self.path, skipped=skipped)


@dataclass
class Imported:
    """What importing one source did."""

    source: Source
    run_id: int | None = None
    points: int = 0
    metrics: int = 0
    first_step: int | None = None
    last_step: int | None = None
    alerts: list[dict[str, Any]] = field(default_factory=list)
    alerts_from: str = ""
    error: str | None = None
    skipped: list[str] = field(default_factory=list)  # bad lines left out, each with its reason


def discover(path: str | Path) -> list[Source]:
    """The runs a path holds (see the module docstring); a path that holds none is an error."""
    root = Path(path)
    if not root.exists():
        raise CanaryError(f"{root}: no such file or directory")
    if root.is_file():
        kind = detect_format(root)
        directory = root.parent if kind == "tensorboard" else root
        return [Source(kind, directory, root.parent.name if kind == "tensorboard" else root.stem)]
    sources: list[Source] = []
    event_dirs = set(event_directories(root))
    for directory in sorted(event_dirs):
        rel = directory.relative_to(root).as_posix()
        sources.append(Source("tensorboard", directory, root.name if rel == "." else rel))
    sb3_folders: set[Path] = set()
    logger_files: dict[Path, Path | None] = {}  # each folder's SB3 logger output, looked up once
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        name = file.name.lower().removesuffix(".gz")
        if file.parent not in logger_files:
            logger_files[file.parent] = sb3_logs.logger_file(file.parent)
        logged = logger_files[file.parent]
        if sb3_logs.is_monitor_file(file) or name == sb3_logs.EVALUATIONS:
            # SB3's Monitor files and EvalCallback's arrays: with no logger output or event files beside them,
            # the folder is one run read from them; beside those they repeat what the logger wrote
            if logged is None and file.parent not in event_dirs:
                sb3_folders.add(file.parent)
            continue
        if name in sb3_logs.LOGGER_FILES and file.parent in event_dirs:
            continue  # SB3's logger wrote the same run to its event files beside it, with wall times
        if name == "progress.csv" and any(file.with_name(n).is_file() for n in SB3_JSON_LOGS):
            continue  # SB3 wrote the same run to both: its JSON copy keeps the values unrounded
        if name == "log.txt":
            # SB3's text log, when it is the folder's only logger output (it rounds to 3 digits); a log.txt
            # that holds no SB3 table is some other tool's and no run
            if logged == file and sb3_logs.holds_sb3_table(file):
                sources.append(Source("sb3_text", file, file.relative_to(root).as_posix()))
            continue
        if name.endswith(POINT_SUFFIXES) or name == "progress.json":
            kind = "csv" if name.endswith(".csv") else "jsonl"
            sources.append(Source(kind, file, file.relative_to(root).as_posix()))
    for folder in sorted(sb3_folders):
        rel = folder.relative_to(root).as_posix()
        sources.append(Source("sb3_run", folder, root.name if rel == "." else rel))
    if not sources:
        raise CanaryError(
            f"{root}: found no TensorBoard event files (events.out.tfevents.*), .csv, .jsonl, SB3 progress.json, "
            "log.txt, Monitor (*.monitor.csv) or evaluations.npz logs in it"
        )
    return sources


def _load_config_file(path: Path) -> dict[str, Any]:
    text = path.read_text(encoding="utf-8-sig")
    if path.suffix in (".yaml", ".yml"):
        from rl.yaml_load import load_yaml

        data = load_yaml(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise CanaryError(f"{path.name}: expected a mapping of settings, got {type(data).__name__}")
    return data


def find_config(source: Source) -> dict[str, Any]:
    """The run's config: a config file beside the log (or one level up), merged with the event files' hparams."""
    from canary.integrations.tensorboard import canary_config

    directory = source.path if source.path.is_dir() else source.path.parent
    found: dict[str, Any] = {}
    for place in (directory, directory.parent):
        for name in CONFIG_FILES:
            candidate = place / name
            if candidate.is_file():
                try:
                    found = _load_config_file(candidate)
                except (OSError, ValueError, CanaryError, yaml.YAMLError) as exc:
                    print(
                        f"  note: {candidate.name} is not a readable config ({exc}); ignored", file=sys.stderr
                    )
                    continue
                found["config_file"] = name
                break
        if found:
            break
    hparams = read_tensorboard_hparams(directory) if source.kind == "tensorboard" else {}
    hparams = {**sb3_logs.zoo_hyperparameters(directory), **hparams}  # the RL Zoo's config.yml and args.yml
    if not found and not hparams:
        return {}
    if "algo" in found or isinstance(found.get("env"), dict):
        return {**found, **({"hparams": hparams} if hparams else {})}  # already a Canary-style config
    return canary_config({**found, **hparams})


def columnar(points: list[Point]) -> tuple[list[str], list[dict[str, Any]]]:
    """Points (deduplicated on key and step, the last one kept) as ingest batches of BATCH_POINTS, in step order."""
    latest: dict[tuple[str, int], Point] = {}
    for p in points:
        latest[(p.key, p.step)] = p
    # the order the detectors see a log in, here and on the server: a batch boundary then splits it the same way
    ordered = sorted(latest.values(), key=lambda p: (p.step, names.feed_order(p.key)))
    keys = sorted({p.key for p in ordered})
    index = {k: i for i, k in enumerate(keys)}
    known = [p.wall_time for p in ordered if p.wall_time is not None]
    fill = known[0] if known else None
    batches: list[dict[str, Any]] = []
    for start in range(0, len(ordered), BATCH_POINTS):
        chunk = ordered[start : start + BATCH_POINTS]
        batch: dict[str, Any] = {
            "keys": keys,
            "key": [index[p.key] for p in chunk],
            "step": [p.step for p in chunk],
            "value": [p.value for p in chunk],
        }
        if fill is not None:
            walls = []
            for p in chunk:
                if p.wall_time is not None:
                    fill = p.wall_time
                walls.append(fill)
            batch["wall_time"] = walls
        batches.append(batch)
    return keys, batches


def local_alerts(points: list[Point], config: dict[str, Any]) -> list[dict[str, Any]]:
    """The alerts the collapse detectors raise over the points, replayed here."""
    from canary.commands.doctor import diagnose
    from rl.collapse import RunContext, names

    ordered = sorted(points, key=lambda p: (p.step, names.feed_order(p.key)))
    alerts = diagnose(ordered, RunContext.from_logged_config(config))
    return [a.to_dict() for a in alerts]


def import_source(
    client: CanaryClient,
    source: Source,
    *,
    project: str,
    group: str | None,
    progress: Callable[[str], None],
) -> Imported:
    """Read one source, create its run, upload its points, and collect its alerts."""
    result = Imported(source)
    try:
        # Everything is read and checked before the run is created: a log that cannot be read leaves no run.
        points = list(source.points(result.skipped))
    except CanaryError as exc:
        result.error = str(exc)
        return result
    if not points:
        result.error = "the log holds no scalar points" + (
            f" ({len(result.skipped)} bad line(s), first: {result.skipped[0]})" if result.skipped else ""
        )
        return result
    config = find_config(source)
    if not isinstance(config.get("total_timesteps"), int):
        # the log's length is the run's: the detectors on the server scale warm-up and cooldown by it, as
        # `canary doctor` does with the same log
        config["total_timesteps"] = max(p.step for p in points)
    keys, batches = columnar(points)
    result.points = sum(len(b["step"]) for b in batches)
    result.metrics = len(keys)
    result.first_step = batches[0]["step"][0]
    result.last_step = batches[-1]["step"][-1]
    body: dict[str, Any] = {
        "project": project,
        "name": source.name[:200],
        "config": config,
        "source": "import",
    }
    if group is not None:
        body["group"] = group
    response = client.request("POST", "/api/runs", body=body).json()
    result.run_id = int(response["id"])
    sent = 0
    try:
        for batch in batches:
            client.log_metrics(result.run_id, batch)
            sent += len(batch["step"])
            progress(f"  run {result.run_id}: {sent}/{result.points} points uploaded")
    except CanaryError as exc:
        # the server refused a batch: the run keeps what was stored and says it is incomplete, never "running"
        client.finish_run(
            result.run_id,
            status="failed",
            summary={"imported_points": sent, "import_error": str(exc)[:500]},
        )
        result.error = f"upload stopped after {sent} of {result.points} points: {exc}"
        return result
    summary: dict[str, Any] = {"imported_points": result.points}
    if result.skipped:
        summary["skipped_lines"] = len(result.skipped)
    client.finish_run(result.run_id, status="succeeded", summary=summary)
    server_alerts = client.list_alerts(result.run_id)
    if server_alerts:
        result.alerts, result.alerts_from = server_alerts, "server"
    else:
        result.alerts, result.alerts_from = local_alerts(points, config), "replayed here"
    return result


def _progress_printer() -> Callable[[str], None]:
    if sys.stdout.isatty():
        return lambda line: print(f"\r{line}", end="", flush=True)
    return lambda line: None


def _describe(result: Imported) -> list[str]:
    if result.error:
        return [f"  error: {result.error}"]
    lines = [
        f"  run {result.run_id}: {result.points} points, {result.metrics} metrics, "
        f"steps {result.first_step}..{result.last_step}"
    ]
    if result.skipped:
        lines.append(f"  skipped {len(result.skipped)} bad line(s); first: {result.skipped[0]}")
    if not result.alerts:
        lines.append("  collapse detectors: nothing found")
    else:
        lines.append(f"  collapse detectors ({result.alerts_from}): {len(result.alerts)} alert(s)")
        for alert in result.alerts:
            where = f" in {alert['key']}" if alert.get("key") else ""
            lines.append(
                f"    [{str(alert.get('severity', '')).upper()}] {alert.get('signature')}{where}, "
                f"from step {alert.get('onset_step')}"
            )
    return lines


def run(args: argparse.Namespace) -> int:
    """Import every run under the path, print progress, per-run findings and a summary; 1 if any failed."""
    sources = discover(args.path)
    project = getattr(args, "project", None) or DEFAULT_PROJECT
    client = connect(args)
    progress = _progress_printer()
    results: list[Imported] = []
    with client:
        client.health()
        for i, source in enumerate(sources, start=1):
            print(f"[{i}/{len(sources)}] {source.name} ({source.kind})", flush=True)
            result = import_source(client, source, project=project, group=args.group, progress=progress)
            if sys.stdout.isatty():
                print("\r", end="")
            for line in _describe(result):
                print(line, flush=True)
            results.append(result)
    rows = [
        {
            "run": r.run_id,
            "name": r.source.name,
            "points": r.points if not r.error else None,
            "metrics": r.metrics if not r.error else None,
            "steps": f"{r.first_step}..{r.last_step}" if not r.error else None,
            "alerts": len(r.alerts) if not r.error else None,
            "result": "error" if r.error else "imported",
        }
        for r in results
    ]
    print()
    print(
        format_table(
            rows,
            [
                ("run", "run"),
                ("name", "name"),
                ("points", "points"),
                ("metrics", "metrics"),
                ("steps", "steps"),
                ("alerts", "alerts"),
                ("result", "result"),
            ],
        )
    )
    failed = sum(1 for r in results if r.error)
    print(f"\n{len(results) - failed} run(s) imported into project {project!r}, {failed} failed.")
    return 1 if failed else 0
