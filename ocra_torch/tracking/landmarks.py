"""What a pose estimator sees in one image: body and hand landmarks, before any robot logic.

MediaPipe world landmarks are metres in MediaPipe's axes: x to the image's right, y down,
z away from the camera; pose world landmarks are centred between the hips, hand world
landmarks at the hand's own centre. ``uv_px`` are pixel coordinates in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# MediaPipe pose landmark indices (shoulder, elbow, wrist) per arm (SPEC section 2).
POSE_ARM_IDS = {"right": (12, 14, 16), "left": (11, 13, 15)}
NUM_POSE_LANDMARKS = 33
# MediaPipe hand landmark indices.
HAND_WRIST, HAND_THUMB_TIP, HAND_INDEX_MCP, HAND_INDEX_TIP, HAND_PINKY_MCP = 0, 4, 5, 8, 17
NUM_HAND_LANDMARKS = 21


@dataclass(frozen=True)
class PoseObservation:
    """One person's body in one image."""

    p_world_mp_m: np.ndarray  # (33, 3) metres, MediaPipe world axes, hip-centred
    uv_px: np.ndarray  # (33, 2) pixels
    visibility: np.ndarray  # (33,) in [0, 1]

    def arm(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_world (3, 3) shoulder/elbow/wrist, uv (3, 2), visibility (3,)) of one arm."""
        ids = list(POSE_ARM_IDS[side])
        return self.p_world_mp_m[ids], self.uv_px[ids], self.visibility[ids]


@dataclass(frozen=True)
class HandObservation:
    """One detected hand in one image (which arm it belongs to is decided by position)."""

    p_world_mp_m: np.ndarray  # (21, 3) metres, MediaPipe world axes, hand-centred
    uv_px: np.ndarray  # (21, 2) pixels
    score: float = 1.0


@dataclass(frozen=True)
class Detection:
    """Everything the estimator found in one image of size ``image_wh``."""

    pose: PoseObservation | None
    hands: tuple[HandObservation, ...] = ()
    image_wh: tuple[int, int] = (0, 0)


def match_hand(detection: Detection, side: str, max_dist_px: float) -> HandObservation | None:
    """The detected hand whose wrist lies nearest the pose wrist of ``side`` (within ``max_dist_px``).

    Matching by position, not by MediaPipe's handedness label: the legacy Hands solution
    labels hands mirrored, and a position match also rejects a second person's hand.
    """
    if detection.pose is None or not detection.hands:
        return None
    uv_wrist = detection.pose.uv_px[POSE_ARM_IDS[side][2]]
    dists = [float(np.linalg.norm(h.uv_px[HAND_WRIST] - uv_wrist)) for h in detection.hands]
    k = int(np.argmin(dists))
    return detection.hands[k] if dists[k] <= max_dist_px else None
