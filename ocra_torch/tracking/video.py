"""Offline tracking of a whole video: ``track_video(path) -> TrackedClip``.

Every frame goes through the live tracker's own :meth:`ArmTracker.process`; the clip keeps
the arm in robot axes and metres, not normalised, with NaN where nothing was detected.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..targets.human import HumanFrames
from .sources import VideoFileSource
from .tracker import ArmTracker, TrackerConfig


@dataclass(frozen=True)
class TrackedClip:
    t_s: np.ndarray  # (T,) seconds from the first frame
    frames: HumanFrames  # batch (T,), robot axes, metres, hip-centred, NaN where no detection
    gripper_open: np.ndarray  # (T,) bool (the debounced pinch; the last state where no hand was seen)
    valid: np.ndarray  # (T,) bool: an arm was detected in that frame
    fps: float
    depth_used: np.ndarray | None = None  # (T,) bool; all False for a plain video


def track_video(
    path: str | Path,
    side: str = "right",
    config: TrackerConfig | None = None,
    estimator=None,
    max_frames: int | None = None,
) -> TrackedClip:
    """Track one arm through a video file. ``config`` defaults to no calibration (a recording
    need not start with a T-pose); ``estimator`` overrides the MediaPipe one (tests)."""
    cfg = replace(config or TrackerConfig(require_calibration=False), side=side)
    tracker = ArmTracker(cfg, estimator)
    t, pos, quat, grip, valid, depth = [], [], [], [], [], []
    nan3 = np.full((3, 3), np.nan)
    try:
        with VideoFileSource(path) as source:
            fps = source.fps
            for frame in source:
                if max_frames is not None and frame.index >= max_frames:
                    break
                out = tracker.process(frame)
                ok = out.arm is not None
                t.append(frame.t_s)
                if ok:
                    a = out.arm
                    pos.append(np.stack([a.p_shoulder_m.numpy(), a.p_elbow_m.numpy(), a.p_hand_m.numpy()]))
                    quat.append(a.quat_hand_xyzw.numpy())
                else:
                    pos.append(nan3)
                    quat.append(np.full(4, np.nan))
                grip.append(out.gripper_open)
                valid.append(ok)
                depth.append(out.depth_used)
    finally:
        tracker.close()
    if not t:
        raise ValueError(f"{path}: the video has no frames")
    P, Q = np.stack(pos), np.stack(quat)
    frames = HumanFrames.from_arrays(P[:, 0], P[:, 1], P[:, 2], Q, side=side)
    return TrackedClip(np.asarray(t), frames, np.asarray(grip, bool), np.asarray(valid, bool), fps, np.asarray(depth, bool))
