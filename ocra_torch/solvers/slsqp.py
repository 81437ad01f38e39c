"""SciPy SLSQP on one frame, with the exact loss gradient: the reference-compatible solver.

Reference behaviour (SPEC section 5): ``scipy.optimize.minimize(method="SLSQP", jac=True)``,
bounds = joint limits with ``keep_feasible``, warm start, maxiter 50 on a cold solve and 10
warm, ftol 1e-4; a non-finite loss becomes 1e6 and non-finite gradient entries 0; a result is
accepted when SLSQP succeeded or stopped on its iteration limit. This module makes the same
``minimize`` call (public API only); everything per robot and per target is built once.

The loss and gradient come from the native kernel's one-configuration evaluator
(``ocra_torch.native``: FK + loss + gradient in C, a few us a call) or, where it cannot be
built (or with ``evaluator="torch"``), from the torch definition
``ocra_torch.loss.objective.loss_and_grad`` (autograd).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import Bounds, minimize

from .. import native
from ..targets.human import PACKED_SIZE, PACKED_SLICES, HumanFrames
from ..loss.terms import LossConfig, LossTerms
from ..loss.objective import loss_and_grad as torch_loss_and_grad
from ..loss.objective import ocra_loss
from ..model.robot import RobotModel

ITERATION_LIMIT = 9  # scipy SLSQP exit mode
REFERENCE_FTOL = 1e-4
EXACT_FTOL = 1e-6
EVALUATORS = ("auto", "native", "torch")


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
    # "auto": the native (C) kernel where it builds, else "torch" (objective.loss_and_grad, autograd)
    evaluator: str = "auto"

    def ftol_for(self, loss_kind: str) -> float:
        """The ``ftol`` a solve of this loss kind uses (``ftol=None``: by the kind)."""
        if self.ftol is not None:
            return self.ftol
        return REFERENCE_FTOL if loss_kind == "reference" else EXACT_FTOL

    def __post_init__(self) -> None:
        if self.evaluator not in EVALUATORS:
            raise ValueError(f"evaluator must be one of {EVALUATORS}, got {self.evaluator!r}")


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
        # Built once: minimize takes a Bounds object as it is; the options per budget are reused.
        self._bounds = Bounds(lo, hi, keep_feasible=cfg.keep_feasible)
        self._options: dict[int, dict] = {}
        ev = cfg.evaluator
        if ev == "auto":
            ev = "native" if native.available() else "torch"
        self.evaluator = ev
        self._native = native.objective_for(self.model, loss).single() if ev == "native" else None
        # torch evaluator: the target as flat (1, 3) x 3 and (1, 4) views of one packed (1, 13) buffer
        self._target_buf = torch.zeros(1, PACKED_SIZE, dtype=torch.float64)
        self._target_buf[0, PACKED_SLICES["quat_hand_xyzw"].stop - 1] = 1.0  # w: a unit quaternion
        self._flat_target = tuple(self._target_buf[:, sl] for sl in PACKED_SLICES.values())

    def set_target(self, target: HumanFrames) -> None:
        """Make one frame (batch shape ``()``) the target of later ``loss_and_grad`` calls."""
        if target.batch_shape != torch.Size([]):
            raise ValueError(f"SlsqpSolver solves one frame; got batch shape {tuple(target.batch_shape)}")
        if self._native is not None:
            self._native.set_packed_target(target.packed())
        else:
            fields = (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
            with torch.no_grad():  # a target that requires a gradient must not make the buffer part of a graph
                for mine, theirs in zip(self._flat_target, fields):
                    mine[0].copy_(theirs)

    def loss_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Loss and gradient ``(dof,)`` at ``x`` ``(dof,)`` rad against the current target,
        sanitised as the reference does."""
        if self._native is not None:
            fv, gn = self._native.loss_and_grad(x)
        else:
            q = torch.from_numpy(np.asarray(x, dtype=np.float64)).reshape(1, -1)
            terms, g = torch_loss_and_grad(self.model, q, self._flat_target, self.loss_cfg)
            fv, gn = float(terms.total[0]), g[0].numpy()
        if not math.isfinite(fv):
            fv = self.cfg.nonfinite_loss
        if not math.isfinite(gn.sum()):  # a non-finite entry makes the sum non-finite (an overflow only costs the check)
            gn = np.where(np.isfinite(gn), gn, 0.0)
        return fv, gn

    def terms(self, q_rad: np.ndarray, target: HumanFrames) -> LossTerms:
        with torch.no_grad():
            return ocra_loss(self.model, torch.as_tensor(q_rad, dtype=torch.float64), target.to(torch.float64, "cpu"), self.loss_cfg)

    def _options_for(self, maxiter: int) -> dict:
        opts = self._options.get(maxiter)
        if opts is None:
            opts = self._options[maxiter] = {"maxiter": maxiter, "ftol": self.ftol}
        return opts

    def solve(self, target: HumanFrames, q0_rad, warm: bool = True, maxiter: int | None = None) -> SlsqpResult:
        """Solve one frame from ``q0_rad`` (clipped into the bounds), the warm or cold budget."""
        self.set_target(target)
        x0 = np.clip(np.asarray(q0_rad, dtype=np.float64), self._lo, self._hi)
        it = maxiter if maxiter is not None else (self.cfg.maxiter_warm if warm else self.cfg.maxiter_cold)
        # self.loss_and_grad is looked up here, per call (tests replace it on an instance).
        res = minimize(self.loss_and_grad, x0, jac=True, method="SLSQP", bounds=self._bounds, options=self._options_for(it))
        x = np.asarray(res.x, dtype=np.float64)
        status = int(res.status)
        accepted = bool(res.success) or (self.cfg.accept_iteration_limit and status == ITERATION_LIMIT)
        accepted = accepted and bool(np.all(np.isfinite(x)))
        return SlsqpResult(x, float(res.fun), accepted, status, str(res.message), int(res.nfev), int(res.nit))
