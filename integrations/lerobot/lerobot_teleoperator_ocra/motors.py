"""Our URDF joint angles -> the values LeRobot's SO-101 follower takes as ``<motor>.pos``.

LeRobot's SO follower (``lerobot.robots.so_follower``, 0.7.1) normalises each body motor in
``MotorNormMode.DEGREES`` by default (``use_degrees=True``): ``deg = (raw - mid) * 360 / 4095``,
``mid`` the middle of the range recorded at calibration, so 0 deg is the middle of each
joint's calibrated range. With ``use_degrees=False`` the body motors are in
``RANGE_M100_100``: -100 and 100 are the ends of that range. The gripper is always
``RANGE_0_100``: 0 at its calibrated minimum (closed), 100 at its maximum (open).

The SO-101 URDF we retarget onto (example-robot-data's ``so101.urdf``, robot name
``so101_new_calib``: TheRobotStudio's "new calibration" URDF) puts each joint's zero at that
same middle pose, with the same sense of rotation: LeRobot's own kinematics
(``lerobot.model.kinematics.RobotKinematics``, used with ``so101_new_calib.urdf``) feeds
``np.deg2rad(<motor>.pos)`` straight into the URDF's joints of the same names. So by default
``<motor>.pos = degrees(q_rad)`` (sign +1, offset 0); ``joint_sign`` / ``joint_offset_deg``
change that per motor for an arm calibrated otherwise.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SO101_MOTORS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
GRIPPER = "gripper"
STS3215_MAX_RES = 4095  # resolution - 1 of the SO-101's Feetech STS3215 (12-bit encoder)


@dataclass(frozen=True)
class RangeCalibration:
    """One motor's entry of a LeRobot calibration file (``MotorCalibration``: raw ticks)."""

    range_min: int
    range_max: int
    drive_mode: int = 0


def load_calibration(path: str | Path) -> dict[str, RangeCalibration]:
    """A LeRobot calibration JSON (``~/.cache/huggingface/lerobot/calibration/robots/so_follower/<id>.json``)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"follower calibration {p} not found; give the JSON that lerobot-calibrate wrote for the follower "
            "(its --robot.id), or use use_degrees=true (the follower's default)"
        )
    raw = json.loads(p.read_text())
    try:
        return {m: RangeCalibration(int(c["range_min"]), int(c["range_max"]), int(c.get("drive_mode", 0))) for m, c in raw.items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{p}: not a LeRobot calibration file (each motor needs range_min and range_max): {exc}") from None


class MotorMap:
    """Joint angles (rad, our URDF) -> ``{<motor>.pos: value}`` in the follower's units.

    ``joint_names``: the robot model's joints, each driving the LeRobot motor of the same name
    (the SO-101's names are LeRobot's). ``use_degrees`` must match the follower's; with
    ``False``, ``calibration`` (the follower's calibration file) maps degrees to -100..100.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        sign: dict[str, float] | None = None,
        offset_deg: dict[str, float] | None = None,
        use_degrees: bool = True,
        calibration: dict[str, RangeCalibration] | None = None,
        gripper_open: float = 100.0,
        gripper_closed: float = 0.0,
    ) -> None:
        self.joint_names = tuple(joint_names)
        for what, d in (("joint_sign", sign or {}), ("joint_offset_deg", offset_deg or {})):
            unknown = sorted(set(d) - set(self.joint_names))
            if unknown:
                raise ValueError(f"{what} names unknown joints {unknown}; the robot's joints are {list(self.joint_names)}")
        sign = sign or {}
        bad = {k: v for k, v in sign.items() if v not in (1, -1)}
        if bad:
            raise ValueError(f"joint_sign values must be +1 or -1, got {bad}")
        self.sign = np.array([float(sign.get(j, 1.0)) for j in self.joint_names])
        self.offset_deg = np.array([float((offset_deg or {}).get(j, 0.0)) for j in self.joint_names])
        if not np.all(np.isfinite(self.offset_deg)):
            raise ValueError(f"joint_offset_deg must be finite, got {offset_deg}")
        for what, g in (("gripper_open_pos", gripper_open), ("gripper_closed_pos", gripper_closed)):
            if not (math.isfinite(g) and 0.0 <= g <= 100.0):
                raise ValueError(f"{what} must be within the gripper's 0..100 range, got {g}")
        self.use_degrees = use_degrees
        if not use_degrees:
            if calibration is None:
                raise ValueError("use_degrees=false (the follower's -100..100 range) needs the follower's calibration file")
            missing = [j for j in self.joint_names if j not in calibration]
            if missing:
                raise ValueError(f"the follower calibration has no entry for {missing}")
        self.calibration = calibration
        self.gripper_open, self.gripper_closed = float(gripper_open), float(gripper_closed)
        self.keys = tuple(f"{m}.pos" for m in (*self.joint_names, GRIPPER))

    def degrees(self, q_rad: np.ndarray) -> np.ndarray:
        """``(..., J)`` rad -> ``(..., J)`` LeRobot degrees: ``sign * deg(q) + offset``."""
        return self.sign * np.degrees(np.asarray(q_rad, dtype=np.float64)) + self.offset_deg

    def joint_values(self, q_rad: np.ndarray) -> np.ndarray:
        """``(..., J)`` rad -> ``(..., J)`` in the follower's units (degrees, or -100..100)."""
        deg = self.degrees(q_rad)
        if self.use_degrees:
            return deg
        out = np.empty_like(deg)
        for k, j in enumerate(self.joint_names):
            c = self.calibration[j]
            mid = (c.range_min + c.range_max) / 2
            raw = np.clip(deg[..., k] * STS3215_MAX_RES / 360.0 + mid, c.range_min, c.range_max)
            norm = (raw - c.range_min) / (c.range_max - c.range_min) * 200.0 - 100.0
            out[..., k] = -norm if c.drive_mode else norm
        return out

    def gripper_value(self, gripper_open: bool) -> float:
        return self.gripper_open if gripper_open else self.gripper_closed

    def values(self, q_rad: np.ndarray, gripper: np.ndarray | float) -> np.ndarray:
        """``(..., J)`` rad and ``(...)`` gripper (0..100) -> ``(..., J + 1)`` motor values, in ``keys`` order."""
        v = self.joint_values(q_rad)
        g = np.broadcast_to(np.asarray(gripper, dtype=np.float64), v.shape[:-1])
        return np.concatenate([v, g[..., None]], axis=-1)

    def action(self, q_rad: np.ndarray, gripper: float) -> dict[str, float]:
        """One action dict ``{<motor>.pos: float}`` as the follower's ``send_action`` takes it."""
        return {k: float(v) for k, v in zip(self.keys, self.values(q_rad, gripper))}
