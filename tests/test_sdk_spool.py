"""The append-only record files: framing, CRC, torn tails, and the per-run spool's ordered replay."""

from __future__ import annotations

from pathlib import Path

import pytest

from canary.spool import (
    HEADER,
    KIND_FINISH,
    KIND_HEADER,
    KIND_METRICS,
    NotARecordFile,
    RecordFile,
    Spool,
    orphan_spools,
    scan,
)


def write(path: Path, payloads: list[bytes]) -> None:
    f = RecordFile(path)
    f.append_json(KIND_HEADER, {"format": 1})
    for p in payloads:
        f.append(KIND_METRICS, p)
    f.close()


def test_records_read_back_in_order(tmp_path: Path) -> None:
    path = tmp_path / "a.spool"
    write(path, [b'{"n":1}', b'{"n":2}', b'{"n":3}'])
    found = scan(path)
    assert [r.kind for r in found.records] == [KIND_HEADER, KIND_METRICS, KIND_METRICS, KIND_METRICS]
    assert [r.payload for r in found.records[1:]] == [b'{"n":1}', b'{"n":2}', b'{"n":3}']
    assert not found.torn_tail
    assert found.skipped == 0
    assert found.valid_end == path.stat().st_size


@pytest.mark.parametrize("cut", [1, HEADER.size - 1, HEADER.size + 2])
def test_torn_tail_is_detected_skipped_and_cut_before_appending(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "a.spool"
    write(path, [b'{"n":1}', b'{"n":2}'])
    intact = path.stat().st_size
    # A crash mid-append leaves a partial record: the first `cut` bytes of a third one.
    from canary.spool import encode_record

    with open(path, "ab") as f:
        f.write(encode_record(KIND_METRICS, b'{"n":3}')[:cut])
    found = scan(path)
    assert found.torn_tail
    assert found.valid_end == intact
    assert [r.payload for r in found.records[1:]] == [b'{"n":1}', b'{"n":2}']
    # Reopening for append cuts the torn bytes, so a record appended now is readable.
    f = RecordFile(path)
    assert f.torn_on_open
    f.append(KIND_METRICS, b'{"n":4}')
    f.close()
    again = scan(path)
    assert not again.torn_tail
    assert [r.payload for r in again.records[1:]] == [b'{"n":1}', b'{"n":2}', b'{"n":4}']


def test_flipped_byte_fails_the_crc_and_only_that_record_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "a.spool"
    write(path, [b'{"n":1}', b'{"n":2}', b'{"n":3}'])
    records = scan(path).records
    data = bytearray(path.read_bytes())
    data[records[2].end - 2] ^= 0xFF  # inside the payload of {"n":2}
    path.write_bytes(bytes(data))
    found = scan(path)
    assert found.skipped == 1
    assert not found.torn_tail
    assert [r.payload for r in found.records[1:]] == [b'{"n":1}', b'{"n":3}']


def test_a_file_that_is_not_ours_is_refused_and_left_untouched(tmp_path: Path) -> None:
    path = tmp_path / "config.yaml"
    path.write_text("algo: sac\n")
    with pytest.raises(NotARecordFile):
        RecordFile(path)
    assert path.read_text() == "algo: sac\n"


def test_a_locked_file_cannot_be_opened_twice(tmp_path: Path) -> None:
    path = tmp_path / "a.spool"
    first = RecordFile(path)
    first.append(KIND_METRICS, b"{}")
    with pytest.raises(BlockingIOError):
        RecordFile(path)
    first.close()
    RecordFile(path).close()


def test_spool_replays_in_order_and_removes_itself_when_delivered(tmp_path: Path) -> None:
    spool = Spool(tmp_path, server="http://s:1", run_id=7)
    assert not spool.has_pending()
    assert spool.path() is None  # no file until something is kept
    for n in range(3):
        spool.append(f'{{"n":{n}}}'.encode())
    spool.append(b'{"status":"succeeded"}', kind=KIND_FINISH)
    path = spool.path()
    assert path is not None
    assert path.exists()
    assert path.name.startswith("run-7-")
    seen = []
    while (record := spool.peek()) is not None:
        seen.append(record.payload)
        spool.advance(record)
    assert seen == [b'{"n":0}', b'{"n":1}', b'{"n":2}']
    # Only the finish record is left: it is not a batch, so peek stepped over it, and the file stays.
    assert spool.path() == path
    spool.close()


def test_orphans_are_found_per_run_and_server_and_skip_live_ones(tmp_path: Path) -> None:
    dead = Spool(tmp_path, server="http://s:1", run_id=7)
    dead.append(b'{"n":1}')
    dead.close()
    other_run = Spool(tmp_path, server="http://s:1", run_id=8)
    other_run.append(b"{}")
    other_run.close()
    other_server = Spool(tmp_path, server="http://t:1", run_id=7)
    other_server.append(b"{}")
    other_server.close()
    live = Spool(tmp_path, server="http://s:1", run_id=7)
    live.append(b'{"n":2}')  # held open and locked by this "process"
    found = orphan_spools(tmp_path, server="http://s:1", run_id=7)
    try:
        assert len(found) == 1
        assert [r.payload for r in found[0].records() if r.kind == KIND_METRICS] == [b'{"n":1}']
    finally:
        for f in found:
            f.close()
        live.close()
