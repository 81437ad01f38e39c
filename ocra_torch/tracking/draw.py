"""Preview overlay: the tracked arm, the hand and the tracker state drawn on the camera image."""

from __future__ import annotations

import numpy as np

from .landmarks import POSE_ARM_IDS
from .tracker import TrackedFrame

_HAND_BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (5, 9), (9, 13), (13, 17), (0, 17))


def draw_tracking(bgr: np.ndarray, out: TrackedFrame, side: str = "right") -> np.ndarray:
    """A copy of ``bgr`` with both arms (the tracked one thicker), the hands and a status line."""
    import cv2

    img = bgr.copy()
    det = out.detection
    if det is not None and det.pose is not None:
        for s in ("right", "left"):
            ids = POSE_ARM_IDS[s]
            pts = [tuple(int(round(c)) for c in det.pose.uv_px[i]) for i in ids]
            color, width = ((0, 165, 255), 4) if s == side else ((160, 160, 160), 2)
            cv2.line(img, pts[0], pts[1], color, width)
            cv2.line(img, pts[1], pts[2], color, width)
            for p in pts:
                cv2.circle(img, p, 5, color, -1)
        for hand in det.hands:
            for a, b in _HAND_BONES:
                pa = tuple(int(round(c)) for c in hand.uv_px[a])
                pb = tuple(int(round(c)) for c in hand.uv_px[b])
                cv2.line(img, pa, pb, (255, 200, 0), 2)
    text = out.state
    if not out.tracking:
        text += f" {100 * out.calibration_progress:.0f}% (hold a T-pose)"
    text += f"  gripper {'open' if out.gripper_open else 'closed'}"
    if out.depth_used:
        text += "  depth"
    cv2.putText(img, text, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 255, 0) if out.tracking else (0, 0, 255), 2)
    return img
