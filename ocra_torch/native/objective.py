"""One robot and loss in the native kernel: batched evaluation, multi-start L-BFGS, sweeps, and
the one-configuration evaluators of the per-frame solvers (buffers preallocated).

Arrays are float64 on the CPU: joint values ``q`` (rad or m), sine variables ``z`` (the
L-BFGS's: ``q = c + r sin z`` for a bounded joint), targets ``(..., TARGET_SIZE)`` (``layout``).
"""

from __future__ import annotations

import ctypes
import weakref

import numpy as np
import torch

from ..model.kinematics import FIXED
from ..loss.terms import LossConfig
from ..model.robot import RobotModel
from .chunks import run_chunks
from .layout import (
    LBFGS_INTS, ROBOT_FLOAT_HEADER, ROBOT_INT_HEADER, TARGET_SIZE, TERM_FIELDS, WARM_FIELDS, lbfgs_params, pack, target_vector,
)
from .loader import dptr, iptr, require

# batched evaluations split over the C pool's threads from this many configurations per thread
_MIN_PER_THREAD = 512
_MAX_ITER = LBFGS_INTS.index("max_iter")


def _f64(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().to("cpu", torch.float64).numpy()
    return np.ascontiguousarray(a, dtype=np.float64)


_OBJECTS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def objective_for(model: RobotModel, cfg: LossConfig) -> "NativeObjective":
    """The :class:`NativeObjective` of ``(model, cfg)``, built once per model and loss."""
    per_model = _OBJECTS.setdefault(model.chain, {})
    obj = per_model.get(cfg)
    if obj is None:
        obj = per_model[cfg] = NativeObjective(model, cfg)
    return obj


def _robot_arrays(model: RobotModel, cfg: LossConfig) -> tuple[np.ndarray, np.ndarray]:
    """The robot and loss as ``ocra_init``'s ``(ip, dp)`` (ocra.h)."""
    spec = model.chain_spec
    assert all(k == FIXED or k in (1, 2) for k in spec.kind)
    chain = [model.frame_index(n) for n in model.chain_links]
    E = spec.ee_rotation_T  # R_root_tool = Rt_ee @ E: the EE alignment and the tool frame
    A, b = spec.A, spec.b
    identity = A.shape[0] == A.shape[1] and np.array_equal(A, np.eye(A.shape[0])) and not b.any()
    bounded = model.bounded.cpu().numpy()
    lo = np.where(bounded, model.lower_np, 0.0)  # continuous joints: q = z
    hi = np.where(bounded, model.upper_np, 0.0)
    ints = {
        "nf": len(spec.kind), "nth": A.shape[0], "dof": model.dof, "m": len(chain), "identity": int(identity),
        "has_cee": int(not np.array_equal(E, np.eye(3))), "reference": int(cfg.kind == "reference"),
    }  # fmt: skip
    floats = {"alpha": cfg.alpha, "beta": cfg.beta, "gamma": cfg.gamma, "k": cfg.softmin_k_per_m, "p": cfg.softmin_power}
    ip = np.concatenate([pack(ROBOT_INT_HEADER, ints, np.int32), spec.kind, spec.theta_index, chain, bounded]).astype(np.int32)
    dp = np.concatenate([
        pack(ROBOT_FLOAT_HEADER, floats, np.float64), spec.G.reshape(-1), spec.pt.reshape(-1), E.reshape(-1),
        A.reshape(-1), b, np.where(bounded, (lo + hi) / 2, 0.0), np.where(bounded, (hi - lo) / 2, 1.0),
    ]).astype(np.float64)  # fmt: skip
    return ip, dp


class NativeObjective:
    """One robot and loss in the native library: evaluation and multi-start L-BFGS."""

    def __init__(self, model: RobotModel, cfg: LossConfig) -> None:
        lib = require()
        self._lib = lib
        self._ip, self._dp = _robot_arrays(model, cfg)
        self._robot = ctypes.create_string_buffer(lib.ocra_robot_size())
        rc = lib.ocra_init(self._robot, iptr(self._ip), dptr(self._dp))
        if rc != 0:
            raise ValueError(
                f"robot too large for the native kernel (code {rc}): {len(model.chain_spec.kind)} frames, {model.dof} DOF, "
                f"{len(model.chain_links)} chain points (limits MAXF, MAXD, MAXM in csrc/ocra.h); use backend='torch'"
            )
        self.dof = model.dof

    def evaluate(
        self, q: np.ndarray, tgt: np.ndarray, threads: int | None = None, terms: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q`` ``(N, dof)``, ``tgt`` ``(N, TARGET_SIZE)`` or ``(TARGET_SIZE,)`` -> ``(L (N,), dL/dq (N, dof))``,
        and with ``terms`` also ``(eps_s, eps_o, eps_ee)`` ``(N, 3)``."""
        q = _f64(q).reshape(-1, self.dof)
        tgt = _f64(tgt)
        N = q.shape[0]
        stride = 0 if tgt.ndim == 1 else TARGET_SIZE
        f = np.empty(N)
        g = np.empty((N, self.dof))
        t = np.empty((N, len(TERM_FIELDS))) if terms else None
        # split over threads in C (ocra_eval_mt: persistent workers)
        n_threads = max(1, min(threads or torch.get_num_threads(), N // _MIN_PER_THREAD))
        self._lib.ocra_eval_mt(self._robot, N, dptr(q), dptr(tgt), stride, dptr(f), dptr(g), dptr(t), n_threads)
        return (f, g, t[:, :3]) if terms else (f, g)

    def loss_terms(self, q: np.ndarray, tgt: np.ndarray, threads: int | None = None) -> np.ndarray:
        """``q`` ``(N, dof)``, ``tgt`` ``(N, TARGET_SIZE)`` -> ``(N, 1 + len(TERM_FIELDS))``: the loss, then
        ``TERM_FIELDS`` (eps_s, eps_o, eps_ee and the EE-to-hand distance in m)."""
        q = _f64(q).reshape(-1, self.dof)
        tgt = _f64(tgt)
        N = q.shape[0]
        out = np.empty((N, 1 + len(TERM_FIELDS)))
        f, g = np.empty(N), np.empty((N, self.dof))
        t = np.empty((N, len(TERM_FIELDS)))
        n_threads = max(1, min(threads or torch.get_num_threads(), N // _MIN_PER_THREAD))
        self._lib.ocra_eval_mt(self._robot, N, dptr(q), dptr(tgt), 0 if tgt.ndim == 1 else TARGET_SIZE, dptr(f), dptr(g), dptr(t),
                               n_threads)  # fmt: skip
        out[:, 0], out[:, 1:] = f, t
        return out

    def single(self) -> "SingleEval":
        """A one-configuration evaluator with preallocated buffers (the SLSQP path)."""
        return SingleEval(self)

    def warm_step(self, cfg, lower: np.ndarray, upper: np.ndarray) -> "WarmStep":
        """The live warm step (one-start L-BFGS, clip, terms) with preallocated buffers."""
        return WarmStep(self, cfg, lower, upper)

    def lbfgs(
        self, tgt: np.ndarray, z0: np.ndarray, restart_at: list[int], z_restarts: np.ndarray | None, cfg, threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Multi-start L-BFGS in the sine variables: ``tgt`` ``(B, TARGET_SIZE)``, ``z0`` ``(B, K, dof)``,
        ``z_restarts`` ``(R, B, K, dof)``; returns ``(z (B, K, dof), L (B, K), iterations)``."""
        tgt = _f64(tgt)
        z = _f64(z0).copy()
        B, K, n = z.shape
        f = np.empty((B, K))
        ra = np.array(restart_at or [0], dtype=np.int32)
        zr = _f64(z_restarts) if restart_at else np.zeros(1)
        ip, dp = lbfgs_params(cfg, len(restart_at))
        iters = np.zeros(B, dtype=np.int32)

        def run(a: int, b: int) -> None:
            zr_a = np.ascontiguousarray(zr[:, a:b]) if restart_at else zr  # (R, B, K, n): this chunk's frames
            self._lib.ocra_lbfgs(
                self._robot, b - a, K, dptr(tgt[a:]), dptr(z[a:]), dptr(f[a:]), iptr(ra), dptr(zr_a), b - a, iptr(ip), dptr(dp),
                iptr(iters[a:]),
            )  # fmt: skip

        run_chunks(run, B, threads or torch.get_num_threads(), 1)
        return z, f, int(iters.max()) if B else 0

    def sweep(
        self, tgt: np.ndarray, z: np.ndarray, f: np.ndarray, cfg, max_passes: int = 4, min_passes: int = 2,
        settle_fraction: float = 0.02, threads: int | None = None, predecessor_only: bool = False,
    ) -> list[int]:  # fmt: skip
        """Propagate solutions along a sequence, in place: sweeps (forward, backward, ...) in which
        each frame is re-solved from its own best ``z`` (T, dof) and its predecessor's, keeping the
        lower loss ``f`` (T,); with ``predecessor_only`` from its predecessor's alone. After
        ``min_passes``, stop once fewer than ``settle_fraction`` of the frames took their
        predecessor's basin (``predecessor_only``: improved) in a sweep (at most ``max_passes``).
        The sequence is cut into one piece per thread (sweeps do not cross the cuts). Returns, per
        sweep, that count of frames."""
        tgt = _f64(tgt)
        T = z.shape[0]
        ip, dp = lbfgs_params(cfg)
        ip = np.append(ip, np.int32(predecessor_only))  # LIP_PRED_ONLY: one int after the L-BFGS ones
        improved_per_pass: list[int] = []
        for p in range(max_passes):
            step = 1 if p % 2 == 0 else -1
            counts: list[int] = []

            def run(a: int, b: int, step=step) -> None:
                counts.append(self._lib.ocra_sweep(self._robot, a, b, step, dptr(tgt), dptr(z), dptr(f), iptr(ip), dptr(dp)))

            run_chunks(run, T, threads or torch.get_num_threads(), 64)
            improved_per_pass.append(int(sum(counts)))
            if p + 1 >= min_passes and improved_per_pass[-1] < settle_fraction * T:
                break
        return improved_per_pass


    def track(
        self, tgt: np.ndarray, z: np.ndarray, f: np.ndarray, jobs: np.ndarray, z_pool: np.ndarray, warm_cfg, seed_cfg,
        reseed: int, dup_tol: float, cursors: np.ndarray, wrap: np.ndarray,
    ) -> int:  # fmt: skip
        """Branch tracks along a sequence, in place (``ocra_track`` in csrc/lbfgs.c): ``z`` (T, C, K, dof)
        sine variables and losses ``f`` (T, C, K); each job ``(first, last, column)`` of ``jobs``
        (J, 3) follows the K solved seeds of row ``first`` of its column to row ``last``, every frame
        warm-started from the one before (``warm_cfg``); up to ``reseed`` lanes per job and frame that
        duplicate another start afresh from the random starts ``z_pool`` (P, dof), each job in turn
        from its own entry of ``cursors`` (J,) int32, advanced in place (``seed_cfg``); two lanes
        are duplicates within ``dup_tol`` (max over the joints, those of ``wrap`` (dof,) bool
        modulo 2 pi). The jobs must not write the same rows of one column. Returns the number of
        lanes started afresh."""
        tgt = _f64(tgt)
        T, C, K, n = z.shape
        if not (z.flags.c_contiguous and z.dtype == np.float64 and f.shape == (T, C, K) and f.flags.c_contiguous):
            raise ValueError("track: z (T, C, K, dof) and f (T, C, K) must be C-contiguous float64 arrays")
        jobs = np.ascontiguousarray(jobs, dtype=np.int32).reshape(-1, 3)
        if not (cursors.dtype == np.int32 and cursors.shape == (len(jobs),) and cursors.flags.c_contiguous):
            raise ValueError(f"track: cursors must be a C-contiguous int32 array of shape ({len(jobs)},)")
        pool = _f64(z_pool).reshape(-1, n)
        ipw, dpw = lbfgs_params(warm_cfg)
        ips, dps = lbfgs_params(seed_cfg)
        wrap_i = np.ascontiguousarray(np.asarray(wrap, dtype=bool).reshape(n), dtype=np.int32)
        fresh = self._lib.ocra_track(self._robot, T, C, K, len(jobs), iptr(jobs), dptr(tgt), dptr(z), dptr(f), dptr(pool), len(pool),
                                     iptr(cursors), int(reseed), float(dup_tol), iptr(wrap_i), iptr(ipw), dptr(dpw), iptr(ips),
                                     dptr(dps))  # fmt: skip
        if fresh < 0:
            raise ValueError(f"ocra_track: a job outside the {T} frames / {C} columns, or {K} lanes > the kernel's MAXK (64)")
        return int(fresh)


class SingleEval:
    """``loss_and_grad(q)`` and ``terms(q)`` for one configuration against one target, buffers
    preallocated."""

    def __init__(self, obj: NativeObjective) -> None:
        self._obj = obj
        self._lib = obj._lib
        self._robot = obj._robot
        self._q = np.zeros(obj.dof)
        self._t = np.zeros(TARGET_SIZE)
        self._f = np.zeros(1)
        self._g = np.zeros(obj.dof)
        self._terms = np.zeros(len(TERM_FIELDS))
        self._pq, self._pt, self._pf, self._pg = dptr(self._q), dptr(self._t), dptr(self._f), dptr(self._g)
        self._pterms = dptr(self._terms)

    def set_target(self, s, e, h, t_xyzw) -> None:
        """Shoulder, elbow, hand (m, 3 each) and the hand quaternion x y z w."""
        target_vector(s, e, h, t_xyzw, out=self._t)

    def set_packed_target(self, tgt) -> None:
        """``tgt`` (TARGET_SIZE,): one frame's ``HumanFrames.packed()``."""
        self._t[:] = tgt

    def terms(self, q) -> tuple[float, float, float, float, float]:
        """``q`` (dof,) -> ``(L, eps_s, eps_o, eps_ee, EE-to-hand distance in m)``."""
        self._q[:] = q
        self._lib.ocra_eval(self._robot, 1, self._pq, self._pt, 0, self._pf, self._pg, self._pterms)
        return (self._f.item(), *self._terms.tolist())

    def loss_and_grad(self, q) -> tuple[float, np.ndarray]:
        """``q`` (dof,) -> ``(L, dL/dq (dof,))``."""
        self._q[:] = q
        self._lib.ocra_eval(self._robot, 1, self._pq, self._pt, 0, self._pf, self._pg, None)
        return float(self._f[0]), self._g.copy()


class WarmStep:
    """The live frame's warm step in one kernel call (``ocra_warm_step``), buffers preallocated:
    L-BFGS in the sine variables from one start against one target, no restarts; the solution
    clipped into the limits; its loss terms, and those of the previous frame's solution."""

    def __init__(self, obj: NativeObjective, cfg, lower: np.ndarray, upper: np.ndarray) -> None:
        self._lib = obj._lib
        self._robot = obj._robot
        self.dof = n = obj.dof
        self._ip, self._dp = lbfgs_params(cfg)
        self._lim = np.ascontiguousarray(np.concatenate([lower, upper]), dtype=np.float64)
        self._t = np.zeros(TARGET_SIZE)
        self._q0, self._q, self._q_prev = np.zeros(n), np.zeros(n), np.zeros(n)
        self._out = np.zeros(len(WARM_FIELDS))
        self._info = np.zeros(1, dtype=np.int32)
        self._p = {k: dptr(getattr(self, k)) for k in ("_t", "_lim", "_q0", "_q", "_q_prev", "_out", "_dp")}
        self._pip, self._pinfo = iptr(self._ip), iptr(self._info)

    def run(self, tgt, q0, margin: float, max_iter: int, q_prev=None):
        """``tgt`` (TARGET_SIZE,), start ``q0`` (dof,); ``q_prev`` (dof,): a configuration whose
        terms come back too (None: NaN there). Returns ``(q, out (WARM_FIELDS), iterations)``;
        ``q`` is a fresh array, ``out`` the step's own buffer."""
        p = self._p
        self._t[:] = tgt
        self._q0[:] = q0
        self._ip[_MAX_ITER] = max_iter
        if q_prev is not None:
            self._q_prev[:] = q_prev
        self._lib.ocra_warm_step(self._robot, p["_t"], p["_lim"], margin, p["_q0"], None if q_prev is None else p["_q_prev"],
                                 self._pip, p["_dp"], p["_q"], p["_out"], self._pinfo)  # fmt: skip
        return self._q.copy(), self._out, int(self._info[0])
