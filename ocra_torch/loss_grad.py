"""The OCRA loss with its analytic derivatives with respect to the robot geometry, batched.

Same values as :func:`ocra_torch.loss.ocra_terms` (the same formulas, in the same order), plus
the derivatives of each term with respect to the robot chain points ``R_j`` and to a world
rotation ``delta`` of the EE (``R_ee <- exp([delta]x) R_ee``). ``ocra_torch.kinematics`` turns
those into ``dL/dq``. Notation as docs/loss.md; ``n`` chain distances, ``m`` chain points.

**Segment distance** ``d = |ap - t u|``, ``ap = p - a``, ``u = b - a``, ``t`` the clipped
projection. Where ``t`` is interior, ``(ap - t u) . u = 0``, so ``t``'s own variation drops
out; where it is clipped it is constant. With ``nh = (ap - t u) / d`` (0 at ``d = 0``):

    dd/dp = nh,    dd/da = -(1 - t) nh,    dd/db = -t nh

**Soft minima** ``cd = softmin(d_1..d_S)``: ``dcd/dd_i = softmax(-k d)_i`` (log-sum-exp) and
``(cd / d_i)^(p+1)`` (power mean; 0 where ``d_i = 0``, whose own ``dd`` is 0 there anyway).

**Aggregate and normalisation.** ``l = len(H) + len(R) + 1e-8`` with
``dl/dR_k = uh_{k-1} - uh_k`` (``uh_k`` the unit vector of robot segment k).
``eps_s = sum cd / l`` (reference) or ``sqrt(n) |cd| / l`` (exact), ``eps_ee = |R_m - h| / l``:

    deps_s  = sum_j c_j dcd_j - (eps_s / l) dl,    c_j = 1/l  |  sqrt(n) cd_j / (|cd| l)
    deps_ee = nh_ee / l (at R_m) - (eps_ee / l) dl

**Orientation.** ``Qd = q_ee (x) conj(t) = (w, v)``; a world rotation ``delta`` of the EE gives
``dQd = 1/2 (0, delta) (x) Qd``, so ``dw = -v.delta / 2`` and ``d(|v|^2) = w v.delta``. With
``x = |w|``, ``y = |v|`` (reference: ``sqrt(max(|v|^2, 1e-12))``, flat below the clamp) and
``eps_o = 2 atan2(y, x) / pi``:

    deps_o/ddelta = (2/pi) (x dy - y dx) / (x^2 + y^2),  dy = w v / (2 y),  dx = -sign(w) v / 2

which is ``sign(w) v / (pi |v|)`` away from the clamp; ``sign(0) = 0`` matches torch's ``abs'(0)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from .loss import LossConfig, LossTerms
from .rotations import matrix_to_quat_wxyz, quat_conj_wxyz, quat_mul_wxyz, quat_xyzw_to_wxyz, safe_norm, safe_sqrt


class GeometryGrad(NamedTuple):
    """Loss terms ``(N,)`` and their derivatives with respect to the robot geometry."""

    terms: LossTerms
    deps_s_dR: torch.Tensor  # (N, m, 3)
    deps_ee_dR: torch.Tensor  # (N, m, 3)
    deps_o_drot: torch.Tensor  # (N, 3) per unit world rotation of the EE
    cd: torch.Tensor  # (N, n) chain distances
    length: torch.Tensor  # (N,) l


def _unit(v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """``v / n`` with 0 where ``n == 0`` (the subgradient that safe_norm's gradient uses)."""
    zero = n == 0
    return torch.where(zero[..., None], torch.zeros_like(v), v / torch.where(zero, torch.ones_like(n), n)[..., None])


def _segments(p: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Distances ``(N, np, S)`` from points ``p`` ``(N, np, 3)`` to the segments of ``P`` ``(N, S+1, 3)``,
    the clipped projections ``t`` and the unit vectors ``nh`` ``(N, np, S, 3)`` (as loss.segment_distances)."""
    a = P[..., :-1, :].unsqueeze(-3)
    u = (P[..., 1:, :] - P[..., :-1, :]).unsqueeze(-3)
    ap = p.unsqueeze(-2) - a
    uu = (u * u).sum(-1)
    short = uu <= 1e-6
    t = torch.where(short, 0.0, ((ap * u).sum(-1) / torch.where(short, torch.ones_like(uu), uu)).clamp(0.0, 1.0))
    v = ap - t.unsqueeze(-1) * u
    d = safe_norm(v)
    return d, t, _unit(v, d)


def _softmin(d: torch.Tensor, cfg: LossConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft minimum over the last axis and its weights ``dcd/dd`` (as loss.softmin_*)."""
    if cfg.kind == "reference":
        k = cfg.softmin_k_per_m
        cd = -torch.logsumexp(-k * d, dim=-1) / k
        return cd, torch.softmax(-k * d, dim=-1)
    p = cfg.softmin_power
    m = d.min(dim=-1, keepdim=True).values
    zero = d == 0
    r = torch.where(zero, torch.ones_like(d), m / torch.where(zero, torch.ones_like(d), d))
    s = (r**p).sum(-1)
    cd = m.squeeze(-1) * s ** (-1.0 / p)
    w = torch.where(zero, torch.zeros_like(d), (r * s[..., None] ** (-1.0 / p)) ** (p + 1))
    return cd, w


def geometry_grad(
    R: torch.Tensor,
    R_ee: torch.Tensor,
    s: torch.Tensor,
    e: torch.Tensor,
    h: torch.Tensor,
    t_xyzw: torch.Tensor,
    cfg: LossConfig,
) -> GeometryGrad:
    """Terms and geometry derivatives for chain points ``R`` ``(N, m, 3)``, EE rotation ``(N, 3, 3)``
    and targets ``(N, 3)`` / ``(N, 4)`` (all one batch axis)."""
    N, m, _ = R.shape
    H = torch.stack([s, e, h], dim=-2)
    segH = H[:, 1:] - H[:, :-1]
    segR = R[:, 1:] - R[:, :-1]
    lenH = safe_norm(segH)
    lenR = safe_norm(segR)
    length = lenH.sum(-1) + lenR.sum(-1) + 1e-8
    uR = _unit(segR, lenR)  # (N, m-1, 3)
    zero3 = R.new_zeros(N, 1, 3)
    dl_dR = torch.cat([zero3, uR], 1) - torch.cat([uR, zero3], 1)

    d1, t1, n1 = _segments(H[:, 1:], R)  # elbow, hand -> robot segments: (N, 2, m-1)
    d2, _, n2 = _segments(R, H)  # robot points -> human segments: (N, m, 2)
    cd1, w1 = _softmin(d1, cfg)
    cd2, w2 = _softmin(d2, cfg)
    cd = torch.cat([cd1, cd2], dim=-1)  # (N, n)
    n = cd.shape[-1]
    # d cd_{e,h} / dR: segment i pulls R_i by -(1-t) nh and R_{i+1} by -t nh.
    a_lo = -(w1 * (1 - t1))[..., None] * n1
    a_hi = -(w1 * t1)[..., None] * n1
    z2 = R.new_zeros(N, 2, 1, 3)
    dcd1_dR = torch.cat([a_lo, z2], 2) + torch.cat([z2, a_hi], 2)  # (N, 2, m, 3)
    dcd2_self = (w2[..., None] * n2).sum(-2)  # (N, m, 3): d cd_{r_j} / d R_j

    if cfg.kind == "reference":
        eps_s = cd.sum(-1) / length
        c = (1.0 / length)[:, None].expand(N, n)
    else:
        ncd = safe_norm(cd)
        eps_s = ncd * math.sqrt(n) / length
        c = math.sqrt(n) * cd / torch.where(ncd == 0, torch.ones_like(ncd), ncd)[:, None] / length[:, None]
        c = torch.where((ncd == 0)[:, None], torch.zeros_like(c), c)
    deps_s_dR = (c[:, :2, None, None] * dcd1_dR).sum(1) + c[:, 2:, None] * dcd2_self - (eps_s / length)[:, None, None] * dl_dR

    ee = R[:, -1] - h
    dee = safe_norm(ee)
    eps_ee = dee / length
    deps_ee_dR = -(eps_ee / length)[:, None, None] * dl_dR
    deps_ee_dR = deps_ee_dR + torch.cat([R.new_zeros(N, m - 1, 3), (_unit(ee, dee) / length[:, None])[:, None]], 1)

    q_r = matrix_to_quat_wxyz(R_ee)
    Qd = quat_mul_wxyz(q_r, quat_conj_wxyz(quat_xyzw_to_wxyz(t_xyzw)))
    w, v = Qd[..., 0], Qd[..., 1:]
    v2 = (v**2).sum(-1)
    if cfg.kind == "reference":
        y = torch.sqrt(v2.clamp(min=1e-12))
        live = v2 >= 1e-12
    else:
        y = safe_sqrt(v2)
        live = v2 != 0
    x = w.abs()
    eps_o = 2.0 * torch.atan2(y, x) / math.pi
    cy = torch.where(live, w / (2 * torch.where(live, y, torch.ones_like(y))), torch.zeros_like(y))
    coef = (2.0 / math.pi) * (x * cy + 0.5 * y * torch.sign(w)) / (x * x + y * y)
    deps_o_drot = coef[:, None] * v

    total = cfg.alpha * eps_s**2 + cfg.beta * eps_o**2 + cfg.gamma * eps_ee**2
    return GeometryGrad(LossTerms(total, eps_s, eps_o, eps_ee), deps_s_dR, deps_ee_dR, deps_o_drot, cd, length)


def total_geometry_grad(g: GeometryGrad, cfg: LossConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``(dL/dR (N, m, 3), rho (N, 3))`` of ``L = alpha eps_s^2 + beta eps_o^2 + gamma eps_ee^2``."""
    tm = g.terms
    g_R = (2 * cfg.alpha * tm.eps_s)[:, None, None] * g.deps_s_dR + (2 * cfg.gamma * tm.eps_ee)[:, None, None] * g.deps_ee_dR
    rho = (2 * cfg.beta * tm.eps_o)[:, None] * g.deps_o_drot
    return g_R, rho
