"""``ocra bench``: solve latency, batch throughput and FK + gradient cost, measured in one run.

Workloads are reachable by construction: targets come from the robot's own FK (shoulder,
elbow and EE landmarks, EE orientation) along a smooth joint-space motion (the stream) or
at random in-limit configurations (the batches). Every number is printed and, with
``--json``, written with the same keys.

Sections (``BenchConfig.sections``): the quick default ``stream``, ``batch``, ``fk_grad`` and
``cold_slsqp`` below, and the performance issue's suite, which ``--compare-reference`` runs
against the JAX/PyRoki reference of parity/ in the same process: ``live`` (bench_live),
``offline`` (bench_offline), ``floor`` (bench_fk) and ``quality`` (bench_quality). The suite's
results also go to a markdown table (bench_report), and each target of the issue is listed
with its measured value and whether it is met.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from .human import HumanFrames
from .loss import LossConfig
from .objective import ee_error_m, fk_targets, ocra_loss
from .robot import RobotModel
from .robots import load_robot
from .solvers.lbfgs import LbfgsConfig, lbfgs_multistart
from .solvers.slsqp import SlsqpSolver


@dataclass(frozen=True)
class BenchConfig:
    robots: tuple[str, ...] = ("rx200", "panda")
    device: str = "cpu"
    batch_sizes: tuple[int, ...] = (1, 64, 1024, 8192)
    stream_frames: int = 300
    stream_fps: float = 30.0
    warm_ks: tuple[int, ...] = (1, 8, 32)
    warm_lbfgs_iters: int = 30
    batch_k: int = 8
    batch_iters: int = 50  # L-BFGS iterations for the throughput runs
    cold_frames: int = 100  # random targets for the cold-start comparison
    fk_repeats: int = 5
    seed: int = 0
    sections: tuple[str, ...] = ("stream", "batch", "fk_grad", "cold_slsqp")
    compare_reference: bool = False  # build the JAX/PyRoki reference (parity extra) and compare
    live_repeats: int = 3
    live_ms_iters: int = 60  # L-BFGS iterations of the live K=16 multi-start (at most)
    offline_frames: int = 10000
    offline_chunk: int = 2048
    offline_k: int = 8
    quality_random: int = 400  # random reachable targets in the quality section
    quality_clip_frames: int | None = None  # frames per motion clip (None: all)
    quality_ks: tuple[int, ...] = (1, 8, 32)
    best_of: int = 256
    motion_dir: str | None = None  # default ../shared/motion
    backend: str = "auto"  # multi-start backend in the suite (LbfgsConfig.backend)
    compile_floor: bool = False  # also time torch.compile of the fused evaluation (minutes to compile)
    quality_iters: int = 300
    quality_restart_every: int = 15
    fk_batch_sizes: tuple[int, ...] = (1, 64, 1024, 8192)


SUITE = ("live", "offline", "floor", "quality")
ALL_SECTIONS = ("stream", "batch", "fk_grad", "cold_slsqp") + SUITE


def smooth_stream(model: RobotModel, frames: int, fps: float, seed: int = 1) -> torch.Tensor:
    """``(frames, dof)`` smooth in-limit joint motion: q_mid + amp sin(2 pi f t + phase), clipped."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_np, model.upper_np
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    mid, half = (lo_f + hi_f) / 2, (hi_f - lo_f) / 2
    amp = np.minimum(0.6 * half, 1.0)
    f = rng.uniform(0.1, 0.3, model.dof)
    phase = rng.uniform(0, 6, model.dof)
    t = np.arange(frames)[:, None] / fps
    q = np.clip(mid + amp * np.sin(2 * np.pi * f * t + phase), lo, hi)
    return torch.tensor(q, dtype=model.dtype, device=model.device)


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
    """FK + loss + gradient time per configuration against batch size."""
    out = {}
    g = torch.Generator().manual_seed(cfg.seed + 1)
    for B in cfg.batch_sizes:
        q = model.random_q(B, g)
        targets = fk_targets(model, model.random_q(B, g))

        def step() -> None:
            qq = q.detach().requires_grad_(True)
            f = ocra_loss(model, qq, targets, loss).total.sum()
            torch.autograd.grad(f, qq)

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


def machine_info(device: torch.device) -> dict:
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "device": str(device),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def reference_chain_model(name: str, device) -> tuple[RobotModel, object]:
    """The robot with the chain the reference uses: its ``reference`` preset where the config has
    one (the rx200: the list its chain walk picks, SPEC section 3), else the root link in place of
    the default chain's first (shoulder) point. With the default chain, the first chain point
    *is* the target shoulder on FK targets: the reference's gradient is NaN there and its
    sanitisation zeroes the base joint's gradient, which would cripple it on every frame."""
    from .robots import load_config

    rcfg = load_config(name)
    if "reference" in getattr(rcfg, "chain_presets", {}):
        return load_robot(name, chain="reference", device=device)
    model, rcfg = load_robot(name, device=device)
    chain = (model.root_link, *model.chain_links[1:])
    m = RobotModel(
        rcfg.urdf_path(), rcfg.ee_link, root_link=rcfg.root_link, chain_links=chain,
        shoulder_link=rcfg.shoulder_link, elbow_link=rcfg.elbow_link, name=model.name, device=device,
    )  # fmt: skip
    return m, replace(rcfg, chain_links=chain)


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def run_bench(
    cfg: BenchConfig = BenchConfig(), json_path: str | Path | None = None, echo=print, markdown_path: str | Path | None = None
) -> dict:
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but torch sees no CUDA device")
    unknown = [s for s in cfg.sections if s not in ALL_SECTIONS]
    if unknown:
        raise ValueError(f"unknown bench sections {unknown}; known: {', '.join(ALL_SECTIONS)}")
    cfg_json = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}
    results = {"machine": machine_info(device), "config": cfg_json, "load_average": {"start": _load_average()}, "robots": {}}
    echo(f"ocra bench on {results['machine']['processor']} ({results['machine']['threads']} threads), device {device}, "
         f"load average {results['load_average']['start']}")
    targets: list[dict] = []
    for name in cfg.robots:
        model, rcfg = load_robot(name, device=device)
        loss = rcfg.loss
        r: dict = {"loss": loss.kind}
        if "stream" in cfg.sections:
            r["stream"] = bench_stream(model, loss, cfg)
        if "batch" in cfg.sections:
            r["batch"] = bench_batches(model, loss, cfg)
        if "fk_grad" in cfg.sections:
            r["fk_grad"] = bench_fk_grad(model, loss, cfg)
        if "cold_slsqp" in cfg.sections:
            r["cold_slsqp"] = bench_cold_slsqp(model, loss, cfg)
        if any(s in cfg.sections for s in ("stream", "batch", "fk_grad", "cold_slsqp")):
            echo(format_robot(name, model, r, cfg, loss.kind))
        if any(s in cfg.sections for s in SUITE):
            suite, t = _run_suite(name, model, rcfg, cfg, device, echo)
            r.update(suite)
            targets += [{"robot": name, **x} for x in t]
        results["robots"][name] = r
    results["targets"] = targets
    results["load_average"]["end"] = _load_average()
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(results, indent=2))
        echo(f"wrote {json_path}")
    if any(s in cfg.sections for s in SUITE):
        from .bench_report import markdown_report

        md = markdown_report(results)
        echo("\n" + md)
        if markdown_path is None and json_path is not None:
            markdown_path = Path(json_path).with_suffix(".md")
        if markdown_path is not None:
            Path(markdown_path).parent.mkdir(parents=True, exist_ok=True)
            Path(markdown_path).write_text(md)
            echo(f"wrote {markdown_path}")
    return results


def _run_suite(name: str, model: RobotModel, rcfg, cfg: BenchConfig, device, echo) -> tuple[dict, list[dict]]:
    """The performance issue's sections for one robot; (results, targets)."""
    from .bench_fk import bench_fk_grad as fk_grad_paths
    from .bench_fk import fk_floor
    from .bench_live import bench_live, live_targets
    from .bench_offline import bench_offline, offline_targets
    from .bench_quality import bench_quality, quality_targets
    from .bench_workloads import clip_targets, random_targets

    loss = rcfg.loss
    m_ref, rcfg_ref = reference_chain_model(name, device)
    ref = None
    if cfg.compare_reference:
        try:
            from .parity.compare import reference_for
        except ImportError as exc:
            raise ValueError(f"--compare-reference needs the parity extra: {exc}") from None
        ref = reference_for(m_ref.to(torch.float64, "cpu"), rcfg_ref)
    out: dict = {"reference_chain": list(m_ref.chain_links), "default_chain": list(model.chain_links)}
    targets: list[dict] = []
    if "live" in cfg.sections:
        t0 = time.perf_counter()
        live_same = bench_live(m_ref, loss, cfg.stream_frames, cfg.live_repeats, ref, cfg.live_ms_iters, cfg.backend)
        live_default = bench_live(model, loss, cfg.stream_frames, cfg.live_repeats, None, cfg.live_ms_iters, cfg.backend)
        if ref is not None:
            ref_med = live_same["solvers"]["reference_slsqp"]["median_ms"]
            for v in live_default["solvers"].values():
                v["median_vs_reference_single"] = v["median_ms"] / ref_med
        out["live"] = {"reference_chain": live_same, "default_chain": live_default}
        if ref is not None:
            t = live_targets(live_same)
            # The K=16 target is the product's multi-start (default chain, exact loss).
            ms = live_default["solvers"]["multistart_k16"]["median_vs_reference_single"]
            t = [x for x in t if "K=16" not in x["target"]]
            t.append({"target": "live multistart K=16 median <= 1x reference single-start", "value": ms, "limit": 1.0, "met": ms <= 1.0})
            targets += t
        echo(f"  {name} live: {time.perf_counter() - t0:.0f} s")
    if "offline" in cfg.sections:
        t0 = time.perf_counter()
        out["offline"] = bench_offline(model, loss, cfg.offline_frames, cfg.offline_k, cfg.offline_chunk, ref, m_ref,
                                       backend=cfg.backend)
        targets += offline_targets(out["offline"])
        echo(f"  {name} offline: {time.perf_counter() - t0:.0f} s")
    if "floor" in cfg.sections:
        t0 = time.perf_counter()
        paths = fk_grad_paths(model, loss, cfg.fk_batch_sizes, compile=cfg.compile_floor)
        big = max(cfg.fk_batch_sizes)
        floor = fk_floor(model, loss, paths, big)
        out["floor"] = {"paths": paths, "floor": floor}
        targets.append({"target": f"FK + gradient at B={big} within 3x of the floor (SIMD peak)", "value": floor["ratio_to_floor"], "limit": 3.0,
                        "met": floor["ratio_to_floor"] <= 3.0})
        echo(f"  {name} floor: {time.perf_counter() - t0:.0f} s")
    if "quality" in cfg.sections:
        t0 = time.perf_counter()
        clips = clip_targets(model, cfg.motion_dir, cfg.quality_clip_frames)
        work = {}
        if clips:
            work["clips"] = list(clips.values())
        if cfg.quality_random:
            work["random"] = [random_targets(model, cfg.quality_random, cfg.seed + 11)[1]]
        models = {"exact": model, "reference": m_ref}
        out["quality"] = bench_quality(models, loss, work, cfg.quality_ks, cfg.best_of, cfg.quality_iters, cfg.quality_restart_every,
                                       ref=ref, backend=cfg.backend)
        targets += quality_targets(out["quality"])
        echo(f"  {name} quality: {time.perf_counter() - t0:.0f} s")
    return out, targets


def format_robot(name: str, model: RobotModel, r: dict, cfg: BenchConfig, loss_kind: str) -> str:
    lines = [f"\n{name} ({model.dof} DOF), loss '{loss_kind}'"]
    lines.append(
        f"  warm-started stream, {cfg.stream_frames} frames at {cfg.stream_fps:g} fps "
        f"(L-BFGS {cfg.warm_lbfgs_iters} iterations per frame):"
    )
    lines.append(f"    {'solver':12s} {'median ms':>10s} {'p99 ms':>10s} {'EE err mm':>10s}")
    for key, v in r["stream"].items():
        lines.append(f"    {key:12s} {v['median_ms']:10.2f} {v['p99_ms']:10.2f} {v['ee_error_median_mm']:10.3f}")
    lines.append(f"  multi-start L-BFGS throughput, K={cfg.batch_k}, {cfg.batch_iters} iterations, random targets:")
    lines.append(f"    {'B':>6s} {'frames/s':>10s} {'seconds':>9s} {'EE<1mm':>8s}")
    for B, v in r["batch"].items():
        lines.append(f"    {B:>6s} {v['frames_per_s']:10.1f} {v['seconds']:9.3f} {v['ee_below_1mm']:8.3f}")
    lines.append("  FK + loss + gradient:")
    lines.append(f"    {'B':>6s} {'us/config':>10s} {'ms/call':>9s}")
    for B, v in r["fk_grad"].items():
        lines.append(f"    {B:>6s} {v['us_per_config']:10.2f} {v['ms_per_call']:9.3f}")
    c = r["cold_slsqp"]
    lines.append(
        f"  cold-start single SLSQP on {cfg.cold_frames} random targets: accepted {c['accepted']:.2f}, "
        f"EE < 1 mm {c['ee_below_1mm']:.2f}"
    )
    return "\n".join(lines)
