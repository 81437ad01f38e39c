"""04 - any URDF arm: load it, print its joints and proportions, retarget the demo motion onto it.

``load_robot(urdf=..., ee_link=...)`` takes the actuated joints on the root -> EE path as the
optimisation variables (mimic joints follow, continuous joints are unbounded) and picks the
links that stand for the human shoulder and elbow. The built-in demo motion (reach, wave,
circle of a human right arm) is normalised to the arm's proportions and streamed through the
``Retargeter`` frame by frame, as live teleoperation would.

    .venv/bin/python examples/04_custom_urdf_arm.py URDF --ee LINK
        [--duration 8] [--fps 30] [--out trajectory.npz]
"""

from __future__ import annotations

import argparse

import numpy as np

from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.motion import demo_arm_motion
from ocra_torch.targets.normalize import normalize_to_robot
from ocra_torch.retargeter import Retargeter
from ocra_torch.robots import load_robot
from ocra_torch.io.trajectory import TERM_COLUMNS, Trajectory, write_npz


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("urdf", help="the arm's URDF file")
    ap.add_argument("--ee", required=True, help="the end-effector link")
    ap.add_argument("--duration", type=float, default=8.0, help="demo motion length in seconds (default 8)")
    ap.add_argument("--fps", type=float, default=30.0, help="demo motion frame rate (default 30)")
    ap.add_argument("--out", default=None, help="write the joint trajectory as .npz (ocra_torch.io.trajectory format)")
    args = ap.parse_args(argv)

    model, cfg = load_robot(urdf=args.urdf, ee_link=args.ee)
    print(f"{args.urdf}: robot {model.name!r}, chain {model.root_link} -> {model.ee_link}, {model.dof} joints")
    print(f"  {'joint':24s} {'type':10s} {'lower':>8s} {'upper':>8s} {'v_max':>7s}")
    for name, kind, lo, hi, v in zip(model.joint_names, model.joint_types, model.lower_np, model.upper_np, model.velocity_np):
        print(f"  {name:24s} {kind:10s} {lo:8.4f} {hi:8.4f} {v:7.3f}")

    arm = model.proportions()  # measured on the model, never hard-coded
    s = arm.p_root_shoulder.tolist()
    print(f"  human landmarks: shoulder = {model.shoulder_link}, elbow = {model.elbow_link}, hand = {model.ee_link}")
    print(f"  proportions: shoulder at ({s[0]:.4f}, {s[1]:.4f}, {s[2]:.4f}) m, upper arm {arm.upper_arm_m:.4f} m, "
          f"forearm {arm.forearm_m:.4f} m, reach {arm.reach_m:.4f} m")

    # The demo motion: a human right arm (upper arm 0.30 m, forearm 0.26 m) in the body frame,
    # normalised to this arm's shoulder point and segment lengths.
    motion = demo_arm_motion(fps=args.fps, duration_s=args.duration)
    human = HumanFrames.from_arrays(motion.p_shoulder_m, motion.p_elbow_m, motion.p_hand_m, motion.quat_hand_xyzw)
    targets = normalize_to_robot(human, arm)

    rt = Retargeter(model, cfg.loss)
    T = len(motion.t_s)
    q_rad = np.full((T, model.dof), np.nan)
    cols = {c: np.full(T, np.nan) for c in TERM_COLUMNS}
    solve_ms = np.zeros(T)
    for k, t_s in enumerate(motion.t_s):  # one solve per control step
        r = rt.solve(targets[k], t_s=float(t_s))
        solve_ms[k] = 1e3 * r.solve_time_s
        if r.ok:
            q_rad[k] = r.q_rad
            for c in TERM_COLUMNS:
                cols[c][k] = getattr(r, c)
    ok = np.isfinite(q_rad).all(axis=1)
    traj = Trajectory(model.name, model.joint_names, np.asarray(motion.t_s, dtype=float), q_rad, ok, **cols)

    ee_mm = 1e3 * cols["ee_error_m"][ok]
    print(f"demo motion: {T} frames ({args.duration:g} s at {args.fps:g} fps) -> {int(ok.sum())}/{T} commanded")
    if ok.any():
        print(f"  EE error median {np.median(ee_mm):.2f} mm, p95 {np.percentile(ee_mm, 95):.2f} mm (to the normalised hand, after the input filter)")
        print(f"  loss mean {np.mean(cols['loss'][ok]):.4g}; solve median {np.median(solve_ms):.2f} ms, first {solve_ms[0]:.1f} ms")
    if args.out:
        print(f"  wrote {write_npz(traj, args.out)}")
    return 0 if ok.any() else 1


if __name__ == "__main__":
    raise SystemExit(main())
