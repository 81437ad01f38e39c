"""URDF input checks (ocra_torch.model.urdf): a URDF that is not a tree, or that carries
non-finite or absurd numbers, is a clear ValueError naming the joint / link and the
attribute; it never hangs and never yields a model whose FK is NaN."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from ocra_torch.model.robot import RobotModel
from ocra_torch.model.urdf import arm_path, parse_urdf
from time_bound import time_bound

BOUND_S = 20  # the two-parent URDF looped forever (memory growing) before the tree check


def joint(name, parent, child, type_="revolute", origin='xyz="0 0 0.1" rpy="0 0 0"', axis="0 0 1",
          limit='lower="-1" upper="1" effort="1" velocity="1"') -> str:
    lim = f"<limit {limit}/>" if limit is not None else ""
    ax = f'<axis xyz="{axis}"/>' if axis is not None else ""
    return (f'<joint name="{name}" type="{type_}"><parent link="{parent}"/><child link="{child}"/>'
            f"<origin {origin}/>{ax}{lim}</joint>")


def urdf(links, joints, extra="") -> str:
    body = "".join(f'<link name="{n}"/>' for n in links) + "".join(joints) + extra
    return f'<?xml version="1.0"?><robot name="t">{body}</robot>'


ARM = dict(links=["base", "a", "b", "c"], joints=[joint("j1", "base", "a"), joint("j2", "a", "b"), joint("j3", "b", "c")])


def good_arm(**replace_joint) -> str:
    joints = list(ARM["joints"])
    for k, text in replace_joint.items():
        joints[int(k[1:]) - 1] = text
    return urdf(ARM["links"], joints)


def raises(text, ee="c", root=None) -> str:
    with time_bound(BOUND_S), pytest.raises(ValueError) as info:
        arm_path(text, ee, root)
    return str(info.value)


def test_good_arm_loads():
    p = arm_path(good_arm(), "c")
    assert [j.name for j in p.joints] == ["j1", "j2", "j3"]


# ------------------------------------------------------------------ tree structure
def test_link_with_two_parents_in_a_cycle_is_an_error_not_a_hang():
    # The case: 'a' is the child of j1 (from base) and of j4 (from b), so walking up
    # from c went c -> b -> a -> b -> ... for ever.
    text = urdf(ARM["links"], ARM["joints"] + [joint("j4", "b", "a")])
    msg = raises(text)
    assert "'a' has 2 parents" in msg and "'j1'" in msg and "'j4'" in msg
    assert "must be a tree" in msg


def test_link_with_two_parents_without_cycle_is_an_error():
    text = urdf(["base", "a", "b", "c"], [joint("j1", "base", "a"), joint("j2", "base", "b"),
                                          joint("j3", "a", "c"), joint("j4", "b", "c")])
    msg = raises(text)
    assert "'c' has 2 parents" in msg and "'j3'" in msg and "'j4'" in msg


def test_cycle_below_no_root_is_an_error_not_a_hang():
    # every link has one parent, but a and b are each other's parent: no root above them
    text = urdf(["base", "a", "b"], [joint("j1", "a", "b"), joint("j2", "b", "a")])
    msg = raises(text, ee="b", root="base")
    assert "cycle" in msg and "'j1'" in msg and "'j2'" in msg and "must be a tree" in msg


def test_self_parent_joint_is_a_cycle():
    text = urdf(["base", "a"], [joint("j1", "base", "a"), joint("loop", "a", "a")])
    msg = raises(text, ee="a")
    assert "'a' has 2 parents" in msg


def test_several_roots_are_an_error_even_with_root_link_given():
    text = urdf(ARM["links"] + ["stray"], ARM["joints"])
    msg = raises(text, root="base")
    assert "2 root links" in msg and "'stray'" in msg and "must be a tree" in msg


@pytest.mark.parametrize("role", ["parent", "child"])
def test_joint_naming_a_missing_link_is_an_error(role):
    j = joint("jx", "ghost", "c") if role == "parent" else joint("jx", "c", "ghost")
    msg = raises(urdf(ARM["links"], ARM["joints"] + [j]))
    assert f"joint 'jx' names {role} link 'ghost'" in msg


def test_duplicate_link_names_are_an_error():
    msg = raises(urdf(ARM["links"] + ["b"], ARM["joints"]))
    assert "duplicate link name(s) ['b']" in msg


def test_duplicate_joint_names_are_an_error():
    joints = [joint("j1", "base", "a"), joint("j2", "a", "b"), joint("j2", "b", "c")]
    msg = raises(urdf(ARM["links"], joints))
    assert "duplicate joint name(s) ['j2']" in msg


def test_real_urdf_with_an_extra_parent_is_an_error(shared_urdf):
    text = shared_urdf("rx200").read_text()
    extra = joint("extra_parent", "rx200/wrist_link", "rx200/upper_arm_link")
    msg = raises(text.replace("</robot>", extra + "</robot>"), ee="rx200/ee_gripper_link")
    assert "'rx200/upper_arm_link' has 2 parents" in msg and "'extra_parent'" in msg


# ------------------------------------------------------------------ numbers
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
@pytest.mark.parametrize(
    "where, attr",
    [
        ("origin xyz", "origin xyz (m)"),
        ("origin rpy", "origin rpy (rad)"),
        ("axis", "axis"),
        ("lower", "limit lower"),
        ("upper", "limit upper"),
        ("velocity", "limit velocity"),
        ("effort", "limit effort"),
    ],
)
def test_non_finite_joint_value_names_joint_and_attribute(where, attr, bad):
    origin, axis = 'xyz="0 0 0.1" rpy="0 0 0"', "0 0 1"
    lim = {"lower": "-1", "upper": "1", "effort": "1", "velocity": "1"}
    if where == "origin xyz":
        origin = f'xyz="0 {bad} 0.1" rpy="0 0 0"'
    elif where == "origin rpy":
        origin = f'xyz="0 0 0.1" rpy="0 0 {bad}"'
    elif where == "axis":
        axis = f"0 {bad} 1"
    else:
        lim[where] = bad
    limit = " ".join(f'{k}="{v}"' for k, v in lim.items())
    msg = raises(good_arm(j2=joint("j2", "a", "b", origin=origin, axis=axis, limit=limit)))
    assert f"joint 'j2' has a non-finite {attr}" in msg


def test_non_finite_link_origin_names_link():
    extra_link = '<link name="d"><visual><origin xyz="0 0 nan"/><geometry><box size="1 1 1"/></geometry></visual></link>'
    text = urdf(ARM["links"], ARM["joints"] + [joint("j4", "c", "d", type_="fixed")], extra_link)
    msg = raises(text)
    assert "link 'd' (visual) has a non-finite origin xyz" in msg


def test_huge_origin_is_an_error():
    msg = raises(good_arm(j2=joint("j2", "a", "b", origin='xyz="1e300 0 0"')))
    assert "joint 'j2' has origin xyz (m)" in msg and "beyond 1000" in msg


def test_huge_axis_is_normalised_not_overflowed():
    p = arm_path(good_arm(j2=joint("j2", "a", "b", axis="0 1e300 0")), "c")
    np.testing.assert_array_equal(p.joints[1].axis, [0.0, 1.0, 0.0])


@pytest.mark.parametrize("on_path", [True, False])
def test_zero_axis_of_a_moving_joint_is_an_error(on_path):
    bad = joint("jz", "c" if on_path else "a", "d", axis="0 0 0")
    text = urdf(ARM["links"] + ["d"], ARM["joints"] + [bad])
    msg = raises(text, ee="d" if on_path else "c")
    assert "joint 'jz' (revolute) has a zero axis" in msg


def test_zero_axis_of_a_fixed_joint_is_ignored():
    text = urdf(ARM["links"] + ["d"], ARM["joints"] + [joint("jf", "c", "d", type_="fixed", axis="0 0 0", limit=None)])
    assert arm_path(text, "d").joints[-1].type == "fixed"


# ------------------------------------------------------------------ velocity limits
@pytest.mark.parametrize("velocity", ["0", "-2"])
def test_velocity_not_positive_on_the_path_is_an_error(velocity):
    lim = f'lower="-1" upper="1" effort="1" velocity="{velocity}"'
    msg = raises(good_arm(j2=joint("j2", "a", "b", limit=lim)))
    assert "joint 'j2'" in msg and "must be > 0" in msg


def test_velocity_zero_off_the_path_is_accepted():
    # real URDFs (romeo's fingers, kinova's mounting block) write velocity="0" on joints
    # no arm path uses; only the velocities the retargeter applies must be > 0
    finger = joint("finger", "b", "f", limit='lower="0" upper="1" effort="0" velocity="0"')
    p = arm_path(urdf(ARM["links"] + ["f"], ARM["joints"] + [finger]), "c")
    assert [j.velocity for j in p.joints] == [1.0, 1.0, 1.0]


def test_missing_velocity_attribute_does_not_parse():
    msg = raises(good_arm(j2=joint("j2", "a", "b", limit='lower="-1" upper="1" effort="1"')))
    assert "velocity" in msg and "could not parse URDF" in msg


def test_joint_without_limit_has_no_velocity_limit():
    p = arm_path(good_arm(j2=joint("j2", "a", "b", type_="continuous", limit=None)), "c")
    assert p.joints[1].velocity == math.inf


def test_bad_urdf_file_fails_robot_model_with_the_same_message(tmp_path):
    path = tmp_path / "two_parents.urdf"
    path.write_text(urdf(ARM["links"], ARM["joints"] + [joint("j4", "b", "a")]))
    with time_bound(BOUND_S), pytest.raises(ValueError, match=re.escape(str(path)) + ".*'a' has 2 parents"):
        RobotModel(path, "c")


def test_every_shared_and_builtin_urdf_passes_the_checks(shared_dir):
    from ocra_torch.robots import builtin_robots, load_config

    paths = sorted((shared_dir / "robots").glob("*/*.urdf"))
    paths += [load_config(n).urdf_path() for n in builtin_robots()]
    assert paths
    for path in paths:
        parse_urdf(path.read_text(), str(path))
