"""The T-pose calibration state machine (SPEC section 2).

CALIBRATION until the operator has held a T-pose for ``frames_required`` consecutive good
frames; then TRACKING, with the median upper-arm and forearm lengths of those frames
recorded. ``restart()`` (a key press in the tracker) goes back to CALIBRATION.
A T-pose frame: both elbows within ``elbow_height_tol_m`` of their shoulder's height, both
more than ``elbow_out_min_m`` out to the side of their shoulder, every elbow visibility above
``min_elbow_visibility`` and every wrist's above ``min_wrist_visibility``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .axes import mp_to_robot
from .landmarks import POSE_ARM_IDS, PoseObservation

CALIBRATION = "CALIBRATION"
TRACKING = "TRACKING"


@dataclass(frozen=True)
class CalibrationConfig:
    frames_required: int = 45  # about 3 s at 15 fps
    elbow_height_tol_m: float = 0.08
    elbow_out_min_m: float = 0.10
    min_elbow_visibility: float = 0.6
    min_wrist_visibility: float = 0.5

    def __post_init__(self) -> None:
        if self.frames_required < 1:
            raise ValueError(f"calibration frames_required must be >= 1, got {self.frames_required}")


@dataclass(frozen=True)
class ArmLengths:
    """Median operator arm lengths (m) measured during calibration, per side."""

    upper_arm_m: dict[str, float]
    forearm_m: dict[str, float]


def is_t_pose(pose: PoseObservation, cfg: CalibrationConfig) -> bool:
    """True when this frame shows a T-pose by the criteria above (heights and offsets in robot axes)."""
    for side, out_sign in (("right", -1.0), ("left", 1.0)):  # robot y points to the operator's left
        s_id, e_id, w_id = POSE_ARM_IDS[side]
        if pose.visibility[e_id] <= cfg.min_elbow_visibility or pose.visibility[w_id] <= cfg.min_wrist_visibility:
            return False
        s, e = mp_to_robot(pose.p_world_mp_m[s_id]), mp_to_robot(pose.p_world_mp_m[e_id])
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(e))):
            return False
        if abs(e[2] - s[2]) >= cfg.elbow_height_tol_m:
            return False
        if out_sign * (e[1] - s[1]) <= cfg.elbow_out_min_m:
            return False
    return True


class TPoseCalibrator:
    """Feed every frame's pose (None when nobody was found); read ``state`` and ``lengths``."""

    def __init__(self, cfg: CalibrationConfig = CalibrationConfig()) -> None:
        self.cfg = cfg
        self.restart()

    def restart(self) -> None:
        self.state = CALIBRATION
        self.lengths: ArmLengths | None = None
        self._good: list[np.ndarray] = []  # per good frame: (2 sides, 2 segments) lengths

    @property
    def progress(self) -> float:
        """Fraction of the consecutive T-pose frames collected so far (1.0 once tracking)."""
        return 1.0 if self.state == TRACKING else len(self._good) / self.cfg.frames_required

    def update(self, pose: PoseObservation | None) -> str:
        if self.state == TRACKING:
            return self.state
        if pose is None or not is_t_pose(pose, self.cfg):
            self._good.clear()  # the frames must be consecutive
            return self.state
        seg = np.empty((2, 2))
        for i, side in enumerate(("right", "left")):
            s, e, w = pose.p_world_mp_m[list(POSE_ARM_IDS[side])]
            seg[i] = (np.linalg.norm(e - s), np.linalg.norm(w - e))
        self._good.append(seg)
        if len(self._good) >= self.cfg.frames_required:
            med = np.median(np.stack(self._good), axis=0)
            self.lengths = ArmLengths(
                {"right": float(med[0, 0]), "left": float(med[1, 0])},
                {"right": float(med[0, 1]), "left": float(med[1, 1])},
            )
            self.state = TRACKING
            self._good.clear()
        return self.state
