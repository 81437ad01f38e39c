"""Acceleration and jerk limits of the commanded motion (model.robot.MotionLimits, robot YAML motion_limits:)."""

import numpy as np
import pytest

from ocra_torch.config import ConfigError
from ocra_torch.model.robot import ACCELERATION_PER_VELOCITY, JERK_PER_ACCELERATION, MotionLimits
from ocra_torch.robots import load_config, load_robot

NAMES = ("a", "b", "c")
V = np.array([1.0, 2.0, 4.0])


def test_default_rule_scales_the_urdf_velocity():
    a, j = MotionLimits().resolve(NAMES, V)
    np.testing.assert_allclose(a, ACCELERATION_PER_VELOCITY * V)
    np.testing.assert_allclose(j, JERK_PER_ACCELERATION * ACCELERATION_PER_VELOCITY * V)


def test_number_list_and_mapping_forms():
    a, j = MotionLimits(acceleration=3.0, jerk=[10, 20, 30]).resolve(NAMES, V)
    np.testing.assert_allclose(a, [3, 3, 3])
    np.testing.assert_allclose(j, [10, 20, 30])
    a, j = MotionLimits(acceleration={"b": 7.0}).resolve(NAMES, V)
    np.testing.assert_allclose(a, [ACCELERATION_PER_VELOCITY * 1, 7.0, ACCELERATION_PER_VELOCITY * 4])
    np.testing.assert_allclose(j, JERK_PER_ACCELERATION * a)  # the jerk rule follows the resolved acceleration


@pytest.mark.parametrize(
    "limits, match",
    [
        (MotionLimits(acceleration=[1, 2]), "2 values for 3 joints"),
        (MotionLimits(jerk={"elbow": 5.0}), "not optimised joints"),
        (MotionLimits(acceleration=0.0), "finite and > 0"),
        (MotionLimits(jerk=[1, float("nan"), 1]), "finite and > 0"),
    ],
)
def test_bad_limits_are_named(limits, match):
    with pytest.raises(ValueError, match=match):
        limits.resolve(NAMES, V)


def test_builtin_yaml_values_reach_the_model():
    panda, _ = load_robot("panda")
    np.testing.assert_allclose(panda.acceleration_np, [3.75, 1.875, 2.5, 3.125, 3.75, 5.0, 5.0])
    np.testing.assert_allclose(panda.jerk_np, 300.0)
    for name in ("rx200", "ur5", "so101"):
        m, _ = load_robot(name)
        assert m.acceleration_np.shape == (m.dof,) and np.all(m.acceleration_np > 0) and np.all(m.jerk_np > 0)


def test_a_bad_yaml_value_names_the_file(tmp_path):
    cfg = load_config("rx200")
    text = (tmp_path / "bad.yaml")
    text.write_text(f"urdf: {cfg.urdf_path()}\nee_link: {cfg.ee_link}\nmotion_limits: {{acceleration: [1, 2]}}\n")
    with pytest.raises((ValueError, ConfigError), match="2 values for 5 joints"):
        load_robot(str(text))
    text.write_text(f"urdf: {cfg.urdf_path()}\nee_link: {cfg.ee_link}\nmotion_limits: {{jerks: 3}}\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_robot(str(text))


def test_a_joint_without_a_velocity_limit_has_none_and_the_command_generator_takes_it():
    """A URDF joint with no velocity limit (inf): the default rule gives it no acceleration or
    jerk limit either, and the command generator still plans (with its NO_LIMIT stand-ins)."""
    from ocra_torch.command.jerk import NO_LIMIT, JerkLimiter

    v = np.array([1.0, np.inf])
    a, j = MotionLimits().resolve(("a", "b"), v)
    assert np.isfinite(a[0]) and np.isinf(a[1]) and np.isinf(j[1])
    with pytest.raises(ValueError, match="every joint named"):
        MotionLimits(jerk={"b": float("inf")}).resolve(("a", "b"), v)
    lim = JerkLimiter([-1.0, -1.0], [1.0, 1.0], v, a, j)
    assert lim.v_max[1] == NO_LIMIT[0] and lim.a_max[1] == NO_LIMIT[1] and lim.j_max[1] == NO_LIMIT[2]
    lim.reset([0.0, 0.0])
    q = lim.step([0.5, 0.5], 0.1)
    assert q[1] == pytest.approx(0.5) and q[0] < 0.5  # the unlimited joint is there at once, the other on its way
