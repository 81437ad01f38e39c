"""Checks of the independent reference FK (tests/reference_fk.py) and of the
project's built-in rx200 URDF against the real rx200 description.

The real robot descriptions live outside the repository, in the shared data
folder next to it; tests that need them are skipped when it is absent.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_fk import ReferenceFK, rot_x, rot_y, rot_z, rpy_to_matrix  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(__file__).resolve().parents[2] / "shared"
ROBOTS = SHARED / "robots"
PROJECT_RX200 = REPO / "ocra_torch" / "robots" / "rx200" / "rx200.urdf"

SHARED_URDFS = {
    "rx200": ROBOTS / "rx200" / "rx200.urdf",
    "panda": ROBOTS / "panda" / "panda.urdf",
    "ur5": ROBOTS / "ur5" / "ur5.urdf",
    "kinova_gen3": ROBOTS / "kinova_gen3" / "gen3.urdf",
    "so101": ROBOTS / "so101" / "so101.urdf",
}

# (end-effector link, its position at q = 0 in the root frame, rounded to 1 mm)
ZERO_POSE_EE = {
    "rx200": ("rx200/ee_gripper_link", (0.409, 0.0, 0.305)),
    "panda": ("panda_hand_tcp", (0.088, 0.0, 0.823)),
    "ur5": ("ee_link", (0.817, 0.191, -0.005)),
    "kinova_gen3": ("end_effector_link", (0.0, -0.025, 1.187)),
    "so101": ("gripper_frame_link", (0.391, 0.0, 0.226)),
}


def shared_urdf(robot: str) -> Path:
    path = SHARED_URDFS[robot]
    if not path.is_file():
        pytest.skip(f"shared robot data not found: {path} (expected the shared folder at {SHARED})")
    return path


def random_q(fk: ReferenceFK, rng: np.random.Generator) -> dict[str, float]:
    """Uniform random values for the actuated joints, inside their limits
    (continuous joints and joints without position limits: [-pi, pi])."""
    q = {}
    for name in fk.actuated_joints:
        lim = fk.joints[name]["limit"] or {}
        lo, hi = lim.get("lower"), lim.get("upper")
        if fk.joints[name]["type"] == "continuous" or lo is None or hi is None or lo >= hi:
            lo, hi = -np.pi, np.pi
        q[name] = float(rng.uniform(lo, hi))
    return q


# ----------------------------------------------------------------- real URDFs


@pytest.mark.parametrize("robot", sorted(ZERO_POSE_EE))
def test_zero_pose_end_effector(robot):
    fk = ReferenceFK(shared_urdf(robot))
    link, expected = ZERO_POSE_EE[robot]
    T = fk.link_transforms({})[link]
    np.testing.assert_allclose(T[:3, 3], expected, atol=1e-3, rtol=0)


@pytest.mark.parametrize("robot", sorted(SHARED_URDFS))
def test_rotations_orthonormal_at_random_q(robot):
    fk = ReferenceFK(shared_urdf(robot))
    rng = np.random.default_rng(1234)
    for _ in range(20):
        for link, T in fk.link_transforms(random_q(fk, rng)).items():
            R = T[:3, :3]
            assert T.dtype == np.float64
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12, rtol=0, err_msg=link)
            assert abs(np.linalg.det(R) - 1.0) < 1e-12, link
            np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize("robot", sorted(SHARED_URDFS))
def test_structure_parsed(robot):
    fk = ReferenceFK(shared_urdf(robot))
    assert len(fk.joints) == len(fk.links) - 1
    assert fk.root_link in fk.links
    assert set(fk.link_transforms({})) == set(fk.links)
    np.testing.assert_array_equal(fk.link_transforms({})[fk.root_link], np.eye(4))


def test_rx200_right_finger_mimics_left_finger():
    fk = ReferenceFK(shared_urdf("rx200"))
    assert fk.joints["right_finger"]["mimic"] == ("left_finger", -1.0, 0.0)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = random_q(fk, rng)
        # A value given for the mimic joint itself must be ignored.
        T = fk.link_transforms({**q, "right_finger": 0.5})
        base = T["rx200/fingers_link"]
        left = np.linalg.inv(base) @ T["rx200/left_finger_link"]
        right = np.linalg.inv(base) @ T["rx200/right_finger_link"]
        d = q["left_finger"]
        np.testing.assert_allclose(left[:3, 3], [0.0, d, 0.0], atol=1e-14)
        np.testing.assert_allclose(right[:3, 3], [0.0, -d, 0.0], atol=1e-14)
        np.testing.assert_allclose(left[:3, :3], np.eye(3), atol=1e-14)
        np.testing.assert_allclose(right[:3, :3], np.eye(3), atol=1e-14)
        assert fk.joint_values(q)["right_finger"] == -q["left_finger"]


def test_panda_mimic_defaults_to_multiplier_one():
    fk = ReferenceFK(shared_urdf("panda"))
    assert fk.joints["panda_finger_joint2"]["mimic"] == ("panda_finger_joint1", 1.0, 0.0)
    assert fk.joint_values({"panda_finger_joint1": 0.03})["panda_finger_joint2"] == 0.03


def test_unknown_joint_name_rejected():
    fk = ReferenceFK(shared_urdf("rx200"))
    with pytest.raises(KeyError):
        fk.link_transforms({"not_a_joint": 1.0})


# ------------------------------------------------------- hand-made URDF files

PLANAR_2LINK = """<?xml version="1.0"?>
<robot name="planar2">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" velocity="1" effort="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="{L1} 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" velocity="1" effort="1"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="l2"/><child link="tip"/>
    <origin xyz="{L2} 0 0" rpy="0 0 0"/>
  </joint>
</robot>
"""


def test_planar_two_link_closed_form(tmp_path):
    L1, L2 = 0.7, 0.4
    path = tmp_path / "planar2.urdf"
    path.write_text(PLANAR_2LINK.format(L1=L1, L2=L2))
    fk = ReferenceFK(path)
    assert fk.root_link == "base"
    assert fk.actuated_joints == ["j1", "j2"]
    for q1, q2 in [(0.0, 0.0), (0.3, -0.5), (np.pi / 2, np.pi / 2), (-2.0, 1.25), (3.0, -3.0)]:
        T = fk.link_transforms({"j1": q1, "j2": q2})
        x = L1 * np.cos(q1) + L2 * np.cos(q1 + q2)
        y = L1 * np.sin(q1) + L2 * np.sin(q1 + q2)
        np.testing.assert_allclose(T["tip"][:3, 3], [x, y, 0.0], atol=1e-14, rtol=0)
        np.testing.assert_allclose(T["tip"][:3, :3], rot_z(q1 + q2), atol=1e-14, rtol=0)
        np.testing.assert_allclose(
            T["l2"][:3, 3], [L1 * np.cos(q1), L1 * np.sin(q1), 0.0], atol=1e-14, rtol=0
        )


CONVENTIONS = """<?xml version="1.0"?>
<robot name="conventions">
  <link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/><link name="f"/>
  <joint name="no_axis" type="revolute">
    <parent link="a"/><child link="b"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
  <joint name="rpy_fixed" type="fixed">
    <parent link="b"/><child link="c"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.4 -0.5 0.6"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="c"/><child link="d"/>
    <axis xyz="0 0 2"/>
    <limit lower="0" upper="1" velocity="1" effort="1"/>
  </joint>
  <joint name="spin" type="continuous">
    <parent link="d"/><child link="e"/>
    <axis xyz="1 1 0"/>
  </joint>
  <joint name="follow" type="revolute">
    <parent link="e"/><child link="f"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
    <mimic joint="no_axis" multiplier="2.5" offset="-0.1"/>
  </joint>
</robot>
"""


def test_urdf_conventions(tmp_path):
    path = tmp_path / "conventions.urdf"
    path.write_text(CONVENTIONS)
    fk = ReferenceFK(path)
    a, s, w = 0.37, 0.21, -1.1
    T = fk.link_transforms({"no_axis": a, "slide": s, "spin": w})

    # Missing <origin>: identity; missing <axis>: (1, 0, 0).
    np.testing.assert_allclose(T["b"][:3, :3], rot_x(a), atol=1e-15)
    np.testing.assert_allclose(T["b"][:3, 3], 0.0, atol=0)

    # rpy is fixed-axis XYZ: Rz(yaw) Ry(pitch) Rx(roll).
    R_c = rot_z(0.6) @ rot_y(-0.5) @ rot_x(0.4)
    np.testing.assert_allclose(rpy_to_matrix([0.4, -0.5, 0.6]), R_c, atol=1e-15)
    T_bc = np.eye(4)
    T_bc[:3, :3] = R_c
    T_bc[:3, 3] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(T["c"], T["b"] @ T_bc, atol=1e-15)

    # Prismatic along a normalised axis: (0, 0, 2) -> +z, distance s.
    T_cd = np.linalg.inv(T["c"]) @ T["d"]
    np.testing.assert_allclose(T_cd[:3, 3], [0.0, 0.0, s], atol=1e-15)
    np.testing.assert_allclose(T_cd[:3, :3], np.eye(3), atol=1e-15)

    # Continuous about (1, 1, 0)/sqrt(2): compare with Rz(45deg) Rx(w) Rz(-45deg).
    T_de = np.linalg.inv(T["d"]) @ T["e"]
    R_expected = rot_z(np.pi / 4) @ rot_x(w) @ rot_z(-np.pi / 4)
    np.testing.assert_allclose(T_de[:3, :3], R_expected, atol=1e-14)

    # Mimic with multiplier and offset.
    T_ef = np.linalg.inv(T["e"]) @ T["f"]
    np.testing.assert_allclose(T_ef[:3, :3], rot_y(2.5 * a - 0.1), atol=1e-14)


# ------------------------------------------- project's built-in rx200 URDF


def test_project_rx200_is_self_contained():
    text = PROJECT_RX200.read_text()
    assert text.lstrip().startswith("<?xml")
    first_comment = text.split("<!--", 1)[1].split("-->", 1)[0]
    assert "ocra-torch" in first_comment and "ReactorX 200" in first_comment
    assert "Trossen Robotics" in first_comment
    root = ET.fromstring(text.encode())
    assert root.get("name") == "rx200"
    assert root.find(".//mesh") is None
    assert root.find(".//texture") is None
    # No external resources at all (meshes, textures, package:// URIs).
    assert not [el.tag for el in root.iter() if "filename" in el.attrib]
    materials = {m.get("name") for m in root.iter("material")}
    assert len(materials) == 1
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                geom = el.find("geometry")
                assert len(geom) == 1 and geom[0].tag in ("box", "cylinder", "sphere")
        inertial = link.find("inertial")
        assert inertial is not None, link.get("name")
        assert float(inertial.find("mass").get("value")) > 0
        inertia = inertial.find("inertia").attrib
        I = np.array(
            [
                [inertia["ixx"], inertia["ixy"], inertia["ixz"]],
                [inertia["ixy"], inertia["iyy"], inertia["iyz"]],
                [inertia["ixz"], inertia["iyz"], inertia["izz"]],
            ],
            dtype=float,
        )
        ev = np.linalg.eigvalsh(I)
        assert ev.min() > 0, link.get("name")
        assert 2 * ev.max() <= ev.sum() * (1 + 1e-9), link.get("name")  # triangle inequality


def test_project_rx200_zero_pose():
    fk = ReferenceFK(PROJECT_RX200)
    assert fk.root_link == "rx200/base_link"
    T = fk.link_transforms({})["rx200/ee_gripper_link"]
    np.testing.assert_allclose(T[:3, 3], (0.409, 0.0, 0.305), atol=1e-3, rtol=0)
    assert fk.actuated_joints == [
        "waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate", "gripper", "left_finger",
    ]


def _joint_signature(el: ET.Element) -> dict:
    """Kinematic content of a <joint> as raw attribute strings."""

    def attrs(tag):
        sub = el.find(tag)
        return None if sub is None else dict(sub.attrib)

    return {
        "type": el.get("type"),
        "parent": el.find("parent").get("link"),
        "child": el.find("child").get("link"),
        "origin": attrs("origin"),
        "axis": attrs("axis"),
        "limit": attrs("limit"),
        "mimic": attrs("mimic"),
    }


def test_project_rx200_joints_match_shared_verbatim():
    shared = ET.parse(shared_urdf("rx200")).getroot()
    project = ET.parse(PROJECT_RX200).getroot()
    assert project.get("name") == shared.get("name") == "rx200"
    assert sorted(l.get("name") for l in project.findall("link")) == sorted(
        l.get("name") for l in shared.findall("link")
    )
    sj = {j.get("name"): _joint_signature(j) for j in shared.findall("joint")}
    pj = {j.get("name"): _joint_signature(j) for j in project.findall("joint")}
    assert set(pj) == set(sj)
    for name in sj:
        assert pj[name] == sj[name], name


def test_project_rx200_fk_matches_shared():
    ref = ReferenceFK(shared_urdf("rx200"))
    mine = ReferenceFK(PROJECT_RX200)
    assert mine.root_link == ref.root_link
    assert set(mine.links) == set(ref.links)
    assert set(mine.actuated_joints) == set(ref.actuated_joints)
    rng = np.random.default_rng(20240601)
    for _ in range(200):
        q = random_q(ref, rng)
        Ta = ref.link_transforms(q)
        Tb = mine.link_transforms(q)
        for link in ref.links:
            np.testing.assert_allclose(Tb[link], Ta[link], atol=1e-12, rtol=0, err_msg=link)
