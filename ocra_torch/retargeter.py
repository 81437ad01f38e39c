"""Stream retargeting: one target frame in, one safe joint command out, at every control step.

The Retargeter holds the state a stream needs: the warm start, the last command and the
time of the last good frame. The first solve (and the first after the stream was lost for
longer than ``stale_after_s``) is a batched multi-start L-BFGS; later ones warm-start from
the previous solution moved on at its last velocity (a warm L-BFGS solve by default, or
SLSQP, the reference's solver). With ``RetargeterConfig.hypotheses``, a multi-hypothesis
search (``solvers.hypotheses``) tracks other IK branches beside the warm solve and moves the
stream to one that stays better. The command is not the solution itself: a jerk-limited
trajectory generator (``command.jerk.JerkLimiter``, ``RetargeterConfig.command``) moves it
toward each solution within the joints' velocity, acceleration and jerk limits, also to a
new branch and after a lost stream (it brakes to rest over the gap, then goes on from there);
``Retargeter.brake`` gives the stop from the current command. A bad frame (NaN, degenerate arm,
beyond reach) or a failed solve returns ``ok=False`` with the reason, and leaves the warm start
and the last command untouched.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from . import native
from .command.jerk import JerkLimitConfig, JerkLimiter
from .targets.filter import FilterConfig, TargetFilter
from .targets.human import DEFAULT_PLAUSIBILITY, PACKED_SLICES, ArmPlausibility, HumanFrames, frame_problem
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
SAME_RAD = 1e-9  # a command this close to the solution (every joint) is the solution: not limited
KEEP_REL, KEEP_ABS = 1e-6, 1e-12  # a warm solution replaces the previous one where better by more than this
LIVE_COMMAND = JerkLimitConfig(synchronization="time")  # the live command generator's default
_HAND = PACKED_SLICES["p_hand_m"]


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
    # the command generator: each command moves toward the solution within the joints' velocity,
    # acceleration and jerk limits (command/jerk.py: URDF velocity, robot YAML motion_limits,
    # times its scales), the joints of each plan arriving together (LIVE_COMMAND: a still arm's
    # jittering solutions give a still gripper). None: the command is the solution itself (exact,
    # no motion limits)
    command: JerkLimitConfig | None = LIVE_COMMAND
    default_dt_s: float = 1.0 / 30.0  # the command generator's step when frames carry no time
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
        if not (math.isfinite(self.default_dt_s) and self.default_dt_s > 0):
            raise ValueError(f"default_dt_s must be a finite number > 0, got {self.default_dt_s}")


@dataclass(frozen=True)
class RetargetResult:
    ok: bool
    reason: str  # empty when ok, else why no command was produced
    joint_names: tuple[str, ...]
    q_rad: np.ndarray | None  # the command: the generator's state moved toward the solution, within the limits
    q_solution_rad: np.ndarray | None  # the solver's solution
    loss: float = math.nan  # loss terms at q_rad
    eps_s: float = math.nan
    eps_o: float = math.nan
    eps_ee: float = math.nan
    ee_error_m: float = math.nan
    solve_time_s: float = 0.0
    mode: str = ""  # 'multistart' or 'warm'
    rate_limited: bool = False  # the command differs from the solution (the motion limits held it back)
    switched: bool = False  # the stream moved to another IK branch on this frame (a better hypothesis)
    alt_loss: float = math.nan  # loss of the best other branch tracked (NaN: no search)
    extra: dict = field(default_factory=dict)
    # the target the frame was solved for, (13,) float64 in the packed layout
    # (targets.human.PACKED_SLICES): after the input filter where one runs, so the loss terms and
    # EE error above are against it; compare it with the frame given to see what the filter moved
    target_packed: np.ndarray | None = None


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
        self._warm_lbfgs = WarmLbfgs(model, loss, cfg.warm_lbfgs) if self.warm_solver == "lbfgs" else None
        self._fused = self._warm_lbfgs is not None and self._warm_lbfgs.backend == "native"
        self._arm = self._model64.proportions()
        self._p_shoulder0_list = self._arm.p_root_shoulder.to("cpu", torch.float64).tolist()
        self._reach_limit_m = reach_limit_m(self._arm, cfg.reach_margin)
        self._native = native.objective_for(self._model64, loss).single() if native.available() else None
        self._lo, self._hi = self._model64.lower_np, self._model64.upper_np
        self._periodic = periodic_mask(self._model64)
        self._zeros = np.zeros(model.dof)
        self._zeros.flags.writeable = False
        self._q_initial = None if q_initial_rad is None else self._clip(np.asarray(q_initial_rad, dtype=np.float64))
        self._hyp, self._filter = self._stream_parts()
        self._limiter = self._new_limiter()
        self.reset()

    def _new_limiter(self) -> JerkLimiter | None:
        return None if self.cfg.command is None else JerkLimiter.for_model(self._model64, self.cfg.command)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.model.joint_names

    def reset(self) -> None:
        """Forget the stream: the next solve is multi-start (seeded with the last command)."""
        self._warm: np.ndarray | None = None
        self._warm_prev: tuple[np.ndarray, float | None] | None = None  # the solution before, and its time
        self._last_cmd: np.ndarray | None = self._q_initial
        self._last_t: float | None = None  # the time of the last good frame
        self._cmd_t: float | None = None  # the time of the command's state
        self._moving = False  # the generator's state is the command's (else it starts at rest at the next one)
        self._undo = None  # the command state before the last command (withdraw)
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
        saved = (self._warm, self._last_cmd, self._last_t, self._warm_prev, self._hyp, self._filter, self._limiter, self._moving,
                 self._cmd_t, self._undo)  # fmt: skip
        self._warm, self._last_cmd, self._last_t, self._warm_prev, self._moving = None, None, None, None, False
        self._cmd_t = self._undo = None
        self._hyp, self._filter = self._stream_parts()
        self._limiter = self._new_limiter()
        try:
            for k in range(max(1, frames)):
                self.solve(target, t_s=k * self.cfg.default_dt_s)
        finally:
            (self._warm, self._last_cmd, self._last_t, self._warm_prev, self._hyp, self._filter, self._limiter,
             self._moving, self._cmd_t, self._undo) = saved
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
        if target.p_hand_m.dim() != 1:  # batch shape (): cheaper than comparing torch.Size objects
            raise ValueError(f"Retargeter.solve takes one frame; got batch shape {tuple(target.batch_shape)}")
        self._undo = None  # withdraw() undoes this frame's command only
        tgt = target.packed()  # (13,) float64: the checks and the native kernel read this
        side = target.side
        problem = frame_problem(tgt, self.cfg.plausibility)
        if problem is not None:
            return self._fail(f"invalid input: {problem}", t0)
        stale = self._last_t is not None and t_s is not None and (t_s - self._last_t) > self.cfg.stale_after_s
        if self._filter is not None:  # only a frame that passed the checks enters the filter
            if stale:
                self._filter.reset()
            tgt = self._filter(tgt, t_s)
            target = None  # the tensor frame of the filtered target, built below only where a path reads it
        dist = math.dist(tgt[_HAND].tolist(), self._p_shoulder0_list)
        if not dist <= self._reach_limit_m:
            return self._fail(f"unreachable: hand {dist:.3f} m from the robot shoulder, reach {self._arm.reach_m:.3f} m", t0)
        mode = "multistart" if (self._warm is None or stale) else "warm"
        if target is None:
            if mode == "multistart" or not self._fused or (self._hyp is not None and not self._hyp.native):
                target = HumanFrames.from_arrays(*(tgt[sl] for sl in PACKED_SLICES.values()), side=side, dtype=torch.float64)
        elif target.p_hand_m.dtype != torch.float64 or target.p_hand_m.device.type != "cpu":
            target = target.to(dtype=torch.float64, device="cpu")
        dt = self._step_dt(t_s)
        switched, alt_loss, q_terms = False, math.nan, None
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
                elif self._fused:  # the native warm step: solve, clip and terms at the solution in one call
                    w = self._warm_lbfgs.step(tgt, self._warm_start(t_s), self._warm)
                    if not w.accepted:
                        return self._fail("solver: warm L-BFGS gave a non-finite loss", t0, mode)
                    q, f_q = w.q_rad, w.loss
                else:
                    w = self._warm_lbfgs.solve(target, self._warm_start(t_s), packed=tgt)
                    if not w.accepted:
                        return self._fail("solver: warm L-BFGS gave a non-finite loss", t0, mode)
                    q, f_q = w.q_rad, w.loss
                # the previous solution stays unless the new one is better at this target (a still
                # target gives a still solution: no drift along a flat valley of a redundant arm)
                fused = self._fused and self._slsqp is None
                q_terms = w.terms if fused else None
                f_new = q_terms[0] if fused else f_q
                prev_terms = w.prev_terms if fused else self._terms(self._warm, target, tgt)
                if not prev_terms[0] > f_new + KEEP_REL * abs(prev_terms[0]) + KEEP_ABS:
                    q, f_q, q_terms = self._warm, prev_terms[0], prev_terms
                if self._hyp is not None:
                    q_in = self._clip(q)
                    h = self._hyp.update(target, tgt, q_in, f_q, dt if dt > 0 else self.cfg.default_dt_s)
                    alt_loss, switched = h.loss, h.switch
                    if switched:  # another branch stayed better: the stream moves there
                        q = nearest_equivalent(h.q_rad, q_in, self._periodic, self._lo, self._hi)
                        self._warm_prev = None  # no velocity carries over into the new branch
            if not all(map(math.isfinite, q.tolist())):  # (dof,): cheaper than numpy's reduction
                return self._fail("solver: non-finite solution", t0, mode)
            q = self._clip(q)
            cmd, limited = self._command(q, dt, jump=switched or mode == "multistart", stale=stale)
            if mode == "warm" and q_terms is not None and not switched and not limited:
                terms = q_terms  # the terms at the solution, which is the command
            else:
                terms = self._terms(cmd, target, tgt)
        except Exception as exc:
            self.withdraw()  # a command state moved before the failure goes back
            return self._fail(f"solver error: {type(exc).__name__}: {exc}", t0, mode)
        return self._accept(q, cmd, limited, terms, mode, t_s, t0, switched, alt_loss, tgt)

    def _step_dt(self, t_s: float | None) -> float:
        """The time (s) the command moves on at this frame: since the command's state (the last
        command, or the end of a stop), or one nominal step (``default_dt_s``) where a frame
        carries no time or no command came before."""
        if t_s is None or self._cmd_t is None:
            return self.cfg.default_dt_s
        return max(t_s - self._cmd_t, 0.0)

    def _command(self, q: np.ndarray, dt: float, jump: bool, stale: bool) -> tuple[np.ndarray, bool]:
        """The command for solution ``q`` after ``dt`` s, and whether it differs from ``q``. The
        first command (none before, no ``q_initial_rad``) is the solution itself, at rest;
        after a reset the generator starts at rest at the last command. ``jump``: the solution
        may have jumped (multi-start, a new branch): the command arrives there at rest.
        ``stale``: the stream was lost for ``dt``: the command brakes over the gap (as far as
        the stop goes) and this frame's command is where that leaves it."""
        lim = self._limiter
        self._undo = (self._last_cmd, self._cmd_t, self._moving, lim.state if lim is not None and self._moving else None)
        if lim is None:
            return q, False
        if stale and self._moving:
            self._limiter.brake_step(dt)
            dt = 0.0
        if not self._moving:
            self._moving = True
            if self._last_cmd is None:
                self._limiter.reset(q)
                return q, False
            self._limiter.reset(self._last_cmd)
        cmd = self._limiter.step(q, dt, v_target=self._zeros if jump else None)
        if all(abs(d) <= SAME_RAD for d in (cmd - q).tolist()):  # NaN compares False: limited
            return q, False
        return cmd, True

    @property
    def command_at_rest(self) -> bool:
        """The command generator is at rest (or there is none): :meth:`brake` has nothing to stop."""
        return self._limiter is None or not self._moving or self._limiter.at_rest

    def brake(self, dt_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The stop from the current command: each joint brought to rest as fast as its velocity,
        acceleration and jerk limits allow (``JerkLimiter.brake``), sampled every ``dt_s``
        (default ``default_dt_s``) from ``t = 0`` (the current command) to the moment the last
        joint is at rest: ``(t_s (N,), q_rad (N, dof))``, ``t_s`` from the last frame's time. The
        command is then at rest at ``q_rad[-1]`` at the stop's end (the last frame's time +
        ``t_s[-1]``), and the next frame moves on from there. Without a generator
        (``command=None``) or already at rest: one sample, the last command; before any command:
        none."""
        dt = self.cfg.default_dt_s if dt_s is None else dt_s
        if self._last_cmd is None:
            return np.zeros(0), np.zeros((0, self.model.dof))
        if self.command_at_rest:
            return np.zeros(1), self._last_cmd[None].copy()
        t, q = self._limiter.brake(dt)
        self._last_cmd, self._undo = q[-1].copy(), None
        if self._cmd_t is not None:
            self._cmd_t += float(t[-1])
        return t, q

    def settle(self) -> None:
        """The robot is at rest at the last command (e.g. a trajectory goal ending at rest there
        has finished): the command generator's velocity and acceleration are set to zero."""
        self._undo = None
        if self._limiter is not None and self._moving and self._last_cmd is not None:
            self._limiter.reset(self._last_cmd)

    def withdraw(self) -> None:
        """The last command was not sent (it aged past a limit during the solve, or the stream
        went stale): the command's state goes back to before it, so the next command, and the
        stop, continue from what the robot was last given. Once per command; the warm start
        keeps the solution."""
        if self._undo is None:
            return
        self._last_cmd, self._cmd_t, self._moving, state = self._undo
        self._undo = None
        if state is not None:
            self._limiter.reset(*state)

    def _accept(self, q: np.ndarray, cmd: np.ndarray, limited: bool, terms, mode: str, t_s: float | None, t0: float,
                switched: bool, alt_loss: float, tgt: np.ndarray) -> RetargetResult:  # fmt: skip
        """Take the solution ``q`` and command ``cmd`` (with its ``terms``) as the stream's new state."""
        self._warm_prev = None if mode == "multistart" or switched else (self._warm, self._last_t)
        self._warm = q
        self._last_cmd = cmd
        if t_s is not None:
            self._last_t = self._cmd_t = t_s
        return RetargetResult(True, "", self.joint_names, cmd, q, *terms, time.perf_counter() - t0, mode, limited, switched, alt_loss,
                              target_packed=tgt)  # fmt: skip
