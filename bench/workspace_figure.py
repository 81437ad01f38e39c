"""The workspace map on recorded and synthetic arms, and its figures (``python
bench/workspace_figure.py [--robots rx200,panda,ur5,so101] [--step 2] [--starts 16]
[--pitches=-45,-60] [--live] [--figures docs/img | --no-figures]``).

For each robot, each workspace map (the identity, the robot's default from its YAML, the arm
raised by ``RAISED_RPY_DEG`` and any ``--pitches`` candidate, a pitch of the arm about the robot
shoulder) and every ``step``-th
frame of the shared BVH clips (right arm, torso frame, ``direction`` normalisation), each frame
is solved by a ``starts``-start multi-start (the per-frame optimum); printed as one markdown
table row per robot and map: the share of frames with some joint at a limit (within
``AT_LIMIT_TOL_RAD``) and with the shoulder joint (the second joint) at one (also among the frames
of a hanging arm, the upper arm within ``HANGING_DEG`` of straight down); loss and EE error
(median, p90); the share of frames whose elbow or hand target lies below the robot base plane
(z < 0). Then two synthetic arms (:data:`POSES`): for the comfortable one the targets' elbow and
hand height and, solved, the EE error and the smallest distance of any joint from its limits.
Last, a table of the built-in demo motion (reach, wave, circle; ``ocra demo``'s input) solved
the same way (``2 * starts`` starts): EE error, also per phase, loss, share at a limit; with
``--live``, one of the stream ``Retargeter`` along every clip (all frames, a fresh one per clip).

With figures (default ``docs/img``), ``workspace_<robot>.png`` per robot: for the comfortable and
the relaxed arm, the human arm (side view, torso frame), and the robot's solved pose with the
targets, with the identity map, the robot's default and the arm raised by ``RAISED_RPY_DEG``.
"""

from __future__ import annotations

import argparse
import io
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

AT_LIMIT_TOL_RAD = 1e-3
HANGING_DEG = 30.0  # a hanging arm: the upper arm within this of straight down
HUMAN_UPPER_M, HUMAN_FORE_M = 0.30, 0.26  # the synthetic arm's lengths (direction mode uses only the directions)


@dataclass(frozen=True)
class ArmPose:
    """A right arm in the sagittal plane: the upper arm ``upper_fwd_deg`` forward of hanging
    straight down, the elbow flexed by ``flex_deg`` (the forearm turned up from the upper arm's
    line), the hand along the forearm with the thumb up (palm facing in)."""

    upper_fwd_deg: float
    flex_deg: float


POSES = {"comfortable": ArmPose(35.0, 90.0), "relaxed": ArmPose(0.0, 15.0)}
RAISED_RPY_DEG = (0.0, -75.0, 0.0)  # the panda's default, an option for the others (docs/robots.md)


def pose_frames(pose: ArmPose):
    """The pose as one ``HumanFrames`` frame in the torso frame (x forward, y left, z up; m)."""
    from ocra_torch.model.rotations import matrix_to_quat_xyzw_np
    from ocra_torch.targets.human import HumanFrames
    from ocra_torch.targets.motion import SHOULDER_RIGHT_M

    a_u = math.radians(pose.upper_fwd_deg - 90.0)  # elevation of the upper arm above horizontal-forward
    a_f = a_u + math.radians(pose.flex_deg)
    s = np.asarray(SHOULDER_RIGHT_M, dtype=np.float64)
    e = s + HUMAN_UPPER_M * np.array([math.cos(a_u), 0.0, math.sin(a_u)])
    x = np.array([math.cos(a_f), 0.0, math.sin(a_f)])  # wrist -> index knuckle: along the forearm
    y = np.array([-math.sin(a_f), 0.0, math.cos(a_f)])  # pinky side -> index side: thumb up
    h = e + HUMAN_FORE_M * x
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    return HumanFrames.from_arrays(s[None], e[None], h[None], matrix_to_quat_xyzw_np(R)[None])


def clip_frames(motion_dir: Path, step: int, max_frames: int | None = None):
    """Every ``step``-th valid frame of each BVH clip (right arm, torso frame), concatenated; None without clips."""
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.targets.human import HumanFrames

    parts = []
    for path in sorted(Path(motion_dir).glob("*.bvh")):
        f = load_clip(path).frames
        f = f[: max_frames or len(f)][::step]
        parts.append(f[f.valid_mask()])
    if not parts:
        return None
    fields = ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")
    return HumanFrames(*(torch.cat([getattr(p, k) for p in parts]) for k in fields))


def solve(model, loss, targets, starts: int, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """The per-frame optimum ``(q (B, dof), loss (B,))`` of a ``starts``-start multi-start, ``chunk`` frames at a time."""
    from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart

    cfg = LbfgsConfig(num_starts=starts, max_iter=300, restart_every=15)
    qs, fs = [], []
    for i in range(0, len(targets), chunk):
        res = lbfgs_multistart(model, targets[i : i + chunk], loss, cfg)
        qs.append(res.q_rad.numpy())
        fs.append(res.terms.total.numpy())
    return np.concatenate(qs), np.concatenate(fs)


def limit_margins(model, q_rad: np.ndarray) -> np.ndarray:
    """``(B, dof)`` distance of each joint from its nearer limit (rad; inf for an unlimited one)."""
    with np.errstate(invalid="ignore"):
        m = np.minimum(q_rad - model.lower_np, model.upper_np - q_rad)
    return np.where(np.isfinite(m), m, np.inf)


def measure_clips(model, loss, human, ws, starts: int) -> dict:
    """Per-frame optimum of the clip frames ``human`` under workspace map ``ws``: the table's numbers."""
    from ocra_torch.bench.quality import errors
    from ocra_torch.targets.normalize import NormalizeConfig, normalize_to_robot

    tg = normalize_to_robot(human, model.proportions(), NormalizeConfig(workspace=ws))
    q, f = solve(model, loss, tg, starts)
    at = limit_margins(model, q) <= AT_LIMIT_TOL_RAD
    ee = errors(model, q, tg)["ee_m"]
    below = (tg.p_elbow_m[:, 2] < 0) | (tg.p_hand_m[:, 2] < 0)
    upper = human.p_elbow_m - human.p_shoulder_m
    hanging = (upper[:, 2] < -math.cos(math.radians(HANGING_DEG)) * upper.norm(dim=-1)).numpy()
    return {
        "frames": len(f), "at_limit": float(at.any(1).mean()), "shoulder_limit": float(at[:, 1].mean()),
        "hanging": float(hanging.mean()), "hanging_shoulder_limit": float(at[hanging, 1].mean()) if hanging.any() else math.nan,
        "loss": (float(np.median(f)), float(np.percentile(f, 90))),
        "ee_mm": (float(np.median(ee) * 1e3), float(np.percentile(ee, 90) * 1e3)),
        "below_base": float(below.numpy().mean()),
    }  # fmt: skip


def measure_demo(model, loss, ws, starts: int) -> dict:
    """Per-frame optimum of the built-in demo motion (``targets.motion``, 8 s at 30 fps) under ``ws``,
    per phase: EE error median (mm) and the share of frames at a limit."""
    from ocra_torch.app.demo import motion_to_frames
    from ocra_torch.bench.quality import errors
    from ocra_torch.targets.motion import demo_arm_motion
    from ocra_torch.targets.normalize import NormalizeConfig, normalize_to_robot

    motion = demo_arm_motion(fps=30.0, duration_s=8.0)
    tg = normalize_to_robot(motion_to_frames(motion), model.proportions(), NormalizeConfig(workspace=ws))
    q, f = solve(model, loss, tg, starts)
    ee = errors(model, q, tg)["ee_m"] * 1e3
    at = (limit_margins(model, q) <= AT_LIMIT_TOL_RAD).any(1)
    phase = np.asarray(motion.phase)
    return {
        "ee_mm": (float(np.median(ee)), float(np.percentile(ee, 95))), "loss": float(np.median(f)), "at_limit": float(at.mean()),
        "phases_ee_mm": {p: float(np.median(ee[phase == p])) for p in ("reach", "wave", "circle")},
    }  # fmt: skip


def measure_live(model, loss, motion_dir: Path, ws) -> dict:
    """The stream ``Retargeter`` (its defaults) along each BVH clip of ``motion_dir`` (a fresh one
    per clip, at the clip's time stamps) under ``ws``: EE error of the commands and the share of
    commands at a limit."""
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.retargeter import Retargeter
    from ocra_torch.targets.normalize import NormalizeConfig, normalize_to_robot

    ee, at = [], []
    for path in sorted(Path(motion_dir).glob("*.bvh")):
        clip = load_clip(path)
        tg = normalize_to_robot(clip.frames, model.proportions(), NormalizeConfig(workspace=ws))
        rt = Retargeter(model, loss)
        for k, t_s in enumerate(clip.t_s):
            r = rt.solve(tg[k], t_s=float(t_s))
            if r.ok:
                ee.append(r.ee_error_m * 1e3)
                at.append(bool((limit_margins(model, np.asarray(r.q_rad)[None]) <= AT_LIMIT_TOL_RAD).any()))
    ee = np.asarray(ee)
    return {"commands": len(ee), "ee_mm": (float(np.median(ee)), float(np.percentile(ee, 90))), "at_limit": float(np.mean(at))}


def measure_pose(model, loss, pose: ArmPose, ws, starts: int = 64) -> dict:
    """One synthetic arm under ``ws``: its targets, the solved configuration and how far it is from the limits."""
    from ocra_torch.bench.quality import errors
    from ocra_torch.targets.normalize import NormalizeConfig, normalize_to_robot

    tg = normalize_to_robot(pose_frames(pose), model.proportions(), NormalizeConfig(workspace=ws))
    q, f = solve(model, loss, tg, starts)
    margins = limit_margins(model, q)[0]
    return {
        "targets": tg, "q_rad": q[0], "loss": float(f[0]), "ee_mm": float(errors(model, q, tg)["ee_m"][0] * 1e3),
        "margins_rad": margins, "elbow_z_m": float(tg.p_elbow_m[0, 2]), "hand_z_m": float(tg.p_hand_m[0, 2]),
    }  # fmt: skip


# ------------------------------------------------------------------------------ figure
def _path_points(model, cfg, q_rad: np.ndarray) -> np.ndarray:
    """Origins ``(n, 3)`` of the links on the root -> EE path at ``q_rad`` (the robot drawn as a stick figure)."""
    links = [model.root_link, *[n for n in model.path_links if n != model.root_link]]
    full = replace(cfg, chain_links=tuple(links), chain_presets={}).build()
    with torch.no_grad():
        return full.fk(torch.as_tensor(q_rad, dtype=torch.float64)).p_root_chain.numpy()


def render(model, cfg, loss, maps: dict, path: Path, starts: int = 64) -> Path:
    """``workspace_<robot>.png``: rows = :data:`POSES`; columns = the human arm, then the robot
    under each map of ``maps`` (label -> WorkspaceMap). Side views (x forward, z up), metres."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ocra_torch.io.atomic import atomic_write

    cols = 1 + len(maps)
    fig = Figure(figsize=(4.0 * cols, 3.8 * len(POSES)), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(POSES), cols, squeeze=False)
    fig.suptitle(f"{model.name}: the human arm and the robot's per-frame optimum (side view, x forward, z up)")
    reach = model.proportions().reach_m
    s0 = model.proportions().p_root_shoulder.numpy()
    for r, (pose_name, pose) in enumerate(POSES.items()):
        human = pose_frames(pose)
        ax = axes[r, 0]
        s, e, h = (getattr(human, k)[0].numpy() for k in ("p_shoulder_m", "p_elbow_m", "p_hand_m"))
        ax.plot([s[0], s[0]], [s[2] - 0.55, s[2] + 0.25], color="0.75", lw=6, solid_capstyle="round")  # torso
        ax.plot(*np.array([s, e, h])[:, [0, 2]].T, "o-", color="tab:orange", lw=3)
        ax.set_title(f"human, {pose_name}:\nupper arm {pose.upper_fwd_deg:g} deg forward, elbow bent {pose.flex_deg:g} deg", fontsize=9)
        ax.set_xlim(s[0] - 0.45, s[0] + 0.65)
        ax.set_ylim(s[2] - 0.65, s[2] + 0.55)
        for c, (label, ws) in enumerate(maps.items(), start=1):
            m = measure_pose(model, loss, pose, ws, starts)
            ax = axes[r, c]
            p = _path_points(model, cfg, m["q_rad"])
            tg = m["targets"]
            ax.axhspan(-2 * reach, 0.0, color="0.92", zorder=0)  # below the base plane: the table
            ax.axhline(0.0, color="0.5", lw=1)
            ax.plot(p[:, 0], p[:, 2], "o-", color="tab:blue", lw=3, ms=4, label="robot")
            t = np.array([tg.p_shoulder_m[0].numpy(), tg.p_elbow_m[0].numpy(), tg.p_hand_m[0].numpy()])
            ax.plot(t[:, 0], t[:, 2], "o--", color="tab:orange", lw=1.5, label="target arm")
            worst = int(np.argmin(m["margins_rad"]))
            ax.set_title(
                f"{label}: EE error {m['ee_mm']:.0f} mm, loss {m['loss']:.1e}\n"
                f"nearest limit: {model.joint_names[worst]} {math.degrees(m['margins_rad'][worst]):.0f} deg away",
                fontsize=9,
            )
            ax.set_xlim(s0[0] - 0.6 * reach, s0[0] + 1.1 * reach)
            ax.set_ylim(s0[2] - 1.05 * reach, s0[2] + 1.05 * reach)
            if r == 0 and c == 1:
                ax.legend(loc="upper left", fontsize="small")
    for ax in axes.flat:
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write(Path(path), lambda fh: fh.write(buf.getvalue()))
    return Path(path)


# ------------------------------------------------------------------------------ command
def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def main(argv: list[str] | None = None) -> None:
    from ocra_torch.bench.workloads import default_motion_dir
    from ocra_torch.robots import load_robot
    from ocra_torch.targets.normalize import IDENTITY, WorkspaceMap

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="rx200,panda,ur5,so101")
    p.add_argument("--step", type=int, default=2, help="every STEP-th clip frame (default 2)")
    p.add_argument("--starts", type=int, default=16, help="multi-start K per frame (default 16)")
    p.add_argument("--max-frames", type=int, default=None, help="the first frames of each clip only")
    p.add_argument("--pitches", default="", help="candidate maps to compare: pitches in degrees, e.g. -45,-60")
    p.add_argument("--motion-dir", default=None, help="BVH clips (default ../shared/motion)")
    p.add_argument("--figures", default="docs/img", help="folder for workspace_<robot>.png (default docs/img)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--live", action="store_true", help="also: the live Retargeter along every clip, frame after frame")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    human = clip_frames(Path(args.motion_dir) if args.motion_dir else default_motion_dir(), args.step, args.max_frames)
    demo_rows, live_rows = [], []
    motion_dir = Path(args.motion_dir) if args.motion_dir else default_motion_dir()
    print("| robot | map | frames | at a limit | shoulder at a limit (hanging arm) | loss median (p90) | EE mm median (p90) | "
          "elbow or hand below base | comfortable: elbow, hand z (m) | comfortable: EE mm, nearest limit |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.robots.split(","):
        model, cfg = load_robot(name)
        maps = {"identity (default)" if cfg.workspace.is_identity else "identity": IDENTITY, "default": cfg.workspace,
                f"pitch {RAISED_RPY_DEG[1]:g}": WorkspaceMap(RAISED_RPY_DEG)}  # fmt: skip
        for pitch in filter(None, args.pitches.split(",")):
            maps[f"pitch {float(pitch):g}"] = WorkspaceMap((0.0, float(pitch), 0.0))
        seen = set()
        for label, ws in maps.items():
            if ws in seen:
                continue
            seen.add(ws)
            what = label if label.startswith("identity") else f"{label} ({ws.describe()})"
            c = measure_pose(model, cfg.loss, POSES["comfortable"], ws)
            d = measure_demo(model, cfg.loss, ws, 2 * args.starts)
            ph = ", ".join(f"{k} {v:.0f}" for k, v in d["phases_ee_mm"].items())
            demo_rows.append(f"| {name} | {what} | {d['ee_mm'][0]:.1f} ({d['ee_mm'][1]:.1f}) | {ph} | {d['loss']:.2e} | "
                             f"{_pct(d['at_limit'])} |")  # fmt: skip
            worst = int(np.argmin(c["margins_rad"]))
            pose = (f"{c['elbow_z_m']:.2f}, {c['hand_z_m']:.2f} | {c['ee_mm']:.0f}, "
                    f"{model.joint_names[worst]} {math.degrees(c['margins_rad'][worst]):.0f} deg")  # fmt: skip
            if human is None:
                print(f"| {name} | {what} | 0 (no clips) | | | | | | {pose} |")
                continue
            r = measure_clips(model, cfg.loss, human, ws, args.starts)
            if args.live:
                lv = measure_live(model, cfg.loss, motion_dir, ws)
                live_rows.append(f"| {name} | {what} | {lv['commands']} | {lv['ee_mm'][0]:.1f} ({lv['ee_mm'][1]:.1f}) | "
                                 f"{_pct(lv['at_limit'])} |")  # fmt: skip
            print(f"| {name} | {what} | {r['frames']} | {_pct(r['at_limit'])} | {_pct(r['shoulder_limit'])} "
                  f"({_pct(r['hanging_shoulder_limit'])}) | "
                  f"{r['loss'][0]:.2e} ({r['loss'][1]:.2e}) | {r['ee_mm'][0]:.1f} ({r['ee_mm'][1]:.1f}) | "
                  f"{_pct(r['below_base'])} | {pose} |", flush=True)  # fmt: skip
        if not args.no_figures:
            raised = WorkspaceMap(RAISED_RPY_DEG)
            shown = {"identity" + (" (default)" if cfg.workspace.is_identity else ""): IDENTITY}
            if not cfg.workspace.is_identity:
                shown["default map"] = cfg.workspace
            if cfg.workspace != raised:
                shown[f"pitch {RAISED_RPY_DEG[1]:g}"] = raised
            out = render(model, cfg, cfg.loss, shown, Path(args.figures) / f"workspace_{name}.png")
            print(f"wrote {out}")
    print("\nThe built-in demo motion (8 s at 30 fps), per-frame optimum:\n")
    print("| robot | map | EE mm median (p95) | EE mm median by phase | loss median | at a limit |")
    print("|---|---|---|---|---|---|")
    print("\n".join(demo_rows))
    if live_rows:
        print("\nLive: the Retargeter along every clip (all frames), its commands:\n")
        print("| robot | map | commands | EE mm median (p90) | at a limit |")
        print("|---|---|---|---|---|")
        print("\n".join(live_rows))


if __name__ == "__main__":
    main()
