"""Warm-started L-BFGS on one frame: the live per-frame solve of the exact loss.

One start (the warm start, moved ``START_MARGIN`` inside any limit it sits on), no restarts,
``cfg.max_iter`` iterations at most (``cold_max_iter`` for a cold solve), in the sine variables
of ``lbfgs_multistart`` so every iterate is within the joint limits. On the native kernels
(float64 CPU; the default wherever they build) the whole solve is one C call with
preallocated buffers, about 50 us on the rx200 stream, against 75 us for SLSQP on the
reference loss, which stops 4 cm short (docs/solvers.md); elsewhere it is
``lbfgs_multistart`` with K = 1 on the model's own device and dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from .. import native
from ..human import HumanFrames
from ..loss import LossConfig
from ..robot import RobotModel
from .lbfgs import LbfgsConfig, lbfgs_multistart
from .lbfgs_step import START_MARGIN, Reparam

WARM_LBFGS = LbfgsConfig(num_starts=1, max_iter=30, restart_every=0, check_every=1)


@dataclass(frozen=True)
class WarmResult:
    q_rad: np.ndarray  # (dof,) float64, within the joint limits
    loss: float
    accepted: bool  # finite loss and solution
    iterations: int
    backend: str  # "native" | "torch" | "compile"


class WarmLbfgs:
    """``solve(target, q0)`` for one robot and loss; everything per robot built once."""

    def __init__(self, model: RobotModel, loss: LossConfig = LossConfig(), cfg: LbfgsConfig = WARM_LBFGS, cold_max_iter: int = 200) -> None:
        self.model = model
        self.loss_cfg = loss
        self.cfg = replace(cfg, num_starts=1, restart_every=0)
        self.cold_max_iter = cold_max_iter
        wants_native = cfg.backend == "native" or (cfg.backend == "auto" and native.available())
        if wants_native and cfg.bounds != "sine":
            if cfg.backend == "native":
                raise ValueError("backend='native' needs bounds='sine'")
            wants_native = False
        if wants_native and not native.available():
            raise ValueError(f"backend='native': the native kernels are unavailable ({native.error()})")
        self.backend = "native" if wants_native else ("torch" if cfg.backend == "auto" else cfg.backend)
        if self.backend == "native":
            m64 = model.to(dtype=torch.float64, device="cpu")
            rp = Reparam(m64)
            self._b = rp.bounded.numpy()
            self._c, self._r = rp.c.numpy(), rp.r.numpy()
            self._lo, self._hi = m64.lower_np, m64.upper_np
            self._kernel = native.objective_for(m64, loss).single_lbfgs(self.cfg)

    def solve(self, target: HumanFrames, q0_rad, warm: bool = True) -> WarmResult:
        """Solve one frame (batch shape ``()``) from ``q0_rad`` (clipped into the limits)."""
        if target.batch_shape != torch.Size([]):
            raise ValueError(f"WarmLbfgs solves one frame; got batch shape {tuple(target.batch_shape)}")
        max_iter = self.cfg.max_iter if warm else self.cold_max_iter
        if self.backend != "native":
            m = self.model
            res = lbfgs_multistart(m, target, self.loss_cfg, replace(self.cfg, max_iter=max_iter),
                                   warm=torch.as_tensor(np.asarray(q0_rad)[None], dtype=m.dtype, device=m.device))
            q = res.q_rad[0].detach().to("cpu", torch.float64).numpy()
            f = float(res.terms.total[0])
            return WarmResult(q, f, math.isfinite(f) and bool(np.isfinite(q).all()), res.iterations, self.backend)
        self._kernel.set_target(native.target_array(target))
        q0 = np.asarray(q0_rad, dtype=np.float64)
        b, c, r = self._b, self._c, self._r
        u = np.clip((q0 - c) / r, -1.0 + START_MARGIN, 1.0 - START_MARGIN)
        z, f, it = self._kernel.solve(np.where(b, np.arcsin(u), q0), max_iter)
        q = np.clip(np.where(b, c + r * np.sin(z), z), self._lo, self._hi)
        return WarmResult(q, f, math.isfinite(f) and bool(np.isfinite(q).all()), it, "native")
