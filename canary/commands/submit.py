"""`canary submit CONFIG`: queue one run per seed; `--wait` follows them with a progress bar each."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO, TypeVar
from urllib.parse import quote

import yaml
from pydantic import ValidationError

from canary.client import CanaryClient
from canary.commands.runs import format_table, print_json
from canary.commands.token import connect
from canary.errors import CanaryError, ServerUnavailable
from rl.config import SEED_MAX, RunConfig, load_config
from rl.yaml_load import YAMLBudgetError, syntax_error_text

T = TypeVar("T")

# How a job can end. A stopped job (stopped early on request or by its collapse policy) kept what it trained:
# `--wait` reports it but does not count it a failure; failed and cancelled ones make the exit code 1.
TERMINAL = ("succeeded", "stopped", "failed", "cancelled")
ENDED_WELL = ("succeeded", "stopped")
BAR_WIDTH = 30


def parse_seeds(text: str | None) -> list[int] | None:
    """`1,2,3` → [1, 2, 3]; each a distinct integer from 0 to 2**31 - 1."""
    if text is None:
        return None
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            seed = int(part)
        except ValueError:
            raise CanaryError(f"--seeds: {part!r} is not an integer (expected e.g. --seeds 1,2,3)") from None
        if seed < 0:
            raise CanaryError(f"--seeds: {seed} is negative; seeds are 0 or more")
        if seed > SEED_MAX:
            raise CanaryError(f"--seeds: {seed} is too large; seeds are at most {SEED_MAX} (2**31 - 1)")
        if seed in seeds:
            raise CanaryError(f"--seeds: {seed} is given twice")
        seeds.append(seed)
    if not seeds:
        raise CanaryError("--seeds: no seed given (expected e.g. --seeds 1,2,3)")
    return seeds


def read_validated(path: str, load: Callable[[str], T], what: str, *, joiner: str = "; ") -> T:
    """Load and validate a YAML file here, so a bad path, syntax or field is reported at once and named.

    `what` names the kind of file in the messages ("run config", "sweep spec"); `joiner` separates the
    problems of a file that has several."""
    if not Path(path).is_file():
        raise CanaryError(f"{path}: no such file")
    try:
        return load(path)
    except YAMLBudgetError as exc:
        raise CanaryError(f"{path}: too much YAML for a {what}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise CanaryError(f"{path}: {syntax_error_text(exc)}") from exc
    except ValidationError as exc:
        problems = joiner.join(
            f"{'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}" for err in exc.errors()
        )
        lead = joiner if joiner.startswith("\n") else " "
        raise CanaryError(f"{path}: invalid {what}:{lead}{problems}") from exc
    except ValueError as exc:
        text = str(exc)  # some loaders name the file themselves: name it once
        raise CanaryError(text if text.startswith(f"{path}:") else f"{path}: {text}") from exc


def read_config(path: str) -> RunConfig:
    """Validate the run config file here, so a typo is reported at once and names its field."""
    return read_validated(path, load_config, "run config")


def with_demos_paths_from(body: dict[str, Any], config_dir: Path) -> dict[str, Any]:
    """`body` with each relative `demos:FILE` of warm_start.replay_from and warm_start.bc.demos made absolute
    from the config's folder.

    The server and the workers read the file from their own working directories, so a path relative to
    where the config file lies is resolved here, where that is known."""
    warm_start = body.get("warm_start")
    if not isinstance(warm_start, dict):
        return body

    def absolute(sources: list[Any]) -> list[Any]:
        out = []
        for source in sources:
            kind, _, rest = str(source).partition(":")
            if kind == "demos" and rest:
                path = Path(rest).expanduser()
                source = f"demos:{path if path.is_absolute() else (config_dir / path).resolve()}"
            out.append(source)
        return out

    sent = dict(warm_start)
    if isinstance(warm_start.get("replay_from"), list) and warm_start["replay_from"]:
        sent["replay_from"] = absolute(warm_start["replay_from"])
    bc = warm_start.get("bc")
    if isinstance(bc, dict) and isinstance(bc.get("demos"), list):
        sent["bc"] = {**bc, "demos": absolute(bc["demos"])}
    return {**body, "warm_start": sent} if sent != warm_start else body


def progress(job: Mapping[str, Any], run: Mapping[str, Any]) -> tuple[int, int, float, str]:
    """(last step, total timesteps, fraction done, status) of one submitted run."""
    total = int(run.get("total_timesteps") or (run.get("config") or {}).get("total_timesteps") or 0)
    step = int(run.get("last_step") or 0)
    status = str(job.get("status") or run.get("status") or "?")
    # A stopped run ends where it stopped; only a finished one is full whatever the last heartbeat said.
    fraction = 1.0 if status == "succeeded" else (min(1.0, step / total) if total else 0.0)
    return step, total, fraction, status


def bar_line(job: Mapping[str, Any], run: Mapping[str, Any]) -> str:
    """One progress line: run id, seed, a bar of last_step/total_timesteps, and the status."""
    step, total, fraction, status = progress(job, run)
    filled = round(fraction * BAR_WIDTH)
    seed = run.get("seed")
    label = f"run {run.get('id', job.get('run_id'))}" + (f" seed {seed}" if seed is not None else "")
    counts = f"{step:,}/{total:,}" if total else f"{step:,}"
    return f"{label:<18} [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {fraction:4.0%} {counts:>17}  {status}"


def follow(
    client: CanaryClient,
    jobs: Sequence[Mapping[str, Any]],
    *,
    out: TextIO = sys.stderr,
    interval: float = 1.0,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[int, str]:
    """Poll the jobs until each has ended, drawing a progress bar per run; returns job id → final status."""
    live = out.isatty()
    drawn = 0
    last_printed: dict[int, tuple[str, int]] = {}
    final: dict[int, str] = {}
    while True:
        lines = []
        try:
            for job in jobs:
                current = client.get_job(int(job["id"]))
                run = client.get_run(int(current.get("run_id") or job["run_id"]))
                status = str(current.get("status"))
                if status in TERMINAL:
                    final[int(job["id"])] = status
                lines.append((int(job["id"]), bar_line(current, run), current, run))
        except ServerUnavailable as exc:
            print(f"(server unreachable: {exc}; still waiting)", file=out, flush=True)
            sleep(max(interval, 5.0))
            continue
        if live:
            if drawn:
                out.write(f"\x1b[{drawn}F")
            for _, line, _, _ in lines:
                out.write("\x1b[2K" + line + "\n")
            drawn = len(lines)
        else:
            # Not a terminal (a log file, CI): print a line only when it changes status or by a tenth.
            for job_id, line, current, run in lines:
                _, _, fraction, status = progress(current, run)
                key = (status, int(fraction * 10))
                if last_printed.get(job_id) != key:
                    last_printed[job_id] = key
                    out.write(line + "\n")
        out.flush()
        if len(final) == len(jobs):
            for job_id, _, current, run in lines:
                if final[job_id] == "failed" and current.get("error"):
                    first = str(current["error"]).strip().splitlines()[-1]
                    print(f"job {job_id} failed: {first}", file=out)
                elif final[job_id] in ("stopped", "cancelled"):
                    reason = (run.get("summary") or {}).get("stop_reason")
                    print(f"job {job_id} {final[job_id]}" + (f": {reason}" if reason else ""), file=out)
            return final
        sleep(interval)


def run(args: argparse.Namespace) -> int:
    config = read_config(args.config)
    seeds = parse_seeds(args.seeds)
    body = with_demos_paths_from(config.model_dump(mode="json", exclude_unset=True), Path(args.config).parent)
    with connect(args) as client:
        answer = client.submit_jobs(body, seeds=seeds, priority=args.priority, group=args.group)
        jobs = list(answer.get("jobs", []))
        # what the server accepted but thinks was probably not meant (a reward change on resume, a short replay)
        for warning in answer.get("warnings", []):
            print(f"warning ({warning.get('code')}): {warning.get('message')}", file=sys.stderr)
        if args.json and not args.wait:
            print_json(answer)
            return 0
        if not args.json:
            print(
                format_table(
                    jobs,
                    [
                        ("job", "id"),
                        ("run", "run_id"),
                        ("name", "run_name"),
                        ("seed", "seed"),
                        ("status", "status"),
                    ],
                )
            )
        if not args.wait:
            print_compare_link(client.server, args.group)
            return 0
        final = follow(client, jobs)
        print_compare_link(client.server, None if args.json else args.group)
        if args.json:
            print_json(
                {"jobs": [{**job, "status": final.get(int(job["id"]), job.get("status"))} for job in jobs]}
            )
    return exit_code(final)


def print_compare_link(server: str, group: str | None) -> None:
    """Where the group's runs are compared: Compare opens a group on the config fields that differ within it."""
    if group:
        print(f"compare: {server}/compare?group={quote(group, safe='')}")


def exit_code(final: Mapping[int, str]) -> int:
    """`--wait`'s exit code: 0 when every job succeeded or was stopped (it kept what it trained), else 1."""
    return 1 if any(status not in ENDED_WELL for status in final.values()) else 0
