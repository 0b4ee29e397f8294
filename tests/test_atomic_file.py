"""A file replaced through rl.atomic_file is either the old one or the whole new one, never a half-written one."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import pytest

from rl.atomic_file import write_atomically


def test_a_write_that_fails_halfway_leaves_the_old_file_and_no_temporary_file(tmp_path: Path) -> None:
    target = tmp_path / "state.bin"
    target.write_bytes(b"old")

    def fail_halfway(handle: BinaryIO) -> None:
        handle.write(b"half of the new")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, fail_halfway)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.bin"]


def test_a_write_replaces_the_file_and_creates_its_folder(tmp_path: Path) -> None:
    target = tmp_path / "new" / "folder" / "state.bin"
    assert write_atomically(target, lambda handle: handle.write(b"new")) == target
    assert target.read_bytes() == b"new"
    assert [p.name for p in target.parent.iterdir()] == ["state.bin"]
