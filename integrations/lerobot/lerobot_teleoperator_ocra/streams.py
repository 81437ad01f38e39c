"""Where the operator's arm comes from: the one small interface the teleoperator reads.

An arm stream is any iterable of :class:`ArmSample` (with an optional ``close()``): one per
camera frame (or clip frame), ``arm`` ``None`` when the frame gave no usable arm (not seen,
still calibrating). :func:`open_arm_stream` makes one from the config's ``source``:

- ``webcam:N`` or ``N`` (a camera index), a video file, an image / folder / glob: the camera
  tracker (``ocra_torch.app.live.arm_stream``: MediaPipe pose + hands, T-pose calibration for
  cameras, the pinch -> gripper), the same code as ``ocra live``;
- ``synthetic``: the built-in demo motion (gripper toggling every 2 s);
- a recorded motion clip (``.bvh``, ``.csv``, ``.npz``, a rosbag2): read with the offline
  reader (``ocra_torch.offline.inputs.load_clip``) and played at its own clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from ocra_torch.targets.human import HumanFrames

@dataclass(frozen=True)
class ArmSample:
    t_s: float  # the frame's time (s): a monotonic clock for cameras, the clip's clock for files
    arm: HumanFrames | None  # batch (), metres, robot axes, not normalised; None: no usable arm
    gripper_open: bool | None = None  # None: no gripper signal in this frame


def clip_stream(path: str | Path, side: str = "right", realtime: bool = True, loop: bool = False) -> Iterator[ArmSample]:
    """A recorded clip frame by frame (its invalid frames as ``arm=None``), paced at its clock."""
    from ocra_torch.offline.inputs import load_clip

    clip = load_clip(path, side=side)
    valid = clip.frames.valid_mask().cpu().numpy()
    period = float(clip.t_s[-1] - clip.t_s[0]) + (float(clip.t_s[1] - clip.t_s[0]) if clip.n_frames > 1 else 0.0)
    t0, lap = time.monotonic(), 0
    while True:
        for k in range(clip.n_frames):
            t_s = float(clip.t_s[k] - clip.t_s[0]) + lap * period
            if realtime:
                time.sleep(max(0.0, t0 + t_s - time.monotonic()))
            grip = None if clip.gripper_open is None else bool(clip.gripper_open[k])
            yield ArmSample(t_s, clip.frames[k] if valid[k] else None, grip)
        if not loop:
            return
        lap += 1


def tracker_stream(source: str, side: str = "right", realtime: bool = True, calibrate: bool | None = None) -> Iterator[ArmSample]:
    """Camera / video / synthetic frames through the tracker of ``ocra live``."""
    from ocra_torch.app.live import LiveConfig, arm_stream

    for t_s, arm, grip in arm_stream(LiveConfig(source=source, side=side, realtime=realtime, calibrate=calibrate)):
        yield ArmSample(float(t_s), arm, bool(grip))


def camera_spec(source: str) -> str:
    """A bare camera index (``0``) as the tracker's ``webcam:0``; anything else as it is."""
    return f"webcam:{int(source)}" if source.strip().isdigit() else source


def open_arm_stream(source: str, side: str = "right", realtime: bool = True, calibrate: bool | None = None,
                    loop: bool = False) -> Iterable[ArmSample]:  # fmt: skip
    spec = camera_spec(source)
    if is_motion_clip(spec):
        return clip_stream(spec, side=side, realtime=realtime, loop=loop)
    return tracker_stream(spec, side=side, realtime=realtime, calibrate=calibrate)


def is_motion_clip(spec: str) -> bool:
    """``spec`` is a recorded motion clip the offline readers take (``input_kind``: BVH, CSV,
    NPZ, a rosbag2), not a video, camera, image or the synthetic motion (the tracker's)."""
    from ocra_torch.offline.inputs import input_kind

    try:
        return input_kind(spec) != "video"
    except ValueError:  # no offline reader for it
        return False
