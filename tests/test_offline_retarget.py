"""Whole-clip retargeting: modes, chunking, invalid frames, velocity limits."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.targets.human import HumanFrames
from ocra_torch.loss.terms import LossConfig
from ocra_torch.targets.normalize import IDENTITY, NormalizeConfig
from ocra_torch.loss.objective import fk_targets
from ocra_torch.offline.retarget import RetargetConfig, retarget_clip
from ocra_torch.command.metrics import jerk_violations, velocity_violations
from ocra_torch.offline.sequence import SequenceConfig
from ocra_torch.solvers.lbfgs import LbfgsConfig

FAST = LbfgsConfig(num_starts=8, max_iter=120)
# The robot's own FK targets are reachable as they are; 'metric' keeps them unscaled (the
# default 'direction' rescales the forearm to the robot's longest elbow-EE distance), and the
# identity workspace map keeps them where they are (the robot's default map would turn them).
METRIC = NormalizeConfig("metric", workspace=IDENTITY)


def Cfg(**kw):
    # filter=None: these streams are the robot's own FK, checked for an exact match
    return RetargetConfig(**{"multistart": FAST, "normalize": METRIC, "filter": None, **kw})


def reachable_stream(model, T=90, fps=30.0, seed=3):
    """FK targets of a smooth joint motion well inside the limits (and below the velocity limits)."""
    t = np.arange(T) / fps
    rng = np.random.default_rng(seed)
    mid = (model.lower_np + model.upper_np) / 2
    amp = 0.25 * (model.upper_np - model.lower_np) / 2
    f = rng.uniform(0.1, 0.3, model.dof)
    q = mid + amp * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 6, model.dof))
    qt = torch.as_tensor(q, dtype=model.dtype)
    return t, q, fk_targets(model, qt)


@pytest.mark.parametrize("mode", ["multistart", "sequence", "per-frame"])
def test_modes_solve_a_reachable_stream(rx200, mode):
    t, q_true, tgt = reachable_stream(rx200)
    cfg = Cfg(mode=mode, chunk_frames=40, overlap_frames=8)
    r = retarget_clip(rx200, t, tgt, LossConfig(), cfg)
    tr = r.trajectory
    assert tr.valid.all() and r.invalid_frames == 0 and r.unreachable_frames == 0
    assert tr.joint_names == rx200.joint_names
    limit_mm = 3.0 if mode == "per-frame" else 1.0  # SLSQP with the reference's ftol stops a few mm short
    assert np.median(tr.ee_error_m) * 1e3 < limit_mm
    assert (tr.q_rad >= rx200.lower_np - 1e-12).all() and (tr.q_rad <= rx200.upper_np + 1e-12).all()
    if mode == "sequence":
        assert r.velocity_violations == 0
        assert np.array_equal(tr.t_s, t)


def test_sequence_never_exceeds_velocity_limits_when_the_target_is_too_fast(rx200):
    """The same motion played 6x faster than the robot can follow: multi-start per frame
    violates the limits, sequence mode keeps every step within them (source timing), and
    retiming keeps the per-frame poses and stretches the clock instead."""
    t, _, tgt = reachable_stream(rx200, T=60)
    fast_t = t / 6.0
    base = Cfg(chunk_frames=25, overlap_frames=5)
    ms = retarget_clip(rx200, fast_t, tgt, LossConfig(), replace(base, mode="multistart"))
    seq = retarget_clip(rx200, fast_t, tgt, LossConfig(), base)
    rt = retarget_clip(rx200, fast_t, tgt, LossConfig(), replace(base, sequence=SequenceConfig(timing="retime", retime_jerk=True)))
    assert ms.velocity_violations > 10
    assert seq.velocity_violations == 0
    assert np.mean(seq.trajectory.loss) > np.mean(ms.trajectory.loss)  # it cannot follow: it lags
    cont = ~rx200.bounded.numpy()
    assert not velocity_violations(seq.trajectory.q_rad, fast_t, rx200.velocity_np, cont).any()
    assert rt.velocity_violations == 0 and rt.acceleration_violations == 0
    assert not jerk_violations(rt.trajectory.q_rad, rt.trajectory.t_s, rx200.jerk_np, cont).any()  # the jerk pass
    assert rt.extra["time_stretch"] > 1.5
    # the retimed poses themselves (no jerk pass) are the per-frame optimum's, within the limits
    poses = retarget_clip(rx200, fast_t, tgt, LossConfig(), replace(base, sequence=SequenceConfig(timing="retime")))
    assert poses.velocity_violations == 0 and poses.acceleration_violations == 0
    assert np.mean(poses.trajectory.loss) <= 1.05 * np.mean(ms.trajectory.loss) + 1e-9


def test_chunk_size_does_not_change_a_sequence(rx200):
    """Chunks start from the previous chunk's last frame: no jump at a border."""
    t, _, tgt = reachable_stream(rx200, T=80)
    a = retarget_clip(rx200, t, tgt, LossConfig(), Cfg(chunk_frames=80))
    b = retarget_clip(rx200, t, tgt, LossConfig(), Cfg(chunk_frames=20, overlap_frames=6))
    assert b.velocity_violations == 0
    step = np.abs(np.diff(b.trajectory.q_rad, axis=0)).max(axis=1)
    assert step[[19, 39, 59]].max() < 3 * np.median(step) + 1e-3
    assert np.median(b.trajectory.ee_error_m) < 1e-3 and np.median(a.trajectory.ee_error_m) < 1e-3


@pytest.mark.parametrize("mode", ["multistart", "sequence", "per-frame"])
def test_invalid_frames_are_reported_and_never_solved(rx200, mode):
    t, _, tgt = reachable_stream(rx200, T=40)
    s, e, h, q = (a.clone() for a in (tgt.p_shoulder_m, tgt.p_elbow_m, tgt.p_hand_m, tgt.quat_hand_xyzw))
    h[5] = float("nan")
    e[12] = s[12]  # zero-length upper arm
    q[20] = 0.0  # zero quaternion
    bad = HumanFrames(s, e, h, q)
    r = retarget_clip(rx200, t, bad, LossConfig(), Cfg(mode=mode, chunk_frames=16))
    tr = r.trajectory
    assert r.invalid_frames == 3
    assert not tr.valid[[5, 12, 20]].any() and tr.valid.sum() == 37
    assert np.isnan(tr.q_rad[[5, 12, 20]]).all() and np.isnan(tr.loss[[5, 12, 20]]).all()
    assert np.isfinite(tr.q_rad[tr.valid]).all()


def test_implausible_frames_follow_the_configs_limits(rx200):
    """RetargetConfig.plausibility: a hand 10 m from the elbow is invalid by default; a tighter
    segment limit than the stream's arm makes every frame invalid (none solved)."""
    from ocra_torch.targets.human import ArmPlausibility

    t, _, tgt = reachable_stream(rx200, T=20)
    h = tgt.p_hand_m.clone()
    h[4] = h[4] + 10.0
    r = retarget_clip(rx200, t, tgt.with_positions(tgt.p_shoulder_m, tgt.p_elbow_m, h), LossConfig(), Cfg(mode="multistart"))
    assert r.invalid_frames == 1 and not r.trajectory.valid[4]
    tight = retarget_clip(rx200, t, tgt, LossConfig(), Cfg(mode="multistart", plausibility=ArmPlausibility(max_segment_m=0.05)))
    assert tight.invalid_frames == 20 and not tight.trajectory.valid.any()


def test_bad_clip_shapes_and_times(rx200):
    t, _, tgt = reachable_stream(rx200, T=10)
    with pytest.raises(ValueError, match="batch shape"):
        retarget_clip(rx200, t[:5], tgt, LossConfig())
    t2 = t.copy()
    t2[4] = t2[3]
    with pytest.raises(ValueError, match="frame 4"):
        retarget_clip(rx200, t2, tgt, LossConfig())
    with pytest.raises(ValueError, match="mode"):
        RetargetConfig(mode="fastest")


def test_multistart_sweeps_carry_solutions_along_the_clip(rx200):
    """A weak multi-start (2 starts, 10 iterations) leaves frames short of the match; sweeps
    re-solve each frame from its neighbour's solution and never make a frame worse."""
    from ocra_torch import native

    if not native.available():
        pytest.skip(f"the sweeps run in the native kernel only: {native.error()}")
    t, _, tgt = reachable_stream(rx200, T=60)
    weak = RetargetConfig(mode="multistart", multistart=LbfgsConfig(num_starts=2, max_iter=10, restart_every=0), normalize=METRIC,
                          chunk_frames=30, filter=None)
    plain = retarget_clip(rx200, t, tgt, LossConfig(), weak)
    swept = retarget_clip(rx200, t, tgt, LossConfig(), replace(weak, sweeps=3))
    assert (swept.trajectory.loss <= plain.trajectory.loss + 1e-15).all()
    assert np.median(plain.trajectory.ee_error_m) > 1e-3 > np.median(swept.trajectory.ee_error_m) * 100
    with pytest.raises(ValueError, match=r"sweeps \(--sweeps\) must be an integer >= 0, got -1"):
        RetargetConfig(sweeps=-1)
    with pytest.raises(ValueError, match="native CPU kernels"):
        retarget_clip(rx200.to(torch.float32), t, tgt, LossConfig(), replace(weak, sweeps=2))


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_sequence_mode_holds_still_on_a_still_target(robot):
    """A constant target (no noise, no filter): the default sequence mode does not move the robot.
    Its candidates are branch tracks (solvers.tracks): a branch found at one keyframe is carried
    through every frame between, so the path never has to leave it in a jump (with candidates of
    independent per-frame multi-starts it did: 2.9 m of gripper travel on the ur5 and 1.2 m on
    the panda in 10 s, where one frame's multi-start missed the branch the others had)."""
    from ocra_torch.robots import load_robot

    if not native.available():  # 300 frames x 8 starts on the torch L-BFGS: minutes, not seconds
        pytest.skip(f"runs on the native kernel: {native.error()}")

    model, rc = load_robot(robot)
    T = 300
    t = np.arange(T) / 30.0
    s = np.array([0.0, -0.2, 1.4])
    e = s + [0.03, 0.0, -0.27]
    h = e + [0.24, 0.0, -0.05]
    frames = HumanFrames.from_arrays(np.tile(s, (T, 1)), np.tile(e, (T, 1)), np.tile(h, (T, 1)), np.tile([0, 0, 0, 1.0], (T, 1)))
    r = retarget_clip(model, t, frames, rc.loss, RetargetConfig(filter=None))
    p_ee = model.fk(torch.as_tensor(r.trajectory.q_rad)).p_root_chain[:, -1].numpy()
    travel_m = float(np.linalg.norm(np.diff(p_ee, axis=0), axis=1).sum())
    assert travel_m < 1e-3, travel_m
    loss = r.trajectory.loss
    assert loss.max() - loss.min() < 1e-6  # one pose, held
