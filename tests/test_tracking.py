"""The tracker's logic on synthetic landmarks: axes, hand frame, pinch, calibration, depth,
the per-frame pipeline and track_video's bookkeeping (no MediaPipe, no camera)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ocra_torch.model.rotations import quat_xyzw_to_matrix_np
from ocra_torch.tracking.axes import R_ROBOT_MP, forearm_frame, hand_frame, mp_to_robot, rotation_to_quat_xyzw
from ocra_torch.tracking.calibration import CALIBRATION, TRACKING, CalibrationConfig, TPoseCalibrator, is_t_pose
from ocra_torch.tracking.depth import CameraIntrinsics, DepthConfig, back_project, depth_correct_arm, sample_depth_m
from ocra_torch.tracking.landmarks import Detection, HandObservation, PoseObservation, match_hand
from ocra_torch.tracking.pinch import PinchConfig, PinchDetector, pinch_ratio
from ocra_torch.tracking.tracker import ArmTracker, TrackerConfig


def rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


# ---------------------------------------------------------------------- axes and hand frame
def test_axis_change_is_a_rotation_with_the_spec_mapping():
    assert np.allclose(R_ROBOT_MP @ R_ROBOT_MP.T, np.eye(3)) and np.linalg.det(R_ROBOT_MP) == pytest.approx(1.0)
    x, y, z = 0.1, -0.2, 0.3
    assert np.allclose(mp_to_robot([x, y, z]), [-z, x, -y])  # x_r = -z, y_r = x, z_r = -y
    # a point towards the camera (smaller z) is forward; image-up (negative y) is up
    assert mp_to_robot([0, 0, -1])[0] == 1 and mp_to_robot([0, -1, 0])[2] == 1


def _hand_points(R: np.ndarray, side: str = "right"):
    """Wrist, index MCP, pinky MCP of a hand whose frame is R (robot axes)."""
    w = np.array([0.3, -0.2, 1.1])
    lateral = 1.0 if side == "right" else -1.0  # index towards +y_hand for a right hand
    index = w + R @ np.array([0.09, 0.02 * lateral, 0.0])
    pinky = w + R @ np.array([0.08, -0.05 * lateral, 0.0])
    return w, index, pinky


@pytest.mark.parametrize("R", [np.eye(3), rot("z", 0.7), rot("x", 2.5) @ rot("y", -1.1), rot("y", math.pi)])
def test_hand_frame_recovers_known_rotations(R):
    w, i, p = _hand_points(R)
    H = hand_frame(w, i, p)
    # x points at the index knuckle; z is normal to the palm plane, y completes it
    x_expected = (i - w) / np.linalg.norm(i - w)
    assert np.allclose(H[:, 0], x_expected)
    assert np.allclose(H @ H.T, np.eye(3), atol=1e-12) and np.linalg.det(H) == pytest.approx(1.0)
    # with a palm-plane hand, the frame is R up to the rotation about z that aligns x with the index
    a = math.atan2(0.02, 0.09)
    assert np.allclose(H, R @ rot("z", a), atol=1e-12)


def test_hand_frame_left_is_the_mirror_image():
    M = np.diag([1.0, -1.0, 1.0])
    R = rot("z", 0.4) @ rot("x", 0.3)
    w, i, p = _hand_points(R)
    right = hand_frame(w, i, p, "right")
    left = hand_frame(w @ M, i @ M, p @ M, "left")
    assert np.allclose(left, M @ right @ M)


def test_quaternion_every_trace_case_and_sign_continuity():
    for R in (np.eye(3), rot("x", math.pi), rot("y", math.pi), rot("z", math.pi), rot("x", 3.0) @ rot("z", 2.9)):
        q = rotation_to_quat_xyzw(R)
        assert np.allclose(quat_xyzw_to_matrix_np(q), R, atol=1e-12)
    q0 = rotation_to_quat_xyzw(rot("z", 0.3))
    q1 = rotation_to_quat_xyzw(rot("z", 0.31), previous_xyzw=-q0)
    assert float(q1 @ -q0) > 0


def test_forearm_frame():
    s, e, h = np.zeros(3), np.array([0.0, 0.0, -0.3]), np.array([0.25, 0.0, -0.3])
    F = forearm_frame(s, e, h)
    assert np.allclose(F[:, 0], [1, 0, 0])
    assert np.allclose(F[:, 2], np.cross(e - s, h - e) / np.linalg.norm(np.cross(e - s, h - e)))
    assert np.isnan(forearm_frame(s, e, 2 * e)).any()  # a straight arm has no flexion plane


# ---------------------------------------------------------------------- pinch
def _ratio_hand(ratio: float):
    wrist, index_mcp = np.zeros(3), np.array([0.1, 0.0, 0.0])
    index_tip = np.array([0.18, 0.0, 0.0])
    thumb_tip = index_tip + np.array([0.0, ratio * 0.1, 0.0])
    return thumb_tip, index_tip, wrist, index_mcp


def test_pinch_ratio():
    assert pinch_ratio(*_ratio_hand(0.55)) == pytest.approx(0.55)
    assert math.isnan(pinch_ratio(np.ones(3), np.ones(3), np.zeros(3), np.zeros(3)))


def test_pinch_hysteresis_without_debounce():
    d = PinchDetector(PinchConfig(vote_frames=1))
    seq = [0.8, 0.5, 0.39, 0.5, 0.69, 0.71, 0.6, 0.3]
    assert [d.update(r) for r in seq] == [True, True, False, False, False, True, True, False]


def test_pinch_majority_vote_debounces_a_flicker():
    d = PinchDetector(PinchConfig(vote_frames=5))
    out = [d.update(r) for r in [0.9, 0.9, 0.9, 0.2, 0.9, 0.9]]  # one closed frame: no change
    assert out == [True] * 6
    out = [d.update(0.2) for _ in range(4)]  # closed for real: changes once the majority is closed
    assert out == [True, False, False, False]  # votes T,F,T,T,F then F,T,T,F,F


def test_pinch_keeps_state_without_a_hand():
    d = PinchDetector(PinchConfig(vote_frames=1))
    d.update(0.1)
    assert d.update(None) is False and d.update(math.nan) is False


def test_pinch_config_errors():
    with pytest.raises(ValueError, match="close_below < open_above"):
        PinchConfig(close_below=0.7, open_above=0.4)


# ---------------------------------------------------------------------- calibration
def make_pose(t_pose: bool = True, lengths=(0.28, 0.25), vis: float = 0.9) -> PoseObservation:
    """A synthetic body (MediaPipe world axes: x image right, y down, z away) with both arms."""
    p = np.zeros((33, 3))
    uv = np.zeros((33, 2))
    up, fore = lengths
    for side, s_id, e_id, w_id, sign in (("right", 12, 14, 16, -1.0), ("left", 11, 13, 15, 1.0)):
        s = np.array([sign * 0.18, -0.45, 0.0])
        if t_pose:
            e = s + np.array([sign * up, 0.0, 0.0])
            w = e + np.array([sign * fore, 0.0, 0.0])
        else:  # arm hanging down
            e = s + np.array([0.0, up, 0.0])
            w = e + np.array([0.0, fore, 0.0])
        p[s_id], p[e_id], p[w_id] = s, e, w
        for i in (s_id, e_id, w_id):
            uv[i] = 320 + 400 * p[i, 0], 240 + 400 * p[i, 1]
    return PoseObservation(p, uv, np.full(33, vis))


def test_t_pose_criteria():
    cfg = CalibrationConfig()
    assert is_t_pose(make_pose(True), cfg)
    assert not is_t_pose(make_pose(False), cfg)
    assert not is_t_pose(make_pose(True, vis=0.55), cfg)  # elbow visibility must exceed 0.6
    p = make_pose(True)
    raised = p.p_world_mp_m.copy()
    raised[14, 1] -= 0.09  # right elbow 9 cm above the shoulder
    assert not is_t_pose(PoseObservation(raised, p.uv_px, p.visibility), cfg)


def test_calibration_needs_consecutive_t_pose_frames_and_records_median_lengths():
    cal = TPoseCalibrator(CalibrationConfig(frames_required=5))
    for _ in range(4):
        assert cal.update(make_pose(True)) == CALIBRATION
    cal.update(make_pose(False))  # broken: start again
    cal.update(None)
    assert cal.progress == 0.0
    lengths = [0.30, 0.28, 0.29, 0.31, 0.27]
    states = [cal.update(make_pose(True, (u, 0.25))) for u in lengths]
    assert states == [CALIBRATION] * 4 + [TRACKING]
    assert cal.lengths.upper_arm_m["right"] == pytest.approx(0.29)
    assert cal.lengths.forearm_m["left"] == pytest.approx(0.25)
    assert cal.update(make_pose(False)) == TRACKING  # tracking stays until restarted
    cal.restart()
    assert cal.state == CALIBRATION and cal.lengths is None


# ---------------------------------------------------------------------- depth
K = CameraIntrinsics(fx=600.0, fy=610.0, cx=320.0, cy=240.0, width=640, height=480)


def test_back_projection_with_known_intrinsics():
    p = back_project(np.array([[320.0, 240.0], [920.0, 240.0], [320.0, 850.0]]), np.array([1.0, 2.0, 0.5]), K)
    assert np.allclose(p, [[0, 0, 1.0], [2.0, 0, 2.0], [0, 0.5, 0.5]])


def _project(p_opt: np.ndarray) -> np.ndarray:
    return np.stack([K.fx * p_opt[:, 0] / p_opt[:, 2] + K.cx, K.fy * p_opt[:, 1] / p_opt[:, 2] + K.cy], axis=1)


def test_depth_sampling_median_and_holes():
    depth = np.zeros((480, 640), np.uint16)
    depth[100:110, 100:110] = 1500
    depth[104, 104] = 9000  # an outlier the median ignores
    z = sample_depth_m(depth, np.array([[104.0, 104.0], [300.0, 300.0], [-5.0, 10.0]]), DepthConfig(window_px=5))
    assert z[0] == pytest.approx(1.5) and np.isnan(z[1]) and np.isnan(z[2])


def test_depth_correction_replaces_the_arm_shape():
    # the true arm in the camera optical frame, about 1.8 m in front of the camera
    arm_opt = np.array([[-0.15, -0.2, 1.8], [-0.30, -0.05, 1.65], [-0.35, 0.1, 1.45]])
    uv = _project(arm_opt)
    depth = np.zeros((480, 640), np.uint16)
    for (u, v), z in zip(uv, arm_opt[:, 2]):
        depth[int(round(v)) - 4 : int(round(v)) + 5, int(round(u)) - 4 : int(round(u)) + 5] = int(round(z * 1000))
    true_robot = arm_opt @ R_ROBOT_MP.T
    # MediaPipe's arm: right image positions, depth differences halved, origin between the hips
    mp_robot = true_robot.copy()
    mp_robot[:, 0] = 0.5 * (true_robot[:, 0] + true_robot[0, 0])
    mp_robot += np.array([0.5, 0.1, 0.4])
    fixed, used = depth_correct_arm(mp_robot, uv, depth, K, DepthConfig(window_px=3))
    assert used
    assert np.allclose(fixed[0], mp_robot[0])  # anchored at MediaPipe's shoulder
    # the shape (segments) is the measured one, to the depth's millimetre rounding
    assert np.allclose(np.diff(fixed, axis=0), np.diff(true_robot, axis=0), atol=3e-3)
    # a hole at the elbow: MediaPipe's arm is kept
    depth2 = depth.copy()
    v, u = int(round(uv[1, 1])), int(round(uv[1, 0]))
    depth2[v - 4 : v + 5, u - 4 : u + 5] = 0
    same, used = depth_correct_arm(mp_robot, uv, depth2, K, DepthConfig(window_px=3))
    assert not used and np.array_equal(same, mp_robot)
    # an implausible measurement (the depth hits the wall behind the wrist): kept too
    depth3 = depth.copy()
    v, u = int(round(uv[2, 1])), int(round(uv[2, 0]))
    depth3[v - 4 : v + 5, u - 4 : u + 5] = 4000
    _, used = depth_correct_arm(mp_robot, uv, depth3, K, DepthConfig(window_px=3))
    assert not used


# ---------------------------------------------------------------------- the per-frame pipeline
def make_hand(pose: PoseObservation, side: str, ratio: float, offset_px: float = 0.0) -> HandObservation:
    """A hand at the pose's wrist: palm down, fingers forward (robot axes), given pinch ratio."""
    R = np.eye(3)
    w, i, p = _hand_points(R, side)
    thumb, index_tip, *_ = _ratio_hand(ratio)
    pts = np.zeros((21, 3))
    pts[0], pts[5], pts[17] = w, i, p
    pts[8] = w + index_tip * np.linalg.norm(i - w) / 0.1
    pts[4] = pts[8] + (thumb - index_tip) * np.linalg.norm(i - w) / 0.1
    p_mp = pts @ R_ROBOT_MP  # robot -> MediaPipe axes (inverse rotation)
    uv = np.tile(pose.uv_px[16 if side == "right" else 15] + offset_px, (21, 1))
    return HandObservation(p_mp, uv)


def test_tracker_observe_arm_hand_and_gripper():
    pose = make_pose(True)
    tr = ArmTracker(TrackerConfig(require_calibration=False, pinch=PinchConfig(vote_frames=1)))
    out = tr.observe(Detection(pose, (make_hand(pose, "left", 0.9), make_hand(pose, "right", 0.1)), (640, 480)), 0.0)
    assert out.tracking and out.hand_found and out.gripper_open is False
    a = out.arm
    assert np.allclose(a.p_elbow_m.numpy(), mp_to_robot(pose.p_world_mp_m[14]))
    # the palm-down, fingers-forward hand: frame = rotation about z aligning x with the index
    R = quat_xyzw_to_matrix_np(a.quat_hand_xyzw.numpy())
    assert np.allclose(R, rot("z", math.atan2(0.02, 0.09)), atol=1e-9)
    # no hand: the forearm frame; pinch state kept
    out = tr.observe(Detection(pose, (), (640, 480)), 0.1)
    assert not out.hand_found and out.gripper_open is False and out.arm is not None
    # a hand far from the wrist is someone else's
    far = make_hand(pose, "right", 0.9, offset_px=400.0)
    out = tr.observe(Detection(pose, (far,), (640, 480)), 0.2)
    assert not out.hand_found


def test_tracker_rejects_invisible_arm_and_waits_for_calibration():
    tr = ArmTracker(TrackerConfig(calibration=CalibrationConfig(frames_required=3)))
    out = tr.observe(Detection(make_pose(False), (), (640, 480)), 0.0)
    assert out.state == CALIBRATION and not out.tracking
    for k in range(3):
        out = tr.observe(Detection(make_pose(True), (), (640, 480)), 0.1 * k)
    assert out.tracking
    out = tr.observe(Detection(make_pose(False, vis=0.3), (), (640, 480)), 1.0)
    assert out.arm is None
    out = tr.observe(Detection(None, (), (640, 480)), 1.1)
    assert out.arm is None and out.tracking


def test_match_hand_by_position_not_label():
    pose = make_pose(True)
    near_right = make_hand(pose, "right", 0.5, offset_px=5.0)
    near_left = make_hand(pose, "left", 0.5, offset_px=5.0)
    det = Detection(pose, (near_left, near_right), (640, 480))
    assert match_hand(det, "right", 50.0) is near_right
    assert match_hand(det, "left", 50.0) is near_left
    assert match_hand(Detection(pose, (near_left,), (640, 480)), "right", 50.0) is None


# ---------------------------------------------------------------------- track_video
class ScriptedEstimator:
    """Returns a T-pose in even frames and nothing in odd ones."""

    def __init__(self) -> None:
        self.calls = 0

    def process(self, rgb, t_s):
        self.calls += 1
        h, w = rgb.shape[:2]
        if (self.calls - 1) % 2:
            return Detection(None, (), (w, h))
        pose = make_pose(True)
        return Detection(pose, (make_hand(pose, "right", 0.9),), (w, h))

    def close(self):
        pass


def test_track_video_bookkeeping(tmp_path):
    cv2 = pytest.importorskip("cv2", reason="OpenCV comes with the camera extra")
    from ocra_torch.tracking import track_video

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for k in range(10):
        writer.write(np.full((48, 64, 3), 10 * k, np.uint8))
    writer.release()
    est = ScriptedEstimator()
    clip = track_video(path, estimator=est)
    assert est.calls == 10 and clip.fps == pytest.approx(20.0)
    assert np.allclose(clip.t_s, np.arange(10) / 20.0)
    assert clip.valid.tolist() == [True, False] * 5
    assert clip.frames.batch_shape == (10,) and clip.frames.side == "right"
    assert np.isnan(clip.frames.p_hand_m[1].numpy()).all() and not np.isnan(clip.frames.p_hand_m[0].numpy()).any()
    assert clip.gripper_open.all()
    # not normalised: metres as MediaPipe gave them (upper arm 0.28 m)
    upper = (clip.frames.p_elbow_m[0] - clip.frames.p_shoulder_m[0]).norm()
    assert float(upper) == pytest.approx(0.28)
    assert len(track_video(path, estimator=ScriptedEstimator(), max_frames=4).t_s) == 4
