"""The tool frame: which EE link axis is the gripper's approach axis and which its grasp axis,
per robot (robot YAML ``tool_axes``), in the FK's EE rotation that the loss compares with the
hand frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.loss.objective import ocra_loss
from ocra_torch.model.rotations import tool_rotation
from ocra_torch.robots import builtin_robots, load_robot

# the link just before the gripper: the gripper points from it towards the EE
WRIST = {"rx200": "rx200/wrist_link", "panda": "panda_link7", "so101": "wrist_link", "ur5": "wrist_3_link"}


def test_tool_rotation_is_the_named_axes():
    R = tool_rotation("+z", "+y")
    np.testing.assert_array_equal(R[:, 0], [0, 0, 1])
    np.testing.assert_array_equal(R[:, 1], [0, 1, 0])
    np.testing.assert_array_equal(R[:, 2], np.cross(R[:, 0], R[:, 1]))
    assert np.linalg.det(R) == 1.0
    np.testing.assert_array_equal(tool_rotation(), np.eye(3))
    np.testing.assert_array_equal(tool_rotation("-x", "-y")[:, 2], [0, 0, 1])
    for bad in [("+w", "+y"), ("++x", "+y"), ("x", "-x"), ("+z", "z")]:
        with pytest.raises(ValueError, match="tool"):
            tool_rotation(*bad)


@pytest.mark.parametrize("name", ["rx200", "panda", "so101", "ur5"])
def test_the_declared_approach_axis_points_along_the_gripper(name):
    """Independent of the declaration: at random poses the tool x axis points from the wrist link
    towards the gripper's EE point (a wrong axis is 90 degrees off)."""
    assert name in builtin_robots()
    model, _ = load_robot(name)
    q = model.random_q(32, torch.Generator().manual_seed(0))
    with torch.no_grad():
        p = model.link_positions(q, [WRIST[name], model.ee_link])
        x_tool = model.fk(q).R_root_ee[..., :, 0]
    d = p[:, 1] - p[:, 0]
    cos = (x_tool * d).sum(-1) / d.norm(dim=-1)
    assert float(cos.min()) > 0.9, (name, float(cos.min()))


def test_a_tool_frame_changes_only_the_orientation_term_and_both_kernels_agree():
    """Re-expressing the EE frame moves eps_o, not the chain points; the native kernel (which gets
    the same constant) gives the torch definition's loss."""
    plain, cfg = load_robot("panda", tool_axes=("+x", "+y"))
    tool, _ = load_robot("panda")
    assert tool.tool_axes == ("+z", "+y") and plain.tool_axes == ("+x", "+y")
    q = plain.random_q(16, torch.Generator().manual_seed(1))
    with torch.no_grad():
        fa, fb = plain.fk(q), tool.fk(q)
        torch.testing.assert_close(fa.p_root_chain, fb.p_root_chain, rtol=0, atol=0)
        torch.testing.assert_close(fb.R_root_ee, fa.R_root_ee @ torch.as_tensor(tool_rotation("+z", "+y")), rtol=0, atol=1e-15)
        from ocra_torch.loss.objective import fk_targets

        tg = fk_targets(plain, plain.random_q(16, torch.Generator().manual_seed(2)))
        la, lb = ocra_loss(plain, q, tg, cfg.loss), ocra_loss(tool, q, tg, cfg.loss)
    torch.testing.assert_close(la.eps_s, lb.eps_s, rtol=0, atol=0)
    assert float((la.eps_o - lb.eps_o).abs().max()) > 0.1
    if native.available():
        f, _ = native.objective_for(tool, cfg.loss).evaluate(q.numpy(), tg.packed())
        np.testing.assert_allclose(f, lb.total.numpy(), rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("name", ["panda", "so101"])
def test_on_recorded_motion_the_declared_tool_frame_aims_the_gripper_better(name):
    """bench/tool_axes.py on the first frames of the shared clips: the declared tool axes follow
    the hand's pointing direction far better than the EE link's own axes."""
    from ocra_torch.bench.tool_axes import measure
    from ocra_torch.bench.workloads import default_motion_dir

    if not any(default_motion_dir().glob("*.bvh")):
        pytest.skip(f"no BVH clips in {default_motion_dir()} (the shared test data)")
    _, cfg = load_robot(name)
    raw = measure(name, ("+x", "+y"), step=10, starts=16, max_frames=200)
    tool = measure(name, cfg.tool_axes, step=10, starts=16, max_frames=200)
    assert tool["frames"] == raw["frames"] > 50
    assert tool["approach_deg"][0] < 30 and tool["approach_deg"][0] < raw["approach_deg"][0] - 20, (raw, tool)


def test_the_cli_takes_tool_axes_for_any_urdf(capsys):
    from ocra_torch.app import cli
    from ocra_torch.robots import load_config

    urdf = str(load_config("panda").urdf_path())
    args = cli.build_parser().parse_args(["demo", "--urdf", urdf, "--ee", "panda_hand_tcp", "--tool-axes", "+z,+y"])
    model, _ = cli._load(args)
    assert model.tool_axes == ("+z", "+y")
    args = cli.build_parser().parse_args(["retarget", "x.bvh", "--out", "o", "--tool-axes", "-z, +x"])
    assert args.tool_axes == ("-z", "+x")
    for bad in ("+w,+y", "+z", "+z,+z"):
        with pytest.raises(SystemExit) as exc:
            cli.build_parser().parse_args(["demo", "--tool-axes", bad])
        assert exc.value.code == 2
    assert "--tool-axes" in capsys.readouterr().err


PAPER_WEIGHTS = (0.67, 0.33, 1.34)  # the paper's (and the reference system's rx200) loss weights


@pytest.mark.parametrize("name", ["rx200", "so101"])
def test_on_recorded_motion_a_five_joint_arm_s_own_weights_aim_the_tool_better_than_the_paper_s_at_no_hand_cost(name):
    """bench/tool_axes.py's --weights on the five-joint arms: their YAML's light chain-shape weight
    (its pose fixes the arm up to a branch, so the chain term has nothing to shape) aims the tool
    closer to the hand's direction than the paper's weights, with the EE as close to the hand and
    the arm's directions as close to the person's (docs/robots.md, five-joint arms)."""
    from ocra_torch.bench.tool_axes import measure
    from ocra_torch.bench.workloads import default_motion_dir

    if not any(default_motion_dir().glob("*.bvh")):
        pytest.skip(f"no BVH clips in {default_motion_dir()} (the shared test data)")
    _, cfg = load_robot(name)
    own = measure(name, cfg.tool_axes, step=10, starts=16, max_frames=200)
    paper = measure(name, cfg.tool_axes, step=10, starts=16, max_frames=200, weights=PAPER_WEIGHTS)
    assert own["weights"] == (cfg.loss.alpha, cfg.loss.beta, cfg.loss.gamma) != paper["weights"] == PAPER_WEIGHTS
    assert own["frames"] == paper["frames"] > 50
    assert own["approach_deg"][0] < paper["approach_deg"][0] - 4, (own, paper)
    assert own["ee_mm"] < paper["ee_mm"] + 2.0, (own, paper)
    assert own["upper_cos"] > paper["upper_cos"] - 0.02 and own["fore_cos"] > paper["fore_cos"] - 0.02, (own, paper)
    # the five-joint floor is a lower bound on every frame, and the default sits on it on many
    assert own["approach_minus_floor_min_deg"] > -1e-6 and paper["approach_minus_floor_min_deg"] > -1e-6, (own, paper)
    assert own["at_floor"] > paper["at_floor"] and own["at_floor"] > 0.4, (own, paper)


def test_on_recorded_motion_a_heavier_orientation_weight_aims_a_five_joint_arm_better_at_the_hand_s_cost():
    """bench/tool_axes.py's --weights on the so101 (five joints: its approach axis stays in the vertical
    plane through the base axis): a larger orientation weight than its own takes the tool axis
    closer to the hand's and the EE farther from the hand, the trade-off docs/robots.md tables."""
    from ocra_torch.bench.tool_axes import measure
    from ocra_torch.bench.workloads import default_motion_dir

    if not any(default_motion_dir().glob("*.bvh")):
        pytest.skip(f"no BVH clips in {default_motion_dir()} (the shared test data)")
    _, cfg = load_robot("so101")
    own = measure("so101", cfg.tool_axes, step=10, starts=16, max_frames=200)
    heavy = measure("so101", cfg.tool_axes, step=10, starts=16, max_frames=200, weights=(cfg.loss.alpha, 5 * cfg.loss.beta, cfg.loss.gamma))
    assert own["weights"][1] == cfg.loss.beta < heavy["weights"][1] and own["frames"] == heavy["frames"] > 50
    assert heavy["approach_deg"][0] < own["approach_deg"][0] - 3 and heavy["ee_mm"] > own["ee_mm"] + 3, (own, heavy)


def test_the_five_joint_floor_is_the_angle_of_the_hand_axis_to_the_arm_s_plane():
    """bench/tool_axes.py's floor of a five-joint arm's approach-axis error, against the rx200's
    URDF: its pitch axes are the URDF's y turned by the waist, so the robot's own tool frame
    (FK targets) has floor 0 and a hand axis tilted by theta toward the pitch axis has floor
    theta; arms with more joints, and tool frames the last joint does not roll about, have none."""
    from ocra_torch.bench.tool_axes import approach_floor_deg
    from ocra_torch.loss.objective import fk_targets
    from ocra_torch.model.rotations import matrix_to_quat_xyzw_np, quat_xyzw_to_matrix_np
    from ocra_torch.targets.human import HumanFrames

    model, _ = load_robot("rx200", dtype=torch.float64)
    q = model.random_q(64, torch.Generator().manual_seed(3))
    tg = fk_targets(model, q)
    np.testing.assert_allclose(approach_floor_deg(model, q.numpy(), tg), 0.0, atol=1e-6)
    psi = q[:, 0].numpy()
    a = np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], axis=-1)  # the pitch axes
    R = quat_xyzw_to_matrix_np(tg.quat_hand_xyzw.numpy())
    n = np.cross(R[:, :, 0], a)  # unit: the tool x is normal to the pitch axes
    theta = np.radians(np.linspace(1.0, 80.0, len(psi)))
    K = np.zeros((len(psi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -n[:, 2], n[:, 1], -n[:, 0]
    K -= K.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    turn = np.eye(3) + s * K + (1 - c) * K @ K  # about n by theta: the hand x tilts toward the pitch axis
    tilted = HumanFrames.from_arrays(tg.p_shoulder_m, tg.p_elbow_m, tg.p_hand_m, matrix_to_quat_xyzw_np(turn @ R))
    np.testing.assert_allclose(approach_floor_deg(model, q.numpy(), tilted), np.degrees(theta), atol=1e-4)
    panda, _ = load_robot("panda", dtype=torch.float64)
    q7 = panda.random_q(4, torch.Generator().manual_seed(4))
    assert approach_floor_deg(panda, q7.numpy(), fk_targets(panda, q7)) is None
    so101_raw, _ = load_robot("so101", dtype=torch.float64, tool_axes=("+x", "+y"))  # the EE link's x: not the roll axis
    q5 = so101_raw.random_q(4, torch.Generator().manual_seed(5))
    assert approach_floor_deg(so101_raw, q5.numpy(), fk_targets(so101_raw, q5)) is None
