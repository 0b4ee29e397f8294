"""Readers of Stable-Baselines3's other outputs: its text log, its Monitor files and its evaluation file.

SB3's logger has five formats. `progress.csv`, `progress.json` and TensorBoard are read by canary.logreaders;
the other two, `stdout` and `log` (the same ASCII table, printed or written to `log.txt`), are read here, as is
what SB3 writes outside its logger: the Monitor wrapper's per-episode `*.monitor.csv` files (what
`make_vec_env(monitor_dir=...)` and the RL Zoo leave in a run's folder) and EvalCallback's `evaluations.npz`.

- **Text tables** (`read_sb3_text`): each dump is a table between dashed lines, `| key | value |` rows, keys
  grouped under their prefix (`| rollout/ |`, then `|    ep_rew_mean | ...`). The step is the table's
  `time/total_timesteps`. SB3 prints floats with three significant digits (`f"{v:<8.3g}"`), so the values are
  rounded, NaN and infinities included ("nan", "inf"). Lines outside a table (a captured stdout's "Using cpu
  device", EvalCallback's "Eval num_timesteps=...", warnings, progress bars) are passed over. There is no wall
  time: SB3's `time/time_elapsed` stays a metric, as in its CSV.
- **Monitor files** (`read_monitor`): a `#{"t_start": ..., "env_id": ...}` line, then `r,l,t` (the episode's
  reward, length, and seconds since `t_start`) and any `info_keywords` columns. An episode's points are
  `monitor/episode_reward`, `monitor/episode_length` and `monitor/<column>` for the others, at the step the
  episode ended and wall time `t_start + t`. SB3's vector envs step all their envs together, so with the `n`
  files of one vector env (`0.monitor.csv` .. `n-1.monitor.csv`) the c-th step of env i is the run's step
  `(c - 1) * n + i + 1`: the files' episodes interleave on one step axis, as SB3's `num_timesteps` counts.
- **Evaluations** (`read_evaluations`): EvalCallback's arrays `timesteps`, `results` and `ep_lengths` (and
  `successes`), one row per evaluation; the points are the row means under the names EvalCallback logs them
  with: `eval/mean_reward`, `eval/mean_ep_length`, `eval/success_rate`.
- **A run folder** (`logger_file`, `monitor_files`, `is_sb3_run_folder`): what SB3 and the RL Zoo leave in one
  run's folder; canary.logreaders.read_sb3_run reads it as one run, and `zoo_hyperparameters` the Zoo's saved
  config.yml / args.yml beside it (gamma, the algorithm, the env id), which the diagnosis uses.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import re
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from canary.errors import CanaryError
from canary.logpoints import MAX_STEP, Lines, Point, leave_out, open_text, parse_value

STEP_KEY = "time/total_timesteps"
LOGGER_FILES = ("progress.json", "progress.csv", "log.txt")  # SB3's logger outputs, most exact first
MONITOR_SUFFIX = "monitor.csv"
EVALUATIONS = "evaluations.npz"
_DASHES = re.compile(r"^-{3,}$")
_ROW = re.compile(r"^\| (?P<key>.*?) +\| (?P<value>.*?) *\|$")


def _plain_name(path: Path) -> str:
    return path.name.lower().removesuffix(".gz")


def is_monitor_file(path: Path) -> bool:
    """Whether a file is named as SB3's Monitor names its files (`monitor.csv`, `0.monitor.csv`, gzip too)."""
    return _plain_name(path).endswith(MONITOR_SUFFIX)


def looks_like_monitor(first_line: str) -> bool:
    """Whether a file's first line is a Monitor file's JSON header (`#{"t_start": ...}`)."""
    return first_line.startswith("#{") and '"t_start"' in first_line


def holds_sb3_table(path: Path, probe_lines: int = 200) -> bool:
    """Whether a text file's first lines open an SB3 log table (a dashed line, then a `| key | value |` row)."""
    try:
        with open_text(path) as fh:
            head = [line.rstrip("\r\n") for _, line in zip(range(probe_lines), fh, strict=False)]
    except (OSError, UnicodeDecodeError, EOFError):
        return False
    return any(
        _DASHES.match(a) is not None and _ROW.match(b) is not None for a, b in itertools.pairwise(head)
    )


# -- text tables (log.txt, a captured stdout) --------------------------------------------------------------


def _table_points(rows: list[tuple[int, str, str]], where: str) -> list[Point]:
    """The points of one table: its (line, key, value) rows, keys already joined to their prefix."""
    values = {key: value for _, key, value in rows}
    if STEP_KEY not in values:
        raise CanaryError(f"{where}: a log table without {STEP_KEY} (the step of its values)")
    try:
        step_value = float(values[STEP_KEY])
    except ValueError:
        raise CanaryError(f"{where}: {STEP_KEY} must be an integer, got {values[STEP_KEY]!r}") from None
    if not step_value.is_integer() or not 0 <= step_value <= MAX_STEP:
        raise CanaryError(
            f"{where}: {STEP_KEY} must be an integer between 0 and 2**53, got {values[STEP_KEY]!r}"
        )
    step = int(step_value)
    points = []
    for lineno, key, text in rows:
        if key == STEP_KEY or text == "":
            continue
        try:
            value = parse_value(text, where=f"{where} line {lineno}")
        except CanaryError:
            continue  # text that is not a number (a run name, a truncated value): a label, not a metric
        points.append(Point(step=step, wall_time=None, key=key, value=value))
    return points


def read_sb3_text(path: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Points from SB3's text log (`log.txt`, or a saved stdout), one table a dump.

    A table that cannot be read (no step, text printed into it) is an error, unless `skipped` is given: then it
    is left out and its reason appended there. A last table the file ends in before its closing line (the
    writer stopped mid-write) is left out either way, and noted in `skipped`.
    """
    path = Path(path)
    found_table = False
    try:
        with open_text(path) as fh:
            raw = fh.read()
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise CanaryError(f"{path}: cannot read as an SB3 text log ({exc})") from None
    lines = [line.rstrip("\r") for line in raw.split("\n")]
    if raw.endswith("\n"):
        lines.pop()  # the empty string after the last newline
    # the line a write stopped in: the last, when the file does not end with a newline
    torn_at = len(lines) - 1 if raw and not raw.endswith(("\n", "\r")) else len(lines)
    index = 0
    while index < len(lines):
        if (
            _DASHES.match(lines[index]) is None
            or index + 1 >= len(lines)
            or _ROW.match(lines[index + 1]) is None
        ):
            index += 1
            continue
        found_table = True
        start = index + 1
        where = f"{path.name} table at line {start}"
        rows: list[tuple[int, str, str]] = []
        prefix = ""
        index += 1
        closed = False
        while index < len(lines):
            line = lines[index]
            if _DASHES.match(line) is not None:
                closed = True
                index += 1
                break
            match = _ROW.match(line)
            if match is None:
                break  # something else printed into the table: the table ends here, unclosed
            raw_key, value = match["key"], match["value"]
            if raw_key.startswith("   "):
                key = prefix + raw_key.strip()
            else:
                key = raw_key.strip()
                if key.endswith("/") and value == "":
                    prefix = key  # a section row: its keys follow, indented
                    index += 1
                    continue
                prefix = ""
            rows.append((index + 1, key, value))
            index += 1
        try:
            if not closed:
                raise CanaryError(
                    f"{where}: the table is not closed by a dashed line (a torn or interleaved write)"
                )
            points = _table_points(rows, where)
        except CanaryError as exc:
            # a table the file ends in, unclosed: the writer stopped in the middle of it
            leave_out(exc, skipped, torn=not closed and index >= torn_at)
            continue
        yield from points
    if not found_table:
        raise CanaryError(f"{path.name}: no SB3 log table (a dashed line, then | key | value | rows) in it")


# -- Monitor files ----------------------------------------------------------------------------------------


def _monitor_header(line: str, name: str) -> float | None:
    """`t_start` of a Monitor file's first line (None where the file has no such line)."""
    if not line.startswith("#"):
        return None
    try:
        header = json.loads(line[1:])
    except json.JSONDecodeError:
        raise CanaryError(f"{name} line 1: a Monitor header must be #{{JSON}}, got {line[:80]!r}") from None
    start = header.get("t_start") if isinstance(header, dict) else None
    if not isinstance(start, int | float) or isinstance(start, bool) or not math.isfinite(start):
        raise CanaryError(f"{name} line 1: the Monitor header has no numeric t_start ({line[:80]!r})")
    return float(start)


def read_monitor(
    path: str | Path, *, env_index: int = 0, n_envs: int = 1, skipped: list[str] | None = None
) -> Iterator[Point]:
    """Points from one SB3 Monitor file: each episode's reward, length and other columns, at the step it ended.

    `env_index` and `n_envs` place the file's env in its vector env (see the module docstring); alone, the
    file's steps are its own env's. A bad row is an error, unless `skipped` is given; a torn last row (the
    writer stopped mid-write) is left out either way, and noted in `skipped`.
    """
    path = Path(path)
    try:
        with open_text(path) as fh:
            first = fh.readline().rstrip("\r\n")
            t_start = _monitor_header(first, path.name)
            body = fh.read() if t_start is not None else first + "\n" + fh.read()
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise CanaryError(f"{path}: cannot read as an SB3 Monitor file ({exc})") from None
    lines = Lines(io.StringIO(body))
    reader = csv.DictReader(lines)
    header = [h.strip() for h in reader.fieldnames or []]
    reader.fieldnames = header
    if not {"r", "l"} <= set(header):
        raise CanaryError(
            f"{path.name}: a Monitor file needs r (episode reward) and l (episode length) columns (has: {header[:12]})"
        )
    first_row = 2 if t_start is None else 3
    steps = 0
    try:
        for rowno, row in enumerate(reader, start=first_row):
            where = f"{path.name} row {rowno}"
            try:
                length = parse_value(row.get("l"), where=f"{where} column 'l'")
                if not (math.isfinite(length) and length.is_integer() and length >= 0):
                    raise CanaryError(
                        f"{where}: episode length l must be a non-negative integer, got {row.get('l')!r}"
                    )
                episode_steps = steps + int(length)
                step = (episode_steps - 1) * n_envs + env_index + 1 if episode_steps else 0
                if step > MAX_STEP:
                    raise CanaryError(f"{where}: the episode ends past step 2**53")
                elapsed = row.get("t")
                wall = None
                if t_start is not None and elapsed not in (None, ""):
                    seconds = parse_value(elapsed, where=f"{where} column 't'")
                    wall = t_start + seconds if math.isfinite(seconds) else None
                points = []
                for column, text in row.items():
                    if column is None or column == "t" or text is None or text.strip() == "":
                        continue
                    try:
                        value = parse_value(text, where=f"{where} column {column!r}")
                    except CanaryError:
                        if column in ("r", "l"):
                            raise
                        continue  # an info_keywords column holding text: a label, not a metric
                    name = {"r": "episode_reward", "l": "episode_length"}.get(column, column)
                    points.append(Point(step=step, wall_time=wall, key=f"monitor/{name}", value=value))
            except CanaryError as exc:
                leave_out(exc, skipped, torn=lines.torn)
                continue
            steps = episode_steps
            yield from points
    except csv.Error as exc:
        raise CanaryError(f"{path}: cannot read as an SB3 Monitor file ({exc})") from None


def monitor_files(directory: Path) -> list[Path]:
    """The Monitor files directly in a folder, in env order (`0.monitor.csv`, `1.monitor.csv`, … `10.`)."""

    def order(path: Path) -> tuple[int, str]:
        head = _plain_name(path).removesuffix(MONITOR_SUFFIX).rstrip(".")
        return (int(head), path.name) if head.isdigit() else (-1, path.name)

    return sorted((p for p in directory.iterdir() if p.is_file() and is_monitor_file(p)), key=order)


def read_monitors(directory: str | Path, *, skipped: list[str] | None = None) -> Iterator[Point]:
    """Points from every Monitor file in a folder, taken as the envs of one vector env, in step order."""
    files = monitor_files(Path(directory))
    points = [
        p
        for i, file in enumerate(files)
        for p in read_monitor(file, env_index=i, n_envs=len(files), skipped=skipped)
    ]
    points.sort(key=lambda p: p.step)
    return iter(points)


# -- EvalCallback's evaluations.npz ---------------------------------------------------------------------


def read_evaluations(path: str | Path) -> Iterator[Point]:
    """Points from EvalCallback's `evaluations.npz`: the mean reward, episode length and success of each evaluation."""
    import numpy as np

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: np.asarray(data[name]) for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise CanaryError(f"{path.name}: not a readable evaluations.npz ({exc})") from None
    if "timesteps" not in arrays or "results" not in arrays:
        raise CanaryError(
            f"{path.name}: EvalCallback's file holds timesteps and results arrays (has: {sorted(arrays)})"
        )
    timesteps = arrays["timesteps"].reshape(-1)
    columns = {"eval/mean_reward": arrays["results"]}
    if "ep_lengths" in arrays:
        columns["eval/mean_ep_length"] = arrays["ep_lengths"]
    if "successes" in arrays and arrays["successes"].size:
        columns["eval/success_rate"] = arrays["successes"]
    for key, values in columns.items():
        if values.shape[:1] != timesteps.shape:
            raise CanaryError(
                f"{path.name}: {len(timesteps)} timesteps but {values.shape[0] if values.ndim else 0} rows of "
                f"{key.removeprefix('eval/')}"
            )
        if not np.issubdtype(values.dtype, np.number) and values.dtype != np.bool_:
            raise CanaryError(f"{path.name}: {key} must hold numbers, got {values.dtype}")
    for row, raw_step in enumerate(timesteps.tolist()):
        if not (isinstance(raw_step, int) or float(raw_step).is_integer()) or not 0 <= raw_step <= MAX_STEP:
            raise CanaryError(f"{path.name}: timesteps[{row}] must be an integer step, got {raw_step!r}")
        for key, values in columns.items():
            cells = values[row].astype(float).reshape(-1)
            value = float(cells.mean()) if cells.size else math.nan
            yield Point(step=int(raw_step), wall_time=None, key=key, value=value)


# -- a run's folder ---------------------------------------------------------------------------------------


def logger_file(directory: Path) -> Path | None:
    """The SB3 logger output in a folder, most exact first (JSON keeps full precision; the text log rounds)."""
    for name in LOGGER_FILES:
        for candidate in (directory / name, directory / f"{name}.gz"):
            if candidate.is_file():
                return candidate
    return None


def is_sb3_run_file(path: Path) -> bool:
    """Whether a file is one SB3 writes for a run: a logger output, a Monitor file or EvalCallback's arrays."""
    name = _plain_name(path)
    return name in LOGGER_FILES or name.endswith(MONITOR_SUFFIX) or name == EVALUATIONS


def is_sb3_run_folder(directory: Path) -> bool:
    """Whether a folder directly holds what SB3 writes for a run (a logger file, Monitor files, evaluations)."""
    return directory.is_dir() and any(p.is_file() and is_sb3_run_file(p) for p in directory.iterdir())


# -- the RL Zoo's saved hyperparameters -------------------------------------------------------------------


def _zoo_file(path: Path) -> dict[str, Any]:
    from rl.yaml_load import load_python_dump

    data = load_python_dump(path.read_text(encoding="utf-8-sig"))
    return data if isinstance(data, dict) else {}


def zoo_hyperparameters(directory: Path) -> dict[str, Any]:
    """The hyperparameters the RL Zoo saved beside a run (`<run>/<env id>/config.yml` and `args.yml`), flat.

    `gamma`, `n_envs`, `n_timesteps` and the rest come from config.yml; the algorithm, env id and seed from
    args.yml. A folder without them, or files that do not read, give {}: they inform the diagnosis, never
    block it.
    """
    import yaml  # here: the SDK's SummaryWriter imports canary.logreaders, and with it this module

    if not directory.is_dir():
        return {}
    for sub in sorted(p for p in directory.iterdir() if p.is_dir()):
        if not (sub / "config.yml").is_file():
            continue
        try:
            found = _zoo_file(sub / "config.yml")
            args = _zoo_file(sub / "args.yml") if (sub / "args.yml").is_file() else {}
        except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError):
            return {}
        for key in ("algo", "env", "seed"):
            if args.get(key) is not None:
                found[key] = args[key]
        if isinstance(found.get("n_envs"), int):
            found["num_envs"] = found["n_envs"]
        return found
    return {}
