"""The chain product (ocra_torch.model.kinematics): FK against the independent numpy oracle, and
autograd through it against finite differences.

The general arm below has what the built-in robots lack: joint axes that are no coordinate
axis, rotated fixed frames, a mimic joint, a continuous and a prismatic joint, fixed links.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reference_fk import ReferenceFK
from ocra_torch.model.kinematics import align_z_to
from ocra_torch.model.robot import RobotModel
from ocra_torch.robots import load_robot

GENERAL_ARM = """<?xml version="1.0"?>
<robot name="general_arm">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l2b"/><link name="l3"/><link name="l4"/>
  <link name="l5"/><link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0.01 -0.02 0.1" rpy="0.05 -0.1 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" velocity="1.5" effort="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.03 0.2" rpy="0.1 0 0"/><axis xyz="0.3 0.5 0.8"/>
    <limit lower="-1.5" upper="1.5" velocity="1" effort="1"/>
  </joint>
  <joint name="fixed_a" type="fixed">
    <parent link="l2"/><child link="l2b"/>
    <origin xyz="0.1 0 0.02" rpy="0 0.4 -0.2"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2b"/><child link="l3"/>
    <origin xyz="0.3 0 0" rpy="0 0.2 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
    <mimic joint="j2" multiplier="-0.5" offset="0.25"/>
  </joint>
  <joint name="j4" type="continuous">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0.05 0.01 0" rpy="0 0 0.3"/><axis xyz="0.6 0 0.8"/>
    <limit lower="0" upper="0.1" velocity="1" effort="1"/>
  </joint>
  <joint name="j6" type="revolute">
    <parent link="l5"/><child link="tip"/>
    <origin xyz="0.04 0 0.01" rpy="0.3 0.2 0.1"/><axis xyz="-1 0 0"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/>
  </joint>
</robot>
"""
GENERAL_CHAIN = ["l1", "l2b", "l4", "l5", "tip"]


@pytest.fixture(scope="module")
def general(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "general_arm.urdf"
    path.write_text(GENERAL_ARM)
    model = RobotModel(path, "tip", chain_links=GENERAL_CHAIN, shoulder_link="l1", elbow_link="l3")
    return model, ReferenceFK(path)


def _ref_positions(model, ref, q, links):
    out = []
    for row in q.numpy():
        T = ref.link_transforms(dict(zip(model.joint_names, row.tolist())))
        T0 = np.linalg.inv(T[model.root_link])
        out.append([(T0 @ T[n])[:3, 3] for n in links] + [(T0 @ T[model.ee_link])[:3, :3]])
    return out


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0.3, 0.5, 0.8)])
def test_align_z_to_is_a_rotation_onto_the_axis(axis):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    C = align_z_to(a)
    np.testing.assert_allclose(C @ np.array([0.0, 0.0, 1.0]), a, atol=1e-15)
    np.testing.assert_allclose(C.T @ C, np.eye(3), atol=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-15)
    if np.count_nonzero(a) == 1:  # coordinate axes: exact signed permutations
        assert set(np.unique(C)) <= {-1.0, 0.0, 1.0}


def test_general_arm_fk_matches_the_oracle(general):
    model, ref = general
    assert model.joint_names == ("j1", "j2", "j4", "slide", "j6")
    q = model.random_q(100, torch.Generator().manual_seed(1))
    links = [*GENERAL_CHAIN, "l3"]
    P = model.link_positions(q, links).numpy()
    R = model.fk(q).R_root_ee.numpy()
    for k, exp in enumerate(_ref_positions(model, ref, q, links)):
        np.testing.assert_allclose(P[k], np.array(exp[:-1]), atol=1e-12, rtol=0)
        np.testing.assert_allclose(R[k], exp[-1], atol=1e-12, rtol=0)


def _poses(model, q):
    return model.chain.poses(q)


@pytest.mark.parametrize("robot", ["general", "rx200", "panda"])
def test_autograd_through_the_chain_product_matches_finite_differences(robot, general):
    """d<W, (chain points, R_ee)>/dq by autograd through the tensor FK equals central differences."""
    model = general[0] if robot == "general" else load_robot(robot)[0]
    frames = list(model._chain_frames)
    g = torch.Generator().manual_seed(3)
    q = model.random_q(8, g)
    Wp = torch.randn(8, len(frames), 3, generator=g, dtype=torch.float64)
    Wr = torch.randn(8, 3, 3, generator=g, dtype=torch.float64)

    def L(qv):
        P = _poses(model, qv)
        return (Wp * P.p_frames[:, frames]).sum((1, 2)) + (Wr * P.R_ee).sum((1, 2))

    qq = q.clone().requires_grad_(True)
    (g_auto,) = torch.autograd.grad(L(qq).sum(), qq)
    h = 1e-6
    for j in range(model.dof):
        e = torch.zeros(model.dof, dtype=torch.float64)
        e[j] = h
        torch.testing.assert_close(g_auto[:, j], (L(q + e) - L(q - e)) / (2 * h), atol=1e-8, rtol=1e-7)


def test_float32_chain_is_close_to_float64(general):
    model, _ = general
    m32 = model.to(torch.float32)
    q = model.random_q(50, torch.Generator().manual_seed(4))
    p64 = model.fk(q).p_root_chain
    p32 = m32.fk(q.float()).p_root_chain
    assert p32.dtype == torch.float32
    torch.testing.assert_close(p32.double(), p64, atol=2e-6, rtol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_chain_matches_cpu(general):
    model, _ = general
    q = model.random_q(32, torch.Generator().manual_seed(5))
    cpu = model.fk(q)
    gpu = model.to(device="cuda").fk(q.cuda())
    torch.testing.assert_close(gpu.p_root_chain.cpu(), cpu.p_root_chain, atol=1e-12, rtol=0)
    torch.testing.assert_close(gpu.R_root_ee.cpu(), cpu.R_root_ee, atol=1e-12, rtol=0)
