"""autoloop.utils.io: an atomic write replaces the file whole or not at all, with the mode a
plain write would give it."""

from __future__ import annotations

import os
import stat

import pytest

from autoloop.utils.io import atomic_save_with, atomic_write_text


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_new_file_gets_the_umask_mode_of_a_plain_write(tmp_path):
    previous = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "atomic.md", "x")
        (tmp_path / "plain.md").write_text("x")
    finally:
        os.umask(previous)
    assert _mode(tmp_path / "atomic.md") == _mode(tmp_path / "plain.md") == 0o644


def test_existing_file_keeps_its_mode(tmp_path):
    path = tmp_path / "results.md"
    path.write_text("old")
    os.chmod(path, 0o640)
    atomic_write_text(path, "new")
    assert path.read_text() == "new" and _mode(path) == 0o640


def test_failed_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "runs.json"
    path.write_text("complete")

    def half_then_crash(tmp):
        tmp.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_save_with(path, half_then_crash)
    assert path.read_text() == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.json"]
