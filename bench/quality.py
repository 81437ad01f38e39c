"""Retargeting quality, measured: ``ocra bench --quality``.

For each workload (a target sequence on a robot) and each method (a loss kind and a solver):
how far the robot ends from the targets, how often the solver ends in a local minimum, how
often the trajectory moves faster than the URDF velocity limits, and the solve time.

Methods:
- ``reference loss + SLSQP``: the reference's loss with its weights (``bench.config.REFERENCE_LOSS``)
  and its SLSQP settings (warm-started frame after frame, maxiter 10 warm / 50 on the first
  frame, ftol 1e-4);
- ``exact loss + SLSQP``: the product's loss and SLSQP settings (ftol 1e-6), warm-started as
  the ``Retargeter`` does it (from the constant-velocity prediction of the next solution);
- ``exact loss + warm L-BFGS``: the product's live default (``Retargeter(warm_solver="auto")``,
  ``solvers/lbfgs_warm.py``): one warm L-BFGS solve per frame from the same prediction, at
  most 30 iterations (200 on a segment's cold first frame);
- ``exact loss + multi-start K``: batched multi-start L-BFGS, each frame on its own (the home
  pose and K-1 random in-limit starts), as ``ocra retarget --mode multistart`` runs it;
- ``exact loss + sequence``: ``ocra retarget --mode sequence`` (offline/).

Workloads (``ocra_torch.bench.workloads``): the robot's own FK along the named smooth joint
motion ("rx200 stream" as issue 7 defines it, "panda stream" likewise; every target reachable;
warm starts follow the stream, the first from the true q(0)), and each ../shared/motion clip
normalised onto the robot (not all reachable; warm starts restart at each clip, from home).

Local minimum: a frame whose final loss (in the method's own loss kind) exceeds the best loss
known for that frame by more than ``local_min_tol`` (1e-4); the best known is the lowest of a
``best_of``-start (256) multi-start solve of the frame and of every method's result on it.
A velocity jump is a step between consecutive frames in which some joint moves faster than
its URDF velocity limit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..targets.normalize import normalize_to_robot
from ..loss.objective import ocra_loss
from ..offline.bvh import arm_frames, read_bvh
from ..offline.retarget import RetargetConfig, retarget_targets
from ..command.metrics import velocity_violations
from ..retargeter import predict_start
from ..model.robot import RobotModel
from ..robots import load_robot
from ..model.rotations import matrix_to_quat_wxyz, quat_wxyz_to_xyzw
from ..solvers.lbfgs_warm import WarmLbfgs
from ..solvers.slsqp import REFERENCE_FTOL, SlsqpConfig, SlsqpSolver
from .config import REFERENCE_LOSS
from .local_minima import multistart_chunked, multistart_losses
from .workloads import STREAM_FPS, default_motion_dir, stream_targets


REF_SLSQP = "reference loss + SLSQP"
EXACT_SLSQP = "exact loss + SLSQP"
EXACT_WARM = "exact loss + warm L-BFGS"  # the Retargeter's default warm solve (the live product)


@dataclass(frozen=True)
class QualityConfig:
    robots: tuple[str, ...] = ("rx200", "panda")
    stream_frames: int = 300
    clips: bool = True  # also the motion clips of motion_dir, where it exists
    motion_dir: str | None = None  # default ../shared/motion
    clip_frames: int | None = None  # keep the first frames of each clip (None: all)
    best_of: int = 256  # starts of the best-known solve per frame
    best_of_iters: int = 300
    local_min_tol: float = 1e-4
    multistart_k: tuple[int, ...] = (8, 32)
    sequence: bool = True  # the offline sequence mode
    chunk_frames: int = 512  # frames per batched multi-start solve
    backend: str = "auto"  # multi-start backend (see LbfgsConfig.backend)
    seed: int = 0


@dataclass(frozen=True)
class Workload:
    name: str
    t_s: np.ndarray  # (T,) s
    targets: HumanFrames  # (T,) float64, in the robot root frame
    q_init_rad: np.ndarray  # (dof,) start of the first warm-started solve
    starts: tuple[int, ...] = (0,)  # first frame of each independent segment (clip)
    reachable: bool = False  # targets from the robot's own FK

    @property
    def frames(self) -> int:
        return len(self.t_s)


def stream_workload(model: RobotModel, frames: int = 300) -> Workload:
    q_true, tg = stream_targets(model, frames)
    t = np.arange(frames) / STREAM_FPS
    return Workload(f"{model.name} stream", t, tg, q_true[0].numpy().copy(), reachable=True)


def clips_workload(model: RobotModel, motion_dir: Path, max_frames: int | None = None) -> Workload | None:
    """Every BVH clip of ``motion_dir`` (right arm, torso frame) normalised onto ``model``, one
    after another; None when there is none."""
    paths = sorted(Path(motion_dir).glob("*.bvh"))
    if not paths:
        return None
    m64 = model.to(torch.float64, "cpu")
    ts, parts, starts, n, t_next = [], [], [], 0, 0.0
    for path in paths:
        t_clip, human = arm_frames(read_bvh(path))
        t_clip = np.asarray(t_clip, dtype=np.float64)
        if max_frames is not None:
            t_clip, human = t_clip[:max_frames], human[:max_frames]
        parts.append(normalize_to_robot(human.to(torch.float64, "cpu"), m64.proportions()))
        ts.append(t_clip - t_clip[0] + t_next)
        t_next = ts[-1][-1] + 10.0  # segments are independent: a long gap between them
        starts.append(n)
        n += len(t_clip)
    fields = ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")
    tg = HumanFrames(*(torch.cat([getattr(p, f) for p in parts]) for f in fields), side=parts[0].side)
    return Workload(f"{model.name} clips", np.concatenate(ts), tg, m64.home_q_np(), tuple(starts))


# ------------------------------------------------------------------------------ metrics
def errors(model: RobotModel, q_rad: np.ndarray, targets: HumanFrames) -> dict[str, np.ndarray]:
    """Per frame: EE position error (m), elbow error (m) and EE orientation error (deg)."""
    m64 = model.to(torch.float64, "cpu")
    q = torch.as_tensor(q_rad, dtype=torch.float64)
    tg = targets.to(dtype=torch.float64, device="cpu")
    with torch.no_grad():
        p = m64.link_positions(q, [m64.elbow_link, m64.ee_link])
        quat = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(m64.fk(q).R_root_ee))
    dot = (quat * tg.quat_hand_xyzw).sum(-1).abs().clamp(max=1.0)
    return {
        "ee_m": (p[:, 1] - tg.p_hand_m).norm(dim=-1).numpy(),
        "elbow_m": (p[:, 0] - tg.p_elbow_m).norm(dim=-1).numpy(),
        "orientation_deg": np.degrees(2 * torch.acos(dot).numpy()),
    }


def frame_losses(model: RobotModel, q_rad: np.ndarray, targets: HumanFrames, loss: LossConfig) -> np.ndarray:
    m64 = model.to(torch.float64, "cpu")
    with torch.no_grad():
        return ocra_loss(m64, torch.as_tensor(q_rad, dtype=torch.float64), targets.to(dtype=torch.float64, device="cpu"), loss).total.numpy()


def velocity_jumps(model: RobotModel, w: Workload, q_rad: np.ndarray) -> int:
    """Steps within a segment in which a joint moves faster than its URDF velocity limit."""
    bounds = list(w.starts) + [w.frames]
    wrap = ~model.bounded.cpu().numpy()
    return int(sum(
        velocity_violations(q_rad[a:b], w.t_s[a:b], model.velocity_np, wrap).sum() for a, b in zip(bounds, bounds[1:]) if b - a > 1
    ))


def _stats(a: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    return {"median": float(np.median(a) * scale), "p95": float(np.percentile(a, 95) * scale)}


# ------------------------------------------------------------------------------ methods
@dataclass
class MethodRun:
    label: str
    loss: LossConfig
    q_rad: np.ndarray  # (T, dof)
    solve_s: float  # total solve wall time
    extra: dict = field(default_factory=dict)


def run_warm_stream(model: RobotModel, w: Workload, solver, predict: bool = False) -> tuple[np.ndarray, float]:
    """A warm-started per-frame ``solver`` (``SlsqpSolver`` or ``WarmLbfgs``) frame after frame;
    each segment starts from ``q_init`` (a cold solve, except on a reachable stream, whose first
    frame starts at the true q(0)). ``predict``: each warm solve starts from the Retargeter's
    constant-velocity prediction, not the last solution."""
    tg = w.targets.to(dtype=torch.float64, device="cpu")
    q = np.empty((w.frames, model.dof))
    seg_starts = set(w.starts)
    lo, hi = model.lower_np, model.upper_np
    t0 = time.perf_counter()
    for k in range(w.frames):
        first = k in seg_starts
        if first:
            x0 = w.q_init_rad
        elif predict and k - 1 not in seg_starts:
            x0 = predict_start(q[k - 1], q[k - 2], w.t_s[k] - w.t_s[k - 1], w.t_s[k - 1] - w.t_s[k - 2], lo, hi)
        else:
            x0 = q[k - 1]
        r = solver.solve(tg[k], x0, warm=not first or w.reachable)
        q[k] = r.q_rad if r.accepted else (w.q_init_rad if first else q[k - 1])
    return q, time.perf_counter() - t0


def run_multistart(model: RobotModel, w: Workload, loss: LossConfig, k: int, cfg: QualityConfig) -> tuple[np.ndarray, float]:
    """``ocra retarget --mode multistart``'s solve (its iterations and restarts) with ``k`` starts."""
    ms = replace(RetargetConfig().multistart, num_starts=k, seed=cfg.seed, backend=cfg.backend)
    t0 = time.perf_counter()
    q, _ = multistart_chunked(model.to(torch.float64, "cpu"), w.targets, ms, loss, cfg.chunk_frames)
    return q, time.perf_counter() - t0


def run_sequence(model: RobotModel, w: Workload, loss: LossConfig) -> tuple[np.ndarray, float, dict]:
    """``ocra retarget --mode sequence`` on each segment."""
    m64 = model.to(torch.float64, "cpu")
    bounds = list(w.starts) + [w.frames]
    qs, total, clipped = [], 0.0, 0
    for a, b in zip(bounds, bounds[1:]):
        tg = w.targets[a:b]
        r = retarget_targets(m64, w.t_s[a:b], tg, tg.valid_mask().cpu().numpy(), loss, RetargetConfig(mode="sequence"))
        qs.append(r.trajectory.q_rad)
        total += r.solve_time_s
        clipped += r.velocity_clipped_frames
    return np.concatenate(qs), total, {"velocity_clipped_frames": clipped}


def evaluate(model: RobotModel, w: Workload, run: MethodRun, best: np.ndarray, tol: float, f: np.ndarray | None = None) -> dict:
    """The metrics of one method; ``f``: its per-frame losses, when already computed."""
    e = errors(model, run.q_rad, w.targets)
    f = frame_losses(model, run.q_rad, w.targets, run.loss) if f is None else f
    return {
        "loss_kind": run.loss.kind,
        "ee_error_mm": _stats(e["ee_m"], 1e3),
        "elbow_error_mm": _stats(e["elbow_m"], 1e3),
        "orientation_error_deg": _stats(e["orientation_deg"]),
        "loss_median": float(np.median(f)),
        "local_minimum_fraction": float(np.mean(f > best + tol)),
        "velocity_jumps": velocity_jumps(model, w, run.q_rad),
        "solve_ms_per_frame": 1e3 * run.solve_s / w.frames,
        **run.extra,
    }


def workload_quality(model: RobotModel, robot_loss: LossConfig, w: Workload, cfg: QualityConfig) -> dict:
    """Every method on one workload, each judged against the best loss known per frame."""
    ref = REFERENCE_LOSS
    exact = replace(robot_loss, kind="exact")
    m64 = model.to(torch.float64, "cpu")
    runs = [
        MethodRun(REF_SLSQP, ref, *run_warm_stream(m64, w, SlsqpSolver(m64, ref, SlsqpConfig(ftol=REFERENCE_FTOL)))),
        MethodRun(EXACT_SLSQP, exact, *run_warm_stream(m64, w, SlsqpSolver(m64, exact, SlsqpConfig()), predict=True)),
        MethodRun(EXACT_WARM, exact, *run_warm_stream(m64, w, WarmLbfgs(m64, exact), predict=True)),
    ]
    for k in cfg.multistart_k:
        runs.append(MethodRun(f"exact loss + multi-start K={k}", exact, *run_multistart(model, w, exact, k, cfg)))
    if cfg.sequence:
        q, s, extra = run_sequence(model, w, exact)
        runs.append(MethodRun("exact loss + sequence", exact, q, s, extra))
    losses = {r.label: frame_losses(model, r.q_rad, w.targets, r.loss) for r in runs}
    best: dict[str, np.ndarray] = {}
    for kind, lc in (("reference", ref), ("exact", exact)):
        b = multistart_losses(m64, w.targets, lc, cfg.best_of, cfg.best_of_iters, 15, cfg.backend,
                              max(8, cfg.chunk_frames * 8 // cfg.best_of), seed=cfg.seed + 1)
        for r in runs:
            if r.loss.kind == kind:
                b = np.minimum(b, losses[r.label])
        best[kind] = b
    methods = {r.label: evaluate(model, w, r, best[r.loss.kind], cfg.local_min_tol, losses[r.label]) for r in runs}
    return {"frames": w.frames, "segments": len(w.starts), "reachable": w.reachable, "methods": methods}


def run_quality(cfg: QualityConfig = QualityConfig(), echo=print) -> dict:
    """Every method on every workload: ``{"config", "workloads": {name: ...}, "targets": [...]}``."""
    out: dict = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}, "workloads": {}}
    motion_dir = Path(cfg.motion_dir) if cfg.motion_dir else default_motion_dir()
    for name in cfg.robots:
        model, rcfg = load_robot(name, dtype=torch.float64)
        works = [stream_workload(model, cfg.stream_frames)]
        if cfg.clips and motion_dir.is_dir():
            cw = clips_workload(model, motion_dir, cfg.clip_frames)
            if cw is not None:
                works.append(cw)
        for w in works:
            res = workload_quality(model, rcfg.loss, w, cfg)
            out["workloads"][w.name] = res
            echo(format_workload(w.name, res))
    out["targets"] = quality_targets(out)
    return out


def quality_targets(results: dict) -> list[dict]:
    """Issue 7's targets, each with its measured value."""
    out = []

    def add(target: str, value: float, limit: float) -> None:
        out.append({"target": target, "value": value, "limit": limit, "met": bool(value <= limit)})

    for wname, w in results["workloads"].items():
        m = w["methods"]
        if w["reachable"] and wname.startswith("rx200") and EXACT_WARM in m:
            e = m[EXACT_WARM]
            add(f"{wname}: {EXACT_WARM} EE error median (mm)", e["ee_error_mm"]["median"], 1.0)
            add(f"{wname}: {EXACT_WARM} elbow error median (mm)", e["elbow_error_mm"]["median"], 2.0)
            add(f"{wname}: {EXACT_WARM} orientation error median (deg)", e["orientation_error_deg"]["median"], 1.0)
            ratio = e["solve_ms_per_frame"] / m[REF_SLSQP]["solve_ms_per_frame"]
            add(f"{wname}: {EXACT_WARM} solve time / {REF_SLSQP}", ratio, 1.0)
        if "exact loss + multi-start K=8" in m:
            add(f"{wname}: multi-start K=8 local-minimum frames", m["exact loss + multi-start K=8"]["local_minimum_fraction"], 0.01)
        if "exact loss + sequence" in m:
            add(f"{wname}: sequence velocity jumps", m["exact loss + sequence"]["velocity_jumps"], 0)
    return out


COLUMNS = ("EE error mm (median / p95)", "elbow error mm", "orientation error deg", "local-minimum frames",
           "velocity jumps", "solve ms/frame")


def _cells(r: dict) -> list[str]:
    """One method's row, in the order of ``COLUMNS``."""
    pairs = [f"{r[k]['median']:.2f} / {r[k]['p95']:.2f}" for k in ("ee_error_mm", "elbow_error_mm", "orientation_error_deg")]
    return pairs + [f"{100 * r['local_minimum_fraction']:.1f} %", str(r["velocity_jumps"]), f"{r['solve_ms_per_frame']:.3f}"]


def format_workload(name: str, res: dict) -> str:
    widths = [max(len(c), 15) for c in COLUMNS]
    lines = [f"{name} ({res['frames']} frames):", "  " + " ".join([f"{'method':32s}", *(f"{c:>{w}s}" for c, w in zip(COLUMNS, widths))])]
    for label, r in res["methods"].items():
        lines.append("  " + " ".join([f"{label:32s}", *(f"{c:>{w}s}" for c, w in zip(_cells(r), widths))]))
    return "\n".join(lines)


def format_markdown(results: dict) -> str:
    lines = []
    for name, w in results["workloads"].items():
        lines += [
            f"### {name} ({w['frames']} frames{', every target reachable' if w['reachable'] else ''})", "",
            "| method | " + " | ".join(COLUMNS) + " |",
            "|---" * (len(COLUMNS) + 1) + "|",
        ]
        for label, r in w["methods"].items():
            lines.append(f"| {label} | " + " | ".join(_cells(r)) + " |")
        lines.append("")
    if results.get("targets"):
        lines += ["### Targets", "", "| target | measured | limit | met |", "|---|---|---|---|"]
        for t in results["targets"]:
            lines.append(f"| {t['target']} | {t['value']:.4g} | {t['limit']:g} | {'yes' if t['met'] else '**no**'} |")
        lines.append("")
    return "\n".join(lines)
