"""Append-only record files: the spool of batches waiting for the server, and the offline run log.

A file is a sequence of records, each framed as

    magic (1 byte, 0xCA) | kind (1 byte) | payload length (uint32 LE) | CRC-32 of kind + payload (uint32 LE) | payload

so that a record torn by a crash mid-write, or damaged on disk, is detected and skipped instead of being
sent as garbage. Kinds: `H` header (JSON: what the file is for: which server and run, or the offline run's
project and config), `M` one metric batch (the exact strict-JSON body of POST /api/runs/{id}/metrics),
`F` the run's finish (JSON: status, summary), `S` a sync marker (JSON: the run id an offline log was
uploaded into, so an interrupted `canary sync` resumes into the same run instead of creating another),
`R` why the server refused the batch that follows it (JSON: status, reason, points).

Batches the server refuses for good (a 4xx other than a bad token) are set aside in a `.rejected` file of
the same format (`SetAside`): kept, never sent again on their own, and uploaded by `canary sync FILE` once
whatever made the server refuse them is fixed.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; a spool is then assumed to be used by one process
    fcntl = None  # type: ignore[assignment]

MAGIC = 0xCA
HEADER = struct.Struct("<BBII")
KIND_HEADER = b"H"
KIND_METRICS = b"M"
KIND_FINISH = b"F"
KIND_SYNCED = b"S"
KIND_REFUSED = b"R"
KINDS = {KIND_HEADER, KIND_METRICS, KIND_FINISH, KIND_SYNCED, KIND_REFUSED}
SET_ASIDE_SUFFIX = ".rejected"
# A payload bigger than this is not something we wrote: treat the length field as damage.
MAX_PAYLOAD = 256 * 1024 * 1024


def default_spool_dir() -> Path:
    """Where spools and offline logs live: CANARY_SPOOL_DIR, else ~/.canary/spool."""
    configured = os.environ.get("CANARY_SPOOL_DIR")
    return Path(configured).expanduser() if configured else Path.home() / ".canary" / "spool"


def server_tag(server: str) -> str:
    """A short stable name for a server URL, so run 7 of one server never shares a spool with run 7 of another."""
    return hashlib.sha1(server.rstrip("/").encode()).hexdigest()[:10]


def encode_record(kind: bytes, payload: bytes) -> bytes:
    """Frame one record."""
    if kind not in KINDS:
        raise ValueError(f"unknown record kind {kind!r}")
    crc = zlib.crc32(payload, zlib.crc32(kind))
    return HEADER.pack(MAGIC, kind[0], len(payload), crc) + payload


@dataclass
class Record:
    """One intact record read back from a file, with the offset just past it."""

    kind: bytes
    payload: bytes
    end: int

    def json(self) -> Any:
        """The payload parsed as JSON."""
        return json.loads(self.payload)


@dataclass
class ScanResult:
    """What reading a whole file found: the intact records, and how much damage was skipped."""

    records: list[Record] = field(default_factory=list)
    skipped: int = 0  # records with a bad checksum, skipped
    torn_tail: bool = False  # the file ends inside a record (a crash mid-write)
    valid_end: int = 0  # offset just past the last intact record: where appends may safely continue


def read_record(f: BinaryIO, offset: int) -> tuple[Record | None, int, str]:
    """Read the record at `offset`: (record or None, offset of the next one, "ok" | "crc" | "torn" | "eof")."""
    f.seek(offset)
    head = f.read(HEADER.size)
    if not head:
        return None, offset, "eof"
    if len(head) < HEADER.size:
        return None, offset, "torn"
    magic, kind, length, crc = HEADER.unpack(head)
    if magic != MAGIC or bytes([kind]) not in KINDS or length > MAX_PAYLOAD:
        # The framing itself is gone, so there is no way to find the next record: stop here.
        return None, offset, "torn"
    payload = f.read(length)
    if len(payload) < length:
        return None, offset, "torn"
    end = offset + HEADER.size + length
    kind_b = bytes([kind])
    if zlib.crc32(payload, zlib.crc32(kind_b)) != crc:
        return None, end, "crc"
    return Record(kind_b, payload, end), end, "ok"


def scan(path: str | os.PathLike[str]) -> ScanResult:
    """Read every intact record of a file, skipping damaged ones and stopping at a torn tail."""
    result = ScanResult()
    with open(path, "rb") as f:
        offset = 0
        while True:
            record, next_offset, state = read_record(f, offset)
            if state == "eof":
                break
            if state == "torn":
                result.torn_tail = True
                break
            if state == "crc":
                result.skipped += 1
            else:
                assert record is not None
                result.records.append(record)
                result.valid_end = next_offset
            offset = next_offset
    if not result.torn_tail:
        result.valid_end = offset
    return result


class NotARecordFile(ValueError):
    """The file does not start with an intact record, so it was not written by Canary: leave it alone."""


class RecordFile:
    """An append-only record file held open by one process (with an advisory lock where the OS has them)."""

    def __init__(self, path: str | os.PathLike[str], *, lock: bool = True, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a+b")  # noqa: SIM115 - held open for the file's lifetime
        if lock and fcntl is not None:
            try:
                fcntl.flock(self._f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                self._f.close()
                raise BlockingIOError(f"{self.path} is in use by another process") from exc
        # A crash may have left half a record at the end; appending after it would hide every later record.
        found = scan(self.path)
        size = self._f.seek(0, os.SEEK_END)
        if size and not found.records:
            self._f.close()
            raise NotARecordFile(f"{self.path} is not a Canary offline log or spool (no intact record in it)")
        if found.valid_end < size and found.torn_tail:
            self._f.truncate(found.valid_end)
        self.skipped_on_open = found.skipped
        self.torn_on_open = found.torn_tail

    def append(self, kind: bytes, payload: bytes) -> None:
        """Append one record and hand it to the OS (and to the disk, when fsync was asked for)."""
        self._f.write(encode_record(kind, payload))
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def append_json(self, kind: bytes, obj: Any) -> None:
        """Append one record whose payload is `obj` as JSON."""
        self.append(kind, json.dumps(obj, separators=(",", ":")).encode())

    def read(self, offset: int) -> tuple[Record | None, int, str]:
        """Read the record at `offset` (see read_record)."""
        return read_record(self._f, offset)

    def records(self, offset: int = 0) -> Iterator[Record]:
        """Intact records from `offset` on, skipping damaged ones."""
        while True:
            record, offset, state = read_record(self._f, offset)
            if state in ("eof", "torn"):
                return
            if record is not None:
                yield record

    def size(self) -> int:
        """Bytes in the file now."""
        return self._f.seek(0, os.SEEK_END)

    def truncate(self) -> None:
        """Empty the file (everything in it was delivered)."""
        self._f.truncate(0)
        self._f.flush()

    def close(self, *, remove: bool = False) -> None:
        """Close the file (releasing its lock), and delete it when asked."""
        if self._f.closed:
            return
        if remove:
            self.path.unlink(missing_ok=True)
        self._f.close()


class Spool:
    """The batches of one online run that the server has not acknowledged yet, in the order they were logged.

    Created lazily (no file unless the server was unreachable). Records are read back from `cursor` on;
    once every record is delivered the file is deleted.
    """

    def __init__(self, directory: Path, *, server: str, run_id: int, fsync: bool = False) -> None:
        self.directory = directory
        self.server = server
        self.run_id = run_id
        self.fsync = fsync
        self.file: RecordFile | None = None
        self.cursor = 0

    @property
    def prefix(self) -> str:
        return f"run-{self.run_id}-{server_tag(self.server)}"

    def _open(self) -> RecordFile:
        if self.file is None:
            name = f"{self.prefix}-{os.getpid()}-{os.urandom(3).hex()}.spool"
            self.file = RecordFile(self.directory / name, fsync=self.fsync)
            self.file.append_json(KIND_HEADER, {"format": 1, "server": self.server, "run_id": self.run_id})
            self.cursor = self.file.size()
        return self.file

    def append(self, payload: bytes, kind: bytes = KIND_METRICS) -> None:
        """Keep one batch body on disk until it is delivered."""
        self._open().append(kind, payload)

    def has_pending(self) -> bool:
        """Whether records past the cursor wait for delivery."""
        return self.file is not None and self.cursor < self.file.size()

    def peek(self) -> Record | None:
        """The next undelivered metric batch, skipping damaged records and non-batch records."""
        while self.file is not None:
            record, next_offset, state = self.file.read(self.cursor)
            if state in ("eof", "torn"):
                return None
            if record is not None and record.kind == KIND_METRICS:
                return record
            self.cursor = next_offset
        return None

    def advance(self, record: Record) -> None:
        """Mark `record` delivered; delete the file once nothing is left in it."""
        self.cursor = record.end
        assert self.file is not None
        if self.cursor >= self.file.size():
            self.file.close(remove=True)
            self.file = None
            self.cursor = 0

    def path(self) -> Path | None:
        """The spool file, if there is one now."""
        return self.file.path if self.file is not None else None

    def close(self) -> None:
        """Close (keeping what is undelivered on disk for the next process or `canary sync`)."""
        if self.file is not None:
            self.file.close()
            self.file = None


class SetAside:
    """Batches of one run the server refused for good, kept on disk with the reason, in the order refused.

    Created lazily, like the spool; the file is named after the run and server as a spool is, but ends in
    `.rejected`, so neither a later process of the run nor a plain `canary sync` ever resends it by itself.
    """

    def __init__(self, directory: Path, *, server: str, run_id: int, fsync: bool = False) -> None:
        self.directory = directory
        self.server = server
        self.run_id = run_id
        self.fsync = fsync
        self.file: RecordFile | None = None
        self._path: Path | None = None
        self.points = 0
        self.batches = 0

    def add(self, payload: bytes, *, points: int, status: int | None, reason: str) -> Path:
        """Keep one refused batch body with why it was refused; returns the file it went into."""
        if self.file is None:
            name = f"run-{self.run_id}-{server_tag(self.server)}-{os.getpid()}-{os.urandom(3).hex()}"
            self.file = RecordFile(self.directory / (name + SET_ASIDE_SUFFIX), fsync=self.fsync)
            header = {"format": 1, "server": self.server, "run_id": self.run_id, "set_aside": True}
            self.file.append_json(KIND_HEADER, header)
            self._path = self.file.path
        self.file.append_json(KIND_REFUSED, {"status": status, "reason": reason, "points": points})
        self.file.append(KIND_METRICS, payload)
        self.points += points
        self.batches += 1
        return self.file.path

    def path(self) -> Path | None:
        """The file, once anything was set aside (the latest one, if it was closed and reopened)."""
        return self._path

    def close(self) -> None:
        """Close the file; it stays on disk (a later add starts another)."""
        if self.file is not None:
            self.file.close()
            self.file = None


def orphan_spools(directory: Path, *, server: str, run_id: int) -> list[RecordFile]:
    """Spool files of this run left by processes that are gone, opened and locked, oldest first."""
    prefix = f"run-{run_id}-{server_tag(server)}-"
    if not directory.is_dir():
        return []
    found: list[RecordFile] = []
    for path in sorted(directory.glob(prefix + "*.spool"), key=lambda p: (p.stat().st_mtime, p.name)):
        try:
            found.append(RecordFile(path))
        except BlockingIOError:
            continue  # a live process still owns it and will deliver it itself
        except FileNotFoundError:
            continue  # its owner delivered and removed it just now
        except NotARecordFile:
            continue
    return found
