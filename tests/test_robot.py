"""Tests for ocra_torch.model.robot / ocra_torch.model.urdf / ocra_torch.robots: the URDF arm model.

The truth for every pose is tests/reference_fk.py, an independent numpy FK that shares
no code with the library (no pytorch-kinematics, no URDF library).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import torch

from conftest import SHARED_ROBOT_NAMES
from reference_fk import ReferenceFK
from ocra_torch.model.rotations import tool_rotation
from ocra_torch.model.robot import RobotModel
from ocra_torch.robots import RobotConfig, builtin_robots, load_config, load_robot
from ocra_torch.model.urdf import arm_path

BUILTIN_NAMES = ("rx200", "panda", "ur5", "so101")
RX200_ARM_JOINTS = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
# SPEC section 3: the chain the reference ends up using on the rx200.
RX200_REFERENCE_CHAIN = (
    "rx200/shoulder_link",
    "rx200/forearm_link",
    "rx200/gripper_link",
    "rx200/gripper_bar_link",
    "rx200/ee_gripper_link",
)
N_CONFIGS = 200


def seeded(name: str, salt: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(zlib.crc32(name.encode()) + salt)


def ref_poses(ref: ReferenceFK, root_link: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Reference ``T_root_link`` for every link, in the frame of ``root_link``."""
    T = ref.link_transforms(values)
    R, p = T[root_link][:3, :3], T[root_link][:3, 3]
    T_inv = np.eye(4)
    T_inv[:3, :3], T_inv[:3, 3] = R.T, -R.T @ p
    return {link: T_inv @ T_link for link, T_link in T.items()}


def kept_links(model: RobotModel) -> list[str]:
    return list(dict.fromkeys([*model.chain_links, model.shoulder_link, model.elbow_link, model.ee_link]))


def assert_fk_matches_reference(
    model: RobotModel,
    ref: ReferenceFK,
    q: torch.Tensor,
    links: list[str] | None = None,
    extra: dict[str, float] | None = None,
    atol: float = 1e-12,
) -> None:
    """Model FK at ``q`` ``(N, dof)`` == reference FK (link origins, chain, EE pose) within ``atol``."""
    links = kept_links(model) if links is None else links
    P = model.link_positions(q, links).detach().cpu().numpy()
    out = model.fk(q)
    P_chain = out.p_root_chain.detach().cpu().numpy()
    p_ee = out.p_root_ee.detach().cpu().numpy()
    R_ee = out.R_root_ee.detach().cpu().numpy()
    exp_P, exp_chain, exp_p_ee, exp_R_ee = [], [], [], []
    for row in q.detach().cpu().double().numpy():
        T = ref_poses(ref, model.root_link, {**dict(zip(model.joint_names, row.tolist())), **(extra or {})})
        exp_P.append([T[link][:3, 3] for link in links])
        exp_chain.append([T[link][:3, 3] for link in model.chain_links])
        exp_p_ee.append(T[model.ee_link][:3, 3])
        exp_R_ee.append(T[model.ee_link][:3, :3] @ tool_rotation(*model.tool_axes))  # the tool frame at the EE link
    np.testing.assert_allclose(P, np.array(exp_P), atol=atol, rtol=0, err_msg="link_positions")
    np.testing.assert_allclose(P_chain, np.array(exp_chain), atol=atol, rtol=0, err_msg="p_root_chain")
    np.testing.assert_allclose(p_ee, np.array(exp_p_ee), atol=atol, rtol=0, err_msg="p_root_ee")
    np.testing.assert_allclose(R_ee, np.array(exp_R_ee), atol=atol, rtol=0, err_msg="R_root_ee")


@pytest.fixture(scope="module")
def rx200_shared(shared_robot) -> RobotModel:
    r = shared_robot("rx200")
    return RobotModel(r.urdf, r.ee_link)


@pytest.fixture(scope="module")
def rx200_ref(shared_urdf) -> ReferenceFK:
    return ReferenceFK(shared_urdf("rx200"))


def builtin_model_and_ref(name: str) -> tuple[RobotModel, RobotConfig, ReferenceFK]:
    model, cfg = load_robot(name)
    return model, cfg, ReferenceFK(cfg.urdf_path())


# ------------------------------------------------------------------ FK vs reference


@pytest.mark.parametrize("name", SHARED_ROBOT_NAMES)
def test_fk_matches_reference_shared_urdfs(name, shared_robot):
    r = shared_robot(name)
    ref = ReferenceFK(r.urdf)
    model = RobotModel(r.urdf, r.ee_link)
    assert model.dtype == torch.float64
    q = model.random_q(N_CONFIGS, seeded(name))
    assert q.shape == (N_CONFIGS, model.dof) and q.dtype == torch.float64
    assert_fk_matches_reference(model, ref, q)
    # Every link on the root -> EE path (fixed-joint links included) when they are all kept.
    every = RobotModel(r.urdf, r.ee_link, chain_links=model.path_links)
    assert every.joint_names == model.joint_names
    assert_fk_matches_reference(every, ref, q, links=list(model.path_links))


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_fk_matches_reference_builtin_robots(name):
    model, cfg, ref = builtin_model_and_ref(name)
    q = model.random_q(N_CONFIGS, seeded(name, 1))
    assert_fk_matches_reference(model, ref, q)
    every = RobotModel(cfg.urdf_path(), cfg.ee_link, root_link=cfg.root_link, chain_links=model.path_links)
    assert_fk_matches_reference(every, ref, q[:50], links=list(model.path_links))


def test_batched_shapes(shared_robot):
    r = shared_robot("kinova_gen3")
    model = RobotModel(r.urdf, r.ee_link)
    ref = ReferenceFK(r.urdf)
    q = model.random_q(20, seeded("batch")).reshape(4, 5, model.dof)
    m = len(model.chain_links)
    out = model.fk(q)
    assert out.p_root_chain.shape == (4, 5, m, 3)
    assert out.R_root_ee.shape == (4, 5, 3, 3)
    assert out.p_root_ee.shape == (4, 5, 3)
    links = kept_links(model)
    P = model.link_positions(q, links)
    assert P.shape == (4, 5, len(links), 3)
    # Batched values are the per-configuration values, in the same order.
    flat = q.reshape(20, model.dof)
    assert_fk_matches_reference(model, ref, flat)
    torch.testing.assert_close(P.reshape(20, len(links), 3), model.link_positions(flat, links), rtol=0, atol=1e-15)
    torch.testing.assert_close(out.R_root_ee[2, 3], model.fk(q[2, 3:4]).R_root_ee[0], rtol=0, atol=1e-15)
    # One configuration, no batch dimension.
    single = model.fk(q[1, 2])
    assert single.p_root_chain.shape == (m, 3) and single.R_root_ee.shape == (3, 3) and single.p_root_ee.shape == (3,)
    torch.testing.assert_close(single.p_root_ee, out.p_root_ee[1, 2], rtol=0, atol=1e-15)
    assert model.link_positions(q[1, 2], links).shape == (len(links), 3)


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_float32_model_agrees_with_float64(name):
    model64, _, ref = builtin_model_and_ref(name)
    model32 = model64.to(torch.float32)
    q64 = model64.random_q(N_CONFIGS, seeded(name, 2))
    q32 = q64.to(torch.float32)
    out32, out64 = model32.fk(q32), model64.fk(q64)
    for t in (out32.p_root_chain, out32.R_root_ee, out32.p_root_ee):
        assert t.dtype == torch.float32
    err_p = (out32.p_root_chain.double() - out64.p_root_chain).abs().max().item()
    err_R = (out32.R_root_ee.double() - out64.R_root_ee).abs().max().item()
    assert err_p < 1e-5, err_p
    assert err_R < 1e-5, err_R
    # And against the exact reference (q32 widened exactly to float64).
    assert_fk_matches_reference(model32, ref, q32[:20], atol=1e-5)


def test_to_carries_dtype_and_leaves_original(rx200_shared):
    model32 = rx200_shared.to(torch.float32)
    assert model32 is not rx200_shared
    assert model32.dtype == torch.float32 and rx200_shared.dtype == torch.float64
    for t in (model32.lower, model32.upper, model32.velocity_limit, model32.home_q()):
        assert t.dtype == torch.float32
    assert model32.random_q(3, torch.Generator().manual_seed(0)).dtype == torch.float32
    assert model32.proportions(n_samples=16).p_root_shoulder.dtype == torch.float32
    assert model32.joint_names == rx200_shared.joint_names
    assert model32.chain_links == rx200_shared.chain_links
    # The original still computes in float64.
    q = rx200_shared.random_q(5, torch.Generator().manual_seed(0))
    assert rx200_shared.fk(q).p_root_ee.dtype == torch.float64
    back = model32.to(torch.float64)
    torch.testing.assert_close(back.fk(q).p_root_chain, rx200_shared.fk(q).p_root_chain, rtol=0, atol=1e-15)
    cpu = rx200_shared.to(device="cpu")
    assert cpu.dtype == torch.float64 and cpu.device == torch.device("cpu")


def test_proportions_dtype_follows_to_after_cache():
    model, _ = load_robot("rx200")
    arm64 = model.proportions(n_samples=32)
    arm32 = model.to(torch.float32).proportions(n_samples=32)
    assert arm64.p_root_shoulder.dtype == torch.float64
    assert arm32.p_root_shoulder.dtype == torch.float32


@pytest.mark.skipif(not torch.cuda.is_available(), reason="torch.cuda is not available")
def test_cuda_model_matches_cpu(rx200_shared):
    model_gpu = rx200_shared.to(device="cuda")
    assert model_gpu.device.type == "cuda" and model_gpu.dtype == torch.float64
    assert model_gpu.lower.device.type == "cuda"
    q = rx200_shared.random_q(64, torch.Generator().manual_seed(5))
    out_gpu = model_gpu.fk(q.cuda())
    assert out_gpu.p_root_chain.device.type == "cuda"
    torch.testing.assert_close(out_gpu.p_root_chain.cpu(), rx200_shared.fk(q).p_root_chain, rtol=0, atol=1e-12)
    torch.testing.assert_close(out_gpu.R_root_ee.cpu(), rx200_shared.fk(q).R_root_ee, rtol=0, atol=1e-12)
    q_gpu = model_gpu.random_q(8, torch.Generator().manual_seed(0))
    assert q_gpu.device.type == "cuda"
    p32 = model_gpu.to(torch.float32).link_positions(q.cuda().float(), [rx200_shared.ee_link])
    assert p32.dtype == torch.float32 and p32.device.type == "cuda"
    assert (p32.cpu().double() - rx200_shared.link_positions(q, [rx200_shared.ee_link])).abs().max() < 1e-5


def test_builtin_rx200_matches_shared_rx200(shared_urdf):
    builtin, cfg = load_robot("rx200")
    shared = RobotModel(shared_urdf("rx200"), cfg.ee_link, root_link=cfg.root_link)
    assert builtin.path_links == shared.path_links
    assert builtin.joint_names == shared.joint_names == RX200_ARM_JOINTS
    links = list(builtin.path_links)
    a = RobotModel(cfg.urdf_path(), cfg.ee_link, root_link=cfg.root_link, chain_links=links)
    b = RobotModel(shared_urdf("rx200"), cfg.ee_link, root_link=cfg.root_link, chain_links=links)
    q = builtin.random_q(N_CONFIGS, seeded("rx200 vs shared"))
    err = (a.link_positions(q, links) - b.link_positions(q, links)).abs().max().item()
    assert err < 1e-9, err
    err_R = (a.fk(q).R_root_ee - b.fk(q).R_root_ee).abs().max().item()
    assert err_R < 1e-9, err_R
    torch.testing.assert_close(builtin.lower, shared.lower, rtol=0, atol=0)
    torch.testing.assert_close(builtin.upper, shared.upper, rtol=0, atol=0)


# ------------------------------------------------------------------ joints and limits


def _urdf_limits(ref: ReferenceFK, names) -> tuple[list[float], list[float], list[float]]:
    lims = [ref.joints[n]["limit"] for n in names]
    return [l["lower"] for l in lims], [l["upper"] for l in lims], [l["velocity"] for l in lims]


@pytest.mark.parametrize("which", ["shared", "builtin"])
def test_rx200_joints_and_limits_from_urdf(which, shared_robot, rx200_ref):
    if which == "shared":
        r = shared_robot("rx200")
        model, ref = RobotModel(r.urdf, r.ee_link), rx200_ref
    else:
        model, _, ref = builtin_model_and_ref("rx200")
    assert model.joint_names == RX200_ARM_JOINTS
    assert model.dof == 5
    assert model.joint_types == ("revolute",) * 5
    lower, upper, velocity = _urdf_limits(ref, RX200_ARM_JOINTS)
    assert model.lower.tolist() == lower
    assert model.upper.tolist() == upper
    assert model.velocity_limit.tolist() == velocity
    # The URDF's numbers, spelled out.
    np.testing.assert_allclose(
        model.lower.numpy(), [-3.141582653589793, -1.8849555921538759, -1.8849555921538759, -1.7453292519943295, -3.141582653589793],
        rtol=0, atol=1e-15,
    )
    np.testing.assert_allclose(
        model.upper.numpy(), [3.141582653589793, 1.9722220547535925, 1.6231562043547265, 2.1467549799530254, 3.141582653589793],
        rtol=0, atol=1e-15,
    )
    assert model.bounded.tolist() == [True] * 5


def test_kinova_continuous_joints_are_unbounded(shared_robot):
    r = shared_robot("kinova_gen3")
    model = RobotModel(r.urdf, r.ee_link)
    ref = ReferenceFK(r.urdf)
    assert model.joint_names == tuple(f"joint_{i}" for i in range(1, 8))
    continuous = [ref.joints[n]["type"] == "continuous" for n in model.joint_names]
    assert continuous == [True, False, True, False, True, False, True]
    assert model.bounded.tolist() == [not c for c in continuous]
    for i, name in enumerate(model.joint_names):
        if continuous[i]:
            assert model.lower[i].item() == -math.inf and model.upper[i].item() == math.inf, name
        else:
            assert model.lower[i].item() == ref.joints[name]["limit"]["lower"], name
            assert model.upper[i].item() == ref.joints[name]["limit"]["upper"], name
    q = model.random_q(2000, torch.Generator().manual_seed(3))
    cont = torch.tensor(continuous)
    assert q[:, cont].min() >= -math.pi and q[:, cont].max() <= math.pi
    assert q[:, cont].min() < -3.0 and q[:, cont].max() > 3.0  # the whole circle is sampled
    assert torch.isfinite(q).all()


@pytest.mark.parametrize("name", SHARED_ROBOT_NAMES)
def test_random_q_within_limits(name, shared_robot):
    r = shared_robot(name)
    model = RobotModel(r.urdf, r.ee_link)
    ref = ReferenceFK(r.urdf)
    q = model.random_q(1000, seeded(name, 4))
    for i, jn in enumerate(model.joint_names):
        lim = ref.joints[jn]["limit"] or {}
        if ref.joints[jn]["type"] == "continuous":
            lo, hi = -math.pi, math.pi
        else:
            lo, hi = lim["lower"], lim["upper"]
        assert q[:, i].min().item() >= lo and q[:, i].max().item() <= hi, jn
        # Spread over the range, not stuck at a point.
        assert q[:, i].max().item() - q[:, i].min().item() > 0.9 * (hi - lo), jn


def test_random_q_reproducible(rx200_shared):
    a = rx200_shared.random_q(10, torch.Generator().manual_seed(11))
    b = rx200_shared.random_q(10, torch.Generator().manual_seed(11))
    c = rx200_shared.random_q(10, torch.Generator().manual_seed(12))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


# ------------------------------------------------------------------ mimic and fixed joints


def test_ee_below_mimic_of_off_path_joint_raises(shared_urdf):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), "rx200/right_finger_link")
    msg = str(info.value)
    assert "right_finger" in msg and "left_finger" in msg and "mimic" in msg
    assert "fixed_joints" in msg


def test_held_mimic_joint_loads_and_matches_reference(shared_urdf, rx200_ref):
    model = RobotModel(shared_urdf("rx200"), "rx200/right_finger_link", fixed_joints={"right_finger": -0.02})
    assert model.joint_names == RX200_ARM_JOINTS
    q = model.random_q(N_CONFIGS, seeded("right finger"))
    # The reference resolves right_finger = -left_finger, so hold left_finger at +0.02.
    assert_fk_matches_reference(model, rx200_ref, q, extra={"left_finger": 0.02})
    # The held value matters: another value puts the finger elsewhere.
    other = RobotModel(shared_urdf("rx200"), "rx200/right_finger_link", fixed_joints={"right_finger": -0.037})
    d = (other.fk(q).p_root_ee - model.fk(q).p_root_ee).norm(dim=-1)
    torch.testing.assert_close(d, torch.full_like(d, 0.017), rtol=0, atol=1e-12)


MIMIC_ARM = """<?xml version="1.0"?>
<robot name="mimic_arm">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="1.5" effort="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2" rpy="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" velocity="1" effort="1"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0" rpy="0 0.2 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
    <mimic joint="j2" multiplier="-0.5" offset="0.25"/>
  </joint>
  <joint name="j4" type="continuous">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="l4"/><child link="tip"/>
    <origin xyz="0.05 0.01 0" rpy="0 0 0.3"/><axis xyz="0 0 2"/>
    <limit lower="0" upper="0.1" velocity="1" effort="1"/>
  </joint>
</robot>
"""
MIMIC_LINKS = ["base", "l1", "l2", "l3", "l4", "tip"]


@pytest.fixture
def mimic_urdf(tmp_path):
    path = tmp_path / "mimic_arm.urdf"
    path.write_text(MIMIC_ARM)
    return path


def test_mimic_with_source_on_path_is_one_variable(mimic_urdf):
    model = RobotModel(mimic_urdf, "tip", chain_links=MIMIC_LINKS)
    assert model.joint_names == ("j1", "j2", "j4", "slide")
    assert model.dof == 4
    assert model.bounded.tolist() == [True, True, False, True]
    assert model.lower.tolist()[:2] == [-2.0, -1.5] and model.upper.tolist()[3] == 0.1
    q = model.random_q(N_CONFIGS, seeded("mimic"))
    assert_fk_matches_reference(model, ReferenceFK(mimic_urdf), q, links=MIMIC_LINKS)


def test_mimic_follows_held_source(mimic_urdf):
    model = RobotModel(mimic_urdf, "tip", chain_links=MIMIC_LINKS, fixed_joints={"j2": 0.4})
    assert model.joint_names == ("j1", "j4", "slide")
    q = model.random_q(50, seeded("mimic held"))
    assert_fk_matches_reference(model, ReferenceFK(mimic_urdf), q, links=MIMIC_LINKS, extra={"j2": 0.4})


def test_mimic_joint_accepts_string_urdf_text():
    # A string starting with '<' is URDF text, not a path.
    model = RobotModel(MIMIC_ARM, "tip")
    assert model.urdf_source == "<string>"
    assert model.joint_names == ("j1", "j2", "j4", "slide")


def test_all_joints_keeps_zero_mimic_multiplier(tmp_path):
    path = tmp_path / "zero_mult.urdf"
    path.write_text(MIMIC_ARM.replace('multiplier="-0.5"', 'multiplier="0"'))
    p = arm_path(path, "tip")
    assert [j.mimic for j in p.joints if j.name == "j3"] == [("j2", 0.0, 0.25)]  # path joint: right
    assert p.all_joints["j3"] == ("revolute", ("j2", 0.0, 0.25))


def test_fixed_joint_is_held_and_removed(shared_urdf, rx200_ref):
    model = RobotModel(shared_urdf("rx200"), "rx200/ee_gripper_link", fixed_joints={"elbow": 0.3})
    assert model.joint_names == ("waist", "shoulder", "wrist_angle", "wrist_rotate")
    assert model.dof == 4 and model.lower.shape == (4,)
    _, _, velocity = _urdf_limits(rx200_ref, model.joint_names)
    assert model.velocity_limit.tolist() == velocity
    q = model.random_q(N_CONFIGS, seeded("held elbow"))
    assert_fk_matches_reference(model, rx200_ref, q, extra={"elbow": 0.3})


@pytest.mark.parametrize("joint", ["no_such_joint", "gripper", "left_finger"])
def test_fixed_joint_not_on_path_raises(joint, shared_urdf):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), "rx200/ee_gripper_link", fixed_joints={joint: 0.0})
    msg = str(info.value)
    assert repr(joint) in msg and "not on the path" in msg
    for name in RX200_ARM_JOINTS:
        assert name in msg


# ------------------------------------------------------------------ errors


def test_unknown_ee_link_lists_links(shared_urdf, rx200_ref):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), "rx200/no_such_link")
    msg = str(info.value)
    assert "'rx200/no_such_link'" in msg and "end-effector" in msg
    for link in rx200_ref.links:
        assert link in msg


def test_unknown_root_link_lists_links(shared_urdf, rx200_ref):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), "rx200/ee_gripper_link", root_link="world")
    msg = str(info.value)
    assert "'world'" in msg and "root" in msg
    for link in rx200_ref.links:
        assert link in msg


def test_ee_not_below_root_says_no_path(shared_urdf):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), "rx200/shoulder_link", root_link="rx200/forearm_link")
    msg = str(info.value)
    assert "no path" in msg
    assert "rx200/shoulder_link" in msg and "rx200/forearm_link" in msg
    assert "rx200/base_link" in msg  # names the URDF root as the fix


@pytest.mark.parametrize("kind", ["garbage", "truncated", "empty"])
def test_unparsable_urdf_raises(kind, tmp_path, shared_urdf):
    path = tmp_path / f"{kind}.urdf"
    text = shared_urdf("rx200").read_text()
    path.write_text({"garbage": "this is not a URDF {{{ <<", "truncated": text[: len(text) // 2], "empty": ""}[kind])
    with pytest.raises(ValueError) as info:
        RobotModel(path, "rx200/ee_gripper_link")
    msg = str(info.value)
    assert "could not parse URDF" in msg and str(path) in msg


def test_urdf_without_links_raises(tmp_path):
    path = tmp_path / "nolinks.urdf"
    path.write_text('<?xml version="1.0"?><robot name="x"></robot>')
    with pytest.raises(ValueError, match="no <link>"):
        RobotModel(path, "tip")


def test_missing_urdf_file_raises(tmp_path):
    path = tmp_path / "missing.urdf"
    with pytest.raises(FileNotFoundError) as info:
        RobotModel(path, "tip")
    assert str(path) in str(info.value) and "not found" in str(info.value)


@pytest.mark.parametrize(
    "root, ee",
    [("rx200/gripper_bar_link", "rx200/ee_gripper_link"), ("rx200/ee_gripper_link", "rx200/ee_gripper_link")],
)
def test_ee_without_actuated_joint_raises(root, ee, shared_urdf):
    with pytest.raises(ValueError) as info:
        RobotModel(shared_urdf("rx200"), ee, root_link=root)
    msg = str(info.value)
    assert "no actuated joint" in msg and repr(ee) in msg and repr(root) in msg


@pytest.mark.parametrize("bad", ["rx200/left_finger_link", "rx200/no_such_link"])
def test_chain_link_not_on_path_lists_path_links(bad, rx200_shared):
    with pytest.raises(ValueError) as info:
        RobotModel(rx200_shared.urdf_source, "rx200/ee_gripper_link", chain_links=[bad, "rx200/ee_gripper_link"])
    msg = str(info.value)
    assert repr(bad) in msg and "not on the path" in msg and "chain" in msg
    for link in rx200_shared.path_links:
        assert link in msg
    assert "rx200/gripper_prop_link" not in msg  # only the path is listed


def test_landmark_not_on_path_raises(rx200_shared):
    with pytest.raises(ValueError, match="landmark link 'rx200/left_finger_link'"):
        RobotModel(rx200_shared.urdf_source, "rx200/ee_gripper_link", elbow_link="rx200/left_finger_link")


def test_chain_needs_two_links(rx200_shared):
    with pytest.raises(ValueError, match="at least 2"):
        RobotModel(rx200_shared.urdf_source, "rx200/ee_gripper_link", chain_links=["rx200/ee_gripper_link"])


def test_path_links_are_the_urdf_path(rx200_shared, rx200_ref):
    # Walk the reference tree up from the EE.
    links, link = [], "rx200/ee_gripper_link"
    while link != rx200_ref.root_link:
        links.append(link)
        link = rx200_ref.joints[rx200_ref.parent_joint[link]]["parent"]
    assert rx200_shared.path_links == (rx200_ref.root_link, *reversed(links))


# ------------------------------------------------------------------ chains and landmarks


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_builtin_default_chain_is_the_landmarks(name):
    model, cfg = load_robot(name)
    assert model.chain_links == (model.shoulder_link, model.elbow_link, model.ee_link)
    assert (model.shoulder_link, model.elbow_link, model.ee_link) == (cfg.shoulder_link, cfg.elbow_link, cfg.ee_link)


@pytest.mark.parametrize(
    "name, shoulder, elbow",
    [("rx200", "rx200/upper_arm_link", "rx200/forearm_link"), ("panda", "panda_link2", "panda_link4")],
)
def test_auto_landmarks_without_config(name, shoulder, elbow, shared_robot):
    r = shared_robot(name)
    model = RobotModel(r.urdf, r.ee_link)
    assert (model.shoulder_link, model.elbow_link) == (shoulder, elbow)
    assert model.chain_links == (shoulder, elbow, r.ee_link)


def test_reference_chain_preset_is_spec_list(rx200_ref):
    model, _ = load_robot("rx200", chain="reference")
    assert model.chain_links == RX200_REFERENCE_CHAIN
    q = model.random_q(20, seeded("reference chain"))
    assert model.fk(q).p_root_chain.shape == (20, 5, 3)
    assert_fk_matches_reference(model, rx200_ref, q)


def test_unknown_chain_preset_raises():
    with pytest.raises(ValueError) as info:
        load_robot("rx200", chain="no_such_preset")
    msg = str(info.value)
    assert "'no_such_preset'" in msg and "reference" in msg and "default" in msg


# ------------------------------------------------------------------ proportions


def test_rx200_proportions(rx200_shared, rx200_ref):
    T0 = rx200_ref.link_transforms({})
    origin = {link: T[:3, 3] for link, T in T0.items()}
    upper_ref = np.linalg.norm(origin["rx200/forearm_link"] - origin["rx200/upper_arm_link"])
    fore_ref = np.linalg.norm(origin["rx200/ee_gripper_link"] - origin["rx200/forearm_link"])
    assert upper_ref == pytest.approx(0.2062, abs=1e-4) and fore_ref == pytest.approx(0.358575, abs=1e-9)
    for model in (rx200_shared, load_robot("rx200")[0]):
        arm = model.proportions()
        np.testing.assert_allclose(arm.p_root_shoulder.numpy(), origin["rx200/upper_arm_link"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.p_root_shoulder.numpy(), [0.0, 0.0, 0.10457], rtol=0, atol=1e-12)
        assert arm.p_root_shoulder.shape == (3,)
        assert arm.upper_arm_m == pytest.approx(upper_ref, abs=1e-9)
        assert arm.forearm_m == pytest.approx(fore_ref, abs=1e-9)
        assert arm.reach_m >= upper_ref + fore_ref - 1e-3
        assert arm.reach_m <= upper_ref + fore_ref + 1e-9


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_proportions_measured_on_the_model(name):
    model, _, ref = builtin_model_and_ref(name)
    arm = model.proportions(n_samples=512)
    q = torch.cat([model.home_q()[None], model.random_q(1000, seeded(name, 5))])
    home = ref_poses(ref, model.root_link, dict(zip(model.joint_names, model.home_q_np().tolist())))
    s0 = home[model.shoulder_link][:3, 3]  # the shoulder point
    np.testing.assert_allclose(arm.p_root_shoulder.numpy(), s0, rtol=0, atol=1e-12)
    # the reach from the shoulder point, where the reach check measures a target from; how far
    # the shoulder link moves from it
    d_up, d_fore, d_reach, d_moved = [], [], [], []
    for row in q.numpy():
        T = ref_poses(ref, model.root_link, dict(zip(model.joint_names, row.tolist())))
        s, e, h = (T[link][:3, 3] for link in (model.shoulder_link, model.elbow_link, model.ee_link))
        d_up.append(np.linalg.norm(e - s))
        d_fore.append(np.linalg.norm(h - e))
        d_reach.append(float(np.linalg.norm(h - s0)))
        d_moved.append(float(np.linalg.norm(s - s0)))
    # A hard upper bound: the sum of the rigid offsets between consecutive path links (no prismatic joints here).
    path = list(model.path_links)
    step = [np.linalg.norm(home[b][:3, 3] - home[a][:3, 3]) for a, b in zip(path, path[1:])]

    def along(a: str, b: str) -> float:
        return float(sum(step[path.index(a) : path.index(b)]))

    bounds = {
        "upper": along(model.shoulder_link, model.elbow_link),
        "fore": along(model.elbow_link, model.ee_link),
        # the shoulder link stays within along(root, shoulder) of the root, so within twice that of its home
        "reach": along(model.shoulder_link, model.ee_link) + 2 * along(path[0], model.shoulder_link),
    }
    # the reach refined on the reference FK: the best local maximum from the five best samples
    from scipy.optimize import minimize

    limits = list(zip(model.lower_np, model.upper_np))

    def neg_reach(x):
        T = ref_poses(ref, model.root_link, dict(zip(model.joint_names, x.tolist())))
        return -float(np.linalg.norm(T[model.ee_link][:3, 3] - s0))

    reach_ref = max(-minimize(neg_reach, q[k].numpy(), method="L-BFGS-B", bounds=limits).fun for k in np.argsort(d_reach)[-5:])
    for key, value, d in (("upper", arm.upper_arm_m, d_up), ("fore", arm.forearm_m, d_fore), ("reach", arm.reach_m, d_reach)):
        # The arm stretched out: at least the home and (nearly) the densely sampled largest distance,
        # at most the length of the path between the two links.
        assert value >= d[0] - 1e-12, key
        assert value >= 0.99 * max(d), key
        assert value <= min(bounds[key] + 1e-9, (max(d) * 1.02 if key != "reach" else reach_ref * 1.002) + 1e-9), key
    assert arm.reach_m >= 0.998 * reach_ref, (arm.reach_m, reach_ref)  # the maximum, not a lesser local one
    # triangle inequality, with how far the shoulder link moves from the shoulder point
    assert arm.reach_m <= arm.upper_arm_m + arm.forearm_m + 2 * max(d_moved[:200]) + 1e-9
    assert arm.upper_arm_m > 0.05 and arm.forearm_m > 0.05


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_every_pose_the_arm_reaches_is_within_reach(name):
    """The reach check measures a target's hand from the shoulder point: every pose of the robot
    itself passes it, also where the shoulder link moves with the base joint (SO-101: its
    stretched arm, panned, is 0.45 m from the shoulder point, beyond the 0.411 m stretched arm),
    and the live Retargeter solves it."""
    from ocra_torch.loss.objective import fk_targets
    from ocra_torch.retargeter import Retargeter, RetargeterConfig
    from ocra_torch.targets.normalize import within_reach

    model, cfg = load_robot(name, dtype=torch.float64)
    arm = model.proportions()
    q = model.random_q(2000, seeded(name, 7))
    targets = fk_targets(model, q)
    assert bool(within_reach(targets, arm).all())
    far = int((targets.p_hand_m - arm.p_root_shoulder).norm(dim=-1).argmax())
    r = Retargeter(model, cfg.loss, RetargeterConfig(filter=None)).solve(targets[far], 0.0)
    assert r.ok, r.reason


# ------------------------------------------------------------------ registry and loading


def test_builtin_registry_loads_every_robot():
    robots = builtin_robots()
    assert set(BUILTIN_NAMES) <= set(robots)
    expected_dof = {"rx200": 5, "panda": 7, "ur5": 6, "so101": 5}
    for name, path in robots.items():
        assert path.is_file() and path.suffix == ".yaml"
        model, cfg = load_robot(name)
        assert isinstance(cfg, RobotConfig) and cfg.name == name and model.name == name
        assert cfg.urdf_path().is_file()
        assert model.ee_link == cfg.ee_link
        if name in expected_dof:
            assert model.dof == expected_dof[name], name
        assert load_config(name) == cfg


def test_default_robot_is_rx200():
    model, cfg = load_robot()
    assert cfg.name == "rx200" and model.joint_names == RX200_ARM_JOINTS


@pytest.mark.parametrize("name", ["panda", "kinova_gen3"])
def test_load_robot_from_urdf_and_ee(name, shared_robot):
    r = shared_robot(name)
    model, cfg = load_robot(urdf=r.urdf, ee_link=r.ee_link)
    ref = ReferenceFK(r.urdf)
    assert model.ee_link == r.ee_link and cfg.name == r.urdf.stem
    assert model.dof == 7
    assert set(model.joint_names) <= set(ref.actuated_joints)
    assert_fk_matches_reference(model, ref, model.random_q(20, seeded(name, 6)))


def test_load_robot_urdf_without_ee_raises(shared_urdf):
    with pytest.raises(ValueError, match="ee_link"):
        load_robot(urdf=shared_urdf("panda"))


def test_load_robot_unknown_name_raises():
    with pytest.raises(ValueError) as info:
        load_robot("no_such_robot")
    msg = str(info.value)
    assert "'no_such_robot'" in msg and "--urdf" in msg
    for name in BUILTIN_NAMES:
        assert name in msg


def test_load_robot_ee_override():
    model, cfg = load_robot("rx200", ee_link="rx200/wrist_link")
    assert model.ee_link == "rx200/wrist_link" and cfg.ee_link == "rx200/wrist_link"
    assert model.joint_names == ("waist", "shoulder", "elbow", "wrist_angle")
    assert model.chain_links == ("rx200/upper_arm_link", "rx200/forearm_link", "rx200/wrist_link")


def test_load_config_from_yaml_file(tmp_path):
    (tmp_path / "urdfs").mkdir()
    (tmp_path / "urdfs" / "arm.urdf").write_text(MIMIC_ARM)
    yaml_path = tmp_path / "my_arm.yaml"
    yaml_path.write_text(
        "urdf: urdfs/arm.urdf\nee_link: tip\nchain_presets:\n  short: [l2, tip]\nloss: {alpha: 2.0, kind: reference}\n"
    )
    cfg = load_config(yaml_path)
    assert cfg.name == "my_arm"
    assert cfg.urdf_path().resolve() == (tmp_path / "urdfs" / "arm.urdf").resolve()
    assert cfg.loss.alpha == 2.0 and cfg.loss.kind == "reference"
    assert cfg.chain_presets == {"short": ("l2", "tip")}
    model, _ = load_robot(yaml_path, chain="short")
    assert model.chain_links == ("l2", "tip") and model.joint_names == ("j1", "j2", "j4", "slide")


def test_load_config_bad_key_names_file(tmp_path):
    yaml_path = tmp_path / "bad.yaml"
    yaml_path.write_text("urdf: x.urdf\nee_link: tip\nloss: {alpah: 1.0}\n")
    with pytest.raises(ValueError) as info:
        load_config(yaml_path)
    msg = str(info.value)
    assert str(yaml_path) in msg and "alpah" in msg and "alpha" in msg


def test_fixed_joints_value_must_be_within_limits_and_joint_movable():
    cfg = load_config("rx200")
    with pytest.raises(ValueError, match=r"outside its limits"):
        RobotModel(cfg.urdf_path(), cfg.ee_link, fixed_joints={"wrist_rotate": 5.0})
    with pytest.raises(ValueError, match=r"'ee_arm' is not on the path .* as a movable joint"):
        RobotModel(cfg.urdf_path(), cfg.ee_link, fixed_joints={"ee_arm": 0.3})


def test_load_robot_with_another_ee_picks_landmarks_on_the_new_path():
    model, _ = load_robot("rx200", ee_link="rx200/wrist_link")
    assert model.ee_link == "rx200/wrist_link"
    assert model.joint_names == ("waist", "shoulder", "elbow", "wrist_angle")
    assert model.chain_links == (model.shoulder_link, model.elbow_link, "rx200/wrist_link")
    assert model.shoulder_link == "rx200/upper_arm_link" and model.elbow_link == "rx200/forearm_link"


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 10**400, "abc", True])
def test_fixed_joint_value_must_be_a_finite_number(value, shared_robot):
    # joint_1 is continuous (limits +-inf), so only the finiteness check can reject inf there;
    # 10**400 overflowed float() with an OverflowError before
    r = shared_robot("kinova_gen3")
    with pytest.raises(ValueError, match=r"fixed_joints: 'joint_1' = .* is not a finite number"):
        RobotModel(r.urdf, r.ee_link, fixed_joints={"joint_1": value})


def test_load_config_with_infinite_fixed_joint_fails_at_build(tmp_path, shared_robot):
    r = shared_robot("kinova_gen3")
    path = tmp_path / "gen3.yaml"
    path.write_text(f"urdf: {r.urdf}\nee_link: {r.ee_link}\nfixed_joints: {{joint_1: .inf}}\n")
    with pytest.raises(ValueError, match="not a finite number"):
        load_config(path).build()
