"""Procedurally generated human arm motion used as the built-in demo input.

Everything here is pure numpy.  All positions are in metres and are expressed
in a *body frame* with the same axes as a robot base frame:

* x forward, y to the person's left, z up;
* the right shoulder (glenohumeral joint) sits at about (0, -0.19, 1.42) m and
  does not move; the left one (``side='left'``) at (0, +0.19, 1.42) m.

The motion has three phases, in this order, joined by C1 (cosine-eased)
transitions labelled ``'blend'``:

1. ``'reach'``  - the hand starts relaxed, low and close to the body, moves out
   to a forward, nearly extended reach (minimum-jerk profile), holds briefly,
   and comes back.
2. ``'wave'``   - the upper arm is raised to the side, the forearm points up and
   the hand waves left-right at about 1.5 Hz, with the forearm pronating and
   supinating a little in time with the wave.
3. ``'circle'`` - the hand traces a circle of about 0.12 m radius in a vertical
   (y-z) plane in front of the shoulder.

The phase windows scale with ``duration_s``.  Nominal 8 s schedule: reach
0-2.2 s, blend 2.2-3.0 s (arm raise), wave 3.0-5.2 s, blend 5.2-5.8 s, circle
5.8-8.0 s (one revolution).  The wave frequency stays 1.5 Hz in absolute time.
Peak hand speed is about 2 m/s (during the arm raise) at the default lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np

from ..model.rotations import matrix_to_quat_xyzw_np, quat_xyzw_to_matrix_np

__all__ = [
    "ArmMotion",
    "demo_arm_motion",
    "SHOULDER_RIGHT_M",
]

#: Right shoulder position in the body frame, metres.
SHOULDER_RIGHT_M = np.array([0.0, -0.19, 1.42])

# Mirror across the sagittal (x-z) plane.
_MIRROR = np.diag([1.0, -1.0, 1.0])

# Nominal schedule (seconds, for an 8 s motion), scaled by duration_s / 8.
_NOMINAL_DURATION_S = 8.0
_REACH_END = 2.2
_WAVE_START = 3.0
_WAVE_END = 5.2
_CIRCLE_START = 5.8

_WAVE_HZ = 1.5
_NOMINAL_ARM_M = 0.56  # default upper_arm_m + forearm_m
_CIRCLE_RADIUS_M = 0.12  # at the nominal arm length; scales with arm length


@dataclass(frozen=True)
class ArmMotion:
    """A sampled arm motion in the body frame (x forward, y left, z up; metres).

    Attributes:
        t_s: (T,) sample times in seconds, ``t_s[k] = k / fps``.
        p_shoulder_m: (T, 3) shoulder (glenohumeral) position, metres (constant).
        p_elbow_m: (T, 3) elbow position, metres.
        p_hand_m: (T, 3) wrist position (the 'hand' point), metres.
        quat_hand_xyzw: (T, 4) unit quaternions (x, y, z, w) of the hand frame
            relative to the body frame, sign-continuous over time.  Hand frame:
            x along the forearm (elbow -> wrist); for the right hand y points
            from the pinky side to the index side and z = x cross y is the
            palm-plane normal (pinky direction cross index direction), i.e. it
            points out of the back of the hand.  The left hand's frame is the
            mirror image ``M R M`` with ``M = diag(1, -1, 1)`` (so there y
            points from index to pinky and z still out of the back of the hand).
        phase: (T,) str array, one of 'reach', 'blend', 'wave', 'circle'.
        side: 'right' or 'left'.
        fps: sampling rate in Hz.
    """

    t_s: np.ndarray
    p_shoulder_m: np.ndarray
    p_elbow_m: np.ndarray
    p_hand_m: np.ndarray
    quat_hand_xyzw: np.ndarray
    phase: np.ndarray
    side: str
    fps: float

    @property
    def num_frames(self) -> int:
        """Number of samples T."""
        return int(self.t_s.shape[0])

    def hand_rotmat(self) -> np.ndarray:
        """(T, 3, 3) hand rotation matrices (columns = hand axes in body frame)."""
        return quat_xyzw_to_matrix_np(self.quat_hand_xyzw)


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    """Normalise the last axis of v."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _cos_ease(u: np.ndarray) -> np.ndarray:
    """C1 ease 0 -> 1 on u in [0, 1] (clamped outside), zero slope at the ends."""
    u = np.clip(u, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def _min_jerk(u: np.ndarray) -> np.ndarray:
    """C2 minimum-jerk ease 0 -> 1 on u in [0, 1] (clamped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _spherical_blend(p_a: np.ndarray, p_b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Blend (T, 3) vectors by slerping their directions and lerping their lengths.

    ``s`` (T,) in [0, 1]; s = 0 gives p_a, s = 1 gives p_b.  Smooth in s and in
    the inputs as long as the two directions are not opposite.
    """
    ra = np.linalg.norm(p_a, axis=1)
    rb = np.linalg.norm(p_b, axis=1)
    ua = p_a / ra[:, None]
    ub = p_b / rb[:, None]
    omega = np.arccos(np.clip(np.sum(ua * ub, axis=1), -1.0, 1.0))
    sin_o = np.sin(omega)
    small = sin_o < 1e-9
    safe = np.where(small, 1.0, sin_o)
    ca = np.where(small, 1.0 - s, np.sin((1.0 - s) * omega) / safe)
    cb = np.where(small, s, np.sin(s * omega) / safe)
    u = _unit(ca[:, None] * ua + cb[:, None] * ub)
    r = (1.0 - s) * ra + s * rb
    return r[:, None] * u


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


# --------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------


def _make_sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip q[k] wherever dot(q[k], q[k-1]) < 0 (after earlier flips). (T, 4)."""
    q = q.copy()
    for k in range(1, q.shape[0]):
        if np.dot(q[k], q[k - 1]) < 0.0:
            q[k] = -q[k]
    return q


# --------------------------------------------------------------------------
# inverse kinematics
# --------------------------------------------------------------------------


def _two_link_ik(
    p_shoulder: np.ndarray,
    p_hand_target: np.ndarray,
    elbow_hint: np.ndarray,
    upper_arm_m: float,
    forearm_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic 2-link IK (law of cosines) with a swivel hint.

    Args:
        p_shoulder: (3,) or (T, 3) shoulder position, metres.
        p_hand_target: (T, 3) desired wrist position, metres.
        elbow_hint: (T, 3) preferred direction of the elbow away from the
            shoulder-wrist line (need not be unit or perpendicular to it).
        upper_arm_m, forearm_m: segment lengths, metres.

    Returns:
        (p_elbow, p_hand), each (T, 3).  The shoulder-wrist distance is clamped
        to [|L1 - L2| (+ a tiny margin), 0.98 (L1 + L2)], so
        |elbow - shoulder| == L1 and |hand - elbow| == L2 hold exactly
        (to rounding) at every frame.
    """
    L1, L2 = upper_arm_m, forearm_m
    d_vec = p_hand_target - p_shoulder
    d = np.linalg.norm(d_vec, axis=-1)
    e = d_vec / d[:, None]
    d_min = abs(L1 - L2) + 1e-6 * (L1 + L2)
    d = np.clip(d, d_min, 0.98 * (L1 + L2))
    p_hand = p_shoulder + d[:, None] * e

    # Distance along the shoulder-wrist axis to the elbow circle's centre.
    a = (L1 * L1 - L2 * L2 + d * d) / (2.0 * d)
    r = np.sqrt(np.maximum(L1 * L1 - a * a, 0.0))
    perp = elbow_hint - np.sum(elbow_hint * e, axis=-1, keepdims=True) * e
    perp = _unit(perp)
    p_elbow = p_shoulder + a[:, None] * e + r[:, None] * perp

    # Polish: remove the last few ulps so both lengths hold to ~1e-15.
    for _ in range(2):
        u = _unit(p_elbow - p_shoulder)
        p_elbow = p_shoulder + L1 * u
        f = _unit(p_hand - p_elbow)
        p_hand = p_elbow + L2 * f
    return p_elbow, p_hand


# --------------------------------------------------------------------------
# the demo
# --------------------------------------------------------------------------


def _right_arm_targets(t: np.ndarray, scale_t: float, L1: float, L2: float):
    """Per-frame hand target, elbow hint and forearm pronation for the RIGHT arm.

    Returns (hand_target (T,3), elbow_hint (T,3), pronation_rad (T,), phase (T,)).
    Positions are relative to the shoulder.
    """
    L = L1 + L2
    reach_end = _REACH_END * scale_t
    wave_start = _WAVE_START * scale_t
    wave_end = _WAVE_END * scale_t
    circle_start = _CIRCLE_START * scale_t
    circle_end = _NOMINAL_DURATION_S * scale_t

    # Phase weights: w_reach + w_wave + w_circle == 1, cosine-eased crossovers.
    b1 = _cos_ease((t - reach_end) / (wave_start - reach_end))
    b2 = _cos_ease((t - wave_end) / (circle_start - wave_end))
    w_reach = 1.0 - b1
    w_wave = b1 - b2
    w_circle = b2

    # ---- reach: ready pose -> forward-up reach, hold, -> ready (minimum jerk) ----
    # The ready pose is a teleoperator's: elbow bent, hand in front just below the
    # shoulder (a hanging arm would point the robot into its own table).
    rest = 0.75 * L * _unit(np.array([0.90, -0.05, -0.25]))
    reach = 0.95 * L * _unit(np.array([0.90, 0.15, 0.30]))
    u = t / reach_end
    s_reach = _min_jerk(u / 0.42) - _min_jerk((u - 0.58) / 0.42)
    h_reach = rest + s_reach[:, None] * (reach - rest)
    # Low hands/elbow hang back and out; forward hands put the elbow down/out.
    hint_low = _unit(np.array([-0.2, -0.5, -1.0]))
    hint_reach = np.broadcast_to(hint_low, h_reach.shape)
    phi_reach = 0.1 + 0.7 * s_reach  # neutral at rest -> pronated (palm down-ish)

    # ---- wave: upper arm abducted to the side, forearm up, swinging in y ----
    upper_dir = _unit(np.array([0.25, -0.95, -0.15]))
    up = _unit(np.array([0.15, 0.0, 1.0]))
    lat = np.array([0.0, -1.0, 0.0])  # orthogonal to `up`
    w_omega = 2.0 * np.pi * _WAVE_HZ
    # The swing amplitude grows in while the arm is being raised (envelope b1).
    beta = 0.15 + 0.45 * b1 * np.sin(w_omega * (t - wave_start))  # swing, rad
    fore_dir = np.cos(beta)[:, None] * up + np.sin(beta)[:, None] * lat
    h_wave = L1 * upper_dir + L2 * fore_dir
    hint_wave = np.broadcast_to(upper_dir, h_wave.shape)  # reproduces this elbow
    phi_wave = 0.15 + 0.35 * b1 * np.sin(w_omega * (t - wave_start) - 0.6)

    # ---- circle: vertical y-z plane in front of the shoulder ----
    radius = _CIRCLE_RADIUS_M * L / _NOMINAL_ARM_M
    centre = L * np.array([0.68, 0.02, -0.04])
    theta = 2.0 * np.pi * (t - circle_start) / (circle_end - circle_start)
    h_circle = centre + radius * np.stack(
        [np.zeros_like(theta), -np.sin(theta), np.cos(theta)], axis=1
    )
    hint_circle = hint_reach
    phi_circle = 0.5 + 0.15 * np.sin(theta)

    # Hand: blend direction (slerp) and distance from the shoulder separately,
    # so transitions swing the arm about the shoulder instead of cutting a
    # straight line past it (which would whip the elbow into full flexion).
    hand = _spherical_blend(_spherical_blend(h_reach, h_wave, b1), h_circle, b2)
    hint = (
        w_reach[:, None] * hint_reach
        + w_wave[:, None] * hint_wave
        + w_circle[:, None] * hint_circle
    )
    phi = w_reach * phi_reach + w_wave * phi_wave + w_circle * phi_circle

    phase = np.full(t.shape, "blend", dtype="<U6")
    phase[t < reach_end] = "reach"
    phase[(t >= wave_start) & (t < wave_end)] = "wave"
    phase[t >= circle_start] = "circle"
    return hand, hint, phi, phase


def _hand_frames(p_s, p_e, p_h, pronation):
    """(T, 3, 3) right-hand rotation matrices (columns: hand x, y, z in body frame).

    x: forearm direction.  The reference is the elbow flexion axis
    n = unit(upper x forearm) (lateral for a hanging right arm); with b = n x x
    the radial (pinky -> index) axis is y = cos(phi) b - sin(phi) n, so phi = 0
    is the neutral 'thumb forward/up' posture, phi > 0 pronation (palm turns
    down/back), phi < 0 supination.  z = x cross y.
    """
    x = _unit(p_h - p_e)
    n = _unit(np.cross(p_e - p_s, p_h - p_e))
    b = np.cross(n, x)
    y = np.cos(pronation)[:, None] * b - np.sin(pronation)[:, None] * n
    y = _unit(y - np.sum(y * x, axis=1, keepdims=True) * x)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=2)


def demo_arm_motion(
    fps: float = 30.0,
    duration_s: float = 8.0,
    side: str = "right",
    upper_arm_m: float = 0.30,
    forearm_m: float = 0.26,
) -> ArmMotion:
    """Generate the built-in demo arm motion (reach, wave, circle).

    Args:
        fps: sampling rate in Hz (> 0).
        duration_s: length in seconds (> 0); T = round(duration_s * fps) >= 1.
            The phase schedule scales with it (nominal 8 s).
        side: 'right', or 'left' for the mirror image across the sagittal plane
            (y -> -y; rotations R -> M R M, M = diag(1, -1, 1)).
        upper_arm_m: shoulder-elbow length in metres (> 0).
        forearm_m: elbow-wrist length in metres (> 0).

    Returns:
        ArmMotion in the body frame (x forward, y left, z up; metres), with
        |elbow - shoulder| == upper_arm_m and |hand - elbow| == forearm_m at
        every frame.

    Raises:
        ValueError: on a non-positive or non-finite fps/duration/length, an
            unknown side, or a duration too short for a single frame.
    """
    fps = _check_positive("fps", fps)
    duration_s = _check_positive("duration_s", duration_s)
    L1 = _check_positive("upper_arm_m", upper_arm_m)
    L2 = _check_positive("forearm_m", forearm_m)
    if not isinstance(side, str) or side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    n_frames = int(round(duration_s * fps))
    if n_frames < 1:
        raise ValueError(
            f"duration_s * fps = {duration_s * fps:g} gives no frames; need at least 1"
        )

    t = np.arange(n_frames, dtype=float) / fps
    scale_t = duration_s / _NOMINAL_DURATION_S

    hand_rel, hint, phi, phase = _right_arm_targets(t, scale_t, L1, L2)
    p_s = np.broadcast_to(SHOULDER_RIGHT_M, (n_frames, 3)).copy()
    p_e, p_h = _two_link_ik(p_s, p_s + hand_rel, hint, L1, L2)
    R = _hand_frames(p_s, p_e, p_h, phi)

    if side == "left":
        p_s = p_s @ _MIRROR
        p_e = p_e @ _MIRROR
        p_h = p_h @ _MIRROR
        R = _MIRROR @ R @ _MIRROR

    q = _make_sign_continuous(matrix_to_quat_xyzw_np(R))

    for arr in (t, p_s, p_e, p_h, q, phase):
        arr.setflags(write=False)
    return ArmMotion(
        t_s=t,
        p_shoulder_m=p_s,
        p_elbow_m=p_e,
        p_hand_m=p_h,
        quat_hand_xyzw=q,
        phase=phase,
        side=side,
        fps=fps,
    )
