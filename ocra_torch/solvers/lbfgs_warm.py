"""Warm-started L-BFGS on one frame: the live per-frame solve of the exact loss.

One start (the warm start, moved ``START_MARGIN`` inside any limit it sits on), no restarts,
``cfg.max_iter`` iterations at most (``cold_max_iter`` for a cold solve), in the sine variables
of ``lbfgs_multistart`` so every iterate is within the joint limits. On the native kernels
(float64 CPU; the default wherever they build) the whole solve is one C call with
preallocated buffers (``ocra_warm_step``), and :meth:`WarmLbfgs.step` adds the live frame's rate
limit and the command's loss terms to that same call; elsewhere it is ``lbfgs_multistart``
with K = 1 on the model's own device and dtype.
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
from .reparam import START_MARGIN

WARM_LBFGS = LbfgsConfig(num_starts=1, max_iter=30, restart_every=0, check_every=1)


@dataclass(frozen=True)
class WarmResult:
    q_rad: np.ndarray  # (dof,) float64, within the joint limits
    loss: float
    accepted: bool  # finite loss and solution
    iterations: int
    backend: str  # "native" | "torch"


@dataclass(frozen=True)
class WarmStepResult:
    """:meth:`WarmLbfgs.step`: the solution and its loss terms."""

    q_rad: np.ndarray  # (dof,) the solution, within the joint limits
    loss: float  # at the solution
    accepted: bool  # finite loss and solution
    iterations: int
    terms: tuple[float, float, float, float, float]  # (L, eps_s, eps_o, eps_ee, EE-to-hand m) at q_rad
    prev_terms: tuple[float, float, float, float, float] | None  # the same at the step's q_prev (None: none given)


class WarmLbfgs:
    """``solve(target, q0)`` for one robot and loss; everything per robot built once."""

    def __init__(
        self, model: RobotModel, loss: LossConfig = LossConfig(), cfg: LbfgsConfig = WARM_LBFGS, cold_max_iter: int = 200,
    ) -> None:
        self.model = model
        self.loss_cfg = loss
        self.cfg = replace(cfg, num_starts=1, restart_every=0)
        self.cold_max_iter = cold_max_iter
        # The one-frame solve is native on any model where the kernels build: the frame is
        # solved in float64 on the CPU whatever the model's own device and dtype.
        self.backend = resolve_backend(cfg, model.to(dtype=torch.float64, device="cpu"))
        if self.backend == "native":
            m64 = model.to(dtype=torch.float64, device="cpu")
            self._kernel = native.objective_for(m64, loss).warm_step(self.cfg, m64.lower_np, m64.upper_np)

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
        q, out, it = self._kernel.run(target.packed() if packed is None else packed, q0_rad, START_MARGIN, max_iter)
        f = float(out[0])
        return WarmResult(q, f, math.isfinite(f) and bool(np.isfinite(q).all()), it, "native")

    def step(self, packed: np.ndarray, q0_rad, q_prev_rad=None) -> WarmStepResult:
        """The live frame in one kernel call (native backend only): the warm solve of the frame
        ``packed`` (``HumanFrames.packed()``, one frame) from ``q0_rad``, and the loss terms of
        the solution and of ``q_prev_rad`` (the previous frame's solution; None: not evaluated)."""
        if self.backend != "native":
            raise RuntimeError("WarmLbfgs.step needs the native kernel; use solve() (the torch backend)")
        q, out, it = self._kernel.run(packed, q0_rad, START_MARGIN, self.cfg.max_iter, q_prev_rad)
        # WARM_FIELDS: the loss at the solver's solution, the clipped solution's terms, q_prev's terms
        f, *terms = out.tolist()
        prev = None if q_prev_rad is None else tuple(terms[5:])
        return WarmStepResult(q, f, math.isfinite(f) and math.isfinite(float(q.sum())), it, tuple(terms[:5]), prev)
