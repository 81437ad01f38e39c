"""The retargeting objective: a robot, a loss configuration and targets -> loss of joint vectors.

The one torch definition of the maths: ``model.fk`` (``ocra_torch.model.kinematics``) composed with
``ocra_terms`` (``ocra_torch.loss.terms``), differentiated by autograd. Every other evaluation (the
native C kernel in ``ocra_torch.native``) is tested against it; it is also the GPU path and
the fallback where the native kernel is not built.
"""

from __future__ import annotations

import torch

from ..targets.human import HumanFrames
from .terms import LossConfig, LossTerms, ocra_terms
from ..model.robot import RobotModel
from ..model.rotations import matrix_to_quat_wxyz, quat_wxyz_to_xyzw


def ocra_loss(model: RobotModel, q: torch.Tensor, target: HumanFrames, cfg: LossConfig) -> LossTerms:
    """Loss terms ``(*b,)`` of ``q`` ``(*b, dof)`` against ``target`` (batch shape broadcastable to ``*b``);
    plain differentiable tensor operations (autograd gives the gradient in ``q`` and the targets)."""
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


def flat_targets(target: HumanFrames, batch: torch.Size, n: int) -> tuple[torch.Tensor, ...]:
    """Target fields broadcast to ``batch`` and flattened to ``(n, 3)`` x 3 and ``(n, 4)``."""
    return tuple(
        a.expand(*batch, a.shape[-1]).reshape(n, a.shape[-1])
        for a in (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
    )


def loss_and_grad(model: RobotModel, q: torch.Tensor, tg: tuple[torch.Tensor, ...], cfg: LossConfig) -> tuple[LossTerms, torch.Tensor]:
    """Loss terms ``(N,)`` (detached) and ``dL/dq`` ``(N, dof)`` by autograd, for ``q`` ``(N, dof)``
    against flat targets (:func:`flat_targets`)."""
    with torch.enable_grad():
        qv = q.detach().requires_grad_(True)
        fk = model.fk(qv)
        terms = ocra_terms(fk.p_root_chain, fk.R_root_ee, *tg, cfg)
        (g,) = torch.autograd.grad(terms.total.sum(), qv)
    return LossTerms(*(t.detach() for t in terms)), g


def ee_error_m(model: RobotModel, q: torch.Tensor, target: HumanFrames) -> torch.Tensor:
    """``(*b,)`` distance (m) from the last robot chain point to the target hand."""
    return (model.fk(q).p_root_chain[..., -1, :] - target.p_hand_m).norm(dim=-1)


def fk_targets(model: RobotModel, q: torch.Tensor, side: str = "right") -> HumanFrames:
    """Targets the robot reaches exactly at ``q`` ``(*b, dof)``: its shoulder, elbow and EE
    landmarks and the EE orientation. Used for tests, benchmarks and quality workloads."""
    p = model.link_positions(q, [model.shoulder_link, model.elbow_link, model.ee_link])
    quat = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(model.fk(q).R_root_ee))
    return HumanFrames(p[..., 0, :], p[..., 1, :], p[..., 2, :], quat, side)
