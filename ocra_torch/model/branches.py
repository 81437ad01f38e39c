"""Joint values that give the same pose: continuous joints and revolute joints whose range
spans 2 pi or more.

Such a joint reaches the same pose at ``q`` and ``q + 2 pi k``; the UR5's +-2 pi joints, for one,
hold two values of every angle. Offline, candidate solutions are compared in one canonical turn
(:func:`canonical`, as on a robot with one turn of range), and along the chosen path each joint
then takes, of the equivalent values within its limits, the one nearest the frame before
(:func:`nearest_equivalent`), so that it never swings the long way round to an angle it could
reach the short way; live, the same for a multi-start solution against the last command.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi
_SPAN_TOL = 1e-9  # URDFs write 2 pi to ten or so digits (6.28318530718)


def periodic_joints(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``(dof,)`` bool: joints where ``q`` and ``q +- 2 pi`` are both allowed for some ``q``
    (no limits, or ``upper - lower >= 2 pi``). Meant for revolute joints: the caller masks out
    prismatic ones (see :func:`periodic_mask`)."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= TWO_PI - _SPAN_TOL)


def crossable_joints(lower: np.ndarray, upper: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """``(dof,)`` bool: the ``periodic`` joints whose range exceeds one turn by at least half a turn
    (no limits, or ``upper - lower >= 3 pi``, like the UR5's +-2 pi): a path along them can pass
    the edge of the canonical turn (:func:`canonical`) either way, so a step between two canonical
    values is the short one modulo 2 pi. A joint of exactly one turn (a range of 2 pi) cannot: its
    two edges are one pose but a limit apart, and a step across is the whole turn."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        free = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= 1.5 * TWO_PI - _SPAN_TOL)
    return np.asarray(periodic, dtype=bool) & free


def wrap_angle(d):
    """``d`` into ``[-pi, pi)``."""
    return (d + math.pi) % TWO_PI - math.pi


def nearest_equivalent(q: np.ndarray, ref: np.ndarray, periodic: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``q`` ``(..., dof)`` with each periodic joint moved by a whole number of turns to the value
    within ``[lower, upper]`` nearest ``ref`` (broadcast against ``q``). ``q`` itself must lie
    within the limits; other joints are unchanged. With a range of at least 2 pi such a value
    always exists. Whole turns are added to ``q`` itself, so a ``q`` that is already the nearest
    (a joint on its limit, too) comes back bit for bit."""
    turns = np.round((ref - q) / TWO_PI)
    c = q + TWO_PI * turns
    # the nearest equivalent may lie past a limit: then the next one inside, one turn back
    c = np.where(c > upper + _SPAN_TOL, c - TWO_PI, c)
    c = np.where(c < lower - _SPAN_TOL, c + TWO_PI, c)
    return np.where(periodic & (turns != 0), np.minimum(np.maximum(c, lower), upper), q)


def canonical(q: np.ndarray, periodic: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``q`` ``(..., dof)`` with each periodic joint at its equivalent value within half a turn of
    the middle of its range (0 for a continuous joint): one value per angle, so that differences
    between such values are the joint's real travel, as on a robot with one turn of range."""
    with np.errstate(invalid="ignore"):
        mid = np.where(np.isfinite(lower) & np.isfinite(upper), (lower + upper) / 2, 0.0)
    c = mid + wrap_angle(q - mid)
    return np.where(periodic, np.minimum(np.maximum(c, lower), upper), q)


def periodic_mask(model) -> np.ndarray:
    """:func:`periodic_joints` of a ``RobotModel``'s optimisation joints, revolute ones only."""
    revolute = np.array([t in ("revolute", "continuous") for t in model.joint_types], dtype=bool)
    return revolute & periodic_joints(model.lower_np, model.upper_np)
