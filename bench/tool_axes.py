"""The tool frame on recorded motion: the per-frame optimum with the EE link's own axes against
the robot's declared ``tool_axes`` (``python bench/tool_axes.py [--robots panda,so101]
[--axes +z/+x,+z/+y] [--beta 0.33,2] [--step 5] [--starts 32]``).

For each robot and tool frame, every ``step``-th frame of the shared BVH clips (right arm,
torso frame, normalised onto the robot) is solved by a ``starts``-start multi-start; printed:
the orientation error (tool frame against hand frame), the approach-axis error (tool x against
the hand's x) and the EE position error, medians and p90 over all frames. ``--beta``: the
orientation term's weight of the loss instead of the robot's own (``loss.beta`` in its YAML),
one run per value, each judged by the same errors: how much hand position a better-aimed tool
costs (on a five-joint arm the two conflict).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch


def measure(name: str, axes: tuple[str, str], step: int = 5, starts: int = 32, max_frames: int | None = None,
            beta: float | None = None) -> dict:
    """The errors of the per-frame optimum with tool frame ``axes`` (and orientation weight ``beta``,
    None: the robot's own)."""
    from ocra_torch.bench.quality import errors
    from ocra_torch.bench.workloads import clip_targets
    from ocra_torch.bench.motion import arm_geometry
    from ocra_torch.robots import load_config
    from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart

    cfg = load_config(name)
    model = replace(cfg, tool_axes=axes).build(dtype=torch.float64)
    clips = clip_targets(model, max_frames=max_frames)
    loss = cfg.loss if beta is None else replace(cfg.loss, beta=beta)
    ori, approach, ee = [], [], []
    for tg in clips.values():
        tg = tg[::step]
        tg = tg[tg.valid_mask()]
        res = lbfgs_multistart(model, tg, loss, LbfgsConfig(num_starts=starts, max_iter=300, restart_every=15))
        q = res.q_rad.detach().numpy()
        e = errors(model, q, tg)
        approach.append(arm_geometry(model, q, tg)["approach_deg"])
        ori.append(e["orientation_deg"])
        ee.append(e["ee_m"])
    if not ee:
        return {"robot": name, "tool_axes": axes, "beta": loss.beta, "frames": 0, "clips": 0}
    ori, approach, ee = map(np.concatenate, (ori, approach, ee))
    return {
        "robot": name, "tool_axes": axes, "beta": loss.beta, "frames": len(ee), "clips": len(clips),
        "orientation_deg": (float(np.median(ori)), float(np.percentile(ori, 90))),
        "approach_deg": (float(np.median(approach)), float(np.percentile(approach, 90))),
        "ee_mm": float(np.median(ee) * 1e3),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    from ocra_torch.robots import load_config

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="panda,so101")
    p.add_argument("--axes", default=None, help="APPROACH/GRASP,... (default: +x/+y and each robot's own)")
    p.add_argument("--beta", default=None, help="B,...: orientation weights to measure (default: each robot's own)")
    p.add_argument("--step", type=int, default=5, help="every STEP-th frame (default 5)")
    p.add_argument("--starts", type=int, default=32)
    p.add_argument("--max-frames", type=int, default=None, help="the first frames of each clip only")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    for name in args.robots.split(","):
        cands = [tuple(a.split("/")) for a in args.axes.split(",")] if args.axes else [("+x", "+y"), load_config(name).tool_axes]
        betas = [float(b) for b in args.beta.split(",")] if args.beta else [None]
        for axes, beta in ((a, b) for a in dict.fromkeys(cands) for b in betas):
            r = measure(name, axes, args.step, args.starts, args.max_frames, beta)
            if not r["frames"]:
                print(f"{name} tool_axes={axes}: no clips (../shared/motion absent)")
                continue
            (om, op), (am, ap) = r["orientation_deg"], r["approach_deg"]
            print(f"{name} tool_axes={axes} beta={r['beta']:g}: orientation median {om:.1f} deg (p90 {op:.1f}), approach-axis median "
                  f"{am:.1f} deg (p90 {ap:.1f}), EE median {r['ee_mm']:.1f} mm, {r['frames']} frames of {r['clips']} clips")  # fmt: skip


if __name__ == "__main__":
    main()
