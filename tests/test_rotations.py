"""Tests for ocra_torch.model.rotations.

Truth: quaternions built from axis-angle by hand, Rodrigues matrices from
tests/reference_fk.py, and scipy's Rotation for the numpy front ends.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from reference_fk import axis_angle_to_matrix, rot_x, rot_y, rot_z
from ocra_torch.model.rotations import (
    matrix_to_quat_wxyz,
    matrix_to_quat_xyzw_np,
    quat_conj_wxyz,
    quat_mul_wxyz,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_matrix_np,
    quat_xyzw_to_wxyz,
    rpy_to_matrix,
    safe_norm,
)

F64 = torch.float64


def random_axes(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def axis_angle_cases(axes: np.ndarray, angles: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(R (n, 3, 3), q_wxyz (n, 4)) from unit axes and angles, independently of the module."""
    R = np.stack([axis_angle_to_matrix(a, t) for a, t in zip(axes, angles)])
    q = np.concatenate([np.cos(angles / 2)[:, None], np.sin(angles / 2)[:, None] * axes], axis=1)
    return torch.tensor(R, dtype=F64), torch.tensor(q, dtype=F64)


def assert_same_quat(q: torch.Tensor, q_true: torch.Tensor, atol: float = 1e-12) -> None:
    """Equal up to the sign of each quaternion (q and -q are one rotation)."""
    sign = torch.where((q * q_true).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    torch.testing.assert_close(q * sign, q_true, rtol=0, atol=atol)


def half_turns() -> tuple[torch.Tensor, torch.Tensor]:
    axes = np.concatenate([np.eye(3), -np.eye(3), random_axes(np.random.default_rng(7), 20)])
    return axis_angle_cases(axes, np.full(len(axes), math.pi))


# ------------------------------------------------------------------ matrix -> quaternion


def test_matrix_to_quat_random_rotations():
    rng = np.random.default_rng(0)
    R, q_true = axis_angle_cases(random_axes(rng, 500), rng.uniform(0, math.pi, 500))
    q = matrix_to_quat_wxyz(R)
    assert q.shape == (500, 4) and q.dtype == F64
    assert_same_quat(q, q_true)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(500, dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(quat_wxyz_to_matrix(q), R, rtol=0, atol=1e-12)


@pytest.mark.parametrize("angle_range", [(2 * math.pi / 3, math.pi), (math.pi - 1e-6, math.pi)])
def test_matrix_to_quat_trace_not_positive(angle_range):
    # trace R = 1 + 2 cos(angle) <= 0 for angles >= 120 degrees: the w-branch is not usable.
    rng = np.random.default_rng(1)
    R, q_true = axis_angle_cases(random_axes(rng, 300), rng.uniform(*angle_range, 300))
    assert (R.diagonal(dim1=-2, dim2=-1).sum(-1) <= 1e-12).all()
    q = matrix_to_quat_wxyz(R)
    assert_same_quat(q, q_true)
    torch.testing.assert_close(quat_wxyz_to_matrix(q), R, rtol=0, atol=1e-12)


def test_matrix_to_quat_half_turns():
    R, q_true = half_turns()
    q = matrix_to_quat_wxyz(R)
    assert_same_quat(q, q_true)
    assert q[:, 0].abs().max() < 1e-12  # w = cos(pi / 2) = 0
    torch.testing.assert_close(quat_wxyz_to_matrix(q), R, rtol=0, atol=1e-12)
    # Spelled out: 180 degrees about x, y, z.
    for i, R_axis in enumerate((rot_x(math.pi), rot_y(math.pi), rot_z(math.pi))):
        expected = torch.zeros(4, dtype=F64)
        expected[1 + i] = 1.0
        assert_same_quat(matrix_to_quat_wxyz(torch.tensor(R_axis))[None], expected[None])


def test_matrix_to_quat_batch_shapes_and_identity():
    rng = np.random.default_rng(2)
    R, q_true = axis_angle_cases(random_axes(rng, 24), rng.uniform(0, math.pi, 24))
    q = matrix_to_quat_wxyz(R.reshape(2, 3, 4, 3, 3))
    assert q.shape == (2, 3, 4, 4)
    assert_same_quat(q.reshape(24, 4), q_true)
    torch.testing.assert_close(
        matrix_to_quat_wxyz(torch.eye(3, dtype=F64)), torch.tensor([1.0, 0, 0, 0], dtype=F64), rtol=0, atol=0
    )


def _jvp_along(R0: torch.Tensor, k: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """q(R0) and dq/dt of q(R0 exp(t [k]x)) at t = 0, through autograd."""
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=F64)
    q0, dq = torch.autograd.functional.jvp(matrix_to_quat_wxyz, R0, R0 @ K)
    return q0, dq


@pytest.mark.parametrize("case", ["identity", "half_x", "half_y", "half_z", "half_random"])
def test_matrix_to_quat_gradients_finite_and_right(case):
    axis = {
        "identity": np.array([1.0, 0, 0]),
        "half_x": np.array([1.0, 0, 0]),
        "half_y": np.array([0, 1.0, 0]),
        "half_z": np.array([0, 0, 1.0]),
        "half_random": random_axes(np.random.default_rng(3), 1)[0],
    }[case]
    angle = 0.0 if case == "identity" else math.pi
    R0 = torch.tensor(axis_angle_to_matrix(axis, angle), dtype=F64, requires_grad=True)
    q = matrix_to_quat_wxyz(R0)
    (g,) = torch.autograd.grad((q * torch.tensor([0.3, -0.5, 0.7, 1.1], dtype=F64)).sum(), R0)
    assert torch.isfinite(g).all()
    # Along any tangent direction: d/dt q(R0 exp(t k)) = q0 (x) (0, k / 2).
    for k in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), np.array([0.3, -0.8, 0.5])):
        q0, dq = _jvp_along(R0.detach(), k)
        assert torch.isfinite(dq).all()
        expected = quat_mul_wxyz(q0, torch.tensor([0.0, *(k / 2)], dtype=F64))
        torch.testing.assert_close(dq, expected, rtol=0, atol=1e-10)


# ------------------------------------------------------------------ quaternion algebra


def test_quat_wxyz_to_matrix_matches_rodrigues():
    rng = np.random.default_rng(4)
    R, q_true = axis_angle_cases(random_axes(rng, 100), rng.uniform(-math.pi, math.pi, 100))
    torch.testing.assert_close(quat_wxyz_to_matrix(q_true), R, rtol=0, atol=1e-14)
    torch.testing.assert_close(quat_wxyz_to_matrix(-q_true), R, rtol=0, atol=1e-14)


def test_quat_mul_matches_matrix_product():
    rng = np.random.default_rng(5)
    Ra, qa = axis_angle_cases(random_axes(rng, 50), rng.uniform(0, math.pi, 50))
    Rb, qb = axis_angle_cases(random_axes(rng, 50), rng.uniform(0, math.pi, 50))
    torch.testing.assert_close(quat_wxyz_to_matrix(quat_mul_wxyz(qa, qb)), Ra @ Rb, rtol=0, atol=1e-13)
    # Broadcasting: (5, 1, 4) x (1, 10, 4) -> (5, 10, 4).
    ab = quat_mul_wxyz(qa[:5, None], qb[None, :10])
    assert ab.shape == (5, 10, 4)
    torch.testing.assert_close(quat_wxyz_to_matrix(ab), Ra[:5, None] @ Rb[None, :10], rtol=0, atol=1e-13)
    # Hamilton's rules: i j = k, j i = -k.
    i, j = torch.tensor([0.0, 1, 0, 0], dtype=F64), torch.tensor([0.0, 0, 1, 0], dtype=F64)
    torch.testing.assert_close(quat_mul_wxyz(i, j), torch.tensor([0.0, 0, 0, 1], dtype=F64), rtol=0, atol=0)
    torch.testing.assert_close(quat_mul_wxyz(j, i), torch.tensor([0.0, 0, 0, -1], dtype=F64), rtol=0, atol=0)


def test_quat_conj_and_layout_swaps():
    rng = np.random.default_rng(6)
    _, q = axis_angle_cases(random_axes(rng, 20), rng.uniform(0, math.pi, 20))
    identity = torch.tensor([1.0, 0, 0, 0], dtype=F64).expand(20, 4)
    torch.testing.assert_close(quat_mul_wxyz(q, quat_conj_wxyz(q)), identity, rtol=0, atol=1e-15)
    xyzw = quat_wxyz_to_xyzw(q)
    torch.testing.assert_close(xyzw, torch.cat([q[:, 1:], q[:, :1]], dim=-1), rtol=0, atol=0)
    torch.testing.assert_close(quat_xyzw_to_wxyz(xyzw), q, rtol=0, atol=0)


def test_rpy_to_matrix_is_urdf_convention():
    rng = np.random.default_rng(8)
    rpy = rng.uniform(-math.pi, math.pi, size=(2, 25, 3))
    R = rpy_to_matrix(torch.tensor(rpy, dtype=F64))
    assert R.shape == (2, 25, 3, 3)
    expected = np.array([[rot_z(y) @ rot_y(p) @ rot_x(r) for r, p, y in batch] for batch in rpy])
    np.testing.assert_allclose(R.numpy(), expected, rtol=0, atol=1e-14)
    # Not the other order (a convention test that can fail).
    assert not np.allclose(R.numpy()[0, 0], rot_x(rpy[0, 0, 0]) @ rot_y(rpy[0, 0, 1]) @ rot_z(rpy[0, 0, 2]))


# ------------------------------------------------------------------ safe_norm


def test_safe_norm_value_and_gradient():
    v = torch.randn(4, 6, 3, dtype=F64, generator=torch.Generator().manual_seed(0), requires_grad=True)
    n = safe_norm(v)
    assert n.shape == (4, 6)
    torch.testing.assert_close(n, torch.linalg.norm(v, dim=-1), rtol=1e-15, atol=0)
    (g,) = torch.autograd.grad(n.sum(), v)
    torch.testing.assert_close(g, v.detach() / torch.linalg.norm(v.detach(), dim=-1, keepdim=True), rtol=1e-13, atol=0)
    torch.testing.assert_close(safe_norm(v.detach(), dim=0), torch.linalg.norm(v.detach(), dim=0), rtol=1e-15, atol=0)


def test_safe_norm_at_zero():
    v = torch.zeros(5, 3, dtype=F64, requires_grad=True)
    n = safe_norm(v)
    assert torch.equal(n, torch.zeros(5, dtype=F64))
    (g,) = torch.autograd.grad(n.sum(), v)
    assert torch.equal(g, torch.zeros(5, 3, dtype=F64))  # 0, not NaN
    # Mixed batch: zero rows get 0 gradients, the others the usual ones.
    w = torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 4.0]], dtype=F64, requires_grad=True)
    (gw,) = torch.autograd.grad(safe_norm(w).sum(), w)
    torch.testing.assert_close(gw, torch.tensor([[0.0, 0, 0], [0.6, 0, 0.8]], dtype=F64), rtol=0, atol=1e-15)
    assert safe_norm(w).tolist() == [0.0, 5.0]


# ------------------------------------------------------------------ numpy front ends


def test_numpy_matrix_to_quat_xyzw_matches_scipy():
    rng = np.random.default_rng(9)
    R_half, _ = half_turns()
    R_rand, _ = axis_angle_cases(random_axes(rng, 100), rng.uniform(0, math.pi, 100))
    R = np.concatenate([R_rand.numpy(), R_half.numpy()])
    q = matrix_to_quat_xyzw_np(R)
    assert isinstance(q, np.ndarray) and q.shape == (len(R), 4) and q.dtype == np.float64
    q_true = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
    sign = np.where((q * q_true).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(q * sign, q_true, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, rtol=0, atol=1e-15)
    # Plain nested lists and a batch shape are accepted.
    assert matrix_to_quat_xyzw_np(R.reshape(2, -1, 3, 3)).shape == (2, len(R) // 2, 4)
    np.testing.assert_allclose(matrix_to_quat_xyzw_np(np.eye(3).tolist()), [0.0, 0.0, 0.0, 1.0], atol=0)


def test_numpy_quat_xyzw_to_matrix_normalises():
    rng = np.random.default_rng(10)
    q = rng.normal(size=(50, 4))
    R = quat_xyzw_to_matrix_np(3.7 * q)  # not unit: normalised first
    assert isinstance(R, np.ndarray) and R.shape == (50, 3, 3)
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(quat_xyzw_to_matrix_np(matrix_to_quat_xyzw_np(R)), R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_matrix_np([0.0, 0.0, 1.0, 0.0]), rot_z(math.pi), atol=1e-15)
