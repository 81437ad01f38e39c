"""The camera tracker's per-frame logic: landmarks -> one arm in robot axes, gripper, state.

One :class:`ArmTracker` per stream. ``process(frame)`` runs the estimator on a camera frame;
``observe(detection, ...)`` is the same logic on landmarks already found (what the tests and
the offline ``track_video`` use, so live and offline share every step):

1. calibration state (``TPoseCalibrator``; skipped with ``require_calibration=False``);
2. the arm's shoulder, elbow and wrist (pose world landmarks), axis change to robot axes
   (x forward, y left, z up; metres, origin between the hips), rejected when a landmark's
   visibility is below ``min_visibility``;
3. depth correction where the frame carries aligned depth (``depth.py``);
4. the hand matched to this arm by position; hand frame -> quaternion (x, y, z, w), sign
   continuous over frames; without a hand, the forearm frame (``axes.forearm_frame``);
5. pinch -> gripper open/closed (hysteresis + majority vote).
Normalisation to the robot's proportions is ``ocra_torch.targets.normalize.normalize_to_robot``
on the result (the ROS tracker node and ``ocra live`` apply it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..targets.human import HumanFrames
from .axes import forearm_frame, hand_frame, mp_to_robot, rotation_to_quat_xyzw
from .calibration import TRACKING, CalibrationConfig, TPoseCalibrator
from .depth import CameraIntrinsics, DepthConfig, depth_correct_arm
from .estimator import EstimatorConfig
from .landmarks import HAND_INDEX_MCP, HAND_INDEX_TIP, HAND_PINKY_MCP, HAND_THUMB_TIP, HAND_WRIST, Detection, match_hand
from .pinch import PinchConfig, PinchDetector, pinch_ratio
from .sources import CameraFrame


@dataclass(frozen=True)
class TrackerConfig:
    side: str = "right"  # the operator's arm that drives the robot
    require_calibration: bool = True  # False: TRACKING from the first frame (recorded video)
    min_visibility: float = 0.5  # shoulder, elbow and wrist must all be at least this visible
    hand_match_frac: float = 0.15  # a hand counts when its wrist is this close to the pose wrist (x image diagonal)
    pinch: PinchConfig = PinchConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    depth: DepthConfig = DepthConfig()
    estimator: EstimatorConfig = EstimatorConfig()

    def __post_init__(self) -> None:
        if self.side not in ("right", "left"):
            raise ValueError(f"tracker side must be 'right' or 'left', got {self.side!r}")


@dataclass(frozen=True)
class TrackedFrame:
    t_s: float
    state: str  # 'CALIBRATION' or 'TRACKING'
    arm: HumanFrames | None  # batch (), metres, robot axes, hip-centred, NOT normalised; None: arm not seen
    gripper_open: bool
    hand_found: bool = False
    depth_used: bool = False
    pinch_ratio: float = math.nan
    calibration_progress: float = 1.0
    detection: Detection | None = field(default=None, repr=False)

    @property
    def tracking(self) -> bool:
        return self.state == TRACKING


class ArmTracker:
    """Landmarks -> arm, gripper and calibration state, frame after frame."""

    def __init__(self, cfg: TrackerConfig = TrackerConfig(), estimator=None) -> None:
        self.cfg = cfg
        self._estimator = estimator  # anything with process(rgb, t_s) -> Detection; MediaPipe when None
        self.calibrator = TPoseCalibrator(cfg.calibration)
        self.pinch = PinchDetector(cfg.pinch)
        self._last_q: np.ndarray | None = None

    @property
    def estimator(self):
        if self._estimator is None:
            from .estimator import MediaPipeEstimator

            self._estimator = MediaPipeEstimator(self.cfg.estimator)
        return self._estimator

    def recalibrate(self) -> None:
        """Back to CALIBRATION (the tracker's key press)."""
        self.calibrator.restart()

    def close(self) -> None:
        if self._estimator is not None and hasattr(self._estimator, "close"):
            self._estimator.close()

    def process(self, frame: CameraFrame) -> TrackedFrame:
        rgb = np.ascontiguousarray(frame.bgr[..., ::-1])
        detection = self.estimator.process(rgb, frame.t_s)
        return self.observe(detection, frame.t_s, frame.depth_mm, frame.intrinsics)

    def observe(
        self,
        detection: Detection,
        t_s: float,
        depth_mm: np.ndarray | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> TrackedFrame:
        cfg, side = self.cfg, self.cfg.side
        state = self.calibrator.update(detection.pose) if cfg.require_calibration else TRACKING
        progress = self.calibrator.progress if cfg.require_calibration else 1.0
        pose = detection.pose
        arm, hand_found, depth_used, ratio = None, False, False, math.nan
        if pose is not None:
            p_mp, uv, vis = pose.arm(side)
            if np.all(vis >= cfg.min_visibility) and np.all(np.isfinite(p_mp)):
                p = mp_to_robot(p_mp)
                if depth_mm is not None and intrinsics is not None:
                    p, depth_used = depth_correct_arm(p, uv, depth_mm, intrinsics, cfg.depth)
                w, h = detection.image_wh
                hand = match_hand(detection, side, cfg.hand_match_frac * math.hypot(w, h))
                R = None
                if hand is not None:
                    hp = mp_to_robot(hand.p_world_mp_m)
                    R = hand_frame(hp[HAND_WRIST], hp[HAND_INDEX_MCP], hp[HAND_PINKY_MCP], side)
                    ratio = pinch_ratio(hp[HAND_THUMB_TIP], hp[HAND_INDEX_TIP], hp[HAND_WRIST], hp[HAND_INDEX_MCP])
                    hand_found = bool(np.all(np.isfinite(R)))
                if not hand_found:
                    R = forearm_frame(p[0], p[1], p[2], side)
                if np.all(np.isfinite(R)):
                    self._last_q = rotation_to_quat_xyzw(R, self._last_q)
                if self._last_q is not None:  # a straight arm without a hand keeps the last orientation
                    arm = HumanFrames.from_arrays(p[0], p[1], p[2], self._last_q, side=side)
        gripper_open = self.pinch.update(ratio)
        return TrackedFrame(t_s, state, arm, gripper_open, hand_found, depth_used, ratio, progress, detection)
