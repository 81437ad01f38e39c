"""The branch choice of offline sequence mode in the kernel (``ocra_viterbi`` in ``csrc/viterbi.c``):
the same dynamic programming as ``offline.sequence.select_path``'s numpy code, about a microsecond
a frame instead of tens (the numpy step costs of K x K candidates stream through memory)."""

from __future__ import annotations

import numpy as np

from .layout import VITERBI_WEIGHTS, pack
from .loader import dptr, iptr, require


def viterbi(
    cand_q: np.ndarray, cand_loss: np.ndarray, t_s: np.ndarray, v_max: np.ndarray, wrap: np.ndarray, weights: dict,
    retime: bool, q_prev: np.ndarray | None = None, t_prev: float | None = None,
) -> np.ndarray:  # fmt: skip
    """Candidates ``(T, K, dof)``, losses ``(T, K)``, times ``(T,)``, limits ``(dof,)``, ``wrap``
    ``(dof,)`` bool (joints stepping modulo 2 pi), ``weights`` (``VITERBI_WEIGHTS`` names) ->
    ``(T,)`` chosen indices, -1 in gaps."""
    lib = require()
    q = np.ascontiguousarray(cand_q, dtype=np.float64)
    T, K, n = q.shape
    f = np.ascontiguousarray(cand_loss, dtype=np.float64)
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    vm = np.ascontiguousarray(v_max, dtype=np.float64)
    wr = np.ascontiguousarray(wrap, dtype=np.int32)
    w = pack(VITERBI_WEIGHTS, weights, np.float64)
    prev = None
    if q_prev is not None and t_prev is not None and np.isfinite(q_prev).all():
        prev = np.ascontiguousarray(q_prev, dtype=np.float64)
    choice = np.empty(T, dtype=np.int32)
    rc = lib.ocra_viterbi(T, K, n, dptr(q), dptr(f), dptr(t), dptr(vm), iptr(wr), dptr(w), int(retime),
                          None if prev is None else dptr(prev), float(t_prev or 0.0), iptr(choice))  # fmt: skip
    if rc != 0:
        raise MemoryError(f"ocra_viterbi: out of memory for {T} frames x {K} candidates")
    return choice.astype(np.int64)
