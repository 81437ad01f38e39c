"""Measures of a sampled joint trajectory against its motion limits, on any clock.

Rates are Newton's divided differences over consecutive finite rows (NaN rows are skipped: a
gap's stencil spans it), times ``n!``: the ``n``-th divided difference of a function whose
``(n-1)``-th derivative is absolutely continuous is ``1/n!`` times a weighted mean of its
``n``-th derivative over the stencil's span (the Peano kernel of the B-spline is >= 0 and
integrates to ``1/n!``). So ``1! f[t0, t1]``, ``2! f[t0, t1, t2]`` and ``3! f[t0..t3]`` never
exceed the largest velocity, acceleration and jerk of the sampled motion, on a uniform or a
non-uniform grid, and are exact for polynomials of that degree. Continuous joints (no position
limits) are unwrapped first (each step taken modulo 2 pi); every other joint as it moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.branches import wrap_angle

DEFAULT_RTOL = 1e-6  # relative slack of the violation counts (rounding of the samples)


def joint_steps(q_rad: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """Per-step joint change ``(T-1, dof)`` of ``q_rad`` ``(T, dof)``; continuous joints modulo 2 pi."""
    d = np.diff(q_rad, axis=0)
    return np.where(continuous, wrap_angle(d), d)


def _prepare(q_rad, t_s, continuous) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(idx, q, t)``: the finite rows' indices, their positions (continuous joints unwrapped) and times."""
    q_rad = np.asarray(q_rad, dtype=np.float64)
    t_s = np.asarray(t_s, dtype=np.float64).reshape(-1)
    if q_rad.ndim != 2 or len(t_s) != len(q_rad):
        raise ValueError(f"q_rad must be (T, dof) with t_s (T,); got {q_rad.shape} and {t_s.shape}")
    idx = np.flatnonzero(np.isfinite(q_rad).all(axis=1))
    q, t = q_rad[idx], t_s[idx]
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t_s must increase strictly over the finite rows")
    if continuous is not None and np.any(continuous) and len(q) > 1:
        cont = np.asarray(continuous, dtype=bool)
        steps = np.where(cont, wrap_angle(np.diff(q, axis=0)), np.diff(q, axis=0))
        q = np.vstack([q[:1], q[:1] + np.cumsum(steps, axis=0)])
    return idx, q, t


def divided_differences(q_rad, t_s, order: int, continuous=None) -> np.ndarray:
    """``(M - order, dof)``: ``order!`` times the ``order``-th divided differences of the ``M``
    finite rows of ``q_rad`` ``(T, dof)`` at times ``t_s`` ``(T,)`` (module docstring): the
    velocity (1), acceleration (2) or jerk (3) estimate of each stencil of ``order + 1``
    consecutive finite rows."""
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    _, d, t = _prepare(q_rad, t_s, continuous)
    for k in range(1, order + 1):
        if len(d) < 2:
            return np.zeros((0, np.asarray(q_rad).shape[1]))
        d = (d[1:] - d[:-1]) / (t[k:] - t[:-k])[:, None]
    return math.factorial(order) * d


@dataclass(frozen=True)
class JointRates:
    v: np.ndarray  # (M-1, dof) rad/s (or m/s)
    a: np.ndarray  # (M-2, dof) rad/s^2
    j: np.ndarray  # (M-3, dof) rad/s^3


def joint_rates(q_rad, t_s, continuous=None) -> JointRates:
    """Velocity, acceleration and jerk estimates of a sampled trajectory (:func:`divided_differences`)."""
    return JointRates(*(divided_differences(q_rad, t_s, n, continuous) for n in (1, 2, 3)))


def _violations(q_rad, t_s, limit, order: int, continuous, rtol: float) -> np.ndarray:
    """``(T - order,)`` bool: True at ``i`` where the stencil of finite rows ending at row
    ``i + order`` has a joint's rate above ``limit * (1 + rtol)`` (+ 1e-12)."""
    idx, _, _ = _prepare(q_rad, t_s, continuous)
    T = len(np.asarray(q_rad))
    out = np.zeros(max(T - order, 0), dtype=bool)
    d = divided_differences(q_rad, t_s, order, continuous)
    if len(d) == 0:
        return out
    bad = (np.abs(d) > np.asarray(limit, dtype=np.float64) * (1 + rtol) + 1e-12).any(axis=1)
    out[idx[order:][bad] - order] = True
    return out


def velocity_violations(q_rad, t_s, v_max, continuous=None, rtol: float = DEFAULT_RTOL) -> np.ndarray:
    """``(T-1,)`` bool: steps between consecutive finite rows (ending at row ``i + 1``) where
    some joint moves faster than ``v_max`` (``rtol`` relative slack). NaN rows are skipped."""
    return _violations(q_rad, t_s, v_max, 1, continuous, rtol)


def acceleration_violations(q_rad, t_s, a_max, continuous=None, rtol: float = DEFAULT_RTOL) -> np.ndarray:
    """``(T-2,)`` bool: stencils of three consecutive finite rows (ending at row ``i + 2``) whose
    acceleration estimate exceeds ``a_max`` for some joint (``rtol`` relative slack)."""
    return _violations(q_rad, t_s, a_max, 2, continuous, rtol)


def jerk_violations(q_rad, t_s, j_max, continuous=None, rtol: float = DEFAULT_RTOL) -> np.ndarray:
    """``(T-3,)`` bool: stencils of four consecutive finite rows whose jerk estimate exceeds ``j_max``."""
    return _violations(q_rad, t_s, j_max, 3, continuous, rtol)


def jerk_rms(q_rad, t_s, continuous=None) -> float:
    """Root mean square over joints and stencils of the jerk estimate (rad/s^3); NaN under 4 finite rows."""
    j = divided_differences(q_rad, t_s, 3, continuous)
    return float(np.sqrt(np.mean(j**2))) if j.size else math.nan


def lag_s(q_cmd, q_ref, t_s, max_lag_s: float = 1.0, resolution_s: float | None = None, continuous=None) -> float:
    """The delay ``tau`` (s, in ``[0, max_lag_s]``) that best aligns the command with the
    reference: the ``tau`` minimising the mean over rows of ``|q_cmd(t) - q_ref(t - tau)|^2``,
    ``q_ref`` linearly interpolated on its finite rows (rows where ``t - tau`` falls before the
    reference's first finite row, or either is NaN, are left out). Works on any ``(T, n)``
    signals, joints or EE positions. ``resolution_s``: the grid of ``tau`` (default a tenth of
    the median sample interval); the minimum is then refined by a parabola through its
    neighbours. NaN when fewer than 2 rows overlap."""
    _, qc, tc = _prepare(q_cmd, t_s, continuous)
    idx_r, qr, tr = _prepare(q_ref, t_s, continuous)
    if len(tr) < 2 or len(tc) < 2:
        return math.nan
    if resolution_s is None:
        resolution_s = float(np.median(np.diff(np.asarray(t_s, dtype=np.float64)))) / 10
    taus = np.arange(0.0, max_lag_s + 0.5 * resolution_s, resolution_s)
    cost = np.full(len(taus), np.inf)
    cont = np.zeros(qc.shape[1], dtype=bool) if continuous is None else np.asarray(continuous, dtype=bool)
    slope = np.diff(qr, axis=0) / np.diff(tr)[:, None]  # (R-1, n) per reference interval
    for i, tau in enumerate(taus):
        ts = tc - tau
        use = (ts >= tr[0]) & (ts <= tr[-1])
        if use.sum() < 2:
            continue
        x = ts[use]  # linear interpolation of every joint at once, np.interp's formula
        seg = np.minimum(np.searchsorted(tr, x, side="right") - 1, len(tr) - 2)
        ref = slope[seg] * (x - tr[seg])[:, None] + qr[seg]
        d = qc[use] - ref
        d = np.where(cont, wrap_angle(d), d)
        cost[i] = float(np.mean(np.sum(d * d, axis=1)))
    if not np.isfinite(cost).any():
        return math.nan
    k = int(np.argmin(cost))
    if 0 < k < len(taus) - 1 and np.isfinite(cost[k - 1]) and np.isfinite(cost[k + 1]):
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            return float(taus[k] + 0.5 * resolution_s * (c0 - c2) / den)
    return float(taus[k])


@dataclass(frozen=True)
class MotionReport:
    """:func:`motion_report`: violation counts and the jerk RMS of a sampled trajectory."""

    velocity_violations: int  # steps faster than the velocity limit
    acceleration_violations: int  # three-row stencils above the acceleration limit
    jerk_violations: int  # four-row stencils above the jerk limit
    peak_velocity_ratio: float  # max over joints and steps of |v| / v_max
    peak_acceleration_ratio: float
    peak_jerk_ratio: float
    jerk_rms: float  # rad/s^3


def motion_report(q_rad, t_s, v_max, a_max, j_max, continuous=None, rtol: float = DEFAULT_RTOL) -> MotionReport:
    """Violations of each limit by the finite differences of ``q_rad`` (module docstring), the
    peak rate of each as a fraction of its limit, and the jerk RMS."""
    r = joint_rates(q_rad, t_s, continuous)

    def peak(x, lim):
        return float(np.max(np.abs(x) / np.asarray(lim, dtype=np.float64))) if x.size else 0.0

    def count(x, lim):
        return int((np.abs(x) > np.asarray(lim, dtype=np.float64) * (1 + rtol) + 1e-12).any(axis=1).sum()) if x.size else 0

    return MotionReport(count(r.v, v_max), count(r.a, a_max), count(r.j, j_max), peak(r.v, v_max), peak(r.a, a_max),
                        peak(r.j, j_max), float(np.sqrt(np.mean(r.j**2))) if r.j.size else math.nan)  # fmt: skip
