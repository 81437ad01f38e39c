"""SciPy SLSQP on one frame, with the analytic loss gradient: the reference-compatible solver.

Reference behaviour (SPEC section 5): bounds = joint limits with ``keep_feasible``, warm
start, maxiter 50 on a cold solve and 10 warm, ftol 1e-4; a non-finite loss becomes 1e6
and non-finite gradient entries 0; a result is accepted when SLSQP succeeded or stopped
on its iteration limit. Everything per robot and per target is built once.

Speed: the loss and gradient come from the native kernels (``ocra_torch.native``: FK + loss +
analytic gradient in C, ~3 us a call) or, where they cannot be built, ``ocra_torch.scalar_loss``
(the same maths in plain Python floats); both give the tensor path's values to rounding
(``evaluator="torch"`` uses ``ocra_loss`` under autograd instead). SLSQP runs through
``slsqp_driver.slsqp_bounded`` (SciPy's SLSQP kernel with the iterates of ``minimize``,
without its per-call wrappers; ``driver="minimize"`` calls ``minimize``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .. import native
from ..human import HumanFrames
from ..loss import LossConfig, LossTerms
from ..objective import ocra_loss
from ..robot import RobotModel
from ..scalar_loss import ScalarObjective
from .slsqp_driver import slsqp_bounded

ITERATION_LIMIT = 9  # scipy SLSQP exit mode
REFERENCE_FTOL = 1e-4
EXACT_FTOL = 1e-6


@dataclass(frozen=True)
class SlsqpConfig:
    maxiter_cold: int = 50
    maxiter_warm: int = 10
    # None: the reference's 1e-4 on the reference loss; 1e-6 on the exact loss, whose value
    # goes to 0 at a match, so that an absolute 1e-4 stops it millimetres short (docs/loss.md)
    ftol: float | None = None
    keep_feasible: bool = True
    accept_iteration_limit: bool = True
    nonfinite_loss: float = 1e6
    # "auto": native (C) kernels where they build, else "scalar" (plain-Python analytic gradient);
    # "torch": ocra_loss under autograd (the former path)
    evaluator: str = "auto"
    driver: str = "lean"  # "lean" (slsqp_driver, SciPy's kernel) | "minimize" (scipy.optimize.minimize)

    def ftol_for(self, loss_kind: str) -> float:
        """The ``ftol`` a solve of this loss kind uses (``ftol=None``: by the kind)."""
        if self.ftol is not None:
            return self.ftol
        return REFERENCE_FTOL if loss_kind == "reference" else EXACT_FTOL

    def __post_init__(self) -> None:
        if self.evaluator not in ("auto", "native", "scalar", "torch"):
            raise ValueError(f"evaluator must be 'auto', 'native', 'scalar' or 'torch', got {self.evaluator!r}")
        if self.driver not in ("lean", "minimize"):
            raise ValueError(f"driver must be 'lean' or 'minimize', got {self.driver!r}")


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
        self.ftol = cfg.ftol_for(loss.kind)
        lo = np.where(np.isfinite(self.model.lower_np), self.model.lower_np, -np.inf)
        hi = np.where(np.isfinite(self.model.upper_np), self.model.upper_np, np.inf)
        self._lo, self._hi = lo, hi
        ev = cfg.evaluator
        if ev == "auto":
            ev = "native" if native.available() else "scalar"
        self.evaluator = ev
        self._objective = native.NativeObjective(self.model, loss).single() if ev == "native" else ScalarObjective(self.model, loss)
        z3 = torch.zeros(3, dtype=torch.float64)
        self._target = HumanFrames(z3.clone(), z3.clone(), z3.clone(), torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
        self._q = torch.zeros(self.model.dof, dtype=torch.float64)

    def set_target(self, target: HumanFrames) -> None:
        """Copy one frame (batch shape ``()``) into the preallocated target tensors."""
        if target.batch_shape != torch.Size([]):
            raise ValueError(f"SlsqpSolver solves one frame; got batch shape {tuple(target.batch_shape)}")
        fields = (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
        self._objective.set_target(*(a.tolist() for a in fields))
        if self.evaluator == "torch":
            with torch.no_grad():
                for mine, theirs in zip((self._target.p_shoulder_m, self._target.p_elbow_m, self._target.p_hand_m, self._target.quat_hand_xyzw), fields):
                    mine.copy_(theirs)

    def loss_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Loss and gradient at ``x`` against the current target, sanitised as the reference does."""
        if self.evaluator == "torch":
            fv, gn = self._torch_loss_and_grad(x)
        else:
            fv, gn = self._objective.loss_and_grad(x)
        if not math.isfinite(fv):
            fv = self.cfg.nonfinite_loss
        return fv, np.where(np.isfinite(gn), gn, 0.0)

    def _torch_loss_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        q = self._q
        with torch.no_grad():
            q.copy_(torch.from_numpy(np.asarray(x, dtype=np.float64)))
        q.requires_grad_(True)
        f = ocra_loss(self.model, q, self._target, self.loss_cfg).total
        (g,) = torch.autograd.grad(f, q)
        q.requires_grad_(False)
        return float(f.detach()), g.numpy()

    def terms(self, q_rad: np.ndarray, target: HumanFrames) -> LossTerms:
        with torch.no_grad():
            return ocra_loss(self.model, torch.as_tensor(q_rad, dtype=torch.float64), target.to(torch.float64, "cpu"), self.loss_cfg)

    def solve(self, target: HumanFrames, q0_rad, warm: bool = True, maxiter: int | None = None) -> SlsqpResult:
        """Solve one frame from ``q0_rad`` (clipped into the bounds), the warm or cold budget."""
        self.set_target(target)
        x0 = np.clip(np.asarray(q0_rad, dtype=np.float64), self._lo, self._hi)
        it = maxiter if maxiter is not None else (self.cfg.maxiter_warm if warm else self.cfg.maxiter_cold)
        # self.loss_and_grad is looked up here, per call (tests replace it on an instance).
        res = slsqp_bounded(self.loss_and_grad, x0, self._lo, self._hi, it, self.ftol, lean=self.cfg.driver == "lean")
        accepted = res.success or (self.cfg.accept_iteration_limit and res.status == ITERATION_LIMIT)
        accepted = accepted and bool(np.all(np.isfinite(res.x)))
        return SlsqpResult(res.x, res.fun, accepted, res.status, res.message, res.nfev, res.nit)
