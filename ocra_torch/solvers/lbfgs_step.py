"""The torch L-BFGS: N independent problems as rows, one masked, sync-free iteration at a time.

``LbfgsStep(evaluate, cfg)`` minimises ``evaluate(z (N, n)) -> (f (N,), g (N, n))`` row by row
(row i's value and gradient may depend only on row i of ``z``). One evaluation per iteration:
the trial step ``z + alpha d`` (``d`` from the two-loop recursion) is accepted when it meets the
Armijo condition and is finite, else ``alpha`` shrinks by ``cfg.backtrack`` (a backtracking line
search spread over iterations). Every update is a masked tensor operation, so an iteration has
no data-dependent Python control flow and no host synchronisation (on a GPU the loop runs
without a sync). The curvature history is newest first and shifted by one slot per iteration
(no ring-buffer pointer), so every iteration is the same computation.

The OCRA problem is one such ``evaluate`` (``reparam.ocra_evaluate``). The native C kernels run the same iteration
(``ocra_torch.native``), tested iterate for iterate against this one.

State per row: ``z`` the variables, ``f``/``g`` value and gradient at ``z``, ``S``/``Y``/``rho``
the history ``(M, N, n)`` / ``(M, N)`` (empty slots have ``rho = 0``), ``gamma`` the initial
inverse-Hessian scale, ``alpha`` the step length, ``active`` still iterating.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch

Evaluate = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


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


class LbfgsStep:
    """The iteration for one objective and setting.

    ``cfg`` needs ``history``, ``c1``, ``backtrack``, ``initial_step``, ``ftol_rel``, ``ftol_abs``
    and ``gtol`` (an ``LbfgsConfig``). ``f_min``: a lower bound of every row's objective (0 for
    the OCRA loss, reached at an exact match; ``None`` when none is known). A row stops when
    ``max |g| < gtol``, ``f <= f_min + ftol_abs``, an accepted step gains less than
    ``ftol_rel |f| + ftol_abs``, or even steepest descent cannot make progress.
    """

    def __init__(self, evaluate: Evaluate, cfg, f_min: float | None = 0.0) -> None:
        self.evaluate, self.cfg, self.f_min = evaluate, cfg, f_min

    def initial_gamma(self, f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        # Before any curvature pair: the step 2 (f - f_min) / |g|^2 along -g (exact for a
        # quadratic whose minimum is f_min, as at an exact match), at most ``initial_step`` long.
        gg = (g * g).sum(-1).clamp(min=1e-300)
        longest = self.cfg.initial_step / gg.sqrt()
        if self.f_min is None:
            return longest.expand_as(f)
        gap = f - self.f_min
        return torch.where(gap > 0, torch.minimum(2 * gap / gg, longest), longest)

    def start(self, z: torch.Tensor) -> LbfgsState:
        """The state at ``z`` ``(N, n)``: one evaluation, empty history; rows with a non-finite
        value start inactive."""
        f, g = self.evaluate(z)
        M, (N, n) = self.cfg.history, z.shape
        kw = dict(dtype=z.dtype, device=z.device)
        return LbfgsState(
            z, f, g, torch.zeros(M, N, n, **kw), torch.zeros(M, N, n, **kw), torch.zeros(M, N, **kw),
            self.initial_gamma(f, g), torch.ones(N, **kw), torch.isfinite(f),
        )  # fmt: skip

    def restart(self, st: LbfgsState, redo: torch.Tensor, z_new: torch.Tensor) -> LbfgsState:
        """Rows ``redo`` ``(N,)`` start afresh from ``z_new`` ``(N, n)`` (history dropped); the
        others are unchanged. ``z_new`` is evaluated on every row (no data-dependent shapes)."""
        f_new, g_new = self.evaluate(z_new)
        z = torch.where(redo[:, None], z_new, st.z)
        f = torch.where(redo, f_new, st.f)
        g = torch.where(redo[:, None], g_new, st.g)
        return LbfgsState(
            z, f, g, st.S, st.Y, torch.where(redo[None], 0.0, st.rho),
            torch.where(redo, self.initial_gamma(f, g), st.gamma),
            torch.where(redo, torch.ones_like(st.alpha), st.alpha),
            st.active | (redo & torch.isfinite(f)),
        )  # fmt: skip

    def __call__(self, st: LbfgsState) -> LbfgsState:
        """One iteration of every row (stopped rows are carried unchanged)."""
        cfg = self.cfg
        z, f, g, S, Y, rho, gamma, alpha, active = st
        # Two-loop recursion, newest pair first; empty slots have rho = 0 and do nothing.
        # (Fused ops on unbound views: with few rows, each tensor op's dispatch is the cost.)
        Sk, Yk, rk = S.unbind(0), Y.unbind(0), rho.unbind(0)
        qv = g
        a = []
        for s_k, y_k, r_k in zip(Sk, Yk, rk):
            ai = r_k * torch.linalg.vecdot(s_k, qv)
            qv = torch.addcmul(qv, ai[:, None], y_k, value=-1.0)
            a.append(ai)
        r = gamma[:, None] * qv
        for s_k, y_k, r_k, ai in zip(Sk[::-1], Yk[::-1], rk[::-1], a[::-1]):
            bi = r_k * torch.linalg.vecdot(y_k, r)
            r = torch.addcmul(r, s_k, (ai - bi)[:, None])
        d = -r
        not_descent = ~((g * d).sum(-1) < 0)
        d = torch.where(not_descent[:, None], -gamma[:, None] * g, d)

        z_t = z + alpha[:, None] * d
        gd = (g * (z_t - z)).sum(-1) / alpha
        f_t, g_t = self.evaluate(z_t)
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
        active = active & ~small_gain & ~at_floor & ~(g.abs().amax(-1) < cfg.gtol)
        if self.f_min is not None:
            active = active & ~(f <= self.f_min + cfg.ftol_abs)
        return LbfgsState(z, f, g, S, Y, rho, gamma, alpha, active)

    def run(self, st: LbfgsState, max_iter: int, check_every: int = 1) -> tuple[LbfgsState, int]:
        """``max_iter`` iterations from ``st`` (e.g. ``start(z0)``), or fewer: every
        ``check_every`` iterations (0: never, so no host synchronisation) the loop ends once no
        row is active. Returns the final state and the number of iterations run."""
        it = 0
        for it in range(1, max_iter + 1):
            st = self(st)
            if check_every > 0 and it % check_every == 0 and not bool(st.active.any()):
                break
        return st, it
