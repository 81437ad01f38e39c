"""The batched multi-start L-BFGS of ``lbfgs`` with its hot loop compiled in structure-of-arrays form.

Same algorithm, iteration for iteration, as ``lbfgs_step.LbfgsStep`` (two-loop recursion over a
newest-first history, Armijo test, steepest-descent reset of collapsed steps, convergence
flags), but laid out for ``torch.compile``: every per-problem quantity is stored transposed,
``(n, N)`` / ``(M, n, N)``, so that each iteration is three compiled functions whose every
operation is elementwise over the ``N`` problems,

- ``propose``: the two-loop recursion and the trial point ``z + alpha d``,
- ``evaluate``: ``ocra_torch.soa`` FK + loss + analytic gradient at the trial point (through
  the sine reparametrisation of the joint limits), one fused loop over the batch,
- ``accept``: the Armijo test and the history, step and convergence updates.

The robot, loss and solver constants are folded into the compiled code, so each
(robot, loss, settings, dtype, device) compiles once per process, and the inductor cache on
disk makes later processes start in seconds. Batch sizes 0 and 1 are padded to 2 (dynamic
shapes specialise on them). ``lbfgs_multistart`` uses this path for ``compile="on"`` (and
``"auto"`` on large batches) with the default ``bounds="sine"``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..compiled import compiled_step
from ..loss import LossConfig
from ..robot import RobotModel
from ..soa import SoaObjective


class SoaState(NamedTuple):
    z: torch.Tensor  # (n, N)
    f: torch.Tensor  # (N,)
    g: torch.Tensor  # (n, N)
    S: torch.Tensor  # (M, n, N), newest first
    Y: torch.Tensor  # (M, n, N)
    rho: torch.Tensor  # (M, N)
    gamma: torch.Tensor  # (N,)
    alpha: torch.Tensor  # (N,)
    active: torch.Tensor  # (N,) bool


class _Evaluate:
    """``(z (n, N), targets (13, N)) -> (L (N,), dL/dz (n, N))`` through ``q = c + r sin z``."""

    def __init__(self, model: RobotModel, loss: LossConfig) -> None:
        self.obj = SoaObjective(model, loss)
        b = model.bounded.tolist()
        lo, hi = model.lower_np.tolist(), model.upper_np.tolist()
        self.bounded = b
        self.c = [(lo[j] + hi[j]) / 2 if b[j] else 0.0 for j in range(model.dof)]
        self.r = [(hi[j] - lo[j]) / 2 if b[j] else 1.0 for j in range(model.dof)]

    def __call__(self, z: torch.Tensor, tgt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        zs = z.unbind(0)
        q = [self.c[j] + self.r[j] * torch.sin(zj) if self.bounded[j] else zj for j, zj in enumerate(zs)]
        f, gq = self.obj.loss_and_grad(q, list(tgt.unbind(0)))
        gz = [(gq[j] * self.r[j]) * torch.cos(zs[j]) if self.bounded[j] else gq[j] for j in range(len(zs))]
        return f, torch.stack(gz)


def _initial_gamma(f: torch.Tensor, g: torch.Tensor, initial_step: float) -> torch.Tensor:
    gg = (g * g).sum(0).clamp(min=1e-300)
    return torch.minimum(2 * f.clamp(min=0) / gg, initial_step / gg.sqrt())


class _Propose:
    def __call__(self, st: SoaState) -> tuple[torch.Tensor, torch.Tensor]:
        z, f, g, S, Y, rho, gamma, alpha, active = st
        M = S.shape[0]
        qv = g
        a = []
        for k in range(M):
            ai = rho[k] * (S[k] * qv).sum(0)
            qv = qv - ai * Y[k]
            a.append(ai)
        r = gamma * qv
        for k in reversed(range(M)):
            bi = rho[k] * (Y[k] * r).sum(0)
            r = r + S[k] * (a[k] - bi)
        d = -r
        not_descent = ~((g * d).sum(0) < 0)
        d = torch.where(not_descent, -gamma * g, d)
        z_t = z + alpha * d
        gd = (g * (z_t - z)).sum(0) / alpha
        return z_t, gd


class _Accept:
    def __init__(self, cfg) -> None:
        self.c1, self.backtrack = cfg.c1, cfg.backtrack
        self.ftol_rel, self.ftol_abs, self.gtol, self.initial_step = cfg.ftol_rel, cfg.ftol_abs, cfg.gtol, cfg.initial_step

    def __call__(self, st: SoaState, z_t, gd, f_t, g_t) -> SoaState:
        z, f, g, S, Y, rho, gamma, alpha, active = st
        accept = active & torch.isfinite(f_t) & torch.isfinite(g_t).all(0) & (f_t <= f + self.c1 * alpha * gd)
        s = z_t - z
        y = g_t - g
        sy = (s * y).sum(0)
        pair = accept & (sy > 1e-16 * (s * s).sum(0).sqrt() * (y * y).sum(0).sqrt())
        S = torch.cat([torch.where(pair, s, 0.0)[None], S[:-1]])
        Y = torch.cat([torch.where(pair, y, 0.0)[None], Y[:-1]])
        rho_new = torch.where(pair, 1.0 / torch.where(pair, sy, torch.ones_like(sy)), 0.0)
        rho = torch.cat([rho_new[None], rho[:-1]])
        yy = (y * y).sum(0)
        gamma = torch.where(pair, sy / torch.where(pair, yy, torch.ones_like(yy)), gamma)
        small_gain = accept & ((f - f_t) <= self.ftol_rel * f.abs() + self.ftol_abs)
        z = torch.where(accept, z_t, z)
        f = torch.where(accept, f_t, f)
        g = torch.where(accept, g_t, g)
        alpha = torch.where(accept, torch.ones_like(alpha), alpha * self.backtrack)
        stuck = alpha < 1e-10
        at_floor = stuck & ~(rho != 0).any(0)
        rho = torch.where(stuck, 0.0, rho)
        gamma = torch.where(stuck, _initial_gamma(f, g, self.initial_step), gamma)
        alpha = torch.where(stuck, torch.ones_like(alpha), alpha)
        active = active & ~small_gain & ~at_floor & ~(g.abs().amax(0) < self.gtol) & ~(f <= self.ftol_abs)
        return SoaState(z, f, g, S, Y, rho, gamma, alpha, active)


class SoaLbfgs:
    """The compiled iteration for one robot, loss and L-BFGS setting (shared through ``compiled_step``)."""

    def __init__(self, model: RobotModel, loss: LossConfig, cfg, compile: bool = True) -> None:
        owner = model.chain
        key = (loss, model.dtype, str(model.device))
        self.evaluate = compiled_step(owner, ("soa_eval",) + key, lambda: _Evaluate(model, loss), compile)
        self.propose = compiled_step(owner, ("soa_propose",), _Propose, compile)
        acc_key = ("soa_accept", cfg.c1, cfg.backtrack, cfg.ftol_rel, cfg.ftol_abs, cfg.gtol, cfg.initial_step)
        self.accept = compiled_step(owner, acc_key, lambda: _Accept(cfg), compile)
        self.initial_step = cfg.initial_step

    def init_state(self, z: torch.Tensor, f: torch.Tensor, g: torch.Tensor, history: int) -> SoaState:
        n, N = z.shape
        kw = dict(dtype=z.dtype, device=z.device)
        return SoaState(
            z, f, g, torch.zeros(history, n, N, **kw), torch.zeros(history, n, N, **kw), torch.zeros(history, N, **kw),
            _initial_gamma(f, g, self.initial_step), torch.ones(N, **kw), torch.isfinite(f),
        )  # fmt: skip

    def step(self, st: SoaState, tgt: torch.Tensor) -> SoaState:
        z_t, gd = self.propose(st)
        f_t, g_t = self.evaluate(z_t, tgt)
        return self.accept(st, z_t, gd, f_t, g_t)


def targets_soa(tg: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """Flat targets ``(N, 3) x3, (N, 4)`` -> ``(13, N)``."""
    return torch.cat(tg, dim=-1).T.contiguous()


def pad_to(x: torch.Tensor, n: int, dim: int = -1) -> torch.Tensor:
    """Repeat the last entry along ``dim`` up to size ``n`` (keeps batch sizes away from 0 and 1)."""
    have = x.shape[dim]
    if have >= n:
        return x
    idx = torch.cat([torch.arange(have, device=x.device), torch.full((n - have,), max(have - 1, 0), device=x.device)])
    return x.index_select(dim, idx)


MIN_BATCH = 2


class SoaEngine:
    """``lbfgs_multistart``'s loop on the compiled structure-of-arrays iteration (rows <-> columns)."""

    def __init__(self, model: RobotModel, loss: LossConfig, cfg, tg: tuple[torch.Tensor, ...], compile: bool = True) -> None:
        self.solver = SoaLbfgs(model, loss, cfg, compile)
        self.N = tg[0].shape[0]
        self.Np = max(self.N, MIN_BATCH)
        self.tgt = pad_to(targets_soa(tg), self.Np)
        self.history = cfg.history

    def _cols(self, z_rows: torch.Tensor) -> torch.Tensor:
        return pad_to(z_rows.T.contiguous(), self.Np)

    def start(self, z_rows: torch.Tensor) -> SoaState:
        z = self._cols(z_rows)
        f, g = self.solver.evaluate(z, self.tgt)
        return self.solver.init_state(z, f, g, self.history)

    def step(self, st: SoaState) -> SoaState:
        return self.solver.step(st, self.tgt)

    def active(self, st: SoaState) -> torch.Tensor:
        return st.active[: self.N]

    def f(self, st: SoaState) -> torch.Tensor:
        return st.f[: self.N]

    def z_rows(self, st: SoaState) -> torch.Tensor:
        return st.z[:, : self.N].T

    def restart(self, st: SoaState, redo: torch.Tensor, z_new_rows: torch.Tensor) -> SoaState:
        redo = pad_to(redo, self.Np) & (torch.arange(self.Np, device=redo.device) < self.N)
        z_new = self._cols(z_new_rows)
        f_new, g_new = self.solver.evaluate(z_new, self.tgt)
        z = torch.where(redo, z_new, st.z)
        f = torch.where(redo, f_new, st.f)
        g = torch.where(redo, g_new, st.g)
        return SoaState(
            z, f, g, st.S, st.Y, torch.where(redo, 0.0, st.rho),
            torch.where(redo, _initial_gamma(f, g, self.solver.initial_step), st.gamma),
            torch.where(redo, torch.ones_like(st.alpha), st.alpha),
            st.active | (redo & torch.isfinite(f)),
        )  # fmt: skip
