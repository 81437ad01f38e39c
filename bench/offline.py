"""Offline benchmark: a long reachable sequence solved frame by frame (reference) and all at once (ours).

- ``reference``: the JAX/PyRoki reference's per-frame SLSQP, warm-started from the previous
  frame (the first from ``q(0)``), its loss and settings: frames/s over the whole sequence.
- ``multistart``: our batched multi-start (K starts per frame, the home pose and K-1 random
  in-limit starts, no warm start and no information between frames) on the same reference
  loss, in chunks of ``chunk`` frames: frames/s over the whole sequence (after a warm-up on one
  chunk), and per frame whether its final loss is equal to or lower than the reference's
  (``<= reference + LOSS_TOL``).
- ``multistart_sweeps``: the multi-start with fewer iterations (``sweep_first_iters``), then
  propagation sweeps along the sequence (``solvers.lbfgs.sweep_refine``: forward, backward, ...,
  each frame re-solved from its predecessor's solution, ``sweep_iters`` iterations at most, the
  better of old and new kept, until fewer than 2 % of the frames improve in a sweep, at most
  4): K = 8 starts per frame plus 1 per sweep; the offline mode that uses the sequence, as the
  reference's warm start does.
- ``multistart_exact``: the plain multi-start on the exact loss and the robot's default chain,
  with EE errors.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..loss.terms import LossConfig, LossTerms
from ..loss.objective import ee_error_m
from ..parity.inputs import reference_args
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig, MultiStartResult, lbfgs_multistart, sweep_refine
from .config import REFERENCE_LOSS
from .workloads import stream_targets

LOSS_TOL = 1e-9  # "equal": within this of the reference's final loss


def solve_chunks(fn, model: RobotModel, targets: HumanFrames, chunk: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``fn(model, targets_chunk) -> MultiStartResult`` over ``targets`` in chunks: (q (T, dof), loss (T,), seconds)."""
    T = len(targets)
    qs, fs = [], []
    dev = model.device
    t0 = time.perf_counter()
    for a in range(0, T, chunk):
        r = fn(model, targets[a : a + chunk].to(dtype=model.dtype, device=dev))
        qs.append(r.q_rad)
        fs.append(r.terms.total)
    q = torch.cat(qs).to("cpu", torch.float64).numpy()  # the one host sync, at the end
    f = torch.cat(fs).to("cpu", torch.float64).numpy()
    return q, f, time.perf_counter() - t0


def bench_offline(
    model: RobotModel,
    loss: LossConfig,
    frames: int,
    k: int,
    chunk: int,
    ref=None,
    ref_model: RobotModel | None = None,
    lbfgs_iters: int = 60,
    backend: str = "auto",
    sweep_first_iters: int = 10,
    sweep_iters: int = 60,
) -> dict:
    """Frames/s and final losses on the long sequence (module docstring). ``ref_model``: the model
    with the reference's chain (both sides of the loss comparison use it); ``model`` (the default
    chain) runs the exact-loss part; the reference-loss part runs the reference's own loss and
    weights (``bench.config.REFERENCE_LOSS``), as the quality bench does."""
    ref_model = ref_model or model
    m_ref = ref_model
    ref_loss = REFERENCE_LOSS
    q_true, tg = stream_targets(m_ref.to(torch.float64, "cpu"), frames)
    home = m_ref.home_q()[None]
    lb = LbfgsConfig(num_starts=k, max_iter=lbfgs_iters, restart_every=20, backend=backend)
    out: dict = {"frames": frames, "k": k, "chunk": chunk}

    def ours_ref(m, t):
        return lbfgs_multistart(m, t, ref_loss, lb, seeds=home)

    solve_chunks(ours_ref, m_ref, tg[:chunk], chunk)  # warm-up (first allocations and kernel calls), not timed
    q, f, dt = solve_chunks(ours_ref, m_ref, tg, chunk)
    out["multistart"] = {"solver": f"L-BFGS K={k}, {lbfgs_iters} iterations", "loss": "reference", "seconds": dt,
                         "frames_per_s": frames / dt, "loss_median": float(np.median(f))}
    finals = {"multistart": f}
    if m_ref.device.type == "cpu" and m_ref.dtype == torch.float64 and backend in ("auto", "native"):
        lb1 = replace(lb, max_iter=sweep_first_iters)
        lbs = LbfgsConfig(max_iter=sweep_iters, restart_every=0)
        t_dev = tg.to(dtype=m_ref.dtype, device=m_ref.device)

        def ours_sweeps(m, t):
            return lbfgs_multistart(m, t, ref_loss, lb1, seeds=home)

        t0 = time.perf_counter()
        parts = [ours_sweeps(m_ref, t_dev[a : a + chunk]) for a in range(0, frames, chunk)]
        first = MultiStartResult(
            torch.cat([p.q_rad for p in parts]),
            LossTerms(*(torch.cat([getattr(p.terms, name) for p in parts]) for name in LossTerms._fields)),
            torch.cat([p.best_start for p in parts]), torch.cat([p.loss_all for p in parts]), None, max(p.iterations for p in parts),
        )  # fmt: skip
        dt_ms = time.perf_counter() - t0
        r_sw = sweep_refine(m_ref, t_dev, ref_loss, first, lbs)
        dt_sw = time.perf_counter() - t0
        f_sw = r_sw.terms.total.numpy()
        finals["multistart_sweeps"] = f_sw
        out["multistart_sweeps"] = {
            "solver": f"L-BFGS K={k}, {sweep_first_iters} iterations + {r_sw.iterations} sweeps of {sweep_iters} from the predecessor",
            "loss": "reference", "seconds": dt_sw, "frames_per_s": frames / dt_sw, "loss_median": float(np.median(f_sw)),
            "multistart_only_seconds": dt_ms, "sweeps": r_sw.iterations,
        }  # fmt: skip
    if ref is not None:
        qr = q_true[0].numpy().copy()
        f_ref = np.empty(frames)
        t0 = time.perf_counter()
        for i in range(frames):
            r = ref.solve(reference_args(tg[i]), qr, warm=i > 0)
            if r.accepted:
                qr = r.q_rad
            f_ref[i] = r.loss
        dt_ref = time.perf_counter() - t0
        # Both losses by our implementation at both solutions would agree to 1e-15 (parity);
        # the reference's own final values are used as it reports them.
        out["reference"] = {"solver": "reference SLSQP, warm-started per frame", "seconds": dt_ref,
                            "frames_per_s": frames / dt_ref, "loss_median": float(np.median(f_ref))}
        for key, fk in finals.items():
            out[key]["speedup_vs_reference"] = out[key]["frames_per_s"] / out["reference"]["frames_per_s"]
            out[key]["frac_loss_le_reference"] = float((fk <= f_ref + LOSS_TOL).mean())
            out[key]["frac_loss_lower_1e-6"] = float((fk < f_ref - 1e-6).mean())

    exact = replace(loss, kind="exact")
    home_d = model.home_q()[None]
    def ours_exact(m, t):
        return lbfgs_multistart(m, t, exact, lb, seeds=home_d)

    q_true_d, tg_d = stream_targets(model.to(torch.float64, "cpu"), frames)
    solve_chunks(ours_exact, model, tg_d[:chunk], chunk)
    q, f, dt = solve_chunks(ours_exact, model, tg_d, chunk)
    ee = ee_error_m(model.to(torch.float64, "cpu"), torch.from_numpy(q), tg_d).numpy()
    out["multistart_exact"] = {"solver": f"L-BFGS K={k}, {lbfgs_iters} iterations", "loss": "exact", "seconds": dt,
                               "frames_per_s": frames / dt, "ee_error_median_mm": float(np.median(ee) * 1e3),
                               "ee_below_1mm": float((ee < 1e-3).mean())}
    if "reference" in out:
        out["multistart_exact"]["speedup_vs_reference"] = out["multistart_exact"]["frames_per_s"] / out["reference"]["frames_per_s"]
    return out


def offline_targets(o: dict) -> list[dict]:
    if "reference" not in o:
        return []
    out = []
    for key, label in (("multistart", "multistart K=8"), ("multistart_sweeps", "multistart K=8 + sweeps")):
        m = o.get(key)
        if m is None:
            continue
        out += [
            {"target": f"offline {label} >= 20x reference frames/s", "value": m["speedup_vs_reference"], "limit": 20.0,
             "met": m["speedup_vs_reference"] >= 20.0},
            {"target": f"offline {label}: final loss <= reference on >= 99% of frames", "value": m["frac_loss_le_reference"],
             "limit": 0.99, "met": m["frac_loss_le_reference"] >= 0.99},
        ]
    return out
