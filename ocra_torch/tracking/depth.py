"""Depth correction of the 3D arm from an RGB-D camera (depth aligned to the colour image).

MediaPipe's world landmarks come from one RGB image, so their depth (towards the camera)
is a learned guess. Where the camera measured depth, this module replaces the arm's
*shape* by the measured one:

1. For the shoulder, elbow and wrist, the depth is the median of the valid depth pixels in
   a ``window_px`` square around the landmark's pixel (valid: non-zero, within
   ``[min_depth_m, max_depth_m]``); a landmark with fewer than ``min_valid_fraction`` valid
   pixels in its window has no depth.
2. Each landmark with a depth is back-projected with the colour camera's intrinsics:
   ``Z = d``, ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy`` (camera optical frame,
   metres), then turned into robot axes (the same axis change as MediaPipe's).
3. Only when all three landmarks have a depth, and each measured segment (shoulder-elbow,
   elbow-wrist) is within a factor ``max_length_ratio`` of MediaPipe's, the arm becomes:
   shoulder = MediaPipe's shoulder (so the origin stays hip-centred, as without depth),
   elbow = shoulder + measured (elbow - shoulder), wrist = elbow + measured (wrist - elbow).
   Otherwise (occlusion, a landmark off the depth map, a depth hole, the depth hitting the
   body behind a thin forearm) the MediaPipe arm is used unchanged for that frame.
The hand orientation and the pinch always come from MediaPipe's hand landmarks: a hand is
too small for the depth map to improve them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .axes import R_ROBOT_OPTICAL


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the colour image (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 0
    height: int = 0


@dataclass(frozen=True)
class DepthConfig:
    enabled: bool = True
    window_px: int = 7  # side of the square sampled around each landmark
    min_depth_m: float = 0.2
    max_depth_m: float = 6.0
    min_valid_fraction: float = 0.3
    max_length_ratio: float = 1.6  # a measured segment off MediaPipe's by more than this factor is rejected

    def __post_init__(self) -> None:
        if self.window_px < 1:
            raise ValueError(f"depth window_px must be >= 1, got {self.window_px}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(f"need 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}")
        if not self.max_length_ratio >= 1.0:
            raise ValueError(f"depth max_length_ratio must be >= 1, got {self.max_length_ratio}")


def back_project(uv_px: np.ndarray, z_m: np.ndarray, K: CameraIntrinsics) -> np.ndarray:
    """Pixels ``(..., 2)`` with depths ``(...,)`` (m) -> points ``(..., 3)`` in the camera optical frame (m)."""
    uv = np.asarray(uv_px, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    x = (uv[..., 0] - K.cx) * z / K.fx
    y = (uv[..., 1] - K.cy) * z / K.fy
    return np.stack([x, y, z], axis=-1)


def sample_depth_m(depth_mm: np.ndarray, uv_px: np.ndarray, cfg: DepthConfig = DepthConfig()) -> np.ndarray:
    """Depth (m) at each pixel ``(N, 2)`` of a depth image ``(H, W)`` in millimetres; NaN where unknown."""
    h, w = depth_mm.shape[:2]
    r = cfg.window_px // 2
    out = np.full(len(uv_px), np.nan)
    for k, (u, v) in enumerate(np.asarray(uv_px, dtype=np.float64)):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            continue
        patch = depth_mm[max(vi - r, 0) : vi + r + 1, max(ui - r, 0) : ui + r + 1].astype(np.float64) / 1000.0
        valid = patch[(patch >= cfg.min_depth_m) & (patch <= cfg.max_depth_m)]
        if valid.size >= cfg.min_valid_fraction * cfg.window_px**2:
            out[k] = float(np.median(valid))
    return out


def depth_correct_arm(
    p_arm_robot_m: np.ndarray,
    uv_arm_px: np.ndarray,
    depth_mm: np.ndarray,
    K: CameraIntrinsics,
    cfg: DepthConfig = DepthConfig(),
) -> tuple[np.ndarray, bool]:
    """Arm ``(3, 3)`` (shoulder, elbow, wrist; robot axes, m) with its shape measured by depth.

    Returns (arm, used): ``used`` is False when the rule above kept MediaPipe's arm.
    """
    if not cfg.enabled:
        return p_arm_robot_m, False
    z = sample_depth_m(depth_mm, uv_arm_px, cfg)
    if not np.all(np.isfinite(z)):
        return p_arm_robot_m, False
    p_meas = back_project(uv_arm_px, z, K) @ R_ROBOT_OPTICAL.T  # robot axes, camera origin
    upper, fore = p_meas[1] - p_meas[0], p_meas[2] - p_meas[1]
    for measured, mp_seg in ((upper, p_arm_robot_m[1] - p_arm_robot_m[0]), (fore, p_arm_robot_m[2] - p_arm_robot_m[1])):
        lm, lr = float(np.linalg.norm(measured)), float(np.linalg.norm(mp_seg))
        if not (lm > 1e-3 and lr > 1e-3) or max(lm / lr, lr / lm) > cfg.max_length_ratio:
            return p_arm_robot_m, False
    s = p_arm_robot_m[0]
    return np.stack([s, s + upper, s + upper + fore]), True
