"""Forward kinematics of a serial chain as a batched chain product: the one torch FK.

The chain is the list of frames a :class:`~ocra_torch.model.robot.RobotModel` keeps on the root -> EE
path: frame 0 is the root, frame k has the fixed transform ``F_k = (R_F, p_F)`` from frame k-1
to its joint and, for a moving joint, a motion about / along the unit axis ``a_k``:

    T_k = T_{k-1} F_k M_k(theta_k),   M = Rot(a, theta) (revolute) | Trans(a theta) (prismatic) | I

**Axis alignment.** For every frame pick a rotation ``C_k`` with ``C_k e_z = a_k`` (a signed
permutation, exact in floating point, when ``a_k`` is a coordinate axis) and carry the
*aligned* rotation ``Rt_k = R_k C_k`` instead of ``R_k``. Since ``Rot(a, theta) = C Rz(theta) C^T``:

    Rt_k = Rt_{k-1} G_k Rz(theta_k),        G_k = C_{k-1}^T R_F C_k      (constant)
    p_k  = p_{k-1} + Rt_{k-1} pt_k  [+ theta_k Rt_k e_z if prismatic],  pt_k = C_{k-1}^T p_F

so each joint costs one product with a constant 3x3 matrix and a mix of two columns by
``cos theta, sin theta``; the world axis of joint k is the third column of ``Rt_k`` and the
link rotation is ``R_k = Rt_k C_k^T``.

The gradient is autograd's, through these plain tensor operations (``ocra_torch.loss.objective``);
the native C kernel (``ocra_torch.native``) evaluates the same chain product with its own
hand-written gradient and is tested against autograd (tests/test_kinematics_native.py).

**Why not pytorch-kinematics' FK.** pytorch-kinematics parses the URDF (``ocra_torch.model.urdf``),
but its FK keeps joint origins in float32 (1e-7 m off in float64, where parity needs 1e-10)
and, measured with ``python bench/pk_fk.py`` (float64, one thread, 2-core x86 VM, 2026-12-17),
is slower at the batch sizes that matter: FK + autograd gradient of the path links 3.6x (rx200)
and 2.5x (panda) slower at B=1024, 4.2x / 3.6x at B=8192 (FK alone 7-12x at B=8192); at B=1
it is 1.2x / 2x faster with the gradient, but the live path runs the native kernel there.
``tests/test_kinematics_pk.py`` checks this chain against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np
import torch

FIXED, REVOLUTE, PRISMATIC = 0, 1, 2
_KINDS = {"fixed": FIXED, "revolute": REVOLUTE, "prismatic": PRISMATIC}


def align_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation ``C`` (3, 3) with ``C @ e_z = axis`` (unit); exact 0 / +-1 entries for coordinate axes."""
    z = np.asarray(axis, dtype=np.float64)
    if np.array_equal(z, [0.0, 0.0, 1.0]):
        return np.eye(3)
    e = np.zeros(3)
    e[int(np.argmin(np.abs(z)))] = 1.0  # the coordinate axis least aligned with z
    x = np.cross(e, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class ChainSpec:
    """The constants of a serial chain, float64 numpy, frame 0 the root.

    ``kind[k]``: FIXED / REVOLUTE / PRISMATIC; ``theta_index[k]``: index of frame k's joint in
    the path joint values theta (-1 for fixed frames); ``G[k]``, ``pt[k]``: the aligned fixed
    transform of frame k (module docstring; unused for k = 0); ``C[k]``: its axis alignment.
    ``A``, ``b``: ``theta = A q + b``. ``names``: the frames' link names.
    """

    names: tuple[str, ...]
    kind: tuple[int, ...]
    theta_index: tuple[int, ...]
    G: np.ndarray  # (F, 3, 3)
    pt: np.ndarray  # (F, 3)
    C: np.ndarray  # (F, 3, 3)
    A: np.ndarray  # (n_theta, dof)
    b: np.ndarray  # (n_theta,)
    # the tool frame in the EE link's axes (x the approach axis, y the grasp axis): FK's EE
    # rotation is the tool frame's, R_root_tool = R_root_ee @ R_ee_tool (robot YAML ``tool_axes``)
    R_ee_tool: np.ndarray = field(default_factory=lambda: np.eye(3))

    @classmethod
    def from_frames(
        cls,
        names: Sequence[str],
        joint_types: Sequence[str],
        T_parent_frame: Sequence[np.ndarray],
        axes: Sequence[np.ndarray],
        A: np.ndarray,
        b: np.ndarray,
        R_ee_tool: np.ndarray | None = None,
    ) -> "ChainSpec":
        """From per-frame URDF data: ``joint_types[k]`` 'fixed' | 'revolute' | 'prismatic', the
        (4, 4) transform from frame k-1 to frame k's joint, the joint axis in that joint frame.
        Moving frames take theta entries in order. ``R_ee_tool``: the tool frame in the last
        frame's axes (default the identity)."""
        F = len(names)
        kind = tuple(_KINDS[t] for t in joint_types)
        C = np.stack([np.eye(3) if kind[k] == FIXED else align_z_to(axes[k]) for k in range(F)])
        G = np.zeros((F, 3, 3))
        pt = np.zeros((F, 3))
        G[0] = np.eye(3)
        for k in range(1, F):
            T = np.asarray(T_parent_frame[k], dtype=np.float64)
            G[k] = C[k - 1].T @ T[:3, :3] @ C[k]
            pt[k] = C[k - 1].T @ T[:3, 3]
        theta_index, n = [], 0
        for k in range(F):
            theta_index.append(-1 if kind[k] == FIXED else n)
            n += kind[k] != FIXED
        if kind[0] != FIXED:
            raise ValueError("frame 0 is the root and cannot have a joint")
        if A.shape[0] != n:
            raise ValueError(f"A has {A.shape[0]} rows for {n} moving frames")
        R_tool = np.eye(3) if R_ee_tool is None else np.asarray(R_ee_tool, dtype=np.float64)
        return cls(tuple(names), kind, tuple(theta_index), G, pt, C, np.asarray(A, np.float64), np.asarray(b, np.float64), R_tool)

    @property
    def ee_rotation_T(self) -> np.ndarray:
        """``E`` with ``R_root_tool = Rt_ee @ E``: the last frame's alignment undone (``C^T``), then
        the tool rotation. The one constant both FKs (torch, C) end the chain with."""
        return self.C[-1].T @ self.R_ee_tool

    @property
    def n_theta(self) -> int:
        return self.A.shape[0]

    @property
    def joint_frames(self) -> tuple[int, ...]:
        """Frame index of each theta entry."""
        return tuple(k for k in range(len(self.kind)) if self.kind[k] != FIXED)



class ChainPoses(NamedTuple):
    """Batched FK of every kept frame. ``N`` configurations."""

    p_frames: torch.Tensor  # (N, F, 3) frame origins, root frame, m
    R_ee: torch.Tensor  # (N, 3, 3) rotation of the tool frame at the last frame (the EE; ChainSpec.R_ee_tool)


class TorchChain:
    """:class:`ChainSpec` as tensors of one dtype and device, with batched FK."""

    def __init__(self, spec: ChainSpec, dtype: torch.dtype, device: torch.device) -> None:
        kw = dict(dtype=dtype, device=device)
        self.spec = spec
        self.dtype, self.device = dtype, device
        self.G = torch.tensor(spec.G, **kw)
        self.pt = torch.tensor(spec.pt, **kw)
        E = spec.ee_rotation_T
        self.C_ee_T = None if np.array_equal(E, np.eye(3)) else torch.tensor(E, **kw)
        self.A = torch.tensor(spec.A, **kw)
        self.b = torch.tensor(spec.b, **kw)
        self.identity_map = spec.A.shape[0] == spec.A.shape[1] and np.array_equal(spec.A, np.eye(spec.A.shape[0])) and not spec.b.any()

    def theta(self, q: torch.Tensor) -> torch.Tensor:
        return q if self.identity_map else q @ self.A.T + self.b

    def poses(self, q: torch.Tensor) -> ChainPoses:
        """FK of ``q`` ``(N, dof)``; plain differentiable tensor operations (autograd works through them)."""
        th = self.theta(q)
        s = self.spec
        N = q.shape[0]
        Rt = None  # aligned rotation of the previous frame; None = identity (the root)
        p = None
        p_frames = [torch.zeros(N, 3, dtype=q.dtype, device=q.device)]
        for k in range(1, len(s.kind)):
            if Rt is None:
                M = self.G[k].expand(N, 3, 3)
                pos = self.pt[k].expand(N, 3)
            else:
                M = Rt @ self.G[k]
                pos = p + Rt @ self.pt[k]
            kind = s.kind[k]
            if kind != FIXED:
                t = th[:, s.theta_index[k], None]
                if kind == REVOLUTE:
                    c, sn = torch.cos(t), torch.sin(t)
                    m0, m1 = M[:, :, 0], M[:, :, 1]
                    M = torch.stack([m0 * c + m1 * sn, m1 * c - m0 * sn, M[:, :, 2]], dim=-1)
                else:
                    pos = pos + t * M[:, :, 2]
            Rt, p = M, pos
            p_frames.append(pos)
        R_ee = Rt if self.C_ee_T is None else Rt @ self.C_ee_T
        return ChainPoses(torch.stack(p_frames, dim=1), R_ee)
