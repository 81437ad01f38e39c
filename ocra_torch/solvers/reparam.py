"""The solvers' variables: joint limits by the sine reparametrisation ``q = c + r sin(z)``.

A joint with limits ``[lo, hi]`` is ``q = c + r sin(z)``, ``c = (lo + hi) / 2``, ``r = (hi - lo) / 2``;
a continuous joint is ``q = z``. Every ``z`` maps into the limits, so a problem in ``z`` is
unconstrained and smooth, and L-BFGS's curvature pairs stay valid. The torch definition, used
by the multi-start and the warm solve (the C kernels, which iterate in the same variables, also
for the sweeps and the branch tracks, get ``c`` and ``r`` with the robot). :func:`ocra_evaluate`
is the OCRA objective in these variables, in the ``evaluate(z) -> (f, g)`` form of
:class:`~.lbfgs_step.LbfgsStep`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..loss.terms import LossConfig
from ..loss.objective import loss_and_grad
from ..model.robot import RobotModel

# Starts on a joint limit are moved this fraction of the half range inside it (Reparam.z).
# Measured with the warm L-BFGS (30 iterations) on a 300-frame stream that holds joints on
# their limits (rx200 / panda): without it the EE ends 167 / 452 mm off (median), joints frozen
# on the limits; with 1e-2, 0.010 / 0.13 mm (p95 0.11 / 0.73 mm). 1e-3 still froze joints
# leaving a limit (rx200 shoulder: 14 mm off after 100 iterations, 0.1 rad from its limit).
START_MARGIN = 1e-2


class Reparam:
    """``q = c + r sin(z)`` on the bounded joints of ``model``, ``q = z`` on continuous ones.

    ``q``, ``grad_z`` and ``z`` take ``(..., dof)`` torch tensors on the model's device, or
    float64 numpy arrays (the native paths, where a torch call would cost more than the maths)."""

    def __init__(self, model: RobotModel) -> None:
        b = model.bounded
        self.bounded = b
        self.c = torch.where(b, (model.lower + model.upper) / 2, torch.zeros_like(model.lower))
        self.r = torch.where(b, (model.upper - model.lower) / 2, torch.ones_like(model.lower))
        # z of q divides by r: a joint with lower == upper has r = 0 (and stays at c)
        self._r_div = torch.where(self.r > 0, self.r, torch.ones_like(self.r))
        as_np = lambda a: a.detach().cpu().numpy()  # noqa: E731
        self._np = (as_np(b).astype(bool), as_np(self.c).astype(np.float64), as_np(self.r).astype(np.float64),
                    as_np(self._r_div).astype(np.float64))  # fmt: skip

    def _lib(self, x):
        """``(where, sin, cos, asin, clip, bounded, c, r, r_div)`` for the array type of ``x``."""
        if isinstance(x, np.ndarray):
            return (np.where, np.sin, np.cos, np.arcsin, _np_clip, *self._np)
        return (torch.where, torch.sin, torch.cos, torch.asin, torch.clamp, self.bounded, self.c, self.r, self._r_div)

    def q(self, z):
        """Joints (rad or m) of the variables ``z``."""
        where, sin, _, _, _, b, c, r, _ = self._lib(z)
        return where(b, c + r * sin(z), z)

    def grad_z(self, g_q, z):
        """``dL/dz`` from ``dL/dq`` at ``z`` (the chain rule in the order autograd applies it)."""
        where, _, cos, _, _, b, _, r, _ = self._lib(z)
        return where(b, (g_q * r) * cos(z), g_q)

    def z(self, q, margin: float = 0.0):
        """``z`` of ``q`` (clipped into the limits); ``margin`` (a fraction of the half range)
        moves a ``q`` on a limit that far inside it. A start exactly on a limit sits on the flat
        top of the sine, where ``dq/dz = 0``: that joint would never move off it (``START_MARGIN``)."""
        where, _, _, asin, clip, b, c, _, r_div = self._lib(q)
        one = 1.0 - margin
        return where(b, asin(clip((q - c) / r_div, -one, one)), q)


def _np_clip(x, lo, hi):
    # two ufuncs: np.clip's Python wrapper costs more than the maths on a live frame's few joints
    return np.minimum(np.maximum(x, lo), hi)


def ocra_evaluate(
    model: RobotModel, loss: LossConfig, tg: tuple[torch.Tensor, ...], rp: Reparam | None = None
) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    """``evaluate(z (N, dof)) -> (L (N,), dL/dz (N, dof))``: the OCRA loss of ``q = rp.q(z)`` against
    flat targets ``tg`` (``objective.flat_targets``, N rows), its gradient by autograd."""
    rp = rp or Reparam(model)

    def evaluate(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        terms, g_q = loss_and_grad(model, rp.q(z), tg, loss)
        return terms.total, rp.grad_z(g_q, z)

    return evaluate
