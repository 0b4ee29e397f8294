"""`canary runs`: list runs as a table (or JSON); also the table renderer the other listing commands use."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

from canary.commands.token import connect
from canary.errors import CanaryError
from canary.nonfinite import to_text


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value) or "-"
    return str(value)


def format_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]]) -> str:
    """Left-aligned plain-text columns: `columns` is (header, key) pairs; missing values print as '-'."""
    cells = [[_cell(row.get(key)) for _, key in columns] for row in rows]
    widths = [max([len(header)] + [len(line[i]) for line in cells]) for i, (header, _) in enumerate(columns)]
    lines = [
        "  ".join(header.upper().ljust(w) for (header, _), w in zip(columns, widths, strict=True)).rstrip()
    ]
    lines += ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip() for line in cells]
    return "\n".join(lines)


def progress_text(run: Mapping[str, Any]) -> str:
    """`last_step/total_timesteps` of a run, as people read it."""
    last, total = run.get("last_step"), run.get("total_timesteps")
    if total is None:
        total = (run.get("config") or {}).get("total_timesteps")
    if last is None and total is None:
        return "-"
    return f"{last or 0:,}/{total:,}" if total else f"{last or 0:,}"


def print_json(value: Any) -> None:
    """Machine-readable output for --json (non-finite floats spelled as the API spells them)."""
    print(to_text(value, indent=2, default=str))


RUN_COLUMNS = [
    ("id", "id"),
    ("name", "name"),
    ("group", "group"),
    ("algo", "algo"),
    ("env", "env_id"),
    ("seed", "seed"),
    ("status", "status"),
    ("progress", "progress"),
    ("alerts", "alerts_count"),
    ("created", "created_at"),
]


def run(args: argparse.Namespace) -> int:
    if args.limit < 1:
        raise CanaryError(f"--limit must be at least 1, got {args.limit}")
    with connect(args, need_token=False) as client:
        runs = client.list_runs(status=args.status, group=args.group, limit=args.limit)
    if args.json:
        print_json(runs)
        return 0
    if not runs:
        print("no runs" + (" match" if args.status or args.group else " yet"))
        return 0
    rows = [
        {
            **r,
            # As the pages call a run its name does not give (one logged before runs got a default name).
            "name": r.get("name") or f"run {r.get('id')}",
            "progress": progress_text(r),
            "created_at": str(r.get("created_at", ""))[:19],
        }
        for r in runs
    ]
    print(format_table(rows, RUN_COLUMNS))
    return 0
