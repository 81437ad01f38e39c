"""Atomic file output: a file appears complete under its name, or not at all.

Everything the project writes for users (trajectories, recordings, plots, summaries, bags)
goes through here: the content is written to a temporary name in the same folder, synced,
given the permissions a plain ``open`` would have (the process umask), then renamed onto
the target, so a run killed at any moment never leaves half a file under the real name.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Iterator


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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        commit_file(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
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
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    inner = tmp / path.name
    try:
        yield inner
        for p in [inner, *inner.rglob("*")]:
            os.chmod(p, _umask_mode(0o777 if p.is_dir() else 0o666))
        if path.exists():
            shutil.rmtree(path)
        inner.rename(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
