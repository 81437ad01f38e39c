"""Batched rotation helpers: quaternions are (w, x, y, z) inside the library unless named ``_xyzw``.

All functions take ``(*batch, ...)`` tensors and are differentiable with finite gradients
everywhere (no ``sqrt`` of a value that can reach zero on the selected branch).
"""

from __future__ import annotations

import numpy as np
import torch


def matrix_to_quat_wxyz(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(*b, 3, 3)`` -> unit quaternions ``(*b, 4)`` (w, x, y, z).

    Handles every case (trace > 0 or not) by taking the best-conditioned of the four
    standard formulas; the sign of the result is arbitrary (q and -q are the same rotation).
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # 4 * (component)^2 for w, x, y, z; the largest is >= 1 for a rotation matrix.
    sq = torch.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        dim=-1,
    )
    # Clamping keeps the unselected branches finite (and their gradients too).
    root = torch.sqrt(sq.clamp(min=0.1))  # 2 * |component| on the selected branch
    cand = torch.stack(
        [
            torch.stack([root[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], -1) / (2 * root[..., 0:1]),
            torch.stack([m21 - m12, root[..., 1] ** 2, m10 + m01, m02 + m20], -1) / (2 * root[..., 1:2]),
            torch.stack([m02 - m20, m10 + m01, root[..., 2] ** 2, m12 + m21], -1) / (2 * root[..., 2:3]),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, root[..., 3] ** 2], -1) / (2 * root[..., 3:4]),
        ],
        dim=-2,
    )  # (*b, 4 candidates, 4)
    best = sq.argmax(dim=-1)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    return torch.gather(cand, -2, idx).squeeze(-2)


def quat_xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., 3:4], q[..., 0:3]], dim=-1)


def quat_wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., 1:4], q[..., 0:1]], dim=-1)


def quat_conj_wxyz(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., 0:1], -q[..., 1:4]], dim=-1)


def quat_mul_wxyz(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a (x) b`` of ``(*b, 4)`` quaternions (w, x, y, z), broadcasting."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_wxyz_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(*b, 4)`` (w, x, y, z) -> rotation matrices ``(*b, 3, 3)``."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def rpy_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """URDF roll-pitch-yaw ``(*b, 3)`` (fixed axes X, Y, Z) -> ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    return torch.stack(
        [
            cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr,
        ],
        dim=-1,
    ).reshape(*rpy.shape[:-1], 3, 3)


def safe_norm(v: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Euclidean norm whose value is exact and whose gradient is 0 (not NaN) at v = 0.

    NaN inputs give NaN (a bad landmark must never turn into a distance of 0).
    """
    return safe_sqrt((v * v).sum(dim))


def safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """sqrt(x) for x >= 0 with gradient 0 (not inf/NaN) at x = 0; NaN stays NaN."""
    zero = x == 0
    return torch.where(zero, torch.zeros_like(x), torch.sqrt(torch.where(zero, torch.ones_like(x), x)))


def matrix_to_quat_xyzw_np(R) -> np.ndarray:
    """NumPy front end: rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` (x, y, z, w)."""
    q = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(torch.tensor(np.asarray(R, dtype=np.float64))))
    return (q / q.norm(dim=-1, keepdim=True)).numpy()


def quat_xyzw_to_matrix_np(q) -> np.ndarray:
    """NumPy front end: quaternions ``(..., 4)`` (x, y, z, w), normalised first -> ``(..., 3, 3)``."""
    t = torch.tensor(np.asarray(q, dtype=np.float64))
    return quat_wxyz_to_matrix(quat_xyzw_to_wxyz(t / t.norm(dim=-1, keepdim=True))).numpy()


_AXES = {"x": 0, "y": 1, "z": 2}


def tool_rotation(approach: str = "+x", grasp: str = "+y") -> np.ndarray:
    """The tool frame in the EE link's axes, ``R_ee_tool`` (3, 3): its x is the EE axis named by
    ``approach`` (the gripper's pointing direction, which follows the hand's x: wrist -> index
    knuckle), its y the axis named by ``grasp`` (the direction the fingers close along, which
    follows the hand's y), z = x cross y. Axes are ``[+-]x|y|z``, e.g. ``"+z"``, ``"-y"``."""

    def unit(name: str, what: str) -> np.ndarray:
        text = str(name).strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        axis = text.lstrip("+-")
        if axis not in _AXES or len(text) - len(axis) > 1:
            raise ValueError(f"tool {what} axis must be one of +x, -x, +y, -y, +z, -z; got {name!r}")
        v = np.zeros(3)
        v[_AXES[axis]] = sign
        return v

    x, y = unit(approach, "approach"), unit(grasp, "grasp")
    if abs(float(x @ y)) > 0:
        raise ValueError(f"tool approach axis {approach!r} and grasp axis {grasp!r} must be different axes")
    return np.stack([x, y, np.cross(x, y)], axis=1)
