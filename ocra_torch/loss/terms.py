"""The OCRA loss, batched: joint vectors ``(*b, dof)`` -> loss terms ``(*b,)``.

Two variants share the three terms and the weights (docs/loss.md has the maths):

- ``reference``: exactly the reference system's loss (SPEC section 4): a log-sum-exp soft
  minimum with sharpness k per metre, and ``max(|v|^2, 1e-12)`` in the orientation term.
  Its minimum is not at an exact match (the soft minimum is biased by up to ln(n)/k).
- ``exact`` (default): the soft minimum is a power mean of the segment distances,
  ``(sum_i d_i^-p)^(-1/p)``, which is 0 exactly when a distance is 0 and never exceeds the
  hard minimum, and the orientation term is exactly 0 at identity. On a reachable target
  the exact match has loss 0: the global minimum.

Norms use :func:`safe_norm`, so gradients are finite everywhere, including at zero-length
segments and at exact matches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import torch

from ..model.rotations import matrix_to_quat_wxyz, quat_conj_wxyz, quat_mul_wxyz, quat_xyzw_to_wxyz, safe_norm, safe_sqrt

LOSS_KINDS = ("exact", "reference")


@dataclass(frozen=True)
class LossConfig:
    """Weights and soft-minimum settings. Defaults are the reference rx200 weights."""

    kind: str = "exact"
    alpha: float = 0.67  # chain-shape term weight
    beta: float = 0.33  # orientation term weight
    gamma: float = 1.34  # EE position term weight (2 * alpha in the reference)
    softmin_k_per_m: float = 10.0  # reference log-sum-exp sharpness (1/m)
    softmin_power: float = 6.0  # exact variant's power-mean exponent p

    def __post_init__(self) -> None:
        if self.kind not in LOSS_KINDS:
            raise ValueError(f"loss kind {self.kind!r} is not one of {LOSS_KINDS}")
        for name in ("alpha", "beta", "gamma"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"loss weight {name} must be finite and >= 0, got {getattr(self, name)}")
        if not (self.softmin_k_per_m > 0 and math.isfinite(self.softmin_k_per_m)):
            raise ValueError(f"softmin_k_per_m must be finite and > 0, got {self.softmin_k_per_m}")
        if not self.softmin_power >= 1:
            raise ValueError(f"softmin_power must be >= 1, got {self.softmin_power}")

    def with_weights(self, weights) -> "LossConfig":
        """This config with the weights ``(alpha, beta, gamma)`` (None: unchanged)."""
        if weights is None:
            return self
        if len(weights) != 3:
            raise ValueError(f"loss weights are (alpha, beta, gamma): three numbers, got {tuple(weights)}")
        alpha, beta, gamma = (float(w) for w in weights)
        return replace(self, alpha=alpha, beta=beta, gamma=gamma)


class LossTerms(NamedTuple):
    """Each ``(*b,)``. ``total = alpha eps_s^2 + beta eps_o^2 + gamma eps_ee^2``."""

    total: torch.Tensor
    eps_s: torch.Tensor  # chain-shape term (normalised by the chain lengths)
    eps_o: torch.Tensor  # orientation error / pi, in [0, 1]
    eps_ee: torch.Tensor  # EE-to-hand distance / chain lengths


def segment_distances(p: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """Distances from points ``(*b, n, 3)`` to each segment of polyline ``P`` ``(*b, m, 3)`` -> ``(*b, n, m-1)``.

    As the reference: the projection parameter is clipped to [0, 1], and a segment shorter
    than 1e-3 m (``|u|^2 <= 1e-6``) measures from its start point.
    """
    a = P[..., :-1, :].unsqueeze(-3)  # (*b, 1, m-1, 3)
    u = (P[..., 1:, :] - P[..., :-1, :]).unsqueeze(-3)
    ap = p.unsqueeze(-2) - a  # (*b, n, m-1, 3)
    uu = (u * u).sum(-1)
    short = uu <= 1e-6  # written so that a NaN segment stays NaN
    t = torch.where(short, 0.0, ((ap * u).sum(-1) / torch.where(short, torch.ones_like(uu), uu)).clamp(0.0, 1.0))
    return safe_norm(ap - t.unsqueeze(-1) * u)


def softmin_reference(d: torch.Tensor, k_per_m: float) -> torch.Tensor:
    """``-(1/k) log sum exp(-k d)`` over the last axis (biased low by up to ln(n)/k)."""
    return -torch.logsumexp(-k_per_m * d, dim=-1) / k_per_m


def softmin_exact(d: torch.Tensor, power: float) -> torch.Tensor:
    """Power-mean soft minimum ``(sum d_i^-p)^(-1/p)`` over the last axis.

    In ``[n^(-1/p) min d, min d]``; exactly 0 when some ``d_i`` is 0. Evaluated as
    ``m (sum (m/d_i)^p)^(-1/p)`` with ``m = min d``, which is the same function for any
    ``m > 0`` and finite (with finite gradients) when distances reach 0.
    """
    m = d.min(dim=-1, keepdim=True).values
    zero = d == 0
    r = torch.where(zero, torch.ones_like(d), m / torch.where(zero, torch.ones_like(d), d))
    return m.squeeze(-1) * (r**power).sum(-1) ** (-1.0 / power)


def polyline_length(P: torch.Tensor) -> torch.Tensor:
    return safe_norm(P[..., 1:, :] - P[..., :-1, :]).sum(-1)


def ocra_terms(
    p_root_chain: torch.Tensor,
    R_root_ee: torch.Tensor,
    p_root_shoulder: torch.Tensor,
    p_root_elbow: torch.Tensor,
    p_root_hand: torch.Tensor,
    quat_root_hand_xyzw: torch.Tensor,
    cfg: LossConfig,
) -> LossTerms:
    """Loss terms from robot geometry and human targets, broadcasting over batch axes.

    ``p_root_chain`` ``(*b, m, 3)`` robot chain points; ``R_root_ee`` ``(*b, 3, 3)``;
    targets ``(*b, 3)`` m and ``(*b, 4)`` unit quaternion (x, y, z, w), all in the root frame.
    """
    H = torch.stack(torch.broadcast_tensors(p_root_shoulder, p_root_elbow, p_root_hand), dim=-2)
    R = p_root_chain
    batch = torch.broadcast_shapes(H.shape[:-2], R.shape[:-2])
    H = H.expand(*batch, 3, 3)
    R = R.expand(*batch, *R.shape[-2:])
    if cfg.kind == "reference":
        softmin = lambda d: softmin_reference(d, cfg.softmin_k_per_m)  # noqa: E731
    else:
        softmin = lambda d: softmin_exact(d, cfg.softmin_power)  # noqa: E731

    length = polyline_length(H) + polyline_length(R) + 1e-8
    human_to_robot = softmin(segment_distances(H[..., 1:, :], R))  # elbow and hand
    robot_to_human = softmin(segment_distances(R, H))  # every robot chain point
    cd = torch.cat([human_to_robot, robot_to_human], dim=-1)
    if cfg.kind == "reference":
        eps_s = cd.sum(-1) / length
    else:
        # Root-sum-square aggregate, scaled by sqrt(n) so it equals the sum when all
        # distances are equal: its square is smooth at an exact match, where the square of
        # a sum of norms has kinks that stall quasi-Newton convergence.
        eps_s = safe_norm(cd) * math.sqrt(cd.shape[-1]) / length

    q_r = matrix_to_quat_wxyz(R_root_ee)
    q_t = quat_xyzw_to_wxyz(quat_root_hand_xyzw)
    Qd = quat_mul_wxyz(q_r, quat_conj_wxyz(q_t))
    v2 = (Qd[..., 1:] ** 2).sum(-1)
    if cfg.kind == "reference":
        v = torch.sqrt(v2.clamp(min=1e-12))
    else:
        v = safe_sqrt(v2)
    eps_o = 2.0 * torch.atan2(v, Qd[..., 0].abs()) / math.pi

    eps_ee = safe_norm(R[..., -1, :] - H[..., 2, :]) / length
    total = cfg.alpha * eps_s**2 + cfg.beta * eps_o**2 + cfg.gamma * eps_ee**2
    return LossTerms(total, eps_s, eps_o.expand(batch), eps_ee)
