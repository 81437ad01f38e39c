"""Stream retargeting: one target frame in, one safe joint command out, at every control step.

The Retargeter holds the state a stream needs: the warm start, the last command and the
time of the last good frame. The first solve (and the first after the stream was lost for
longer than ``stale_after_s``) is a batched multi-start L-BFGS; later ones warm-start from
the previous solution moved on at its last velocity (a warm L-BFGS solve by default, or
SLSQP, the reference's solver). With ``RetargeterConfig.hypotheses``, a multi-hypothesis
search (``solvers.hypotheses``) tracks other IK branches beside the warm solve and moves the
stream to one that stays better; the rate limit takes the command there. A bad
frame (NaN, degenerate arm, beyond reach) or a failed solve returns ``ok=False`` with the
reason, and leaves the warm start and the last command untouched.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import native
from .targets.filter import FilterConfig, TargetFilter
from .targets.human import DEFAULT_PLAUSIBILITY, PACKED_SLICES, ArmPlausibility, HumanFrames, packed_problems
from .loss.terms import LossConfig
from .targets.normalize import reach_limit_m
from .loss.objective import fk_targets, ocra_loss
from .model.branches import nearest_equivalent, periodic_mask
from .model.robot import RobotModel
from .solvers.lbfgs import LbfgsConfig, lbfgs_multistart
from .solvers.hypotheses import HypothesisConfig, HypothesisSearch, search_runs
from .solvers.lbfgs_warm import WARM_LBFGS, WarmLbfgs
from .solvers.slsqp import SlsqpConfig, SlsqpSolver

WARM_SOLVERS = ("lbfgs", "slsqp")
WARM_STARTS = ("predict", "previous")


@dataclass(frozen=True)
class RetargeterConfig:
    # solver for warm-started frames: 'lbfgs' (WarmLbfgs: one warm L-BFGS solve, exact on
    # reachable targets; one native kernel call, or the torch L-BFGS where the kernel is not
    # built) or 'slsqp' (the reference's solver, through scipy.optimize.minimize)
    warm_solver: str = "lbfgs"
    # 'predict': start from the previous solution moved on at its last velocity (constant-velocity
    # prediction, clipped into the limits), which on a smooth stream halves the SLSQP evaluations;
    # 'previous': the previous solution itself (the reference)
    warm_start: str = "predict"
    multistart: LbfgsConfig = LbfgsConfig()  # first solve / after a lost stream
    warm_lbfgs: LbfgsConfig = WARM_LBFGS
    slsqp: SlsqpConfig = SlsqpConfig()
    stale_after_s: float = 0.5  # a gap between good frames longer than this counts as a lost stream
    max_speed_scale: float | None = 1.0  # per-step limit: scale * URDF joint velocity; None disables it
    default_dt_s: float = 1.0 / 30.0  # step used for the rate limit when frames carry no time
    # A hand beyond margin * the robot's reach is not sent to the solver. 5 % slack: arms whose
    # offsets keep them from straightening fully (UR5) still take a straight human arm.
    reach_margin: float = 1.05
    # a frame with a segment or position beyond these limits is corrupt data: no command
    plausibility: ArmPlausibility = DEFAULT_PLAUSIBILITY
    # the One Euro filter and deadband on the targets (targets/filter.py, docs/tracking.md): a
    # still arm gives a still robot. None: every frame solved as it comes (exact tracking)
    filter: FilterConfig | None = FilterConfig()
    # other IK branches tracked beside the warm solve; the stream moves to one that stays
    # better for longer than the move takes (solvers/hypotheses.py, docs/solvers.md). Off by
    # default: on the shared clips at their 30 Hz clock the person outruns the robots' velocity
    # limits, the command lags the solution, and moving to another branch did not bring the
    # commanded hand closer (docs/solvers.md); it costs about 0.6 ms a frame.
    # None: the warm solve alone (the branch of the first frame)
    hypotheses: HypothesisConfig | None = None

    def __post_init__(self) -> None:
        if self.warm_solver not in WARM_SOLVERS:
            raise ValueError(f"warm_solver must be one of {WARM_SOLVERS}, got {self.warm_solver!r}")
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {self.warm_start!r}")
        if not self.reach_margin > 0:
            raise ValueError(f"reach_margin must be > 0, got {self.reach_margin}")
        if self.max_speed_scale is not None and not self.max_speed_scale > 0:
            raise ValueError(f"max_speed_scale must be > 0 or None, got {self.max_speed_scale}")


@dataclass(frozen=True)
class RetargetResult:
    ok: bool
    reason: str  # empty when ok, else why no command was produced
    joint_names: tuple[str, ...]
    q_rad: np.ndarray | None  # the command: solution after the rate limit, within joint limits
    q_solution_rad: np.ndarray | None  # the solver's solution before the rate limit
    loss: float = math.nan  # loss terms at q_rad
    eps_s: float = math.nan
    eps_o: float = math.nan
    eps_ee: float = math.nan
    ee_error_m: float = math.nan
    solve_time_s: float = 0.0
    mode: str = ""  # 'multistart' or 'warm'
    rate_limited: bool = False
    switched: bool = False  # the stream moved to another IK branch on this frame (a better hypothesis)
    alt_loss: float = math.nan  # loss of the best other branch tracked (NaN: no search)
    extra: dict = field(default_factory=dict)


def predict_start(q_last: np.ndarray, q_before: np.ndarray, dt_now: float | None, dt_before: float | None,
                  lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Constant-velocity prediction of the next solution: ``q_last`` moved on by its last step,
    scaled by ``dt_now / dt_before`` (1 when either is unknown; at most 2), within the limits."""
    scale = 1.0
    if dt_now is not None and dt_before is not None:
        scale = dt_now / dt_before if dt_before > 0 else 0.0
    return np.minimum(np.maximum(q_last + min(max(scale, 0.0), 2.0) * (q_last - q_before), lower), upper)


class Retargeter:
    """Warm-started stream solver for one robot. Not thread-safe: one stream per instance."""

    def __init__(
        self,
        model: RobotModel,
        loss: LossConfig = LossConfig(),
        cfg: RetargeterConfig = RetargeterConfig(),
        q_initial_rad=None,
    ) -> None:
        self.model = model
        self.loss_cfg = loss
        self.cfg = cfg
        self._model64 = model.to(dtype=torch.float64, device="cpu")
        self.warm_solver = cfg.warm_solver
        self._slsqp = SlsqpSolver(self._model64, loss, cfg.slsqp) if self.warm_solver == "slsqp" else None
        v_cmd = model.velocity_np * (cfg.max_speed_scale or 1.0)  # the rate limit's joint speeds
        self._warm_lbfgs = WarmLbfgs(model, loss, cfg.warm_lbfgs, v_max=v_cmd) if self.warm_solver == "lbfgs" else None
        self._fused = self._warm_lbfgs is not None and self._warm_lbfgs.backend == "native"
        self._arm = self._model64.proportions()
        self._p_shoulder0 = self._arm.p_root_shoulder.to("cpu", torch.float64).numpy()
        self._reach_limit_m = reach_limit_m(self._arm, cfg.reach_margin)
        self._native = native.objective_for(self._model64, loss).single() if native.available() else None
        self._v_max = self._model64.velocity_np.copy()
        self._lo, self._hi = self._model64.lower_np, self._model64.upper_np
        self._periodic = periodic_mask(self._model64)
        self._q_initial = None if q_initial_rad is None else self._clip(np.asarray(q_initial_rad, dtype=np.float64))
        self._hyp, self._filter = self._stream_parts()
        self.reset()

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.model.joint_names

    def reset(self) -> None:
        """Forget the stream: the next solve is multi-start (seeded with the last command)."""
        self._warm: np.ndarray | None = None
        self._warm_prev: tuple[np.ndarray, float | None] | None = None  # the solution before, and its time
        self._last_cmd: np.ndarray | None = self._q_initial
        self._last_t: float | None = None
        if self._hyp is not None:
            self._hyp.reset()
        if self._filter is not None:
            self._filter.reset()

    def _stream_parts(self) -> tuple[HypothesisSearch | None, TargetFilter | None]:
        """A fresh branch search and input filter, each where the config asks for it."""
        cfg = self.cfg
        hyp = HypothesisSearch(self._model64, self.loss_cfg, cfg.hypotheses) if search_runs(cfg.hypotheses) else None
        return hyp, None if cfg.filter is None else TargetFilter(cfg.filter, self._arm.arm_m)

    @property
    def switches(self) -> int:
        """How often the stream moved to another IK branch since the last :meth:`reset`."""
        return 0 if self._hyp is None else self._hyp.switches

    def warm_up(self, frames: int = 3) -> float:
        """Solve a few frames of a target the robot reaches at its home pose (one multi-start,
        then warm solves) and forget them. The one-time costs of a first solve (lazy imports
        inside torch, allocator growth: 0.3 s to several seconds on a loaded machine) are then
        paid here, not on the operator's first frame. The stream state is left as it was.
        Returns the seconds it took."""
        t0 = time.perf_counter()
        q_home = torch.as_tensor(self._model64.home_q_np(), dtype=torch.float64)
        target = fk_targets(self._model64, q_home)
        saved = (self._warm, self._last_cmd, self._last_t, self._warm_prev, self._hyp, self._filter)
        self._warm, self._last_cmd, self._last_t, self._warm_prev = None, None, None, None
        self._hyp, self._filter = self._stream_parts()
        try:
            for k in range(max(1, frames)):
                self.solve(target, t_s=k * self.cfg.default_dt_s)
        finally:
            self._warm, self._last_cmd, self._last_t, self._warm_prev, self._hyp, self._filter = saved
        return time.perf_counter() - t0

    def _warm_start(self, t_s: float | None) -> np.ndarray:
        """Where the warm solve starts: the previous solution, or (``warm_start='predict'``) that
        solution moved on by its last step, scaled by the ratio of the frame intervals."""
        if self.cfg.warm_start == "previous" or self._warm_prev is None:
            return self._warm
        q_before, t_before = self._warm_prev
        dt_now = dt_before = None
        if t_s is not None and self._last_t is not None and t_before is not None:
            dt_now, dt_before = t_s - self._last_t, self._last_t - t_before
        return predict_start(self._warm, q_before, dt_now, dt_before, self._model64.lower_np, self._model64.upper_np)

    def _terms(self, q_rad: np.ndarray, target: HumanFrames, tgt: np.ndarray) -> tuple[float, float, float, float, float]:
        """Loss, eps_s, eps_o, eps_ee and the EE-to-hand distance (m) at ``q_rad``: one native
        evaluation where the kernel is built (a few microseconds), else the torch definition."""
        if self._native is not None:
            self._native.set_packed_target(tgt)
            return self._native.terms(q_rad)
        with torch.no_grad():
            q = torch.from_numpy(q_rad)
            terms = ocra_loss(self._model64, q, target, self.loss_cfg)
            ee = float((self._model64.fk(q).p_root_chain[-1] - target.p_hand_m).norm())
        return float(terms.total), float(terms.eps_s), float(terms.eps_o), float(terms.eps_ee), ee

    def _clip(self, q: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(q, self._lo), self._hi)

    def _lbfgs(self, target: HumanFrames, cfg: LbfgsConfig, warm: np.ndarray) -> np.ndarray:
        """The multi-start's best solution; its other solutions (best first) seed the hypotheses."""
        m = self.model
        res = lbfgs_multistart(
            m, target.unsqueeze(0), self.loss_cfg, cfg, warm=torch.as_tensor(warm[None], dtype=m.dtype, device=m.device),
            return_all=self._hyp is not None,
        )
        if self._hyp is not None:
            order = res.loss_all[0].argsort()[1:]
            self._hyp.seed(res.q_all[0][order].detach().to("cpu", torch.float64).numpy())
        return res.q_rad[0].detach().to("cpu", torch.float64).numpy()

    def _fail(self, reason: str, t0: float, mode: str = "") -> RetargetResult:
        return RetargetResult(False, reason, self.joint_names, None, None, solve_time_s=time.perf_counter() - t0, mode=mode)

    def solve(self, target: HumanFrames, t_s: float | None = None) -> RetargetResult:
        """Retarget one frame (batch shape ``()``, robot root frame, already normalised)."""
        t0 = time.perf_counter()
        if target.batch_shape != torch.Size([]):
            raise ValueError(f"Retargeter.solve takes one frame; got batch shape {tuple(target.batch_shape)}")
        tgt = target.packed()  # (13,) float64: the checks and the native kernel read this
        side = target.side
        problems = [what for what, mask in packed_problems(tgt, self.cfg.plausibility) if mask]
        if problems:
            return self._fail(f"invalid input: {problems[0]}", t0)
        stale = self._last_t is not None and t_s is not None and (t_s - self._last_t) > self.cfg.stale_after_s
        if self._filter is not None:  # only a frame that passed the checks enters the filter
            if stale:
                self._filter.reset()
            tgt = self._filter(tgt, t_s)
            target = None  # the tensor frame of the filtered target, built below only where a path reads it
        d = tgt[PACKED_SLICES["p_hand_m"]] - self._p_shoulder0
        dist = math.sqrt(float(d @ d))
        if not dist <= self._reach_limit_m:
            return self._fail(f"unreachable: hand {dist:.3f} m from the robot shoulder, reach {self._arm.reach_m:.3f} m", t0)
        mode = "multistart" if (self._warm is None or stale) else "warm"
        if target is None:
            if mode == "multistart" or not self._fused or (self._hyp is not None and not self._hyp.native):
                target = HumanFrames.from_arrays(*(tgt[sl] for sl in PACKED_SLICES.values()), side=side, dtype=torch.float64)
        elif target.p_hand_m.dtype != torch.float64 or target.p_hand_m.device.type != "cpu":
            target = target.to(dtype=torch.float64, device="cpu")
        dt_rate = self._rate_dt(t_s, stale)
        switched, alt_loss = False, math.nan
        try:  # a solver failure must never escape into a control loop
            if mode == "multistart":
                seed = self._last_cmd if self._last_cmd is not None else self._model64.home_q_np()
                # +-2 pi joints: of the solution's equivalent values, the one nearest the last command
                q = nearest_equivalent(self._lbfgs(target, self.cfg.multistart, seed), seed, self._periodic, self._lo, self._hi)
            else:
                if self._slsqp is not None:
                    r = self._slsqp.solve(target, self._warm_start(t_s), warm=True)
                    if not r.accepted:
                        return self._fail(f"solver: SLSQP did not converge ({r.message})", t0, mode)
                    q, f_q = r.q_rad, r.loss
                elif self._fused:  # the native warm step: solve, clip, rate limit and terms in one call
                    w = self._warm_lbfgs.step(tgt, self._warm_start(t_s), self._last_cmd, dt_rate)
                    if not w.accepted:
                        return self._fail("solver: warm L-BFGS gave a non-finite loss", t0, mode)
                    q, f_q = w.q_rad, w.loss
                else:
                    w = self._warm_lbfgs.solve(target, self._warm_start(t_s), packed=tgt)
                    if not w.accepted:
                        return self._fail("solver: warm L-BFGS gave a non-finite loss", t0, mode)
                    q, f_q = w.q_rad, w.loss
                if self._hyp is not None:
                    q_in = self._clip(q)
                    h = self._hyp.update(target, tgt, q_in, f_q, self.cfg.default_dt_s if dt_rate is None else dt_rate)
                    alt_loss, switched = h.loss, h.switch
                    if switched:  # another branch stayed better: the stream moves there
                        q = nearest_equivalent(h.q_rad, q_in, self._periodic, self._lo, self._hi)
                        self._warm_prev = None  # no velocity carries over into the new branch
                if self._fused and not switched:
                    return self._accept(w.q_rad, w.cmd_rad, w.rate_limited, w.cmd_terms, mode, t_s, t0, alt_loss=alt_loss)
        except Exception as exc:
            return self._fail(f"solver error: {type(exc).__name__}: {exc}", t0, mode)
        if not np.all(np.isfinite(q)):
            return self._fail("solver: non-finite solution", t0, mode)
        q = self._clip(q)
        cmd, limited = q, False
        if dt_rate is not None:
            step = self.cfg.max_speed_scale * self._v_max * dt_rate
            cmd = self._clip(self._last_cmd + np.minimum(np.maximum(q - self._last_cmd, -step), step))
            limited = bool(np.any(np.abs(cmd - q) > 1e-12))
        return self._accept(q, cmd, limited, self._terms(cmd, target, tgt), mode, t_s, t0, switched, alt_loss)

    def _rate_dt(self, t_s: float | None, stale: bool) -> float | None:
        """The time step (s) of this frame's rate limit, or None where no limit applies (disabled,
        or no command yet). After a lost stream, one nominal step: move no faster than that."""
        if self.cfg.max_speed_scale is None or self._last_cmd is None:
            return None
        if stale or t_s is None or self._last_t is None:
            return self.cfg.default_dt_s
        return max(t_s - self._last_t, 0.0)

    def _accept(self, q: np.ndarray, cmd: np.ndarray, limited: bool, terms, mode: str, t_s: float | None, t0: float,
                switched: bool = False, alt_loss: float = math.nan) -> RetargetResult:  # fmt: skip
        """Take the solution ``q`` and command ``cmd`` (with its ``terms``) as the stream's new state."""
        self._warm_prev = None if mode == "multistart" or switched else (self._warm, self._last_t)
        self._warm = q
        self._last_cmd = cmd
        if t_s is not None:
            self._last_t = t_s
        return RetargetResult(True, "", self.joint_names, cmd, q, *terms, time.perf_counter() - t0, mode, limited, switched, alt_loss)
