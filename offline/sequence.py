"""Trajectory-level consistency: pick one IK branch per frame, then smooth within the limits.

Per-frame multi-start solves give K candidate solutions per frame. Picking each frame's best
on its own jumps between IK branches (elbow up / down, wrist flips) whenever two branches
score alike, and a warm start never leaves the basin it began in. ``sequence`` mode instead:

1. :func:`select_path`: dynamic programming (Viterbi) over the candidates. A frame costs its
   loss; a transition costs ``w_speed`` times the mean squared joint speed as a fraction of
   the URDF velocity limit, plus ``w_violation`` per unit by which the fastest joint exceeds
   its limit. The path of least total cost is both good and continuous.
2. :func:`refine_path`: joint L-BFGS (``solvers.lbfgs_step``, one problem) over the whole
   chunk of the sum of the frame losses, the same speed term and a steep hinge on speeds above
   ``refine_speed_fraction`` of the limit, from the selected path; joint limits by the sine
   reparametrisation (``solvers.reparam``).
3. :func:`enforce_velocity`: a forward pass that clips each step to the velocity limit, so
   no step exceeds it whatever the optimiser did (a no-op when it already holds).

Periodic joints (continuous ones, and revolute joints whose range spans 2 pi or more, like the
UR5's +-2 pi: ``model.branches``) are selected in one canonical turn, and along the path each
takes, of its equivalent values within the limits, the one nearest the frame before.
Frames without a target (NaN) are gaps: the step across a gap may take the gap's time.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from .. import native
from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..loss.objective import flat_targets, loss_and_grad
from ..model.branches import nearest_equivalent, wrap_angle
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig
from ..solvers.lbfgs_step import LbfgsStep
from ..solvers.reparam import START_MARGIN, Reparam


@dataclass(frozen=True)
class SequenceConfig:
    w_speed: float = 1e-4  # per mean squared (speed / limit): a tie-breaker between near-equal branches
    w_violation: float = 1.0  # per unit of (speed / limit - 1) of the fastest joint, in the selection
    refine: bool = True
    # L-BFGS iterations (one evaluation each) per hinge weight. On the motion clips 300 gave a
    # lower objective, mean loss and EE error than the former strong-Wolfe refinement with 100
    # (docs/offline.md, "Throughput"); 100 ended from 1 % below to 4 % above it.
    refine_iters: int = 300
    refine_speed_fraction: float = 0.95  # the hinge starts here, so the refined path keeps a margin
    w_hinge: tuple[float, ...] = (1.0, 10.0, 100.0)  # squared-hinge weights, in turn (continuation)
    velocity_scale: float = 1.0  # limits are scale * URDF joint velocity
    # 'source': keep the clip's clock (fast human motion is followed as fast as the robot can);
    # 'retime': keep each frame's best pose and stretch the time between frames where the
    # robot needs longer than the human took (the output clock then runs slower than the clip's).
    timing: str = "source"
    # source timing: carry each frame's best candidates into its neighbours' (carry_candidates),
    # re-solved there: no forced jump where one frame's multi-start missed a branch the frames
    # around it found (a still target: gripper travel 2.9 m -> 0 on the ur5, 1.2 m -> 0 on the
    # panda in 10 s). Off by default: on the shared clips it raised the rx200's mean loss at the
    # source clock on three of five clips (byebye 29.7x -> 40.5x the per-frame best, call 2.5x ->
    # 4.4x, punch 3.0x -> 3.2x) while lowering the panda's (byebye 2462x -> 1687x, slash 58x -> 37x)
    carry: bool = False
    carry_iters: int = 30  # L-BFGS iterations that re-solve each carried candidate at its frame
    w_time: float = 0.03  # retime: loss units per second of added time, in the selection

    def __post_init__(self) -> None:
        if not self.velocity_scale > 0:
            raise ValueError(f"velocity_scale must be > 0, got {self.velocity_scale}")
        if self.carry_iters < 1:
            raise ValueError(f"carry_iters must be an integer >= 1, got {self.carry_iters}")
        if self.timing not in ("source", "retime"):
            raise ValueError(f"timing must be 'source' or 'retime', got {self.timing!r}")
        if not 0 < self.refine_speed_fraction <= 1:
            raise ValueError(f"refine_speed_fraction must be in (0, 1], got {self.refine_speed_fraction}")


def joint_steps(q_rad: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """Per-step joint change ``(T-1, dof)``; continuous joints modulo 2 pi."""
    d = np.diff(q_rad, axis=0)
    return np.where(continuous, wrap_angle(d), d)


def velocity_violations(
    q_rad: np.ndarray, t_s: np.ndarray, v_max: np.ndarray, continuous: np.ndarray, tol: float = 1e-9
) -> np.ndarray:
    """``(T-1,)`` bool: steps between consecutive valid frames where some joint moves faster
    than its limit (``tol`` relative slack for rounding). Invalid (NaN) frames are skipped."""
    ok = np.isfinite(q_rad).all(axis=1)
    idx = np.flatnonzero(ok)
    out = np.zeros(max(len(q_rad) - 1, 0), dtype=bool)
    if len(idx) < 2:
        return out
    d = np.abs(joint_steps(q_rad[idx], continuous))
    dt = np.diff(t_s[idx])[:, None]
    bad = (d > v_max * dt * (1 + tol) + 1e-12).any(axis=1)
    out[idx[1:][bad] - 1] = True
    return out


def carry_candidates(
    cand_q: np.ndarray, cand_loss: np.ndarray, loss_at: Callable[[int, np.ndarray], np.ndarray], keep: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The candidates ``(T, K, dof)`` / losses ``(T, K)`` with, per frame, ``keep`` (K) more carried
    from the frame before and ``keep`` from the frame after: ``(T, 3 K, dof)``, ``(T, 3 K)``.

    A frame's multi-start can miss a branch that its neighbours found; the path selection could
    then only leave that branch in a jump, which the velocity limit turns into a trip through
    worse poses and back (measured: a still target moved the ur5's gripper 2.9 m in 10 s). The
    forward pass carries, into each frame, the ``keep`` best (each configuration once) of the frame
    before's own and carried candidates, re-scored on this frame by ``loss_at(t, q (m, dof)) ->
    (m,)``; the backward pass
    does the same from the frame after. Rows with no finite loss (gaps) carry nothing across.
    """
    T, K, n = cand_q.shape
    keep = K if keep is None else keep
    parts = []
    for order in (range(T), range(T - 1, -1, -1)):
        # unfilled slots: copies of the frame's own first candidates at an infinite loss (never
        # chosen, but finite joints for the path selection's step costs)
        q_c = np.repeat(cand_q[:, :1], keep, axis=1)
        l_c = np.full((T, keep), np.inf)
        prev = None
        for t in order:
            if prev is not None and np.isfinite(cand_loss[t]).any():
                pool = np.concatenate([cand_q[prev], q_c[prev]])
                ok = np.isfinite(pool).all(axis=1)
                if ok.any():
                    f = np.full(len(pool), np.inf)
                    f[ok] = loss_at(t, pool[ok])
                    f = np.where(np.isfinite(f), f, np.inf)
                    best: list[int] = []  # the lowest losses, each configuration once
                    for i in np.argsort(f, kind="stable"):
                        if not np.isfinite(f[i]) or len(best) == keep:
                            break
                        if all(np.abs(pool[i] - pool[j]).max() > 1e-9 for j in best):
                            best.append(int(i))
                    q_c[t, : len(best)], l_c[t, : len(best)] = pool[best], f[best]
            if np.isfinite(cand_loss[t]).any():
                prev = t
        parts.append((q_c, l_c))
    q_all = np.concatenate([cand_q] + [p[0] for p in parts], axis=1)
    l_all = np.concatenate([np.where(np.isfinite(cand_loss), cand_loss, np.inf)] + [p[1] for p in parts], axis=1)
    return q_all, l_all


def select_path(
    cand_q: np.ndarray,
    cand_loss: np.ndarray,
    t_s: np.ndarray,
    v_max: np.ndarray,
    continuous: np.ndarray,
    cfg: SequenceConfig = SequenceConfig(),
    q_prev: np.ndarray | None = None,
    t_prev: float | None = None,
) -> np.ndarray:
    """Viterbi over candidates ``(T, K, dof)`` with losses ``(T, K)``; returns ``(T,)`` indices.

    ``q_prev`` / ``t_prev``: the committed state before this chunk, which the first
    transition is costed from. Rows whose losses are all non-finite are gaps (index -1).
    ``continuous`` joints step modulo 2 pi; a joint with a limited range of a full turn or more
    is given here in one canonical turn (``branches.canonical``) and unwrapped afterwards.
    """
    T, K, _ = cand_q.shape
    finite = np.isfinite(cand_loss)
    valid = finite.any(axis=1)
    cost = np.where(finite, cand_loss, np.inf)
    choice = np.full(T, -1, dtype=np.int64)
    back = np.zeros((T, K), dtype=np.int64)
    acc = None  # (K,) accumulated cost of the last valid frame
    last = None  # index of the last valid frame
    prev_q, prev_t = q_prev, t_prev

    def trans(qa: np.ndarray, qb: np.ndarray, dt: float) -> np.ndarray:
        # qa (Ka, n), qb (Kb, n) -> (Ka, Kb)
        d = qb[None, :, :] - qa[:, None, :]
        d = np.where(continuous, wrap_angle(d), d)
        speed = np.abs(d) / (v_max * max(dt, 1e-9))
        if cfg.timing == "retime":  # the cost of a step is the time it adds
            return cfg.w_time * np.maximum(speed.max(-1) - 1.0, 0.0) * dt
        return cfg.w_speed * (speed**2).mean(-1) + cfg.w_violation * np.maximum(speed.max(-1) - 1.0, 0.0)

    for t in range(T):
        if not valid[t]:
            continue
        if acc is None:
            acc = cost[t].copy()
            if prev_q is not None and prev_t is not None and np.isfinite(prev_q).all():
                acc = acc + trans(prev_q[None], cand_q[t], t_s[t] - prev_t)[0]
        else:
            total = acc[:, None] + trans(cand_q[last], cand_q[t], t_s[t] - t_s[last])  # (K, K)
            back[t] = np.argmin(total, axis=0)
            acc = total[back[t], np.arange(K)] + cost[t]
        last = t
    if last is None:
        return choice
    choice[last] = int(np.argmin(acc))
    nxt = last
    for t in range(last - 1, -1, -1):
        if valid[t]:
            choice[t] = back[nxt, choice[nxt]]
            nxt = t
    return choice


def unwrap_path(
    q_rad: np.ndarray, periodic: np.ndarray, q_prev: np.ndarray | None = None,
    lower: np.ndarray | None = None, upper: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Periodic joints: add multiples of 2 pi so each valid step is the shortest one that stays
    within ``lower`` / ``upper`` (default unlimited)."""
    q = q_rad.copy()
    lo = np.full(q.shape[-1], -np.inf) if lower is None else lower
    hi = np.full(q.shape[-1], np.inf) if upper is None else upper
    ref = q_prev
    for t in range(len(q)):
        if not np.isfinite(q[t]).all():
            continue
        if ref is not None and np.isfinite(ref).all():
            q[t] = nearest_equivalent(q[t], ref, periodic, lo, hi)
        ref = q[t]
    return q


# The refinement's L-BFGS (one problem of T x dof variables); the iterations per hinge weight
# are SequenceConfig.refine_iters. History 10 as the former torch.optim.LBFGS refinement had;
# 5 and 20 gave the same objective to +-2 % on the motion clips (100 iterations).
REFINE_LBFGS = LbfgsConfig(num_starts=1, history=10, restart_every=0, check_every=1)


def frame_losses(model: RobotModel, targets: HumanFrames, loss: LossConfig) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    """``q (T, dof) -> (L (T,), dL/dq (T, dof))`` of the frames of ``targets`` ``(T,)``: the native
    kernel on a float64 CPU model where it builds, else the torch objective under autograd."""
    if model.device.type == "cpu" and model.dtype == torch.float64 and native.available():
        obj = native.objective_for(model, loss)
        tgt = native.target_array(targets)

        def native_eval(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            f, g = obj.evaluate(q.numpy(), tgt)
            return torch.from_numpy(f), torch.from_numpy(g)

        return native_eval
    tg = flat_targets(targets, targets.batch_shape, targets.batch_shape[0])

    def torch_eval(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        terms, g = loss_and_grad(model, q, tg, loss)
        return terms.total, g

    return torch_eval


def speed_penalty(
    q_rad: torch.Tensor, anchor: torch.Tensor | None, v_dt: torch.Tensor, w_speed: float, w_hinge: float, fraction: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``w_speed sum_t mean_j s^2 + w_hinge sum relu(|s| - fraction)^2`` and its gradient ``(T, dof)``
    in ``q_rad`` ``(T, dof)``, ``s`` the steps of ``[anchor; q_rad]`` over ``v_dt`` (velocity limit
    x step time, one row per step): each step's joint speed as a fraction of its limit."""
    seq = q_rad if anchor is None else torch.cat([anchor, q_rad])
    s = torch.diff(seq, dim=0) / v_dt
    over = torch.relu(s.abs() - fraction)
    f = w_speed * (s * s).mean(-1).sum() + w_hinge * (over * over).sum()
    g_step = ((2 * w_speed / s.shape[-1]) * s + (2 * w_hinge) * over * torch.sign(s)) / v_dt
    zero = torch.zeros_like(seq[:1])
    g_seq = torch.cat([zero, g_step]) - torch.cat([g_step, zero])  # a step is seq[t] - seq[t-1]
    return f, g_seq if anchor is None else g_seq[1:]


def refine_path(
    model: RobotModel,
    targets: HumanFrames,
    q_init_rad: torch.Tensor,
    t_s: np.ndarray,
    loss: LossConfig,
    cfg: SequenceConfig = SequenceConfig(),
    q_prev: np.ndarray | None = None,
    t_prev: float | None = None,
) -> torch.Tensor:
    """Joint refinement of a chunk's valid frames ``(T, dof)`` (targets batch ``(T,)``).

    Minimises sum_t loss_t(q_t) + w_speed sum mean (speed/limit)^2 + w_hinge sum relu(speed/limit - f)^2
    over the whole chunk at once (one L-BFGS problem in the sine variables of all T x dof
    joints, ``lbfgs_step.LbfgsStep``), ``q_prev`` (the last committed frame) fixed, for each
    ``cfg.w_hinge`` in turn from the previous result. The result lies within the joint limits
    and its objective (at the last hinge weight) is never above that of ``q_init_rad``.
    """
    kw = dict(dtype=model.dtype, device=model.device)
    q0 = model.clamp(q_init_rad.to(**kw))
    T, n = q0.shape
    if T == 0:
        return q0
    v = model.velocity_limit * cfg.velocity_scale
    t = torch.as_tensor(np.asarray(t_s, dtype=np.float64), **kw)
    anchor = prev_dt = None
    if q_prev is not None and t_prev is not None and np.isfinite(q_prev).all():
        anchor = torch.as_tensor(q_prev, **kw)[None]
        prev_dt = torch.as_tensor([float(t_s[0]) - float(t_prev)], **kw)
    dt = torch.diff(t) if anchor is None else torch.cat([prev_dt, torch.diff(t)])
    v_dt = v * dt.clamp(min=1e-9)[:, None]
    rp = Reparam(model)
    frames = frame_losses(model, targets.to(**kw), loss)

    def evaluate_at(w_hinge: float):
        def evaluate(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # (1, T n) -> (1,), (1, T n)
            zq = z.view(T, n)
            q = rp.q(zq)
            f_frames, g_frames = frames(q)
            f_speed, g_speed = speed_penalty(q, anchor, v_dt, cfg.w_speed, w_hinge, cfg.refine_speed_fraction)
            return (f_frames.sum() + f_speed).reshape(1), rp.grad_z(g_frames + g_speed, zq).reshape(1, T * n)

        return evaluate

    lbfgs = replace(REFINE_LBFGS, max_iter=cfg.refine_iters)
    z_start = rp.z(q0).reshape(1, T * n)  # q0 (to rounding)
    # The iteration starts START_MARGIN inside any limit a joint sits on (at the limit dq/dz = 0:
    # the joint could never leave it); the result is still compared with q0 itself.
    z_best = rp.z(q0, START_MARGIN).reshape(1, T * n)
    for w in cfg.w_hinge:
        step = LbfgsStep(evaluate_at(w), lbfgs)
        st0 = step.start(z_best)
        st, _ = step.run(st0, lbfgs.max_iter, lbfgs.check_every)
        if bool(torch.isfinite(st.f).all()) and float(st.f[0]) <= float(st0.f[0]):  # never accept a worse path
            z_best = st.z
    # Each round ends no worse than it started at its own weight; the path returned is also no
    # worse than q0 at the final (steepest) weight, or it is q0.
    evaluate = evaluate_at(cfg.w_hinge[-1] if cfg.w_hinge else 0.0)
    if not float(evaluate(z_best)[0][0]) <= float(evaluate(z_start)[0][0]):
        return q0  # itself: q(z(q0)) differs from q0 by rounding
    return model.clamp(rp.q(z_best.view(T, n)))


def retime(
    q_rad: np.ndarray,
    t_s: np.ndarray,
    v_max: np.ndarray,
    continuous: np.ndarray,
    t_prev_out: float | None = None,
    q_prev: np.ndarray | None = None,
    t_prev: float | None = None,
) -> np.ndarray:
    """New frame times: each step takes ``max(source dt, max_j |dq_j| / v_j)``.

    The poses are kept; only the clock between them stretches where the robot needs longer
    than the human took. ``t_prev_out``: output time of the last committed frame
    (``q_prev``, source time ``t_prev``). NaN rows are gaps that keep their source duration.
    """
    t_out = np.empty_like(np.asarray(t_s, dtype=np.float64))
    ref, ref_t, ref_out = q_prev, t_prev, t_prev_out
    for k in range(len(t_s)):
        if ref_t is None:
            t_out[k] = t_s[k]
        else:
            dt = float(t_s[k]) - float(ref_t)
            need = 0.0
            if np.isfinite(q_rad[k]).all() and ref is not None and np.isfinite(ref).all():
                d = np.abs(joint_steps(np.stack([ref, q_rad[k]]), continuous)[0])
                need = float((d / v_max).max())
            t_out[k] = ref_out + max(dt, need)
        if np.isfinite(q_rad[k]).all() or ref is None:
            ref = q_rad[k]
        ref_t, ref_out = t_s[k], t_out[k]
    return t_out


def enforce_velocity(
    q_rad: np.ndarray,
    t_s: np.ndarray,
    v_max: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    q_prev: np.ndarray | None = None,
    t_prev: float | None = None,
) -> tuple[np.ndarray, int]:
    """Forward pass: clip every step to ``v_max * dt``. Returns ``(q, frames changed)``.

    Each clipped point lies on the segment between two in-limit points, so it is within
    the limits too. NaN rows are gaps and stay NaN.
    """
    q = q_rad.copy()
    ref, ref_t = q_prev, t_prev
    changed = 0
    for t in range(len(q)):
        if not np.isfinite(q[t]).all():
            continue
        if ref is not None and ref_t is not None and np.isfinite(ref).all():
            step = v_max * max(float(t_s[t]) - float(ref_t), 0.0)
            d = q[t] - ref
            dc = np.clip(d, -step, step)
            if np.any(np.abs(dc - d) > 0):
                q[t] = np.clip(ref + dc, lower, upper)
                changed += 1
        ref, ref_t = q[t], t_s[t]
    return q, changed
