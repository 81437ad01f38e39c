"""Retarget one recorded clip onto a robot: three modes, processed in bounded chunks.

- ``per-frame``: the reference behaviour, one frame after another through the stream
  :class:`~ocra_torch.retargeter.Retargeter` (multi-start first frame, then warm-started SLSQP),
  without the live rate limit or reach filter (offline there is no robot to protect, and the
  best effort at an out-of-reach target is still the most useful answer; such frames are counted).
- ``multistart``: batched multi-start L-BFGS over every frame of a chunk at once; each
  frame independently gets the best of K starts; with ``sweeps``, then propagation sweeps
  along the chunk (each frame re-solved from its neighbour's solution, the better kept).
- ``sequence`` (default): candidates from branch tracks (``solvers.tracks``: keyframe
  multi-starts followed forward and backward frame by frame), one IK branch chosen along the
  chunk by dynamic programming (:mod:`.sequence`), then its timing on the whole clip:
  ``source`` (default) keeps the clip's clock, the chosen path where it keeps the robot's
  velocity, acceleration and jerk limits, else its jerk-limited tracking (``command.jerk``, as
  live: the robot lags where the person is faster); ``retime`` keeps the chosen poses on their
  time-optimal clock under the velocity and acceleration limits (:mod:`.retime`, TOPP-RA).

Chunks of ``chunk_frames`` frames keep memory bounded whatever the clip length; in
``sequence`` mode each chunk looks ``overlap_frames`` ahead and starts from the last frame
committed by the previous one, so chunk borders do not show in the trajectory.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from .. import native
from ..targets.filter import FilterConfig, filter_frames
from ..targets.human import DEFAULT_PLAUSIBILITY, PACKED_SLICES, ArmPlausibility, HumanFrames
from ..loss.terms import LossConfig
from ..targets.normalize import NormalizeConfig, normalize_to_robot, within_reach
from ..loss.objective import ee_error_m, ocra_loss
from ..retargeter import Retargeter, RetargeterConfig
from ..model.branches import canonical, crossable_joints, periodic_mask
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig, lbfgs_multistart, resolve_backend, sweep_refine
from ..solvers.slsqp import SlsqpConfig
from ..io.trajectory import Trajectory
from ..solvers.tracks import branch_candidates
from .retime import retime_path
from ..command.jerk import JerkLimiter, track_path
from ..command.metrics import acceleration_violations, lag_s, motion_report, velocity_violations
from .sequence import SequenceConfig, select_path, unwrap_path

MODES = ("sequence", "multistart", "per-frame")


@dataclass(frozen=True)
class RetargetConfig:
    mode: str = "sequence"
    chunk_frames: int = 1024  # frames solved at once (memory grows linearly with it)
    overlap_frames: int = 32  # sequence mode: look-ahead past each chunk's end
    # 300 iterations with restarts every 15: local-minimum frames on the motion clips 1.7-1.9 %
    # with 200 / 20, under 1 % with these (ocra bench --quality, docs/benchmarks.md)
    multistart: LbfgsConfig = LbfgsConfig(num_starts=8, max_iter=300, restart_every=15)
    # multistart mode: up to this many propagation sweeps along each chunk after the multi-start
    # (solvers.lbfgs.sweep_refine: each frame re-solved from its neighbour's solution, the better
    # kept; native CPU kernels only). 0: none, every frame on its own.
    sweeps: int = 0
    sweep: LbfgsConfig = LbfgsConfig(max_iter=60, restart_every=0)  # the re-solve of each frame in a sweep
    sequence: SequenceConfig = SequenceConfig()
    slsqp: SlsqpConfig = SlsqpConfig()  # per-frame mode
    normalize: NormalizeConfig = NormalizeConfig()
    mirror: bool = False  # mirror the arm left <-> right before retargeting
    reach_margin: float = 1.05  # frames beyond margin * reach are counted (and still solved)
    # frames with a segment or position beyond these limits are corrupt data, marked invalid
    plausibility: ArmPlausibility = DEFAULT_PLAUSIBILITY
    # One Euro filter + deadband on the normalised targets of the valid frames, on the clip's
    # clock, in every mode (targets.filter; docs/offline.md "Input filtering"). None: the
    # targets exactly as read (--no-filter).
    filter: FilterConfig | None = FilterConfig()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.chunk_frames < 1:
            raise ValueError(f"chunk_frames (--chunk) must be an integer >= 1, got {self.chunk_frames}")
        if self.overlap_frames < 0:
            raise ValueError(f"overlap_frames must be an integer >= 0, got {self.overlap_frames}")
        if self.sweeps < 0:
            raise ValueError(f"sweeps (--sweeps) must be an integer >= 0, got {self.sweeps}")


@dataclass(frozen=True)
class ClipResult:
    trajectory: Trajectory
    targets: HumanFrames  # (T,) normalised targets in the robot root frame (NaN rows where invalid)
    solve_time_s: float  # retargeting wall time (no file I/O)
    invalid_frames: int  # frames with no usable target (NaN, degenerate arm)
    unreachable_frames: int  # valid frames whose hand lies beyond the robot's reach
    velocity_violations: int  # steps where a joint moves faster than its URDF limit
    velocity_clipped_frames: int = 0  # sequence source timing: frames where the command is not the chosen pose
    acceleration_violations: int = 0  # frames where a joint accelerates beyond its limit (robot YAML motion_limits)
    extra: dict = field(default_factory=dict)

    @property
    def frames_per_s(self) -> float:
        return len(self.trajectory.t_s) / self.solve_time_s if self.solve_time_s > 0 else math.inf


def prepare_targets(
    model: RobotModel, frames: HumanFrames, cfg: RetargetConfig, t_s: np.ndarray
) -> tuple[HumanFrames, np.ndarray]:
    """Normalise a clip onto the robot and filter it (``cfg.filter``, on the frame times ``t_s``
    ``(T,)``); returns ``(targets (T,), valid (T,))``.

    Invalid frames keep NaN targets so nothing can be solved from them by accident; they do not
    enter the filter (a gap longer than ``cfg.filter.reset_after_s`` restarts it).
    """
    frames = frames.to(dtype=model.dtype, device=model.device)
    if cfg.mirror:
        frames = frames.mirrored()
    valid = frames.valid_mask(cfg.plausibility)
    arm = model.proportions()
    targets = normalize_to_robot(frames, arm, cfg.normalize)
    nan = torch.tensor(math.nan, dtype=model.dtype, device=model.device)
    keep = valid[:, None]
    targets = HumanFrames(
        torch.where(keep, targets.p_shoulder_m, nan),
        torch.where(keep, targets.p_elbow_m, nan),
        torch.where(keep, targets.p_hand_m, nan),
        torch.where(keep, targets.quat_hand_xyzw, nan),
        targets.side,
    )
    if cfg.filter is not None:
        x = filter_frames(targets.packed(), np.asarray(t_s, dtype=np.float64), cfg.filter, arm.arm_m)
        # back to the model's dtype / device; NaN rows stay NaN
        x_t = torch.as_tensor(x, dtype=model.dtype, device=model.device)
        targets = HumanFrames(*(x_t[:, sl] for sl in PACKED_SLICES.values()), targets.side)
    return targets, valid.cpu().numpy()


def _evaluate(model: RobotModel, q_rad: np.ndarray, targets: HumanFrames, loss: LossConfig, chunk: int) -> dict:
    """Loss terms and EE error of every frame (NaN where q is NaN), chunk by chunk."""
    T = len(q_rad)
    cols = {c: np.full(T, np.nan) for c in ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")}
    ok = np.isfinite(q_rad).all(axis=1)
    idx = np.flatnonzero(ok)
    if model.device.type == "cpu" and model.dtype == torch.float64 and native.available():  # the kernel: ~1 us a frame
        obj = native.objective_for(model, loss)
        for s in range(0, len(idx), chunk):
            sel = idx[s : s + chunk]
            t = obj.loss_terms(q_rad[sel], native.target_array(targets[torch.as_tensor(sel)]))
            for k, name in enumerate(("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")):
                cols[name][sel] = t[:, k]
        return cols
    for s in range(0, len(idx), chunk):
        sel = idx[s : s + chunk]
        q = torch.as_tensor(q_rad[sel], dtype=model.dtype, device=model.device)
        tgt = targets[torch.as_tensor(sel, device=model.device)]
        with torch.no_grad():
            terms = ocra_loss(model, q, tgt, loss)
            ee = ee_error_m(model, q, tgt)
        for name in ("loss", "eps_s", "eps_o", "eps_ee"):
            cols[name][sel] = getattr(terms, "total" if name == "loss" else name).cpu().numpy()
        cols["ee_error_m"][sel] = ee.cpu().numpy()
    return cols


def _multistart_chunk(model, targets, loss, cfg, return_all):
    return lbfgs_multistart(model, targets, loss, cfg.multistart, seeds=model.home_q()[None], return_all=return_all)


def _solve_multistart(model, targets, valid, loss, cfg, progress) -> np.ndarray:
    T = len(valid)
    q = np.full((T, model.dof), np.nan)
    idx = np.flatnonzero(valid)
    if cfg.sweeps and resolve_backend(replace(cfg.sweep, backend="auto"), model) != "native":
        raise ValueError(
            f"multistart sweeps need the native CPU kernels (a float64 CPU model; here {model.dtype} on {model.device}"
            f"{'' if native.available() else ', kernels unavailable: ' + str(native.error())}): use --device cpu, or --sweeps 0"
        )
    for s in range(0, len(idx), cfg.chunk_frames):
        sel = idx[s : s + cfg.chunk_frames]
        chunk_targets = targets[torch.as_tensor(sel, device=model.device)]
        res = _multistart_chunk(model, chunk_targets, loss, cfg, False)
        if cfg.sweeps:
            res = sweep_refine(model, chunk_targets, loss, res, cfg.sweep, max_passes=cfg.sweeps, min_passes=min(2, cfg.sweeps))
        q[sel] = res.q_rad.detach().cpu().to(torch.float64).numpy()
        progress(len(sel))
    progress(T - len(idx))
    # each frame solved alone: +-2 pi joints take the equivalent value nearest the frame before
    q[idx] = unwrap_path(q[idx], periodic_mask(model), None, model.lower_np, model.upper_np)
    return q


def _solve_sequence(model, targets, valid, t_s, loss, cfg, progress) -> tuple[np.ndarray, np.ndarray, int, dict]:
    """Returns ``(q (T, dof), output times (T,), frames the feasibility step moved, timing details)``.

    Per chunk: branch candidates (``solvers.tracks``: keyframe multi-starts, their solutions
    tracked forward and backward), one branch chosen along the chunk from the committed frame
    before (``select_path``), unwrapped. Then on the whole path the timing's feasibility step."""
    T, n = len(valid), model.dof
    q = np.full((T, n), np.nan)
    scfg = cfg.sequence
    v_max = model.velocity_np * scfg.command.velocity_scale
    continuous = ~model.bounded.cpu().numpy()
    periodic, lo, hi = periodic_mask(model), model.lower_np, model.upper_np  # +-2 pi joints compared modulo 2 pi
    crossable = crossable_joints(lo, hi, periodic)
    q_prev = t_prev = None
    for s in range(0, T, cfg.chunk_frames):
        e = min(s + cfg.chunk_frames, T)
        e_look = min(e + cfg.overlap_frames, T)
        span = np.arange(s, e_look)
        sel = span[valid[s:e_look]]
        if len(sel):
            tgt = targets[torch.as_tensor(sel, device=model.device)]  # the chunk's usable frames
            cand_q, cand_loss, _ = branch_candidates(model, tgt, loss, cfg.multistart, scfg.tracks, warm_first=q_prev)
            t_sel = t_s[sel]
            # full-turn joints: chosen in one canonical turn, then each takes the equivalent nearest the frame before
            cand_q = canonical(cand_q, periodic, lo, hi)
            q_from = None if q_prev is None else canonical(q_prev, periodic, lo, hi)
            # steps modulo 2 pi for the joints that can pass the canonical turn's edge (a UR5's
            # +-2 pi; not a joint of one turn): two canonical values either side of it are a short
            # step, which unwrap_path then takes
            pick = select_path(cand_q, cand_loss, t_sel, v_max, continuous | crossable, scfg, q_from, t_prev)
            path = unwrap_path(cand_q[np.arange(len(sel)), pick], periodic, q_prev, lo, hi)
            q[sel] = path  # overlap frames are overwritten by the next chunk
            committed = np.flatnonzero(sel < e)
            if len(committed):
                q_prev, t_prev = path[committed[-1]].copy(), float(t_sel[committed[-1]])
        progress(e - s)
    q[~valid] = np.nan
    t_out = np.asarray(t_s, dtype=np.float64).copy()
    cmd = scfg.command
    a_max = model.acceleration_np * cmd.acceleration_scale
    if scfg.timing == "source":  # the chosen path where it is feasible, else its jerk-limited tracking
        rep = motion_report(q, t_out, v_max, a_max, model.jerk_np * cmd.jerk_scale, continuous)
        track = bool(rep.velocity_violations or rep.acceleration_violations or rep.jerk_violations)
        info = {"path_q_rad": q}  # the chosen path, for the lag (measured after the solve's clock stops)
    else:  # the time-optimal clock of the chosen path (TOPP-RA), from the clip's first frame time
        rt = retime_path(q, v_max, a_max, continuous, t_s, source_pace=scfg.retime_pace)
        t_out = float(t_s[0]) + rt.t_s
        track = scfg.retime_jerk
        info = {"time_scale": rt.time_scale, "retime_segments": rt.segments, "retime_grid_points": rt.grid_points}
    if not track:
        return q, t_out, 0, info
    cmd_q = track_path(q, t_out, JerkLimiter.for_model(model, cmd))
    return cmd_q, t_out, int((np.abs(cmd_q - q) > 1e-9).any(axis=1).sum()), info


def _solve_per_frame(model, targets, valid, t_s, loss, cfg, progress) -> np.ndarray:
    rcfg = RetargeterConfig(
        warm_solver="slsqp",
        warm_start="previous",  # the reference's per-frame behaviour
        multistart=cfg.multistart,
        slsqp=cfg.slsqp,
        stale_after_s=math.inf,
        command=None,  # offline the solution itself: no command generator (no robot to protect)
        reach_margin=math.inf,
        filter=None,  # prepare_targets filtered the clip already (RetargetConfig.filter)
    )
    rt = Retargeter(model, loss, rcfg)
    T = len(valid)
    q = np.full((T, model.dof), np.nan)
    tgt64 = targets.to(dtype=torch.float64, device="cpu")
    for k in range(T):
        if valid[k]:
            r = rt.solve(tgt64[k], float(t_s[k]))
            if r.ok:
                q[k] = r.q_rad
        progress(1)
    return q


def _check_times(t_s: np.ndarray, n: int) -> np.ndarray:
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.shape != (n,):
        raise ValueError(f"frames must have batch shape ({len(t_s)},) to match t_s, got ({n},)")
    if len(t_s) > 1 and not np.all(np.diff(t_s) > 0):
        k = int(np.flatnonzero(~(np.diff(t_s) > 0))[0]) + 1
        raise ValueError(f"frame times must increase strictly; frame {k} is at {t_s[k]} s after {t_s[k - 1]} s")
    return t_s


def retarget_clip(
    model: RobotModel,
    t_s: np.ndarray,
    frames: HumanFrames,
    loss: LossConfig,
    cfg: RetargetConfig = RetargetConfig(),
    progress=lambda n: None,
) -> ClipResult:
    """Retarget a whole clip ``frames`` ``(T,)`` (metres, robot axes, not yet normalised).

    ``progress(n)`` is called as frames are done (for a progress bar).
    """
    if len(frames.batch_shape) != 1:
        raise ValueError(f"frames must have batch shape (T,), got {tuple(frames.batch_shape)}")
    t_s = _check_times(t_s, frames.batch_shape[0])
    t0 = time.perf_counter()
    targets, valid = prepare_targets(model, frames, cfg, t_s)
    return retarget_targets(model, t_s, targets, valid, loss, cfg, progress, t0=t0)


def retarget_targets(
    model: RobotModel,
    t_s: np.ndarray,
    targets: HumanFrames,
    valid: np.ndarray,
    loss: LossConfig,
    cfg: RetargetConfig = RetargetConfig(),
    progress=lambda n: None,
    t0: float | None = None,
) -> ClipResult:
    """Retarget targets already in the robot root frame (normalised), ``valid`` (T,) marking
    the usable ones (see :func:`prepare_targets`); the mode's solve, evaluation and checks."""
    t_s = _check_times(t_s, targets.batch_shape[0])
    t0 = time.perf_counter() if t0 is None else t0
    targets = targets.to(dtype=model.dtype, device=model.device)
    valid = np.asarray(valid, dtype=bool)
    reach = within_reach(targets, model.proportions(), cfg.reach_margin).cpu().numpy()
    extra: dict = {}
    clipped = 0
    t_out = t_s
    if cfg.mode == "multistart":
        q = _solve_multistart(model, targets, valid, loss, cfg, progress)
    elif cfg.mode == "sequence":
        q, t_out, clipped, extra = _solve_sequence(model, targets, valid, t_s, loss, cfg, progress)
    else:
        q = _solve_per_frame(model, targets, valid, t_s, loss, cfg, progress)
    solve_s = time.perf_counter() - t0
    path = extra.pop("path_q_rad", None)
    if path is not None and len(t_out) > 1:  # source timing: how far the command trails the chosen path
        extra["lag_s"] = lag_s(q, path, t_out, resolution_s=float(np.median(np.diff(t_out))), continuous=~model.bounded.cpu().numpy())
    cols = _evaluate(model, q, targets, loss, max(cfg.chunk_frames, 1))
    ok = np.isfinite(q).all(axis=1)
    continuous = ~model.bounded.cpu().numpy()
    viol = velocity_violations(q, t_out, model.velocity_np, continuous)
    acc = acceleration_violations(q, t_out, model.acceleration_np, continuous)
    if cfg.mode == "sequence" and cfg.sequence.timing == "retime":
        extra["time_stretch"] = float((t_out[-1] - t_out[0]) / (t_s[-1] - t_s[0])) if len(t_s) > 1 else 1.0
    traj = Trajectory(model.name, model.joint_names, t_out, q, ok, **cols)
    return ClipResult(
        trajectory=traj,
        targets=targets,
        solve_time_s=solve_s,
        invalid_frames=int((~valid).sum()),
        unreachable_frames=int((valid & ~reach).sum()),
        velocity_violations=int(viol.sum()),
        velocity_clipped_frames=clipped,
        acceleration_violations=int(acc.sum()),
        extra=extra,
    )
