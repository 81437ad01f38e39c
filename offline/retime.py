"""Time-optimal retiming of a joint path under per-joint velocity and acceleration limits.

The poses of a path ``q_rad`` ``(T, dof)`` are kept; only the times at which the robot passes
them change (:func:`retime_path`). The path is cut into stretches of motion at stops (holds and
sharp corners, below); each stretch is a cubic spline through its poses (``natural`` ends: a
not-a-knot end makes a loop when the first two steps differ much in length), parameterised by
the cumulative limit-scaled joint distance (seconds at full speed, so repeated poses do not put
two knots on one parameter and every stretch is well scaled), timed by TOPP-RA (``toppra``, the
seidel solver: the fastest path speed under the joint velocity and acceleration limits, at rest
at both ends), and each pose gets the time at which that timing reaches it.

Feasibility is checked where it is used: at the frame times, by finite differences (each step's
velocity and the second divided difference of three frames on the uneven clock, leaving and
reaching rest at the ends: :func:`fd_motion`). A timing that meets the limits everywhere between
the frames meets them there too (divided differences are averages of the derivatives), but
TOPP-RA holds them only at its grid points, and the spline can bend hard between two poses. So:

* the grid: every pose plus ``GRID_PER_POSE`` points per pose inside the steps, in proportion to
  each step's rest-to-rest time (:func:`_grid`); intervals TOPP-RA crawls across are split
  (:func:`_crawls`);
* frames over a limit by more than ``TIGHTEN_MIN`` get that limit tightened on their grid
  points and TOPP-RA runs again on a window around them, from and to the speeds found there
  (:func:`_resolve`), up to ``ROUNDS`` times;
* what is left (rounding, or rounds run out) is removed by slowing that stretch down as a whole
  by the smallest factor that brings every frame within the limits (``RetimeResult.time_scale``),
  so the result holds by construction: ``velocity_ratio``, ``acceleration_ratio`` <= 1 + ``TOL``.

Conventions (the caller's side):

* rows with a NaN are gaps (no pose): the path goes straight from the valid pose before a gap to
  the one after it; the gap frames get times interpolated between those two (in source time
  when ``t_src_s`` is given, else evenly) and stay NaN; gap frames before the first or after the
  last valid pose are spaced like holds (below).
* full-turn (``continuous``) joints must be unwrapped already (``offline.sequence.unwrap_path``):
  the path is timed as given, so a 2 pi jump would be a real turn; a step over pi on such a
  joint is refused as a sign of a wrapped path.
* a hold (consecutive valid poses closer than ``HOLD_S`` seconds of full-speed travel, e.g. a
  still target) is a stop: the stretches on either side are timed from and to rest, and the hold
  step takes its source duration (``t_src_s``) or ``hold_dt_s`` per frame, never zero. A path of
  0 or 1 valid pose is all holds.
* a pose where the path turns by more than 120 degrees (limit-scaled joint space) is a stop too:
  the robot nearly stops there anyway, and a spline through a reversal loops past it (on random
  walks a spline through such corners takes longer than stopping at every pose:
  ``tests/test_offline_retime.py::test_uneven_random_walk_meets_the_limits_by_local_tightening``).
* ``source_pace=True`` (needs ``t_src_s``): no step is faster than at the source clock, i.e. each
  step takes at least its source duration: the time-optimal timing under that extra bound (the
  source time is one more path coordinate, with velocity limit 1), so the clip stretches only
  where the robot needs longer than the human took.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ..command.metrics import divided_differences

log = logging.getLogger(__name__)

HOLD_S = 1e-9  # a step the robot covers in under this many seconds at full speed is a hold
CORNER_COS = -0.5  # a pose where consecutive limit-scaled steps turn by more than 120 degrees is a stop
TOL = 1e-9  # relative slack of the finite-difference check (rounding)
# TOPP-RA grid points added per pose: accuracy against speed. Durations against 24 per pose on the
# sequence-mode paths of the 5 shared clips (rx200, panda, ur5, so101; the retime benchmark of the
# issue 15 report): 4 -> +2.0 to +2.7 % mean per robot, +3.0 % max; 2 -> +4.1 to +5.4 %, +7.4 % max,
# in ~0.75x the time.
GRID_PER_POSE = 4.0
ROUNDS = 6  # TOPP-RA reruns at most (limits tightened where frames exceeded them, grid refined where it crawled)
TIGHTEN_MIN = 1e-3  # frames over a limit by more than this ratio get it tightened (less: the stretch's slow-down)
TIGHTEN_GAIN = 1.5  # ... the limit divided by 1 + this times the excess
CRAWL_RATIO = 1.5  # an interval crawls when crossed this much slower than speeding up and slowing down inside it
CRAWL_MIN_GAIN = 1e-4  # ... and that would gain this fraction of the stretch's time
CRAWL_SPLIT = 4  # a crawling interval is split in this many
WINDOW_MARGIN = 16  # TOPP-RA reruns on the changed grid points and this many on each side ...
WINDOW_GROWTH = 4  # ... times this where that fails (up to the whole stretch)
_UNBOUNDED_ACCEL = 1e9  # acceleration limit of the source-time coordinate (source_pace): none in effect


@dataclass(frozen=True)
class RetimeResult:
    """The retimed clock of a path and how it was obtained."""

    t_s: np.ndarray  # (T,) new frame times, t_s[0] = 0, strictly increasing
    duration_s: float  # t_s[-1]
    grid_points: int  # TOPP-RA grid points over all stretches and runs (the work done)
    reruns: int  # rounds of windowed TOPP-RA reruns (limits tightened, grid refined)
    segments: int  # stretches of motion, each timed from rest to rest (cut at holds and sharp corners)
    splits: int  # fallbacks: stretches TOPP-RA failed on, cut in two at a stop
    time_scale: float  # largest slow-down applied to a stretch for what the frames still exceeded (1: none)
    velocity_ratio: float  # max over frames and joints of |finite-difference velocity| / v_max
    acceleration_ratio: float  # same for the acceleration (at rest at both ends); both <= 1 + TOL


def _as_limits(x, dof: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (dof,):
        raise ValueError(f"{name} must have shape ({dof},), one limit per joint of q_rad, got {x.shape}")
    if not (np.isfinite(x).all() and (x > 0).all()):
        raise ValueError(
            f"{name} must be finite and > 0 for every joint, got {x.tolist()}: give each joint a positive limit "
            "(the robot YAML's motion_limits:, model.velocity_np / model.acceleration_np)"
        )
    return x


def _check_inputs(q_rad, v_max, a_max, continuous, t_src_s, hold_dt_s, source_pace):
    q = np.asarray(q_rad, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] < 1:
        raise ValueError(f"q_rad must have shape (T, dof), one pose per row, got {q.shape}")
    T, dof = q.shape
    if np.isinf(q).any():
        k = int(np.flatnonzero(np.isinf(q).any(axis=1))[0])
        raise ValueError(f"q_rad frame {k} has an infinite joint value: mark frames without a pose with NaN")
    v = _as_limits(v_max, dof, "v_max")
    a = _as_limits(a_max, dof, "a_max")
    cont = np.zeros(dof, dtype=bool) if continuous is None else np.asarray(continuous)
    if cont.shape != (dof,) or cont.dtype != bool:
        raise ValueError(f"continuous must be a bool mask of shape ({dof},), got {cont.dtype} {cont.shape}")
    if not (np.isfinite(hold_dt_s) and hold_dt_s > 0):
        raise ValueError(f"hold_dt_s must be a finite duration > 0 (seconds per held frame), got {hold_dt_s}")
    t = None
    if t_src_s is not None:
        t = np.asarray(t_src_s, dtype=np.float64)
        if t.shape != (T,):
            raise ValueError(f"t_src_s must have shape ({T},), one source time per row of q_rad, got {t.shape}")
        if not np.isfinite(t).all() or (T > 1 and not (np.diff(t) > 0).all()):
            raise ValueError("t_src_s must be finite and strictly increasing (the clip's frame times in seconds)")
    if source_pace and t is None:
        raise ValueError("source_pace=True needs the source frame times: pass t_src_s")
    return q, v, a, cont, t


def _check_unwrapped(qv: np.ndarray, cont: np.ndarray, idx: np.ndarray) -> None:
    if not cont.any() or len(qv) < 2:
        return
    jump = np.abs(np.diff(qv[:, cont], axis=0)) > np.pi + 1e-9
    if jump.any():
        k, j = np.argwhere(jump)[0]
        joint = int(np.flatnonzero(cont)[j])
        raise ValueError(
            f"continuous joint {joint} steps by more than pi between frames {idx[k]} and {idx[k + 1]}: the path looks "
            "wrapped; unwrap it first (offline.sequence.unwrap_path), retiming times the path as given"
        )


def fd_motion(q_rad: np.ndarray, t_s: np.ndarray, at_rest: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference velocity ``(K-1, dof)`` and acceleration of a path of ``K`` poses at times
    ``t_s`` (no gaps). The acceleration at an inner frame is the second divided difference
    ``2 (v_k - v_{k-1}) / (h_{k-1} + h_k)``; with ``at_rest`` it has ``K`` rows, the end ones
    ``2 v / h`` of the first and last step (leaving or reaching rest within one step takes at
    least that), else ``K-2``."""
    v = divided_differences(q_rad, t_s, 1)
    acc = divided_differences(q_rad, t_s, 2)
    h = np.diff(t_s)[:, None]
    if at_rest and len(v):
        acc = np.concatenate([2.0 * v[:1] / h[:1], acc, -2.0 * v[-1:] / h[-1:]])
    return v, acc


def _ratios(q: np.ndarray, t: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """Max ``|velocity| / v`` and ``|acceleration| / a`` by finite differences, at rest at both ends."""
    if len(q) < 2:
        return 0.0, 0.0
    vel, acc = fd_motion(q, t)
    return float((np.abs(vel) / v).max()), float((np.abs(acc) / a).max())


def _rest_to_rest_steps(qs: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``(K-1,)`` shortest rest-to-rest time of each straight step of ``qs`` (trapezoid or triangle
    per joint, the slowest joint)."""
    d = np.abs(np.diff(qs, axis=0))
    return np.where(d > v * v / a, d / v + v / a, 2.0 * np.sqrt(d / a)).max(axis=1)


class _Run:
    """One call's setting and counters."""

    def __init__(self, grid_per_pose: float) -> None:
        self.grid_per_pose = grid_per_pose
        self.grid_points = self.splits = self.reruns = 0
        self.time_scale = 1.0
        self._constraints: dict = {}

    def constraints(self, v: np.ndarray, a: np.ndarray) -> tuple:
        """toppra's velocity and acceleration constraints for these limits (scaled, see
        :func:`_toppra`), built once per call: their constructors format the limits into strings
        (milliseconds each)."""
        key = (v.tobytes(), a.tobytes())
        if key not in self._constraints:
            _, _, tc, _, Velocity, Acceleration = _toppra()
            interpolation = tc.DiscretizationType.Interpolation  # both ends of each grid interval
            self._constraints[key] = (
                Velocity(np.stack([-v, v], axis=1)),
                Acceleration(np.stack([-a, a], axis=1), discretization_scheme=interpolation),
            )
        return self._constraints[key]


@functools.lru_cache(maxsize=1)
def _toppra():
    """toppra's modules and the two classes built on its public base classes, on first use
    (importing toppra takes ~1.5 s: it loads matplotlib and scipy.interpolate)."""
    import toppra
    import toppra.algorithm as ta
    import toppra.constraint as tc
    from toppra.interpolator import AbstractGeometricPath

    class Window(AbstractGeometricPath):
        """A stretch of ``path`` between ``s0`` and ``s1``, its derivatives scaled by ``scale[k]``
        (> 1: a tighter limit) at ``grid[k]``, the grid its constraints are evaluated on."""

        def __init__(self, path, s0: float, s1: float, grid: np.ndarray, scale: np.ndarray | None = None):
            self.path, self.interval, self.grid, self.scale = path, np.array([s0, s1]), grid, scale

        def __call__(self, path_positions, order=0):
            out = self.path(path_positions, order)
            if order and self.scale is not None:
                same = np.shape(path_positions) == self.grid.shape and np.array_equal(path_positions, self.grid)
                if not same:
                    raise ValueError("a scaled path is evaluated on its own grid only")
                out = out * self.scale[:, None]
            return out

        @property
        def dof(self) -> int:
            return self.path.dof

        @property
        def path_interval(self) -> np.ndarray:
            return self.interval

    def scaled(base):
        class Scaled(base):
            """A toppra constraint evaluated on ``self.on`` (a scaled ``Window``) instead of the
            algorithm's own path: how the tightening reaches toppra's constraint code unchanged."""

            on = None

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                return super().compute_constraint_params(self.on, gridpoints)

        return Scaled

    return toppra, ta, tc, Window, scaled(tc.JointVelocityConstraint), scaled(tc.JointAccelerationConstraint)


def _grid(s: np.ndarray, weight: np.ndarray, per_pose: float) -> tuple[np.ndarray, np.ndarray]:
    """TOPP-RA grid on the path parameter ``s`` ``(K,)`` and the index of each pose in it: the poses,
    plus even points inside each step, ``per_pose * K`` of them shared in proportion to
    ``weight`` ``(K-1,)`` (the steps' rest-to-rest times: a long move between short ones needs room
    to speed up and slow down, the path acceleration being constant between grid points)."""
    n_sub = np.maximum(np.ceil(weight / weight.sum() * (per_pose * len(s))), 1).astype(int)
    first = np.cumsum(n_sub) - n_sub
    k = np.repeat(np.arange(len(s) - 1), n_sub)
    frac = (np.arange(len(k)) - first[k]) / n_sub[k]
    grid = np.append(s[k] + frac * np.diff(s)[k], s[-1])
    return grid, np.append(first, len(grid) - 1)


def _crawls(
    grid: np.ndarray, sd: np.ndarray, qd: np.ndarray, v: np.ndarray, a: np.ndarray, w_vel: np.ndarray, w_acc: np.ndarray
) -> np.ndarray:
    """Grid intervals that TOPP-RA crosses much slower than their end speeds allow: (N,) bool.

    With one path acceleration per interval, TOPP-RA's forward pass can leave an interval at
    nearly zero speed when both ends are slow (a slow point next to a fast one), and then crawls
    across it for a time far above what speeding up and slowing down inside it would take; those
    intervals are split. The estimate: bang-bang between the end speeds at the path acceleration
    and speed the limits allow at the interval's ends (ignoring the path curvature)."""
    dq = np.abs(qd)  # (N+1, n): path derivative at the grid points
    with np.errstate(divide="ignore"):
        u_max = (a / (dq * w_acc[:, None])).min(axis=1)
        x_max = ((v / (dq * w_vel[:, None])) ** 2).min(axis=1)
    u = np.minimum(u_max[:-1], u_max[1:])
    x0, x1, d = sd[:-1] ** 2, sd[1:] ** 2, np.diff(grid)
    peak = np.minimum(0.5 * (x0 + x1) + u * d, np.minimum(x_max[:-1], x_max[1:]))
    peak = np.maximum(peak, np.maximum(x0, x1))
    p = np.sqrt(peak)
    with np.errstate(divide="ignore", invalid="ignore"):
        d0, d1 = (peak - x0) / (2 * u), (peak - x1) / (2 * u)
        t_est = 2 * d0 / (sd[:-1] + p) + 2 * d1 / (p + sd[1:]) + np.maximum(d - d0 - d1, 0) / p
        t_now = 2 * d / (sd[:-1] + sd[1:])
    return np.isfinite(t_est) & (t_now > CRAWL_RATIO * t_est) & (t_now - t_est > CRAWL_MIN_GAIN * t_now.sum())


def _split(grid: np.ndarray, mask: np.ndarray, *per_point: np.ndarray) -> tuple[np.ndarray, ...]:
    """``grid`` with the intervals in ``mask`` split in ``CRAWL_SPLIT`` even parts, and the arrays
    ``per_point`` extended to it (a new point takes the larger value of its interval's ends), and
    the mask of the new points."""
    i = np.flatnonzero(mask)
    frac = np.arange(1, CRAWL_SPLIT) / CRAWL_SPLIT
    grid_all = np.concatenate([grid, (grid[i, None] + np.diff(grid)[i, None] * frac).ravel()])
    order = np.argsort(grid_all, kind="stable")
    out = [grid_all[order]]
    for x in per_point:
        new = np.repeat(np.maximum(x[i], x[i + 1]), CRAWL_SPLIT - 1)
        out.append(np.concatenate([x, new])[order])
    out.append(order >= len(grid))  # the new points
    return tuple(out)


class _Topp:
    """TOPP-RA on one spline, over all of its grid or a window of it, with per-grid-point limit
    tightening (the limits divided by ``w_vel`` / ``w_acc``)."""

    def __init__(self, path, v: np.ndarray, a: np.ndarray, st: _Run) -> None:
        _, self.ta, _, self.Window, _, _ = _toppra()
        self.path, self.st = path, st
        self.vel, self.acc = st.constraints(v, a)

    def solve(
        self, grid: np.ndarray, w_vel: np.ndarray, w_acc: np.ndarray, sd0: float = 0.0, sd1: float = 0.0
    ) -> np.ndarray | None:
        """Path speeds ``(N+1,)`` at ``grid`` (a window of the path, from ``sd0`` to ``sd1``), or None."""
        ta = self.ta
        self.st.grid_points += len(grid)
        self.vel.on = self.Window(self.path, grid[0], grid[-1], grid, w_vel)
        self.acc.on = self.Window(self.path, grid[0], grid[-1], grid, w_acc)
        window = self.Window(self.path, grid[0], grid[-1], grid)
        try:
            algo = ta.TOPPRA([self.vel, self.acc], window, gridpoints=grid, solver_wrapper="seidel")
            algo.compute_parameterization(sd0, sd1)
        except (ValueError, ArithmeticError) as err:  # badly conditioned spline or LP
            log.debug("TOPP-RA failed on %d grid points: %s", len(grid), err)
            return None
        sd = algo.problem_data.sd_vec
        failed = algo.problem_data.return_code != ta.ParameterizationReturnCode.Ok
        if failed or sd is None or not np.isfinite(sd).all():
            log.debug("TOPP-RA failed on %d grid points: %s", len(grid), algo.problem_data.return_code)
            return None
        return sd


def _windows(changed: np.ndarray, n: int, margin: int) -> list[tuple[int, int]]:
    """Grid index ranges ``[j0, j1]`` covering the ``changed`` points with ``margin`` on each side,
    overlapping ones merged."""
    out: list[tuple[int, int]] = []
    for i in np.flatnonzero(changed):
        j0, j1 = max(i - margin, 0), min(i + margin, n - 1)
        if out and j0 <= out[-1][1]:
            out[-1] = (out[-1][0], j1)
        else:
            out.append((j0, j1))
    return out


def _toppra_steps(qs: np.ndarray, v: np.ndarray, a: np.ndarray, st: _Run) -> np.ndarray | None:
    """TOPP-RA step durations ``(K-1,)`` of the spline through ``qs`` ``(K, n)``, rest to rest,
    checked by finite differences at the poses. Where a frame exceeds a limit (the limit tightened
    by that ratio on the grid points of its steps) or TOPP-RA crawls (:func:`_crawls`: the grid
    refined there), TOPP-RA runs again on a window around those points, from and to the speeds
    found there (widened where that fails), up to ``ROUNDS`` times; what is left over goes to the
    caller. None where TOPP-RA fails on the whole stretch (badly conditioned: a tiny step beside a
    long one), for the caller to cut it in two."""
    toppra, *_ = _toppra()
    ds = np.linalg.norm(np.diff(qs, axis=0) / v, axis=1)
    s = np.concatenate([[0.0], np.cumsum(ds)])  # path parameter: limit-scaled distance (s at full speed)
    grid, at_pose = _grid(s, _rest_to_rest_steps(qs, v, a), st.grid_per_pose)
    path = toppra.SplineInterpolator(s, qs, bc_type="natural")
    topp = _Topp(path, v, a, st)
    w_vel, w_acc = np.ones(len(grid)), np.ones(len(grid))
    sd = topp.solve(grid, w_vel, w_acc)
    if sd is None:
        return None
    K = len(qs)
    steps = None
    for round_ in range(1 + ROUNDS):
        # constant path acceleration on each grid interval: it takes 2 ds / (sd_i + sd_i+1)
        t_grid = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(grid) / (sd[:-1] + sd[1:]))])
        t = t_grid[at_pose]
        if not (np.diff(t) > 0).all():
            return None
        steps = np.diff(t)
        vel, acc = fd_motion(qs, t)
        rv, ra = (np.abs(vel) / v).max(axis=1), (np.abs(acc) / a).max(axis=1)
        crawl = _crawls(grid, sd, path(grid, 1), v, a, w_vel, w_acc)
        over_v, over_a = rv > 1.0 + TIGHTEN_MIN, ra > 1.0 + TIGHTEN_MIN
        if round_ == ROUNDS or not (over_v.any() or over_a.any() or crawl.any()):
            break
        st.reruns += 1
        log.debug("round %d: %d grid points; excesses: %d velocity, %d acceleration; %d crawls",
                  round_, len(grid), over_v.sum(), over_a.sum(), crawl.sum())  # fmt: skip
        f_vel, f_acc = np.ones(len(grid)), np.ones(len(grid))
        for k in np.flatnonzero(over_v):  # step k: the grid points from pose k to k + 1
            sl = slice(at_pose[k], at_pose[k + 1] + 1)
            f_vel[sl] = np.maximum(f_vel[sl], 1.0 + TIGHTEN_GAIN * (rv[k] - 1.0))
        for k in np.flatnonzero(over_a):  # frame k: its steps, from pose k - 1 to k + 1
            sl = slice(at_pose[max(k - 1, 0)], at_pose[min(k + 1, K - 1)] + 1)
            f_acc[sl] = np.maximum(f_acc[sl], 1.0 + TIGHTEN_GAIN * (ra[k] - 1.0))
        changed = (f_vel > 1.0) | (f_acc > 1.0)
        w_vel, w_acc = w_vel * f_vel, w_acc * f_acc
        if crawl.any():
            grid, w_vel, w_acc, sd, changed, new = _split(grid, crawl, w_vel, w_acc, sd, changed)
            changed = changed.astype(bool) | new
            at_pose = np.searchsorted(grid, s)
        sd = _resolve(topp, grid, sd, w_vel, w_acc, changed)
        if sd is None:  # even on the whole stretch: the caller cuts it in two
            return None
    return steps


def _resolve(
    topp: _Topp, grid: np.ndarray, sd: np.ndarray, w_vel: np.ndarray, w_acc: np.ndarray, changed: np.ndarray
) -> np.ndarray | None:
    """``sd`` re-solved on windows around the ``changed`` grid points, each from and to the speeds
    found at its ends; a window where that fails is widened (``WINDOW_GROWTH`` times) up to the
    whole grid. None where the whole grid fails."""
    sd = sd.copy()
    n = len(grid)
    for c0, c1 in _windows(changed, n, WINDOW_MARGIN):
        margin = 0
        while True:
            j0, j1 = max(c0 - margin, 0), min(c1 + margin, n - 1)
            sl = slice(j0, j1 + 1)
            sd0, sd1 = (sd[j0] if j0 > 0 else 0.0), (sd[j1] if j1 < n - 1 else 0.0)  # the stretch's ends: at rest
            out = topp.solve(grid[sl], w_vel[sl], w_acc[sl], sd0, sd1)
            if out is not None:
                sd[sl] = out
                break
            if j0 == 0 and j1 == n - 1:
                return None
            margin = max(margin, WINDOW_MARGIN) * WINDOW_GROWTH
    return sd


def _stretch_steps(qs: np.ndarray, v: np.ndarray, a: np.ndarray, pace_s: np.ndarray | None, st: _Run) -> np.ndarray:
    """Step durations ``(K-1,)`` of a stretch of ``K >= 2`` moving poses, from rest to rest, meeting
    the limits by finite differences. ``pace_s``: the source step durations, a floor."""
    K = len(qs)
    if K == 2:
        steps = _rest_to_rest_steps(qs, v, a)
    else:
        if pace_s is None:
            steps = _toppra_steps(qs, v, a, st)
        else:  # the source clock as one more coordinate, no faster than 1 s per s
            z = np.concatenate([[0.0], np.cumsum(pace_s)])[:, None]
            steps = _toppra_steps(np.hstack([qs, z]), np.append(v, 1.0), np.append(a, _UNBOUNDED_ACCEL), st)
        if steps is None:  # fallback: stop halfway, time both halves
            st.splits += 1
            m = K // 2
            lo = _stretch_steps(qs[: m + 1], v, a, None if pace_s is None else pace_s[:m], st)
            hi = _stretch_steps(qs[m:], v, a, None if pace_s is None else pace_s[m:], st)
            return np.concatenate([lo, hi])
    if pace_s is not None:
        steps = np.maximum(steps, pace_s)
    # TOPP-RA holds the limits at its grid points: slow the stretch by what the frames exceed
    t = np.concatenate([[0.0], np.cumsum(steps)])
    rv, ra = _ratios(qs, t, v, a)
    scale = max(rv, np.sqrt(ra))
    if scale > 1.0:
        scale *= 1.0 + 1e-12
        steps = steps * scale
        st.time_scale = max(st.time_scale, scale)
    return steps


def _stretches(qv: np.ndarray, moving: np.ndarray, v: np.ndarray) -> list[tuple[int, int]]:
    """Step ranges ``[start, end)`` timed from rest to rest: the runs of moving steps, cut at the
    poses where the limit-scaled path turns by more than ``CORNER_COS`` allows."""
    edges = np.diff(np.concatenate([[False], moving, [False]]).astype(np.int8))
    d = np.diff(qv, axis=0) / v
    n = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (d[1:] * d[:-1]).sum(axis=1) / (n[1:] * n[:-1])
    corner = np.flatnonzero(moving[1:] & moving[:-1] & (cos < CORNER_COS)) + 1  # the step leaving the corner
    out = []
    for s0, e0 in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        cuts = np.concatenate([[s0], corner[(corner > s0) & (corner < e0)], [e0]])
        out.extend(zip(cuts[:-1].tolist(), cuts[1:].tolist()))
    return out


def _fill_gaps(t_valid: np.ndarray, idx: np.ndarray, T: int, t_src: np.ndarray | None, hold_dt_s: float) -> np.ndarray:
    """Times of all ``T`` frames from those of the valid ones (``idx``): gaps interpolated between
    their neighbours, leading and trailing gap frames spaced like holds."""
    ref = np.arange(T, dtype=np.float64) * hold_dt_s if t_src is None else t_src - t_src[0]
    if len(idx) == 0:
        return ref
    t = np.interp(ref, ref[idx], t_valid)  # inner gaps: between their neighbours
    before, after = ref < ref[idx[0]], ref > ref[idx[-1]]
    t[before] = t_valid[0] - (ref[idx[0]] - ref[before])
    t[after] = t_valid[-1] + (ref[after] - ref[idx[-1]])
    return t - t[0]


def retime_path(
    q_rad: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    continuous: np.ndarray | None = None,
    t_src_s: np.ndarray | None = None,
    hold_dt_s: float = 1.0 / 30.0,
    source_pace: bool = False,
    grid_per_pose: float = GRID_PER_POSE,
) -> RetimeResult:
    """Time-optimal frame times for the path ``q_rad`` ``(T, dof)`` (rad or m; NaN rows are gaps)
    under per-joint limits ``v_max`` / ``a_max`` ``(dof,)``, at rest at the start and the end.

    ``continuous``: full-turn joints (bool ``(dof,)``), already unwrapped by the caller.
    ``t_src_s``: the source frame times ``(T,)``: holds and gap frames keep their source spacing,
    and with ``source_pace`` no step is shorter than at the source. Without it a held or
    leading/trailing gap frame takes ``hold_dt_s``. ``grid_per_pose``: TOPP-RA grid points added
    per pose (accuracy against speed, see ``GRID_PER_POSE``). See the module doc for the conventions.
    """
    q, v, a, cont, t_src = _check_inputs(q_rad, v_max, a_max, continuous, t_src_s, hold_dt_s, source_pace)
    if not (np.isfinite(grid_per_pose) and grid_per_pose >= 0):
        raise ValueError(f"grid_per_pose must be a finite number >= 0 (TOPP-RA grid points per pose), got {grid_per_pose}")
    T = len(q)
    idx = np.flatnonzero(np.isfinite(q).all(axis=1))
    qv = q[idx]
    _check_unwrapped(qv, cont, idx)
    st = _Run(grid_per_pose)
    steps = np.zeros(max(len(idx) - 1, 0))
    src_steps = np.diff(t_src[idx]) if t_src is not None else np.diff(idx) * hold_dt_s
    moving = (np.abs(np.diff(qv, axis=0)) / v).max(axis=1, initial=0.0) > HOLD_S  # the others are holds
    steps[~moving] = src_steps[~moving]
    stretches = _stretches(qv, moving, v)
    for s0, e0 in stretches:
        pace = src_steps[s0:e0] if source_pace else None
        steps[s0:e0] = _stretch_steps(qv[s0 : e0 + 1], v, a, pace, st)
    t_valid = np.concatenate([[0.0], np.cumsum(steps)]) if len(idx) else np.zeros(0)
    t = _fill_gaps(t_valid, idx, T, t_src, hold_dt_s)
    rv, ra = _ratios(qv, t[idx], v, a)
    scale = max(rv, np.sqrt(ra))
    if scale > 1.0 + TOL:  # a hold too short for the stop around it (hold_dt_s): the whole clip slowed
        t *= scale * (1.0 + 1e-12)
        st.time_scale = max(st.time_scale, scale)
        rv, ra = _ratios(qv, t[idx], v, a)
    return RetimeResult(
        t_s=t,
        duration_s=float(t[-1]) if T else 0.0,
        grid_points=st.grid_points,
        reruns=st.reruns,
        segments=len(stretches),
        splits=st.splits,
        time_scale=st.time_scale,
        velocity_ratio=rv,
        acceleration_ratio=ra,
    )
