"""A range of work split over Python threads (a ctypes call releases the GIL).

Used where the C side has no pool of its own (the multi-start L-BFGS, the sweeps, the peak-rate
probe): one thread per torch thread, no OpenMP runtime, whose spinning workers would fight
torch's own on a small machine.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

_LOCK = threading.Lock()
_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0


def run_chunks(fn: Callable[[int, int], None], total: int, threads: int, min_chunk: int) -> None:
    """``fn(start, stop)`` over ``[0, total)``: in the calling thread, or split among ``threads``
    (at most one chunk per ``min_chunk`` items)."""
    global _POOL, _POOL_SIZE
    threads = max(1, min(threads, total // max(min_chunk, 1)))
    if threads <= 1:
        fn(0, total)
        return
    with _LOCK:
        if _POOL is None or _POOL_SIZE < threads:
            _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="ocra-native")
            _POOL_SIZE = threads
        pool = _POOL
    bounds = np.linspace(0, total, threads + 1).round().astype(int)
    # the first chunk in the calling thread: one thread wake-up fewer (tens of us on a VM)
    futures = [pool.submit(fn, int(a), int(b)) for a, b in zip(bounds[1:-1], bounds[2:]) if b > a]
    try:
        fn(int(bounds[0]), int(bounds[1]))
    finally:
        for fut in futures:
            fut.result()
