"""The target filter (One Euro filter + deadband, ocra_torch.targets.filter): its maths against
closed forms, its state handling, and a still arm through the offline pipeline."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ocra_torch.targets.filter import FilterConfig, TargetFilter, filter_frames
from ocra_torch.targets.human import HumanFrames

ARM_M = 0.565  # the rx200's arm length (upper arm + forearm)
FPS = 30.0
POSE = np.array([0.0, 0.0, 0.3, 0.2, 0.0, 0.3, 0.45, 0.05, 0.25, 0.0, 0.0, 0.0, 1.0])  # shoulder, elbow, hand, quat


def unit_quats(rng, n, sigma_rad):
    """Unit quaternions (x y z w) of small random rotations (rotation vector ~ N(0, sigma) per axis)."""
    v = rng.normal(0.0, sigma_rad, (n, 3))
    th = np.linalg.norm(v, axis=1, keepdims=True)
    return np.concatenate([v / np.where(th > 0, th, 1) * np.sin(th / 2), np.cos(th / 2)], axis=1)


def noisy_still(seed, seconds=10.0, noise_m=0.01, noise_rad=0.05):
    """A fixed pose with Gaussian noise (noise_m per coordinate, noise_rad per rotation axis)."""
    rng = np.random.default_rng(seed)
    T = int(seconds * FPS)
    x = np.tile(POSE, (T, 1))
    x[:, :9] += rng.normal(0.0, noise_m, (T, 9))
    x[:, 9:] = unit_quats(rng, T, noise_rad)
    return np.arange(T) / FPS, x


def path_m(p):
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def angle_rad(a, b):
    return 2 * np.arccos(np.clip(np.abs((a * b).sum(-1)), 0.0, 1.0))


def run(x, t, cfg=FilterConfig(), arm_m=ARM_M):
    f = TargetFilter(cfg, arm_m)
    return np.stack([f(x[k], None if t is None else float(t[k])) for k in range(len(x))])


# ------------------------------------------------------------------ basics


def test_first_frame_passes_and_the_input_is_untouched():
    f = TargetFilter(FilterConfig(), ARM_M)
    x = POSE.copy()
    y = f(x, 0.0)
    assert np.array_equal(y, POSE) and y is not x
    y[0] = 9.0  # the output is a new array: changing it changes neither the input nor the state
    assert np.array_equal(x, POSE)
    assert np.array_equal(f(POSE, 1 / FPS), POSE)


def test_a_constant_input_is_returned_exactly():
    t = np.arange(90) / FPS
    y = run(np.tile(POSE, (90, 1)), t)
    assert np.array_equal(y, np.tile(POSE, (90, 1)))


@pytest.mark.parametrize("seed", range(5))
def test_a_still_pose_with_1cm_noise_gives_a_still_output(seed):
    """10 s at 30 Hz of 1 cm Gaussian noise per coordinate (and 0.05 rad per rotation axis):
    the raw hand travels about 300 frames * 2.2 cm = 6.6 m; the filtered one at most 2 cm, the
    issue's bound for the gripper (the target is what the gripper follows)."""
    t, x = noisy_still(seed)
    y = run(x, t)
    for sl in (slice(3, 6), slice(6, 9)):  # elbow, hand
        assert path_m(x[:, sl]) > 5.0
        assert path_m(y[:, sl]) <= 0.02
    assert angle_rad(y[1:, 9:], y[:-1, 9:]).sum() <= math.radians(5)  # raw: about 300 * 0.1 rad
    assert np.allclose(np.linalg.norm(y[:, 9:], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_a_jittery_hand_holds_from_its_first_frame(seed):
    """17 deg RMS of orientation jitter: the band over the jitter holds the orientation from the
    stream's first frames on, not only once the estimate has settled, because before the
    estimate no band narrows and while it is young the band opens to twice the jitter at once
    (``noise_settle_frames``). Without that rule the first frames of seed 0 let 14 deg through."""
    t, x = noisy_still(seed, noise_rad=0.17)
    y = run(x, t)
    assert angle_rad(y[1:, 9:], y[:-1, 9:]).sum() <= math.radians(1.0)
    if seed == 0:
        y_late = run(x, t, FilterConfig(noise_settle_frames=0))
        assert angle_rad(y_late[1:30, 9:], y_late[:29, 9:]).sum() > math.radians(5.0)


@pytest.mark.parametrize("seed", range(12))
def test_a_still_arm_holds_on_a_large_robot_whatever_its_first_frame(seed):
    """1 cm of noise on a person's 0.53 m arm is 1.8 cm in the normalised frame of a 0.95 m arm
    (panda, ur5). The first frame is one noisy sample, where the output starts and holds; the
    One Euro filter's cutoff rises with its speed estimate, which the jitter alone lifts, so a
    plain cutoff let the filtered value wander from it past the band (measured: the hand's
    output moved 1.7-2.3 cm on 7 of these 12 seeds, the elbow's up to 7.6 cm). With the jitter's
    share taken off the speed (``noise_speed``), the hand stays within 1 cm, and with the
    keypoints' bands 2.5 jitters wide and not narrowed by a falling estimate, the elbow too
    (it moved 2.3 cm on one seed with a band of 2)."""
    L = 0.95
    t, x = noisy_still(seed, noise_m=0.01 * L / 0.532)
    x[:, :9] *= L / ARM_M  # the pose scaled to the larger arm
    y = run(x, t, arm_m=L)
    assert path_m(y[:, 6:9]) <= 0.01
    assert path_m(y[:, 3:6]) <= 0.01
    y_plain = run(x, t, FilterConfig(noise_speed=0.0), arm_m=L)
    assert path_m(y_plain[:, 6:9]) + path_m(y_plain[:, 3:6]) >= path_m(y[:, 6:9]) + path_m(y[:, 3:6])


@pytest.mark.parametrize("seed", range(4))
def test_a_falling_jitter_estimate_does_not_drag_a_still_output(seed):
    """A still hand whose noise drops from 3 cm to 0.3 cm a coordinate after 3 s (a camera's
    light improves), its first frame 6 cm off the mean (one noisy sample, where the output
    starts): while the noise is high the band is wider than 6 cm and the output holds; as the
    estimate falls to below the fixed band (5.1 cm here), the band narrows only as far as the
    filtered hand is, so the output still holds, where clamping the band to the new full width
    dragged it by about a centimetre. Real motion (the 17 cm reach below) is still followed."""
    t, x = noisy_still(seed, seconds=8.0, noise_m=0.03)
    x[90:, :9] = POSE[:9] + 0.1 * (x[90:, :9] - POSE[:9])  # 0.3 cm from 3 s on
    x[0, 6:9] = POSE[6:9] + [0.06, 0.0, 0.0]
    f = TargetFilter(FilterConfig(), ARM_M)
    y = np.stack([f(x[k], float(t[k])) for k in range(len(x))])
    assert f.jitter(2) < 0.5 * FilterConfig().deadband * ARM_M  # the estimate did fall below the fixed band
    assert path_m(y[:, 6:9]) == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_after_a_reach_the_band_reopens_and_the_arm_is_still_again(seed):
    """A 1 s reach of 17 cm into the pose, then 11 s still, all with 1 cm noise: during the reach
    the band closes (the output follows, no band behind); after it the band reopens and from
    1 s after the stop on the hand travels at most 2 cm in 10 s."""
    t, x = noisy_still(seed, seconds=12.0)
    n0 = 30
    x[:n0, 6:9] += (1 - np.arange(n0) / n0)[:, None] * [0.15, 0.08, 0.0]
    y = run(x, t)
    assert path_m(y[:n0, 6:9]) > 0.1  # it did follow the reach
    assert path_m(y[2 * n0 :, 6:9]) <= 0.02


@pytest.mark.parametrize("seed", range(3))
def test_a_still_hand_whose_orientation_jitters_by_ten_degrees_holds_still(seed):
    """A camera's hand landmarks: 0.17 rad (10 deg) of jitter per rotation axis, 17 deg RMS angle,
    at 30 Hz. The fixed 0.1 rad band cannot hold that; the band over the estimated jitter does:
    from 1 s on the output orientation travels under 3 deg in 9 s (without it, above 1 rad)."""
    t, x = noisy_still(seed, noise_rad=0.17)
    y = run(x, t)
    y_fixed = run(x, t, FilterConfig(noise_band=0.0, noise_band_rot=0.0, noise_release=0.0, noise_speed=0.0))
    settled = slice(30, None)
    assert angle_rad(y_fixed[settled][1:, 9:], y_fixed[settled][:-1, 9:]).sum() > 1.0
    assert angle_rad(y[settled][1:, 9:], y[settled][:-1, 9:]).sum() < math.radians(3.0)
    assert np.allclose(np.linalg.norm(y[:, 9:], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("sigma_rad", [0.02, 0.1, 0.2])
def test_the_orientation_jitter_estimate_measures_white_noise(sigma_rad):
    """Rotation-vector noise of sigma per axis has an RMS angle of sqrt(3) sigma; after 4 s the
    estimate is within 20 % of it (3 seeds; 10-15 % high with the default time constants)."""
    for seed in range(3):
        t, x = noisy_still(seed, seconds=4.0, noise_rad=sigma_rad)
        f = TargetFilter(FilterConfig(), ARM_M)
        assert f.orientation_jitter_rad == 0.0
        for k in range(len(t)):
            f(x[k], float(t[k]))
        assert f.orientation_jitter_rad == pytest.approx(math.sqrt(3) * sigma_rad, rel=0.2)


def test_a_smooth_rotation_is_not_taken_for_jitter():
    """A noise-free rotation at 2 rad/s: the jitter estimate stays below 1e-3 rad (third
    differences of a smooth motion), far inside the fixed band, so the band and release speed are
    the fixed ones: the output is that of the filter without the jitter estimate, after its first
    frames."""
    T = 90
    t = np.arange(T) / FPS
    x = np.tile(POSE, (T, 1))
    half = t * 2.0 / 2  # half the angle about z
    x[:, 9:] = np.stack([np.zeros(T), np.zeros(T), np.sin(half), np.cos(half)], axis=1)
    f = TargetFilter(FilterConfig(), ARM_M)
    y = np.stack([f(x[k], float(t[k])) for k in range(T)])
    assert f.orientation_jitter_rad < 1e-3
    y_fixed = run(x, t, FilterConfig(noise_band=0.0, noise_band_rot=0.0, noise_release=0.0, noise_speed=0.0))
    # the same output but for the first frames (before the estimate the cutoff stays at rest, and
    # this rotation starts at full speed) and the speed the tiny estimate takes off the cutoff's
    assert np.array_equal(y[:, :9], y_fixed[:, :9])
    assert angle_rad(y[:, 9:], y_fixed[:, 9:]).max() < 0.02  # 0.014 rad at frame 3, behind at first
    assert angle_rad(y[30:, 9:], y_fixed[30:, 9:]).max() < 1e-6


def test_a_plain_one_euro_filter_would_not_hold_the_arm_still():
    """The deadband is what makes the output still: without it the filtered jitter moves on."""
    t, x = noisy_still(0)
    y = run(x, t, FilterConfig(deadband=0.0, deadband_rad=0.0, noise_band=0.0, noise_band_rot=0.0, noise_release=0.0, noise_speed=0.0))
    assert path_m(y[:, 6:9]) > 0.5


# ------------------------------------------------------------------ closed forms


def ramp(v_mps, seconds=3.0, direction=(0.6, 0.8, 0.0)):
    """The hand moving at v_mps along a direction; the rest of the arm still."""
    t = np.arange(int(seconds * FPS)) / FPS
    x = np.tile(POSE, (len(t), 1))
    x[:, 6:9] += v_mps * t[:, None] * np.asarray(direction)
    return t, x


def one_euro_ramp_lag(v, cfg, arm_m, dt=1 / FPS):
    """Steady-state lag e of the One Euro filter on a ramp of speed v: each frame the filtered
    value moves a (e + v dt) = v dt, so e = v / (2 pi fc); the speed estimate is
    (x - x_f,prev) / dt = v + e / dt, so fc = min_cutoff + beta / arm_m (v + e / dt), a
    quadratic in e."""
    b = cfg.beta / arm_m
    A, B, C = 2 * math.pi * b / dt, 2 * math.pi * (cfg.min_cutoff_hz + b * v), -v
    return (-B + math.sqrt(B * B - 4 * A * C)) / (2 * A)


@pytest.mark.parametrize("v_mps", [0.5, 1.0, 2.0])
def test_ramp_faster_than_the_release_speed_lags_by_the_one_euro_formula_alone(v_mps):
    cfg = FilterConfig(release_speed=0.25 / ARM_M)  # 0.25 m/s: every ramp here is faster
    t, x = ramp(v_mps)
    y = run(x, t, cfg)
    lag = np.linalg.norm(x[-1, 6:9] - y[-1, 6:9])
    expected = one_euro_ramp_lag(v_mps, cfg, ARM_M)
    assert lag == pytest.approx(expected, rel=1e-6)
    assert expected < 0.012  # the defaults' lag on the rx200 at arm speeds: under 12 mm
    # the lag is along the motion, and the still keypoints did not move at all
    assert np.allclose(np.cross(x[-1, 6:9] - y[-1, 6:9], [0.6, 0.8, 0.0]), 0.0, atol=1e-12)
    assert np.array_equal(y[:, :6], x[:, :6])


def test_ramp_slower_than_the_release_speed_lags_the_full_band_more():
    """Below the release speed the deadband stays open: a plain backlash, deadband behind."""
    cfg = FilterConfig()
    v = 0.5 * cfg.release_speed * ARM_M
    t, x = ramp(v, seconds=4.0)
    y = run(x, t, cfg)
    lag = np.linalg.norm(x[-1, 6:9] - y[-1, 6:9])
    assert lag == pytest.approx(one_euro_ramp_lag(v, cfg, ARM_M) + cfg.deadband * ARM_M, rel=1e-6)


def step_response(size, cfg, T=120):
    x = np.tile(POSE, (T, 1))
    x[10:, 6] += size
    return x, run(x, np.arange(T) / FPS, cfg)


def test_a_step_is_followed_to_within_the_band_and_a_step_inside_the_band_is_held():
    cfg = FilterConfig()
    band = cfg.deadband * ARM_M
    x, y = step_response(0.2, cfg)
    assert np.all(np.diff(y[:, 6]) >= 0)  # monotone: no overshoot, no jump back
    assert np.array_equal(y[:, [0, 1, 2, 3, 4, 5, 7, 8]], x[:, [0, 1, 2, 3, 4, 5, 7, 8]])
    # the output settles less than the band short of the new value (the band closed while the
    # filtered value moved fast, and reopened as it slowed down); a plain backlash stops a band short
    assert 0 < x[-1, 6] - y[-1, 6] < 0.5 * band
    # (the noise bands off: the step's third differences lift the jitter estimate, and a still
    # band wider than the full band does not narrow as that estimate falls, so with them a plain
    # backlash may stop farther short; the default release rule closes the band in the step)
    _, y_plain = step_response(0.2, replace(cfg, release_speed=math.inf, noise_band=0.0))
    assert x[-1, 6] - y_plain[-1, 6] == pytest.approx(band, rel=1e-3)
    x, y = step_response(0.5 * band, cfg)
    assert np.array_equal(y, np.tile(POSE, (120, 1)))


def test_a_rotation_at_constant_speed_is_followed_with_a_bounded_lag():
    t = np.arange(90) / FPS
    w = 2.0  # rad/s about z
    x = np.tile(POSE, (90, 1))
    x[:, 9:] = np.stack([np.zeros(90), np.zeros(90), np.sin(w * t / 2), np.cos(w * t / 2)], axis=1)
    y = run(x, t)
    lag = angle_rad(y[-1, 9:], x[-1, 9:])
    cfg = FilterConfig()
    # the one-euro lag w / (2 pi fc) with fc >= min_cutoff + beta_rot * w, plus at most the band
    assert 0 < lag <= w / (2 * math.pi * (cfg.min_cutoff_hz + cfg.beta_rot * w)) + cfg.deadband_rad + 1e-9


# ------------------------------------------------------------------ quaternions


def test_quaternion_sign_flips_are_the_same_rotation():
    """A stream whose quaternions flip sign at random is filtered as the same rotation; the output
    keeps one hemisphere (continuous) and unit norm."""
    rng = np.random.default_rng(4)
    t, x = noisy_still(1, seconds=3.0)
    flipped = x.copy()
    signs = rng.choice([-1.0, 1.0], len(x))
    flipped[:, 9:] *= signs[:, None]
    a, b = run(x, t), run(flipped, t)
    assert np.allclose(a[:, :9], b[:, :9], atol=1e-12)
    assert np.allclose(angle_rad(a[:, 9:], b[:, 9:]), 0.0, atol=1e-6)
    assert np.all((b[1:, 9:] * b[:-1, 9:]).sum(1) > 0)  # sign-continuous
    assert np.allclose(np.linalg.norm(b[:, 9:], axis=1), 1.0, atol=1e-12)


# ------------------------------------------------------------------ state


def test_a_nan_frame_is_returned_as_it_is_and_leaves_the_state_alone():
    t, x = noisy_still(2, seconds=2.0)
    bad = x.copy()
    bad[20, 4] = np.nan
    bad[31, :] = np.inf
    y = run(bad, t)
    assert np.isnan(y[20, 4]) and np.array_equal(y[20, :4], bad[20, :4]) and np.isinf(y[31]).all()
    keep = np.setdiff1d(np.arange(len(x)), [20, 31])
    assert np.array_equal(y[keep], run(x[keep], t[keep]))  # as if those frames had never come


def test_a_long_gap_or_a_clock_going_back_restarts_the_filter():
    cfg = FilterConfig()
    f = TargetFilter(cfg, ARM_M)
    for k in range(10):
        f(POSE, k / FPS)
    moved = POSE.copy()
    moved[6] += 0.3
    assert np.array_equal(f(moved, 9 / FPS + cfg.reset_after_s + 0.01), moved)  # after the gap: passes
    f(POSE, 2.0)
    assert np.array_equal(f(moved, 1.0), moved)  # the clock went back: a new stream


def test_a_repeated_stamp_returns_the_last_output_and_reset_forgets():
    f = TargetFilter(FilterConfig(), ARM_M)
    f(POSE, 0.0)
    moved = POSE.copy()
    moved[6] += 0.3
    y1 = f(moved, 1 / FPS)
    assert np.array_equal(f(moved + 1.0, 1 / FPS), y1)
    f.reset()
    assert np.array_equal(f(moved, 2 / FPS), moved)


def test_frames_without_time_are_default_dt_apart():
    t, x = noisy_still(3, seconds=2.0)
    cfg = FilterConfig(default_dt_s=1 / FPS)
    assert np.allclose(run(x, None, cfg), run(x, t, cfg), atol=1e-12)


def test_filter_frames_is_the_stream_filter_frame_by_frame():
    t, x = noisy_still(5, seconds=4.0)
    x[40:45] = np.nan  # a hole shorter than reset_after_s
    t = t.copy()
    t[80:] += 1.0  # and a gap that restarts the filter
    y = filter_frames(x, t, FilterConfig(), ARM_M)
    assert np.array_equal(y, run(x, t), equal_nan=True) and np.isnan(y[40:45]).all()
    assert np.array_equal(y[80], x[80])
    with pytest.raises(ValueError, match=r"shape \(T, 13\)"):
        filter_frames(x[:, :12], t, FilterConfig(), ARM_M)
    with pytest.raises(ValueError, match="t_s must have shape"):
        filter_frames(x, t[:-1], FilterConfig(), ARM_M)


def test_rotating_and_moving_the_input_rotates_and_moves_the_output():
    """One cutoff and one band per keypoint, from its 3-D speed and distance: the filter does not
    depend on the frame the targets are written in."""
    t, x = noisy_still(6, seconds=3.0)
    x[:, 6:9] += 0.4 * np.sin(2 * t)[:, None] * [1.0, 0.5, -0.2]  # and some motion
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([0.3, -1.0, 2.0])
    xr = x.copy()
    for sl in (slice(0, 3), slice(3, 6), slice(6, 9)):
        xr[:, sl] = x[:, sl] @ R.T + shift
    a, b = run(x, t), run(xr, t)
    for sl in (slice(0, 3), slice(3, 6), slice(6, 9)):
        assert np.allclose(a[:, sl] @ R.T + shift, b[:, sl], atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 40),
    scale=st.floats(1e-3, 2.0),
    dt=st.floats(1e-3, 0.2),
)
def test_the_output_stays_among_the_inputs(seed, n, scale, dt):
    """Filter and deadband both move each keypoint from its last value towards the new input: the
    output keypoints stay in the inputs' bounding box, the quaternion stays unit."""
    rng = np.random.default_rng(seed)
    x = np.empty((n, 13))
    x[:, :9] = rng.normal(0.0, scale, (n, 9))
    x[:, 9:] = unit_quats(rng, n, 2.0)
    y = run(x, np.arange(n) * dt)
    assert np.isfinite(y).all()
    lo, hi = x[:, :9].min(0), x[:, :9].max(0)
    tol = 1e-12 * (1 + np.abs(x[:, :9]).max())
    assert np.all(y[:, :9] >= lo - tol) and np.all(y[:, :9] <= hi + tol)
    assert np.allclose(np.linalg.norm(y[:, 9:], axis=1), 1.0, atol=1e-12)


# ------------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    "name,bad",
    [("min_cutoff_hz", 0.0), ("beta", -1.0), ("d_cutoff_hz", math.inf), ("deadband", 1.0), ("release_speed", 0.0),
     ("beta_rot", math.nan), ("deadband_rad", 4.0), ("release_speed_radps", -2.0), ("default_dt_s", 0.0),
     ("reset_after_s", -1.0), ("deadband", True), ("beta", "4"), ("noise_band", -1.0), ("noise_band_rot", math.nan), ("noise_release", math.inf),
     ("noise_rise_s", 0.0), ("noise_fall_s", -0.1)],
)
def test_config_errors_name_the_field_and_its_range(name, bad):
    with pytest.raises(ValueError, match=rf"FilterConfig\.{name} must be a number"):
        FilterConfig(**{name: bad})


def test_config_accepts_the_edges_of_its_ranges():
    FilterConfig(deadband=0.0, deadband_rad=0.0, beta=0.0, beta_rot=0.0, release_speed=math.inf,
                 release_speed_radps=math.inf, reset_after_s=math.inf)
    assert {f.name for f in fields(FilterConfig)} >= {"min_cutoff_hz", "beta", "d_cutoff_hz", "deadband"}
    with pytest.raises(ValueError, match="arm_m"):
        TargetFilter(FilterConfig(), 0.0)
    with pytest.raises(ValueError, match=r"shape \(13,\)"):
        TargetFilter(FilterConfig(), ARM_M)(POSE[:12], 0.0)


def test_a_plain_backlash_with_release_speed_inf():
    """release_speed inf: the band never closes, the output lags the full band on any ramp."""
    cfg = FilterConfig(release_speed=math.inf)
    t, x = ramp(2.0)
    y = run(x, t, cfg)
    lag = np.linalg.norm(x[-1, 6:9] - y[-1, 6:9])
    assert lag == pytest.approx(one_euro_ramp_lag(2.0, cfg, ARM_M) + cfg.deadband * ARM_M, rel=1e-6)


# ------------------------------------------------------------------ offline wiring


def human_still_arm(seed, seconds=10.0, noise_m=0.01, noise_rad=0.05):
    """A human arm (metres, robot axes: upper arm hanging, forearm forward) with 1 cm noise on
    every keypoint coordinate, and the hand orientation with noise_rad per axis."""
    rng = np.random.default_rng(seed)
    T = int(seconds * FPS)
    s = np.array([0.0, -0.2, 1.4])
    e = s + [0.03, 0.0, -0.27]
    h = e + [0.24, 0.0, -0.05]
    p = np.stack([s, e, h])[None] + rng.normal(0.0, noise_m, (T, 3, 3))
    q = unit_quats(rng, T, noise_rad)
    return np.arange(T) / FPS, HumanFrames.from_arrays(p[:, 0], p[:, 1], p[:, 2], q)


def test_prepare_targets_filters_the_valid_frames_on_the_clip_clock(rx200):
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets

    t, fr = human_still_arm(0, seconds=4.0)
    p = fr.p_hand_m.clone()
    p[50] = math.nan
    fr = fr.with_positions(fr.p_shoulder_m, fr.p_elbow_m, p)
    raw, valid = prepare_targets(rx200, fr, RetargetConfig(filter=None), t)
    tg, valid2 = prepare_targets(rx200, fr, RetargetConfig(), t)
    assert np.array_equal(valid, valid2) and not valid[50] and valid.sum() == len(t) - 1
    assert torch.isnan(tg.p_hand_m[50]).all() and tg.p_hand_m.dtype == rx200.dtype
    arm = rx200.proportions()
    expect = filter_frames(raw.packed(), t, FilterConfig(), arm.upper_arm_m + arm.forearm_m)
    assert np.array_equal(tg.packed(), expect, equal_nan=True)
    assert path_m(tg.packed()[valid, 6:9]) < 0.02 < 1.0 < path_m(raw.packed()[valid, 6:9])


def test_a_still_noisy_arm_gives_a_still_gripper(rx200):
    """The issue's target: keypoints with 1 cm noise around a fixed pose, the default `ocra retarget`
    (sequence mode): the gripper travels at most 2 cm in 10 s (unfiltered: metres)."""
    from ocra_torch.offline.retarget import RetargetConfig, retarget_clip
    from ocra_torch.robots import load_robot

    _, rcfg = load_robot("rx200")
    t, fr = human_still_arm(1)
    r = retarget_clip(rx200, t, fr, rcfg.loss, RetargetConfig())
    assert r.trajectory.valid.all()
    with torch.no_grad():
        ee = rx200.fk(torch.as_tensor(r.trajectory.q_rad, dtype=rx200.dtype)).p_root_chain[:, -1].cpu().numpy()
    assert path_m(ee) <= 0.02


def test_the_offline_config_reads_the_filter_from_yaml(tmp_path):
    from ocra_torch.offline.runner import load_offline_config

    p = tmp_path / "c.yaml"
    p.write_text("retarget:\n  filter:\n    deadband: 0.05\n    beta: 3\n")
    cfg = load_offline_config(p)
    assert cfg.retarget.filter == replace(FilterConfig(), deadband=0.05, beta=3.0)
    p.write_text("retarget:\n  filter: null\n")
    assert load_offline_config(p).retarget.filter is None
    p.write_text("retarget:\n  filter:\n    deadband: 2.0\n")
    with pytest.raises(ValueError, match=r"FilterConfig\.deadband must be a number in \[0, 1\)"):
        load_offline_config(p)
    assert load_offline_config(None).retarget.filter == FilterConfig()


# ------------------------------------------------------------------ command line


def test_retarget_flags_set_the_filter(capsys):
    from ocra_torch.app.cli import _filter_args, build_parser, main
    from ocra_torch.offline.retarget import RetargetConfig

    parse = lambda *a: build_parser().parse_args(["retarget", "clip.bvh", "--out", "o", *a])  # noqa: E731
    r = RetargetConfig()
    assert _filter_args(r, parse()).filter == FilterConfig()
    assert _filter_args(r, parse("--no-filter")).filter is None
    tuned = _filter_args(r, parse("--deadband", "0.05", "--filter-beta", "3", "--filter-min-cutoff", "1.5")).filter
    assert tuned == replace(FilterConfig(), deadband=0.05, beta=3.0, min_cutoff_hz=1.5)
    # a config file's `filter: null` with a filter flag: the filter on, with that setting
    assert _filter_args(replace(r, filter=None), parse("--deadband", "0.02")).filter == replace(FilterConfig(), deadband=0.02)
    assert main(["retarget", "clip.bvh", "--out", "o", "--no-filter", "--deadband", "0.05"]) == 2
    assert "--no-filter turns the input filter off; it cannot take --deadband" in capsys.readouterr().err
    assert main(["retarget", "clip.bvh", "--out", "o", "--deadband", "1.5"]) == 2
    assert "FilterConfig.deadband must be a number in [0, 1)" in capsys.readouterr().err


# ------------------------------------------------------------------ measured on the shared clips


@pytest.fixture(scope="module")
def shared_clips(shared_dir):
    from ocra_torch.offline.inputs import load_clip

    paths = sorted((shared_dir / "motion").glob("*.bvh"))
    if not paths:
        pytest.skip(f"no BVH clips in {shared_dir / 'motion'}")
    return [(p.stem.split("_")[1], load_clip(p)) for p in paths]


BUILT_INS = ("rx200", "panda", "ur5", "so101")


def test_lag_on_the_shared_clips(shared_clips):
    """What the default filter costs on clean mocap: the filtered target against the raw one,
    per built-in robot, over the valid frames of every shared clip (the table of docs/offline.md,
    "Input filtering"; printed with -s). Hand and elbow in mm; fast: the raw hand above 1 m/s."""
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets
    from ocra_torch.robots import load_robot

    rms = lambda a: float(np.sqrt(np.mean(a**2)))  # noqa: E731
    print(f"\n{'robot':6s} {'L m':>5s} {'hand rms':>8s} {'p95':>5s} {'fast rms':>8s} {'elbow rms':>9s} {'orient rms':>10s} {'median':>6s}")
    for name in BUILT_INS:
        model = load_robot(name)[0]
        arm = model.proportions()
        L = arm.upper_arm_m + arm.forearm_m
        hand, fast, elbow, orient = [], [], [], []
        for _, c in shared_clips:
            raw, v = prepare_targets(model, c.frames, RetargetConfig(filter=None), c.t_s)
            flt, _ = prepare_targets(model, c.frames, RetargetConfig(), c.t_s)
            x, y = raw.packed()[v], flt.packed()[v]
            dh = np.linalg.norm(y[:, 6:9] - x[:, 6:9], axis=1)
            speed = np.r_[0.0, np.linalg.norm(np.diff(x[:, 6:9], axis=0), axis=1) / np.diff(c.t_s[v])]
            hand.append(dh)
            fast.append(dh[speed > 1.0])
            elbow.append(np.linalg.norm(y[:, 3:6] - x[:, 3:6], axis=1))
            orient.append(np.degrees(angle_rad(y[:, 9:], x[:, 9:])))
        h, f, e, o = map(np.concatenate, (hand, fast, elbow, orient))
        print(f"{name:6s} {L:5.3f} {1e3 * rms(h):8.1f} {1e3 * np.percentile(h, 95):5.0f} {1e3 * rms(f):8.1f} "
              f"{1e3 * rms(e):9.1f} {rms(o):10.1f} {np.median(o):6.1f}")
        # measured 0.036-0.049 L (hand) and 5.7 deg rms / 3.0 deg median (orientation) on these clips
        assert rms(h) < 0.06 * L and rms(e) < 0.06 * L and np.percentile(h, 95) < 1.2 * FilterConfig().deadband * L
        assert rms(o) < 8.0 and np.median(o) < 4.0
    # clean mocap: the jitter estimates (from fast motion; third differences) stay small, so the
    # default filter is nearly the one without them: its keypoints within 1 % of the arm length
    # and its orientation within 1 degree on 95 % of the frames (measured 0.53-0.89 % and 0.66 deg;
    # the rest: the first frames of a clip that starts moving, before the estimate, and the punch)
    fixed = FilterConfig(noise_band=0.0, noise_band_rot=0.0, noise_release=0.0, noise_speed=0.0)
    model = load_robot("rx200")[0]
    L = model.proportions().arm_m
    d_key, d_rot = [], []
    for _, c in shared_clips:
        a, v = prepare_targets(model, c.frames, RetargetConfig(), c.t_s)
        b, _ = prepare_targets(model, c.frames, RetargetConfig(filter=fixed), c.t_s)
        a, b = a.packed()[v], b.packed()[v]
        d_key.append(np.linalg.norm((a[:, :9] - b[:, :9]).reshape(-1, 3, 3), axis=2).max(axis=1))
        d_rot.append(np.degrees(angle_rad(a[:, 9:], b[:, 9:])))
    assert np.percentile(np.concatenate(d_key), 95) < 0.01 * L
    assert np.percentile(np.concatenate(d_rot), 95) < 1.0


@pytest.mark.parametrize("name", BUILT_INS)
def test_a_still_noisy_arm_gives_a_still_target_on_every_robot(name):
    """The normalised targets of the noisy still arm (three seeds) hold still on every built-in
    robot: the position settings scale with the robot's arm length, as the normalised jitter does."""
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets
    from ocra_torch.robots import load_robot

    model = load_robot(name)[0]
    for seed in range(3):
        t, fr = human_still_arm(seed)
        raw, _ = prepare_targets(model, fr, RetargetConfig(filter=None), t)
        tg, _ = prepare_targets(model, fr, RetargetConfig(), t)
        x, y = raw.packed(), tg.packed()
        assert path_m(x[:, 6:9]) > 5.0  # the raw target jitters by metres
        assert path_m(y[:, 6:9]) <= 0.02 and path_m(y[:, 3:6]) <= 0.02
