"""The best-case arithmetic rate of this CPU (``ocra_peak_*`` in ``csrc/peak.c``), for the
benchmarks' floor estimate."""

from __future__ import annotations

import time

import numpy as np
import torch

from .chunks import run_chunks
from .loader import dptr, require


def peak_rate(simd: bool, threads: int | None = None, n: int = 1 << 14, depth: int = 4096, repeats: int = 5) -> dict:
    """Operations/s of independent multiply-adds (``n`` elements per thread, ``depth`` steps
    each), best of ``repeats``, with ``threads`` threads (default torch's)."""
    lib = require()
    threads = threads or torch.get_num_threads()
    fn = lib.ocra_peak_simd if simd else lib.ocra_peak_scalar
    x = np.full(n * threads, 0.5)

    def run(a: int, b: int) -> None:
        fn(b - a, depth, dptr(x[a:]))

    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_chunks(run, n * threads, threads, n)
        best = min(best, time.perf_counter() - t0)
    ops = 2.0 * n * threads * depth
    return {"ops_per_s": ops / best, "gops_per_s": ops / best / 1e9, "threads": threads, "simd": simd}
