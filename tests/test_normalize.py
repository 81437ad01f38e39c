"""Tests for ocra_torch.targets.normalize (scaling the human arm to the robot, reach check; SPEC section 2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.normalize import IDENTITY, NormalizeConfig, normalize_to_robot, within_reach
from ocra_torch.model.robot import ArmProportions
from ocra_torch.robots import load_robot

F64 = torch.float64


@pytest.fixture(scope="module", params=["rx200", "panda"])
def arm(request) -> ArmProportions:
    # the modes themselves, without the robot's workspace map (tests/test_workspace.py tests that)
    model, _ = load_robot(request.param, workspace=IDENTITY)
    return model.proportions()


def human_arms(n: int = 16, seed: int = 0) -> HumanFrames:
    """Human-sized arms (upper arm ~0.3 m, forearm ~0.25 m), shoulder anywhere, random hand quats."""
    rng = np.random.default_rng(seed)
    s = rng.normal(scale=0.5, size=(n, 3)) + [0.0, -0.2, 1.4]
    d1 = rng.normal(size=(n, 3))
    d2 = rng.normal(size=(n, 3))
    e = s + rng.uniform(0.25, 0.35, size=(n, 1)) * d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    h = e + rng.uniform(0.2, 0.3, size=(n, 1)) * d2 / np.linalg.norm(d2, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4))
    return HumanFrames.from_arrays(s, e, h, q / np.linalg.norm(q, axis=1, keepdims=True), side="left")


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def np_fields(f: HumanFrames):
    return f.p_shoulder_m.numpy(), f.p_elbow_m.numpy(), f.p_hand_m.numpy()


def test_proportions_are_plausible(arm):
    # Measured from the model, not the reference's hard-coded 0.30 / 0.25 m.
    assert arm.p_root_shoulder.shape == (3,)
    assert 0.1 < arm.upper_arm_m < 0.5 and 0.1 < arm.forearm_m < 0.8
    assert arm.reach_m > 0.8 * (arm.upper_arm_m + arm.forearm_m)


def test_direction_mode(arm):
    f = human_arms()
    out = normalize_to_robot(f, arm, NormalizeConfig(mode="direction"))
    s, e, h = np_fields(f)
    s2, e2, h2 = np_fields(out)
    s0 = arm.p_root_shoulder.numpy()
    np.testing.assert_allclose(s2, np.broadcast_to(s0, s2.shape), atol=0)
    np.testing.assert_allclose(np.linalg.norm(e2 - s2, axis=1), arm.upper_arm_m, rtol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(h2 - e2, axis=1), arm.forearm_m, rtol=1e-13)
    np.testing.assert_allclose(unit(e2 - s2), unit(e - s), atol=1e-13)
    np.testing.assert_allclose(unit(h2 - e2), unit(h - e), atol=1e-13)
    # Orientation, side and batch shape pass through unchanged.
    np.testing.assert_array_equal(out.quat_hand_xyzw.numpy(), f.quat_hand_xyzw.numpy())
    assert out.side == "left" and out.batch_shape == f.batch_shape
    # The input is not modified in place.
    np.testing.assert_array_equal(f.p_shoulder_m.numpy(), s)


def test_direction_mode_is_the_default(arm):
    f = human_arms(4, seed=1)
    a = normalize_to_robot(f, arm)
    b = normalize_to_robot(f, arm, NormalizeConfig(mode="direction"))
    np.testing.assert_array_equal(a.p_hand_m.numpy(), b.p_hand_m.numpy())
    c = normalize_to_robot(f, arm, NormalizeConfig(mode="uniform"))
    assert np.abs(a.p_hand_m.numpy() - c.p_hand_m.numpy()).max() > 1e-3


def test_uniform_mode(arm):
    f = human_arms(seed=2)
    out = normalize_to_robot(f, arm, NormalizeConfig(mode="uniform"))
    s, e, h = np_fields(f)
    s2, e2, h2 = np_fields(out)
    s0 = arm.p_root_shoulder.numpy()
    np.testing.assert_allclose(s2, np.broadcast_to(s0, s2.shape), atol=0)
    up, fo = np.linalg.norm(e - s, axis=1), np.linalg.norm(h - e, axis=1)
    up2, fo2 = np.linalg.norm(e2 - s2, axis=1), np.linalg.norm(h2 - e2, axis=1)
    # Total length = the robot's; both segments scaled by the same factor.
    np.testing.assert_allclose(up2 + fo2, arm.upper_arm_m + arm.forearm_m, rtol=1e-13)
    np.testing.assert_allclose(up2 / up, fo2 / fo, rtol=1e-12)
    np.testing.assert_allclose(up2 / up, (arm.upper_arm_m + arm.forearm_m) / (up + fo), rtol=1e-12)
    # Shape preserved: same directions (so same elbow angle), same proportions.
    np.testing.assert_allclose(unit(e2 - s2), unit(e - s), atol=1e-13)
    np.testing.assert_allclose(unit(h2 - e2), unit(h - e), atol=1e-13)
    np.testing.assert_allclose(up2 / fo2, up / fo, rtol=1e-12)
    # Unlike direction mode, the robot's own segment lengths are not imposed.
    assert np.abs(up2 - arm.upper_arm_m).max() > 1e-3


def test_metric_mode(arm):
    f = human_arms(seed=3)
    out = normalize_to_robot(f, arm, NormalizeConfig(mode="metric"))
    s, e, h = np_fields(f)
    s2, e2, h2 = np_fields(out)
    np.testing.assert_allclose(s2, np.broadcast_to(arm.p_root_shoulder.numpy(), s2.shape), atol=0)
    np.testing.assert_allclose(e2 - s2, e - s, atol=1e-13)
    np.testing.assert_allclose(h2 - s2, h - s, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(h2 - e2, axis=1), np.linalg.norm(h - e, axis=1), rtol=1e-12)


@pytest.mark.parametrize("mode", ["direction", "uniform", "metric"])
def test_modes_keep_dtype_and_2d_batch(arm, mode):
    f = human_arms(6, seed=4)
    f2 = HumanFrames(*(getattr(f, n).reshape(2, 3, -1) for n in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")))
    out = normalize_to_robot(f2.to(dtype=torch.float32), arm, NormalizeConfig(mode=mode))
    assert out.batch_shape == (2, 3) and out.p_hand_m.dtype == torch.float32
    flat = normalize_to_robot(f, arm, NormalizeConfig(mode=mode))
    np.testing.assert_allclose(out.p_hand_m.reshape(6, 3).double().numpy(), flat.p_hand_m.numpy(), atol=1e-6)


def test_within_reach_hand_made_targets(arm):
    s0 = arm.p_root_shoulder
    rng = np.random.default_rng(6)
    dirs = torch.as_tensor(unit(rng.normal(size=(5, 3))))
    fractions = torch.tensor([0.0, 0.5, 0.999, 1.001, 1.5], dtype=F64)
    hand = s0 + fractions[:, None] * arm.reach_m * dirs
    t = HumanFrames(s0.expand(5, 3), s0 + 0.1 * dirs, hand, torch.tensor([[0, 0, 0, 1.0]] * 5, dtype=F64))
    assert within_reach(t, arm).tolist() == [True, True, True, False, False]
    assert within_reach(t, arm, margin=1.2).tolist() == [True, True, True, True, False]
    assert within_reach(t, arm, margin=0.8).tolist() == [True, True, False, False, False]
    assert within_reach(t, arm, margin=1.6).tolist() == [True] * 5
    # The check is about the hand only: a far-off elbow does not matter.
    t2 = HumanFrames(s0.expand(5, 3), s0 + 10.0 * dirs, hand, t.quat_hand_xyzw)
    assert within_reach(t2, arm).tolist() == [True, True, True, False, False]
    # An unbatched target gives a 0-d mask.
    one = within_reach(t[1], arm)
    assert one.shape == () and bool(one)


@pytest.mark.parametrize("mode", ["bogus", "Direction", ""])
def test_bad_mode_raises(mode):
    with pytest.raises(ValueError, match="mode"):
        NormalizeConfig(mode=mode)


@pytest.mark.parametrize("margin", [0.0, -1.0, float("nan")])
def test_bad_reach_margin_raises(margin):
    from ocra_torch.retargeter import RetargeterConfig

    with pytest.raises(ValueError, match="reach_margin"):
        RetargeterConfig(reach_margin=margin)


def test_straight_arm_in_direction_mode_is_within_reach(arm):
    f = HumanFrames.from_arrays(
        [[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]], [[0.3, 0.0, 0.0], [0.1, 0.2, 0.0]], [[0.55, 0.0, 0.0], [0.1, 0.2, -0.25]],
        [[0.0, 0.0, 0.0, 1.0]] * 2,
    )
    t = normalize_to_robot(f, arm)
    assert within_reach(t, arm).tolist() == [True, True]
