"""One entry point for every recorded input: BVH, rosbag2, CSV / NPZ keypoints, video.

:func:`load_clip` picks the reader from the path and returns a :class:`MotionClip`: frame
times and one arm as :class:`~ocra_torch.targets.human.HumanFrames` (metres, robot axes, not yet
normalised), with the gripper state where the source has one. Frames that cannot be used
(NaN, no detection, a bad message) stay in the clip as NaN rows, so times stay aligned and
the solver skips them. Every reader raises ``ValueError`` (or ``FileNotFoundError``) naming
the file and the line / frame / message.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..targets.human import HumanFrames

_LOG = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
INPUT_KINDS = ("bvh", "bag", "csv", "npz", "video")


@dataclass(frozen=True)
class InputConfig:
    side: str = "right"  # which arm of the recording
    # BVH
    joint_map: str | None = None  # preset name (bandai, cmu, mixamo) or None to detect
    # auto (from the arm's segment lengths: offline/bvh.detect_units), cm, m, mm, inch, or a
    # number (metres per file unit), as a string
    units: str = "auto"
    up_axis: str = "y"
    body_frame: str = "torso"  # torso or fixed
    # rosbag2
    skeleton_topic: str = "/human/skeletal_data"
    gripper_topic: str = "/human/gripper_cmd"
    frame_id: str | None = "mocap_world"  # None accepts any frame_id


@dataclass(frozen=True)
class MotionClip:
    t_s: np.ndarray  # (T,) seconds
    frames: HumanFrames  # (T,) metres, robot axes; NaN rows where there is no usable frame
    gripper_open: np.ndarray | None  # (T,) bool, or None when the source has no gripper signal
    source: str  # one of INPUT_KINDS
    path: str
    notes: tuple[str, ...] = ()  # reader remarks (e.g. how many messages were unusable)

    @property
    def n_frames(self) -> int:
        return len(self.t_s)


def input_kind(path: str | Path) -> str:
    """The reader for ``path`` by its suffix (a bag may be a folder with metadata.yaml)."""
    from .bag import is_bag

    p = Path(path)
    if is_bag(p):
        return "bag"
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        return "bvh"
    if suffix in (".csv", ".npz"):
        return suffix[1:]
    if suffix in VIDEO_SUFFIXES:
        return "video"
    raise ValueError(
        f"{p}: unknown input type {suffix or '(no suffix)'!r}; expected .bvh, .csv, .npz, a video "
        f"({', '.join(VIDEO_SUFFIXES)}) or a rosbag2 folder / .mcap / .db3"
    )


def parse_units(units: str) -> str | float:
    """``units`` as ``arm_frames`` takes it: a number of metres per unit, or the name as it is."""
    try:
        return float(units)
    except ValueError:
        return units


def arm_warnings(frames: HumanFrames) -> tuple[str, ...]:
    """A warning (in the clip's notes, and logged) when the read arm's segments (medians over the
    valid frames) are not a human's (``bvh.HUMAN_SEGMENT_RANGE_M``): wrong units, or a wrong joint."""
    from .bvh import HUMAN_SEGMENT_RANGE_M

    valid = frames.valid_mask()
    if not bool(valid.any()):
        return ()
    f = frames[valid]
    upper = float((f.p_elbow_m - f.p_shoulder_m).norm(dim=-1).median())
    fore = float((f.p_hand_m - f.p_elbow_m).norm(dim=-1).median())
    lo, hi = HUMAN_SEGMENT_RANGE_M
    if lo <= upper <= hi and lo <= fore <= hi:
        return ()
    msg = (f"warning: implausible human arm: upper arm {upper:.3f} m, forearm {fore:.3f} m (a human's are {lo}-{hi} m); "
           "check the units (--units) and the joint map")  # fmt: skip
    _LOG.warning(msg)
    return (msg,)


def _frames(s, e, h, q, side: str) -> HumanFrames:
    return HumanFrames.from_arrays(s, e, h, q, side=side, dtype=torch.float64)


def load_clip(path: str | Path, cfg: InputConfig | None = None, **overrides) -> MotionClip:
    """Read any supported recording; see the module docstring.

    ``overrides`` replace fields of ``cfg`` (e.g. ``load_clip(path, side="left")``).
    """
    cfg = replace(cfg or InputConfig(), **overrides)
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such input file or folder")
    kind = input_kind(p)
    if kind == "bvh":
        from .bvh import arm_frames, detect_units, read_bvh

        motion = read_bvh(p)
        units, notes = parse_units(cfg.units), ()
        if units == "auto":
            name, units = detect_units(motion, cfg.side, cfg.joint_map)
            notes = (f"units: {name} (detected from the arm's segment lengths; --units to override)",)
        t_s, frames = arm_frames(
            motion, side=cfg.side, joint_map=cfg.joint_map, units=units, up_axis=cfg.up_axis, body_frame=cfg.body_frame,
        )
        return MotionClip(t_s, frames, None, kind, str(p), notes + arm_warnings(frames))
    if kind == "bag":
        from .bag import read_skeleton_bag

        r = read_skeleton_bag(p, cfg.skeleton_topic, cfg.gripper_topic, cfg.frame_id)
        frames = _frames(r.p_shoulder_m, r.p_elbow_m, r.p_hand_m, r.quat_hand_xyzw, cfg.side)
        return MotionClip(r.t_s, frames, r.gripper_open, kind, str(p), tuple(r.problems) + arm_warnings(frames))
    if kind in ("csv", "npz"):
        from . import table

        tb = table.read_csv(p) if kind == "csv" else table.read_npz(p)
        frames = _frames(tb.p_shoulder_m, tb.p_elbow_m, tb.p_hand_m, tb.quat_hand_xyzw, tb.side or cfg.side)
        return MotionClip(tb.t_s, frames, tb.gripper_open, kind, str(p), arm_warnings(frames))
    try:
        from ..tracking import track_video
    except ImportError as exc:
        raise ValueError(
            f"{p}: video input needs the camera tracker (pip install 'ocra-torch[camera]'): {exc}"
        ) from exc
    clip = track_video(p, side=cfg.side)
    notes = ()
    n_bad = int((~clip.valid).sum())
    if n_bad:
        notes = (f"{n_bad} of {len(clip.valid)} video frames without a detected arm",)
    return MotionClip(clip.t_s, clip.frames, clip.gripper_open, kind, str(p), notes)
