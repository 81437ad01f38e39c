"""Batched multi-start L-BFGS: B frames x K starts solved at once, each its own problem.

Joint limits by the sine reparametrisation (``reparam.Reparam``): a joint with limits
[lo, hi] is ``q = c + r sin(z)``, so every iterate lies within the limits and the problem in
``z`` is unconstrained and smooth; continuous joints use ``q = z``. The returned solutions lie
within the limits (a final clamp removes rounding).

Multi-start: the K starts of a frame run side by side; every ``restart_every`` iterations a
start that has stalled (relative progress below ``restart_progress``) in a worse basin than
its frame's best gets a fresh random start, so K slots explore more than K basins.

Each problem keeps its own curvature history, step length and convergence flag; all
updates are masked tensor operations, so the iteration loop has no host synchronisation
(on the CPU an early-exit check runs every ``check_every`` iterations, where it is free).
A trial step that fails the Armijo condition (or gives a non-finite loss) is rejected
and the step shrinks; one evaluation (loss + gradient) per iteration.

Backends (``LbfgsConfig.backend``, docs/solvers.md): the native C kernels (default for float64
on the CPU) or the tensor iteration ``lbfgs_step.LbfgsStep`` on the OCRA objective (any device
and dtype). ``sweep_refine`` propagates solutions along a sequence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from .. import native
from ..targets.human import HumanFrames
from ..loss.terms import LossConfig, LossTerms
from ..loss.objective import flat_targets, ocra_loss
from ..model.robot import RobotModel
from .lbfgs_step import LbfgsStep
from .reparam import START_MARGIN, Reparam, ocra_evaluate


BACKENDS = ("auto", "torch", "native")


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
    restart_every: int = 20  # re-seed stalled starts worse than their frame's best; 0 disables it
    restart_progress: float = 1e-2  # "stalled": relative loss decrease over the period below this
    seed: int = 0  # seeds the random starts: same seed, same result
    # "auto": the native C kernels (ocra_torch.native) for float64 on the CPU, else "torch";
    # "torch": the tensor iteration (lbfgs_step, any device and dtype); "native": the C kernels.
    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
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


def resolve_backend(cfg: LbfgsConfig, model: RobotModel) -> str:
    """The backend ``cfg.backend`` means for ``model`` ("auto" resolved; "native" checked)."""
    native_ok = model.device.type == "cpu" and model.dtype == torch.float64
    if cfg.backend == "auto":
        return "native" if native_ok and native.available() else "torch"
    if cfg.backend == "native":
        if not native_ok:
            raise ValueError(f"backend='native' needs a float64 CPU model, got {model.dtype} on {model.device}: use backend='torch'")
        if not native.available():
            raise ValueError(f"backend='native': the native kernels are unavailable ({native.error()})")
    return cfg.backend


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
    N = B * K
    n = model.dof
    rp = Reparam(model)
    every = cfg.restart_every
    restart_at = [k for k in range(every, cfg.max_iter - every + 1, every)] if every and K > 1 else []
    if resolve_backend(cfg, model) == "native":
        return _native_multistart(model, target, loss, cfg, q0, rp, gen, restart_at, return_all)
    step = LbfgsStep(ocra_evaluate(model, loss, flat_targets(tgt, torch.Size([B, K]), N), rp), cfg)

    st = step.start(rp.z(q0, START_MARGIN).reshape(N, n))
    f_mark = st.f.clone()
    # Random restarts are drawn before the loop: no host-to-device copy inside it.
    z_restarts = rp.z(model.random_q(N * len(restart_at), gen), START_MARGIN).view(len(restart_at), N, n) if restart_at else None
    used = 0  # restarts done
    check = cfg.check_every > 0 and model.device.type == "cpu"
    it = 0
    for it in range(1, cfg.max_iter + 1):
        st = step(st)
        # On the CPU, once every start has stopped, the next restart comes at once.
        idle = check and it % cfg.check_every == 0 and not bool(st.active.any())
        if used < len(restart_at) and (it == restart_at[used] or idle):
            # Starts stuck in a worse basin than their frame's best get a fresh random start.
            f = st.f
            fb = f.view(B, K).min(dim=1).values
            worse = (f.view(B, K) > fb[:, None] + 1e-12 + 1e-6 * fb.abs()[:, None]).reshape(-1)
            stalled = (f_mark - f) <= cfg.restart_progress * f_mark.abs()
            redo = (worse & stalled) | ~torch.isfinite(f)
            st = step.restart(st, redo, z_restarts[used])
            used += 1
            f_mark = st.f.clone()
            idle = idle and not bool(redo.any())  # (idle is only ever True on the CPU)
        if idle:
            break

    q_all = model.clamp(rp.q(st.z)).view(B, K, n)
    with torch.no_grad():
        terms_all = ocra_loss(model, q_all, tgt, loss)
    loss_all = torch.nan_to_num(terms_all.total, nan=math.inf)
    best = loss_all.argmin(dim=1)
    pick = lambda t: t.gather(1, best[:, None]).squeeze(1)  # noqa: E731
    q_best = q_all.gather(1, best[:, None, None].expand(B, 1, n)).squeeze(1)
    terms = LossTerms(*(pick(t) for t in terms_all))
    return MultiStartResult(q_best, terms, best, loss_all, q_all if return_all else None, it)


def _native_multistart(model, target, loss, cfg, q0, rp, gen, restart_at, return_all) -> MultiStartResult:
    """The same solve in the native C kernels (float64 CPU): the same starts and restart draws.

    One difference in scheduling: the early restart taken once every start has stopped is
    decided per frame (the torch loop decides it over the whole batch), so a frame's result
    does not depend on the other frames solved with it.
    """
    B, K, n = q0.shape
    obj = native.objective_for(model, loss)
    z0 = rp.z(q0, START_MARGIN)
    z_restarts = None
    if restart_at:
        z_restarts = rp.z(model.random_q(B * K * len(restart_at), gen), START_MARGIN).view(len(restart_at), B, K, n)
    tgt = native.target_array(target)  # (B, 13)
    z, _, it = obj.lbfgs(tgt, z0.numpy(), restart_at, None if z_restarts is None else z_restarts.numpy(), cfg)
    q_all = model.clamp(rp.q(torch.from_numpy(z)))
    f, _, t = obj.evaluate(q_all.reshape(B * K, n).numpy(), np.repeat(tgt, K, axis=0), terms=True)
    f = torch.from_numpy(f).view(B, K)
    t = torch.from_numpy(t).view(B, K, 3)
    loss_all = torch.nan_to_num(f, nan=math.inf)
    best = loss_all.argmin(dim=1)
    rows = torch.arange(B)
    terms = LossTerms(f[rows, best], t[rows, best, 0], t[rows, best, 1], t[rows, best, 2])
    return MultiStartResult(q_all[rows, best], terms, best, loss_all, q_all if return_all else None, it)


def sweep_refine(
    model: RobotModel,
    target: HumanFrames,
    loss: LossConfig,
    result: MultiStartResult,
    cfg: LbfgsConfig,
    max_passes: int = 4,
    min_passes: int = 2,
    settle_fraction: float = 0.02,
    starts: str = "predecessor",
) -> MultiStartResult:
    """Offline refinement of a multi-start result over a *sequence* of frames (batch axis = time).

    Sweeps through the sequence, alternately forward and backward: each frame is re-solved by
    L-BFGS (``cfg.max_iter`` iterations, no restarts) from its predecessor's solution in the
    sweep (``starts="predecessor"``), or from two starts, that one and its own best
    (``starts="both"``, about twice the work), and keeps the better of its old and new results,
    so a good basin found in one frame spreads to its neighbours and each frame continues from
    its neighbour's progress (what a warm-started per-frame solver gets for free). After
    ``min_passes`` sweeps it stops as soon as fewer than ``settle_fraction`` of the frames
    improved in a sweep (at most ``max_passes``). Native backend only (float64
    CPU); the sequence is cut into one piece per thread. Losses never increase. Returns the
    refined result (``q_all`` and ``loss_all`` are those of the multi-start; ``iterations`` is
    the number of sweeps).
    """
    if resolve_backend(replace(cfg, backend="native"), model) != "native":
        raise ValueError("sweep_refine needs the native backend")
    obj = native.objective_for(model, loss)
    rp = Reparam(model)
    target = target.to(dtype=model.dtype, device=model.device)
    tgt = native.target_array(target)
    z = np.ascontiguousarray(rp.z(result.q_rad).numpy())
    f = np.ascontiguousarray(result.terms.total.numpy(), dtype=np.float64).copy()
    if starts not in ("predecessor", "both"):
        raise ValueError(f"starts must be 'predecessor' or 'both', got {starts!r}")
    passes = obj.sweep(tgt, z, f, cfg, max_passes, min_passes, settle_fraction, predecessor_only=starts == "predecessor")
    q = model.clamp(rp.q(torch.from_numpy(z)))
    fv, _, t = obj.evaluate(q.numpy(), tgt, terms=True)
    t = torch.from_numpy(t)
    terms = LossTerms(torch.from_numpy(fv), t[:, 0], t[:, 1], t[:, 2])
    return MultiStartResult(q, terms, result.best_start, result.loss_all, result.q_all, len(passes))
