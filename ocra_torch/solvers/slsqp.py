"""SciPy SLSQP on one frame, with the torch loss gradient: the reference-compatible solver.

Reference behaviour (SPEC section 5): bounds = joint limits with ``keep_feasible``, warm
start, maxiter 50 on a cold solve and 10 warm, ftol 1e-4; a non-finite loss becomes 1e6
and non-finite gradient entries 0; a result is accepted when SLSQP succeeded or stopped
on its iteration limit. Everything per robot and per target is built once; a call only
copies the target into preallocated tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import Bounds, minimize

from ..human import HumanFrames
from ..loss import LossConfig, LossTerms
from ..objective import ocra_loss
from ..robot import RobotModel

ITERATION_LIMIT = 9  # scipy SLSQP exit mode


@dataclass(frozen=True)
class SlsqpConfig:
    maxiter_cold: int = 50
    maxiter_warm: int = 10
    ftol: float = 1e-4
    keep_feasible: bool = True
    accept_iteration_limit: bool = True
    nonfinite_loss: float = 1e6


@dataclass(frozen=True)
class SlsqpResult:
    q_rad: np.ndarray  # (dof,)
    loss: float
    accepted: bool
    status: int
    message: str
    nfev: int
    nit: int


class SlsqpSolver:
    """Single-frame SLSQP for one robot (float64 on the CPU, as SciPy works in float64)."""

    def __init__(self, model: RobotModel, loss: LossConfig = LossConfig(), cfg: SlsqpConfig = SlsqpConfig()) -> None:
        self.model = model.to(dtype=torch.float64, device="cpu")
        self.loss_cfg = loss
        self.cfg = cfg
        lo = np.where(np.isfinite(self.model.lower_np), self.model.lower_np, -np.inf)
        hi = np.where(np.isfinite(self.model.upper_np), self.model.upper_np, np.inf)
        self._lo, self._hi = lo, hi
        self._bounds = Bounds(lo, hi, keep_feasible=cfg.keep_feasible)
        z3 = torch.zeros(3, dtype=torch.float64)
        self._target = HumanFrames(z3.clone(), z3.clone(), z3.clone(), torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
        self._q = torch.zeros(self.model.dof, dtype=torch.float64)

    def set_target(self, target: HumanFrames) -> None:
        """Copy one frame (batch shape ``()``) into the preallocated target tensors."""
        if target.batch_shape != torch.Size([]):
            raise ValueError(f"SlsqpSolver solves one frame; got batch shape {tuple(target.batch_shape)}")
        t = self._target
        with torch.no_grad():
            t.p_shoulder_m.copy_(target.p_shoulder_m)
            t.p_elbow_m.copy_(target.p_elbow_m)
            t.p_hand_m.copy_(target.p_hand_m)
            t.quat_hand_xyzw.copy_(target.quat_hand_xyzw)

    def loss_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Loss and gradient at ``x`` against the current target, sanitised as the reference does."""
        q = self._q
        with torch.no_grad():
            q.copy_(torch.from_numpy(np.asarray(x, dtype=np.float64)))
        q.requires_grad_(True)
        f = ocra_loss(self.model, q, self._target, self.loss_cfg).total
        (g,) = torch.autograd.grad(f, q)
        q.requires_grad_(False)
        fv = float(f.detach())
        if not math.isfinite(fv):
            fv = self.cfg.nonfinite_loss
        gn = g.numpy()
        return fv, np.where(np.isfinite(gn), gn, 0.0)

    def terms(self, q_rad: np.ndarray, target: HumanFrames) -> LossTerms:
        with torch.no_grad():
            return ocra_loss(self.model, torch.as_tensor(q_rad, dtype=torch.float64), target.to(torch.float64, "cpu"), self.loss_cfg)

    def solve(self, target: HumanFrames, q0_rad, warm: bool = True, maxiter: int | None = None) -> SlsqpResult:
        """Solve one frame from ``q0_rad`` (clipped into the bounds), the warm or cold budget."""
        self.set_target(target)
        x0 = np.clip(np.asarray(q0_rad, dtype=np.float64), self._lo, self._hi)
        it = maxiter if maxiter is not None else (self.cfg.maxiter_warm if warm else self.cfg.maxiter_cold)
        res = minimize(
            self.loss_and_grad,
            x0,
            jac=True,
            method="SLSQP",
            bounds=self._bounds,
            options={"maxiter": it, "ftol": self.cfg.ftol},
        )
        accepted = bool(res.success) or (self.cfg.accept_iteration_limit and res.status == ITERATION_LIMIT)
        accepted = accepted and bool(np.all(np.isfinite(res.x)))
        return SlsqpResult(
            np.asarray(res.x, dtype=np.float64),
            float(res.fun),
            accepted,
            int(res.status),
            str(res.message),
            int(res.nfev),
            int(res.nit),
        )
