"""A hard wall-clock bound for a block of test code (so a parser that loops fails, not hangs).

``with time_bound(5): parse(...)`` raises :class:`TimeBoundExceeded` (not a ValueError, so it
is never mistaken for a clean input error) if the block runs longer than 5 s. It uses
SIGALRM, so it works on POSIX in the main thread; elsewhere the block runs unbounded.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager


class TimeBoundExceeded(Exception):
    """The block ran past its wall-clock bound: a hang."""


@contextmanager
def time_bound(seconds: float):
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield
        return

    def on_alarm(signum, frame):
        raise TimeBoundExceeded(f"still running after {seconds} s: it hangs")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
