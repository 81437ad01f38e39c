"""Skeleton streams for fake_skeleton_pub (no ROS): the arc, the demo motions, a recorded file.

Every stream is a :class:`SkeletonClip`, a timed sequence of arm frames (metres, robot axes)
that the publisher samples at wall-clock time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.motion import demo_arm_motion
from ocra_torch.model.rotations import matrix_to_quat_xyzw_np

MODES = ("arc", "demo", "replay")


@dataclass(frozen=True)
class SkeletonClip:
    t_s: np.ndarray  # (T,) seconds, increasing, starting at 0
    frames: HumanFrames  # batch (T,)
    gripper_open: np.ndarray | None  # (T,) bool, or None (the publisher makes its own)
    source: str

    def index_at(self, t_s: float, loop: bool) -> int | None:
        """The frame to show at ``t_s`` after the start (the last one not later); None past the end."""
        span = float(self.t_s[-1]) + (float(self.t_s[-1] - self.t_s[-2]) if len(self.t_s) > 1 else 0.0)
        if loop and span > 0:
            t_s = t_s % span
        elif t_s > self.t_s[-1]:
            return None
        return int(np.searchsorted(self.t_s, t_s, side="right") - 1)


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def arc_clip(fps: float = 30.0, period_s: float = 5.0, upper_arm_m: float = 0.30, forearm_m: float = 0.25) -> SkeletonClip:
    """One period of a horizontal sweep: shoulder at the origin, elbow bent, the whole arm
    yawing +-0.6 rad in front of the shoulder (the reference's rx200 lengths, 0.30 / 0.25 m)."""
    t = np.arange(int(round(period_s * fps))) / fps
    yaw = 0.6 * np.sin(2 * math.pi * t / period_s)
    R = _rz(yaw)
    upper = R @ (np.array([0.6, 0.0, -0.8]) * upper_arm_m)
    fore = R @ (np.array([0.95, 0.0, 0.312]) / np.linalg.norm([0.95, 0.0, 0.312]) * forearm_m)
    s = np.zeros((len(t), 3))
    e = s + upper
    h = e + fore
    q = matrix_to_quat_xyzw_np(R)  # the hand faces forward, palm down, and yaws with the arm
    return SkeletonClip(t, HumanFrames.from_arrays(s, e, h, q), None, "arc")


def demo_clip(fps: float = 30.0, duration_s: float = 8.0, side: str = "right") -> SkeletonClip:
    """The built-in demo motion (``ocra_torch.targets.motion``: reach, wave, circle)."""
    m = demo_arm_motion(fps=fps, duration_s=duration_s, side=side)
    frames = HumanFrames.from_arrays(m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw, side=side)
    return SkeletonClip(np.asarray(m.t_s), frames, None, "demo")


def replay_clip(path: str, side: str = "right") -> SkeletonClip:
    """A recorded file through the offline readers (``ocra_torch.offline.inputs.load_clip``:
    BVH, rosbag2, CSV, NPZ, video). Without that module, BVH files are read directly."""
    try:
        from ocra_torch.offline.inputs import load_clip
    except ImportError:
        load_clip = None
    if load_clip is not None:
        clip = load_clip(path, side=side)
        t, frames, grip, source = np.asarray(clip.t_s, dtype=np.float64), clip.frames, clip.gripper_open, clip.source
    elif str(path).lower().endswith(".bvh"):
        from ocra_torch.offline.bvh import arm_frames, read_bvh

        t, frames = arm_frames(read_bvh(path), side=side)
        grip, source = None, f"bvh:{path}"
    else:
        raise ValueError(f"cannot replay {path!r}: only BVH is readable without ocra_torch.offline.inputs")
    keep = frames.valid_mask().numpy()
    if not keep.any():
        raise ValueError(f"{path}: no frame with a valid arm to replay")
    t = np.asarray(t, dtype=np.float64)
    t = t - t[keep][0]
    frames = frames[keep]
    return SkeletonClip(t[keep], frames, None if grip is None else np.asarray(grip, bool)[keep], source)


def gripper_at(clip: SkeletonClip, index: int, t_s: float, period_s: float) -> bool:
    """The clip's own gripper state, else open for the first half of every ``period_s`` (0: always open)."""
    if clip.gripper_open is not None:
        return bool(clip.gripper_open[index])
    return True if period_s <= 0 else (t_s % period_s) < period_s / 2


def make_clip(mode: str, fps: float, duration_s: float, side: str, file: str) -> SkeletonClip:
    if mode == "arc":
        return arc_clip(fps)
    if mode == "demo":
        return demo_clip(fps, duration_s, side)
    if mode == "replay":
        if not file:
            raise ValueError("mode 'replay' needs the file parameter (a BVH, rosbag2, CSV, NPZ or video file)")
        return replay_clip(file, side)
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
