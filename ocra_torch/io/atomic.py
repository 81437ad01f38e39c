"""Atomic file output: a file appears complete under its name, or not at all.

Everything the project writes for users (trajectories, recordings, plots, summaries, bags)
goes through here: the content is written to a temporary name in the same folder, synced,
given the permissions a plain ``open`` would have (the process umask), then renamed onto
the target, so a run killed at any moment never leaves half a file under the real name.

Temporary names are ``.<name>.<host>.<pid>.<8 random>.tmp`` (:data:`TEMP_RE`): the writing
process is in the name, so :func:`remove_stale_temps` can tell a temporary left by a killed
writer (its process is gone) from one a running writer still fills.

A full file system is reported as the ``OSError`` "No space left on device" it is, also
when the writer says something else (rerun's "File-writer thread shut down prematurely")
or nothing at all (rerun logs a failed write and returns): a write after which fewer than
:data:`FULL_BELOW_BYTES` are left is not committed, since the writer may have lost data.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

# .<target>.<host>.<pid>.<random>.tmp, the names this module gives its temporaries
TEMP_RE = re.compile(r"^\.(?P<target>.+)\.(?P<host>[A-Za-z0-9-]{1,32})\.(?P<pid>\d+)\.(?P<rand>[A-Za-z0-9_]{8})\.tmp$")
# the names of earlier versions (no host, no pid): removed by age only
LEGACY_TEMP_RE = re.compile(r"^\.(?P<target>.+)\.(?P<rand>[A-Za-z0-9_]{8})\.tmp$")
STALE_AFTER_S = 24 * 3600.0  # a temporary of another host (or an old-style one) untouched this long is stale
FULL_BELOW_BYTES = 64 << 10  # fewer bytes than this free after a write: the file system is full
_NAME_MAX = 255


def _host() -> str:
    name = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname() or "host")[:32]
    return name or "host"


def temp_prefix(target: Path) -> str:
    """The start of a temporary name for ``target`` (``mkstemp(prefix=..., suffix='.tmp')``)."""
    tail = f".{_host()}.{os.getpid()}."
    room = _NAME_MAX - len(tail) - len(".tmp") - 8 - 1
    stem = target.name.encode()[:room].decode(errors="ignore")
    return f".{stem}{tail}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    except OverflowError:
        return False
    return True


def _newest_mtime(path: Path) -> float:
    st = path.lstat()
    newest = st.st_mtime
    if path.is_dir() and not path.is_symlink():
        for root, dirs, files in os.walk(path):
            for n in dirs + files:
                with contextlib.suppress(OSError):
                    newest = max(newest, os.lstat(os.path.join(root, n)).st_mtime)
    return newest


def is_stale_temp(path: Path, max_age_s: float = STALE_AFTER_S, now: float | None = None) -> bool:
    """True for a temporary of this module whose writer is gone: written on this host by a
    process that no longer runs, or (another host's, or an old-style name) untouched for
    ``max_age_s``. Never true for this process's own temporaries."""
    m = TEMP_RE.match(path.name)
    now = time.time() if now is None else now
    if m is not None:
        pid = int(m["pid"])
        if m["host"] == _host():
            return pid != os.getpid() and not _pid_alive(pid)
    elif LEGACY_TEMP_RE.match(path.name) is None:
        return False
    try:
        return now - _newest_mtime(path) > max_age_s
    except OSError:
        return False


def _temp_target(name: str) -> str | None:
    m = TEMP_RE.match(name) or LEGACY_TEMP_RE.match(name)
    return None if m is None else m["target"]


def remove_stale_temps(folder: str | Path, max_age_s: float = STALE_AFTER_S, targets=None) -> list[Path]:
    """Remove the stale temporaries (:func:`is_stale_temp`) directly inside ``folder``, not
    below it, never following a link; with ``targets``, only those of these file names.
    Returns what was removed."""
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for p in entries:
        target = _temp_target(p.name)
        if target is None or (targets is not None and target not in targets) or not is_stale_temp(p, max_age_s):
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        except FileNotFoundError:
            continue
        removed.append(p)
    return removed


def disk_full_error(folder: str | Path, detail: str = "") -> OSError | None:
    """``OSError(ENOSPC)`` when the file system of ``folder`` is full (fewer than
    :data:`FULL_BELOW_BYTES` or no inodes left, counting root's reserve for root), else None."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    root = os.geteuid() == 0
    free_b = (st.f_bfree if root else st.f_bavail) * st.f_frsize
    no_inodes = st.f_files > 0 and (st.f_ffree if root else st.f_favail) == 0
    if free_b >= FULL_BELOW_BYTES and not no_inodes:
        return None
    why = os.strerror(errno.ENOSPC) + (f" ({detail})" if detail else "")
    return OSError(errno.ENOSPC, why, str(folder))


def _full_after(path: Path, exc: BaseException | None) -> OSError | None:
    """The full-disk error a write of ``path`` really met, or None. An OSError says what it
    is itself; KeyboardInterrupt and the like stay what they are."""
    if exc is None:
        return disk_full_error(path.parent, f"fewer than {FULL_BELOW_BYTES >> 10} KiB left after writing {path.name}, "
                                            "which may be incomplete; not kept")
    if isinstance(exc, OSError) or not isinstance(exc, Exception):
        return None
    first = str(exc).splitlines()[0] if str(exc) else ""
    return disk_full_error(path.parent, f"while writing {path.name}; the writer said {type(exc).__name__}: {first}")


def _umask_mode(base: int) -> int:
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def commit_file(tmp: str | Path, path: str | Path) -> None:
    """Sync a finished temporary file, give it the umask's permissions, rename it onto ``path``."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.chmod(tmp, _umask_mode(0o666))
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``,
    on any error it is removed (and ``path`` is left as it was)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path), suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        full = _full_after(path, None)
        if full is not None:
            raise full
        commit_file(tmp, path)
    except BaseException as exc:
        full = _full_after(path, exc)  # before the temporary's space is given back
        Path(tmp).unlink(missing_ok=True)
        if full is not None:
            raise full from exc
        raise


def atomic_write(path: str | Path, write: Callable) -> Path:
    """Call ``write(binary file object)`` into a temporary file, then rename it onto ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            write(fh)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda fh: fh.write(text.encode()))


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a fresh folder path to fill; on success it replaces ``path`` (a folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(path), suffix=".tmp", dir=path.parent))
    inner = tmp / path.name
    try:
        yield inner
        full = _full_after(path, None)
        if full is not None:
            raise full
        for p in [inner, *inner.rglob("*")]:
            os.chmod(p, _umask_mode(0o777 if p.is_dir() else 0o666))
        if path.exists():
            shutil.rmtree(path)
        inner.rename(path)
    except BaseException as exc:
        full = _full_after(path, exc)
        shutil.rmtree(tmp, ignore_errors=True)
        if full is not None:
            raise full from exc
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
