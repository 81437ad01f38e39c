"""Live benchmark: warm-started per-frame solves along a reachable stream, ours beside the reference.

Each solver runs the whole stream ``repeats`` times, warm-starting every frame from its own
previous solution (the first from ``q(0)``); the solvers take turns frame by frame, so load on
the machine hits them alike. Latency is the wall time of the solve call (target in, joints
out), pooled over frames and repeats. ``pause_s`` > 0: each timed call comes after that long
idle (``time.sleep``), as a live node's frame comes after the tens of milliseconds its timer
waits; the caches are then cold, and every solver's frame is slower than back to back
(docs/benchmarks.md, "Paced frames").

- ``reference_slsqp``: the JAX/PyRoki reference (parity/): SciPy SLSQP, its loss, maxiter 10
  warm (50 on the first frame), ftol 1e-4.
- ``slsqp_reference_loss``: our SLSQP with the same settings on the same (reference) loss: the
  same convergence criterion, a cheaper loss + gradient per iteration.
- ``slsqp_exact_loss``: the same on the product's default (exact) loss.
- ``slsqp_exact_loss_default``: SLSQP with the product's settings on the exact loss (ftol 1e-6).
- ``warm_lbfgs_exact_loss``: the product's live default on the exact loss (``WarmLbfgs``: one
  warm L-BFGS solve, at most 30 iterations).
- ``multistart_k16``: multi-start L-BFGS from 16 starts per frame (the warm start and 15
  random in-limit starts, new ones each frame) on the exact loss, ``live_ms_iters``
  iterations at most, no restarts (a fixed budget per frame).
- ``retargeter_end_to_end``: the product's live frame as the nodes run it, ``Retargeter.solve``
  with its defaults on the exact loss: target in, input and reach checks, the warm solve
  (multi-start on the first frame), joint and velocity limits, the command's loss terms and EE
  error out.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from ..loss.terms import LossConfig
from ..loss.objective import ee_error_m
from ..retargeter import Retargeter
from ..parity.inputs import reference_args
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig, lbfgs_multistart
from ..solvers.lbfgs_warm import WarmLbfgs
from ..solvers.slsqp import REFERENCE_FTOL, SlsqpConfig, SlsqpSolver
from .workloads import stream_targets


def latency_stats(seconds: list[float]) -> dict[str, float]:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()), "max_ms": float(a.max())}


class _Runner:
    """One solver along the stream: ``step(k)`` solves frame k from the previous solution."""

    def __init__(self, name: str, solve, q0: np.ndarray) -> None:
        self.name, self._solve, self.q0 = name, solve, q0
        self.reset()

    def reset(self) -> None:
        self.q = self.q0.copy()
        self.first = True

    def step(self, k: int) -> tuple[float, np.ndarray, float, int]:
        t0 = time.perf_counter()
        q, loss, nfev, ok = self._solve(k, self.q, not self.first)
        dt = time.perf_counter() - t0
        if ok:
            self.q = q
        self.first = False
        return dt, self.q, loss, nfev


def bench_live(model: RobotModel, loss: LossConfig, frames: int, repeats: int, ref=None, live_ms_iters: int = 60,
               backend: str = "auto", pause_s: float = 0.0) -> dict:
    """Per-frame latency and accuracy of each solver along the named stream of ``model``."""
    m64 = model.to(torch.float64, "cpu")
    q_true, tg = stream_targets(m64, frames)
    q0 = q_true[0].numpy().copy()
    runners = []
    if ref is not None:
        args = [reference_args(tg[k]) for k in range(frames)]

        def ref_solve(k, q, warm):
            r = ref.solve(args[k], q, warm=warm)
            return r.q_rad, r.loss, r.nfev, r.accepted

        runners.append(_Runner("reference_slsqp", ref_solve, q0))
    same = SlsqpConfig(ftol=REFERENCE_FTOL)  # the reference's settings on both losses
    for name, kind, cfg in (("slsqp_reference_loss", "reference", same), ("slsqp_exact_loss", "exact", same),
                            ("slsqp_exact_loss_default", "exact", SlsqpConfig())):
        solver = SlsqpSolver(m64, replace(loss, kind=kind), cfg)

        def our_solve(k, q, warm, solver=solver):
            r = solver.solve(tg[k], q, warm=warm)
            return r.q_rad, r.loss, r.nfev, r.accepted

        runners.append(_Runner(name, our_solve, q0))
    exact = replace(loss, kind="exact")
    warm_lbfgs = WarmLbfgs(m64, exact)

    def warm_lbfgs_solve(k, q, warm):
        r = warm_lbfgs.solve(tg[k], q, warm=warm)
        return r.q_rad, r.loss, r.iterations, r.accepted

    runners.append(_Runner("warm_lbfgs_exact_loss", warm_lbfgs_solve, q0))
    # the live frame straight after the warm solve and before the batched multi-start, whose
    # C worker threads spin for about a millisecond after each call (a live node runs no
    # batched solve between frames)
    retargeter = Retargeter(m64, exact)
    retargeter.warm_up()

    def retarget_solve(k, q, warm):
        if not warm:
            retargeter.reset()
        r = retargeter.solve(tg[k], t_s=k / 30.0)
        return (r.q_rad if r.ok else q), r.loss, 0, r.ok

    runners.append(_Runner("retargeter_end_to_end", retarget_solve, q0))
    ms_cfg = LbfgsConfig(num_starts=16, max_iter=live_ms_iters, restart_every=0, check_every=5, backend=backend)
    frames_t = [tg[k].unsqueeze(0) for k in range(frames)]

    def ms_solve(k, q, warm):
        r = lbfgs_multistart(m64, frames_t[k], exact, replace(ms_cfg, seed=k), warm=torch.from_numpy(q)[None])
        return r.q_rad[0].numpy(), float(r.terms.total[0]), r.iterations, True

    runners.append(_Runner("multistart_k16", ms_solve, q0))
    ms_solve(0, q0, False)  # warm-up (first-call costs)

    times = {r.name: [] for r in runners}
    last = {r.name: [None] * frames for r in runners}
    for _ in range(repeats):
        for r in runners:
            r.reset()
        for k in range(frames):
            for r in runners:
                if pause_s > 0:
                    time.sleep(pause_s)
                dt, q, f, nfev = r.step(k)
                times[r.name].append(dt)
                last[r.name][k] = (q.copy(), f, nfev)
    out = {"frames": frames, "repeats": repeats, "pause_ms": pause_s * 1e3, "solvers": {}}
    for r in runners:
        qs = torch.from_numpy(np.stack([x[0] for x in last[r.name]]))
        ee = ee_error_m(m64, qs, tg).numpy()
        out["solvers"][r.name] = {
            **latency_stats(times[r.name]),
            "ee_error_median_mm": float(np.median(ee) * 1e3),
            "ee_error_p95_mm": float(np.percentile(ee, 95) * 1e3),
            "loss_median": float(np.median([x[1] for x in last[r.name]])),
            "evaluations_median": float(np.median([x[2] for x in last[r.name]])),
        }
    s = out["solvers"]
    if "reference_slsqp" in s:
        ref_med = s["reference_slsqp"]["median_ms"]
        for name in s:
            s[name]["median_vs_reference_single"] = s[name]["median_ms"] / ref_med
    return out


def live_targets(s: dict, product: dict | None = None) -> list[dict]:
    """The issue's live targets from a ``bench_live`` result (needs the reference); the K=16 and
    end-to-end targets from ``product`` (the default chain's result, ratios to the same reference)
    where given."""
    sv = s["solvers"]
    pv = (product or s)["solvers"]
    if "reference_slsqp" not in sv:
        return []
    out = []
    same = sv["slsqp_reference_loss"]
    out.append({"target": "live SLSQP median <= 0.5x reference", "value": same["median_vs_reference_single"], "limit": 0.5,
                "met": same["median_vs_reference_single"] <= 0.5})
    out.append({"target": "live SLSQP p99 < 2 ms", "value": same["p99_ms"], "limit": 2.0, "met": same["p99_ms"] < 2.0})
    ms = pv["multistart_k16"]
    out.append({"target": "live multistart K=16 median <= 1x reference single-start", "value": ms["median_vs_reference_single"],
                "limit": 1.0, "met": ms["median_vs_reference_single"] <= 1.0})
    e2e = pv["retargeter_end_to_end"]
    out.append({"target": "live Retargeter.solve end to end median <= 0.25 ms", "value": e2e["median_ms"], "limit": 0.25,
                "met": e2e["median_ms"] <= 0.25})
    out.append({"target": "live Retargeter.solve end to end p99 <= 0.6 ms", "value": e2e["p99_ms"], "limit": 0.6,
                "met": e2e["p99_ms"] <= 0.6})
    speedup = 1.0 / e2e["median_vs_reference_single"]
    out.append({"target": "live Retargeter.solve end to end >= 20x the reference's loop (median)", "value": speedup,
                "limit": 20.0, "met": speedup >= 20.0})
    return out
