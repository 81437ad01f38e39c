"""Atomic output: complete file or nothing, with normal permissions."""

import os

import pytest

from ocra_torch.io.atomic import atomic_dir, atomic_write, atomic_write_text


def test_atomic_write_creates_file_with_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "sub" / "a.txt", "hello")
    finally:
        os.umask(old)
    assert p.read_text() == "hello"
    assert (p.stat().st_mode & 0o777) == 0o644
    assert [f.name for f in p.parent.iterdir()] == ["a.txt"]


def test_failed_write_leaves_old_file_and_no_temp(tmp_path):
    p = atomic_write_text(tmp_path / "a.txt", "old")

    def boom(fh):
        fh.write(b"half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_write(p, boom)
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["a.txt"]


def test_atomic_dir_replaces_folder_only_on_success(tmp_path):
    target = tmp_path / "bag"
    with atomic_dir(target) as d:
        d.mkdir()
        (d / "x").write_text("1")
    assert (target / "x").read_text() == "1"
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as d:
            d.mkdir()
            (d / "y").write_text("2")
            raise RuntimeError("killed")
    assert sorted(f.name for f in target.iterdir()) == ["x"]
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bag"]
