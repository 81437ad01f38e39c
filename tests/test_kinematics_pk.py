"""The fused FK against pytorch-kinematics, the well-kept library: the same URDF through
``pk.build_serial_chain_from_urdf``, the same joint values, the same link poses (to 1 um and
1e-6 rad: pytorch-kinematics keeps the URDF's origins in float32, ours are the exact float64
values; a wrong joint order, axis or offset is off by centimetres)."""

from __future__ import annotations

import pytest
import pytorch_kinematics as pk
import torch

from ocra_torch.model.rotations import tool_rotation
from ocra_torch.robots import load_config, load_robot


@pytest.mark.parametrize("name", ["rx200", "panda", "ur5", "so101"])
def test_link_poses_match_pytorch_kinematics(name):
    model, _ = load_robot(name, dtype=torch.float64)
    cfg = load_config(name)
    chain = pk.build_serial_chain_from_urdf(cfg.urdf_path().read_bytes(), end_link_name=model.ee_link)
    chain = chain.to(dtype=torch.float64)
    q = model.random_q(64, torch.Generator().manual_seed(3))
    theta = torch.as_tensor(model.path_joint_values_np(q.numpy()))  # every moving joint on the path, in order
    assert theta.shape[-1] == len(chain.get_joint_parameter_names())
    poses = chain.forward_kinematics(theta, end_only=False)
    links = sorted(set(model.chain_links) | {model.shoulder_link, model.elbow_link, model.ee_link})
    ours = model.link_positions(q, links)
    for i, link in enumerate(links):
        torch.testing.assert_close(ours[:, i], poses[link].get_matrix()[:, :3, 3], atol=1e-6, rtol=0)
    # R_root_ee is the tool frame's: the EE link's rotation, then the robot's tool axes
    R_ee_tool = torch.as_tensor(tool_rotation(*model.tool_axes))
    torch.testing.assert_close(model.fk(q).R_root_ee, poses[model.ee_link].get_matrix()[:, :3, :3] @ R_ee_tool, atol=1e-6, rtol=0)
