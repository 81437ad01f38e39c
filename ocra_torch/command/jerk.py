"""Jerk-limited online trajectory generation over a stream of joint targets (Ruckig).

:class:`JerkLimiter` holds the commanded state (position, velocity, acceleration per joint) and
moves it toward each new target along a Ruckig trajectory that keeps every joint's velocity,
acceleration and jerk within its limits (``RobotModel.velocity_np``, ``acceleration_np``,
``jerk_np``, times the scales of :class:`JerkLimitConfig`). The clock may be irregular: each
``step(q_target, dt_s)`` plans from the current state (``Ruckig.calculate``, no fixed control
cycle) and samples the plan ``dt_s`` later (``Trajectory.at_time``). Each plan starts where the
state is, so the command is twice continuously differentiable with its jerk within the limit,
however the targets jump. ``synchronization="joint"`` (the default here, and offline on a
known path with its velocities) plans each joint on its own, as fast as its own limits allow;
``"time"`` (the live ``Retargeter``'s default) makes the joints of a plan arrive together
(Ruckig's time synchronisation): the command heads straight for the target in joint space, so
the tool does not wander off the path between two poses, and a still operator whose targets
jitter gets a still robot (docs/solvers.md).

Target velocity (``JerkLimitConfig.target_velocity``; measured in docs/solvers.md):

- ``"zero"`` (default): the time-optimal plan to rest at the target. Closest on the shared
  clips, where the person outruns the robots' acceleration limits; on slow motion the command
  trails by about a joint's stopping distance;
- ``"estimate"``: the plan ends at the target moving at the target stream's velocity (backward
  difference of the last two targets, clipped to the velocity limit and to a speed from which
  the joint still stops within its position limits; zero for a joint whose target moves back
  toward it) and takes at least ``dt_s``: where the limits allow, the command is on the target
  at the next sample, moving with it (slow motion tracked about 5x closer than with ``"zero"``).

Position limits: Ruckig's community edition does not plan around position limits (it ignores
``min_position`` / ``max_position``; that is Ruckig Pro), so they are held here. Targets are
clipped into the limits; a target velocity is capped as above; a plan whose positions leave
the limits is replaced by the next of: the plan to rest at the target, the same with the joints
unsynchronised, the plan the state is already on (which stays within them), the stop
(:meth:`JerkLimiter.brake`). The positions a plan reaches are computed here from its profiles
(:func:`position_bounds`): Ruckig 0.19's ``Trajectory.position_extrema`` misses an extremum
inside a constant-acceleration phase (it looks for zero velocity only in phases of non-zero
jerk; upstream pantor/ruckig#215, open, fixed in Ruckig Pro only), which let a plan through
that left a limit by 0.2 rad. Starting within the limits,
every state then lies on a plan that comes to rest within them, and nothing is clipped on the
shared clips. A state that cannot stop before a limit (``reset`` with a velocity toward a
limit) has its position clipped there and that joint's velocity and acceleration set to zero:
the acceleration limit is then broken on that step (counted in :attr:`JerkLimiter.clipped`,
and logged). Overshoots below ``POSITION_TOL_RAD`` (rounding) are clipped without that.

Full-turn joints (``model.branches.periodic_mask``): each target is moved by whole turns to the
equivalent value nearest the current state (``nearest_equivalent``) before planning, so a
joint never travels the long way round.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from ..model.branches import nearest_equivalent, periodic_mask

_LOG = logging.getLogger(__name__)

TARGET_VELOCITIES = ("zero", "estimate")
SYNCHRONIZATIONS = ("time", "joint")
NO_LIMIT = (1e3, 1e5, 1e7)  # velocity, acceleration, jerk taken for a joint whose limit is inf (none)
POSITION_TOL_RAD = 1e-7  # an overshoot of a position limit below this is rounding: clipped silently
_OK = (Result.Working, Result.Finished)
SPEED_SLACK = 1.01  # on excursion_bound, the position check's shortcut (rounding of Ruckig's profiles)


@dataclass(frozen=True)
class JerkLimitConfig:
    """Limits of the commanded motion, as multiples of the robot's (URDF velocity; robot YAML
    acceleration and jerk, ``model.robot.MotionLimits``), and how targets are approached."""

    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    jerk_scale: float = 1.0
    # 'zero': the time-optimal plan to rest at the target; 'estimate': reach the target moving
    # at the target stream's velocity, in no less than the step (module docstring). 'zero'
    # tracks the shared clips closer; 'estimate' tracks slow motion 5x closer (docs/solvers.md)
    target_velocity: Literal["zero", "estimate"] = "zero"
    # 'joint': each joint planned on its own, as fast as its own limits allow (one Ruckig
    # calculation per joint; closer on slow motion; offline's tracking of a known path with its
    # velocities); 'time': the joints of a plan arrive together (Ruckig's time synchronisation:
    # the command heads straight for the target in joint space, the faster joints held back; the
    # live Retargeter's default: a still arm's jittering solutions moved the gripper less than
    # with 'joint' on every built-in (the rx200's 1.4x less in the worst of 10 noise draws), and
    # the command was closer on the shared clips on three of the four built-ins, docs/solvers.md)
    synchronization: Literal["time", "joint"] = "joint"

    def __post_init__(self) -> None:
        for name in ("velocity_scale", "acceleration_scale", "jerk_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.target_velocity not in TARGET_VELOCITIES:
            raise ValueError(f"target_velocity must be one of {TARGET_VELOCITIES}, got {self.target_velocity!r}")
        if self.synchronization not in SYNCHRONIZATIONS:
            raise ValueError(f"synchronization must be one of {SYNCHRONIZATIONS}, got {self.synchronization!r}")


def stop_velocity(distance, a_max, j_max) -> np.ndarray:
    """The largest speed (>= 0) from which a joint at zero acceleration comes to rest within
    ``distance`` (>= 0) under acceleration limit ``a_max`` and jerk limit ``j_max``: the inverse
    of the time-optimal stopping distance, ``v sqrt(v / J)`` for ``v <= A^2 / J``, else
    ``v^2 / (2 A) + v A / (2 J)``."""
    d = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
    a, j = np.asarray(a_max, dtype=np.float64), np.asarray(j_max, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        v_short = np.cbrt(d * d * j)
        v_long = -a * a / (2 * j) + np.sqrt(a**4 / (4 * j * j) + 2 * a * d)
    return np.where(d <= a**3 / (j * j), v_short, v_long)


def position_bounds(traj: Trajectory, joints=None) -> list[tuple[float, float]]:
    """``[(min, max)]`` of the position of each joint of ``joints`` (default all) over a Ruckig
    trajectory of the position interface (one section, as :meth:`Ruckig.calculate` gives without
    waypoints): Ruckig's ``position_extrema`` (the phase boundaries, the end, and the zeros of
    the velocity inside the phases of non-zero jerk), with what Ruckig 0.19 leaves out added
    here: the zero of the velocity inside a phase of constant acceleration (zero jerk), in the
    profile's 7 phases and its brake pre-phases, and the drift at the final velocity of a joint
    that arrives before the others (no synchronisation)."""
    duration = traj.duration
    extrema, profiles = traj.position_extrema, traj.profiles[0]
    out = []
    for i in range(len(profiles)) if joints is None else joints:
        e, pr = extrema[i], profiles[i]
        lo, hi = e.min, e.max
        v = pr.v
        if min(v) < 0.0 < max(v):
            # a velocity zero inside phase k shows as a sign change across it; Ruckig covers the
            # phases of non-zero jerk, this the phases of constant acceleration
            t, j, a, p = pr.t, pr.j, pr.a, pr.p
            for k in range(7):
                if v[k] * v[k + 1] < 0.0 and j[k] == 0.0 and a[k] != 0.0:
                    r = -v[k] / a[k]
                    if 0 < r < t[k]:
                        x = p[k] + r * (v[k] + r * a[k] / 2)
                        lo, hi = min(lo, x), max(hi, x)
        br = pr.brake  # the brake pre-phases and the drift are rare
        br_duration = br.duration
        if br_duration > 0:
            for T, J, A, V, P in zip(br.t, br.j, br.a, br.v, br.p):
                if T > 0 and J == 0.0 and A != 0.0:
                    r = -V / A
                    if 0 < r < T:
                        x = P + r * (V + r * A / 2)
                        lo, hi = min(lo, x), max(hi, x)
        if v[7] != 0.0:
            t = pr.t
            drift = duration - br_duration - sum(t)
            if drift > 0:
                a, p = pr.a, pr.p
                x = p[7] + drift * (v[7] + drift * a[7] / 2)
                lo, hi = min(lo, x), max(hi, x)
        out.append((lo, hi))
    return out


def excursion_bound(v0: float, a0: float, v_max: float, half_inv_jerk: float, duration: float, drifts: bool) -> float:
    """How far a joint's position can pass Ruckig's ``position_extrema`` along a plan of
    ``duration`` s from velocity ``v0`` and acceleration ``a0`` (velocity limit ``v_max``,
    ``half_inv_jerk`` = ``1 / (2 j_max)``). The extrema hold the phase boundaries; what they miss
    (:func:`position_bounds`) is a velocity zero inside a phase of constant acceleration, reached
    from the phase's start at a speed ``V <= v_max`` in ``r <= duration``: at most ``V r / 2``
    beyond. A state beyond the limits gets a brake pre-phase, in which the speed grows at most
    by ``a0^2 / (2 j_max)`` while the acceleration is taken to zero at the jerk limit; there,
    and for a plan arriving with a velocity (``drifts``: a joint arriving early drifts on), the
    bound is the distance at that speed over the whole plan. Times ``SPEED_SLACK`` for rounding."""
    s0 = abs(v0) + a0 * a0 * half_inv_jerk
    if s0 <= v_max and not drifts:
        return SPEED_SLACK * 0.5 * v_max * duration
    return SPEED_SLACK * (v_max if v_max >= s0 else s0) * duration


def _any(x: np.ndarray) -> bool:
    """``x.any()`` for a vector of a few joints (numpy's reduction costs several times more there)."""
    return any(x.tolist())


def _as_vector(x, n: int, what: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"{what}: expected {n} values (one per joint), got shape {np.shape(x)}")
    return v


class _Planner:
    """Ruckig's objects for a set of joints (all of them, or one in 'joint' mode), and the plan
    the state is on (``plan_traj``, ``plan_t``: the state's time along it)."""

    def __init__(self, lower, upper, v_max, a_max, j_max) -> None:
        n = self.n = len(lower)
        self.bounded = np.isfinite(lower) & np.isfinite(upper)
        self._bounded_idx = np.flatnonzero(self.bounded).tolist()
        self._lo_tol = [float(lower[i]) - POSITION_TOL_RAD for i in self._bounded_idx]
        self._hi_tol = [float(upper[i]) + POSITION_TOL_RAD for i in self._bounded_idx]
        self._v_b = [float(v_max[i]) for i in self._bounded_idx]
        self._half_inv_j = [0.5 / float(j_max[i]) for i in self._bounded_idx]
        self._checks = list(zip(range(len(self._bounded_idx)), self._bounded_idx, self._lo_tol, self._hi_tol, self._v_b, self._half_inv_j))
        self.ruckig, self.traj, self.plan_traj = Ruckig(n), Trajectory(n), Trajectory(n)
        self.plan_t: float | None = None  # None: no plan (after a reset or a stop)
        self.check_positions = True  # False: plans are not checked against the position limits (track_path's fast pass)
        self.inp = self._input(ControlInterface.Position, Synchronization.Time, v_max, a_max, j_max)
        zero = np.zeros(n)
        # advance's plans to rest, in order: per joint (True) unsynchronised first
        self._rest_tries = {per: [(zero, None, sync) for sync in (syncs if n > 1 else syncs[:1])]
                            for per, syncs in ((True, (Synchronization.No, Synchronization.Time)),
                                               (False, (Synchronization.Time, Synchronization.No)))}  # fmt: skip
        self.brake_inp = self._input(ControlInterface.Velocity, Synchronization.No, v_max, a_max, j_max)

    def _input(self, interface, sync, v_max, a_max, j_max) -> InputParameter:
        inp = InputParameter(self.n)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = v_max.tolist(), a_max.tolist(), j_max.tolist()
        inp.target_velocity = inp.target_acceleration = [0.0] * self.n
        inp.control_interface, inp.synchronization = interface, sync
        return inp

    def _within(self, v: list[float], a: list[float], drifts: bool) -> bool:
        """The trajectory in ``self.traj``, planned from velocity ``v`` and acceleration ``a``,
        stays within the position limits. A joint whose Ruckig extrema lie farther inside the
        limits than :func:`excursion_bound` is within them without more (the common case: this
        runs on every live frame); the others are checked exactly (:func:`position_bounds`)."""
        traj = self.traj
        extrema, duration = traj.position_extrema, traj.duration
        exact = []
        for k, i, lo, hi, v_b, hij in self._checks:
            e = extrema[i]
            mn, mx = e.min, e.max
            if mn < lo or mx > hi:
                return False
            reach = excursion_bound(v[i], a[i], v_b, hij, duration, drifts)
            if mn - reach < lo or mx + reach > hi:
                exact.append(k)
        if exact:
            for k, (mn, mx) in zip(exact, position_bounds(traj, [self._bounded_idx[k] for k in exact])):
                if mn < self._lo_tol[k] or mx > self._hi_tol[k]:
                    return False
        return True

    def plan(self, q, v: list[float], a: list[float], target, v_t, min_duration, sync) -> bool:
        """A plan from ``(q, v, a)`` (``v``, ``a``: lists) to ``target`` arriving at ``v_t`` in
        ``self.traj``; True when Ruckig found one and it stays within the position limits."""
        inp = self.inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = q.tolist(), v, a
        v_t = v_t.tolist()
        inp.target_position, inp.target_velocity = target.tolist(), v_t
        inp.minimum_duration, inp.synchronization = min_duration, sync
        return self.ruckig.calculate(inp, self.traj) in _OK and (not self.check_positions or self._within(v, a, any(v_t)))

    def brake(self, q, v, a) -> Trajectory:
        """The stop from ``(q, v, a)`` in ``self.traj``."""
        inp = self.brake_inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = q.tolist(), v.tolist(), a.tolist()
        result = self.ruckig.calculate(inp, self.traj)
        if result not in _OK:
            raise RuntimeError(f"Ruckig found no stop from q={q.tolist()}, v={v.tolist()}, a={a.tolist()}: {result}")
        return self.traj

    def _take(self) -> None:
        """The trajectory in ``self.traj`` becomes the plan the state is on, from its start."""
        self.traj, self.plan_traj = self.plan_traj, self.traj
        self.plan_t = 0.0

    def _plan_holds(self, dt_s: float) -> bool:
        """The current plan covers ``dt_s`` more (or ends at rest)."""
        if self.plan_t is None:
            return False
        if self.plan_t + dt_s <= self.plan_traj.duration:
            return True
        _, v_end, _ = self.plan_traj.at_time(self.plan_traj.duration)
        return not any(v_end)

    def advance(self, q, v, a, target, v_t, dt_s: float, per_joint: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state ``dt_s`` on: along the first new plan of the chain (module docstring) that
        stays within the position limits; where none does, along the plan the state is on (it
        stays within them), else along the stop (a state that cannot stop in time: the caller
        clips). ``per_joint``: the plans to rest unsynchronised first (each joint on its own)."""
        tries = [(v_t, dt_s, Synchronization.Time), *self._rest_tries[per_joint]] if _any(v_t) else self._rest_tries[per_joint]
        v_l, a_l = v.tolist(), a.tolist()
        for v_try, min_dur, sync in tries:
            if self.plan(q, v_l, a_l, target, v_try, min_dur, sync):
                self._take()
                break
        else:
            if not self._plan_holds(dt_s):
                self.brake(q, v, a)
                self._take()
        self.plan_t += dt_s
        traj = self.plan_traj
        p, vv, aa = traj.at_time(self.plan_t)
        if self.plan_t >= traj.duration:  # the plan is over: at its target velocity (rounding removed), no acceleration
            vv, aa = np.asarray(vv), np.zeros(self.n)
            return np.asarray(p), np.where(np.abs(vv) < 1e-12, 0.0, vv), aa
        return np.asarray(p), np.asarray(vv), np.asarray(aa)

    def forget(self) -> None:
        self.plan_t = None


class JerkLimiter:
    """The commanded state of one robot's joints, moved toward each target within the limits.
    Not thread-safe: one stream per instance."""

    def __init__(self, lower, upper, velocity, acceleration, jerk, periodic=None, cfg: JerkLimitConfig = JerkLimitConfig()) -> None:  # fmt: skip
        """Per-joint position limits (``+-inf`` for continuous joints), velocity, acceleration and
        jerk limits (before ``cfg``'s scales), and the joints compared modulo 2 pi."""
        lo = np.asarray(lower, dtype=np.float64).reshape(-1)
        n = self.dof = len(lo)
        hi = _as_vector(upper, n, "upper")
        self.cfg = cfg
        self.lower, self.upper = lo, hi
        self.v_max = _as_vector(velocity, n, "velocity") * cfg.velocity_scale
        self.a_max = _as_vector(acceleration, n, "acceleration") * cfg.acceleration_scale
        self.j_max = _as_vector(jerk, n, "jerk") * cfg.jerk_scale
        for name, lim in (("velocity", self.v_max), ("acceleration", self.a_max), ("jerk", self.j_max)):
            if not np.all(lim > 0):  # NaN fails too
                raise ValueError(f"{name} limits must be > 0 for every joint (inf: none), got {lim.tolist()}")
        # a joint without a limit (a URDF without a velocity limit there): Ruckig needs finite ones
        self.v_max, self.a_max, self.j_max = (np.where(np.isfinite(lim), lim, big) for lim, big in zip((self.v_max, self.a_max, self.j_max), NO_LIMIT))
        if not np.all(lo <= hi):
            raise ValueError(f"lower limits must not exceed upper limits: {lo.tolist()} / {hi.tolist()}")
        self.periodic = np.zeros(n, dtype=bool) if periodic is None else _as_vector(periodic, n, "periodic").astype(bool)
        self._any_periodic = bool(self.periodic.any())
        self._bounded = np.isfinite(lo) & np.isfinite(hi)
        self._lower_list, self._upper_list = lo.tolist(), hi.tolist()  # for the per-step limit test
        self.clipped = 0  # steps whose state had to be clipped into the position limits (module docstring)
        self._all = _Planner(lo, hi, self.v_max, self.a_max, self.j_max)
        s = [slice(i, i + 1) for i in range(n)]
        # 'joint' with a target velocity: one planner per joint (Ruckig's minimum duration needs
        # synchronisation); to rest, one unsynchronised plan of all joints is the same thing
        self._per_joint = [_Planner(lo[i], hi[i], self.v_max[i], self.a_max[i], self.j_max[i]) for i in s] \
            if cfg.synchronization == "joint" else []  # fmt: skip
        self._planners = [self._all, *self._per_joint]
        self._on_joints = False  # the state is on the per-joint planners' plans (else on self._all's)
        self._q: np.ndarray | None = None
        self._v = np.zeros(n)
        self._a = np.zeros(n)
        self._last_target: np.ndarray | None = None
        self._shape = (n,)
        self._zeros = np.zeros(n)
        self._zeros.flags.writeable = False

    @classmethod
    def for_model(cls, model, cfg: JerkLimitConfig = JerkLimitConfig()) -> "JerkLimiter":
        """A limiter for a ``RobotModel``'s optimised joints (its limits, in ``model.joint_names`` order)."""
        return cls(model.lower_np, model.upper_np, model.velocity_np, model.acceleration_np, model.jerk_np,
                   periodic_mask(model), cfg)  # fmt: skip

    # ------------------------------------------------------------------ state
    @property
    def q(self) -> np.ndarray | None:
        """The commanded position ``(dof,)`` (a copy); None before :meth:`reset`."""
        return None if self._q is None else self._q.copy()

    @property
    def v(self) -> np.ndarray:
        """The commanded velocity ``(dof,)`` (a copy)."""
        return self._v.copy()

    @property
    def a(self) -> np.ndarray:
        """The commanded acceleration ``(dof,)`` (a copy)."""
        return self._a.copy()

    @property
    def state(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """``(q, v, a)``: the state's own arrays, not copies. The limiter never changes them in
        place (each step replaces them), so they stay a snapshot of this moment (for
        :meth:`reset` later); do not modify them."""
        return self._q, self._v, self._a

    @property
    def at_rest(self) -> bool:
        return not (_any(self._v) or _any(self._a))

    def reset(self, q_rad, v=None, a=None) -> None:
        """Start at ``q_rad`` (clipped into the position limits) with velocity ``v`` and
        acceleration ``a`` (default: at rest). The target stream's velocity estimate restarts."""
        q = _as_vector(q_rad, self.dof, "q_rad")
        v = np.zeros(self.dof) if v is None else _as_vector(v, self.dof, "v").copy()
        a = np.zeros(self.dof) if a is None else _as_vector(a, self.dof, "a").copy()
        if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(a).all()):
            raise ValueError("JerkLimiter.reset: the state must be finite (got NaN or inf)")
        self._q, self._v, self._a = np.minimum(np.maximum(q, self.lower), self.upper), v, a
        self._forget()

    def _forget(self) -> None:
        """The state left the plans it was on (a reset, a stop, a clip): the next step plans afresh."""
        self._last_target = None
        for pl in self._planners:
            pl.forget()

    def _require_state(self, what: str) -> None:
        if self._q is None:
            raise RuntimeError(f"JerkLimiter.{what}: no state yet; call reset(q_rad) first")

    # ------------------------------------------------------------------ stepping
    def step(self, q_target_rad, dt_s: float, v_target=None) -> np.ndarray:
        """Move the state ``dt_s`` (>= 0) along the plan from it toward ``q_target_rad`` (clipped
        into the limits; full-turn joints to the equivalent nearest the state) and return the new
        commanded position. ``v_target``: the velocity to arrive with (clipped to the limits),
        in place of the configured rule, e.g. zeros where the target stream jumped."""
        self._require_state("step")
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s}")
        target = q_target_rad
        if not (type(target) is np.ndarray and target.shape == self._shape and target.dtype == np.float64):
            target = _as_vector(q_target_rad, self.dof, "q_target_rad")
        if not all(map(math.isfinite, target.tolist())):
            raise ValueError("JerkLimiter.step: the target must be finite (got NaN or inf)")
        target = np.minimum(np.maximum(target, self.lower), self.upper)
        if self._any_periodic:
            target = nearest_equivalent(target, self._q, self.periodic, self.lower, self.upper)
        if v_target is not None:
            v_t = self._safe_target_velocity(target, _as_vector(v_target, self.dof, "v_target"))
        elif self.cfg.target_velocity == "estimate" and self._last_target is not None and dt_s > 0:
            v_t = self._safe_target_velocity(target, (target - self._last_target) / dt_s)
            # a joint whose target moves back toward it (the target reversed past it) arrives at rest
            v_t = np.where(v_t * (target - self._q) > 0, v_t, 0.0)
        else:
            v_t = self._zeros
        if dt_s > 0 or self._last_target is None:
            self._last_target = target
        if dt_s == 0.0:
            return self._q.copy()
        on_joints = bool(self._per_joint) and _any(v_t)
        if on_joints != self._on_joints:  # the other planners' plans are not the state's any more
            for pl in self._planners:
                pl.forget()
            self._on_joints = on_joints
        if not on_joints:
            q, v, a = self._all.advance(self._q, self._v, self._a, target, v_t, dt_s, bool(self._per_joint))
        else:
            q, v, a = np.empty(self.dof), np.empty(self.dof), np.empty(self.dof)
            for i, pl in enumerate(self._per_joint):
                s = slice(i, i + 1)
                q[s], v[s], a[s] = pl.advance(self._q[s], self._v[s], self._a[s], target[s], v_t[s], dt_s, True)
        self._set_state(q, v, a)
        return self._q.copy()

    def _safe_target_velocity(self, target: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``v`` clipped to the velocity limits and to the speed from which a joint at ``target``
        still stops within its position limits."""
        v = np.where(np.isfinite(v), v, 0.0)
        room = np.where(v > 0, self.upper - target, target - self.lower)
        cap = np.where(self._bounded, np.minimum(self.v_max, stop_velocity(room, self.a_max, self.j_max)), self.v_max)
        return np.clip(v, -cap, cap)

    def _set_state(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
        """The new state; a position past a limit is clipped, and where it was past by more than
        rounding (a state that could not stop in time) that joint's velocity and acceleration
        are set to zero."""
        lo, hi = self.lower, self.upper
        if any(x < l or x > h for x, l, h in zip(q.tolist(), self._lower_list, self._upper_list)):
            far = (q < lo - POSITION_TOL_RAD) | (q > hi + POSITION_TOL_RAD)
            q = np.minimum(np.maximum(q, lo), hi)
            if far.any():
                self.clipped += 1
                log = _LOG.warning if self.clipped == 1 and self._planners[0].check_positions else _LOG.debug
                log("jerk limiter: joints %s could not stop before their position limits; clipped (%d steps so far)",
                    np.flatnonzero(far).tolist(), self.clipped)  # fmt: skip
                v, a = np.where(far, 0.0, v), np.where(far, 0.0, a)
                self._q, self._v, self._a = q, v, a
                self._forget()
                return
        self._q, self._v, self._a = q, v, a

    # ------------------------------------------------------------------ stopping
    def brake_step(self, dt_s: float) -> np.ndarray:
        """Move the state ``dt_s`` along the stop from it (:meth:`brake`), at rest once the stop
        is over; returns the new commanded position."""
        self._require_state("brake_step")
        if not self.at_rest:
            traj = self._all.brake(self._q, self._v, self._a)
            t = min(max(dt_s, 0.0), traj.duration)
            p, v, a = (np.asarray(x, dtype=np.float64) for x in traj.at_time(t))
            if t >= traj.duration:
                v, a = np.zeros(self.dof), np.zeros(self.dof)
            self._set_state(p, v, a)
        self._forget()
        return self._q.copy()

    def brake_duration_s(self) -> float:
        """How long the stop from the current state takes (0 at rest)."""
        self._require_state("brake_duration_s")
        return 0.0 if self.at_rest else float(self._all.brake(self._q, self._v, self._a).duration)

    def brake(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The stop from the current state: each joint brought to rest as fast as its velocity,
        acceleration and jerk limits allow (Ruckig's velocity interface, target velocity 0,
        joints not synchronised), sampled every ``dt_s`` from ``t = 0`` (the current state), the
        last sample at the moment the last joint comes to rest. Returns ``(t_s (N,), q_rad (N,
        dof))`` (``N = 1`` at rest); the state is then at rest at ``q_rad[-1]``."""
        self._require_state("brake")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s}")
        self._forget()
        if self.at_rest:
            return np.zeros(1), self._q[None].copy()
        traj = self._all.brake(self._q, self._v, self._a)
        end = traj.duration
        t = np.arange(int(math.floor(end / dt_s + 1e-9)) + 1) * dt_s
        if end - t[-1] > 1e-9:
            t = np.append(t, end)
        q = np.array([traj.at_time(float(tk))[0] for tk in t])
        # within the limits by construction (module docstring); the clip guards only a state
        # that could not stop in time (a reset with a velocity toward a limit)
        q = np.minimum(np.maximum(q, self.lower), self.upper)
        self._q, self._v, self._a = q[-1].copy(), np.zeros(self.dof), np.zeros(self.dof)
        return t, q


def track_path(q_rad, t_s, limiter: JerkLimiter, q0_rad=None, v_rad_s=None) -> np.ndarray:
    """:func:`_track` in a fast pass whose plans are not checked against the position limits (the
    check costs about as much as the rest of a step); where any command of that pass lies outside
    the limits, the path is tracked again with every plan checked (the docstring of
    :func:`_track`), and the fast pass's clips are not logged as warnings (only the checked
    pass's are: a state that really could not stop in time). Either way every command is within the limits; on the shared clips the fast
    pass holds on every clip and robot."""
    planners = limiter._planners
    for pl in planners:
        pl.check_positions = False
    try:
        out = _track(q_rad, t_s, limiter, q0_rad, v_rad_s)
    finally:
        for pl in planners:
            pl.check_positions = True
    ok = np.isfinite(out).all(axis=1)
    lo, hi = limiter.lower - POSITION_TOL_RAD, limiter.upper + POSITION_TOL_RAD
    if np.all((out[ok] >= lo) & (out[ok] <= hi)) and limiter.clipped == 0:
        return out
    limiter.clipped = 0
    return _track(q_rad, t_s, limiter, q0_rad, v_rad_s)


def _track(q_rad, t_s, limiter: JerkLimiter, q0_rad=None, v_rad_s=None) -> np.ndarray:
    """The jerk-limited tracking of a sampled joint path at its own clock: ``(T, dof)`` commands,
    row ``k`` the limiter's state at ``t_s[k]`` after stepping toward ``q_rad[k]``.

    The limiter starts at rest at ``q0_rad`` (the first command is then one step of the path's
    clock from it toward the first target) or, where ``q0_rad`` is None, at rest at the first
    finite row of ``q_rad`` (the first command is that row). A NaN row (no target there) stays
    NaN in the output while the state moves on toward the last finite target, so the command
    after a gap continues smoothly (the gap's time is spent tracking, not frozen); rows before
    the first finite one are NaN. ``t_s`` must increase strictly. ``v_rad_s`` ``(T, dof)``: the
    velocity to arrive at each row with (``JerkLimiter.step``'s ``v_target``; offline, the
    path's own velocity: its future is known), in place of the limiter's rule."""
    q_rad = np.asarray(q_rad, dtype=np.float64)
    t_s = np.asarray(t_s, dtype=np.float64).reshape(-1)
    if q_rad.ndim != 2 or q_rad.shape[1] != limiter.dof or len(t_s) != len(q_rad):
        raise ValueError(f"q_rad must be (T, {limiter.dof}) with t_s (T,); got {q_rad.shape} and {t_s.shape}")
    if len(t_s) > 1 and not np.all(np.diff(t_s) > 0):
        raise ValueError("t_s must increase strictly")
    out = np.full_like(q_rad, np.nan)
    finite = np.isfinite(q_rad).all(axis=1)
    if not finite.any():
        return out
    first = int(np.argmax(finite))
    if q0_rad is None:
        limiter.reset(q_rad[first])
        out[first] = limiter.q
        start = first + 1
    else:
        limiter.reset(q0_rad)
        start = first
    target = q_rad[first]
    for k in range(start, len(t_s)):
        if finite[k]:
            target = q_rad[k]
        if k > 0:
            dt = float(t_s[k] - t_s[k - 1])
        else:
            dt = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 0.0
        v_t = None if v_rad_s is None or not finite[k] else v_rad_s[k]
        q = limiter.step(target, dt, v_t)
        if finite[k]:
            out[k] = q
    return out
