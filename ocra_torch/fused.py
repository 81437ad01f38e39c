"""FK + OCRA loss + analytic gradient in one batched pass, without autograd.

``loss_and_grad`` chains :mod:`ocra_torch.kinematics` (FK and its Jacobian products) with
:mod:`ocra_torch.loss_grad` (the loss's derivatives with respect to the geometry):

    dL/dq = A^T [ w_i . ( sum_{j below i} (R_j - o_i) x dL/dR_j + rho ) ]_i

It gives the same loss values as ``ocra_terms`` on ``model.fk`` and the gradient autograd
would give, for a fraction of the operations (no graph, no backward pass). ``FusedLoss`` wraps
it as an autograd function, so :func:`ocra_torch.objective.ocra_loss` is differentiable with
this gradient; ``residual_jacobian`` gives the Jacobian of the loss as a sum of squares
(Gauss-Newton / Levenberg-Marquardt solvers).
"""

from __future__ import annotations

import math

import torch

from .human import HumanFrames
from .loss import LossConfig, LossTerms
from .loss_grad import GeometryGrad, geometry_grad, total_geometry_grad
from .robot import RobotModel


def flat_targets(target: HumanFrames, batch: torch.Size, n: int) -> tuple[torch.Tensor, ...]:
    """Target fields broadcast to ``batch`` and flattened to ``(n, 3)`` / ``(n, 4)``."""
    return tuple(
        a.expand(*batch, a.shape[-1]).reshape(n, a.shape[-1])
        for a in (target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, target.quat_hand_xyzw)
    )


def _geometry(model: RobotModel, q: torch.Tensor, tg: tuple[torch.Tensor, ...], cfg: LossConfig):
    poses = model.chain.poses(q)
    frames = model._chain_frames
    gg = geometry_grad(poses.p_frames[:, list(frames)], poses.R_ee, *tg, cfg)
    return poses, frames, gg


def loss_and_grad(model: RobotModel, q: torch.Tensor, tg: tuple[torch.Tensor, ...], cfg: LossConfig) -> tuple[LossTerms, torch.Tensor]:
    """Loss terms ``(N,)`` and ``dL/dq`` ``(N, dof)`` of ``q`` ``(N, dof)`` against flat targets
    (:func:`flat_targets`). No autograd graph is built."""
    with torch.no_grad():
        poses, frames, gg = _geometry(model, q, tg, cfg)
        g_R, rho = total_geometry_grad(gg, cfg)
        return gg.terms, model.chain.vjp(poses, frames, g_R, rho)


def term_gradients(model: RobotModel, poses, frames, gg: GeometryGrad, a_s, a_o, a_ee) -> torch.Tensor:
    """``sum_k a_k d eps_k / dq`` ``(N, dof)`` for per-frame coefficients ``a_k`` ``(N,)``."""
    g_R = a_s[:, None, None] * gg.deps_s_dR + a_ee[:, None, None] * gg.deps_ee_dR
    return model.chain.vjp(poses, frames, g_R, a_o[:, None] * gg.deps_o_drot)


class FusedLoss(torch.autograd.Function):
    """``(q (N, dof), *flat targets) -> (total, eps_s, eps_o, eps_ee)``; gradient with respect to ``q`` only."""

    @staticmethod
    def forward(ctx, q, s, e, h, t, model: RobotModel, cfg: LossConfig):  # noqa: D102
        poses, frames, gg = _geometry(model, q, (s, e, h, t), cfg)
        ctx.saved = (model, cfg, poses, frames, gg)
        tm = gg.terms
        return tm.total, tm.eps_s, tm.eps_o, tm.eps_ee

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_total, g_s, g_o, g_ee):  # noqa: D102
        model, cfg, poses, frames, gg = ctx.saved
        tm = gg.terms
        a_s = 2 * cfg.alpha * tm.eps_s * g_total + g_s
        a_o = 2 * cfg.beta * tm.eps_o * g_total + g_o
        a_ee = 2 * cfg.gamma * tm.eps_ee * g_total + g_ee
        dq = term_gradients(model, poses, frames, gg, a_s, a_o, a_ee)
        return dq, None, None, None, None, None, None


def fused_terms(model: RobotModel, q: torch.Tensor, target: HumanFrames, cfg: LossConfig) -> LossTerms:
    """:func:`ocra_torch.objective.ocra_loss` through :class:`FusedLoss` (``q`` ``(*b, dof)``)."""
    batch = torch.broadcast_shapes(q.shape[:-1], target.batch_shape)
    n = math.prod(batch)
    qf = q.expand(*batch, q.shape[-1]).reshape(n, q.shape[-1])
    tg = flat_targets(target, batch, n)
    out = FusedLoss.apply(qf, *tg, model, cfg)
    return LossTerms(*(x.reshape(batch) for x in out))
