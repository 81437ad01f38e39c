"""The tool frame on recorded motion: the per-frame optimum with the EE link's own axes against
the robot's declared ``tool_axes`` (``python bench/tool_axes.py [--robots panda,so101]
[--axes +z/+x,+z/+y] [--weights 0.67/0.33/1.34,0.1/2/13.4] [--step 5] [--starts 32]``).

For each robot and tool frame, every ``step``-th frame of the shared BVH clips (right arm,
torso frame, normalised onto the robot) is solved by a ``starts``-start multi-start; printed:
the orientation error (tool frame against hand frame), the approach-axis error (tool x against
the hand's x) and the EE position error, medians and p90 over all frames, and the cosines between
the robot's upper arm / forearm and the target's (median); for a five-joint arm also the floor
of its approach-axis error (:func:`approach_floor_deg`: what its wrist allows with the base where
the solution has it). ``--weights``: the loss weights
``ALPHA/BETA/GAMMA`` (chain shape, orientation, EE position) instead of the robot's own
(``loss`` in its YAML), one run per triple, each judged by the same errors: what aiming the tool
costs in hand position and arm shape (on a five-joint arm they conflict).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch


def approach_floor_deg(model, q_rad: np.ndarray, targets) -> np.ndarray | None:
    """Per frame, for a five-joint arm (a base joint, parallel pitch joints, a roll about the tool
    axis: the rx200, the SO-101), the smallest approach-axis error it can have with its base joint
    where ``q_rad`` (N, dof) has it: the angle between the hand's x and the plane the tool axis
    moves in (the plane normal to the pitch axes, which the wrist pitch turns the tool axis
    within; the roll turns about the tool axis). The pitch axis is the axis the tool x turns
    about under the wrist pitch (the last joint but one), from FK. None for other arms, and where
    the last joint does not turn about the tool axis (a tool frame other than the gripper's)."""
    from ocra_torch.model.rotations import quat_wxyz_to_matrix, quat_xyzw_to_wxyz

    if model.dof != 5:
        return None
    q = torch.as_tensor(q_rad, dtype=torch.float64)
    pitch, roll = torch.zeros(2, model.dof, dtype=torch.float64)
    pitch[-2] = roll[-1] = 1e-4
    with torch.no_grad():
        x0 = model.fk(q).R_root_ee[..., :, 0]
        if float((model.fk(q + roll).R_root_ee[..., :, 0] - x0).norm(dim=-1).max()) > 1e-9:
            return None  # the roll moves the tool x: not a five-joint arm's tool axis
        a = torch.linalg.cross(x0, model.fk(q + pitch).R_root_ee[..., :, 0])
        a = a / a.norm(dim=-1, keepdim=True)
        tg = targets.to(dtype=torch.float64, device="cpu")
        x_hand = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(tg.quat_hand_xyzw))[..., :, 0]
        s = (a * x_hand).sum(-1).abs().clamp(max=1.0)
    return np.degrees(np.arcsin(s.numpy()))


def measure(name: str, axes: tuple[str, str], step: int = 5, starts: int = 32, max_frames: int | None = None,
            weights: tuple[float, float, float] | None = None) -> dict:
    """The errors of the per-frame optimum with tool frame ``axes`` (and loss weights ``weights``:
    alpha, beta, gamma; None: the robot's own)."""
    from ocra_torch.bench.quality import errors
    from ocra_torch.bench.workloads import clip_targets
    from ocra_torch.bench.motion import arm_geometry
    from ocra_torch.robots import load_config
    from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart

    cfg = load_config(name)
    model = replace(cfg, tool_axes=axes).build(dtype=torch.float64)
    clips = clip_targets(model, max_frames=max_frames)
    loss = cfg.loss.with_weights(weights)
    ori, approach, ee, upper, fore, floor = [], [], [], [], [], []
    for tg in clips.values():
        tg = tg[::step]
        tg = tg[tg.valid_mask()]
        res = lbfgs_multistart(model, tg, loss, LbfgsConfig(num_starts=starts, max_iter=300, restart_every=15))
        q = res.q_rad.detach().numpy()
        e = errors(model, q, tg)
        g = arm_geometry(model, q, tg)
        approach.append(g["approach_deg"])
        floor.append(approach_floor_deg(model, q, tg))
        upper.append(g["upper_cos"])
        fore.append(g["fore_cos"])
        ori.append(e["orientation_deg"])
        ee.append(e["ee_m"])
    w = (loss.alpha, loss.beta, loss.gamma)
    if not ee:
        return {"robot": name, "tool_axes": axes, "weights": w, "frames": 0, "clips": 0}
    ori, approach, ee, upper, fore = map(np.concatenate, (ori, approach, ee, upper, fore))
    floor = None if any(x is None for x in floor) else np.concatenate(floor)
    return {
        "robot": name, "tool_axes": axes, "weights": w, "frames": len(ee), "clips": len(clips),
        "orientation_deg": (float(np.median(ori)), float(np.percentile(ori, 90))),
        "approach_deg": (float(np.median(approach)), float(np.percentile(approach, 90))),
        "ee_mm": float(np.median(ee) * 1e3),
        "upper_cos": float(np.median(upper)), "fore_cos": float(np.median(fore)),
        # (median, p90) of the five-joint floor, and the share of frames within 1 deg of it; None: not a five-joint arm
        "approach_floor_deg": None if floor is None else (float(np.median(floor)), float(np.percentile(floor, 90))),
        "at_floor": None if floor is None else float(np.mean(approach - floor <= 1.0)),
        "approach_minus_floor_min_deg": None if floor is None else float(np.min(approach - floor)),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    from ocra_torch.robots import load_config

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="panda,so101")
    p.add_argument("--axes", default=None, help="APPROACH/GRASP,... (default: +x/+y and each robot's own)")
    p.add_argument("--weights", default=None, help="A/B/G,...: loss weights alpha/beta/gamma to measure (default: each robot's own)")
    p.add_argument("--step", type=int, default=5, help="every STEP-th frame (default 5)")
    p.add_argument("--starts", type=int, default=32)
    p.add_argument("--max-frames", type=int, default=None, help="the first frames of each clip only")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    for name in args.robots.split(","):
        cands = [tuple(a.split("/")) for a in args.axes.split(",")] if args.axes else [("+x", "+y"), load_config(name).tool_axes]
        weights = [tuple(float(x) for x in w.split("/")) for w in args.weights.split(",")] if args.weights else [None]
        if any(w is not None and len(w) != 3 for w in weights):
            p.error(f"--weights takes ALPHA/BETA/GAMMA triples, got {args.weights!r}")
        for axes, w in ((a, b) for a in dict.fromkeys(cands) for b in weights):
            r = measure(name, axes, args.step, args.starts, args.max_frames, w)
            if not r["frames"]:
                print(f"{name} tool_axes={axes}: no clips (../shared/motion absent)")
                continue
            (om, op), (am, ap) = r["orientation_deg"], r["approach_deg"]
            a, b, g = r["weights"]
            print(f"{name} tool_axes={axes} weights={a:g}/{b:g}/{g:g}: orientation median {om:.1f} deg (p90 {op:.1f}), approach-axis "
                  f"median {am:.1f} deg (p90 {ap:.1f}), EE median {r['ee_mm']:.1f} mm, upper-arm / forearm cos {r['upper_cos']:.3f} / "
                  f"{r['fore_cos']:.3f}, {r['frames']} frames of {r['clips']} clips")  # fmt: skip
            if r["approach_floor_deg"] is not None:
                fm, fp = r["approach_floor_deg"]
                print(f"  five-joint floor of the approach-axis error (its base where the solution has it): median {fm:.1f} deg "
                      f"(p90 {fp:.1f}); within 1 deg of it on {100 * r['at_floor']:.0f} % of the frames (approach minus floor: "
                      f"min {r['approach_minus_floor_min_deg']:.2g} deg)")


if __name__ == "__main__":
    main()
