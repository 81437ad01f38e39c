"""``ocra bench --offline``: frames/s of each ``ocra retarget`` mode, beside the reference per-frame SLSQP.

All numbers come from one run on one machine over the same frames: the ../shared/motion
clips when given (else the built-in demo motion), normalised onto each robot. The reference
(parity/: JAX + PyRoki + SciPy SLSQP, warm-started frame after frame, its own loss and weights) is
timed after its JIT compilation, like ours after a warm-up.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..app.demo import motion_to_frames
from ..targets.human import HumanFrames
from ..targets.motion import demo_arm_motion
from ..offline.inputs import load_clip
from ..command.metrics import jerk_rms
from ..offline.retarget import RetargetConfig, prepare_targets, retarget_clip
from ..parity.inputs import reference_args
from ..robots import load_robot


def _clips(paths: list[Path]) -> list[tuple[str, np.ndarray, HumanFrames]]:
    if paths:
        out = []
        for p in paths:
            c = load_clip(p)
            out.append((Path(p).name, c.t_s, c.frames))
        return out
    m = demo_arm_motion()
    return [("demo motion", m.t_s, motion_to_frames(m))]


def _reference_fps(model, robot_cfg, targets: HumanFrames, valid: np.ndarray) -> dict:
    from ..parity.compare import reference_for
    from .config import REFERENCE_LOSS

    ref = reference_for(model, replace(robot_cfg, loss=REFERENCE_LOSS))  # its own loss and weights
    args = reference_args(targets)
    idx = np.flatnonzero(valid)
    q = model.home_q_np()
    ref.solve(tuple(a[idx[0]] for a in args), q, warm=False)  # JIT compile, not timed
    t0 = time.perf_counter()
    for k, i in enumerate(idx):
        r = ref.solve(tuple(a[i] for a in args), q, warm=k > 0)
        if r.accepted:
            q = r.q_rad
    wall = time.perf_counter() - t0
    return {"frames": int(len(idx)), "wall_s": wall, "frames_per_s": len(idx) / wall}


def bench_modes(
    robots: tuple[str, ...] = ("rx200", "panda"),
    clip_paths: list[Path] | None = None,
    device: str = "cpu",
    reference: bool = True,
    cfg: RetargetConfig = RetargetConfig(),
    echo=print,
    max_frames: int | None = None,
) -> dict:
    """frames/s and quality of every mode per robot; ``reference``: time parity/'s per-frame SLSQP too.
    ``max_frames`` keeps only the first frames of each clip (quick runs)."""
    clips = [(n, t[:max_frames], f[:max_frames]) for n, t, f in _clips(list(clip_paths or []))]
    results: dict = {"clips": [c[0] for c in clips], "frames": int(sum(len(c[1]) for c in clips)), "robots": {}}
    modes = {
        "per-frame": replace(cfg, mode="per-frame"),
        "multistart": replace(cfg, mode="multistart"),
        "sequence": replace(cfg, mode="sequence"),
        "sequence (retime)": replace(cfg, mode="sequence", sequence=replace(cfg.sequence, timing="retime")),
        "sequence (retime, jerk)": replace(cfg, mode="sequence", sequence=replace(cfg.sequence, timing="retime", retime_jerk=True)),
    }
    if torch.device(device).type == "cpu":  # the sweeps run on the native CPU kernels
        modes["multistart (sweeps 4)"] = replace(cfg, mode="multistart", sweeps=4)
    for name in robots:
        model, rcfg = load_robot(name, dtype=torch.float64, device=device)
        row: dict = {}
        # warm-up (allocations, first FK): not timed
        retarget_clip(model, clips[0][1][:8], clips[0][2][:8], rcfg.loss, replace(modes["multistart"], chunk_frames=8))
        cont = ~model.bounded.cpu().numpy()
        for mode, mcfg in modes.items():
            frames, wall, loss, ee, viol, acc, jerk, stretch, lag = 0, 0.0, [], [], 0, 0, [], [], []
            for _, t_s, fr in clips:
                r = retarget_clip(model, t_s, fr, rcfg.loss, mcfg)
                tr = r.trajectory
                frames += len(t_s)
                wall += r.solve_time_s
                loss.append(tr.loss[tr.valid])
                ee.append(tr.ee_error_m[tr.valid])
                viol += r.velocity_violations
                acc += r.acceleration_violations
                jerk.append(jerk_rms(tr.q_rad, tr.t_s, cont))
                stretch.append(r.extra.get("time_stretch", 1.0))
                lag.append(r.extra.get("lag_s", 0.0))
            row[mode] = {
                "frames_per_s": frames / wall,
                "loss_mean": float(np.concatenate(loss).mean()),
                "ee_mm_median": float(np.median(np.concatenate(ee)) * 1e3),
                "velocity_violations": int(viol),
                "acceleration_violations": int(acc),
                "jerk_rms_mean": float(np.nanmean(jerk)),  # rad/s^3, the mean over clips of each clip's RMS
                "time_stretch": [float(x) for x in stretch],
                "lag_s": [float(x) for x in lag],
            }
        if reference:
            tot_frames, tot_wall = 0, 0.0
            for _, t_s, fr in clips:
                tg, valid = prepare_targets(model.to(dtype=torch.float64, device="cpu"), fr, cfg, t_s)
                r = _reference_fps(model.to(dtype=torch.float64, device="cpu"), rcfg, tg, valid)
                tot_frames += r["frames"]
                tot_wall += r["wall_s"]
            row["reference per-frame SLSQP"] = {"frames_per_s": tot_frames / tot_wall}
        results["robots"][name] = row
        echo(format_modes(name, row))
    return results


def format_modes(robot: str, row: dict) -> str:
    ref = row.get("reference per-frame SLSQP", {}).get("frames_per_s")
    lines = [
        f"offline retargeting, {robot}:",
        f"  {'mode':28s} {'frames/s':>9s} {'x ref':>7s} {'loss mean':>10s} {'EE mm':>7s} {'v.viol':>6s} {'a.viol':>6s} "
        f"{'jerk RMS':>9s}  time stretch / lag s per clip",
    ]
    for mode, r in row.items():
        x = f"{r['frames_per_s'] / ref:7.2f}" if ref else "      -"
        if "loss_mean" not in r:
            lines.append(f"  {mode:28s} {r['frames_per_s']:9.1f} {x} {'(ref. loss)':>10s}")
            continue
        per_clip = ", ".join(f"{s:.2f}/{g:.2f}" for s, g in zip(r["time_stretch"], r["lag_s"]))
        lines.append(f"  {mode:28s} {r['frames_per_s']:9.1f} {x} {r['loss_mean']:10.4g} {r['ee_mm_median']:7.1f} "
                     f"{r['velocity_violations']:6d} {r['acceleration_violations']:6d} {r['jerk_rms_mean']:9.0f}  {per_clip}")  # fmt: skip
    return "\n".join(lines)
