"""One iteration of the batched L-BFGS of ``ocra_torch.solvers.lbfgs``, as a pure tensor function.

``LbfgsStep(...)(state, targets) -> state`` has no Python control flow that depends on data and no
host synchronisation, so the whole iteration (two-loop recursion, trial point, fused loss +
gradient, Armijo test, history update) can be compiled by ``torch.compile`` into a few fused
kernels, and captured in a CUDA graph on a GPU. The curvature history is ordered newest first
and shifted by one slot per iteration (instead of a ring buffer with a moving pointer), so
every iteration is the same computation.

Per problem (``N`` = frames x starts rows): ``z`` the variables (sine reparametrisation of the
joint limits, or the joints themselves in ``project`` mode), ``f``/``g`` loss and gradient at
``z``, ``S``/``Y``/``rho`` the history ``(M, N, n)`` / ``(M, N)`` (empty slots have ``rho = 0``),
``gamma`` the initial inverse-Hessian scale, ``alpha`` the step length, ``active`` still iterating.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ..fused import loss_and_grad
from ..loss import LossConfig
from ..robot import RobotModel


class LbfgsState(NamedTuple):
    z: torch.Tensor  # (N, n)
    f: torch.Tensor  # (N,)
    g: torch.Tensor  # (N, n)
    S: torch.Tensor  # (M, N, n), newest first
    Y: torch.Tensor  # (M, N, n)
    rho: torch.Tensor  # (M, N)
    gamma: torch.Tensor  # (N,)
    alpha: torch.Tensor  # (N,)
    active: torch.Tensor  # (N,) bool


# Starts on a joint limit are moved this fraction of the half range inside it (Reparam.z).
# Measured with the warm L-BFGS (30 iterations) on a 300-frame stream that holds joints on
# their limits (rx200 / panda): without it the EE ends 167 / 452 mm off (median), joints frozen
# on the limits; with 1e-2, 0.010 / 0.13 mm (p95 0.11 / 0.73 mm). 1e-3 still froze joints
# leaving a limit (rx200 shoulder: 14 mm off after 100 iterations, 0.1 rad from its limit).
START_MARGIN = 1e-2


class Reparam:
    """q = c + r sin(z) on bounded joints, q = z on continuous ones (or q = z everywhere)."""

    def __init__(self, model: RobotModel, sine: bool = True) -> None:
        b = model.bounded if sine else torch.zeros_like(model.bounded)
        self.bounded = b
        self.c = torch.where(b, (model.lower + model.upper) / 2, torch.zeros_like(model.lower))
        self.r = torch.where(b, (model.upper - model.lower) / 2, torch.ones_like(model.lower))

    def q(self, z: torch.Tensor) -> torch.Tensor:
        return torch.where(self.bounded, self.c + self.r * torch.sin(z), z)

    def grad_z(self, g_q: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``dL/dz`` from ``dL/dq`` (the chain rule in the order autograd applies it)."""
        return torch.where(self.bounded, (g_q * self.r) * torch.cos(z), g_q)

    def z(self, q: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """``z`` of ``q``; ``margin`` (a fraction of the half range) moves a ``q`` on a limit that
        far inside it. A start exactly on a limit sits on the flat top of the sine, where
        ``dq/dz = 0``: that joint would never move off the limit (``START_MARGIN``)."""
        one = 1.0 - margin
        u = ((q - self.c) / torch.where(self.r > 0, self.r, torch.ones_like(self.r))).clamp(-one, one)
        return torch.where(self.bounded, torch.asin(u), q)


class LbfgsStep:
    """The iteration for one robot, loss and solver setting; call with a state and flat targets."""

    def __init__(self, model: RobotModel, loss: LossConfig, cfg, project: bool) -> None:
        self.model, self.loss, self.cfg, self.project = model, loss, cfg, project
        self.rp = Reparam(model, sine=not project)
        self.lo = torch.where(model.bounded, model.lower, torch.full_like(model.lower, -math.inf))
        self.hi = torch.where(model.bounded, model.upper, torch.full_like(model.upper, math.inf))

    def evaluate(self, z: torch.Tensor, tg: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """Loss ``(N,)`` and gradient with respect to ``z`` ``(N, n)``."""
        terms, g_q = loss_and_grad(self.model, self.rp.q(z), tg, self.loss)
        return terms.total, self.rp.grad_z(g_q, z)

    def initial_gamma(self, f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        # Before any curvature pair: the step 2 f / |g|^2 along -g (exact for a quadratic
        # whose minimum is 0, which an exact match is), at most ``initial_step`` long.
        gg = (g * g).sum(-1).clamp(min=1e-300)
        return torch.minimum(2 * f.clamp(min=0) / gg, self.cfg.initial_step / gg.sqrt())

    def __call__(self, st: LbfgsState, tg: tuple[torch.Tensor, ...]) -> LbfgsState:
        cfg = self.cfg
        z, f, g, S, Y, rho, gamma, alpha, active = st
        M = S.shape[0]
        if self.project:
            # Variables on a bound whose gradient points outward are held (active set).
            held = ((z <= self.lo) & (g > 0)) | ((z >= self.hi) & (g < 0))
            gf = torch.where(held, 0.0, g)
        else:
            gf = g
        # Two-loop recursion, newest pair first; empty slots have rho = 0 and do nothing.
        qv = gf
        a = []
        for k in range(M):
            ai = rho[k] * (S[k] * qv).sum(-1)
            qv = qv - ai[:, None] * Y[k]
            a.append(ai)
        r = gamma[:, None] * qv
        for k in reversed(range(M)):
            bi = rho[k] * (Y[k] * r).sum(-1)
            r = r + S[k] * (a[k] - bi)[:, None]
        d = -r
        if self.project:
            d = torch.where(held, 0.0, d)
        gd = (gf * d).sum(-1)
        not_descent = ~(gd < 0)
        d = torch.where(not_descent[:, None], -gamma[:, None] * gf, d)

        z_t = z + alpha[:, None] * d
        if self.project:
            z_t = torch.maximum(torch.minimum(z_t, self.hi), self.lo)
        gd = (g * (z_t - z)).sum(-1) / alpha
        f_t, g_t = self.evaluate(z_t, tg)
        accept = active & torch.isfinite(f_t) & torch.isfinite(g_t).all(-1) & (f_t <= f + cfg.c1 * alpha * gd)

        s = z_t - z
        y = g_t - g
        sy = (s * y).sum(-1)
        pair = accept & (sy > 1e-16 * (s * s).sum(-1).sqrt() * (y * y).sum(-1).sqrt())
        S = torch.cat([torch.where(pair[:, None], s, 0.0)[None], S[:-1]])
        Y = torch.cat([torch.where(pair[:, None], y, 0.0)[None], Y[:-1]])
        rho_new = torch.where(pair, 1.0 / torch.where(pair, sy, torch.ones_like(sy)), 0.0)
        rho = torch.cat([rho_new[None], rho[:-1]])
        yy = (y * y).sum(-1)
        gamma = torch.where(pair, sy / torch.where(pair, yy, torch.ones_like(yy)), gamma)

        small_gain = accept & ((f - f_t) <= cfg.ftol_rel * f.abs() + cfg.ftol_abs)
        z = torch.where(accept[:, None], z_t, z)
        f = torch.where(accept, f_t, f)
        g = torch.where(accept[:, None], g_t, g)
        alpha = torch.where(accept, torch.ones_like(alpha), alpha * cfg.backtrack)
        # A problem whose step has collapsed restarts from steepest descent without history;
        # if even steepest descent cannot make progress, it is at a (numerical) minimum.
        stuck = alpha < 1e-10
        at_floor = stuck & ~(rho != 0).any(0)
        rho = torch.where(stuck[None], 0.0, rho)
        gamma = torch.where(stuck, self.initial_gamma(f, g), gamma)
        alpha = torch.where(stuck, torch.ones_like(alpha), alpha)
        active = active & ~small_gain & ~at_floor & ~(g.abs().amax(-1) < cfg.gtol) & ~(f <= cfg.ftol_abs)
        return LbfgsState(z, f, g, S, Y, rho, gamma, alpha, active)


class EagerEngine:
    """``lbfgs_multistart``'s loop on :class:`LbfgsStep` (problems as rows; optionally compiled as is)."""

    def __init__(self, model: RobotModel, loss: LossConfig, cfg, tg: tuple[torch.Tensor, ...], run=None) -> None:
        self.step_fn = LbfgsStep(model, loss, cfg, cfg.bounds == "project")
        self.run = run or self.step_fn
        self.tg = tg
        self.history = cfg.history

    def start(self, z: torch.Tensor) -> LbfgsState:
        s = self.step_fn
        f, g = s.evaluate(z, self.tg)
        M, (N, n) = self.history, z.shape
        kw = dict(dtype=z.dtype, device=z.device)
        return LbfgsState(
            z, f, g, torch.zeros(M, N, n, **kw), torch.zeros(M, N, n, **kw), torch.zeros(M, N, **kw),
            s.initial_gamma(f, g), torch.ones(N, **kw), torch.isfinite(f),
        )  # fmt: skip

    def step(self, st: LbfgsState) -> LbfgsState:
        return self.run(st, self.tg)

    def active(self, st: LbfgsState) -> torch.Tensor:
        return st.active

    def f(self, st: LbfgsState) -> torch.Tensor:
        return st.f

    def z_rows(self, st: LbfgsState) -> torch.Tensor:
        return st.z

    def restart(self, st: LbfgsState, redo: torch.Tensor, z_new: torch.Tensor) -> LbfgsState:
        s = self.step_fn
        f_new, g_new = s.evaluate(z_new, self.tg)
        z = torch.where(redo[:, None], z_new, st.z)
        f = torch.where(redo, f_new, st.f)
        g = torch.where(redo[:, None], g_new, st.g)
        return LbfgsState(
            z, f, g, st.S, st.Y, torch.where(redo[None], 0.0, st.rho),
            torch.where(redo, s.initial_gamma(f, g), st.gamma),
            torch.where(redo, torch.ones_like(st.alpha), st.alpha),
            st.active | (redo & torch.isfinite(f)),
        )  # fmt: skip
