"""``ocra parity``: ocra-torch against the JAX/PyRoki reference, quantity by quantity, and timed.

Both sides get the same robot, the same chain-link list, the same weights and sharpness,
and the reference loss (``kind="reference"``). The JSON keys are documented in
docs/parity.md.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..loss.objective import fk_targets, ocra_loss
from ..model.robot import RobotModel
from ..robots import RobotConfig
from ..model.rotations import matrix_to_quat_wxyz, matrix_to_quat_xyzw_np
from ..solvers.slsqp import SlsqpSolver
from .inputs import reference_args, smooth_stream
from .reference import ReferenceOCRA, ReferenceSettings


def reference_for(model: RobotModel, cfg: RobotConfig) -> ReferenceOCRA:
    """The reference retargeter fed exactly what ``model`` uses."""
    lc = cfg.loss
    held = {k: float(v) for k, v in model.fixed_joints.items()}
    st = ReferenceSettings(alpha=lc.alpha, beta=lc.beta, gamma=lc.gamma, k_per_m=lc.softmin_k_per_m)
    return ReferenceOCRA(model.urdf_source, model.joint_names, model.chain_links, model.ee_link, st, held, tool_quat_wxyz(model))


def tool_quat_wxyz(model: RobotModel) -> tuple[float, float, float, float]:
    """The robot's tool frame in its EE link (``tool_axes``) as the reference's quaternion w x y z
    (the identity for a robot without one: the reference system's own EE frame)."""
    x, y, z, w = (float(v) for v in matrix_to_quat_xyzw_np(model.chain_spec.R_ee_tool))
    return w, x, y, z


def _stats(err: np.ndarray) -> dict[str, float]:
    err = np.asarray(err, dtype=np.float64).ravel()
    return {"max": float(err.max()), "median": float(np.median(err))} if err.size else {"max": float("nan"), "median": float("nan")}


def generic_targets(model: RobotModel, n: int, seed: int) -> HumanFrames:
    """FK targets of random configurations, moved by up to 2 cm: reachable-ish, never exact."""
    g = torch.Generator().manual_seed(seed)
    t = fk_targets(model, model.random_q(n, g))
    off = lambda: 0.02 * (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5)  # noqa: E731
    return t.with_positions(t.p_shoulder_m + off(), t.p_elbow_m + off(), t.p_hand_m + off())


def compare_values(model: RobotModel, cfg: RobotConfig, ref: ReferenceOCRA, n: int = 256, seed: int = 0) -> dict:
    """FK, loss, terms and gradient at ``n`` random configurations and targets."""
    loss = replace(cfg.loss, kind="reference")
    q = model.random_q(n, torch.Generator().manual_seed(seed + 1))
    targets = generic_targets(model, n, seed + 2)
    fk = model.fk(q)
    R_ref, quat_ref = ref.fk(q.numpy())
    quat = matrix_to_quat_wxyz(fk.R_root_ee).numpy()
    quat_err = np.minimum(np.abs(quat - quat_ref).max(-1), np.abs(quat + quat_ref).max(-1))
    qq = q.clone().requires_grad_(True)
    terms = ocra_loss(model, qq, targets, loss)
    (grad,) = torch.autograd.grad(terms.total.sum(), qq)
    ref_terms = ref.terms(q.numpy(), *reference_args(targets))
    _, ref_grad = ref.value_and_grad(q.numpy(), *reference_args(targets))
    finite = np.isfinite(ref_grad).all(-1)
    out = {
        "fk_chain_m": _stats(np.abs(fk.p_root_chain.detach().numpy() - R_ref).max(-1)),
        "ee_quaternion": _stats(quat_err),
    }
    for name, ours, theirs in zip(("loss", "eps_s", "eps_o", "eps_ee"), terms, ref_terms):
        out[name] = _stats(np.abs(ours.detach().numpy() - theirs))
    out["gradient"] = _stats(np.abs(grad.numpy() - ref_grad)[finite].max(-1) if finite.any() else np.array([]))
    out["gradient_frames_compared"] = int(finite.sum())
    out["frames"] = n
    return out


def compare_slsqp(model: RobotModel, cfg: RobotConfig, ref: ReferenceOCRA, frames: int, fps: float = 30.0) -> dict:
    """Warm-started SLSQP on both sides along a smooth stream, from identical starts.

    The targets are the robot's FK along a smooth joint motion, moved by a smooth offset of
    about 1 cm: at an exact match a distance is 0 and the reference's gradient is NaN
    (the norm's), which it zeroes; ours is the subgradient 0. The two paths would part there
    by design, so the sequence is kept off exact matches.
    """
    loss = replace(cfg.loss, kind="reference")
    q_true = smooth_stream(model, frames, fps)
    t = fk_targets(model, q_true)
    ph = torch.arange(frames, dtype=torch.float64)[:, None] / fps * 2 * np.pi * torch.tensor([0.3, 0.5, 0.7], dtype=torch.float64)
    off = 0.01 * torch.sin(ph + 1.0)
    targets = t.with_positions(t.p_shoulder_m + off, t.p_elbow_m - off, t.p_hand_m + off.flip(-1))
    ours = SlsqpSolver(model, loss)
    q_o = q_r = q_true[0].numpy().copy()
    dq, dloss, diverged, t_ours, t_ref = [], [], 0, [], []
    for k in range(frames):
        tk = targets[k]
        t0 = time.perf_counter()
        ro = ours.solve(tk, q_o, warm=k > 0)
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rr = ref.solve(reference_args(tk), q_r, warm=k > 0)
        t_ref.append(time.perf_counter() - t0)
        if ro.accepted:
            q_o = ro.q_rad
        if rr.accepted:
            q_r = rr.q_rad
        d = float(np.abs(q_o - q_r).max())
        dq.append(d)
        dloss.append(abs(ro.loss - rr.loss))
        diverged += d > 1e-6
    return {
        "frames": frames,
        "q_rad": _stats(np.array(dq)),
        "loss": _stats(np.array(dloss)),
        "frames_diverged_1e-6": diverged,
        "ms_per_frame_ours": float(np.median(t_ours) * 1e3),
        "ms_per_frame_reference": float(np.median(t_ref) * 1e3),
    }


def _time(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def compare_timing(model: RobotModel, cfg: RobotConfig, ref: ReferenceOCRA, batch: int = 1024) -> dict:
    """Loss + gradient per call, at B=1 and batched, on both sides."""
    loss = replace(cfg.loss, kind="reference")
    out = {}
    for B in (1, batch):
        q = model.random_q(B, torch.Generator().manual_seed(5))
        targets = generic_targets(model, B, 6)
        args = reference_args(targets)
        qn = q.numpy()
        if B == 1:
            q, targets, qn, args = q[0], targets[0], qn[0], [a[0] for a in args]

        def ours() -> None:
            qq = q.detach().requires_grad_(True)
            torch.autograd.grad(ocra_loss(model, qq, targets, loss).total.sum(), qq)

        def theirs() -> None:
            v, g = ref.value_and_grad(qn, *args)
            np.asarray(g)

        reps = 200 if B == 1 else 5
        out[f"loss_grad_ms_b{B}"] = {"ours": _time(ours, reps) * 1e3, "reference": _time(theirs, reps) * 1e3}
    return out


def run_parity(model: RobotModel, cfg: RobotConfig, frames: int = 100, json_path: str | Path | None = None, echo=print) -> dict:
    model = model.to(torch.float64, "cpu")
    ref = reference_for(model, cfg)
    result = {
        "robot": model.name,
        "joints": list(model.joint_names),
        "chain_links": list(model.chain_links),
        "values": compare_values(model, cfg, ref),
        "slsqp_sequence": compare_slsqp(model, cfg, ref, frames),
        "timing": compare_timing(model, cfg, ref),
    }
    echo(format_parity(result))
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(result, indent=2))
        echo(f"wrote {json_path}")
    return result


def format_parity(r: dict) -> str:
    v = r["values"]
    lines = [f"ocra parity: {r['robot']} ({len(r['joints'])} joints), chain {r['chain_links']}", ""]
    lines.append(f"  {'quantity':18s} {'max error':>12s} {'median':>12s}   ({v['frames']} random configurations)")
    for key in ("fk_chain_m", "ee_quaternion", "loss", "eps_s", "eps_o", "eps_ee", "gradient"):
        lines.append(f"  {key:18s} {v[key]['max']:12.3e} {v[key]['median']:12.3e}")
    lines.append(f"  (gradient compared on {v['gradient_frames_compared']} frames where the reference's is finite)")
    s = r["slsqp_sequence"]
    lines += [
        "",
        f"  SLSQP, warm-started along a {s['frames']}-frame stream from identical starts:",
        f"    |dq| max {s['q_rad']['max']:.3e} rad, median {s['q_rad']['median']:.3e}; "
        f"|dloss| max {s['loss']['max']:.3e}; frames diverged (> 1e-6 rad): {s['frames_diverged_1e-6']}",
        "",
        f"  {'timing':28s} {'ocra-torch':>12s} {'reference':>12s}",
        f"  {'SLSQP per frame (median)':28s} {s['ms_per_frame_ours']:10.2f}ms {s['ms_per_frame_reference']:10.2f}ms",
    ]
    for key, t in r["timing"].items():
        label = "loss+grad per call, B=" + key.rsplit("_b", 1)[1]
        lines.append(f"  {label:28s} {t['ours']:10.3f}ms {t['reference']:10.3f}ms")
    return "\n".join(lines)
