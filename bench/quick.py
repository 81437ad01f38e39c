"""The quick sections of ``ocra bench`` (its default): warm-started stream latency, batch
throughput, FK + loss + gradient cost and cold-start SLSQP, on one robot.

Workloads are reachable by construction: targets come from the robot's own FK (shoulder,
elbow and EE landmarks, EE orientation) along a smooth joint-space motion (the stream,
``parity.inputs.smooth_stream``) or at random in-limit configurations (the batches).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..loss.terms import LossConfig
from ..loss.objective import ee_error_m, fk_targets, flat_targets, loss_and_grad
from ..parity.inputs import smooth_stream
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig, lbfgs_multistart
from ..solvers.slsqp import SlsqpSolver
from .config import BenchConfig


def _stats_ms(seconds: list[float]) -> dict[str, float]:
    a = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean())}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_stream(model: RobotModel, loss: LossConfig, cfg: BenchConfig) -> dict:
    """Per-frame warm-started solve latency along a smooth reachable stream."""
    m64 = model.to(torch.float64, "cpu")
    q_true = smooth_stream(m64, cfg.stream_frames, cfg.stream_fps)
    targets = fk_targets(m64, q_true)
    out = {}

    slsqp = SlsqpSolver(m64, loss)
    q = q_true[0].numpy().copy()
    times, errs, nfev = [], [], []
    for k in range(cfg.stream_frames):
        t0 = time.perf_counter()
        r = slsqp.solve(targets[k], q, warm=k > 0)
        times.append(time.perf_counter() - t0)
        if r.accepted:
            q = r.q_rad
        nfev.append(r.nfev)
        errs.append(float(ee_error_m(m64, torch.from_numpy(q), targets[k])))
    out["slsqp"] = {**_stats_ms(times), "ee_error_median_mm": float(np.median(errs) * 1e3), "nfev_median": float(np.median(nfev))}

    tg_dev = targets.to(dtype=model.dtype, device=model.device)
    for K in cfg.warm_ks:
        lc = LbfgsConfig(num_starts=K, max_iter=cfg.warm_lbfgs_iters, restart_every=0, seed=cfg.seed)
        q = q_true[0:1].to(dtype=model.dtype, device=model.device)
        times, errs = [], []
        for k in range(cfg.stream_frames):
            _sync(model.device)
            t0 = time.perf_counter()
            r = lbfgs_multistart(model, tg_dev[k : k + 1], loss, lc, warm=q)
            q = r.q_rad
            _sync(model.device)
            times.append(time.perf_counter() - t0)
            errs.append(float(ee_error_m(model, q[0], tg_dev[k])))
        out[f"lbfgs_k{K}"] = {**_stats_ms(times), "ee_error_median_mm": float(np.median(errs) * 1e3)}
    return out


def bench_batches(model: RobotModel, loss: LossConfig, cfg: BenchConfig) -> dict:
    """Multi-start throughput (frames/s) on random reachable targets, per batch size."""
    out = {}
    g = torch.Generator().manual_seed(cfg.seed)
    lc = LbfgsConfig(num_starts=cfg.batch_k, max_iter=cfg.batch_iters, seed=cfg.seed)
    for B in cfg.batch_sizes:
        q_true = model.random_q(B, g)
        targets = fk_targets(model, q_true)
        _sync(model.device)
        t0 = time.perf_counter()
        r = lbfgs_multistart(model, targets, loss, lc)
        _sync(model.device)
        dt = time.perf_counter() - t0
        err = ee_error_m(model, r.q_rad, targets)
        out[str(B)] = {
            "frames_per_s": B / dt,
            "seconds": dt,
            "ee_below_1mm": float((err < 1e-3).double().mean()),
        }
    return out


def bench_fk_grad(model: RobotModel, loss: LossConfig, cfg: BenchConfig) -> dict:
    """FK + loss + gradient (torch, autograd: ``objective.loss_and_grad``) time per configuration against batch size."""
    out = {}
    g = torch.Generator().manual_seed(cfg.seed + 1)
    for B in cfg.batch_sizes:
        q = model.random_q(B, g)
        tg = flat_targets(fk_targets(model, model.random_q(B, g)), torch.Size([B]), B)

        def step() -> None:
            loss_and_grad(model, q, tg, loss)

        step()
        _sync(model.device)
        reps = max(cfg.fk_repeats, int(2000 / B))
        t0 = time.perf_counter()
        for _ in range(reps):
            step()
        _sync(model.device)
        dt = (time.perf_counter() - t0) / reps
        out[str(B)] = {"us_per_config": dt / B * 1e6, "ms_per_call": dt * 1e3}
    return out


def bench_cold_slsqp(model: RobotModel, loss: LossConfig, cfg: BenchConfig) -> dict:
    """Single-start SLSQP from a cold start at mid-range on random reachable targets (reported, not asserted)."""
    m64 = model.to(torch.float64, "cpu")
    g = torch.Generator().manual_seed(cfg.seed + 2)
    q_true = m64.random_q(cfg.cold_frames, g)
    targets = fk_targets(m64, q_true)
    solver = SlsqpSolver(m64, loss)
    q0 = np.where(m64.bounded.numpy(), (m64.lower_np + m64.upper_np) / 2, 0.0)
    ok, below = 0, 0
    for k in range(cfg.cold_frames):
        r = solver.solve(targets[k], q0, warm=False)
        ok += r.accepted
        below += bool(r.accepted and float(ee_error_m(m64, torch.from_numpy(r.q_rad), targets[k])) < 1e-3)
    return {"accepted": ok / cfg.cold_frames, "ee_below_1mm": below / cfg.cold_frames}


def format_robot(name: str, model: RobotModel, r: dict, cfg: BenchConfig, loss_kind: str) -> str:
    """The quick sections of ``r`` that were run, as the printed tables."""
    lines = [f"\n{name} ({model.dof} DOF), loss '{loss_kind}'"]
    if "stream" in r:
        lines.append(
            f"  warm-started stream, {cfg.stream_frames} frames at {cfg.stream_fps:g} fps "
            f"(L-BFGS {cfg.warm_lbfgs_iters} iterations per frame):"
        )
        lines.append(f"    {'solver':12s} {'median ms':>10s} {'p99 ms':>10s} {'EE err mm':>10s}")
        for key, v in r["stream"].items():
            lines.append(f"    {key:12s} {v['median_ms']:10.2f} {v['p99_ms']:10.2f} {v['ee_error_median_mm']:10.3f}")
    if "batch" in r:
        lines.append(f"  multi-start L-BFGS throughput, K={cfg.batch_k}, {cfg.batch_iters} iterations, random targets:")
        lines.append(f"    {'B':>6s} {'frames/s':>10s} {'seconds':>9s} {'EE<1mm':>8s}")
        for B, v in r["batch"].items():
            lines.append(f"    {B:>6s} {v['frames_per_s']:10.1f} {v['seconds']:9.3f} {v['ee_below_1mm']:8.3f}")
    if "fk_grad" in r:
        lines.append("  FK + loss + gradient:")
        lines.append(f"    {'B':>6s} {'us/config':>10s} {'ms/call':>9s}")
        for B, v in r["fk_grad"].items():
            lines.append(f"    {B:>6s} {v['us_per_config']:10.2f} {v['ms_per_call']:9.3f}")
    if "cold_slsqp" in r:
        c = r["cold_slsqp"]
        lines.append(
            f"  cold-start single SLSQP on {cfg.cold_frames} random targets: accepted {c['accepted']:.2f}, "
            f"EE < 1 mm {c['ee_below_1mm']:.2f}"
        )
    return "\n".join(lines)
