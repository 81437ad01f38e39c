"""The camera tracker as a library (no ROS): MediaPipe landmarks -> one human arm in robot axes.

- ``landmarks``: what the estimator found (pose, hands) and the hand-to-arm match
- ``axes``: MediaPipe / camera -> robot axes, hand frame, quaternion
- ``pinch``: gripper from the pinch (hysteresis + majority vote)
- ``calibration``: the T-pose state machine
- ``depth``: RGB-D back-projection and the depth correction of the arm
- ``estimator``: MediaPipe legacy solutions (models in the wheel) or Tasks API (.task files)
- ``sources``: OAK-D, webcam, video file, images
- ``tracker``: the per-frame pipeline (``ArmTracker``), shared by live and offline use
- ``video``: ``track_video(path) -> TrackedClip``
See docs/tracking.md.
"""

from .calibration import CALIBRATION, TRACKING, CalibrationConfig, TPoseCalibrator
from .depth import CameraIntrinsics, DepthConfig
from .estimator import EstimatorConfig
from .pinch import PinchConfig, PinchDetector
from .sources import CameraFrame, open_source
from .tracker import ArmTracker, TrackedFrame, TrackerConfig
from .video import TrackedClip, track_video

__all__ = [
    "ArmTracker",
    "CALIBRATION",
    "CalibrationConfig",
    "CameraFrame",
    "CameraIntrinsics",
    "DepthConfig",
    "EstimatorConfig",
    "PinchConfig",
    "PinchDetector",
    "TPoseCalibrator",
    "TRACKING",
    "TrackedClip",
    "TrackedFrame",
    "TrackerConfig",
    "open_source",
    "track_video",
]
