"""Fidelity on recorded human motion, per clip and robot: ``ocra bench --motion DIR``.

Every BVH clip of ``DIR`` is read and normalised onto each robot as ``ocra retarget`` does it
(``offline.inputs.load_clip`` with the default ``InputConfig``, then
``offline.retarget.prepare_targets`` with the default ``RetargetConfig``: normalisation,
workspace mapping and input filter, whatever they are at the time), and solved by four methods:

- ``per-frame best``: each frame on its own by a multi-start L-BFGS with ``best_of`` starts
  (``bench.local_minima.multistart_chunked``; 300 iterations, restarts every 15), then per frame
  the lowest-loss configuration of that solve and of every other method's result on the same
  targets: the best known answer of the frame;
- ``live``: the stream ``Retargeter`` with its defaults, frame by frame at the clip's time stamps
  (after ``warm_up``); where it gives no command (a refused frame) the robot holds the last one,
  and the metrics judge that held command;
- ``offline``: ``offline.retarget.retarget_targets`` with the default ``RetargetConfig`` (the
  default ``ocra retarget`` mode: sequence, source timing);
- ``reference``: the JAX/PyRoki reference of ``parity/`` (``ReferenceOCRA``: its loss with its weights,
  ``bench.config.REFERENCE_LOSS``, SciPy SLSQP, maxiter 50 on the first frame and 10 after, warm-started from the last solution,
  the first from home; on the reference's chain, ``bench.run.reference_chain_model``); where
  JAX is not importable, its emulation in torch (``bench.quality``'s ``REF_SLSQP``), and the
  table says so.

Metrics per clip, robot and method (``frame_metrics``; medians over the clip's frames):

- EE error: the distance from the EE to the target hand, mm (median, p95);
- upper-arm and forearm cosine: the cosine between the robot's shoulder -> elbow and
  elbow -> EE directions (its ``shoulder_link``, ``elbow_link``, ``ee_link``) and the target's
  shoulder -> elbow and elbow -> hand (median);
- orientation error: the angle between the robot's tool frame (``tool_axes``, already in
  ``RobotModel.fk``) and the target hand frame, deg (median; ``bench.quality.errors``);
- tool-axis error: the angle between the tool's approach axis (its x) and the hand's x, deg
  (median; ``bench/tool_axes.py`` measures it with this function);
- at limit: the share of frames with some joint within ``AT_LIMIT_TOL_RAD`` of a finite limit;
- jerk RMS: the root mean square over joints and frames of the third derivative of the joint
  trajectory at the clip's clock (third divided differences: exact for a cubic on any grid;
  continuous joints unwrapped first), rad/s^3;
- worse than best: the share of frames whose loss (the robot's loss, the product's exact
  kind, also for the reference) exceeds the per-frame best on the same targets by more than
  ``worse_tol`` (1e-4); for the live run both the commands' share and that of the solver's
  solutions (``RetargetResult.q_solution_rad``, before the jerk-limited command generator moves
  the command toward them): the first counts the generator's lag too, the second only the
  branch the warm solve is on;
- velocity violations: steps between consecutive commands faster than the URDF limit;
- joint travel: sum over joints and steps of ``|dq|`` (continuous joints modulo 2 pi; a
  +-2 pi joint's long way round counts in full), rad;
- frames/s: frames over the method's solve time (the per-frame best: its multi-start alone);
- live only: the frames without a command, and the switches to another IK branch where the
  ``Retargeter`` reports them (``result.switched`` or ``result.extra['switches']``).

Robots with joints of 2 pi range or more (the ur5): also ``offline, +-pi copy``, the offline mode
on a copy of the robot whose such joints have one turn of range (:func:`pi_copy`; the same
poses), on the same targets, so that joint travel the copy avoids shows.

Live input: the ``Retargeter`` is fed the targets as ``prepare_targets`` gives them; should it
filter its input itself (a ``FilterConfig`` in ``RetargeterConfig``), it is fed them unfiltered
and judged on them filtered by its settings (:func:`live_inputs`), never filtered twice.

"still arm" (rows per robot, :func:`still_arm_frames`): a fixed right arm (upper arm hanging a
little forward, forearm forward, palm down) with seeded Gaussian noise of ``still_noise_m``
(1 cm) per axis on the shoulder, elbow and wrist, ``still_s`` (10 s) at ``still_hz`` (30 Hz);
the hand frame from the knuckles (``tracking.axes.hand_frame``), which follow the wrist (the
first row) or carry the same noise of their own (the "noisy hand frame" row: knuckles 6 cm
apart, about 18 degrees RMS of orientation jitter); both are target rows; normalised like a clip
and streamed through the live ``Retargeter``; reported: the gripper's (EE's) path length over
the commands, cm, over the whole time and from the first second on (after the filter's
estimates of the jitter have settled), the worst of ``still_seeds`` (10) noise draws, with their
mean: one draw is one sample (the first frame, where the output starts, is a noisy one).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch

from ..loss.terms import LossConfig
from ..model.branches import periodic_mask
from ..model.robot import RobotModel
from ..model.rotations import quat_wxyz_to_matrix, quat_xyzw_to_wxyz
from ..offline.inputs import load_clip
from ..offline.retarget import RetargetConfig, prepare_targets, retarget_targets
from ..command.metrics import divided_differences, joint_steps, velocity_violations
from ..offline.sequence import unwrap_path
from ..retargeter import RetargetResult, Retargeter, RetargeterConfig
from ..robots import load_robot
from ..solvers.lbfgs import LbfgsConfig
from ..targets.human import HumanFrames
from .local_minima import multistart_chunked
from .quality import Workload, errors, frame_losses, run_warm_stream
from .report import _f

_LOG = logging.getLogger(__name__)

BUILTIN_ROBOTS = ("rx200", "panda", "ur5", "so101")
BEST, LIVE, OFFLINE, REFERENCE = "per-frame best", "live", "offline", "reference"
PI_COPY = "offline, +-pi copy"  # robots with joints of 2 pi range or more: the offline mode on a one-turn copy
METHODS = (BEST, LIVE, OFFLINE, REFERENCE, PI_COPY)
STILL_ARM = "still arm"
NOISY_HAND = ", noisy hand frame"
ALL_CLIPS = "all clips"
AT_LIMIT_TOL_RAD = 1e-3  # a joint this close to a finite limit is "at the limit"
# the Retargeter reports a move to another IK branch (the live multi-hypothesis search)


@dataclass(frozen=True)
class MotionBenchConfig:
    robots: tuple[str, ...] = BUILTIN_ROBOTS
    max_frames: int | None = None  # keep the first frames of each clip (None: all)
    best_of: int = 64  # starts of the per-frame best (with every method's result on the frame)
    best_iters: int = 300
    best_restart_every: int = 15
    chunk_frames: int = 64  # frames per batched multi-start of the per-frame best
    worse_tol: float = 1e-4
    reference: bool = True
    pi_copy: bool = True  # robots with joints of 2 pi range or more: also the offline mode on a one-turn copy
    still_arm: bool = True
    still_s: float = 10.0
    still_hz: float = 30.0
    still_noise_m: float = 0.01
    still_seeds: int = 10  # noise draws of the still arm (seeds seed, seed + 1, ...): its rows report the worst
    backend: str = "auto"  # multi-start backend of the per-frame best
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("robots must name at least one robot (--motion-robots rx200,panda,ur5,so101)")
        if self.max_frames is not None and self.max_frames < 4:
            raise ValueError(f"max_frames (--motion-frames) must be >= 4 (jerk needs 4 frames), got {self.max_frames}")
        if self.best_of < 1:
            raise ValueError(f"best_of (--motion-best-of) must be >= 1, got {self.best_of}")
        if not (self.still_s > 0 and self.still_hz > 0 and self.still_noise_m >= 0 and self.still_seeds >= 1):
            raise ValueError("still_s and still_hz must be > 0, still_noise_m >= 0 and still_seeds >= 1")


# ------------------------------------------------------------------------------ pure metrics
def jerk_sq(q_rad: np.ndarray, t_s: np.ndarray, continuous: np.ndarray) -> tuple[float, int]:
    """``(sum of squared jerks, count)`` over joints and frames: the jerk estimate of
    ``command.metrics.divided_differences`` (6 x the third divided difference of every 4
    consecutive finite frames, exact for a cubic on any time grid; continuous joints unwrapped),
    rad/s^3. ``sqrt(sum / count)`` is the RMS (``command.metrics.jerk_rms`` of one trajectory)."""
    jerk = divided_differences(q_rad, t_s, 3, continuous)
    return float((jerk**2).sum()), int(jerk.size)


def jerk_rms(q_rad: np.ndarray, t_s: np.ndarray, continuous: np.ndarray) -> float:
    """Root mean square jerk (rad/s^3) of a joint trajectory; see :func:`jerk_sq`. NaN under 4 frames."""
    s, n = jerk_sq(q_rad, t_s, continuous)
    return math.sqrt(s / n) if n else math.nan


def at_limit(q_rad: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float = AT_LIMIT_TOL_RAD) -> np.ndarray:
    """``(T,)`` bool: some joint within ``tol`` of a finite limit (False on a NaN row)."""
    with np.errstate(invalid="ignore"):
        near = (q_rad <= lower + tol) | (q_rad >= upper - tol)
    return near.any(axis=1) & np.isfinite(q_rad).all(axis=1)


def joint_travel(q_rad: np.ndarray, continuous: np.ndarray) -> float:
    """Sum over joints and steps between consecutive finite frames of ``|dq|`` (rad; continuous
    joints modulo 2 pi, every other joint as it moves)."""
    q = q_rad[np.isfinite(q_rad).all(axis=1)]
    return float(np.abs(joint_steps(q, continuous)).sum()) if len(q) > 1 else 0.0


def path_length_m(p: np.ndarray) -> float:
    """Length (m) of the polyline through the finite points ``p`` ``(T, 3)``."""
    p = p[np.isfinite(p).all(axis=1)]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _cos(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    return ((a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))).clamp(-1.0, 1.0).numpy()


def arm_geometry(model: RobotModel, q_rad: np.ndarray, targets: HumanFrames) -> dict[str, np.ndarray]:
    """Per frame: the cosines between the robot's upper arm / forearm (shoulder -> elbow ->
    EE landmarks) and the target's, the tool's approach axis (x) against the hand's x (deg),
    and the EE position ``(T, 3)``."""
    m64 = model.to(torch.float64, "cpu")
    tg = targets.to(dtype=torch.float64, device="cpu")
    q = torch.as_tensor(q_rad, dtype=torch.float64)
    with torch.no_grad():
        p = m64.link_positions(q, [m64.shoulder_link, m64.elbow_link, m64.ee_link])
        x_tool = m64.fk(q).R_root_ee[..., :, 0]
    x_hand = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(tg.quat_hand_xyzw))[..., :, 0]
    return {
        "upper_cos": _cos(p[:, 1] - p[:, 0], tg.p_elbow_m - tg.p_shoulder_m),
        "fore_cos": _cos(p[:, 2] - p[:, 1], tg.p_hand_m - tg.p_elbow_m),
        "approach_deg": np.degrees(np.arccos(_cos(x_tool, x_hand))),
        "p_ee_m": p[:, 2].numpy(),
    }


@dataclass
class FrameMetrics:
    """One method's per-frame values on one clip (or several, :meth:`combine`d) and its sums."""

    ee_m: np.ndarray
    upper_cos: np.ndarray
    fore_cos: np.ndarray
    orientation_deg: np.ndarray
    approach_deg: np.ndarray
    at_limit: np.ndarray  # bool
    worse: np.ndarray  # bool: loss above the per-frame best by more than the tolerance
    solution_worse: np.ndarray  # bool, live only (else empty): the same for the solver's solution, before the command generator
    jerk_sq_sum: float
    jerk_n: int
    velocity_violations: int
    joint_travel_rad: float
    solve_s: float
    frames: int
    extra: dict = field(default_factory=dict)  # summed counters (no_command, switches)

    @staticmethod
    def combine(parts: list["FrameMetrics"]) -> "FrameMetrics":
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        total = lambda name: sum(getattr(p, name) for p in parts)  # noqa: E731
        extra: dict = {}
        for p in parts:
            for k, v in p.extra.items():
                extra[k] = extra.get(k, 0) + v
        arrays = ("ee_m", "upper_cos", "fore_cos", "orientation_deg", "approach_deg", "at_limit", "worse", "solution_worse")
        sums = ("jerk_sq_sum", "jerk_n", "velocity_violations", "joint_travel_rad", "solve_s", "frames")
        return FrameMetrics(**{a: cat(a) for a in arrays}, **{s: total(s) for s in sums}, extra=extra)

    def summary(self) -> dict:
        """The row's numbers (NaN-free frames only)."""

        def med(a, scale=1.0):
            a = a[np.isfinite(a)]
            return float(np.median(a) * scale) if a.size else math.nan

        ee = self.ee_m[np.isfinite(self.ee_m)]
        return {
            "frames": self.frames,
            "ee_mm_median": med(self.ee_m, 1e3),
            "ee_mm_p95": float(np.percentile(ee, 95) * 1e3) if ee.size else math.nan,
            "upper_cos_median": med(self.upper_cos),
            "fore_cos_median": med(self.fore_cos),
            "orientation_deg_median": med(self.orientation_deg),
            "tool_axis_deg_median": med(self.approach_deg),
            "at_limit_share": float(self.at_limit.mean()) if self.at_limit.size else math.nan,
            "jerk_rms": math.sqrt(self.jerk_sq_sum / self.jerk_n) if self.jerk_n else math.nan,
            "worse_share": float(self.worse.mean()) if self.worse.size else math.nan,
            "solution_worse_share": float(self.solution_worse.mean()) if self.solution_worse.size else math.nan,
            "velocity_violations": int(self.velocity_violations),
            "joint_travel_rad": float(self.joint_travel_rad),
            "frames_per_s": self.frames / self.solve_s if self.solve_s > 0 else math.inf,
            **self.extra,
        }


def frame_metrics(model: RobotModel, q_rad: np.ndarray, t_s: np.ndarray, targets: HumanFrames, loss: LossConfig,
                  best_loss: np.ndarray, solve_s: float, worse_tol: float = 1e-4, q_cmd_rad: np.ndarray | None = None,
                  extra: dict | None = None, q_solution_rad: np.ndarray | None = None) -> FrameMetrics:  # fmt: skip
    """The metrics of a joint trajectory ``q_rad`` ``(T, dof)`` (NaN rows: no answer) on ``targets``
    at times ``t_s``. ``best_loss`` ``(T,)``: the per-frame best on these targets. ``q_cmd_rad``:
    the commands as sent (NaN where none) for the velocity check, when ``q_rad`` holds the last
    command over refused frames. ``q_solution_rad``: the solver's solutions (live; NaN where
    none), judged against ``best_loss`` as well (``solution_worse``, over the frames that have one)."""
    ok = np.isfinite(q_rad).all(axis=1) & np.isfinite(targets.packed()).all(axis=1)
    q = np.where(ok[:, None], q_rad, np.nan)
    sel = np.flatnonzero(ok)
    if not len(sel):
        raise ValueError(f"{model.name}: no frame with both an answer and a finite target to measure")
    tg = targets[torch.as_tensor(sel)]
    e = errors(model, q[sel], tg)
    g = arm_geometry(model, q[sel], tg)
    f = frame_losses(model, q[sel], tg, loss)
    continuous = ~model.bounded.cpu().numpy()
    js, jn = jerk_sq(q, t_s, continuous)
    q_v = q if q_cmd_rad is None else q_cmd_rad
    sol_worse = np.zeros(0, dtype=bool)
    if q_solution_rad is not None:
        has = np.flatnonzero(np.isfinite(q_solution_rad).all(axis=1) & np.isfinite(targets.packed()).all(axis=1))
        if len(has):
            sol_worse = frame_losses(model, q_solution_rad[has], targets[torch.as_tensor(has)], loss) > best_loss[has] + worse_tol
    return FrameMetrics(
        ee_m=e["ee_m"], upper_cos=g["upper_cos"], fore_cos=g["fore_cos"], orientation_deg=e["orientation_deg"],
        approach_deg=g["approach_deg"], at_limit=at_limit(q[sel], model.lower_np, model.upper_np),
        worse=f > best_loss[sel] + worse_tol, solution_worse=sol_worse, jerk_sq_sum=js, jerk_n=jn,
        velocity_violations=int(velocity_violations(q_v, t_s, model.velocity_np, continuous).sum()),
        joint_travel_rad=joint_travel(q, continuous), solve_s=solve_s, frames=len(t_s), extra=dict(extra or {}),
    )  # fmt: skip


# ------------------------------------------------------------------------------ methods
@dataclass
class Run:
    q_rad: np.ndarray  # (T, dof), NaN rows where there is no answer
    solve_s: float
    q_cmd_rad: np.ndarray | None = None  # live: the commands as sent (NaN where none)
    extra: dict = field(default_factory=dict)
    q_solution_rad: np.ndarray | None = None  # live: the solver's solutions (NaN where none)


def run_best(model: RobotModel, targets: HumanFrames, valid: np.ndarray, loss: LossConfig, cfg: MotionBenchConfig) -> tuple[Run, np.ndarray]:
    """Each valid frame on its own, ``cfg.best_of`` starts; ``(run, loss (T,))`` (NaN where invalid)."""
    T, idx = len(valid), np.flatnonzero(valid)
    q, f = np.full((T, model.dof), np.nan), np.full(T, np.nan)
    lc = LbfgsConfig(num_starts=cfg.best_of, max_iter=cfg.best_iters, restart_every=cfg.best_restart_every,
                     backend=cfg.backend, seed=cfg.seed + 1)  # fmt: skip
    t0 = time.perf_counter()
    if len(idx):
        q[idx], f[idx] = multistart_chunked(model, targets[torch.as_tensor(idx)], lc, loss, cfg.chunk_frames)
    return Run(q, time.perf_counter() - t0), f


def _retargeter_filter():
    """The input filter the default ``Retargeter`` applies itself (None where it applies none)."""
    return RetargeterConfig().filter


def live_inputs(model: RobotModel, frames: HumanFrames, t_s: np.ndarray, prepared: HumanFrames) -> tuple[HumanFrames, HumanFrames]:
    """``(fed, solved)``: the targets the live ``Retargeter`` is fed and those it solves. Where it
    filters its input itself, it is fed the clip normalised without ``prepare_targets``' filter
    (no filter twice) and solves the clip as ``prepare_targets`` filters it with the Retargeter's
    filter settings; otherwise both are ``prepared`` (normalised and filtered as ``ocra retarget``
    does it)."""
    fcfg = _retargeter_filter()
    if fcfg is None:
        return prepared, prepared
    fed, _ = prepare_targets(model, frames, replace(RetargetConfig(), filter=None), t_s)
    solved, _ = prepare_targets(model, frames, replace(RetargetConfig(), filter=fcfg), t_s)
    return fed, solved


def run_live(model: RobotModel, loss: LossConfig, t_s: np.ndarray, targets: HumanFrames, rcfg: RetargeterConfig = RetargeterConfig()) -> Run:
    """The ``Retargeter`` (defaults) frame by frame at ``t_s``: ``q_rad`` holds the last command
    over frames it refuses (NaN before the first), ``q_cmd_rad`` the commands as sent,
    ``q_solution_rad`` the solutions they were moved toward."""
    rt = Retargeter(model, loss, rcfg)
    rt.warm_up()
    tg = targets.to(dtype=torch.float64, device="cpu")
    T = len(t_s)
    q_cmd = np.full((T, model.dof), np.nan)
    q_sol = np.full((T, model.dof), np.nan)
    switches, solve_s = 0, 0.0
    for k in range(T):
        t0 = time.perf_counter()
        r = rt.solve(tg[k], float(t_s[k]))
        solve_s += time.perf_counter() - t0
        if r.ok:
            q_cmd[k], q_sol[k] = r.q_rad, r.q_solution_rad
        switches += int(r.switched)
    held = q_cmd.copy()
    for k in range(1, T):
        if not np.isfinite(held[k]).all():
            held[k] = held[k - 1]
    extra = {"no_command": int((~np.isfinite(q_cmd).all(axis=1)).sum())}
    extra["switches"] = switches
    return Run(held, solve_s, q_cmd, extra, q_sol)


def run_offline(model: RobotModel, loss: LossConfig, t_s: np.ndarray, targets: HumanFrames, valid: np.ndarray) -> Run:
    """``ocra retarget``'s default mode (``RetargetConfig()``: sequence, source timing)."""
    r = retarget_targets(model, t_s, targets, valid, loss, RetargetConfig())
    return Run(r.trajectory.q_rad, r.solve_time_s)


def pi_copy(name: str) -> RobotModel | None:
    """A copy of the built-in robot ``name`` whose joints with a range of 2 pi or more have one turn
    (the middle of their range +- pi): the same poses, one joint value each; None where the robot
    has no such joint. Its configurations are the robot's own (the ranges only shrink)."""
    import tempfile
    import xml.etree.ElementTree as ET

    from ..robots import load_config

    cfg = load_config(name)
    model = cfg.build(dtype=torch.float64)
    turn = periodic_mask(model) & model.bounded.cpu().numpy()
    if not turn.any():
        return None
    mid = dict(zip(model.joint_names, (model.lower_np + model.upper_np) / 2))
    tree = ET.parse(cfg.urdf_path())
    for joint in tree.getroot().iter("joint"):
        limit = joint.find("limit")
        if joint.get("name") in {n for n, t in zip(model.joint_names, turn) if t} and limit is not None:
            c = mid[joint.get("name")]
            limit.set("lower", repr(float(c - math.pi)))
            limit.set("upper", repr(float(c + math.pi)))
    with tempfile.TemporaryDirectory(prefix="ocra_pi_copy_") as tmp:
        path = Path(tmp) / f"{name}_pi.urdf"
        tree.write(path)
        return replace(cfg, urdf=str(path), name=f"{name} (+-pi copy)").build(dtype=torch.float64)


class _ReferenceAdapter:
    """``ReferenceOCRA`` behind the ``solve(target, q0, warm)`` of ``SlsqpSolver``."""

    def __init__(self, ref) -> None:
        self.ref = ref

    def solve(self, target: HumanFrames, q0, warm: bool = True):
        from ..parity.inputs import reference_args

        return self.ref.solve(reference_args(target), q0, warm=warm)


def reference_solver(name: str):
    """``(solver, ref_model, label)``: the JAX/PyRoki reference on the reference's chain, or, where
    JAX is not importable, its torch emulation (reference loss + SciPy SLSQP at its settings); its
    loss weights are the reference's own (``bench.config.REFERENCE_LOSS``)."""
    from .run import reference_chain_model

    ref_model, ref_cfg = reference_chain_model(name, "cpu")
    ref_model = ref_model.to(torch.float64, "cpu")
    try:
        from ..parity.compare import reference_for
    except ImportError as exc:
        from ..solvers.slsqp import REFERENCE_FTOL, SlsqpConfig, SlsqpSolver

        _LOG.info("JAX reference unavailable (%s): its torch emulation instead", exc)
        solver = SlsqpSolver(ref_model, ref_cfg.loss, SlsqpConfig(ftol=REFERENCE_FTOL))
        return solver, ref_model, "reference loss + SLSQP emulated in torch (JAX not importable)"
    return _ReferenceAdapter(reference_for(ref_model, ref_cfg)), ref_model, "JAX/PyRoki reference (parity/)"


def run_reference(solver, ref_model: RobotModel, t_s: np.ndarray, targets: HumanFrames, valid: np.ndarray) -> Run:
    """The reference along the valid frames, as it runs: first frame cold from home, then warm
    from the last accepted solution (``bench.quality.run_warm_stream``)."""
    idx = np.flatnonzero(valid)
    q = np.full((len(valid), ref_model.dof), np.nan)
    if not len(idx):
        return Run(q, 0.0)
    w = Workload("reference", np.asarray(t_s)[idx], targets[torch.as_tensor(idx)].to(dtype=torch.float64, device="cpu"),
                 ref_model.home_q_np())  # fmt: skip
    q[idx], solve_s = run_warm_stream(ref_model, w, solver)
    return Run(q, solve_s)


def losses(model: RobotModel, q_rad: np.ndarray, targets: HumanFrames, loss: LossConfig) -> np.ndarray:
    """``(T,)`` loss of each frame (NaN where ``q_rad`` or the target is not finite)."""
    ok = np.isfinite(q_rad).all(axis=1) & np.isfinite(targets.packed()).all(axis=1)
    out = np.full(len(q_rad), np.nan)
    sel = np.flatnonzero(ok)
    if len(sel):
        out[sel] = frame_losses(model, q_rad[sel], targets[torch.as_tensor(sel)], loss)
    return out


def best_of_all(model: RobotModel, best: Run, f_best: np.ndarray, others: list[Run], targets: HumanFrames, loss: LossConfig) -> tuple[Run, np.ndarray]:
    """The per-frame best: per frame the lowest-loss configuration of the multi-start ``best`` and
    of every run in ``others`` (all on ``targets``); +-2 pi joints then take the equivalent nearest
    the frame before (as ``ocra retarget --mode multistart`` does). Returns ``(run, loss (T,))``."""
    q, f = best.q_rad.copy(), f_best.copy()
    for r in others:
        f_r = losses(model, r.q_rad, targets, loss)
        better = np.isfinite(f_r) & ~(f_r >= f)  # lower, or the multi-start has none
        q[better], f[better] = r.q_rad[better], f_r[better]
    q = unwrap_path(q, periodic_mask(model), None, model.lower_np, model.upper_np)
    return Run(q, best.solve_s), f


# ------------------------------------------------------------------------------ still arm
# upper arm hanging slightly forward, forearm forward and a little up, palm down (torso frame, m)
_STILL_POSE_M = {
    "shoulder": (0.0, -0.18, 0.0),
    "elbow": (0.05, -0.22, -0.27),
    "wrist": (0.30, -0.22, -0.22),
    "index_mcp": (0.39, -0.20, -0.22),
    "pinky_mcp": (0.38, -0.26, -0.22),
}


def still_arm_frames(seconds: float = 10.0, hz: float = 30.0, noise_m: float = 0.01, seed: int = 0,
                     noisy_hand: bool = False) -> tuple[np.ndarray, HumanFrames]:  # fmt: skip
    """``(t_s (T,), frames (T,))``: a right arm held still (``_STILL_POSE_M``) with seeded Gaussian
    noise of ``noise_m`` per axis on the shoulder, elbow and wrist (the target hand). The hand
    frame is ``tracking.axes.hand_frame`` of the knuckles: noise-free, or (``noisy_hand``) from
    knuckles with the same noise (6 cm apart: about 18 degrees RMS of orientation jitter)."""
    from ..tracking.axes import hand_frame, rotation_to_quat_xyzw

    T = int(round(seconds * hz))
    rng = np.random.default_rng(seed)
    p = {k: np.asarray(v, dtype=np.float64) + noise_m * rng.standard_normal((T, 3)) for k, v in _STILL_POSE_M.items()}
    if not noisy_hand:
        for k in ("index_mcp", "pinky_mcp"):
            p[k] = np.broadcast_to(np.asarray(_STILL_POSE_M[k]) + (p["wrist"] - _STILL_POSE_M["wrist"]), (T, 3))
    R = hand_frame(p["wrist"], p["index_mcp"], p["pinky_mcp"])
    quat = np.empty((T, 4))
    for k in range(T):
        quat[k] = rotation_to_quat_xyzw(R[k], quat[k - 1] if k else None)
    frames = HumanFrames.from_arrays(p["shoulder"], p["elbow"], p["wrist"], quat, side="right")
    return np.arange(T) / hz, frames


def still_arm_row(model: RobotModel, loss: LossConfig, cfg: MotionBenchConfig, noisy_hand: bool = False,
                  rcfg: RetargeterConfig = RetargeterConfig()) -> dict:  # fmt: skip
    """The live ``Retargeter`` (settings ``rcfg``) on :func:`still_arm_frames`, normalised like a
    clip: the gripper's (EE's) path length and the joint travel over the commands."""
    continuous = ~model.bounded.cpu().numpy()
    travel, settled, joints, viol, solve_s, extra = [], [], [], 0, 0.0, {}
    for seed in range(cfg.seed, cfg.seed + cfg.still_seeds):  # one noise draw is one sample: the worst of several
        t_s, frames = still_arm_frames(cfg.still_s, cfg.still_hz, cfg.still_noise_m, seed, noisy_hand)
        targets, _ = prepare_targets(model, frames, RetargetConfig(), t_s)
        run = run_live(model, loss, t_s, live_inputs(model, frames, t_s, targets)[0], rcfg)
        q = run.q_cmd_rad
        ok = np.isfinite(q).all(axis=1)
        with torch.no_grad():
            p_ee = model.link_positions(torch.as_tensor(q[ok]), [model.ee_link])[:, 0].numpy()
        travel.append(100.0 * path_length_m(p_ee))
        # from the first second on: what is left once the filter's estimates of the jitter have settled
        settled.append(100.0 * path_length_m(p_ee[int(round(cfg.still_hz)) :]))
        joints.append(joint_travel(q, continuous))
        viol += int(velocity_violations(q, t_s, model.velocity_np, continuous).sum())
        solve_s += run.solve_s
        for k, v in run.extra.items():
            extra[k] = extra.get(k, 0) + v
    return {
        "robot": model.name, "clip": STILL_ARM + (NOISY_HAND if noisy_hand else ""), "method": LIVE,
        "frames": len(t_s), "seconds": float(cfg.still_s), "noise_m": float(cfg.still_noise_m), "seeds": cfg.still_seeds,
        # the worst seed's (the target's measure), the mean beside it
        "gripper_travel_cm": max(travel), "gripper_travel_cm_mean": float(np.mean(travel)),
        "settled_travel_cm": max(settled), "joint_travel_rad": max(joints), "velocity_violations": viol,
        "frames_per_s": cfg.still_seeds * len(t_s) / solve_s if solve_s > 0 else math.inf, **extra,
    }  # fmt: skip


# ------------------------------------------------------------------------------ the bench
def read_clips(motion_dir: str | Path, max_frames: int | None = None) -> list[tuple[str, np.ndarray, HumanFrames]]:
    """``[(name, t_s, frames)]`` of every ``*.bvh`` in ``motion_dir`` as ``ocra retarget`` reads it
    (``load_clip``, default ``InputConfig``), each cut to its first ``max_frames``."""
    paths = sorted(Path(motion_dir).glob("*.bvh"))
    if not paths:
        raise FileNotFoundError(f"{motion_dir}: no .bvh clips for --motion (give a folder of BVH files)")
    out = []
    for p in paths:
        c = load_clip(p)
        out.append((p.stem, c.t_s[:max_frames], c.frames[:max_frames]))
    return out


def bench_robot(name: str, clips: list[tuple[str, np.ndarray, HumanFrames]], cfg: MotionBenchConfig, echo=print) -> tuple[list[dict], str | None]:
    """Every method on every clip for one robot, the all-clips rows and the still-arm rows;
    returns ``(rows, reference label)``."""
    model, rcfg = load_robot(name, dtype=torch.float64)
    loss = rcfg.loss
    ref = ref_label = None
    if cfg.reference:
        solver, ref_model, ref_label = reference_solver(name)
        ref = (solver, ref_model)
        t0, tg0 = clips[0][1][:2], prepare_targets(model, clips[0][2][:2], RetargetConfig(), clips[0][1][:2])
        run_reference(solver, ref_model, t0, *tg0)  # JIT compilation and first-call costs: not timed
    copy = pi_copy(name) if cfg.pi_copy else None
    rows, parts = [], {m: [] for m in METHODS}
    for clip, t_s, frames in clips:
        t_clip = time.perf_counter()
        targets, valid = prepare_targets(model, frames, RetargetConfig(), t_s)
        live_fed, live_solved = live_inputs(model, frames, t_s, targets)
        # method -> (run, the targets it solved)
        runs = {LIVE: (run_live(model, loss, t_s, live_fed), live_solved), OFFLINE: (run_offline(model, loss, t_s, targets, valid), targets)}
        if ref is not None:
            runs[REFERENCE] = (run_reference(*ref, t_s, targets, valid), targets)
        if copy is not None:  # the same targets: the copy has the robot's root frame and links
            runs[PI_COPY] = (run_offline(copy, loss, t_s, targets, valid), targets)
        best, f_best = run_best(model, targets, valid, loss, cfg)
        same = [r for r, tg in runs.values() if tg is targets]
        best, f_best = best_of_all(model, best, f_best, same, targets, loss)
        bests = {id(targets): f_best}
        for run, tg in runs.values():  # a method that solved other targets: a per-frame best of its own
            if id(tg) not in bests:
                b, f_b = run_best(model, tg, np.isfinite(tg.packed()).all(axis=1), loss, cfg)
                bests[id(tg)] = best_of_all(model, b, f_b, [r for r, t in runs.values() if t is tg], tg, loss)[1]
        for method, (run, tg) in ((BEST, (best, targets)), *runs.items()):
            fm = frame_metrics(model, run.q_rad, t_s, tg, loss, bests[id(tg)], run.solve_s, cfg.worse_tol, run.q_cmd_rad, run.extra,
                               run.q_solution_rad)  # fmt: skip
            parts[method].append(fm)
            rows.append({"robot": name, "clip": clip, "method": method, **fm.summary()})
        echo(f"{name} {clip}: {len(t_s)} frames, {time.perf_counter() - t_clip:.1f} s")
    for method in METHODS:
        if parts[method]:
            rows.append({"robot": name, "clip": ALL_CLIPS, "method": method, **FrameMetrics.combine(parts[method]).summary()})
    if cfg.still_arm:
        rows += [still_arm_row(model, loss, cfg), still_arm_row(model, loss, cfg, noisy_hand=True)]
    return rows, ref_label


def run_motion_bench(motion_dir: str | Path, cfg: MotionBenchConfig = MotionBenchConfig(), echo=print) -> dict:
    """``{"config", "machine", "reference", "rows": [...], "targets": [...], "wall_s"}``: one row per
    robot, clip (and "all clips", "still arm") and method; see the module docstring."""
    from .run import machine_info

    t0 = time.perf_counter()
    clips = read_clips(motion_dir, cfg.max_frames)
    out: dict = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
                 "motion_dir": str(motion_dir), "clips": [c[0] for c in clips],
                 "machine": machine_info(torch.device("cpu")), "reference": None, "rows": []}  # fmt: skip
    for name in cfg.robots:
        rows, label = bench_robot(name, clips, cfg, echo)
        out["rows"] += rows
        out["reference"] = label or out["reference"]
    out["targets"] = motion_targets(out["rows"])
    out["wall_s"] = time.perf_counter() - t0
    return out


def _row(rows: list[dict], robot: str, clip: str, method: str) -> dict | None:
    return next((r for r in rows if r["robot"] == robot and r["clip"] == clip and r["method"] == method), None)


def motion_targets(rows: list[dict]) -> list[dict]:
    """Issue 13's targets, each with its measured value (over all clips; ``limit`` None: reported only)."""
    out = []

    def add(target: str, value: float, limit: float | None) -> None:
        out.append({"target": target, "value": value, "limit": limit, "met": None if limit is None else bool(value <= limit)})

    for robot in dict.fromkeys(r["robot"] for r in rows):
        best, live = (_row(rows, robot, ALL_CLIPS, m) for m in (BEST, LIVE))
        if best is not None:
            if robot != "rx200":  # the rx200's 5-DOF wrist cannot follow every hand orientation
                add(f"{robot}: per-frame best orientation error median (deg)", best["orientation_deg_median"], 10.0)
            add(f"{robot}: per-frame best tool-axis error median (deg)", best["tool_axis_deg_median"], 20.0)
        if live is not None:
            add(f"{robot}: live frames worse than the per-frame best by > 1e-4", live["worse_share"], 0.02)
            add(f"{robot}: live solutions (before the command generator) worse than the per-frame best by > 1e-4",
                live["solution_worse_share"], 0.02)  # fmt: skip
            add(f"{robot}: live steps beyond the velocity limit", live["velocity_violations"], 0)
        clips = [r for r in rows if r["robot"] == robot and r["method"] == OFFLINE and r["clip"] not in (ALL_CLIPS,)]
        pairs = [(r, _row(rows, robot, r["clip"], PI_COPY)) for r in clips]
        pairs = [(r, c) for r, c in pairs if c is not None and c["joint_travel_rad"] > 0]
        if pairs:  # no joint travel that a one-turn copy avoids (5 % for two solves' differences)
            worst = max(pairs, key=lambda rc: rc[0]["joint_travel_rad"] / rc[1]["joint_travel_rad"])
            add(f"{robot}: offline joint travel / the +-pi copy's, worst clip ({worst[0]['clip']})",
                worst[0]["joint_travel_rad"] / worst[1]["joint_travel_rad"], 1.05)  # fmt: skip
        for clip in (STILL_ARM, STILL_ARM + NOISY_HAND):
            still = _row(rows, robot, clip, LIVE)
            if still is not None:
                add(f"{robot}: {clip}, gripper travel per {still['seconds']:g} s (cm)", still["gripper_travel_cm"], 2.0)
    return out


# ------------------------------------------------------------------------------ tables
COLUMNS = ("clip", "method", "EE mm (median / p95)", "upper-arm cos", "forearm cos", "orientation deg", "tool axis deg",
           "at limit", "jerk RMS rad/s^3", "worse than best (live: command / solution)", "velocity violations", "joint travel rad", "frames/s",
           "live: no command / switches")  # fmt: skip


def _pct(x: float) -> str:
    return "-" if x != x else f"{100 * x:.1f} %"


def _cells(r: dict) -> list[str]:
    live, worse = "", "-" if r["method"] == BEST else _pct(r["worse_share"])
    if r["method"] == LIVE:
        live = f"{r.get('no_command', 0)} / {r['switches'] if 'switches' in r else '-'}"
        worse = f"{worse} / {_pct(r['solution_worse_share'])}"
    return [
        r["clip"], r["method"], f"{_f(r['ee_mm_median'], 1)} / {_f(r['ee_mm_p95'], 1)}", _f(r["upper_cos_median"], 3),
        _f(r["fore_cos_median"], 3), _f(r["orientation_deg_median"], 1), _f(r["tool_axis_deg_median"], 1),
        _pct(r["at_limit_share"]), _f(r["jerk_rms"], 0), worse,
        str(r["velocity_violations"]), _f(r["joint_travel_rad"], 1), _f(r["frames_per_s"], 0), live,
    ]  # fmt: skip


def format_markdown(res: dict) -> str:
    """The tables of :func:`run_motion_bench`'s result: one per robot, the still arm, the targets."""
    rows = res["rows"]
    m = res["machine"]
    lines = [f"{len(res['clips'])} clips of `{res['motion_dir']}` ({', '.join(res['clips'])}); reference: "
             f"{res['reference'] or 'not run'}; {m['processor']}, torch {m['torch']}, {m['threads']} threads; "
             f"{res['wall_s']:.0f} s.", ""]  # fmt: skip
    for robot in dict.fromkeys(r["robot"] for r in rows):
        mine = [r for r in rows if r["robot"] == robot and not r["clip"].startswith(STILL_ARM)]
        lines += [f"#### {robot}", "", "| " + " | ".join(COLUMNS) + " |", "|---" * len(COLUMNS) + "|"]
        lines += ["| " + " | ".join(_cells(r)) + " |" for r in mine]
        lines.append("")
    still = [r for r in rows if r["clip"].startswith(STILL_ARM)]
    if still:
        lines += ["#### Still arm (live)", "", "| robot | input | gripper travel cm, worst seed (mean) | from 1 s on, cm | joint travel rad | "
                  "velocity violations | switches | frames/s |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in still:
            lines.append(f"| {r['robot']} | {r['clip']}, {r['frames']} frames over {r['seconds']:g} s, noise {100 * r['noise_m']:g} cm, "
                         f"{r.get('seeds', 1)} seeds | {_f(r['gripper_travel_cm'], 2)} ({_f(r.get('gripper_travel_cm_mean', math.nan), 2)}) | "
                         f"{_f(r['settled_travel_cm'], 2)} | {_f(r['joint_travel_rad'], 2)} | "
                         f"{r['velocity_violations']} | "
                         f"{r.get('switches', '-')} | {_f(r['frames_per_s'], 0)} |")  # fmt: skip
        lines.append("")
    if res.get("targets"):
        lines += ["#### Targets", "", "| target | measured | limit | met |", "|---|---|---|---|"]
        for t in res["targets"]:
            met = "-" if t["met"] is None else ("yes" if t["met"] else "**no**")
            limit = "-" if t["limit"] is None else f"{t['limit']:g}"
            lines.append(f"| {t['target']} | {t['value']:.4g} | {limit} | {met} |")
        lines.append("")
    return "\n".join(lines)
