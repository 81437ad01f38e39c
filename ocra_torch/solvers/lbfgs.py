"""Batched multi-start L-BFGS: B frames x K starts solved at once, each its own problem.

Joint limits, two ways (``LbfgsConfig.bounds``):
- ``sine`` (default): a joint with limits [lo, hi] is ``q = c + r sin(z)`` with
  ``c = (lo + hi)/2``, ``r = (hi - lo)/2``, so every iterate lies within the limits and the
  problem in ``z`` is unconstrained and smooth; continuous joints use ``q = z``.
- ``project``: iterate on q, clip each trial point into the box, and hold the variables
  that sit on a bound with the gradient pointing outward (an active-set projected L-BFGS).
Either way the returned solutions lie within the limits (a final clamp removes rounding).

Multi-start: the K starts of a frame run side by side; every ``restart_every`` iterations a
start that has stalled (relative progress below ``restart_progress``) in a worse basin than
its frame's best gets a fresh random start, so K slots explore more than K basins.

Each problem keeps its own curvature history, step length and convergence flag; all
updates are masked tensor operations, so the iteration loop has no host synchronisation
(on the CPU an early-exit check runs every ``check_every`` iterations, where it is free).
A trial step that fails the Armijo condition (or gives a non-finite loss) is rejected
and the step shrinks; one evaluation (loss + gradient) per iteration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..human import HumanFrames
from ..loss import LossConfig, LossTerms
from ..objective import ocra_loss
from ..robot import RobotModel


@dataclass(frozen=True)
class LbfgsConfig:
    num_starts: int = 16  # K, including warm starts and user seeds
    max_iter: int = 200
    history: int = 8
    gtol: float = 1e-10  # converged when max |dL/dz| is below this
    ftol_rel: float = 1e-10  # ... or an accepted step lowers the loss by less than ftol_rel |f| + ftol_abs
    ftol_abs: float = 1e-14  # ... or the loss is below this (a match to ~1e-7 of the arm length)
    c1: float = 1e-4  # Armijo constant
    backtrack: float = 0.3  # step shrink factor after a rejected trial
    initial_step: float = 0.1  # length in z of the first (steepest-descent) step
    check_every: int = 10  # early-exit check period on the CPU; 0 disables it
    bounds: str = "sine"  # "sine" (reparametrisation) or "project" (projected active-set L-BFGS)
    restart_every: int = 20  # re-seed stalled starts worse than their frame's best; 0 disables it
    restart_progress: float = 1e-2  # "stalled": relative loss decrease over the period below this
    seed: int = 0  # seeds the random starts: same seed, same result

    def __post_init__(self) -> None:
        if self.num_starts < 1 or self.max_iter < 1 or self.history < 1:
            raise ValueError("num_starts, max_iter and history must be >= 1")
        if not 0 < self.backtrack < 1:
            raise ValueError(f"backtrack must be in (0, 1), got {self.backtrack}")


@dataclass(frozen=True)
class MultiStartResult:
    q_rad: torch.Tensor  # (B, dof) best solution per frame, within the joint limits
    terms: LossTerms  # each (B,), at q_rad
    best_start: torch.Tensor  # (B,) index of the winning start
    loss_all: torch.Tensor  # (B, K) final loss of every start
    q_all: torch.Tensor | None  # (B, K, dof) when requested
    iterations: int


class _Reparam:
    """q = c + r sin(z) on bounded joints, q = z on continuous ones (or q = z everywhere)."""

    def __init__(self, model: RobotModel, sine: bool = True) -> None:
        b = model.bounded if sine else torch.zeros_like(model.bounded)
        self.bounded = b
        self.c = torch.where(b, (model.lower + model.upper) / 2, torch.zeros_like(model.lower))
        self.r = torch.where(b, (model.upper - model.lower) / 2, torch.ones_like(model.lower))

    def q(self, z: torch.Tensor) -> torch.Tensor:
        return torch.where(self.bounded, self.c + self.r * torch.sin(z), z)

    def z(self, q: torch.Tensor) -> torch.Tensor:
        u = ((q - self.c) / torch.where(self.r > 0, self.r, torch.ones_like(self.r))).clamp(-1.0, 1.0)
        return torch.where(self.bounded, torch.asin(u), q)


def make_starts(
    model: RobotModel,
    batch: int,
    num_starts: int,
    warm: torch.Tensor | None = None,
    seeds: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Starts ``(B, K, dof)``: warm start(s) first, then user seeds, then uniform random in limits.

    ``warm`` is ``(B, dof)`` or ``(B, W, dof)``; ``seeds`` is ``(S, dof)`` (shared by all frames)
    or ``(B, S, dof)``. K is ``max(num_starts, W + S)``. Warm starts and seeds are clipped into
    the limits.
    """
    kw = dict(dtype=model.dtype, device=model.device)
    parts = []
    for extra, name in ((warm, "warm"), (seeds, "seeds")):
        if extra is None:
            continue
        extra = torch.as_tensor(extra, **kw)
        if extra.dim() == 2 and name == "warm":
            extra = extra.unsqueeze(1)
        elif extra.dim() == 2:
            extra = extra.unsqueeze(0).expand(batch, -1, -1)
        if extra.dim() != 3 or extra.shape[0] != batch or extra.shape[-1] != model.dof:
            raise ValueError(f"{name} must be (B, dof) / (B, n, dof) with B={batch}, dof={model.dof}; got {tuple(extra.shape)}")
        parts.append(model.clamp(extra))
    n_given = sum(p.shape[1] for p in parts)
    n_random = max(num_starts - n_given, 0)
    if n_random:
        parts.append(model.random_q(batch * n_random, generator).reshape(batch, n_random, model.dof))
    return torch.cat(parts, dim=1)


def lbfgs_multistart(
    model: RobotModel,
    target: HumanFrames,
    loss: LossConfig = LossConfig(),
    cfg: LbfgsConfig = LbfgsConfig(),
    warm: torch.Tensor | None = None,
    seeds: torch.Tensor | None = None,
    return_all: bool = False,
) -> MultiStartResult:
    """Solve every frame of ``target`` (batch shape ``(B,)``) from K starts; best start per frame."""
    if target.batch_shape == torch.Size([]):
        target = target.unsqueeze(0)
    if len(target.batch_shape) != 1:
        raise ValueError(f"target must have batch shape (B,), got {tuple(target.batch_shape)}")
    target = target.to(dtype=model.dtype, device=model.device)
    B = target.batch_shape[0]
    gen = torch.Generator().manual_seed(cfg.seed)
    q0 = make_starts(model, B, cfg.num_starts, warm, seeds, gen)
    K = q0.shape[1]
    tgt = target.unsqueeze(1)  # (B, 1) broadcasts over starts
    project = cfg.bounds == "project"
    rp = _Reparam(model, sine=not project)
    lo = torch.where(model.bounded, model.lower, torch.full_like(model.lower, -math.inf))
    hi = torch.where(model.bounded, model.upper, torch.full_like(model.upper, math.inf))
    n = model.dof

    def evaluate(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            z = z.detach().requires_grad_(True)
            f = ocra_loss(model, rp.q(z).view(B, K, n), tgt, loss).total.reshape(-1)
            (g,) = torch.autograd.grad(f.sum(), z)
        return f.detach(), g

    def initial_gamma(f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        # Before any curvature pair: the step 2 f / |g|^2 along -g (exact for a quadratic
        # whose minimum is 0, which an exact match is), at most ``initial_step`` long.
        gg = (g * g).sum(-1).clamp(min=1e-300)
        return torch.minimum(2 * f.clamp(min=0) / gg, cfg.initial_step / gg.sqrt())

    z = rp.z(q0).reshape(B * K, n)
    f, g = evaluate(z)
    N = z.shape[0]
    M = cfg.history
    S = torch.zeros(M, N, n, dtype=z.dtype, device=z.device)
    Y = torch.zeros_like(S)
    rho = torch.zeros(M, N, dtype=z.dtype, device=z.device)
    gamma = initial_gamma(f, g)
    alpha = torch.ones(N, dtype=z.dtype, device=z.device)
    active = torch.isfinite(f)
    f_mark = f.clone()
    # Random restarts are drawn before the loop: no host-to-device copy inside it.
    every = cfg.restart_every
    restart_at = [k for k in range(every, cfg.max_iter - every + 1, every)] if every and K > 1 else []
    z_restarts = rp.z(model.random_q(N * len(restart_at), gen)).view(len(restart_at), N, n) if restart_at else None
    used = 0  # restarts done
    ptr = 0
    check = cfg.check_every > 0 and z.device.type == "cpu"
    it = 0
    for it in range(1, cfg.max_iter + 1):
        if project:
            # Variables on a bound whose gradient points outward are held (active set).
            held = ((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0))
            gf = torch.where(held, 0.0, g)
        else:
            gf = g
        # Two-loop recursion, newest pair first; empty slots have rho = 0 and do nothing.
        qv = gf.clone()
        a = []
        for k in range(M):
            i = (ptr - 1 - k) % M
            ai = rho[i] * (S[i] * qv).sum(-1)
            qv = qv - ai[:, None] * Y[i]
            a.append(ai)
        r = gamma[:, None] * qv
        for k in reversed(range(M)):
            i = (ptr - 1 - k) % M
            bi = rho[i] * (Y[i] * r).sum(-1)
            r = r + S[i] * (a[k] - bi)[:, None]
        d = -r
        if project:
            d = torch.where(held, 0.0, d)
        gd = (gf * d).sum(-1)
        not_descent = ~(gd < 0)
        d = torch.where(not_descent[:, None], -gamma[:, None] * gf, d)

        z_t = z + alpha[:, None] * d
        if project:
            z_t = torch.maximum(torch.minimum(z_t, hi), lo)
        gd = (g * (z_t - z)).sum(-1) / alpha
        f_t, g_t = evaluate(z_t)
        accept = active & torch.isfinite(f_t) & torch.isfinite(g_t).all(-1) & (f_t <= f + cfg.c1 * alpha * gd)

        s = z_t - z
        y = g_t - g
        sy = (s * y).sum(-1)
        pair = accept & (sy > 1e-16 * (s * s).sum(-1).sqrt() * (y * y).sum(-1).sqrt())
        S[ptr] = torch.where(pair[:, None], s, 0.0)
        Y[ptr] = torch.where(pair[:, None], y, 0.0)
        rho[ptr] = torch.where(pair, 1.0 / torch.where(pair, sy, torch.ones_like(sy)), 0.0)
        ptr = (ptr + 1) % M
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
        gamma = torch.where(stuck, initial_gamma(f, g), gamma)
        alpha = torch.where(stuck, torch.ones_like(alpha), alpha)
        active = active & ~small_gain & ~at_floor & ~(g.abs().amax(-1) < cfg.gtol) & ~(f <= cfg.ftol_abs)
        # On the CPU, once every start has stopped, the next restart comes at once.
        idle = check and it % cfg.check_every == 0 and not bool(active.any())
        if used < len(restart_at) and (it == restart_at[used] or idle):
            # Starts stuck in a worse basin than their frame's best get a fresh random start.
            fb = f.view(B, K).min(dim=1).values
            worse = (f.view(B, K) > fb[:, None] + 1e-12 + 1e-6 * fb.abs()[:, None]).reshape(-1)
            stalled = (f_mark - f) <= cfg.restart_progress * f_mark.abs()
            redo = (worse & stalled) | ~torch.isfinite(f)
            z_new = z_restarts[used]
            used += 1
            f_new, g_new = evaluate(z_new)
            z = torch.where(redo[:, None], z_new, z)
            f = torch.where(redo, f_new, f)
            g = torch.where(redo[:, None], g_new, g)
            rho = torch.where(redo[None], 0.0, rho)
            gamma = torch.where(redo, initial_gamma(f, g), gamma)
            alpha = torch.where(redo, torch.ones_like(alpha), alpha)
            active = active | (redo & torch.isfinite(f))
            f_mark = f.clone()
            idle = idle and not bool(redo.any())  # (idle is only ever True on the CPU)
        if idle:
            break

    q_all = model.clamp(rp.q(z)).view(B, K, n)
    with torch.no_grad():
        terms_all = ocra_loss(model, q_all, tgt, loss)
    loss_all = torch.nan_to_num(terms_all.total, nan=math.inf)
    best = loss_all.argmin(dim=1)
    pick = lambda t: t.gather(1, best[:, None]).squeeze(1)  # noqa: E731
    q_best = q_all.gather(1, best[:, None, None].expand(B, 1, n)).squeeze(1)
    terms = LossTerms(*(pick(t) for t in terms_all))
    return MultiStartResult(q_best, terms, best, loss_all, q_all if return_all else None, it)
