"""Axis change MediaPipe / camera -> robot axes, and the hand frame (SPEC section 2).

Robot axes: x forward (towards the camera for an operator facing it), y to the operator's
left, z up. MediaPipe's world axes and the camera optical frame (x right, y down, z out of
the lens) share the same directions, so one rotation serves both:
``x_r = -z``, ``y_r = x``, ``z_r = -y``.
"""

from __future__ import annotations

import numpy as np

from ..model.rotations import matrix_to_quat_xyzw_np

# p_robot = R_ROBOT_MP @ p_mp; a proper rotation (det +1), no mirroring.
R_ROBOT_MP = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_ROBOT_OPTICAL = R_ROBOT_MP  # the camera optical frame has MediaPipe's axis directions

_MIN_NORM = 1e-9


def mp_to_robot(p_mp: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` in MediaPipe (or camera optical) axes -> robot axes, same origin and units."""
    return np.asarray(p_mp, dtype=np.float64) @ R_ROBOT_MP.T


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > _MIN_NORM, v / np.where(n > _MIN_NORM, n, 1.0), np.nan)


def hand_frame(p_wrist: np.ndarray, p_index_mcp: np.ndarray, p_pinky_mcp: np.ndarray, side: str = "right") -> np.ndarray:
    """Hand rotation ``(..., 3, 3)``, columns [x y z] in the axes of the inputs (robot axes).

    Right hand (SPEC): ``x = unit(index_mcp - wrist)``, ``z = unit((pinky_mcp - wrist) x (index_mcp - wrist))``,
    ``y = z x x``: x along the hand, y from the pinky to the index side, z out of the back of
    the hand. The left hand is its mirror image (the product's convention, ``ocra_torch.targets.motion``):
    the cross product is taken the other way, so z still leaves the back of the hand and y
    points from the index to the pinky side. NaN where the three points are collinear.
    """
    a = np.asarray(p_index_mcp, dtype=np.float64) - p_wrist
    b = np.asarray(p_pinky_mcp, dtype=np.float64) - p_wrist
    x = _unit(a)
    z = _unit(np.cross(b, a) if side == "right" else np.cross(a, b))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def forearm_frame(p_shoulder: np.ndarray, p_elbow: np.ndarray, p_wrist: np.ndarray, side: str = "right") -> np.ndarray:
    """Stand-in hand rotation ``(..., 3, 3)`` when no hand is seen: x along the forearm.

    z is the elbow's flexion normal ``unit(upper x forearm)`` (mirrored for the left arm), so a
    hand held in line with the forearm in its neutral roll gets this frame. NaN for a
    straight arm (no flexion plane).
    """
    x = _unit(np.asarray(p_wrist, dtype=np.float64) - p_elbow)
    n = np.cross(np.asarray(p_elbow, dtype=np.float64) - p_shoulder, np.asarray(p_wrist, dtype=np.float64) - p_elbow)
    z = _unit(n if side == "right" else -n)
    z = _unit(z - np.sum(z * x, axis=-1, keepdims=True) * x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def rotation_to_quat_xyzw(R: np.ndarray, previous_xyzw: np.ndarray | None = None) -> np.ndarray:
    """Rotation ``(3, 3)`` -> unit quaternion (x, y, z, w), every case of the trace handled.

    With ``previous_xyzw`` the sign is chosen to be continuous with it (q and -q are the
    same rotation; a sign flip would look like a jump to a filter downstream).
    """
    q = matrix_to_quat_xyzw_np(R)
    if previous_xyzw is not None and np.all(np.isfinite(previous_xyzw)) and float(q @ previous_xyzw) < 0:
        q = -q
    return q
