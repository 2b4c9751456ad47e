"""Atomic writes: all or nothing, usual file modes, stale temporaries removed."""

from __future__ import annotations

import os

import pytest

from pointglip_data.errors import OutputError
from pointglip_data.io.atomic import atomic_path, atomic_write_bytes, remove_stale_temporaries


def test_atomic_write_replaces_whole_file_with_umask_mode(tmp_path):
    target = tmp_path / "a" / "f.json"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask
    assert [p.name for p in target.parent.iterdir()] == ["f.json"]


def test_failed_write_leaves_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "f.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_unwritable_folder_and_stale_temporaries(tmp_path):
    (tmp_path / "blocker").write_text("x")
    with pytest.raises(OutputError, match="cannot write output here"):
        atomic_write_bytes(tmp_path / "blocker" / "f", b"x")
    (tmp_path / ".tmp-f.json.abc.json").write_text("left by a killed run")
    assert remove_stale_temporaries(tmp_path) == 1


def test_temporary_names_taken_by_a_killed_run_are_skipped(tmp_path, monkeypatch):
    import itertools

    import pointglip_data.io.atomic as atomic

    monkeypatch.setattr(atomic, "_SERIAL", itertools.count())
    stale = [tmp_path / f".tmp-f.bin.{os.getpid()}-{i}.bin" for i in range(2)]
    for p in stale:
        p.write_bytes(b"left by a killed run with this pid")
    atomic_write_bytes(tmp_path / "f.bin", b"new")
    assert (tmp_path / "f.bin").read_bytes() == b"new"
    assert all(p.read_bytes() == b"left by a killed run with this pid" for p in stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["f.bin", *(p.name for p in stale)])
