"""The built-in demo: a procedural human arm motion retargeted onto a robot, written to files.

No camera, no ROS, no downloads: the motion (reach, wave, circle) is generated, normalised
to the robot's proportions, streamed through the Retargeter frame by frame as live
teleoperation would, and the joint trajectory is written as .npz and .csv, with (when the
viz extra is installed) a rerun recording (.rrd) of the human chain and the robot and a
PNG plot of the joint angles and loss terms.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..targets.motion import ArmMotion, demo_arm_motion
from ..targets.normalize import NormalizeConfig, normalize_to_robot
from ..retargeter import Retargeter, RetargeterConfig
from ..model.robot import RobotModel
from ..io.trajectory import Trajectory, write_csv, write_npz


@dataclass(frozen=True)
class DemoOutput:
    trajectory: Trajectory
    files: dict[str, Path]
    solve_time_s: np.ndarray  # (T,)
    modes: list[str]
    wall_time_s: float
    notes: tuple[str, ...] = ()


def motion_to_frames(motion: ArmMotion, dtype: torch.dtype = torch.float64) -> HumanFrames:
    return HumanFrames.from_arrays(
        motion.p_shoulder_m, motion.p_elbow_m, motion.p_hand_m, motion.quat_hand_xyzw, motion.side, dtype=dtype
    )


def retarget_stream(
    model: RobotModel,
    targets: HumanFrames,
    t_s: np.ndarray,
    loss: LossConfig,
    cfg: RetargeterConfig = RetargeterConfig(),
) -> tuple[Trajectory, np.ndarray, list[str]]:
    """Run ``targets`` ``(T,)`` through one Retargeter, as a live stream would."""
    rt = Retargeter(model, loss, cfg)
    T, n = len(t_s), model.dof
    q = np.full((T, n), np.nan)
    cols = {c: np.full(T, np.nan) for c in ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")}
    valid = np.zeros(T, dtype=bool)
    solve_s = np.zeros(T)
    modes = []
    for k in range(T):
        r = rt.solve(targets[k], float(t_s[k]))
        solve_s[k] = r.solve_time_s
        modes.append(r.mode if r.ok else f"failed: {r.reason}")
        if r.ok:
            valid[k] = True
            q[k] = r.q_rad
            for c in cols:
                cols[c][k] = getattr(r, c)
    traj = Trajectory(model.name, model.joint_names, np.asarray(t_s, dtype=float), q, valid, **cols)
    return traj, solve_s, modes


def run_demo(
    model: RobotModel,
    out_dir: str | Path,
    loss: LossConfig,
    cfg: RetargeterConfig = RetargeterConfig(),
    fps: float = 30.0,
    duration_s: float = 8.0,
    normalize: NormalizeConfig = NormalizeConfig(),
    visuals: bool = True,
) -> DemoOutput:
    """Retarget the demo motion and write .npz, .csv and (with the viz extra) .rrd and .png."""
    t0 = time.perf_counter()
    motion = demo_arm_motion(fps=fps, duration_s=duration_s)
    human = motion_to_frames(motion)
    targets = normalize_to_robot(human, model.proportions(), normalize)
    traj, solve_s, modes = retarget_stream(model, targets, motion.t_s, loss, cfg)
    out = Path(out_dir)
    stem = f"demo_{model.name}"
    files = {
        "npz": write_npz(traj, out / f"{stem}.npz"),
        "csv": write_csv(traj, out / f"{stem}.csv"),
    }
    notes = []
    if visuals:
        try:
            from ..viz.plot import write_plot
            from ..viz.recording import write_rrd
        except ImportError as exc:  # the viz extra is not installed
            notes.append(f"no .rrd / .png: {exc}")
        else:
            terms = {c: getattr(traj, c) for c in ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")}
            extra = {"solve_time_ms": solve_s * 1e3}
            files["rrd"] = write_rrd(out / f"{stem}.rrd", model, traj.t_s, traj.q_rad, targets, terms, extra_scalars=extra)
            files["png"] = write_plot(traj, out / f"{stem}.png")
    return DemoOutput(traj, files, solve_s, modes, time.perf_counter() - t0, tuple(notes))


def format_summary(out: DemoOutput) -> str:
    tr = out.trajectory
    s = tr.summary()
    ms = out.solve_time_s * 1e3
    lines = [
        f"ocra demo: {s['frames']} frames ({s['duration_s']:.1f} s of reach / wave / circle) onto {tr.robot}",
        f"  solved        {s['valid_frames']}/{s['frames']} frames; first solve multi-start, then warm-started",
        f"  solve time    median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, first {ms[0]:.1f} ms",
        f"  EE error      median {s['ee_error_median_m'] * 1e3:.2f} mm, p95 {s['ee_error_p95_m'] * 1e3:.2f} mm "
        "(to the normalised hand target after the input filter)",
        f"  orientation   median error {s['eps_o_median'] * 180:.2f} deg",
        f"  mean loss     {s['loss_mean']:.3g}",
        f"  wall time     {out.wall_time_s:.1f} s",
    ]
    failed = [m for m in out.modes if m.startswith("failed")]
    if failed:
        lines.append(f"  {len(failed)} frame(s) without a command, e.g. {failed[0]}")
    lines += [f"  note: {n}" for n in out.notes]
    lines.append("  files:")
    lines += [f"    {kind:4s} {path}" for kind, path in out.files.items()]
    return "\n".join(lines)
