"""Tests of hfvctl._io: atomic writes honour the umask and fail cleanly."""

import os
import stat

import pytest

from hfvctl._io import atomic_write, atomic_write_text


@pytest.fixture
def umask():
    """Set the process umask for one test, and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda mask: os.umask(mask)
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002, 0o027])
def test_new_file_has_mode_0666_less_umask(tmp_path, umask, mask):
    umask(mask)
    target = tmp_path / "result.json"
    atomic_write_text(target, "{}\n")
    assert target.read_text() == "{}\n"
    # what open(..., "w") would give a new file: 0o666 & ~umask
    assert _mode(target) == 0o666 & ~mask
    ref = tmp_path / "plain.json"
    ref.write_text("{}\n")
    assert _mode(target) == _mode(ref)


def test_replacing_a_file_also_gets_the_umask_mode(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "table.txt"
    target.write_text("old")
    target.chmod(0o600)
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert _mode(target) == 0o644


def test_exception_in_write_keeps_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "data.csv"
    target.write_text("old contents")

    def failing(tmp):
        tmp.write_text("half written")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, failing)
    assert target.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_exception_before_anything_is_written_leaves_nothing(tmp_path):
    target = tmp_path / "sub" / "new.txt"

    def failing(tmp):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, failing)
    assert not target.exists()
    assert list((tmp_path / "sub").iterdir()) == []


def test_write_sees_a_temporary_beside_the_target(tmp_path):
    seen = []

    def record(tmp):
        seen.append(tmp)
        assert tmp.exists() and tmp.parent == tmp_path and tmp != tmp_path / "x.txt"
        tmp.write_text("x")

    atomic_write(tmp_path / "x.txt", record)
    assert not seen[0].exists()
    assert (tmp_path / "x.txt").read_text() == "x"
