"""Low-latency smoothing of the arm targets: the One Euro filter, then a deadband.

The One Euro filter (Casiez, Roussel & Vogel, "1 Euro Filter: A Simple Speed-based Low-pass
Filter for Noisy Input in Interactive Systems", CHI 2012) is a first-order low-pass filter
whose cutoff rises with the signal's speed: at rest it smooths hard (cutoff ``min_cutoff_hz``),
in fast motion it lets the signal through with little lag. Per frame of period ``dt``::

    alpha(fc) = r / (1 + r),  r = 2 pi fc dt          (exponential smoothing factor)
    dx        = (x - x_f) / dt                         (raw speed)
    dx_f     += alpha(d_cutoff_hz) * (dx - dx_f)       (smoothed speed)
    fc        = min_cutoff_hz + beta * |dx_f|
    x_f      += alpha(fc) * (x - x_f)

The speed is the norm of each 3-D keypoint's velocity (one cutoff per keypoint, the same for
its three coordinates, so the result does not depend on how the frame is rotated); for the
hand quaternion it is the angular speed ``2 |dq/dt|`` (rad/s), with its own ``beta_rot``. The
input quaternion is put in the filtered one's hemisphere first, the filtered one renormalised.

Then a deadband of the backlash kind (hysteresis), per keypoint: the output holds still until
the filtered keypoint is more than the band away, then is dragged along at the band's distance
(never a jump). A plain backlash would leave the output a band behind for as long as the arm
moves. Here the band narrows while the keypoint moves faster than ``release_speed`` (by the
excess speed times ``dt``; the speed is the filtered keypoint's velocity low-passed at
``release_cutoff_hz``, which the jitter of a still arm hardly moves), down to nothing, so a
sustained motion is followed with the One Euro filter's lag alone; once slower again, the band
reopens to its full width within ``regrow_s``. At rest the full band holds: jitter that stays
inside it gives an output that does not move at all (a still arm gives a still robot). The
hand orientation has the same deadband in angle: the output quaternion holds until the angle
to the filtered one exceeds the band, then is slerped to lie the band behind.

Noise: the jitter of each keypoint and of the orientation is estimated from the third
differences of the raw frames. Its share of the speed estimate is taken off in quadrature
before the cutoff rises with it, its bands are at least twice it and their release speeds are
raised over the speed it gives the filtered value (``FilterConfig.noise_*``): on a noisy still
arm the filtered value stays near the arm's mean and the output holds still, where a plain One
Euro filter passes the jitter (its speed estimate is the jitter's) and lets the filtered value
wander past the band.

Position settings are relative to the robot's arm length ``arm_m`` (upper arm + forearm, the
targets' scale: a normalised target's jitter grows with the robot it was scaled to), so one
configuration behaves alike on every robot. Arrays are the packed 13-float frames of
:data:`~ocra_torch.targets.human.PACKED_SLICES` (shoulder, elbow, hand in metres, quaternion
x y z w). :class:`TargetFilter` holds the state of one stream (live: one call per frame);
:func:`filter_frames` runs it over a recorded clip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from .human import PACKED_SIZE, PACKED_SLICES

# the layout this module's unrolled arithmetic assumes: three 3-D keypoints, then x y z w
_KEYPOINTS = (PACKED_SLICES["p_shoulder_m"].start, PACKED_SLICES["p_elbow_m"].start, PACKED_SLICES["p_hand_m"].start)
assert _KEYPOINTS == (0, 3, 6) and PACKED_SLICES["quat_hand_xyzw"] == slice(9, 13) and PACKED_SIZE == 13
_TWO_PI = 2.0 * math.pi
# shoulder, elbow, hand, quaternion: each its own cutoff, band and jitter estimate
_GROUPS = tuple((sl.start, sl.stop) for sl in PACKED_SLICES.values())


@dataclass(frozen=True)
class FilterConfig:
    """The One Euro filter and deadband on the arm targets (see the module docstring).

    ``L`` below is the robot's arm length (upper arm + forearm: 0.565 m on the rx200, 0.95 m on
    the panda and ur5, 0.41 m on the so101); position settings scale with it, as the jitter of a
    normalised target does. The defaults were chosen on a synthetic still arm with 1 cm keypoint
    noise (its targets must hold still on every built-in robot) and on the shared mocap clips
    (the least lag that allows); docs/offline.md, "Input filtering", has the measurements.

    * ``min_cutoff_hz``: the One Euro filter's cutoff at rest.
    * ``beta`` (Hz per L/s): how fast the cutoff rises with a keypoint's speed. 6.8 is 12 Hz per
      m/s on the rx200: a hand moving steadily at 1 m/s is followed 10 mm behind, at 2 m/s 11 mm.
    * ``d_cutoff_hz``: the cutoff of its speed estimate (the paper's 1 Hz).
    * ``deadband`` (L): each keypoint's deadband, 0.09 L = 5.1 cm on the rx200; 0: none.
    * ``release_speed`` (L/s): above this speed the deadband closes (0.2 L/s = 11 cm/s on the
      rx200); inf: a plain backlash. ``release_cutoff_hz``: the low-pass of that speed.
    * ``regrow_s``: how long the closed band takes to reopen once the keypoint is slower.
    * ``beta_rot`` (Hz per rad/s), ``deadband_rad``, ``release_speed_radps`` (rad/s): the same
      for the hand orientation.
    * ``noise_band``, ``noise_band_rot``, ``noise_release``: each keypoint's deadband is at
      least ``noise_band`` times the estimated jitter of its raw values (RMS, m:
      :meth:`TargetFilter.jitter`), the hand orientation's ``noise_band_rot`` times its own
      (rad), and each release speed is raised by ``noise_release`` times the speed that jitter
      alone gives the filtered value at rest: a still hand whose orientation jitters by several
      degrees (a camera's hand landmarks) holds still. The jitter is estimated from third
      differences, rising over ``noise_rise_s`` and falling over ``noise_fall_s``; on smooth
      motion it stays far below the fixed bands. A still band (its keypoint slower than the
      release speed) wider than its full width because the estimate fell narrows only as far as
      the filtered value's distance, so the estimate alone never moves a still output. The
      keypoints' 2.5: the output holds the stream's first sample, about one jitter RMS off the
      arm's mean, and at 2 (the orientation's) the filtered value still crossed that band in
      some noise draws of the still-arm bench (docs/offline.md). 0: the fixed band and release
      speed alone.
    * ``noise_speed``: the One Euro filter's speed estimate is taken as the square root of its
      square less ``noise_speed**2`` times the square of what that jitter alone gives it (white
      noise adds in quadrature): the jitter of a still arm does not raise the cutoff, so the
      filtered value stays near the arm's mean instead of wandering past the band (on a 0.95 m
      robot, 1 cm of human keypoint noise is 1.8 cm). 0: the plain One Euro filter.
    * ``noise_settle_frames``: for this many frames after the jitter estimate exists, a band
      that the jitter widens opens at once and does not narrow (the stream's first frames,
      before the estimate is sure, are taken as jitter where they look like it). Before the
      estimate exists (a stream's first three frames) the cutoffs stay at rest and no band
      narrows, whenever a ``noise_*`` rule is on.
    * ``default_dt_s``: the frame period assumed for frames without a time stamp.
    * ``reset_after_s``: a longer gap between frames restarts the filter (the first frame after
      it passes through unfiltered), as the retargeter treats such a gap as a lost stream.
    """

    min_cutoff_hz: float = 0.6
    beta: float = 6.8
    d_cutoff_hz: float = 1.0
    deadband: float = 0.09
    release_speed: float = 0.2
    release_cutoff_hz: float = 0.5
    regrow_s: float = 0.25
    beta_rot: float = 2.0
    deadband_rad: float = 0.1
    release_speed_radps: float = 0.3
    default_dt_s: float = 1.0 / 30.0
    reset_after_s: float = 0.5
    noise_band: float = 2.5
    noise_band_rot: float = 2.0
    noise_release: float = 2.0
    noise_rise_s: float = 2.0
    noise_fall_s: float = 0.2
    noise_speed: float = 3.0
    noise_settle_frames: int = 5

    def __post_init__(self) -> None:
        finite = math.isfinite
        ranges = {
            "min_cutoff_hz": ("> 0 Hz", lambda v: 0 < v and finite(v)),
            "beta": (">= 0 (Hz per arm length / s)", lambda v: 0 <= v and finite(v)),
            "d_cutoff_hz": ("> 0 Hz", lambda v: 0 < v and finite(v)),
            "deadband": ("in [0, 1) (arm lengths)", lambda v: 0 <= v < 1),
            "release_speed": ("> 0 (arm lengths / s; inf: a plain backlash)", lambda v: 0 < v),
            "release_cutoff_hz": ("> 0 Hz", lambda v: 0 < v and finite(v)),
            "regrow_s": ("> 0 s", lambda v: 0 < v and finite(v)),
            "beta_rot": (">= 0 (Hz per rad/s)", lambda v: 0 <= v and finite(v)),
            "deadband_rad": ("in [0, pi) rad", lambda v: 0 <= v < math.pi),
            "release_speed_radps": ("> 0 rad/s (inf: a plain backlash)", lambda v: 0 < v),
            "default_dt_s": ("> 0 s", lambda v: 0 < v and finite(v)),
            "reset_after_s": ("> 0 s (inf: never)", lambda v: 0 < v),
            "noise_band": (">= 0 (0: off)", lambda v: 0 <= v and finite(v)),
            "noise_band_rot": (">= 0 (0: off)", lambda v: 0 <= v and finite(v)),
            "noise_release": (">= 0 (0: off)", lambda v: 0 <= v and finite(v)),
            "noise_rise_s": ("> 0 s", lambda v: 0 < v and finite(v)),
            "noise_fall_s": ("> 0 s", lambda v: 0 < v and finite(v)),
            "noise_speed": (">= 0 (0: off)", lambda v: 0 <= v and finite(v)),
            "noise_settle_frames": ("an integer >= 0", lambda v: 0 <= v and v == int(v)),
        }
        for f in fields(self):
            v = getattr(self, f.name)
            what, ok = ranges[f.name]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v) or not ok(v):
                raise ValueError(f"FilterConfig.{f.name} must be a number {what}, got {v!r}")


class TargetFilter:
    """One Euro filter and deadband over one stream of packed targets (13 floats per frame).

    ``arm_m``: the robot's arm length in metres (upper arm + forearm,
    ``ArmProportions.arm_m``), the unit of the position settings.

    ``f(packed, t_s)`` returns the filtered frame as a new array (the input is not touched).
    The first frame, and the first after a gap longer than ``cfg.reset_after_s`` or after the
    clock went back, pass through unchanged and restart the state. A frame with the same time as
    the last one returns the last output. A frame with a non-finite value is returned unchanged
    (so the caller's input checks reject it) and enters neither the state nor the clock.
    ``t_s=None``: the frame is taken to be ``cfg.default_dt_s`` after the last.

    Plain Python floats, not numpy: on 13 numbers per frame numpy's per-call overhead would
    dominate (this runs on every live frame: 35 us per call on the shared 2-core CPU in a slow hour, against 26 without the jitter estimates of the keypoints).
    """

    def __init__(self, cfg: FilterConfig, arm_m: float) -> None:
        if not (isinstance(arm_m, (int, float)) and math.isfinite(arm_m) and arm_m > 0):
            raise ValueError(f"TargetFilter: arm_m (the robot's arm length, m) must be a number > 0, got {arm_m!r}")
        self.cfg = cfg
        # per group (shoulder, elbow, hand, quaternion), in metres or radians: the speed gain (the
        # quaternion's on |dq/dt|, half the angular speed), the full band, the release speed and
        # the speed at which a narrowed band reopens
        b = cfg.beta / arm_m
        self._beta = (b, b, b, 2.0 * cfg.beta_rot)
        band = cfg.deadband * arm_m
        self._full = (band, band, band, cfg.deadband_rad)
        v = cfg.release_speed * arm_m
        self._release = (v, v, v, cfg.release_speed_radps)
        self._regrow = tuple(w / cfg.regrow_s for w in self._full)
        self._jitter_scale = 1.0 / _jitter_bias(cfg.noise_rise_s / cfg.noise_fall_s)
        # the jitter estimate runs where any rule reads it
        self._noisy = any(v > 0.0 for v in (cfg.noise_band, cfg.noise_band_rot, cfg.noise_release, cfg.noise_speed))
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next frame passes through."""
        self._x: list[float] | None = None  # filtered value (13)
        self._dx = [0.0] * PACKED_SIZE  # filtered speed (13)
        self._vs = [0.0] * PACKED_SIZE  # the filtered value's velocity, low-passed (13)
        self._out: list[float] = []  # output after the deadband (13)
        self._band = list(self._full)  # present width of each deadband
        self._t: float | None = None
        self._raw: list[list[float]] = []  # the last three raw frames (the jitter estimate)
        self._noise_var = [0.0, 0.0, 0.0, 0.0]  # per group, the raw values' jitter variance (sum over its components)
        self._noise_n = 0  # samples in that estimate

    def __call__(self, packed: np.ndarray, t_s: float | None = None) -> np.ndarray:
        x = np.asarray(packed, dtype=np.float64)
        if x.shape != (PACKED_SIZE,):
            raise ValueError(f"TargetFilter takes one packed frame of shape ({PACKED_SIZE},), got {x.shape}")
        return np.array(self._step(x.tolist(), t_s))

    def _step(self, z: list[float], t_s: float | None) -> list[float]:
        """One frame as 13 Python floats (``z`` is the filter's to keep); the output as a new list."""
        # NaN / inf anywhere makes the sum non-finite (so do values near 1e308, which the
        # caller's input checks reject as far positions anyway): such frames stay out of the state
        if not math.isfinite(sum(z)):
            return z
        cfg = self.cfg
        if self._x is None:
            return self._start(z, t_s)
        if t_s is None or self._t is None:
            dt = cfg.default_dt_s
        else:
            dt = t_s - self._t
            if dt == 0.0:
                return self._out[:]
            if dt < 0.0 or dt > cfg.reset_after_s:
                return self._start(z, t_s)
        self._t = t_s
        xf, dxf = self._x, self._dx
        # the input quaternion in the filtered one's hemisphere (the same rotation)
        if z[9] * xf[9] + z[10] * xf[10] + z[11] * xf[11] + z[12] * xf[12] < 0.0:
            z[9], z[10], z[11], z[12] = -z[9], -z[10], -z[11], -z[12]
        if self._noisy:
            self._update_jitter(z, dt)
        r = _TWO_PI * dt * cfg.d_cutoff_hz
        a_d = r / (1.0 + r)
        k_dt, f_min, beta = _TWO_PI * dt, cfg.min_cutoff_hz, self._beta
        inv_dt = 1.0 / dt
        r = _TWO_PI * dt * cfg.release_cutoff_hz
        a_s = r / (1.0 + r)
        vs, speed = self._vs, [0.0, 0.0, 0.0, 0.0]  # the filtered keypoints' smoothed speeds
        noisy = self._noisy
        if noisy and self._noise_n == 0:  # no jitter estimate yet: the cutoffs stay at rest
            beta = (0.0, 0.0, 0.0, 0.0)
        # the speed that the jitter alone gives the speed estimate (the estimate's RMS on white
        # noise of the estimated RMS; quaternion units for the orientation), taken off it
        k_n = (cfg.noise_speed * inv_dt) ** 2 * a_d / (2.0 - a_d) * self._jitter_scale
        sub = [k_n * v for v in self._noise_var] if noisy else (0.0, 0.0, 0.0, 0.0)
        for g, lo in enumerate(_KEYPOINTS):
            i1, i2 = lo + 1, lo + 2
            e0, e1, e2 = z[lo] - xf[lo], z[i1] - xf[i1], z[i2] - xf[i2]
            v0 = dxf[lo] = dxf[lo] + a_d * (e0 * inv_dt - dxf[lo])
            v1 = dxf[i1] = dxf[i1] + a_d * (e1 * inv_dt - dxf[i1])
            v2 = dxf[i2] = dxf[i2] + a_d * (e2 * inv_dt - dxf[i2])
            sp = v0 * v0 + v1 * v1 + v2 * v2 - sub[g]
            r = k_dt * (f_min + beta[g] * (math.sqrt(sp) if sp > 0.0 else 0.0))
            a = r / (1.0 + r)
            xf[lo] += a * e0
            xf[i1] += a * e1
            xf[i2] += a * e2
            a *= a_s * inv_dt  # the filtered keypoint moved a * e this frame
            s0 = vs[lo] = vs[lo] + (a * e0 - a_s * vs[lo])
            s1 = vs[i1] = vs[i1] + (a * e1 - a_s * vs[i1])
            s2 = vs[i2] = vs[i2] + (a * e2 - a_s * vs[i2])
            speed[g] = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        e0, e1, e2, e3 = z[9] - xf[9], z[10] - xf[10], z[11] - xf[11], z[12] - xf[12]
        v0 = dxf[9] = dxf[9] + a_d * (e0 * inv_dt - dxf[9])
        v1 = dxf[10] = dxf[10] + a_d * (e1 * inv_dt - dxf[10])
        v2 = dxf[11] = dxf[11] + a_d * (e2 * inv_dt - dxf[11])
        v3 = dxf[12] = dxf[12] + a_d * (e3 * inv_dt - dxf[12])
        sp = v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3 - sub[3]
        r = k_dt * (f_min + beta[3] * (math.sqrt(sp) if sp > 0.0 else 0.0))
        a = r / (1.0 + r)
        q0, q1, q2, q3 = xf[9] + a * e0, xf[10] + a * e1, xf[11] + a * e2, xf[12] + a * e3
        a *= a_s * inv_dt
        s0 = vs[9] = vs[9] + (a * e0 - a_s * vs[9])
        s1 = vs[10] = vs[10] + (a * e1 - a_s * vs[10])
        s2 = vs[11] = vs[11] + (a * e2 - a_s * vs[11])
        s3 = vs[12] = vs[12] + (a * e3 - a_s * vs[12])
        speed[3] = 2.0 * math.sqrt(s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3)  # angular speed
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        xf[9], xf[10], xf[11], xf[12] = q0 / n, q1 / n, q2 / n, q3 / n
        full, release, regrow = self._full, self._release, self._regrow
        if noisy:
            full, release, regrow = self._noise_bands(k_dt * f_min, a_s, inv_dt)
        self._deadband(speed, dt, full, release, regrow)
        return self._out[:]

    def _noise_bands(self, r0: float, a_s: float, inv_dt: float) -> tuple[list, list, list]:
        """Each group's band, release speed and regrowth rate over its estimated jitter ``j``: the
        band at least ``noise_band * j`` (the orientation's ``noise_band_rot * j``), the release
        speed raised by ``noise_release`` times the speed that jitter alone gives the filtered
        value at rest (``r0``: ``2 pi dt`` times the cutoff at rest). Before the first jitter sample no band narrows; while the estimate is
        settling, a band that the jitter widens opens at once and does not narrow."""
        cfg = self.cfg
        full, release, regrow = list(self._full), list(self._release), list(self._regrow)
        if self._noise_n == 0:
            return full, [math.inf] * 4, regrow
        k_rel = cfg.noise_release * r0 / (1.0 + r0) * math.sqrt(a_s / (2.0 - a_s)) * inv_dt
        settling = self._noise_n < cfg.noise_settle_frames
        for g in range(4):
            j = self.jitter(g)
            nb = cfg.noise_band if g < 3 else cfg.noise_band_rot
            if nb * j > full[g]:
                full[g] = nb * j
                regrow[g] = full[g] / cfg.regrow_s
                if settling:
                    release[g] = math.inf
                    if self._band[g] < full[g]:
                        self._band[g] = full[g]
                    continue
            release[g] += k_rel * j
        return full, release, regrow

    def _start(self, z: list[float], t_s: float | None) -> list[float]:
        self._x = list(z)
        self._dx = [0.0] * PACKED_SIZE
        self._vs = [0.0] * PACKED_SIZE
        self._out = list(z)
        self._band = list(self._full)
        self._t = t_s
        self._raw, self._noise_var, self._noise_n = [z], [0.0, 0.0, 0.0, 0.0], 0
        return z[:]

    @property
    def orientation_jitter_rad(self) -> float:
        """The estimated RMS angle of the raw hand orientation's jitter (rad; 0 before four frames;
        on white noise 10-15 % high with the default time constants)."""
        return self.jitter(3)

    def jitter(self, group: int) -> float:
        """The estimated RMS jitter of one group of the raw frame: 0, 1, 2 the shoulder, elbow and
        hand (m, the 3-D RMS), 3 the hand orientation (rad, as :attr:`orientation_jitter_rad`)."""
        return (2.0 if group == 3 else 1.0) * math.sqrt(self._noise_var[group] * self._jitter_scale)

    def _update_jitter(self, z: list[float], dt: float) -> None:
        """The jitter variance of each group from the third difference of the raw values (the
        quaternion in the filtered one's hemisphere): white noise of variance s^2 a component
        gives 20 s^2 there, smooth motion little. The mean of the samples at first, then rising
        over ``noise_rise_s`` and falling over ``noise_fall_s``, so a burst of motion hardly lifts it."""
        hist = self._raw
        if len(hist) < 3:
            hist.append(z)
            return
        a, b, c = hist
        self._noise_n = n = self._noise_n + 1
        up, down, first = dt / self.cfg.noise_rise_s, dt / self.cfg.noise_fall_s, 1.0 / n
        var = self._noise_var
        for g, (lo, hi) in enumerate(_GROUPS):
            d = 0.0
            for i in range(lo, hi):
                e = z[i] - 3.0 * (c[i] - b[i]) - a[i]
                d += e * e
            d /= 20.0
            rate = up if d > var[g] else down
            if rate < first:
                rate = first
            var[g] += (rate if rate < 1.0 else 1.0) * (d - var[g])
        hist[0], hist[1], hist[2] = b, c, z

    def _deadband(self, speed: list[float], dt: float, full, release, regrow) -> None:
        xf, out, width = self._x, self._out, self._band
        for g, lo in enumerate(_KEYPOINTS):
            i1, i2 = lo + 1, lo + 2
            d0, d1, d2 = xf[lo] - out[lo], xf[i1] - out[i1], xf[i2] - out[i2]
            dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            # the band narrows while the keypoint moves faster than the release speed, reopens when slower
            moving = speed[g] > release[g]
            w = width[g] + (release[g] - speed[g] if moving else regrow[g]) * dt
            band = width[g] = 0.0 if w <= 0.0 else (w if w < full[g] else _band_at_full(full[g], width[g], w, dist, moving))
            if dist > band:  # dragged along, band behind the filtered keypoint
                k = 1.0 - band / dist
                out[lo] += k * d0
                out[i1] += k * d1
                out[i2] += k * d2
        c = out[9] * xf[9] + out[10] * xf[10] + out[11] * xf[11] + out[12] * xf[12]
        ac = -c if c < 0.0 else c
        half = math.acos(ac if ac < 1.0 else 1.0)  # half the rotation angle from the output to the filtered
        moving = speed[3] > release[3]
        w = width[3] + (release[3] - speed[3] if moving else regrow[3]) * dt
        band = width[3] = 0.0 if w <= 0.0 else (w if w < full[3] else _band_at_full(full[3], width[3], w, 2.0 * half, moving))
        if 2.0 * half <= band:
            return
        if band == 0.0 or half < 1e-9:
            out[9:13] = xf[9:13]
            return
        s = 1.0 - band / (2.0 * half)  # slerp fraction: the output ends band behind
        sin_h = math.sin(half)
        wa = math.sin((1.0 - s) * half) / sin_h
        wb = math.sin(s * half) / sin_h
        if c < 0.0:
            wb = -wb
        q0, q1, q2, q3 = wa * out[9] + wb * xf[9], wa * out[10] + wb * xf[10], wa * out[11] + wb * xf[11], wa * out[12] + wb * xf[12]
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        out[9:13] = (q0 / n, q1 / n, q2 / n, q3 / n)


def _band_at_full(full: float, width: float, w: float, dist: float, moving: bool) -> float:
    """A band ``w`` that reached its full width ``full``, from ``width`` the frame before, with
    the filtered value ``dist`` from the output. Grown into it, or ``moving`` (faster than the
    release speed): the full band. Still, and wider than a full band that shrank (its jitter
    estimate fell): it narrows only as far as ``dist``, so the estimate falling never drags a
    still output (a still arm's jitter estimate rises and falls about the band); only the
    filtered value moving out past it does."""
    if moving or width <= full:
        return full
    return max(full, min(w, dist))


@lru_cache(maxsize=16)  # a function of the config alone: solved once, not per filter (a clip, a stream)
def _jitter_bias(rise_over_fall: float) -> float:
    """Where the jitter estimate settles on white noise, as a fraction of the true variance: an
    average that rises ``rise_over_fall`` times slower than it falls settles at the ``c`` with
    ``E[(X - c)+] = rise_over_fall E[(c - X)+]``, ``X`` the squared third difference over its mean:
    chi-square with 3 degrees of freedom over 3 (a rotation's three axes). Bisection on the
    closed-form partial expectation ``E[(X - c)+] = S5(3 c) - c S3(3 c)`` (chi-square survivals)."""

    def s3(x):  # chi-square survival, 3 and 5 degrees of freedom
        return math.erfc(math.sqrt(x / 2)) + math.sqrt(x / 2) * math.exp(-x / 2) / math.gamma(1.5)

    def above(c):
        x = 3.0 * c
        return s3(x) + (x / 2) ** 1.5 * math.exp(-x / 2) / math.gamma(2.5) - c * s3(x)

    lo, hi = 1e-9, 50.0
    for _ in range(100):
        c = 0.5 * (lo + hi)
        if above(c) > rise_over_fall * (c - 1.0 + above(c)):
            lo = c
        else:
            hi = c
    return 0.5 * (lo + hi)


def filter_frames(packed: np.ndarray, t_s: np.ndarray | None, cfg: FilterConfig, arm_m: float) -> np.ndarray:
    """:class:`TargetFilter` over a clip ``packed`` ``(T, 13)`` with frame times ``t_s`` ``(T,)``
    (None: ``cfg.default_dt_s`` apart), for a robot of arm length ``arm_m``; returns a new
    ``(T, 13)`` array. Rows with a non-finite value are passed through and do not enter the
    state; a gap longer than ``cfg.reset_after_s`` restarts it."""
    x = np.asarray(packed, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != PACKED_SIZE:
        raise ValueError(f"filter_frames takes packed frames of shape (T, {PACKED_SIZE}), got {x.shape}")
    if t_s is not None:
        t_s = np.asarray(t_s, dtype=np.float64)
        if t_s.shape != (len(x),):
            raise ValueError(f"filter_frames: t_s must have shape ({len(x)},) to match the frames, got {t_s.shape}")
    f = TargetFilter(cfg, arm_m)
    rows, times = x.tolist(), [None] * len(x) if t_s is None else t_s.tolist()
    return np.array([f._step(z, t) for z, t in zip(rows, times)], dtype=np.float64).reshape(x.shape)
