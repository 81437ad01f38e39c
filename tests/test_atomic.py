"""Atomic output: complete file or nothing, with normal permissions."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ocra_torch.io.atomic import TEMP_RE, atomic_dir, atomic_path, atomic_write, atomic_write_text, remove_stale_temps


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


# ------------------------------------------------------------------ temporaries and full disks (issue 14)

KILLED_WRITER = textwrap.dedent(
    """\
    import os, signal, sys
    from ocra_torch.io.atomic import atomic_path
    with atomic_path(sys.argv[1]) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(b"half a file")
            fh.flush()
        if sys.argv[2] == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        print("writing", flush=True)
        sys.stdin.read()  # a writer still at work, until the test closes stdin
    """
)


def _temps(folder: Path) -> list[str]:
    return sorted(f.name for f in folder.iterdir() if f.name.endswith(".tmp"))


def test_temporary_names_carry_the_writer(tmp_path):
    with atomic_path(tmp_path / "a.npz") as tmp:
        m = TEMP_RE.match(tmp.name)
        assert m is not None and m["target"] == "a.npz" and int(m["pid"]) == os.getpid()
    long = "x" * 250
    with atomic_path(tmp_path / long) as tmp:  # the temporary name stays within NAME_MAX
        assert len(tmp.name) <= 255 and TEMP_RE.match(tmp.name)
        tmp.write_text("ok")
    assert (tmp_path / long).read_text() == "ok"


def test_killed_writers_temporary_is_removed_a_live_ones_is_kept(tmp_path):
    killed = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(tmp_path / "a.npz"), "kill"])
    assert killed.returncode == -signal.SIGKILL
    [left] = _temps(tmp_path)
    assert left.startswith(".a.npz.")
    live = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path / "b.csv"), "wait"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert live.stdout.readline().strip() == "writing"
        (tmp_path / ".notes.tmp").write_text("the user's own")  # not our pattern
        (tmp_path / "a.npz").write_text("a finished output")
        sub = tmp_path / "sub"
        sub.mkdir()
        (sub / left).write_text("another folder's")  # not in the folder being cleaned
        removed = remove_stale_temps(tmp_path)
        assert [p.name for p in removed] == [left]
        [busy] = [n for n in _temps(tmp_path) if n.startswith(".b.csv.")]
        assert _temps(tmp_path) == sorted([".notes.tmp", busy])
        assert (tmp_path / "a.npz").read_text() == "a finished output" and (sub / left).exists()
    finally:
        live.stdin.close()
        live.wait(timeout=60)
    assert (tmp_path / "b.csv").read_text() == "half a file"  # the live writer finished its file


def test_old_style_and_other_host_temporaries_go_only_when_old(tmp_path):
    old_style = tmp_path / ".a.npz.k2j4h6g8.tmp"
    other_host = tmp_path / ".a.csv.otherhost.12345.abcdefgh.tmp"
    for p in (old_style, other_host):
        p.write_text("x")
    assert remove_stale_temps(tmp_path) == []
    day_ago = os.path.getmtime(old_style) - 2 * 24 * 3600
    for p in (old_style, other_host):
        os.utime(p, (day_ago, day_ago))
    assert sorted(p.name for p in remove_stale_temps(tmp_path)) == sorted([old_style.name, other_host.name])


FULL_DISK = textwrap.dedent(
    """\
    import errno, json, os, sys
    from pathlib import Path
    from ocra_torch.io.atomic import atomic_path, atomic_write
    folder = Path(sys.argv[1])
    result = {}

    def fill(fh):
        try:
            while True:
                fh.write(b"x" * 4096)
        except OSError as exc:
            return exc

    def swallowing(tmp):  # like rerun's file sink: logs the failed write and returns
        with open(tmp, "wb", buffering=0) as fh:
            fill(fh)

    def raising(tmp):  # like rerun's "File-writer thread shut down prematurely"
        swallowing(tmp)
        raise RuntimeError("File-writer thread shut down prematurely")

    def plain(fh):
        fh.write(b"x" * (1 << 20))

    for name, how in (("swallow", swallowing), ("raise", raising), ("plain", None)):
        try:
            if how is None:
                atomic_write(folder / name, plain)
            else:
                with atomic_path(folder / name) as tmp:
                    how(tmp)
            result[name] = "written"
        except OSError as exc:
            result[name] = [exc.errno, str(exc)]
    result["left"] = sorted(os.listdir(folder))
    print(json.dumps(result))
    """
)


def test_full_disk_is_no_space_left_whatever_the_writer_says(tmp_path):
    """A real full file system: a 256 KiB tmpfs mounted in a private mount namespace."""
    if os.geteuid() != 0 or not Path("/usr/bin/unshare").exists():
        pytest.skip("needs root and unshare to mount a small tmpfs")
    mnt = tmp_path / "small"
    mnt.mkdir()
    script = tmp_path / "full.py"
    script.write_text(FULL_DISK)
    cmd = f"mount -t tmpfs -o size=256k ocra-test-full {mnt} && exec {sys.executable} {script} {mnt}"
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    for name in ("swallow", "raise", "plain"):
        errno_, text = r[name]
        assert errno_ == 28 and "No space left on device" in text, (name, text)
    assert "RuntimeError: File-writer thread shut down prematurely" in r["raise"][1]
    assert r["left"] == []  # nothing half-written under a real name, no temporary left
