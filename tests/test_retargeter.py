"""Stream Retargeter: multi-start then warm, bad frames, lost streams, the jerk-limited command, limits."""

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.bench import smooth_stream
from ocra_torch.command import JerkLimitConfig, motion_report
from ocra_torch.targets.human import PACKED_SLICES, HumanFrames
from ocra_torch.loss.objective import fk_targets
from ocra_torch.retargeter import Retargeter, RetargeterConfig
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs_warm import WarmResult, WarmStepResult


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200")


@pytest.fixture(scope="module")
def stream(rx200):
    model, _ = rx200
    q = smooth_stream(model, 40, 30.0)
    return q, fk_targets(model, q)


def _run(rt, targets, t0=0.0, fps=30.0):
    return [rt.solve(targets[k], t0 + k / fps) for k in range(len(targets))]


@pytest.mark.parametrize("warm_solver", ["slsqp", "lbfgs"])
def test_first_multistart_then_warm_and_tracks(rx200, stream, warm_solver):
    model, cfg = rx200
    q_true, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(warm_solver=warm_solver, command=None))
    res = _run(rt, targets)
    assert all(r.ok for r in res)
    assert res[0].mode == "multistart" and all(r.mode == "warm" for r in res[1:])
    assert res[0].joint_names == model.joint_names
    ee = np.array([r.ee_error_m for r in res])
    assert ee[0] < 1e-3  # the multi-start finds the exact match
    assert np.median(ee) < 0.02
    for r in res:
        assert np.all(r.q_rad >= model.lower_np) and np.all(r.q_rad <= model.upper_np)
        assert r.solve_time_s > 0 and np.isfinite(r.loss)


def test_bad_frames_give_no_command_and_keep_the_warm_start(rx200, stream):
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss)
    good = rt.solve(targets[0], 0.0)
    assert good.ok
    warm_before = rt._warm.copy()
    nan = targets[1].with_positions(targets[1].p_shoulder_m, targets[1].p_elbow_m * float("nan"), targets[1].p_hand_m)
    r = rt.solve(nan, 1 / 30)
    assert not r.ok and r.q_rad is None and "non-finite" in r.reason
    degenerate = targets[1].with_positions(targets[1].p_shoulder_m, targets[1].p_shoulder_m, targets[1].p_hand_m)
    r = rt.solve(degenerate, 2 / 30)
    assert not r.ok and "zero-length upper arm" in r.reason
    bad_quat = HumanFrames(targets[1].p_shoulder_m, targets[1].p_elbow_m, targets[1].p_hand_m, torch.zeros(4, dtype=torch.float64))
    r = rt.solve(bad_quat, 3 / 30)
    assert not r.ok and "quaternion" in r.reason
    np.testing.assert_array_equal(rt._warm, warm_before)
    after = rt.solve(targets[1], 4 / 30)
    assert after.ok and after.mode == "warm"


def test_unreachable_frame_is_not_sent_to_the_solver(rx200, stream):
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss)
    # the forearm stretched by 1 m: a plausible arm (segments under 1.5 m) the robot cannot reach
    t0 = targets[0]
    fore = t0.p_hand_m - t0.p_elbow_m
    far = t0.with_positions(t0.p_shoulder_m, t0.p_elbow_m, t0.p_hand_m + fore / fore.norm())
    r = rt.solve(far, 0.0)
    assert not r.ok and r.reason.startswith("unreachable")
    assert rt._warm is None


def test_implausible_arm_limits_are_the_configs(rx200, stream):
    """RetargeterConfig.plausibility: a frame the default accepts is rejected, with no command,
    under a tighter segment limit (the rx200 stream's segments are 0.2-0.3 m)."""
    from ocra_torch.targets.human import ArmPlausibility

    model, cfg = rx200
    _, targets = stream
    assert Retargeter(model, cfg.loss).solve(targets[0], 0.0).ok
    tight = Retargeter(model, cfg.loss, RetargeterConfig(plausibility=ArmPlausibility(max_segment_m=0.1)))
    r = tight.solve(targets[0], 0.0)
    assert not r.ok and "implausibly long" in r.reason and r.q_rad is None


def test_lost_stream_triggers_multistart_again(rx200, stream):
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(stale_after_s=0.5))
    assert rt.solve(targets[0], 0.0).mode == "multistart"
    assert rt.solve(targets[1], 0.1).mode == "warm"
    assert rt.solve(targets[2], 0.7).mode == "multistart"  # 0.6 s gap
    assert rt.solve(targets[3], 0.75).mode == "warm"
    rt.reset()
    assert rt.solve(targets[4], 0.8).mode == "multistart"


def _limits_report(model, q_rad, t_s):
    return motion_report(q_rad, t_s, model.velocity_np, model.acceleration_np, model.jerk_np, rtol=1e-6)


def _assert_feasible(model, q_rad, t_s):
    """Zero velocity, acceleration and jerk violations by divided differences; joint limits held."""
    rep = _limits_report(model, q_rad, t_s)
    assert (rep.velocity_violations, rep.acceleration_violations, rep.jerk_violations) == (0, 0, 0), rep
    ok = np.isfinite(q_rad).all(axis=1)
    assert np.all(q_rad[ok] >= model.lower_np - 1e-12) and np.all(q_rad[ok] <= model.upper_np + 1e-12)
    return rep


@pytest.mark.parametrize("warm_solver", ["slsqp", "lbfgs"])
def test_commands_keep_the_motion_limits(rx200, stream, warm_solver):
    """From rest at home, on a stream faster than the robot (the exact solutions break the
    velocity limit): the commands, with home before them, keep the velocity, acceleration and
    jerk limits by divided differences; ``rate_limited`` says where the command is not the solution."""
    model, cfg = rx200
    _, targets = stream
    fps = 30.0
    t = np.arange(-1, len(targets)) / fps
    exact = _run(Retargeter(model, cfg.loss, RetargeterConfig(warm_solver=warm_solver, command=None),
                            q_initial_rad=model.home_q_np()), targets)  # fmt: skip
    q_exact = np.vstack([model.home_q_np(), [r.q_rad for r in exact]])
    assert _limits_report(model, q_exact, t).velocity_violations > 0  # the stream is too fast to follow exactly
    res = _run(Retargeter(model, cfg.loss, RetargeterConfig(warm_solver=warm_solver), q_initial_rad=model.home_q_np()), targets)
    assert all(r.ok for r in res)
    _assert_feasible(model, np.vstack([model.home_q_np(), [r.q_rad for r in res]]), t)
    assert any(r.rate_limited for r in res)
    for r in res:
        assert r.rate_limited == (not np.array_equal(r.q_rad, r.q_solution_rad))


def test_the_command_catches_up_on_a_still_target(rx200, stream):
    """Held still, the target is reached: the command becomes the solution (not limited), at rest."""
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(filter=None), q_initial_rad=model.home_q_np())
    res = [rt.solve(targets[10], k / 30) for k in range(90)]
    assert res[0].rate_limited and not res[-1].rate_limited
    np.testing.assert_array_equal(res[-1].q_rad, res[-1].q_solution_rad)
    assert rt.command_at_rest


def test_no_motion_limits_when_disabled(rx200, stream):
    """``command=None``: every command is the solution itself, however fast."""
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(command=None), q_initial_rad=model.home_q().numpy())
    for r in _run(rt, targets[:10]):
        assert not r.rate_limited
        np.testing.assert_array_equal(r.q_rad, r.q_solution_rad)


def test_a_lost_stream_brakes_and_goes_on_without_a_jump(rx200, stream):
    """A gap longer than stale_after_s: the command brakes over the gap (within its limits) and the
    new stream goes on from there: the commands on both sides, at their times, keep every limit."""
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(stale_after_s=0.3, filter=None), q_initial_rad=model.home_q_np())
    times = np.concatenate([np.arange(15) / 30, 1.2 + np.arange(15) / 30])  # 0.7 s without frames
    res = [rt.solve(targets[k], float(t)) for k, t in enumerate(times)]
    assert [r.mode for r in res].count("multistart") == 2 and res[15].mode == "multistart"
    q = np.array([r.q_rad for r in res])
    _assert_feasible(model, np.vstack([model.home_q_np(), q]), np.concatenate([[-1 / 30], times]))
    assert not np.allclose(q[15], res[15].q_solution_rad)  # no jump to the new solution


def test_brake_stops_the_command_within_its_limits(rx200, stream):
    """Retargeter.brake: from the moving command, sampled at dt, it ends at rest, keeps every limit
    (with the commands before it), and the next frame goes on from where it stopped."""
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(filter=None), q_initial_rad=model.home_q_np())
    res = _run(rt, targets[:20])
    assert not rt.command_at_rest
    t_b, q_b = rt.brake(1 / 30)
    assert len(t_b) > 2 and rt.command_at_rest
    np.testing.assert_array_equal(q_b[0], res[-1].q_rad)
    q = np.vstack([model.home_q_np(), [r.q_rad for r in res], q_b[1:]])
    t = np.concatenate([np.arange(-1, 20) / 30, 19 / 30 + t_b[1:]])
    _assert_feasible(model, q, t)
    nxt = rt.solve(targets[20], float(t[-1] + 1 / 30))
    assert np.max(np.abs(nxt.q_rad - q_b[-1])) <= np.max(model.acceleration_np) * (1 / 30) ** 2  # starts from rest
    assert not rt.command_at_rest  # moving again
    fresh = Retargeter(model, cfg.loss)
    assert fresh.brake()[1].shape == (0, model.dof)  # no command yet: nothing to stop


def test_the_torch_path_keeps_the_limits(rx200, stream, monkeypatch):
    """Without the native kernel (``OCRA_NATIVE=0``: the torch L-BFGS and loss), the same command generator."""
    from ocra_torch.loss.objective import ocra_loss

    model, cfg = rx200
    _, targets = stream
    monkeypatch.setattr(native, "available", lambda: False)
    rt = Retargeter(model, cfg.loss, RetargeterConfig(filter=None), q_initial_rad=model.home_q_np())
    assert rt._native is None and not rt._fused
    res = _run(rt, targets[:12])
    assert all(r.ok for r in res) and any(r.rate_limited for r in res)
    _assert_feasible(model, np.vstack([model.home_q_np(), [r.q_rad for r in res]]), np.arange(-1, 12) / 30)
    m64 = model.to(dtype=torch.float64)
    for k, r in enumerate(res):
        with torch.no_grad():
            f = ocra_loss(m64, torch.from_numpy(r.q_rad), targets[k].to(dtype=torch.float64), cfg.loss)
        assert r.loss == pytest.approx(float(f.total), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("warm_solver", ["slsqp", "lbfgs"])
def test_solver_exception_is_reported_not_raised(rx200, stream, monkeypatch, warm_solver):
    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(warm_solver=warm_solver))
    assert rt.solve(targets[0], 0.0).ok

    def boom(*a, **k):
        raise RuntimeError("solver exploded")

    # the native warm path is WarmLbfgs.step (solve and terms in one kernel call)
    method = "step" if warm_solver == "lbfgs" and rt._fused else "solve"
    monkeypatch.setattr(rt._slsqp if warm_solver == "slsqp" else rt._warm_lbfgs, method, boom)
    r = rt.solve(targets[1], 1 / 30)
    assert not r.ok and "solver exploded" in r.reason
    cmd = rt._last_cmd.copy()
    monkeypatch.undo()
    if warm_solver == "lbfgs":  # a non-finite loss is not a command
        q_nan = np.full(model.dof, np.nan)
        nan = (WarmStepResult(q_nan, float("nan"), False, 1, (float("nan"),) * 5, (float("nan"),) * 5) if rt._fused
               else WarmResult(q_nan, float("nan"), False, 1, "torch"))  # fmt: skip
        monkeypatch.setattr(rt._warm_lbfgs, method, lambda *a, **k: nan)
        r = rt.solve(targets[1], 1 / 30)
        assert not r.ok and "non-finite" in r.reason
        np.testing.assert_array_equal(rt._last_cmd, cmd)


def test_config_validation():
    with pytest.raises(ValueError, match="warm_solver"):
        RetargeterConfig(warm_solver="adam")
    with pytest.raises(ValueError, match="warm_solver"):
        RetargeterConfig(warm_solver="auto")
    with pytest.raises(ValueError, match="jerk_scale"):
        RetargeterConfig(command=JerkLimitConfig(jerk_scale=0.0))
    with pytest.raises(ValueError, match="default_dt_s"):
        RetargeterConfig(default_dt_s=0.0)


def test_rejects_batched_frames(rx200, stream):
    model, cfg = rx200
    _, targets = stream
    with pytest.raises(ValueError, match="one frame"):
        Retargeter(model, cfg.loss).solve(targets[:2])


def test_warm_up_leaves_the_stream_state_untouched(rx200, stream):
    """warm_up solves (multi-start, then warm) and forgets: the stream that follows gives
    exactly what it gives without it, starting with a multi-start from the initial seed."""
    model, cfg = rx200
    _, targets = stream
    seed = model.home_q_np() + 0.05
    plain = _run(Retargeter(model, cfg.loss, q_initial_rad=seed), targets[:5], t0=10.0)
    rt = Retargeter(model, cfg.loss, q_initial_rad=seed)
    assert rt.warm_up() > 0.0
    assert rt._warm is None and rt._last_t is None
    np.testing.assert_array_equal(rt._last_cmd, np.clip(seed, model.lower_np, model.upper_np))
    warmed = _run(rt, targets[:5], t0=10.0)
    assert [r.mode for r in warmed] == ["multistart"] + ["warm"] * 4
    for a, b in zip(plain, warmed):
        np.testing.assert_allclose(a.q_rad, b.q_rad, atol=1e-9)


@pytest.mark.parametrize("warm_solver", ["slsqp", "lbfgs"])
def test_predicted_warm_start_moves_on_at_the_last_velocity(rx200, stream, warm_solver):
    """warm_start='predict' starts the warm solve at q1 + (q1 - q0) * dt_now / dt_before (clipped
    into the limits); 'previous' at q1. Both track the reachable stream."""
    model, cfg = rx200
    q_true, targets = stream
    for mode in ("predict", "previous"):
        rt = Retargeter(model, cfg.loss, RetargeterConfig(warm_solver=warm_solver, warm_start=mode, command=None, filter=None))
        solver = rt._slsqp if warm_solver == "slsqp" else rt._warm_lbfgs
        name = "step" if warm_solver == "lbfgs" and rt._fused else "solve"  # the method the Retargeter calls
        starts, inner = [], getattr(solver, name)
        setattr(solver, name, lambda target, q0, *a, **kw: (starts.append(np.array(q0)), inner(target, q0, *a, **kw))[1])
        times = [0.0, 1 / 30, 2 / 30, 4 / 30, 5 / 30]  # a frame skipped before the fourth
        res = [rt.solve(targets[k], t) for k, t in enumerate(times)]
        assert all(r.ok for r in res)
        sol = [r.q_solution_rad for r in res]
        assert len(starts) == 4  # frames 1-4 are warm
        np.testing.assert_allclose(starts[0], sol[0])  # one solution only: no velocity yet
        for i, (k, ratio) in enumerate([(2, 1.0), (3, 2.0), (4, 0.5)], start=1):
            want = sol[k - 1] + ratio * (sol[k - 1] - sol[k - 2]) if mode == "predict" else sol[k - 1]
            np.testing.assert_allclose(starts[i], np.clip(want, model.lower_np, model.upper_np), atol=1e-12)
        rc = RetargeterConfig(warm_solver=warm_solver, warm_start=mode, command=None, filter=None)
        ee = [r.ee_error_m for r in _run(Retargeter(model, cfg.loss, rc), targets)]
        assert np.median(ee) < 2e-3, (mode, np.median(ee))


def test_result_loss_terms_match_the_tensor_loss(rx200, stream):
    """The terms a result reports (native kernels where built) are the tensor loss at its command."""
    from ocra_torch.loss.objective import ocra_loss

    model, cfg = rx200
    _, targets = stream
    rt = Retargeter(model, cfg.loss, RetargeterConfig(filter=None))  # terms at the target as given
    m64 = model.to(dtype=torch.float64)
    for k, r in enumerate(_run(rt, targets[:6])):
        with torch.no_grad():
            t = ocra_loss(m64, torch.from_numpy(r.q_rad), targets[k].to(dtype=torch.float64), cfg.loss)
        np.testing.assert_allclose([r.loss, r.eps_s, r.eps_o, r.eps_ee],
                                   [float(t.total), float(t.eps_s), float(t.eps_o), float(t.eps_ee)], rtol=1e-9, atol=1e-12)


def test_result_carries_the_target_its_terms_are_against(rx200, stream):
    """RetargetResult.target_packed is the target the frame was solved for: without the filter
    the frame as given; with it (the default) the filtered target, which differs from the raw
    frame on a moving stream, and the reported terms are the tensor loss at the command against
    that target, not the raw one."""
    from ocra_torch.loss.objective import ocra_loss

    model, cfg = rx200
    _, targets = stream
    m64 = model.to(dtype=torch.float64)
    raw = _run(Retargeter(model, cfg.loss, RetargeterConfig(filter=None)), targets[:8])
    for k, r in enumerate(raw):
        np.testing.assert_array_equal(r.target_packed, targets[k].to(dtype=torch.float64).packed())
    moved = 0
    for k, r in enumerate(_run(Retargeter(model, cfg.loss, RetargeterConfig()), targets[:8])):
        sl = PACKED_SLICES
        tgt = HumanFrames.from_arrays(*(torch.from_numpy(r.target_packed[s]) for s in sl.values()), dtype=torch.float64)
        with torch.no_grad():
            t = ocra_loss(m64, torch.from_numpy(r.q_rad), tgt, cfg.loss)
        np.testing.assert_allclose(r.loss, float(t.total), rtol=1e-9, atol=1e-12)
        moved += bool(np.abs(r.target_packed - targets[k].to(dtype=torch.float64).packed()).max() > 1e-6)
    assert moved >= 4  # the filter did move the target on this stream


def test_a_still_arm_gives_a_still_robot(rx200):
    """Issue 13's target through the live default: keypoints with 1 cm noise around a fixed pose,
    10 s at 30 Hz: the gripper travels at most 2 cm; without the filter it travels metres."""
    from ocra_torch.targets.normalize import normalize_to_robot

    model, cfg = rx200
    rng = np.random.default_rng(0)
    T = 300
    s, e, h = np.array([0.0, -0.2, 1.4]), np.array([0.08, -0.22, 1.15]), np.array([0.33, -0.22, 1.12])
    noisy = [p + rng.normal(0.0, 0.01, (T, 3)) for p in (s, e, h)]
    human = HumanFrames.from_arrays(*noisy, np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)))
    targets = normalize_to_robot(human, model.proportions())
    travel = {}
    for name, rcfg in (("filtered", RetargeterConfig()), ("raw", RetargeterConfig(filter=None))):
        rt = Retargeter(model, cfg.loss, rcfg)
        q = np.array([rt.solve(targets[k], k / 30.0).q_rad for k in range(T)])
        p_ee = model.fk(torch.as_tensor(q)).p_root_chain[:, -1].numpy()
        travel[name] = float(np.linalg.norm(np.diff(p_ee[30:], axis=0), axis=1).sum())  # after the first second
    assert travel["filtered"] <= 0.02 * (T - 30) / 300, travel
    assert travel["raw"] > 20 * travel["filtered"], travel


def _still_targets(model, T, noise_m, noise_rad, seed=0):
    """A still arm (the pose of the test above) with Gaussian noise on the keypoints (noise_m per
    coordinate) and on the hand orientation (noise_rad per rotation axis), normalised onto ``model``."""
    from scipy.spatial.transform import Rotation

    from ocra_torch.targets.normalize import normalize_to_robot

    rng = np.random.default_rng(seed)
    s, e, h = np.array([0.0, -0.2, 1.4]), np.array([0.08, -0.22, 1.15]), np.array([0.33, -0.22, 1.12])
    noisy = [p + rng.normal(0.0, noise_m, (T, 3)) for p in (s, e, h)]
    quat = (Rotation.from_rotvec(rng.normal(0.0, noise_rad, (T, 3))) * Rotation.from_euler("y", 0.4)).as_quat()
    return normalize_to_robot(HumanFrames.from_arrays(*noisy, quat), model.proportions())


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_a_still_hand_whose_orientation_jitters_gives_a_still_robot(robot):
    """A camera's hand frame jitters by several degrees: 1 cm on the keypoints and 0.17 rad
    (10 deg) per axis on the hand orientation, 10 s at 30 Hz. From 1 s on the gripper travels at
    most 2 cm (the filter's band over the estimated jitter, and the warm solve keeping its
    solution where a new one is no better); with the fixed orientation band alone, half a metre."""
    model, cfg = load_robot(robot)
    T = 300
    targets = _still_targets(model, T, 0.01, 0.17)
    travel = {}
    fixed = RetargeterConfig().filter.__class__(noise_band=0.0, noise_band_rot=0.0, noise_release=0.0, noise_speed=0.0)
    for name, rcfg in (("default", RetargeterConfig()), ("fixed band", RetargeterConfig(filter=fixed))):
        rt = Retargeter(model, cfg.loss, rcfg)
        q = np.array([rt.solve(targets[k], k / 30.0).q_rad for k in range(T)])
        p_ee = model.fk(torch.as_tensor(q)).p_root_chain[:, -1].numpy()
        travel[name] = float(np.linalg.norm(np.diff(p_ee[30:], axis=0), axis=1).sum())
    assert travel["default"] <= 0.02, travel
    assert travel["fixed band"] > 0.25, travel


def test_a_still_target_gives_a_still_solution_on_a_redundant_arm(monkeypatch):
    """The panda's warm solve on one target, frame after frame: a flat valley of its seven joints
    let each solve move the joints by milliradians at an equal loss, so a still target gave a
    drifting robot. The previous solution is kept where the new one is not better by more than
    ``KEEP_REL``: from the second warm frame on the solution is the same bit for bit, and the
    loss never rises. Without the rule it drifts."""
    import ocra_torch.retargeter as retargeter

    model, cfg = load_robot("panda")
    target = _still_targets(model, 1, 0.0, 0.0)[0]
    rc = RetargeterConfig(command=None, filter=None)

    def solutions():
        rt = Retargeter(model, cfg.loss, rc)
        res = [rt.solve(target, k / 30.0) for k in range(40)]
        assert all(r.ok for r in res)
        return np.array([r.q_solution_rad for r in res]), np.array([r.loss for r in res])

    q, loss = solutions()
    assert all(np.array_equal(q[k], q[2]) for k in range(2, 40))
    assert np.all(np.diff(loss[1:]) <= 0.0)
    monkeypatch.setattr(retargeter, "KEEP_REL", -np.inf)  # the rule off: every warm solution taken
    q_free, _ = solutions()
    assert np.abs(np.diff(q_free[1:], axis=0)).max() > 1e-4


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_a_shared_clip_live_keeps_the_limits_and_cuts_the_jerk(robot, shared_dir):
    """A shared motion clip (a person calling, 5.7 s at 30 Hz) through the default Retargeter: zero
    velocity, acceleration and jerk violations by divided differences and the joint limits held,
    where the old per-step velocity clip of the same solutions broke the acceleration limit; jerk
    RMS at least 10x lower than that clip's."""
    from dataclasses import replace

    from ocra_torch.bench.live_frame import per_step_clip  # the Retargeter's rule before the generator
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets

    path = shared_dir / "motion" / "dataset-1_call_normal_001.bvh"
    if not path.is_file():
        pytest.skip(f"shared motion clip not found: {path}")
    model, cfg = load_robot(robot, dtype=torch.float64)
    clip = load_clip(path)
    targets, _ = prepare_targets(model, clip.frames, replace(RetargetConfig(), filter=None), clip.t_s)  # the Retargeter filters
    rt = Retargeter(model, cfg.loss)
    res = [rt.solve(targets[k], float(t)) for k, t in enumerate(clip.t_s)]
    assert all(r.ok for r in res), [r.reason for r in res if not r.ok][:3]
    q_cmd = np.array([r.q_rad for r in res])
    new = _assert_feasible(model, q_cmd, clip.t_s)
    old = _limits_report(model, per_step_clip(np.array([r.q_solution_rad for r in res]), clip.t_s, model), clip.t_s)
    print(f"\n{robot}: jerk RMS {new.jerk_rms:.1f} rad/s^3 (per-step clip: {old.jerk_rms:.0f}, "
          f"{old.acceleration_violations} acceleration violations)")
    assert old.acceleration_violations > 0
    assert new.jerk_rms * 10 <= old.jerk_rms


def test_withdraw_puts_the_command_back(rx200, stream):
    """A command the caller did not send is withdrawn: the next command continues from the one
    before it, exactly as if the withdrawn frame had not been solved."""
    model, cfg = rx200
    _, targets = stream
    a = Retargeter(model, cfg.loss, RetargeterConfig(filter=None, warm_start="previous"), q_initial_rad=model.home_q_np())
    b = Retargeter(model, cfg.loss, RetargeterConfig(filter=None, warm_start="previous"), q_initial_rad=model.home_q_np())
    for k in range(8):
        ra, rb = a.solve(targets[k], k / 30), b.solve(targets[k], k / 30)
    a.solve(targets[8], 8 / 30)
    a.withdraw()  # frame 8's command was not sent
    a.withdraw()  # once only: a second call changes nothing
    ra, rb = a.solve(targets[9], 9 / 30), b.solve(targets[9], 9 / 30)
    assert not np.array_equal(rb.q_rad, rb.q_solution_rad)  # moving: the command state matters
    np.testing.assert_allclose(ra.q_rad, rb.q_rad, atol=1e-6)
