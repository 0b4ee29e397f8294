"""Readers of training logs: JSON Lines points, CSV points, and TensorBoard event files or directories.

Each reader yields `Point(step, wall_time, key, value)` in file order; `read_points(path)` picks the reader
from what the path is. They serve `canary doctor` and `canary import`. Values may be NaN or ±Inf: JSON Lines
accepts the bare `NaN`/`Infinity` tokens Python writes, `null` (how pandas and JavaScript write them) and the
strings "nan", "inf", "-inf", "infinity" in any case; CSV the same strings and an empty cell.

Two layouts are read. Long: one point per line or row, {"step", "wall_time", "key", "value"}. Wide: one line or
row per logging step, every metric a field, as Stable-Baselines3's own `progress.csv` and `progress.json`, W&B
history exports and `DataFrame.to_csv`/`to_json` of a metrics table write them. The step of a wide row is its
first field among `WIDE_STEP_FIELDS` (SB3's `time/total_timesteps`, W&B's `_step`, …), its wall time the first
of `WIDE_WALL_FIELDS`. A wide row names only the metrics logged at that step, and the cells of the others are
empty (CSV) or null (pandas, W&B): so in a wide row an empty cell or a null is "not logged here", never a NaN,
while the spelled non-finite values ("nan", "inf", NaN tokens) are non-finite points as in the long layout.
A TensorBoard CSV download ("Wall time", "Step", "Value") is one metric, named by its file.
SB3's text log (`log.txt`, a saved stdout), its Monitor files, EvalCallback's `evaluations.npz` and a run folder
holding them are read by canary.sb3_logs; `detect_format` and `read_points` choose among all of these.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from canary import sb3_logs
from canary.errors import CanaryError
from canary.logpoints import MAX_STEP, Lines, Point, leave_out, open_text, parse_value

# The step of a wide row: the first of these fields that it has. SB3 counts environment steps in
# time/total_timesteps, CleanRL and many scripts write global_step, W&B exports _step.
WIDE_STEP_FIELDS = (
    "step",
    "global_step",
    "time/total_timesteps",
    "total_timesteps",
    "timesteps_total",
    "_step",
    "timestep",
    "Step",
)
# Absolute wall-clock seconds of a wide row (elapsed-time fields such as SB3's time/time_elapsed stay metrics).
WIDE_WALL_FIELDS = ("wall_time", "_timestamp", "timestamp", "Wall time")
_TENSORBOARD_CSV = ("Wall time", "Step", "Value")
# The long layout's metric-name field: Canary's "key", the "tag" of TensorBoard exports (tbparse's to_csv,
# TensorBoard's own dataframes), "metric" of other exporters
LONG_KEY_FIELDS = ("key", "tag", "metric")

# lone UTF-16 surrogates (a JSON "\\ud800" escape decodes to one) and control characters: no metric name holds them
_UNPRINTABLE = re.compile(r"[\ud800-\udfff\x00-\x1f\x7f]")


def _parse_step(raw: Any, *, where: str) -> int:
    if isinstance(raw, bool):
        raise CanaryError(f"{where}: step must be an integer, got a boolean")
    if isinstance(raw, int):
        return raw
    if isinstance(raw, float) and raw.is_integer():
        return int(raw)
    if isinstance(raw, str):
        try:
            as_float = float(raw)
        except ValueError:
            as_float = math.nan
        if as_float.is_integer():
            return int(as_float)
    raise CanaryError(f"{where}: step must be an integer, got {raw!r}")


def _parse_wall_time(raw: Any, *, where: str) -> float | None:
    if raw is None or raw == "":
        return None
    value = parse_value(raw, where=where)
    return value if math.isfinite(value) else None


def _key_field(fields: Any) -> str:
    """The long layout's metric-name field among `fields`: "key" (Canary), else "tag" or "metric"."""
    return next((name for name in LONG_KEY_FIELDS if name in fields), "key")


def _point(record: dict[str, Any], where: str) -> Point:
    key_field = _key_field(record)
    missing = [name for name in ("step", key_field, "value") if name not in record]
    if missing:
        raise CanaryError(f"{where}: missing field(s) {', '.join(missing)}")
    key = record[key_field]
    if not isinstance(key, str) or not key.strip():
        raise CanaryError(f"{where}: key must be a non-empty string, got {key!r}")
    bad = _UNPRINTABLE.search(key)
    if bad is not None:
        raise CanaryError(f"{where}: key {key!r} holds an unprintable character (U+{ord(bad.group()):04X})")
    step = _parse_step(record["step"], where=where)
    if not 0 <= step <= MAX_STEP:
        raise CanaryError(f"{where}: step must be between 0 and 2**53, got {step}")
    return Point(
        step=step,
        wall_time=_parse_wall_time(record.get("wall_time"), where=where),
        key=key,
        value=parse_value(record["value"], where=where),
    )


def _wide_points(record: dict[str, Any], where: str) -> list[Point]:
    """The points of one wide row: every field that holds a number (or a spelled non-finite value) at its step.

    Empty cells and nulls are metrics not logged at this step; fields holding text that is not a number (a run
    name, a path) and booleans are not metrics and are passed over.
    """
    step_field = next((f for f in WIDE_STEP_FIELDS if record.get(f) not in (None, "")), None)
    if step_field is None:
        raise CanaryError(
            f"{where}: a wide row needs a step field (one of {', '.join(WIDE_STEP_FIELDS)}) "
            f"or the long layout's step, key and value; has: {sorted(record)[:12]}"
        )
    step = _parse_step(record[step_field], where=f"{where} field {step_field!r}")
    if not 0 <= step <= MAX_STEP:
        raise CanaryError(f"{where}: step must be between 0 and 2**53, got {step}")
    wall_field = next((f for f in WIDE_WALL_FIELDS if record.get(f) not in (None, "")), None)
    wall = (
        None
        if wall_field is None
        else _parse_wall_time(record[wall_field], where=f"{where} field {wall_field!r}")
    )
    points = []
    for key, raw in record.items():
        if key in (step_field, wall_field) or raw is None or isinstance(raw, bool | dict | list):
            continue
        if not isinstance(key, str) or not key.strip() or _UNPRINTABLE.search(key) is not None:
            continue
        if isinstance(raw, str):
            text = raw.strip()
            if not text:
                continue
            try:
                value = parse_value(text, where=where)
            except CanaryError:
                continue  # text that is not a number: a label, not a metric
        else:
            value = parse_value(raw, where=f"{where} field {key!r}")
        points.append(Point(step=step, wall_time=wall, key=key, value=value))
    return points


def _record_points(record: Any, where: str) -> list[Point]:
    """The points of one decoded JSON record, long ({"step", "key", "value"}) or wide (a field per metric)."""
    if not isinstance(record, dict):
        raise CanaryError(f"{where}: expected a JSON object, got {type(record).__name__}")
    if "key" in record or "value" in record:
        return [_point(record, where)]
    return _wide_points(record, where)


def _decode_json(text: str, where: str, *, say_line: bool = False) -> Any:
    """`text` decoded, or a CanaryError naming `where` (and, for a whole file, the line of the fault)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        at = f" at line {exc.lineno}" if say_line else ""
        raise CanaryError(f"{where}: not valid JSON ({exc.msg}{at})") from None
    except RecursionError:
        raise CanaryError(f"{where}: JSON nested too deeply") from None


def _jsonl_records(line: str, where: str) -> list[Point]:
    return _record_points(_decode_json(line, where), where)


def _json_array_points(text: str, name: str, skipped: list[str] | None) -> Iterator[Point]:
    """A whole-file JSON array of records (`DataFrame.to_json(orient="records")`, a W&B history dump)."""
    records = _decode_json(text, name, say_line=True)
    if not isinstance(records, list):
        raise CanaryError(f"{name}: expected JSON Lines or a JSON array of records")
    for index, record in enumerate(records):
        try:
            points = _record_points(record, f"{name} record {index}")
        except CanaryError as exc:
            leave_out(exc, skipped, torn=False)
            continue
        yield from points


def read_jsonl(path: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Points from a JSON Lines file (plain or gzip), one {"step", "wall_time", "key", "value"} object a line.

    A bad line is an error, unless `skipped` is given: then it is left out and its reason appended there. A
    torn last line (no newline: the writer stopped mid-write) is left out either way, and noted in `skipped`.
    """
    path = Path(path)
    try:
        with open_text(path) as fh:
            lines = Lines(fh)
            for lineno, line in enumerate(lines, start=1):
                if not line.strip():
                    continue
                if lineno == 1 and line.lstrip().startswith("["):
                    yield from _json_array_points(line + fh.read(), path.name, skipped)
                    return
                try:
                    points = _jsonl_records(line, f"{path.name} line {lineno}")
                except CanaryError as exc:
                    leave_out(exc, skipped, torn=lines.torn)
                    continue
                yield from points
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise CanaryError(f"{path}: cannot read as JSON Lines ({exc})") from None


def read_csv(path: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Points from a CSV file (plain or gzip) with a header naming step, key, value and optionally wall_time.

    A bad row is an error, unless `skipped` is given: then it is left out and its reason appended there. A torn
    last row (no newline: the writer stopped mid-write) is left out either way, and noted in `skipped`.
    """
    path = Path(path)
    try:
        with open_text(path) as fh:
            lines = Lines(fh)
            reader = csv.DictReader(lines)
            header = [h.strip() for h in reader.fieldnames or []]
            layout = _csv_layout(header, path)
            if layout == "wide":
                header = _panel_header(header, path)
            reader.fieldnames = header
            tensorboard_key = _tensorboard_csv_key(path) if layout == "tensorboard" else ""
            needed = {"long": ("step", _key_field(header), "value"), "tensorboard": _TENSORBOARD_CSV}.get(
                layout, ()
            )
            for rowno, row in enumerate(reader, start=2):
                where = f"{path.name} row {rowno}"
                try:
                    # DictReader fills the cells a short row lacks with None (an empty cell is ""): a row cut
                    # short, whose missing value is not a NaN
                    missing = [name for name in needed if row.get(name) is None]
                    if missing:
                        raise CanaryError(f"{where}: the row ends before its {', '.join(missing)} cell(s)")
                    if layout == "long":
                        points = [_point(row, where)]
                    elif layout == "tensorboard":
                        points = [
                            _point(
                                {
                                    "step": row["Step"],
                                    "wall_time": row["Wall time"],
                                    "key": tensorboard_key,
                                    "value": row["Value"],
                                },
                                where,
                            )
                        ]
                    else:
                        # DictReader files cells beyond the header under None: a ragged row, not a metric
                        points = _wide_points({k: v for k, v in row.items() if k is not None}, where)
                except CanaryError as exc:
                    leave_out(exc, skipped, torn=lines.torn)
                    continue
                yield from points
    except (OSError, UnicodeDecodeError, EOFError, csv.Error) as exc:
        raise CanaryError(f"{path}: cannot read as CSV ({exc})") from None


_PANEL_COLUMN = re.compile(r"^(?P<run>.+?) - (?P<key>.+?)(?P<envelope>__MIN|__MAX)?$")


def _panel_header(header: list[str], path: Path) -> list[str]:
    """A W&B chart panel's CSV download names its columns "<run> - <metric>" (and "__MIN"/"__MAX" envelopes):
    a metric the detectors read gets its own name back, an envelope none (it is passed over). A panel of
    several runs holds one column of the metric per run, which cannot be one log."""
    from rl.collapse import names  # here, not at the top: the SDK's SummaryWriter imports this module

    out: list[str] = []
    runs: dict[str, list[str]] = {}
    for column in header:
        match = _PANEL_COLUMN.match(column)
        if match is None or match["key"] not in names.SIGNALS:
            out.append(column)
            continue
        if match["envelope"]:
            out.append("")
            continue
        runs.setdefault(match["key"], []).append(match["run"])
        out.append(match["key"])
    several = {key: named for key, named in runs.items() if len(named) > 1}
    if several:
        key, named = next(iter(several.items()))
        raise CanaryError(
            f"{path.name}: a chart of {len(named)} runs ({', '.join(named[:3])}) has a {key} column for each; "
            "download one run's (or its run history), one log at a time"
        )
    return out


def _csv_layout(header: list[str], path: Path) -> str:
    """ "long" (step, key, value columns), "tensorboard" (TensorBoard's CSV download) or "wide" (a column per metric)."""
    if "step" in header and "value" in header and any(name in header for name in LONG_KEY_FIELDS):
        return "long"
    if header == list(_TENSORBOARD_CSV):
        return "tensorboard"
    if any(name in header for name in WIDE_STEP_FIELDS):
        return "wide"
    raise CanaryError(
        f"{path.name}: CSV header needs step, key (or tag) and value columns (one point a row), or a step column "
        f"({', '.join(WIDE_STEP_FIELDS)}) and a column per metric (has: {header[:12]})"
    )


def _tensorboard_csv_key(path: Path) -> str:
    """The metric of a TensorBoard CSV download, from its file name ("run-NAME-tag-train_loss.csv" -> "train_loss").

    TensorBoard names the download after the tag with its "/" written as "_": where putting the first one back
    gives a metric the detectors read ("rollout_ep_rew_mean" -> "rollout/ep_rew_mean"), that is the key.
    """
    from rl.collapse import names  # as in _panel_header

    stem = path.name.removesuffix(".gz").removesuffix(".csv")
    key = stem.split("-tag-", 1)[1] if "-tag-" in stem else stem
    logged = key.replace("_", "/", 1)
    return logged if key not in names.SIGNALS and logged in names.SIGNALS else key


def _event_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    files = sorted(p for p in path.rglob("*") if p.is_file() and "tfevents" in p.name)
    return files


def read_tensorboard(path: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Scalar points from a TensorBoard event file, or every event file under a directory (tag = key).

    A file that ends in the middle of a record (the writer stopped mid-write) is read up to it, and that noted
    in `skipped`; a record that is corrupt anywhere else is an error.
    """
    path = Path(path)
    try:
        from tensorboard.compat.proto import event_pb2
        from tensorboard.compat.tensorflow_stub.errors import OutOfRangeError
        from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import PyRecordReader_New
        from tensorboard.util import tensor_util
    except ImportError as exc:  # pragma: no cover - tensorboard is a dependency
        raise CanaryError(f"reading TensorBoard logs needs the tensorboard package ({exc})") from None

    files = _event_files(path)
    # one run's files, wherever under the path they are, give its tags as logged; the files of several
    # folders are told apart by each one's path (detect_format refuses such a folder as one log)
    runs = {f.parent for f in files}
    if not files:
        raise CanaryError(
            f"{path}: no TensorBoard event files (events.out.tfevents.*) found, nor SB3 run files "
            "(progress.json, progress.csv, log.txt, *.monitor.csv, evaluations.npz)"
        )
    for file in files:
        prefix = (
            ""
            if file.parent == path or path.is_file() or len(runs) == 1
            else f"{file.parent.relative_to(path).as_posix()}/"
        )
        reader = PyRecordReader_New(str(file))
        while True:
            try:
                reader.GetNext()
            except (StopIteration, OutOfRangeError):
                break
            except Exception as exc:  # a truncated or corrupt record
                error = CanaryError(f"{file.name}: not a readable TensorBoard event file ({exc})")
                leave_out(error, skipped, torn="truncated record" in str(exc))
                break
            event = event_pb2.Event.FromString(reader.record())
            if not event.HasField("summary"):
                continue
            for value in event.summary.value:
                kind = value.WhichOneof("value")
                if kind == "simple_value":
                    scalar = float(value.simple_value)
                elif kind == "tensor" and value.tensor.tensor_shape.dim == []:
                    scalar = float(tensor_util.make_ndarray(value.tensor).item())
                else:
                    continue  # histograms, images, text: not scalars
                yield Point(
                    step=int(event.step),
                    wall_time=float(event.wall_time),
                    key=prefix + value.tag,
                    value=scalar,
                )


def _several_runs(path: Path, runs: list[Path], what: str) -> CanaryError:
    """A folder of runs is not one log: one is diagnosed at a time, or all imported (one run each)."""
    named = ", ".join(r.relative_to(path).as_posix() for r in runs[:3]) + (", ..." if len(runs) > 3 else "")
    return CanaryError(
        f"{path}: holds {len(runs)} {what} ({named}): diagnose one (canary doctor {runs[0]}), "
        f"or import them all (canary import {path})"
    )


def detect_format(path: str | Path) -> str:
    """Which reader fits the path: "tensorboard", "csv", "jsonl", or one of SB3's own outputs (canary.sb3_logs):
    "sb3_text" (its log.txt or a saved stdout), "monitor" (a Monitor file), "evaluations" (evaluations.npz) or
    "sb3_run" (a run's folder holding those, without event files)."""
    path = Path(path)
    if not path.exists():
        raise CanaryError(f"{path}: no such file or directory")
    if path.is_dir():
        event_dirs = sorted({f.parent for f in _event_files(path)})
        if len(event_dirs) == 1:
            return "tensorboard"
        if event_dirs:  # SB3's tensorboard_log folder after several learn() calls: SAC_1/, SAC_2/, ...
            raise _several_runs(path, event_dirs, "TensorBoard run folders")
        if sb3_logs.is_sb3_run_folder(path):
            return "sb3_run"
        runs = sorted({p.parent for p in path.rglob("*") if p.is_file() and sb3_logs.is_sb3_run_file(p)})
        if runs:  # a folder of runs (the RL Zoo's logs/<algo>/)
            raise _several_runs(path, runs, "SB3 run folder(s)")
        return "tensorboard"  # the event-file reader names what it looked for when there are none
    if "tfevents" in path.name:
        return "tensorboard"
    name = path.name.lower().removesuffix(".gz")
    if name.endswith(".npz"):
        return "evaluations"
    if sb3_logs.is_monitor_file(path):
        return "monitor"
    if name.endswith((".jsonl", ".json", ".ndjson")):
        return "jsonl"
    try:
        with open_text(path) as fh:
            first = fh.readline().strip()
    except (OSError, UnicodeDecodeError, EOFError):
        return "tensorboard"  # binary and not gzip text: the event-file reader says whether it is one
    if sb3_logs.looks_like_monitor(first):
        return "monitor"
    if name.endswith(".csv"):
        return "csv"
    if first.startswith(("{", "[")):
        return "jsonl"
    if sb3_logs.holds_sb3_table(path) or (name.endswith((".txt", ".log")) and "," not in first):
        return "sb3_text"
    return "csv"


def read_points(path: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Points from any supported log, chosen by what the path is.

    A line that cannot be read is an error, unless `skipped` is given (then it is left out and its reason
    appended there); a torn end of the file (a write that stopped) is left out either way, noted in `skipped`.
    """
    fmt = detect_format(path)
    if fmt == "tensorboard":
        return read_tensorboard(path, skipped=skipped)
    if fmt == "csv":
        return read_csv(path, skipped=skipped)
    if fmt == "jsonl":
        return read_jsonl(path, skipped=skipped)
    if fmt == "sb3_text":
        return sb3_logs.read_sb3_text(path, skipped=skipped)
    if fmt == "monitor":
        return sb3_logs.read_monitor(path, skipped=skipped)
    if fmt == "evaluations":
        return sb3_logs.read_evaluations(path)
    return read_sb3_run(path, skipped=skipped)


def read_sb3_run(directory: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """One run's points from its folder: SB3's logger output where there is one, else its Monitor files.

    The logger output already holds the episodes' means (`rollout/ep_rew_mean`) and, with an EvalCallback, its
    `eval/` values; without one the Monitor files give every episode, and `evaluations.npz` the evaluations.
    """
    directory = Path(directory)
    if not sb3_logs.is_sb3_run_folder(directory):
        raise CanaryError(
            f"{directory}: no SB3 run files in it (progress.json, progress.csv, log.txt, *.monitor.csv, "
            f"{sb3_logs.EVALUATIONS})"
        )
    logged = sb3_logs.logger_file(directory)
    points: list[Point] = []
    if logged is not None:
        name = logged.name.lower().removesuffix(".gz")
        reader = (
            read_jsonl
            if name.endswith(".json")
            else read_csv
            if name.endswith(".csv")
            else sb3_logs.read_sb3_text
        )
        points = list(reader(logged, skipped=skipped))
    else:
        points = list(sb3_logs.read_monitors(directory, skipped=skipped))
    if not any(p.key.startswith("eval/") for p in points) and (directory / sb3_logs.EVALUATIONS).is_file():
        points += sb3_logs.read_evaluations(directory / sb3_logs.EVALUATIONS)
        points.sort(key=lambda p: p.step)
    return iter(points)


# -- for `canary import`: one run per event directory, and the hyperparameters found in it ---------------


def event_directories(root: str | Path) -> list[Path]:
    """Every directory under `root` (itself included) that directly holds TensorBoard event files, sorted."""
    root = Path(root)
    if root.is_file():
        return [root.parent]
    return sorted({p.parent for p in root.rglob("*") if p.is_file() and "tfevents" in p.name})


def read_tensorboard_run(directory: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Scalar points of the event files directly in `directory` (a run's files: several after a restart)."""
    directory = Path(directory)
    files = sorted(p for p in directory.iterdir() if p.is_file() and "tfevents" in p.name)
    if not files:
        raise CanaryError(f"{directory}: no TensorBoard event files (events.out.tfevents.*) found")
    for file in files:
        yield from read_tensorboard(file, skipped=skipped)


_TABLE_ROW = re.compile(r"^\|\s*(?P<key>[^|]+?)\s*\|\s*(?P<value>.*?)\s*\|\s*$")


def _hparam_value(text: str) -> Any:
    """A hyperparameter written as text back to a bool, int, float or None where it reads as one."""
    stripped = text.strip()
    lowered = stripped.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered == "none":
        return None
    for kind in (int, float):
        try:
            return kind(stripped)
        except ValueError:
            pass
    return stripped


def parse_markdown_table(text: str) -> dict[str, Any]:
    """The `|param|value|` rows of a markdown table (CleanRL's hyperparameters text) as a dict."""
    out: dict[str, Any] = {}
    for line in text.splitlines():
        match = _TABLE_ROW.match(line.strip())
        if match is None:
            continue
        key, value = match["key"], match["value"]
        if set(key) <= set("-: ") or (key, value) == ("param", "value"):
            continue
        out[key] = _hparam_value(value)
    return out


def read_tensorboard_hparams(directory: str | Path) -> dict[str, Any]:
    """Hyperparameters the event files in `directory` carry: the hparams plugin's, and a "hyperparameters" text table."""
    try:
        from tensorboard.compat.proto import event_pb2
        from tensorboard.compat.tensorflow_stub.errors import OutOfRangeError
        from tensorboard.compat.tensorflow_stub.pywrap_tensorflow import PyRecordReader_New
        from tensorboard.plugins.hparams import plugin_data_pb2
    except ImportError:  # pragma: no cover - tensorboard is a dependency
        return {}
    found: dict[str, Any] = {}
    directory = Path(directory)
    for file in sorted(p for p in directory.iterdir() if p.is_file() and "tfevents" in p.name):
        reader = PyRecordReader_New(str(file))
        while True:
            try:
                reader.GetNext()
            except (StopIteration, OutOfRangeError):
                break
            except Exception:  # a torn tail: the scalar reader reports it
                break
            event = event_pb2.Event.FromString(reader.record())
            if not event.HasField("summary"):
                continue
            for value in event.summary.value:
                plugin = value.metadata.plugin_data.plugin_name
                if plugin == "hparams":
                    data = plugin_data_pb2.HParamsPluginData.FromString(value.metadata.plugin_data.content)
                    if data.HasField("session_start_info"):
                        for name, hp in data.session_start_info.hparams.items():
                            kind = hp.WhichOneof("kind")
                            found[name] = getattr(hp, kind) if kind else None
                elif plugin == "text" and value.tag.split("/")[0] == "hyperparameters":
                    strings = value.tensor.string_val
                    if strings:
                        found.update(parse_markdown_table(strings[0].decode("utf-8", "replace")))
    return {k: (int(v) if isinstance(v, float) and v.is_integer() else v) for k, v in found.items()}
