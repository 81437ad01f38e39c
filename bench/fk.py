"""FK + loss + gradient cost per configuration, and a floor for it on this machine.

Measured at each batch size: the native C kernels (``ocra_torch.native``) and the torch path
(``ocra_torch.loss.objective.loss_and_grad``: the FK and loss as tensor operations, the gradient by
autograd).

**Floor.** ``count_ops`` runs the torch evaluation (forward and autograd's backward) once under a
dispatch mode that counts its arithmetic: every elementwise result element is one operation (a
``sin`` or ``sqrt`` too, so transcendentals are counted far below their real cost), a reduction
costs one per input element, a matrix product ``2 m n k``; copies, views, concatenations and
indexing are free. ``native.peak_rate`` measures the rate at which this CPU retires such
operations in the best case: independent multiply-adds kept in registers, with every thread,
once as scalar code (one operation per instruction: what straight-line code like the kernels
achieves) and once vectorised (SIMD, the hardware's ceiling). ``floor = operations per
configuration / peak``: no implementation that performs these operations can be faster than the
scalar floor without vectorising across configurations, nor faster than the SIMD floor at all.
``forward_ops_per_config`` (the loss alone) is reported beside it: a gradient costs at least that.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from .. import native
from ..loss.terms import LossConfig
from ..loss.objective import fk_targets, flat_targets, loss_and_grad, ocra_loss
from ..model.robot import RobotModel

_FREE = {
    "view", "_unsafe_view", "reshape", "expand", "permute", "transpose", "t", "unsqueeze", "squeeze", "select", "slice",
    "as_strided", "alias", "detach", "clone", "copy_", "_to_copy", "cat", "stack", "index", "index_select", "gather",
    "empty", "empty_like", "zeros", "zeros_like", "ones", "ones_like", "full", "full_like", "new_zeros", "new_ones",
    "new_full", "new_empty", "scalar_tensor", "lift_fresh", "split", "unbind", "diag_embed", "diagonal", "eye",
    "_reshape_alias", "contiguous", "fill_", "zero_", "unfold", "lift_fresh_copy", "masked_fill",
}  # fmt: skip
_REDUCE = {"sum", "amax", "amin", "max", "min", "logsumexp", "_softmax", "softmax", "any", "all", "mean", "argmax", "argmin"}


class _OpCounter(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.ops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        name = func.overloadpacket.__name__
        if name in _FREE:
            return out
        tensors = [a for a in args if isinstance(a, torch.Tensor)]
        if name in ("mm", "bmm", "matmul", "mv", "addmm", "baddbmm", "addmv", "dot"):
            a, b = tensors[-2], tensors[-1]
            k = a.shape[-1]
            self.ops += 2 * k * (out.numel() if isinstance(out, torch.Tensor) else 0)
        elif name in _REDUCE:
            self.ops += max(t.numel() for t in tensors) if tensors else 0
        elif name == "linalg_cross":
            self.ops += 3 * out.numel()
        elif isinstance(out, torch.Tensor):
            self.ops += out.numel()
        elif isinstance(out, (tuple, list)):
            self.ops += sum(o.numel() for o in out if isinstance(o, torch.Tensor))
        return out


def count_ops(model: RobotModel, loss: LossConfig, batch: int = 256, gradient: bool = True) -> float:
    """Arithmetic operations per configuration of one torch FK + loss (+ autograd gradient) evaluation
    (module docstring)."""
    g = torch.Generator().manual_seed(3)
    q = model.random_q(batch, g)
    target = fk_targets(model, model.random_q(batch, g))
    counter = _OpCounter()
    with counter:
        if gradient:
            loss_and_grad(model, q, flat_targets(target, torch.Size([batch]), batch), loss)
        else:
            with torch.no_grad():
                ocra_loss(model, q, target, loss)
    return counter.ops / batch


def _time_call(fn: Callable[[], object], sync, budget_s: float = 0.1, rounds: int = 3) -> float:
    """Seconds per call: the best of ``rounds`` rounds of repeated calls, each round about ``budget_s``."""
    fn()
    sync()
    t0 = time.perf_counter()
    fn()
    sync()
    reps = max(1, int(budget_s / max(time.perf_counter() - t0, 1e-7)))
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        sync()
        best = min(best, (time.perf_counter() - t0) / reps)
    return best


def fk_grad_paths(model: RobotModel, loss: LossConfig, batch_sizes) -> dict:
    """Microseconds per configuration of FK + loss + gradient, per batch size (``str(B)``) and path:
    ``native_us_per_config`` (float64 CPU, where the kernels build), ``autograd_us_per_config``."""
    dev = model.device
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    out = {}
    g = torch.Generator().manual_seed(4)
    for B in batch_sizes:
        q = model.random_q(B, g)
        tgt = fk_targets(model, model.random_q(B, g))
        row = {}
        if native.available() and dev.type == "cpu":
            obj = native.objective_for(model.to(torch.float64), loss)
            qn, tn = q.double().numpy(), native.target_array(tgt)
            row["native_us_per_config"] = _time_call(lambda: obj.evaluate(qn, tn), sync) / B * 1e6
        tg = flat_targets(tgt, torch.Size([B]), B)
        row["autograd_us_per_config"] = _time_call(lambda: loss_and_grad(model, q, tg, loss), sync) / B * 1e6
        out[str(B)] = row
    return out


def fk_floor(model: RobotModel, loss: LossConfig, measured: dict, batch: int = 8192) -> dict:
    """The floors at ``batch`` and the ratio of the best measured path (of ``fk_grad_paths``) to them."""
    ops = count_ops(model, loss)
    row = measured.get(str(batch), {})
    paths = {k: v for k, v in row.items() if k in ("native_us_per_config", "autograd_us_per_config")}
    best_key = min(paths, key=paths.get) if paths else None
    best = paths[best_key] if best_key else math.nan
    out = {"batch": batch, "ops_per_config": ops, "forward_ops_per_config": count_ops(model, loss, gradient=False),
           "best_path": best_key, "best_us_per_config": best}
    if native.available():
        for simd in (False, True):
            peak = native.peak_rate(simd)
            floor_us = ops / peak["ops_per_s"] * 1e6
            tag = "simd" if simd else "scalar"
            out[f"peak_{tag}"] = peak
            out[f"floor_{tag}_us_per_config"] = floor_us
            out[f"ratio_to_floor_{tag}"] = best / floor_us
        out["ratio_to_floor"] = out["ratio_to_floor_simd"]  # the target is judged against the hardware (SIMD) floor
    else:
        out["ratio_to_floor"] = math.nan
    return out
