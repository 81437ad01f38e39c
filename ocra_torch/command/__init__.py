"""The commanded motion: a jerk-limited online trajectory generator over the stream of solutions
(``jerk``, on Ruckig) and the measures of a sampled joint trajectory against its limits
(``metrics``: finite-difference rates, violation counts, jerk RMS, lag)."""

from .jerk import JerkLimitConfig, JerkLimiter, track_path
from .metrics import (
    JointRates,
    MotionReport,
    acceleration_violations,
    divided_differences,
    jerk_rms,
    jerk_violations,
    joint_rates,
    lag_s,
    motion_report,
    joint_steps,
    velocity_violations,
)

__all__ = [
    "JerkLimitConfig",
    "JerkLimiter",
    "track_path",
    "JointRates",
    "MotionReport",
    "acceleration_violations",
    "divided_differences",
    "jerk_rms",
    "jerk_violations",
    "joint_rates",
    "lag_s",
    "motion_report",
    "joint_steps",
    "velocity_violations",
]
