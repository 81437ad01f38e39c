"""Normalisation of a human arm to the robot's proportions, and the reach check (SPEC section 2).

Scalings (``mode``):
- ``direction`` (the reference's): the shoulder goes to the robot's shoulder point, and the
  unit directions of the upper arm and forearm are scaled to the robot's upper-arm and
  forearm lengths. The arm's shape is kept; its lengths become the robot's.
- ``uniform``: the whole arm is translated to the robot's shoulder and scaled by one
  factor, robot arm length / human arm length (upper arm + forearm), keeping its proportions.
- ``metric``: only translated; distances stay in metres (for a human-sized robot).
The lengths come from ``RobotModel.proportions()``, measured on the robot model.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .human import HumanFrames
from ..model.robot import ArmProportions

MODES = ("direction", "uniform", "metric")


@dataclass(frozen=True)
class NormalizeConfig:
    mode: str = "direction"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"normalisation mode {self.mode!r} is not one of {MODES}")


def _unit(v: torch.Tensor) -> torch.Tensor:
    n = v.norm(dim=-1, keepdim=True)
    return v / torch.where(n > 0, n, torch.ones_like(n))


def normalize_to_robot(frames: HumanFrames, arm: ArmProportions, cfg: NormalizeConfig = NormalizeConfig()) -> HumanFrames:
    """Human frames (any metric frame with robot axes) -> targets in the robot root frame."""
    s0 = arm.p_root_shoulder.to(dtype=frames.p_hand_m.dtype, device=frames.p_hand_m.device)
    s, e, h = frames.p_shoulder_m, frames.p_elbow_m, frames.p_hand_m
    if cfg.mode == "direction":
        elbow = s0 + arm.upper_arm_m * _unit(e - s)
        hand = elbow + arm.forearm_m * _unit(h - e)
    elif cfg.mode == "uniform":
        human_len = (e - s).norm(dim=-1, keepdim=True) + (h - e).norm(dim=-1, keepdim=True)
        scale = (arm.upper_arm_m + arm.forearm_m) / torch.where(human_len > 0, human_len, torch.ones_like(human_len))
        elbow = s0 + scale * (e - s)
        hand = s0 + scale * (h - s)
    else:
        elbow = s0 + (e - s)
        hand = s0 + (h - s)
    return frames.with_positions(s0.expand_as(s).clone(), elbow, hand)


def within_reach(targets: HumanFrames, arm: ArmProportions, margin: float = 1.0) -> torch.Tensor:
    """``(*batch,)`` bool: the target hand is no farther from the robot shoulder than margin * reach.

    A 1 nm tolerance absorbs rounding, so a straight arm of exactly the robot's length passes.
    """
    s0 = arm.p_root_shoulder.to(dtype=targets.p_hand_m.dtype, device=targets.p_hand_m.device)
    return (targets.p_hand_m - s0).norm(dim=-1) <= reach_limit_m(arm, margin)


def reach_limit_m(arm: ArmProportions, margin: float = 1.0) -> float:
    """The farthest a target hand may be from the robot shoulder (m): ``margin`` * reach + 1 nm."""
    return margin * arm.reach_m + 1e-9
