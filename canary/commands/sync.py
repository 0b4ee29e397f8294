"""`canary sync [paths]`: upload offline runs, and spools of undelivered points left behind by a process.

A batch the server refuses for good (a 4xx other than a bad token or an unknown run) does not stop the
upload: exactly the refused points are set aside in a `.rejected` file beside the one being synced (with the
reason), the rest goes on, and the person running the command is told where they are. `canary sync FILE`
on that `.rejected` file sends them again once whatever made the server refuse them is fixed.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canary.batch import Batch, isolate_refused
from canary.client import CanaryClient
from canary.commands.token import resolve_token
from canary.commands.up_state import resolve_server
from canary.errors import CanaryError, ServerError, ServerUnavailable
from canary.spool import (
    KIND_FINISH,
    KIND_HEADER,
    KIND_METRICS,
    KIND_SYNCED,
    SET_ASIDE_SUFFIX,
    NotARecordFile,
    RecordFile,
    SetAside,
    default_spool_dir,
    scan,
)


@dataclass
class SyncResult:
    """What uploading one file did."""

    path: Path
    run_id: int
    server: str
    points: int
    set_aside: int
    set_aside_path: Path | None
    skipped_records: int
    torn_tail: bool
    finished: bool
    created: bool

    def line(self) -> str:
        """One line for the person running `canary sync`."""
        verb = "created run" if self.created else "into run"
        notes = []
        if self.set_aside:
            notes.append(
                f"{self.set_aside} point(s) refused by the server, set aside in {self.set_aside_path}"
            )
        if self.skipped_records:
            notes.append(f"{self.skipped_records} damaged record(s) skipped")
        if self.torn_tail:
            notes.append("a torn last record skipped")
        if self.finished:
            notes.append("finished")
        tail = f" ({'; '.join(notes)})" if notes else ""
        return f"{self.path.name}: {self.points} point(s) {verb} {self.run_id} on {self.server}{tail}"


def discover(directory: Path) -> list[Path]:
    """The files `canary sync` uploads by default: offline logs and leftover spools, oldest first."""
    if not directory.is_dir():
        return []
    found = [*directory.glob("offline-*.canary"), *directory.glob("run-*.spool")]
    return sorted(found, key=lambda p: (p.stat().st_mtime, p.name))


def _send(client: CanaryClient, run_id: int, payload: bytes, set_aside: SetAside) -> int:
    """Upload one batch body; what the server refuses for good is set aside and the rest sent. Returns points sent.

    A bad token (401/403) or an unknown run (404) refuses every batch alike, so they stop the file instead.
    """
    sent = 0
    todo: list[bytes] = [payload]
    while todo:
        body = todo.pop()
        try:
            sent += client.log_metrics_raw(run_id, body)
        except ServerError as exc:
            if exc.status in (401, 403, 404):
                raise
            again, refused = isolate_refused(Batch.decode(body), exc)
            todo.extend(piece.encode() for piece in reversed(again))
            if refused is not None and len(refused):
                path = set_aside.add(
                    refused.encode(), points=len(refused), status=exc.status, reason=str(exc)
                )
                print(
                    f"canary sync: the server refused {len(refused)} point(s) of run {run_id}: {exc}; "
                    f"they are set aside in {path}",
                    file=sys.stderr,
                )
    return sent


def sync_file(
    path: Path, *, server: str, token: str | None, timeout: float = 30.0, transport: Any = None
) -> SyncResult:
    """Upload one offline log (creating its run) or one leftover spool (into its run), then retire the file."""
    if not path.is_file():
        raise CanaryError(f"{path}: no such file")
    found = scan(path)  # read-only first look: a file that is not ours is never touched
    if not found.records or found.records[0].kind != KIND_HEADER:
        raise CanaryError(f"{path}: not a Canary offline log or spool (it has no header record)")
    header = found.records[0].json()
    offline = bool(header.get("offline"))
    if not offline:
        server = header.get("server") or server  # a spool belongs to the server its run lives on
    try:
        file = RecordFile(path)
    except BlockingIOError:
        raise CanaryError(f"{path}: in use by a running process, which will deliver it itself") from None
    except NotARecordFile as exc:
        raise CanaryError(str(exc)) from None
    created = finished = False
    points = 0
    set_aside: SetAside | None = None
    try:
        with CanaryClient(server, token, timeout=timeout, transport=transport) as client:
            records = list(file.records())
            try:
                if offline:
                    run_id, created = _offline_run(client, file, header, records, server)
                else:
                    run_id = int(header["run_id"])
                set_aside = SetAside(path.parent, server=client.server, run_id=run_id)
                for record in records:
                    if record.kind == KIND_METRICS:
                        points += _send(client, run_id, record.payload, set_aside)
                    elif record.kind == KIND_FINISH:
                        end = record.json()
                        client.finish_run(run_id, status=end.get("status"), summary=end.get("summary"))
                        finished = True
            except ServerUnavailable as exc:
                raise CanaryError(
                    f"{path}: {exc}; {points} point(s) uploaded so far, run `canary sync` again to go on "
                    "(nothing is duplicated)"
                ) from exc
    except BaseException:
        file.close()
        raise
    finally:
        if set_aside is not None:
            set_aside.close()
    if offline:
        file.close()
        path.rename(path.with_name(path.name + ".synced"))
    else:
        file.close(remove=True)
    return SyncResult(
        path=path,
        run_id=run_id,
        server=server,
        points=points,
        set_aside=set_aside.points if set_aside is not None else 0,
        set_aside_path=set_aside.path() if set_aside is not None else None,
        skipped_records=found.skipped,
        torn_tail=found.torn_tail,
        finished=finished,
        created=created,
    )


def _offline_run(
    client: CanaryClient, file: RecordFile, header: dict[str, Any], records: list[Any], server: str
) -> tuple[int, bool]:
    """The run an offline log goes into: the one an interrupted sync already created, or a new one."""
    for record in reversed(records):
        if record.kind == KIND_SYNCED:
            marker = record.json()
            if marker.get("server") == client.server:
                return int(marker["run_id"]), False
    if header.get("run_id") is not None:
        return int(header["run_id"]), False
    run_id = client.create_run(
        header.get("project") or "default",
        name=header.get("name"),
        group=header.get("group"),
        config=header.get("config"),
        tags=header.get("tags"),
    )
    # Remember the run before uploading, so a sync cut short resumes into it instead of making another.
    file.append(KIND_SYNCED, json.dumps({"server": client.server, "run_id": run_id}).encode())
    return run_id, True


def run(args: argparse.Namespace) -> int:
    """Upload the given files (or everything waiting in the spool directory)."""
    if args.paths:
        paths: list[Path] = []
        for raw in args.paths:
            p = Path(raw).expanduser()
            if p.is_dir():
                paths.extend(discover(p))
            elif p.is_file():
                paths.append(p)
            else:
                raise CanaryError(f"{raw}: no such file or directory")
    else:
        directory = default_spool_dir()
        paths = discover(directory)
        rejected = sorted(directory.glob(f"run-*{SET_ASIDE_SUFFIX}")) if directory.is_dir() else []
        if rejected:
            # Never sent by default (the server refused them); said every time so they are not forgotten.
            print(
                f"canary sync: {len(rejected)} file(s) of points the server refused are set aside in {directory} "
                f"(*{SET_ASIDE_SUFFIX}); name one to send it again once the cause is fixed",
                file=sys.stderr,
            )
        if not paths:
            print(f"canary sync: nothing to upload in {directory}")
            return 0
    failures = 0
    for path in paths:
        try:
            result = sync_file(path, server=resolve_server(args.server), token=resolve_token(args.token))
        except CanaryError as exc:
            failures += 1
            print(f"canary sync: {exc}", file=sys.stderr)
            continue
        print(result.line())
    return 1 if failures else 0
