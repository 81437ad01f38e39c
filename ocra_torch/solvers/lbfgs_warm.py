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
from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..model.robot import RobotModel
from .lbfgs import LbfgsConfig, lbfgs_multistart, resolve_backend
from .reparam import START_MARGIN, Reparam

WARM_LBFGS = LbfgsConfig(num_starts=1, max_iter=30, restart_every=0, check_every=1)


@dataclass(frozen=True)
class WarmResult:
    q_rad: np.ndarray  # (dof,) float64, within the joint limits
    loss: float
    accepted: bool  # finite loss and solution
    iterations: int
    backend: str  # "native" | "torch"


class WarmLbfgs:
    """``solve(target, q0)`` for one robot and loss; everything per robot built once."""

    def __init__(self, model: RobotModel, loss: LossConfig = LossConfig(), cfg: LbfgsConfig = WARM_LBFGS, cold_max_iter: int = 200) -> None:
        self.model = model
        self.loss_cfg = loss
        self.cfg = replace(cfg, num_starts=1, restart_every=0)
        self.cold_max_iter = cold_max_iter
        # The one-frame solve is native on any model where the kernels build: the frame is
        # solved in float64 on the CPU whatever the model's own device and dtype.
        self.backend = resolve_backend(cfg, model.to(dtype=torch.float64, device="cpu"))
        if self.backend == "native":
            m64 = model.to(dtype=torch.float64, device="cpu")
            self._rp = Reparam(m64)
            self._lo, self._hi = m64.lower_np, m64.upper_np
            self._kernel = native.objective_for(m64, loss).single_lbfgs(self.cfg)

    def solve(self, target: HumanFrames, q0_rad, warm: bool = True, packed: np.ndarray | None = None) -> WarmResult:
        """Solve one frame (batch shape ``()``) from ``q0_rad`` (clipped into the limits);
        ``packed``: the frame's ``target.packed()`` where the caller has it already."""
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
        self._kernel.set_target(target.packed() if packed is None else packed)
        z0 = self._rp.z(np.asarray(q0_rad, dtype=np.float64), START_MARGIN)
        z, f, it = self._kernel.solve(z0, max_iter)
        q = np.minimum(np.maximum(self._rp.q(z), self._lo), self._hi)
        return WarmResult(q, f, math.isfinite(f) and bool(np.isfinite(q).all()), it, "native")
