"""Joints whose range spans 2 pi: equivalent values, the nearest one within the limits, and the
offline path and the live Retargeter taking it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ocra_torch.model.branches import TWO_PI, nearest_equivalent, periodic_joints, periodic_mask, wrap_angle
from ocra_torch.robots import load_robot


def test_periodic_joints_are_the_unlimited_and_the_two_pi_wide():
    lo = np.array([-math.pi, -6.28318530718, -np.inf, 0.0, -3.0])
    hi = np.array([math.pi, 6.28318530718, np.inf, TWO_PI, 3.0])
    # +-pi is one turn wide: its two ends are the same angle
    np.testing.assert_array_equal(periodic_joints(lo, hi), [True, True, True, True, False])
    assert list(periodic_mask(load_robot("ur5")[0])) == [True] * 6
    assert not periodic_mask(load_robot("rx200")[0]).any()


def test_nearest_equivalent_is_the_closest_in_limit_value_of_the_same_angle():
    rng = np.random.default_rng(0)
    lo, hi = np.full(3, -TWO_PI), np.full(3, TWO_PI)
    lo[2], hi[2] = -1.0, TWO_PI - 1.0 + 1e-12  # exactly one turn wide
    periodic = np.array([True, False, True])
    for _ in range(2000):
        ref = rng.uniform(lo, hi)
        q = rng.uniform(lo, hi)
        out = nearest_equivalent(q, ref, periodic, lo, hi)
        assert out[1] == q[1]  # not periodic: unchanged
        for j in (0, 2):
            assert lo[j] <= out[j] <= hi[j]
            assert abs(wrap_angle(out[j] - q[j])) < 1e-9  # the same angle
            # no other in-limit value of that angle is nearer (brute force over turns)
            others = [q[j] + k * TWO_PI for k in range(-4, 5)]
            best = min((v for v in others if lo[j] <= v <= hi[j]), key=lambda v: abs(v - ref[j]))
            assert abs(out[j] - ref[j]) <= abs(best - ref[j]) + 1e-9


def test_a_solution_a_turn_away_comes_back_to_the_last_command():
    """The live Retargeter's multi-start may find any of the equivalent values of a +-2 pi joint;
    the command takes the one nearest the last command (never a swing of a full turn)."""
    from ocra_torch.loss.objective import fk_targets
    from ocra_torch.retargeter import Retargeter, RetargeterConfig

    model, cfg = load_robot("ur5")
    q = torch.as_tensor(model.home_q_np()) + 0.3
    target = fk_targets(model, q)
    # the last command one turn down on the base joint: of the solution's equivalents within
    # the +-2 pi limits (about 0.3 and 0.3 - 2 pi) the command must be the one near it
    q_last = q.numpy().copy()
    q_last[0] = q_last[0] - TWO_PI + 0.05
    rt = Retargeter(model, cfg.loss, RetargeterConfig(command=None), q_initial_rad=q_last)
    r = rt.solve(target, t_s=0.0)
    assert r.ok and r.mode == "multistart"
    assert abs(r.q_rad[0] - q_last[0]) < 0.2, (r.q_rad[0], q_last[0])
    assert abs(wrap_angle(r.q_rad[0] - float(q[0]))) < 1e-3


def test_frames_solved_alone_keep_a_full_turn_joint_continuous():
    """multistart mode solves each frame alone; each +-2 pi joint's equivalent values are equally
    good, so without unwrapping consecutive frames may jump by a turn. The output takes the value
    nearest the frame before. (A frame may still change IK branch, the shoulder or wrist
    flipping by about pi: avoiding that is sequence mode's business.)"""
    from ocra_torch.loss.objective import fk_targets
    from ocra_torch.offline.retarget import RetargetConfig, retarget_clip
    from ocra_torch.solvers.lbfgs import LbfgsConfig
    from ocra_torch.targets.normalize import NormalizeConfig

    model, cfg = load_robot("ur5")
    T = 40
    t = np.arange(T) / 30.0
    q = np.tile(model.home_q_np() + np.array([0.0, -0.8, 1.0, -0.5, 0.6, 0.3]), (T, 1))
    q[:, 0] = np.linspace(2.6, 3.6, T)  # the base crosses +pi
    q[:, 5] = np.linspace(-3.3, -2.9, T)  # the wrist crosses -pi
    tg = fk_targets(model, torch.as_tensor(q))
    rc = RetargetConfig(mode="multistart", multistart=LbfgsConfig(num_starts=8, max_iter=150), normalize=NormalizeConfig("metric"))
    r = retarget_clip(model, t, tg, cfg.loss, rc)
    out = r.trajectory.q_rad
    assert np.isfinite(out).all()
    assert np.all(out >= model.lower_np) and np.all(out <= model.upper_np)
    # brute force: no other value of the same angle within the limits is nearer the frame before
    for t_i in range(1, T):
        for j in range(model.dof):
            others = [out[t_i, j] + k * TWO_PI for k in range(-3, 4)]
            best = min((v for v in others if model.lower_np[j] <= v <= model.upper_np[j]), key=lambda v: abs(v - out[t_i - 1, j]))
            assert abs(out[t_i, j] - out[t_i - 1, j]) <= abs(best - out[t_i - 1, j]) + 1e-9, (t_i, j)
    assert np.abs(np.diff(out[:, 0])).max() < 4.0  # no turn: at most a change of IK branch (about pi)


def test_crossable_joints_have_half_a_turn_beyond_one():
    """The joints whose steps the sequence selection takes modulo 2 pi: periodic ones with a range
    of at least 3 pi (or none); a joint of exactly one turn cannot pass its edge."""
    from ocra_torch.model.branches import crossable_joints

    lo = np.array([-2 * math.pi, -math.pi, -math.inf, -1.0, -1.5 * math.pi])
    hi = np.array([2 * math.pi, math.pi, math.inf, 1.0, 1.5 * math.pi])
    periodic = periodic_joints(lo, hi)
    assert periodic.tolist() == [True, True, True, False, True]
    assert crossable_joints(lo, hi, periodic).tolist() == [True, False, True, False, True]
    ur5, _ = load_robot("ur5")
    # the UR5: +-2 pi everywhere but its elbow (+-pi, one turn)
    assert crossable_joints(ur5.lower_np, ur5.upper_np, periodic_mask(ur5)).tolist() == [True, True, False, True, True, True]


def test_the_ur5_travels_no_more_than_its_one_turn_copy_on_a_real_clip(shared_dir):
    """Issue 13's +-2 pi target on the shared clip where the UR5 went the long way (punch, 245
    frames): the default offline mode's joint travel is within 10 % of the one-turn copy's on the
    same targets (it was 1.9x: duplicate lanes a turn apart in the branch tracks, and steps across
    the canonical turn's edge costed as a whole turn), and its mean loss is no worse."""
    from ocra_torch.bench.motion import joint_travel, pi_copy
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets, retarget_targets

    path = shared_dir / "motion" / "dataset-1_punch_normal_002.bvh"
    if not path.is_file():
        pytest.skip(f"shared motion clip not found: {path}")
    ur5, cfg = load_robot("ur5", dtype=torch.float64)
    copy = pi_copy("ur5")
    clip = load_clip(path)
    targets, valid = prepare_targets(ur5, clip.frames, RetargetConfig(), clip.t_s)
    cont = ~ur5.bounded.numpy()
    runs = {name: retarget_targets(m, clip.t_s, targets, valid, cfg.loss, RetargetConfig()).trajectory
            for name, m in (("ur5", ur5), ("copy", copy))}  # fmt: skip
    travel = {name: joint_travel(tr.q_rad, cont) for name, tr in runs.items()}
    assert travel["ur5"] <= 1.1 * travel["copy"], travel
    loss = {name: float(np.nanmean(tr.loss[tr.valid])) for name, tr in runs.items()}
    assert loss["ur5"] <= loss["copy"] * 1.02, loss
