"""A tracked human arm -> the solver's target: mirrored to the robot's side, normalised."""

from __future__ import annotations

from ..targets.human import HumanFrames
from ..targets.normalize import MODES, NormalizeConfig, normalize_to_robot
from ..model.robot import ArmProportions

TARGET_MODES = (*MODES, "none")  # 'none': the arm is already in the robot frame and lengths


class TargetMaker:
    """Arm frames (any metric frame with robot axes) -> targets in the robot root frame.

    A left arm drives a robot set up for a right arm as its mirror image
    (:meth:`HumanFrames.mirrored`); then ``normalize_to_robot`` in ``mode``.
    """

    def __init__(self, arm: ArmProportions, mode: str = "direction", robot_side: str = "right") -> None:
        if mode not in TARGET_MODES:
            raise ValueError(f"normalize must be one of {TARGET_MODES}, got {mode!r}")
        self.arm, self.mode, self.robot_side = arm, mode, robot_side
        self._cfg = NormalizeConfig(mode) if mode != "none" else None

    def __call__(self, frames: HumanFrames) -> HumanFrames:
        if frames.side != self.robot_side:
            frames = frames.mirrored()
        return frames if self._cfg is None else normalize_to_robot(frames, self.arm, self._cfg)
