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
