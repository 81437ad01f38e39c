"""``ocra bench``: the run of the chosen sections, one robot after another, into one JSON result.

Sections (``BenchConfig.sections``): the quick default ``stream``, ``batch``, ``fk_grad`` and
``cold_slsqp`` (``bench.quick``), and the performance issue's suite, which ``--compare-reference``
runs against the JAX/PyRoki reference of parity/ in the same process: ``live`` (``bench.live``),
``offline`` (``bench.offline``), ``floor`` (``bench.fk``) and ``quality`` (``bench.local_minima``).
The suite's results also go to a markdown table (``bench.report``), and each target of the issue
is listed with its measured value and whether it is met. Every number is printed and, with
``--json``, written with the same keys.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import torch

from ..model.robot import RobotModel
from ..robots import load_config, load_robot
from .config import ALL_SECTIONS, QUICK, REFERENCE_LOSS, SUITE, BenchConfig
from .quick import bench_batches, bench_cold_slsqp, bench_fk_grad, bench_stream, format_robot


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
    """The robot with the chain the reference uses, and its config with the reference's loss
    (``bench.config.REFERENCE_LOSS``). The chain: its ``reference`` preset where the config has
    one (the rx200: the list its chain walk picks, SPEC section 3), else the root link in place of
    the default chain's first (shoulder) point. With the default chain, the first chain point
    *is* the target shoulder on FK targets: the reference's gradient is NaN there and its
    sanitisation zeroes the base joint's gradient, which would cripple it on every frame."""
    rcfg = load_config(name)
    if "reference" in getattr(rcfg, "chain_presets", {}):
        m, rcfg = load_robot(name, chain="reference", device=device)
        return m, replace(rcfg, loss=REFERENCE_LOSS)
    model, rcfg = load_robot(name, device=device)
    chain = (model.root_link, *model.chain_links[1:])
    m = RobotModel(
        rcfg.urdf_path(), rcfg.ee_link, root_link=rcfg.root_link, chain_links=chain,
        shoulder_link=rcfg.shoulder_link, elbow_link=rcfg.elbow_link, name=model.name, device=device,
    )  # fmt: skip
    return m, replace(rcfg, chain_links=chain, loss=REFERENCE_LOSS)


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
        if any(s in cfg.sections for s in QUICK):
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
        from .report import markdown_report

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
    from .fk import fk_floor, fk_grad_paths
    from .live import bench_live, live_targets
    from .local_minima import bench_local_minima, local_minima_targets
    from .offline import bench_offline, offline_targets
    from .workloads import clip_targets, random_targets

    loss = rcfg.loss
    m_ref, rcfg_ref = reference_chain_model(name, device)
    ref = None
    if cfg.compare_reference:
        try:
            from ..parity.compare import reference_for
        except ImportError as exc:
            raise ValueError(f"--compare-reference needs the parity extra: {exc}") from None
        ref = reference_for(m_ref.to(torch.float64, "cpu"), rcfg_ref)
    out: dict = {"reference_chain": list(m_ref.chain_links), "default_chain": list(model.chain_links)}
    targets: list[dict] = []
    if "live" in cfg.sections:
        t0 = time.perf_counter()
        pause_s = cfg.live_pause_ms / 1e3
        live_same = bench_live(m_ref, rcfg_ref.loss, cfg.stream_frames, cfg.live_repeats, ref, cfg.live_ms_iters, cfg.backend, pause_s)
        live_default = bench_live(model, loss, cfg.stream_frames, cfg.live_repeats, None, cfg.live_ms_iters, cfg.backend, pause_s)
        if ref is not None:
            ref_med = live_same["solvers"]["reference_slsqp"]["median_ms"]
            for v in live_default["solvers"].values():
                v["median_vs_reference_single"] = v["median_ms"] / ref_med
        out["live"] = {"reference_chain": live_same, "default_chain": live_default}
        if ref is not None:
            # SLSQP targets on the reference chain; the K=16 multi-start and the end-to-end frame
            # are the product's (default chain, exact loss)
            targets += live_targets(live_same, live_default)
        echo(f"  {name} live: {time.perf_counter() - t0:.0f} s")
    if "offline" in cfg.sections:
        t0 = time.perf_counter()
        out["offline"] = bench_offline(model, loss, cfg.offline_frames, cfg.offline_k, cfg.offline_chunk, ref, m_ref,
                                       backend=cfg.backend)
        targets += offline_targets(out["offline"])
        echo(f"  {name} offline: {time.perf_counter() - t0:.0f} s")
    if "floor" in cfg.sections:
        t0 = time.perf_counter()
        paths = fk_grad_paths(model, loss, cfg.fk_batch_sizes)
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
        models = {"exact": (model, loss), "reference": (m_ref, rcfg_ref.loss)}
        out["quality"] = bench_local_minima(models, work, cfg.quality_ks, cfg.best_of, cfg.quality_iters, cfg.quality_restart_every,
                                            ref=ref, backend=cfg.backend)
        targets += local_minima_targets(out["quality"])
        echo(f"  {name} quality: {time.perf_counter() - t0:.0f} s")
    return out, targets
