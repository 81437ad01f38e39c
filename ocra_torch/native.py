"""Native CPU kernels: FK + loss + analytic gradient, and the multi-start L-BFGS, in C.

The C source (``ocra_torch.native_src``) is compiled once per machine with the system C
compiler (``gcc -O2 -march=native``; ``$CC`` if set) into a cache folder
(``$OCRA_NATIVE_CACHE``, else ``~/.cache/ocra_torch``) and loaded with ctypes; the robot and the
loss are passed as data, so one library serves every robot. Where no compiler is found or the
build fails, ``available()`` is False and every caller falls back to the tensor paths (set
``OCRA_NATIVE=0`` to force that). CPU and float64 only.

Why: on a CPU the loss and gradient of one configuration is a few thousand floating-point
operations, which the tensor paths spend far more time dispatching than computing (a
microsecond or more per operation); here one call evaluates any number of configurations,
each one in registers. Large calls are split into chunks run by a pool of Python threads (a
ctypes call releases the GIL), one per torch thread: no OpenMP runtime, whose spinning worker
threads would fight torch's own on a small machine.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from .kinematics import FIXED
from .loss import LossConfig
from .native_src import C_SOURCE
from .robot import RobotModel

_LOCK = threading.Lock()
_LIB: ctypes.CDLL | None = None
_ERROR: str | None = None
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fPIC", "-shared", "-std=c99", "-pthread", "-fopenmp-simd",
          "-fno-builtin-sin", "-fno-builtin-cos"]  # sin and cos apart: fused into a scalar sincos they do not vectorise
# libmvec (glibc's vector math) for the vectorised kernel; without it, the same loops with scalar math
_VARIANTS = ((["-lmvec"], []), (["-DOCRA_NO_MVEC"], ["-DOCRA_NO_MVEC"]))

_dptr = ctypes.POINTER(ctypes.c_double)
_iptr = ctypes.POINTER(ctypes.c_int)


def _cpu_tag() -> str:
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line
                break
    except OSError:
        pass
    return hashlib.sha256((platform.machine() + flags).encode()).hexdigest()[:12]


def _cache_dir() -> Path:
    env = os.environ.get("OCRA_NATIVE_CACHE")
    if env:
        return Path(env)
    home = Path.home() / ".cache" / "ocra_torch"
    try:
        home.mkdir(parents=True, exist_ok=True)
        return home
    except OSError:
        return Path(tempfile.gettempdir()) / "ocra_torch"


def _build() -> ctypes.CDLL:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler (gcc or $CC) found")
    key = hashlib.sha256((C_SOURCE + " ".join(_FLAGS) + repr(_VARIANTS) + cc + _cpu_tag()).encode()).hexdigest()[:16]
    folder = _cache_dir() / f"native-{key}"
    lib_path = folder / "ocra_native.so"
    if not lib_path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        src = folder / "ocra_native.c"
        src.write_text(C_SOURCE)
        tmp = folder / f"ocra_native.{os.getpid()}.so"  # build beside, then rename: safe with other processes
        errors = []
        for link, defines in _VARIANTS:
            proc = subprocess.run([cc, *_FLAGS, *defines, str(src), "-o", str(tmp), *link, "-lm"], capture_output=True, text=True)
            if proc.returncode == 0:
                break
            errors.append(proc.stderr.strip()[:2000])
        else:
            raise RuntimeError(f"{cc} failed: {errors[-1]}")
        os.replace(tmp, lib_path)
    lib = ctypes.CDLL(str(lib_path))
    lib.ocra_robot_size.restype = ctypes.c_int
    lib.ocra_init.restype = ctypes.c_int
    lib.ocra_init.argtypes = [ctypes.c_void_p, _iptr, _dptr]
    lib.ocra_eval.restype = None
    lib.ocra_eval.argtypes = [ctypes.c_void_p, ctypes.c_int, _dptr, _dptr, ctypes.c_int, _dptr, _dptr, _dptr]
    lib.ocra_eval_mt.restype = ctypes.c_int
    lib.ocra_eval_mt.argtypes = [ctypes.c_void_p, ctypes.c_int, _dptr, _dptr, ctypes.c_int, _dptr, _dptr, _dptr, ctypes.c_int]
    lib.ocra_lbfgs.restype = None
    lib.ocra_lbfgs.argtypes = [
        ctypes.c_void_p, ctypes.c_int, ctypes.c_int, _dptr, _dptr, _dptr, _iptr, _dptr, ctypes.c_int, _iptr, _dptr, _iptr,
    ]  # fmt: skip
    for name in ("ocra_peak_scalar", "ocra_peak_simd"):
        getattr(lib, name).restype = None
        getattr(lib, name).argtypes = [ctypes.c_int, ctypes.c_int, _dptr]
    lib.ocra_sweep.restype = ctypes.c_int
    lib.ocra_sweep.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int, _dptr, _dptr, _dptr, _iptr, _dptr]
    return lib


def library() -> ctypes.CDLL | None:
    """The loaded library, building it on first use; None when unavailable (see ``error()``)."""
    global _LIB, _ERROR
    if os.environ.get("OCRA_NATIVE", "1") == "0":
        return None
    with _LOCK:
        if _LIB is None and _ERROR is None:
            try:
                _LIB = _build()
            except (OSError, RuntimeError) as exc:
                _ERROR = str(exc)
    return _LIB


def available() -> bool:
    return library() is not None


def error() -> str | None:
    """Why the library is unavailable (None when it loaded)."""
    library()
    return _ERROR


def _d(a: np.ndarray | None):
    return None if a is None else a.ctypes.data_as(_dptr)


def _i(a: np.ndarray):
    return a.ctypes.data_as(_iptr)


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0


def _run_chunks(fn, total: int, threads: int, min_chunk: int) -> None:
    """``fn(start, stop)`` over ``[0, total)``: in the calling thread, or split among ``threads``."""
    global _POOL, _POOL_SIZE
    threads = max(1, min(threads, total // max(min_chunk, 1)))
    if threads <= 1:
        fn(0, total)
        return
    with _LOCK:
        if _POOL is None or _POOL_SIZE < threads:
            _POOL = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="ocra-native")
            _POOL_SIZE = threads
    bounds = np.linspace(0, total, threads + 1).round().astype(int)
    # the first chunk in the calling thread: one thread wake-up fewer (tens of us on a VM)
    futures = [_POOL.submit(fn, int(a), int(b)) for a, b in zip(bounds[1:-1], bounds[2:]) if b > a]
    try:
        fn(int(bounds[0]), int(bounds[1]))
    finally:
        for fut in futures:
            fut.result()


def _f64(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().to("cpu", torch.float64).numpy()
    return np.ascontiguousarray(a, dtype=np.float64)


def peak_rate(simd: bool, threads: int | None = None, n: int = 1 << 14, depth: int = 4096, repeats: int = 5) -> dict:
    """Operations/s of independent multiply-adds on this CPU (``ocra_peak_*``), best of ``repeats``,
    with ``threads`` threads (default torch's)."""
    lib = library()
    if lib is None:
        raise RuntimeError(f"native kernels unavailable: {error()}")
    threads = threads or torch.get_num_threads()
    fn = lib.ocra_peak_simd if simd else lib.ocra_peak_scalar
    x = np.full(n * threads, 0.5)

    def run(a: int, b: int) -> None:
        fn(b - a, depth, _d(x[a:]))

    import time

    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        _run_chunks(run, n * threads, threads, n)
        best = min(best, time.perf_counter() - t0)
    ops = 2.0 * n * threads * depth
    return {"ops_per_s": ops / best, "gops_per_s": ops / best / 1e9, "threads": threads, "simd": simd}


_OBJECTS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def objective_for(model: RobotModel, cfg: LossConfig) -> "NativeObjective":
    """The :class:`NativeObjective` of ``(model, cfg)``, built once per model and loss."""
    per_model = _OBJECTS.setdefault(model.chain, {})
    obj = per_model.get(cfg)
    if obj is None:
        obj = per_model[cfg] = NativeObjective(model, cfg)
    return obj


def target_array(target) -> np.ndarray:
    """A ``HumanFrames`` of any batch shape as the kernels' targets ``(..., 13)``, float64 on the
    CPU: shoulder, elbow, hand (m), hand quaternion x y z w."""
    fields = (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
    return torch.cat([a.detach().to("cpu", torch.float64) for a in fields], dim=-1).numpy()


def lbfgs_params(cfg, n_restarts: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An ``LbfgsConfig`` as the kernels' parameter arrays ``(ip, dp)``."""
    ip = np.array([cfg.max_iter, cfg.history, cfg.check_every, n_restarts], dtype=np.int32)
    dp = np.array([cfg.c1, cfg.backtrack, cfg.ftol_rel, cfg.ftol_abs, cfg.gtol, cfg.initial_step, cfg.restart_progress])
    return ip, dp


class NativeObjective:
    """One robot and loss in the native library: evaluation and multi-start L-BFGS."""

    def __init__(self, model: RobotModel, cfg: LossConfig) -> None:
        lib = library()
        if lib is None:
            raise RuntimeError(f"native kernels unavailable: {error()}")
        self._lib = lib
        spec = model.chain_spec
        nf = len(spec.kind)
        chain = [model.frame_index(n) for n in model.chain_links]
        C_ee = spec.C[-1]
        has_cee = not np.array_equal(C_ee, np.eye(3))
        A, b = spec.A, spec.b
        identity = A.shape[0] == A.shape[1] and np.array_equal(A, np.eye(A.shape[0])) and not b.any()
        bounded = model.bounded.cpu().numpy()
        lo = np.where(bounded, model.lower_np, 0.0)  # continuous joints: q = z
        hi = np.where(bounded, model.upper_np, 0.0)
        c = np.where(bounded, (lo + hi) / 2, 0.0)
        r = np.where(bounded, (hi - lo) / 2, 1.0)
        ip = [nf, A.shape[0], model.dof, len(chain), int(identity), int(has_cee), int(cfg.kind == "reference")]
        ip += list(spec.kind) + list(spec.theta_index) + chain + [int(x) for x in bounded]
        dp = [cfg.alpha, cfg.beta, cfg.gamma, cfg.softmin_k_per_m, cfg.softmin_power]
        dp += spec.G.reshape(-1).tolist() + spec.pt.reshape(-1).tolist() + C_ee.T.reshape(-1).tolist()
        dp += A.reshape(-1).tolist() + b.tolist() + c.tolist() + r.tolist()
        self._ip = np.array(ip, dtype=np.int32)
        self._dp = np.array(dp, dtype=np.float64)
        self._robot = ctypes.create_string_buffer(lib.ocra_robot_size())
        rc = lib.ocra_init(self._robot, _i(self._ip), _d(self._dp))
        if rc != 0:
            raise ValueError(f"robot too large for the native kernels (code {rc}): {nf} frames, {model.dof} DOF, {len(chain)} chain points")
        self.dof = model.dof
        assert all(k == FIXED or k in (1, 2) for k in spec.kind)

    def evaluate(
        self, q: np.ndarray, tgt: np.ndarray, threads: int | None = None, terms: bool = False
    ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q`` ``(N, dof)``, ``tgt`` ``(N, 13)`` or ``(13,)`` -> ``(L (N,), dL/dq (N, dof))``, and with
        ``terms`` also ``(eps_s, eps_o, eps_ee)`` ``(N, 3)``."""
        q = _f64(q).reshape(-1, self.dof)
        tgt = _f64(tgt)
        N = q.shape[0]
        stride = 0 if tgt.ndim == 1 else 13
        f = np.empty(N)
        g = np.empty((N, self.dof))
        t = np.empty((N, 3)) if terms else None

        # split over threads in C (ocra_eval_mt: persistent workers), at least 512 configurations each
        n_threads = max(1, min(threads or torch.get_num_threads(), N // 512))
        self._lib.ocra_eval_mt(self._robot, N, _d(q), _d(tgt), stride, _d(f), _d(g), None if t is None else _d(t), n_threads)
        return (f, g, t) if terms else (f, g)

    def single(self) -> "SingleEval":
        """A one-configuration evaluator with preallocated buffers (the SLSQP path)."""
        return SingleEval(self)

    def single_lbfgs(self, cfg) -> "SingleLbfgs":
        """A one-start, one-target L-BFGS with preallocated buffers (the warm per-frame solve)."""
        return SingleLbfgs(self, cfg)

    def lbfgs(
        self, tgt: np.ndarray, z0: np.ndarray, restart_at: list[int], z_restarts: np.ndarray | None, cfg, threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Multi-start L-BFGS in the sine variables: ``tgt`` ``(B, 13)``, ``z0`` ``(B, K, dof)``,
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
            zr_a = zr[:, a:b] if restart_at else zr  # (R, B, K, n): this chunk's frames
            self._lib.ocra_lbfgs(
                self._robot, b - a, K, _d(tgt[a:]), _d(z[a:]), _d(f[a:]), _i(ra), _d(np.ascontiguousarray(zr_a)) if restart_at else _d(zr),
                b - a, _i(ip), _d(dp), _i(iters[a:]),
            )  # fmt: skip

        _run_chunks(run, B, threads or torch.get_num_threads(), 1)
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
        ip = np.append(ip, np.int32(predecessor_only))
        improved_per_pass: list[int] = []
        for p in range(max_passes):
            step = 1 if p % 2 == 0 else -1
            counts: list[int] = []

            def run(a: int, b: int, step=step) -> None:
                counts.append(self._lib.ocra_sweep(self._robot, a, b, step, _d(tgt), _d(z), _d(f), _i(ip), _d(dp)))

            _run_chunks(run, T, threads or torch.get_num_threads(), 64)
            improved_per_pass.append(int(sum(counts)))
            if p + 1 >= min_passes and improved_per_pass[-1] < settle_fraction * T:
                break
        return improved_per_pass


class SingleEval:
    """``loss_and_grad(q)`` for one configuration against one target, buffers preallocated."""

    def __init__(self, obj: NativeObjective) -> None:
        self._obj = obj
        self._lib = obj._lib
        self._robot = obj._robot
        self._q = np.zeros(obj.dof)
        self._t = np.zeros(13)
        self._f = np.zeros(1)
        self._g = np.zeros(obj.dof)
        self._pq, self._pt, self._pf, self._pg = _d(self._q), _d(self._t), _d(self._f), _d(self._g)

    def set_target(self, s, e, h, t_xyzw) -> None:
        self._t[:] = (*s, *e, *h, *t_xyzw)

    def loss_and_grad(self, q) -> tuple[float, np.ndarray]:
        self._q[:] = q
        self._lib.ocra_eval(self._robot, 1, self._pq, self._pt, 0, self._pf, self._pg, None)
        return float(self._f[0]), self._g.copy()


class SingleLbfgs:
    """L-BFGS in the sine variables from one start against one target, no restarts: one kernel
    call, buffers preallocated (the per-frame cost is the iterations, not the call)."""

    def __init__(self, obj: NativeObjective, cfg) -> None:
        self._lib = obj._lib
        self._robot = obj._robot
        self.dof = obj.dof
        self._ip, self._dp = lbfgs_params(cfg)
        self._t = np.zeros(13)
        self._z = np.zeros(obj.dof)
        self._f = np.zeros(1)
        self._ra = np.zeros(1, dtype=np.int32)
        self._zr = np.zeros(1)
        self._it = np.zeros(1, dtype=np.int32)
        self._args = tuple(_d(a) if a.dtype == np.float64 else _i(a) for a in (self._t, self._z, self._f, self._ra, self._zr))
        self._pip, self._pdp, self._pit = _i(self._ip), _d(self._dp), _i(self._it)

    def set_target(self, tgt) -> None:
        """``tgt`` (13,): shoulder, elbow, hand (m), hand quaternion x y z w."""
        self._t[:] = tgt

    def solve(self, z0, max_iter: int) -> tuple[np.ndarray, float, int]:
        """From ``z0`` (dof,), at most ``max_iter`` iterations: ``(z, L, iterations)``."""
        self._z[:] = z0
        self._ip[0] = max_iter
        pt, pz, pf, pra, pzr = self._args
        self._lib.ocra_lbfgs(self._robot, 1, 1, pt, pz, pf, pra, pzr, 1, self._pip, self._pdp, self._pit)
        return self._z.copy(), float(self._f[0]), int(self._it[0])
