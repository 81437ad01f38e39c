"""Branch tracks: K IK solutions followed through a sequence of frames, each warm-started from
its own solution at the frame before, so each lane stays on one IK branch as the target moves.

The offline ``sequence`` mode takes its per-frame candidates from here (``offline/sequence.py``
chooses one branch along the clip among them). A multi-start solves each keyframe (the seeds);
every other frame costs one short warm L-BFGS per distinct lane (a warm start from the frame
before converges in a few iterations), so a frame costs a small fraction of a cold multi-start.
Two lanes that fall into one basin are duplicates: up to ``reseed_per_frame`` of them per frame
restart from a fresh random start, so the lanes keep exploring other branches along the clip.

One call of the native kernel (``ocra_track``, csrc/lbfgs.c) tracks the frames between two
keyframes. Where the kernel is not built (or the model is not a float64 CPU one), the
candidates are each frame's own multi-start instead (one batched torch solve: a solver call per
frame would be far slower there), without the continuity the tracks give.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from .. import native
from ..loss.terms import LossConfig
from ..model.branches import periodic_mask, wrap_angle
from ..model.robot import RobotModel
from ..targets.human import HumanFrames
from .lbfgs import LbfgsConfig, lbfgs_multistart, resolve_backend
from ..native.chunks import run_chunks
from .reparam import START_MARGIN, Reparam


@dataclass(frozen=True)
class TrackConfig:
    # K: per keyframe, its K best distinct solutions join each chain beside the K best distinct
    # lanes that arrive there (2 K lanes a chain, 4 K candidates a frame)
    lanes: int = 4
    key_every: int = 48  # frames between keyframes (a multi-start each); the last frame is one too
    # each distinct lane's warm solve at the next frame (max_iter: its cap; it stops on ftol first)
    warm: LbfgsConfig = LbfgsConfig(num_starts=1, max_iter=15, restart_every=0, check_every=1, ftol_rel=1e-9)
    # a lane started afresh (a duplicate's new random start); it goes on converging warm afterwards
    seed: LbfgsConfig = LbfgsConfig(num_starts=1, max_iter=40, restart_every=0, check_every=1, ftol_rel=1e-9)
    reseed_per_frame: int = 1  # duplicates started afresh per frame and direction (the others copy their original)
    dup_tol_rad: float = 1e-3  # lanes closer than this (max over joints, rad or m) are one basin
    pool: int = 1024  # random starts drawn once per call for the fresh starts
    seed_value: int = 0  # seeds the random starts: same seed, same result

    def __post_init__(self) -> None:
        if not 1 <= self.lanes <= 64:
            raise ValueError(f"lanes must be in 1..64 (the kernel's MAXK), got {self.lanes}")
        if self.key_every < 1:
            raise ValueError(f"key_every must be an integer >= 1, got {self.key_every}")
        if self.reseed_per_frame < 0 or self.pool < 1:
            raise ValueError("reseed_per_frame must be >= 0 and pool >= 1")
        if not self.dup_tol_rad >= 0:
            raise ValueError(f"dup_tol_rad must be >= 0, got {self.dup_tol_rad}")
        if self.warm.history != self.seed.history:
            raise ValueError("warm and seed must have the same history (one curvature memory per lane)")


def keyframes(T: int, every: int) -> np.ndarray:
    """Frames ``0, every, 2 every, ...`` and the last one."""
    keys = np.arange(0, T, every)
    return keys if keys[-1] == T - 1 else np.append(keys, T - 1)


def branch_candidates(
    model: RobotModel,
    targets: HumanFrames,
    loss: LossConfig,
    multistart: LbfgsConfig,
    cfg: TrackConfig = TrackConfig(),
    warm_first: np.ndarray | None = None,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Candidate solutions of every frame of ``targets`` (T,), from a forward and a backward chain
    of branch tracks with ``2 cfg.lanes`` lanes each. A multi-start (``multistart``) solves each
    keyframe; the forward chain starts at the first keyframe with its best distinct solutions and
    tracks them to the next keyframe, where the ``cfg.lanes`` best distinct lanes that arrive go
    on beside that keyframe's ``cfg.lanes`` best distinct solutions, and so on to the last frame;
    the backward chain the same from the last frame back. A branch is thus followed through
    every keyframe (no forced jump there, however many solutions the arm has for a pose), and a
    branch a keyframe finds is available from the keyframe before. ``warm_first`` (dof,): one
    more start for the first keyframe's multi-start (the last frame committed before this
    sequence). Returns ``(q (T, 4 K, dof), loss (T, 4 K), lanes started afresh)``: columns
    ``:2K`` forward, ``2K:`` backward; q within the limits."""
    T = targets.batch_shape[0]
    kw = dict(dtype=torch.float64, device="cpu")
    m64 = model.to(**kw)
    tg64 = targets.to(**kw)
    n, K = m64.dof, cfg.lanes
    if resolve_backend(replace(cfg.warm, backend=multistart.backend), m64) != "native":
        return _per_frame_candidates(model, targets, loss, multistart, warm_first)
    keys = keyframes(T, cfg.key_every)
    warm = None
    if warm_first is not None and np.isfinite(warm_first).all():  # also a start elsewhere: harmless, one of K
        warm = torch.as_tensor(warm_first, **kw).expand(len(keys), -1)
    res = lbfgs_multistart(m64, tg64[torch.as_tensor(keys)], loss, multistart, warm=warm, return_all=True)
    q_all, f_all = res.q_all.numpy(), res.loss_all.numpy()
    # compared modulo 2 pi in the duplicate tests: continuous joints and those whose range spans a
    # full turn (a +-2 pi UR joint's q and q + 2 pi are one pose: two lanes there are one branch)
    wrap = ~m64.bounded.numpy() | periodic_mask(m64)
    rp = Reparam(m64)
    z = np.zeros((T, 2, 2 * K, n))
    f = np.full((T, 2, 2 * K), np.inf)
    gen = torch.Generator().manual_seed(cfg.seed_value)
    z_pool = rp.z(m64.random_q(cfg.pool, gen).numpy(), START_MARGIN)
    obj = native.objective_for(m64, loss)
    tgt = native.target_array(tg64)
    fresh = [0, 0]

    def q_of(z_rad: np.ndarray) -> np.ndarray:  # joints of sine variables, rounding clipped off
        return np.minimum(np.maximum(rp.q(z_rad), m64.lower_np), m64.upper_np)

    def seed_row(row: int, key: int, col: int, first: bool) -> None:
        """Row ``row`` of column ``col``: the best distinct lanes that arrived there (none at the
        chain's start), as they are, then keyframe ``key``'s best distinct solutions, moved off any
        limit they sit on (``START_MARGIN``: else a joint there could never move) and scored there."""
        pick = best_distinct(q_all[key], f_all[key], 2 * K if first else K, wrap, cfg.dup_tol_rad)
        z_key = rp.z(q_all[key][pick], START_MARGIN)
        f_key = obj.loss_terms(q_of(z_key), tgt[row])[:, 0]
        f_key = np.where(np.isfinite(f_key), f_key, np.inf)
        if not first:
            keep = best_distinct(q_of(z[row, col]), f[row, col], K, wrap, cfg.dup_tol_rad)
            z_key, f_key = np.concatenate([z[row, col][keep], z_key]), np.concatenate([f[row, col][keep], f_key])
        z[row, col] = z_key
        f[row, col] = f_key

    def chain(col: int) -> None:
        order = list(range(len(keys))) if col == 0 else list(range(len(keys) - 1, -1, -1))
        cursor = np.array([col * (cfg.pool // 2)], dtype=np.int32)  # each chain its own place in the pool
        seed_row(int(keys[order[0]]), order[0], col, True)
        for i, k in zip(order[:-1], order[1:]):
            a, b = int(keys[i]), int(keys[k])
            job = np.array([[a, b, col]], dtype=np.int32)
            fresh[col] += obj.track(tgt, z, f, job, z_pool, cfg.warm, cfg.seed, cfg.reseed_per_frame, cfg.dup_tol_rad, cursor, wrap)
            seed_row(b, k, col, False)

    if T > 1:
        run_chunks(lambda a, b: [chain(c) for c in range(a, b)], 2, threads or torch.get_num_threads(), 1)
    else:
        seed_row(0, 0, 0, True)
    q = q_of(z).reshape(T, 4 * K, n)
    return q, np.where(np.isfinite(f), f, np.inf).reshape(T, 4 * K), sum(fresh)


def best_distinct(q_rad: np.ndarray, loss: np.ndarray, k: int, wrap: np.ndarray, tol: float) -> np.ndarray:
    """Indices ``(k,)`` into ``q_rad`` (M, dof) of its ``k`` lowest-loss configurations that are
    pairwise more than ``tol`` apart (max over the joints; the joints of ``wrap`` (dof,) bool
    modulo 2 pi: continuous ones, and those whose range spans a full turn), then
    (where fewer are distinct) of the best again. Greedy in order of loss: a configuration is
    taken unless its loss is not finite or it lies within ``tol`` of one taken before."""
    order = np.argsort(np.where(np.isfinite(loss), loss, np.inf), kind="stable")
    q, finite = q_rad[order], np.isfinite(loss[order]).tolist()
    d = q[:, None, :] - q[None, :, :]  # all pairs at once: M is a few dozen
    if wrap.any():
        d = np.where(wrap, wrap_angle(d), d)
    close = (np.abs(d).max(axis=-1) <= tol).tolist()
    taken: list[int] = []
    for i in range(len(order)):
        if finite[i] and not any(close[i][j] for j in taken):
            taken.append(i)
            if len(taken) == k:
                break
    pick = [int(order[i]) for i in taken]
    pick += [pick[0]] * (k - len(pick)) if pick else [int(order[0])] * k
    return np.array(pick, dtype=np.int64)


def _per_frame_candidates(model, targets, loss, multistart, warm_first) -> tuple[np.ndarray, np.ndarray, int]:
    """Without the native kernel (or off the CPU): each frame's own multi-start, all frames in one
    batched torch solve, its K solutions the candidates ``(T, K, dof)`` / ``(T, K)``. Frame after
    frame warm solves are what the tracks need, and on the torch L-BFGS they would cost a solver
    call per frame; a branch one frame's multi-start misses is then missing from that frame."""
    T = targets.batch_shape[0]
    warm = None
    if warm_first is not None and np.isfinite(warm_first).all():
        warm = torch.as_tensor(warm_first, dtype=model.dtype, device=model.device).expand(T, -1)
    res = lbfgs_multistart(model, targets, loss, multistart, warm=warm, return_all=True)
    q = res.q_all.detach().cpu().to(torch.float64).numpy()
    f = res.loss_all.detach().cpu().to(torch.float64).numpy()
    return q, np.where(np.isfinite(f), f, np.inf), 0
