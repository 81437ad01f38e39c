"""The retargeting objective: a robot, a loss configuration and targets -> loss of joint vectors.

One place that ties FK to the loss, shared by both solvers and the retargeter. ``ocra_loss``
runs the fused FK + loss with its analytic gradient (``ocra_torch.fused``); the plain
composition of ``model.fk`` and ``ocra_terms`` under autograd (``ocra_loss_autograd``) gives
the same values and is used where a target itself needs a gradient.
"""

from __future__ import annotations

import torch

from .fused import fused_terms
from .human import HumanFrames
from .loss import LossConfig, LossTerms, ocra_terms
from .robot import RobotModel
from .rotations import matrix_to_quat_wxyz, quat_wxyz_to_xyzw


def ocra_loss(model: RobotModel, q: torch.Tensor, target: HumanFrames, cfg: LossConfig) -> LossTerms:
    """Loss terms of ``q`` ``(*b, dof)`` against ``target`` (batch shape broadcastable to ``*b``).

    Differentiable with respect to ``q`` (analytic gradient, first order); when a target field
    requires a gradient, the autograd composition is used instead.
    """
    fields = (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
    if any(a.requires_grad for a in fields):
        return ocra_loss_autograd(model, q, target, cfg)
    return fused_terms(model, q, target, cfg)


def ocra_loss_autograd(model: RobotModel, q: torch.Tensor, target: HumanFrames, cfg: LossConfig) -> LossTerms:
    """``ocra_terms`` on ``model.fk(q)``: the loss as plain differentiable tensor operations."""
    fk = model.fk(q)
    return ocra_terms(
        fk.p_root_chain,
        fk.R_root_ee,
        target.p_shoulder_m,
        target.p_elbow_m,
        target.p_hand_m,
        target.quat_hand_xyzw,
        cfg,
    )


def ee_error_m(model: RobotModel, q: torch.Tensor, target: HumanFrames) -> torch.Tensor:
    """``(*b,)`` distance (m) from the last robot chain point to the target hand."""
    return (model.fk(q).p_root_chain[..., -1, :] - target.p_hand_m).norm(dim=-1)


def fk_targets(model: RobotModel, q: torch.Tensor, side: str = "right") -> HumanFrames:
    """Targets the robot reaches exactly at ``q`` ``(*b, dof)``: its shoulder, elbow and EE
    landmarks and the EE orientation. Used for tests, benchmarks and quality workloads."""
    p = model.link_positions(q, [model.shoulder_link, model.elbow_link, model.ee_link])
    quat = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(model.fk(q).R_root_ee))
    return HumanFrames(p[..., 0, :], p[..., 1, :], p[..., 2, :], quat, side)
