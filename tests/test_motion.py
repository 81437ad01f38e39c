"""Tests for ocra_torch.targets.motion (procedural demo arm motion)."""

import math

import numpy as np
import pytest

from ocra_torch.targets.motion import ArmMotion, demo_arm_motion
from ocra_torch.model.rotations import matrix_to_quat_xyzw_np as rotmat_to_quat_xyzw
from ocra_torch.model.rotations import quat_xyzw_to_matrix_np as quat_xyzw_to_rotmat

M = np.diag([1.0, -1.0, 1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v (3,) by quaternions q (T, 4) (x, y, z, w) -> (T, 3).

    Independent of the module: v' = v + 2 w (u x v) + 2 u x (u x v).
    """
    u = q[:, :3]
    w = q[:, 3:4]
    v = np.broadcast_to(v, u.shape)
    uv = np.cross(u, v)
    return v + 2.0 * w * uv + 2.0 * np.cross(u, uv)


@pytest.fixture(scope="module")
def right() -> ArmMotion:
    return demo_arm_motion()


@pytest.fixture(scope="module")
def left() -> ArmMotion:
    return demo_arm_motion(side="left")


LENGTH_CASES = [
    dict(),
    dict(upper_arm_m=0.25, forearm_m=0.22),
    dict(upper_arm_m=0.2, forearm_m=0.35),
    dict(upper_arm_m=0.34, forearm_m=0.29, side="left"),
    dict(fps=120.0, duration_s=5.0),
]


# --------------------------------------------------------------------------
# structure
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fps,duration", [(30.0, 8.0), (60.0, 8.0), (25.0, 3.3), (100.0, 12.345), (1.0, 2.4)]
)
def test_shapes_and_time(fps, duration):
    m = demo_arm_motion(fps=fps, duration_s=duration)
    T = round(duration * fps)
    assert m.t_s.shape == (T,)
    assert m.p_shoulder_m.shape == (T, 3)
    assert m.p_elbow_m.shape == (T, 3)
    assert m.p_hand_m.shape == (T, 3)
    assert m.quat_hand_xyzw.shape == (T, 4)
    assert m.phase.shape == (T,)
    assert m.fps == fps
    np.testing.assert_allclose(m.t_s, np.arange(T) / fps, rtol=0, atol=1e-12)
    for arr in (m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw):
        assert np.all(np.isfinite(arr))


def test_shoulder_fixed_at_expected_place(right, left):
    np.testing.assert_allclose(right.p_shoulder_m, [[0.0, -0.19, 1.42]] * len(right.t_s), atol=1e-12)
    np.testing.assert_allclose(left.p_shoulder_m, [[0.0, 0.19, 1.42]] * len(left.t_s), atol=1e-12)
    assert right.side == "right" and left.side == "left"


# --------------------------------------------------------------------------
# kinematics
# --------------------------------------------------------------------------


@pytest.mark.parametrize("kw", LENGTH_CASES)
def test_segment_lengths_exact(kw):
    m = demo_arm_motion(**kw)
    L1 = kw.get("upper_arm_m", 0.30)
    L2 = kw.get("forearm_m", 0.26)
    up = np.linalg.norm(m.p_elbow_m - m.p_shoulder_m, axis=1)
    fo = np.linalg.norm(m.p_hand_m - m.p_elbow_m, axis=1)
    assert np.max(np.abs(up - L1)) < 1e-9
    assert np.max(np.abs(fo - L2)) < 1e-9
    reach = np.linalg.norm(m.p_hand_m - m.p_shoulder_m, axis=1)
    assert np.all(reach <= 0.98 * (L1 + L2) + 1e-12)


def test_elbow_swivel_points_down_or_outward(right):
    s, e, h = right.p_shoulder_m, right.p_elbow_m, right.p_hand_m
    axis = (h - s) / np.linalg.norm(h - s, axis=1, keepdims=True)
    off = (e - s) - np.sum((e - s) * axis, axis=1, keepdims=True) * axis
    # The elbow's offset from the shoulder-wrist line is below it (z < 0) and
    # never points medially-up: positive along (0, -1, -1) (down / right).
    assert np.all(off[:, 2] < 0.0)
    assert np.all(off @ np.array([0.0, -1.0, -1.0]) > 0.0)
    # Elbow never rises above the shoulder by more than a couple of cm.
    assert np.all(e[:, 2] < s[:, 2] + 0.02)


def test_hand_speed_bounded_and_continuous(right):
    step = np.linalg.norm(np.diff(right.p_hand_m, axis=0), axis=1)
    speed = step * right.fps
    assert np.max(step) < 0.1
    assert np.max(speed) < 3.0
    # Elbow too.
    e_step = np.linalg.norm(np.diff(right.p_elbow_m, axis=0), axis=1)
    assert np.max(e_step) < 0.1


def test_hand_velocity_is_continuous():
    """C1: at a high frame rate consecutive velocities differ only a little.

    A velocity discontinuity of size dv would show as a jump of dv no matter
    the frame rate; a C1 trajectory's jump shrinks like 1/fps.
    """
    jumps = []
    for fps in (240.0, 960.0):
        m = demo_arm_motion(fps=fps)
        v = np.diff(m.p_hand_m, axis=0) * fps
        jumps.append(np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)))
    assert jumps[0] < 0.15
    assert jumps[1] < 0.5 * jumps[0]


def test_phases_in_order(right):
    labels = set(right.phase.tolist())
    assert labels <= {"reach", "wave", "circle", "blend"}
    runs = [p for i, p in enumerate(right.phase) if i == 0 or p != right.phase[i - 1]]
    assert [p for p in runs if p != "blend"] == ["reach", "wave", "circle"]
    assert right.phase[0] == "reach" and right.phase[-1] == "circle"
    for name in ("reach", "wave", "circle"):
        dur = np.count_nonzero(right.phase == name) / right.fps
        assert 1.8 <= dur <= 3.0, (name, dur)


def test_reach_nearly_extends_from_a_ready_pose(right):
    L = 0.30 + 0.26
    d = np.linalg.norm(right.p_hand_m - right.p_shoulder_m, axis=1)
    in_reach = right.phase == "reach"
    k = np.argmax(np.where(in_reach, d, -np.inf))
    assert d[k] >= L - 0.1
    # The far point is forward of the shoulder.
    assert right.p_hand_m[k, 0] - right.p_shoulder_m[k, 0] > 0.4
    # Starts and ends in the teleoperator's ready pose: elbow bent, hand in front of
    # and a little below the shoulder, and the reach goes up from there.
    first = np.flatnonzero(in_reach)[[0, -1]]
    for i in first:
        rel = right.p_hand_m[i] - right.p_shoulder_m[i]
        assert rel[0] > 0.3 and -0.2 < rel[2] < 0.0 and abs(rel[1]) < 0.1
        assert d[i] < 0.8 * L  # bent, not extended
    assert right.p_hand_m[k, 2] > right.p_shoulder_m[k, 2]


def test_wave_oscillates_in_y(right):
    w = right.phase == "wave"
    h = right.p_hand_m[w]
    e = right.p_elbow_m[w]
    s = right.p_shoulder_m[w]
    vy = np.diff(h[:, 1])
    signs = np.sign(vy[np.abs(vy) > 1e-9])
    changes = np.count_nonzero(np.diff(signs) != 0)
    duration = np.count_nonzero(w) / right.fps
    expected = 2 * 1.5 * duration  # two turning points per cycle at 1.5 Hz
    assert abs(changes - expected) <= 2, (changes, expected)
    assert np.ptp(h[:, 1]) > 0.1  # a visible wave
    # Upper arm raised to the side, forearm up, hand above the elbow.
    assert np.all(e[:, 1] < s[:, 1] - 0.2)  # elbow out to the right
    assert np.all(h[:, 2] > e[:, 2] + 0.15)  # forearm up


def test_circle_radius_and_plane(right):
    c = right.phase == "circle"
    h = right.p_hand_m[c]
    s = right.p_shoulder_m[c]
    # Vertical plane in front of the shoulder: x is (almost) constant.
    assert np.ptp(h[:, 0]) < 0.02
    assert np.all(h[:, 0] - s[:, 0] > 0.25)
    yz = h[:, 1:]
    centre = 0.5 * (yz.max(axis=0) + yz.min(axis=0))
    r = np.linalg.norm(yz - centre, axis=1)
    assert np.allclose(r, 0.12, atol=0.01)


# --------------------------------------------------------------------------
# orientation
# --------------------------------------------------------------------------


@pytest.mark.parametrize("kw", LENGTH_CASES)
def test_quaternions_unit_and_sign_continuous(kw):
    q = demo_arm_motion(**kw).quat_hand_xyzw
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) < 1e-12
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0.0)
    # Smooth too: consecutive frames are close.
    assert np.min(np.sum(q[1:] * q[:-1], axis=1)) > 0.95


def test_sign_continuity_helper_flips_hemisphere_jumps():
    from ocra_torch.targets.motion import _make_sign_continuous

    ang = np.linspace(0.0, 4.0 * np.pi, 200)  # two full turns about z
    q = np.stack([0 * ang, 0 * ang, np.sin(ang / 2), np.cos(ang / 2)], axis=1)
    q[::3] *= -1.0  # scatter sign flips
    out = _make_sign_continuous(q)
    assert np.all(np.sum(out[1:] * out[:-1], axis=1) > 0.0)
    np.testing.assert_allclose(np.abs(np.sum(out * q, axis=1)), 1.0, atol=1e-15)


@pytest.mark.parametrize("side", ["right", "left"])
def test_quaternion_x_axis_is_forearm(side):
    m = demo_arm_motion(side=side)
    fore = m.p_hand_m - m.p_elbow_m
    fore /= np.linalg.norm(fore, axis=1, keepdims=True)
    x_axis = quat_rotate(m.quat_hand_xyzw, np.array([1.0, 0.0, 0.0]))
    assert np.max(np.abs(x_axis - fore)) < 1e-9


def test_hand_frame_is_anatomical(right):
    q = right.quat_hand_xyzw
    y_axis = quat_rotate(q, np.array([0.0, 1.0, 0.0]))
    z_axis = quat_rotate(q, np.array([0.0, 0.0, 1.0]))
    # Frame axes orthonormal and right-handed via the quaternion.
    x_axis = quat_rotate(q, np.array([1.0, 0.0, 0.0]))
    assert np.allclose(np.cross(x_axis, y_axis), z_axis, atol=1e-12)
    # At the peak of the reach the palm faces down (back of hand up).
    d = np.linalg.norm(right.p_hand_m - right.p_shoulder_m, axis=1)
    k = np.argmax(np.where(right.phase == "reach", d, -np.inf))
    assert z_axis[k, 2] > 0.5
    # While waving, the palm faces forward (back of the hand faces backward).
    w = right.phase == "wave"
    assert np.all(z_axis[w, 0] < -0.5)


def test_wave_has_pronation_supination(right):
    """The hand rolls about the forearm during the wave, smoothly."""
    w = np.flatnonzero(right.phase == "wave")
    R = quat_xyzw_to_rotmat(right.quat_hand_xyzw[w])
    s, e, h = right.p_shoulder_m[w], right.p_elbow_m[w], right.p_hand_m[w]
    n = np.cross(e - s, h - e)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = R[:, :, 0]
    b = np.cross(n, x)
    y = R[:, :, 1]
    roll = np.arctan2(-np.sum(y * n, axis=1), np.sum(y * b, axis=1))
    assert np.ptp(roll) > 0.4
    assert np.max(np.abs(np.diff(roll))) < 0.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotmat_quat_roundtrip_all_branches(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # Include near-180-degree rotations about each axis (trace ~ -1).
    special = np.array(
        [
            [1, 0, 0, 0],
            [0, 1, 0, 0],
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [1, 1e-9, 0, 1e-9],
            [0.6, 0.8, 0, 1e-12],
            [0, 0.6, 0.8, 0],
        ],
        dtype=float,
    )
    special /= np.linalg.norm(special, axis=1, keepdims=True)
    q = np.vstack([q, special])
    R = quat_xyzw_to_rotmat(q)
    q2 = rotmat_to_quat_xyzw(R)
    assert np.max(np.abs(np.linalg.norm(q2, axis=1) - 1.0)) < 1e-12
    dots = np.abs(np.sum(q * q2, axis=1))
    assert np.all(dots > 1.0 - 1e-12)
    np.testing.assert_allclose(quat_xyzw_to_rotmat(q2), R, atol=1e-12)


# --------------------------------------------------------------------------
# mirroring
# --------------------------------------------------------------------------


def test_left_mirrors_right_exactly(right, left):
    np.testing.assert_array_equal(left.t_s, right.t_s)
    np.testing.assert_array_equal(left.phase, right.phase)
    for a, b in (
        (left.p_shoulder_m, right.p_shoulder_m),
        (left.p_elbow_m, right.p_elbow_m),
        (left.p_hand_m, right.p_hand_m),
    ):
        np.testing.assert_allclose(a, b @ M, rtol=0, atol=1e-15)
    Rl = quat_xyzw_to_rotmat(left.quat_hand_xyzw)
    Rr = quat_xyzw_to_rotmat(right.quat_hand_xyzw)
    np.testing.assert_allclose(Rl, M @ Rr @ M, rtol=0, atol=1e-12)
    assert np.allclose(np.linalg.det(Rl), 1.0, atol=1e-12)
    # In quaternion terms, M R M <-> (-x, y, -z, w) up to one global sign.
    qm = right.quat_hand_xyzw * np.array([-1.0, 1.0, -1.0, 1.0])
    dots = np.sum(qm * left.quat_hand_xyzw, axis=1)
    assert np.allclose(np.abs(dots), 1.0, atol=1e-12)
    assert np.all(np.sign(dots) == np.sign(dots[0]))


def test_left_shoulder_and_elbow_on_left(left):
    assert np.all(left.p_shoulder_m[:, 1] > 0.0)
    w = left.phase == "wave"
    assert np.all(left.p_elbow_m[w, 1] > left.p_shoulder_m[w, 1] + 0.2)


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(fps=0.0), "fps"),
        (dict(fps=-30.0), "fps"),
        (dict(fps=math.nan), "fps"),
        (dict(fps=math.inf), "fps"),
        (dict(fps="30"), "fps"),
        (dict(duration_s=0.0), "duration_s"),
        (dict(duration_s=-1.0), "duration_s"),
        (dict(duration_s=0.01, fps=30.0), "frames"),
        (dict(side="middle"), "side"),
        (dict(side="Right"), "side"),
        (dict(side=None), "side"),
        (dict(upper_arm_m=0.0), "upper_arm_m"),
        (dict(upper_arm_m=-0.3), "upper_arm_m"),
        (dict(forearm_m=0.0), "forearm_m"),
        (dict(forearm_m=-0.26), "forearm_m"),
        (dict(forearm_m=True), "forearm_m"),
    ],
)
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        demo_arm_motion(**kw)


def test_frozen_and_read_only(right):
    with pytest.raises(Exception):
        right.side = "left"  # type: ignore[misc]
    with pytest.raises(ValueError):
        right.p_hand_m[0, 0] = 1.0
