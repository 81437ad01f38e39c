"""Normalisation of a human arm to the robot's proportions, and the reach check (SPEC section 2).

Scalings (``mode``):
- ``direction`` (the reference's): the shoulder goes to the robot's shoulder point, and the
  unit directions of the upper arm and forearm are scaled to the robot's upper-arm and
  forearm lengths. The arm's shape is kept; its lengths become the robot's.
- ``uniform``: the whole arm is translated to the robot's shoulder and scaled by one
  factor, robot arm length / human arm length (upper arm + forearm), keeping its proportions.
- ``metric``: only translated; distances stay in metres (for a human-sized robot).
The lengths come from ``RobotModel.proportions()``, measured on the robot model.

Workspace map (:class:`WorkspaceMap`, docs/robots.md): the arm, about its shoulder, is turned
by ``rpy_deg`` about the robot's shoulder point, scaled by ``scale`` (``uniform``, ``metric``),
its elbow and hand moved by ``offset_m``; the hand orientation turns with it. By default the
robot's own map (``ArmProportions.workspace``, from the robot YAML); ``WorkspaceMap()`` is the
identity, the reference's normalisation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from .human import HumanFrames
from ..model.robot import ArmProportions, WorkspaceMap
from ..model.rotations import matrix_to_quat_wxyz

MODES = ("direction", "uniform", "metric")
IDENTITY = WorkspaceMap()

__all__ = ["IDENTITY", "MODES", "NormalizeConfig", "WorkspaceMap", "normalize_to_robot", "reach_limit_m", "within_reach"]


@dataclass(frozen=True)
class NormalizeConfig:
    mode: str = "direction"
    # None: the robot's default map (ArmProportions.workspace); WorkspaceMap() the identity
    workspace: WorkspaceMap | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"normalisation mode {self.mode!r} is not one of {MODES}")
        if self.workspace is not None:
            if not isinstance(self.workspace, WorkspaceMap):
                raise TypeError(f"workspace must be a WorkspaceMap or None, got {type(self.workspace).__name__}")
            _check_scale(self.mode, self.workspace)

    def workspace_for(self, arm: ArmProportions) -> WorkspaceMap:
        """The map this config applies for ``arm``: its own, else the robot's default."""
        return self.workspace if self.workspace is not None else arm.workspace


def _check_scale(mode: str, ws: WorkspaceMap) -> None:
    if mode == "direction" and ws.scale != 1.0:
        raise ValueError(
            f"workspace scale {ws.scale:g} has no meaning in direction mode (the segment lengths are the robot's): "
            "use scale 1, or the uniform / metric normalisation"
        )


def _unit(v: torch.Tensor) -> torch.Tensor:
    n = v.norm(dim=-1, keepdim=True)
    return v / torch.where(n > 0, n, torch.ones_like(n))


def normalize_to_robot(frames: HumanFrames, arm: ArmProportions, cfg: NormalizeConfig = NormalizeConfig()) -> HumanFrames:
    """Human frames (any metric frame with robot axes) -> targets in the robot root frame,
    placed by the workspace map (``cfg.workspace``, else the robot's ``arm.workspace``)."""
    ws = cfg.workspace_for(arm)
    _check_scale(cfg.mode, ws)
    dtype, device = frames.p_hand_m.dtype, frames.p_hand_m.device
    s0 = arm.p_root_shoulder.to(dtype=dtype, device=device)
    s, e, h = frames.p_shoulder_m, frames.p_elbow_m, frames.p_hand_m
    # the arm about its shoulder: upper arm, then the forearm (direction) or shoulder -> hand
    if cfg.mode == "direction":
        upper, rest = arm.upper_arm_m * _unit(e - s), arm.forearm_m * _unit(h - e)
    elif cfg.mode == "uniform":
        human_len = (e - s).norm(dim=-1, keepdim=True) + (h - e).norm(dim=-1, keepdim=True)
        scale = ws.scale * arm.arm_m / torch.where(human_len > 0, human_len, torch.ones_like(human_len))
        upper, rest = scale * (e - s), scale * (h - s)
    else:
        upper, rest = ws.scale * (e - s), ws.scale * (h - s)
    quat = frames.quat_hand_xyzw
    if ws.rpy_deg != (0.0, 0.0, 0.0):
        R_T, L_T = (a.to(dtype=dtype, device=device) for a in _rotation(ws.rpy_deg))
        upper, rest, quat = upper @ R_T, rest @ R_T, quat @ L_T
    elbow = s0 + upper
    hand = elbow + rest if cfg.mode == "direction" else s0 + rest
    if ws.offset_m != (0.0, 0.0, 0.0):
        off = torch.tensor(ws.offset_m, dtype=dtype, device=device)
        elbow, hand = elbow + off, hand + off
    return HumanFrames(s0.expand_as(s).clone(), elbow, hand, quat, frames.side)


@functools.lru_cache(maxsize=32)
def _rotation(rpy_deg: tuple[float, float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """Transposed, float64, cached (this runs per live frame): ``R_root_human`` (3, 3), so that
    ``v @ R_T`` turns row vectors, and ``L`` (4, 4), so that ``q @ L_T`` is the Hamilton product
    ``q_R (x) q`` of (x, y, z, w) quaternions: the hand frame turned with the arm."""
    R = WorkspaceMap(rpy_deg).rotation()
    w, x, y, z = matrix_to_quat_wxyz(R).tolist()
    L = torch.tensor([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]], dtype=torch.float64)
    return R.T.contiguous(), L.T.contiguous()


def within_reach(targets: HumanFrames, arm: ArmProportions, margin: float = 1.0) -> torch.Tensor:
    """``(*batch,)`` bool: the target hand is no farther from the robot shoulder than margin * reach.

    A 1 nm tolerance absorbs rounding, so a straight arm of exactly the robot's length passes.
    """
    s0 = arm.p_root_shoulder.to(dtype=targets.p_hand_m.dtype, device=targets.p_hand_m.device)
    return (targets.p_hand_m - s0).norm(dim=-1) <= reach_limit_m(arm, margin)


def reach_limit_m(arm: ArmProportions, margin: float = 1.0) -> float:
    """The farthest a target hand may be from the robot shoulder (m): ``margin`` * reach + 1 nm."""
    return margin * arm.reach_m + 1e-9
