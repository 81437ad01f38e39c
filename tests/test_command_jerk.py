"""The jerk-limited command generator (ocra_torch.command.jerk) and the trajectory measures
(ocra_torch.command.metrics), against analytic trajectories and finite differences."""

import math

import numpy as np
import pytest
import torch
from ruckig import ControlInterface, InputParameter, Ruckig, Synchronization, Trajectory

from ocra_torch.command import (
    JerkLimitConfig,
    JerkLimiter,
    acceleration_violations,
    divided_differences,
    jerk_rms,
    lag_s,
    motion_report,
    track_path,
    velocity_violations,
)
from ocra_torch.command.jerk import excursion_bound, position_bounds, stop_velocity
from ocra_torch.robots import load_robot

RTOL = 1e-6  # the violation counts' slack (rounding of the sampled states)


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200", dtype=torch.float64)[0]


def _limiter(model, **cfg) -> JerkLimiter:
    return JerkLimiter.for_model(model, JerkLimitConfig(**cfg))


def _assert_within_limits(model, q, t, what=""):
    """Zero velocity, acceleration and jerk violations by divided differences, positions within the limits."""
    rep = motion_report(q, t, model.velocity_np, model.acceleration_np, model.jerk_np, rtol=RTOL)
    assert (rep.velocity_violations, rep.acceleration_violations, rep.jerk_violations) == (0, 0, 0), (what, rep)
    ok = np.isfinite(q).all(axis=1)
    assert np.all(q[ok] >= model.lower_np - 1e-12) and np.all(q[ok] <= model.upper_np + 1e-12), what
    return rep


# ------------------------------------------------------------------ metrics on analytic trajectories
def test_divided_differences_of_a_cubic_on_an_irregular_clock():
    """q = c0 + c1 t + c2 t^2 + c3 t^3: 3! q[t0..t3] = 6 c3 (the jerk) on any grid, 2! q[t0, t1, t2]
    = q'' at the mean of its nodes (q'' is linear), q[t0, t1] = the mean velocity; NaN rows skipped."""
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.01, 0.05, 40))
    c = np.array([[0.3, -1.0], [1.2, 0.5], [-2.0, 0.7], [4.0, -3.0]])  # (power, joint)
    q = sum(c[k] * t[:, None] ** k for k in range(4))
    q[[7, 8, 20]] = np.nan
    ok = np.isfinite(q).all(axis=1)
    tt, qq = t[ok], q[ok]
    j = divided_differences(q, t, 3)
    np.testing.assert_allclose(j, np.broadcast_to(6 * c[3], j.shape), rtol=1e-6)
    a = divided_differences(q, t, 2)
    t_mid = (tt[:-2] + tt[1:-1] + tt[2:]) / 3
    np.testing.assert_allclose(a, 2 * c[2] + 6 * c[3] * t_mid[:, None], rtol=1e-7, atol=1e-7)
    v = divided_differences(q, t, 1)
    np.testing.assert_allclose(v, (qq[1:] - qq[:-1]) / np.diff(tt)[:, None], rtol=1e-12)
    np.testing.assert_allclose(jerk_rms(q, t), math.sqrt(np.mean((6 * c[3]) ** 2)), rtol=1e-6)


def test_violation_counts_and_their_indices():
    """q = t^2 / 2 (v = t, a = 1): steps whose mean velocity exceeds v_max are counted at the step's
    index; an acceleration of 1 breaks a limit of 0.9 at every stencil, not one of 1."""
    t = np.linspace(0.0, 2.0, 21)
    q = (0.5 * t**2)[:, None]
    v_mean = (t[1:] + t[:-1]) / 2
    np.testing.assert_array_equal(velocity_violations(q, t, np.array([1.05])), v_mean > 1.05)
    assert not acceleration_violations(q, t, np.array([1.0])).any()
    assert acceleration_violations(q, t, np.array([0.9])).all()
    q_gap = q.copy()
    q_gap[10] = np.nan  # the step over the gap (9 -> 11) is reported at the index of its end
    bad = velocity_violations(q_gap, t, np.array([1.05]))
    assert bad.shape == (20,) and not bad[9] and bad[10] == ((t[11] + t[9]) / 2 > 1.05)


def test_continuous_joint_steps_are_wrapped():
    t = np.arange(10) * 0.1
    q = np.column_stack([np.angle(np.exp(1j * (3.0 + 0.2 * np.arange(10))))])  # crosses +pi -> -pi
    assert velocity_violations(q, t, np.array([2.5]), continuous=np.array([True])).sum() == 0
    assert velocity_violations(q, t, np.array([2.5])).sum() == 1  # as a bounded joint: one jump of ~2 pi
    np.testing.assert_allclose(divided_differences(q, t, 1, np.array([True])), 2.0, rtol=1e-9)


def test_jerk_rms_agrees_with_the_motion_bench():
    from ocra_torch.bench.motion import jerk_rms as bench_jerk_rms

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.02, 0.04, 50))
    q = np.cumsum(rng.normal(0, 0.05, (50, 3)), axis=0)
    q[5] = np.nan
    cont = np.array([False, True, False])
    assert jerk_rms(q, t, cont) == pytest.approx(bench_jerk_rms(q, t, cont), rel=1e-12)


def test_lag_finds_a_known_delay():
    t = np.arange(300) / 30.0
    ref = np.column_stack([np.sin(2 * np.pi * 0.4 * t), 0.5 * np.cos(2 * np.pi * 0.25 * t)])
    delayed = np.column_stack([np.sin(2 * np.pi * 0.4 * (t - 0.123)), 0.5 * np.cos(2 * np.pi * 0.25 * (t - 0.123))])
    assert lag_s(delayed, ref, t) == pytest.approx(0.123, abs=2e-3)
    assert lag_s(ref, ref, t) == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------------ Ruckig's profiles
V_MAX, A_MAX, J_MAX = 2.0, 5.0, 50.0  # the limits of the random plans below


def _random_plans(seed: int, trials: int, beyond, samples: int):
    """Random Ruckig plans of 3 joints under V_MAX / A_MAX / J_MAX: yields ``(inp, traj, p, drifts)``,
    ``p`` the positions sampled at ``samples`` times over the plan. A state is drawn beyond the
    limits where ``beyond(trial)`` (Ruckig then adds brake phases), else within them; odd
    trials arrive with a target velocity (``drifts``), every third is unsynchronised."""
    rng = np.random.default_rng(seed)
    n = 3
    rk, traj = Ruckig(n), Trajectory(n)
    for trial in range(trials):
        out = beyond(trial)
        inp = InputParameter(n)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [V_MAX] * n, [A_MAX] * n, [J_MAX] * n
        inp.current_position = rng.uniform(-1, 1, n).tolist()
        inp.current_velocity = (rng.uniform(-2.5, 2.5, n) if out else rng.uniform(-V_MAX, V_MAX, n)).tolist()
        inp.current_acceleration = (rng.uniform(-6, 6, n) if out else rng.uniform(-A_MAX, A_MAX, n)).tolist()
        inp.target_position = rng.uniform(-1, 1, n).tolist()
        drifts = trial % 2 == 1
        inp.target_velocity = rng.uniform(-1.5, 1.5, n).tolist() if drifts else [0.0] * n
        if trial % 3 == 0:
            inp.synchronization = Synchronization.No
        rk.calculate(inp, traj)
        yield inp, traj, np.array([traj.at_time(x)[0] for x in np.linspace(0.0, traj.duration, samples)]), drifts


def test_position_bounds_match_dense_sampling():
    """position_bounds (the positions a Ruckig plan reaches) against the plan sampled densely,
    over random states (all beyond the velocity and acceleration limits, so Ruckig adds brake
    phases), target velocities and both synchronisations. Ruckig's own position_extrema miss
    the extrema inside constant-acceleration phases: they are off in most of these cases."""
    missed = 0
    for _, traj, p, _ in _random_plans(1, 60, lambda trial: True, 4001):
        b = np.array(position_bounds(traj))
        np.testing.assert_allclose(b[:, 0], p.min(axis=0), atol=2e-6)
        np.testing.assert_allclose(b[:, 1], p.max(axis=0), atol=2e-6)
        ruckig = np.array([(e.min, e.max) for e in traj.position_extrema])
        missed += int(np.abs(ruckig - b).max() > 1e-4)
    # the case position_bounds exists for (should a later Ruckig fix it, position_bounds may go)
    assert missed > 10


def test_excursion_bound_holds_on_densely_sampled_plans():
    """The position check's shortcut: along a Ruckig plan, no position passes Ruckig's own
    extrema by more than excursion_bound, over random states (within the limits, and beyond them
    for the brake pre-phase), targets, target velocities and both synchronisations; and the bound
    is not vacuous (the plans that miss an extremum come within a few times of it)."""
    worst = 0.0
    for trial, (inp, traj, p, drifts) in enumerate(_random_plans(7, 300, lambda trial: trial % 5 == 0, 2001)):
        for i, e in enumerate(traj.position_extrema):
            bound = excursion_bound(inp.current_velocity[i], inp.current_acceleration[i], V_MAX, 0.5 / J_MAX,
                                    traj.duration, drifts)
            past = max(e.min - p[:, i].min(), p[:, i].max() - e.max, 0.0)
            assert past <= bound + 1e-9, (trial, i, past, bound)
            worst = max(worst, past / bound)
    assert worst > 0.2  # plans do pass Ruckig's extrema, by a fair share of the bound (0.49 of it here)


def test_stop_velocity_inverts_the_stopping_distance():
    """From stop_velocity(d), Ruckig's time-optimal stop (velocity interface, a = 0 at the start)
    travels exactly d, on both branches (short: acceleration limit not reached; long: reached)."""
    a_max, j_max = 5.0, 50.0
    for d in (0.001, 0.02, 0.3, 1.5):
        v0 = float(stop_velocity(np.array([d]), np.array([a_max]), np.array([j_max]))[0])
        inp = InputParameter(1)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [10.0], [a_max], [j_max]
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v0], [0.0]
        inp.control_interface, inp.target_velocity = ControlInterface.Velocity, [0.0]
        traj = Trajectory(1)
        Ruckig(1).calculate(inp, traj)
        assert traj.at_time(traj.duration)[0][0] == pytest.approx(d, rel=1e-9)


# ------------------------------------------------------------------ the limiter
def _square_wave_targets(model, T, fps, seed=0):
    """Targets that jump between random poses within the limits every 0.3 s: far faster than the limits."""
    poses = model.random_q(int(T / (0.3 * fps)) + 2, torch.Generator().manual_seed(seed)).numpy()
    return poses[(np.arange(T) / (0.3 * fps)).astype(int)]


@pytest.mark.parametrize("cfg", [dict(), dict(synchronization="time"), dict(target_velocity="estimate"),
                                 dict(target_velocity="estimate", synchronization="time")])
def test_a_fast_stream_is_tracked_within_every_limit(rx200, cfg):
    """Targets jumping across the whole range, on a 30 Hz clock with jitter: the commands keep the
    velocity, acceleration and jerk limits by divided differences, and the joint limits; held
    still, the target is reached and the command comes to rest there."""
    rng = np.random.default_rng(2)
    T = 300
    t = np.cumsum(rng.uniform(0.5, 1.5, T) / 30.0)
    q_t = _square_wave_targets(rx200, T, 30.0)
    q_t[-120:] = q_t[-120]  # the last 4 s: held (time enough to cross the range at the velocity limit)
    lim = _limiter(rx200, **cfg)
    q = track_path(q_t, t, lim)
    _assert_within_limits(rx200, q, t, cfg)
    assert lim.clipped == 0
    np.testing.assert_allclose(q[-1], q_t[-1], atol=1e-9)
    assert lim.at_rest


def test_targets_at_and_beyond_the_limits_are_held_without_clipping(rx200):
    """A target stream swinging between (and past) the joint limits, near the velocity limit: the
    command never leaves the limits, and the limiter never has to clip (every plan comes to rest
    within them), which keeps the acceleration and jerk limits too."""
    T = 360
    t = np.arange(T) / 30.0
    lo, hi = rx200.lower_np, rx200.upper_np
    phase = np.sin(2 * np.pi * 0.12 * t)[:, None]
    q_t = (lo + hi) / 2 + 0.6 * (hi - lo) * phase  # 20 % past each limit at the extremes
    for cfg in (dict(), dict(target_velocity="estimate")):
        lim = _limiter(rx200, **cfg)
        q = track_path(q_t, t, lim)
        _assert_within_limits(rx200, q, t, cfg)
        assert lim.clipped == 0
        near = np.minimum(q - lo, hi - q).min(axis=0)
        assert np.all(near < 0.05), near  # it does go to the limits


def test_the_estimate_tracks_slow_motion_closer_than_zero(rx200):
    """On motion the robot can follow, arriving with the target's velocity removes the lag of
    stopping at every target: the best-aligning delay drops several-fold."""
    t = np.arange(300) / 30.0
    mid = (rx200.lower_np + rx200.upper_np) / 2
    q_t = mid + 0.4 * np.sin(2 * np.pi * 0.15 * t[:, None] + np.arange(rx200.dof))
    lags = {}
    for tv in ("zero", "estimate"):
        q = track_path(q_t, t, _limiter(rx200, target_velocity=tv))
        _assert_within_limits(rx200, q, t, tv)
        lags[tv] = lag_s(q[30:], q_t[30:], t[30:], resolution_s=1e-3)
    assert lags["estimate"] < 0.5 * lags["zero"], lags


def test_full_turn_joints_take_the_short_way():
    """ur5 (+-2 pi joints): a target one turn away from the command is the same pose: the command
    moves to the equivalent nearest it, never a full turn."""
    model = load_robot("ur5", dtype=torch.float64)[0]
    lim = _limiter(model)
    q0 = model.home_q_np() - 0.2
    lim.reset(q0)
    target = q0.copy()
    target[0] += 2 * np.pi - 0.1  # within the +-2 pi limits; the same angle as q0[0] - 0.1
    for _ in range(60):
        q = lim.step(target, 1 / 30)
    assert q[0] == pytest.approx(q0[0] - 0.1, abs=1e-9)


def test_brake_from_full_speed_comes_to_rest_within_the_limits(rx200):
    """The stop from the command at full speed (reached on a far target): sampled every dt from the
    current command, it ends at rest (the last samples settle), keeps every limit by divided
    differences, and takes at least the time the acceleration limit needs to take the speed off."""
    lim = _limiter(rx200)
    lim.reset(rx200.lower_np * 0.9)
    for _ in range(30):  # 1 s toward the far end: the joints are near their velocity limits
        lim.step(rx200.upper_np * 0.9, 1 / 30)
    q_now, v_now = lim.q, lim.v
    assert np.max(np.abs(v_now) / rx200.velocity_np) > 0.9
    t, q = lim.brake(0.01)
    np.testing.assert_allclose(q[0], q_now, atol=1e-12)
    np.testing.assert_allclose(np.diff(t[:-1]), 0.01, atol=1e-12)
    assert t[-1] >= np.max(np.abs(v_now) / rx200.acceleration_np) - 1e-9
    _assert_within_limits(rx200, q, t, "brake")
    assert lim.at_rest and np.array_equal(lim.q, q[-1])
    v_end = (q[-1] - q[-2]) / (t[-1] - t[-2])
    assert np.max(np.abs(v_end)) < 0.05 * np.max(np.abs(v_now))  # coming to rest at the end
    t2, q2 = lim.brake(0.01)  # at rest: nothing to stop
    assert len(t2) == 1 and np.array_equal(q2[0], q[-1])


def test_brake_step_and_the_stop_are_one_motion(rx200):
    """brake_step(dt) repeatedly follows the same stop that brake(dt) samples."""
    a, b = _limiter(rx200), _limiter(rx200)
    for lim in (a, b):
        lim.reset(rx200.home_q_np())
        for _ in range(20):
            lim.step(rx200.upper_np * 0.8, 1 / 30)
    t, q = a.brake(1 / 30)
    steps = [b.brake_step(1 / 30) for _ in range(len(t) - 1)]
    np.testing.assert_allclose(np.array(steps), q[1:], atol=1e-9)
    assert b.at_rest


def test_a_state_that_cannot_stop_before_a_limit_is_clipped_and_counted(rx200):
    lim = _limiter(rx200)
    q0 = rx200.upper_np - 0.01
    lim.reset(q0, v=rx200.velocity_np)  # full speed toward the upper limits, 1 cm before them
    q = lim.step(q0, 0.1)
    assert np.all(q <= rx200.upper_np) and lim.clipped == 1


def test_track_path_gaps_and_start(rx200):
    """NaN rows stay NaN while the state moves on (the command after the gap continues the motion,
    within the limits); with q0 the first command is one step from q0."""
    T = 90
    t = np.arange(T) / 30.0
    q_t = np.tile(rx200.home_q_np() + 0.5, (T, 1))
    q_t[20:40] = np.nan
    q0 = rx200.home_q_np()
    q = track_path(q_t, t, _limiter(rx200), q0_rad=q0)
    assert np.isnan(q[20:40]).all() and np.isfinite(q[:20]).all() and np.isfinite(q[40:]).all()
    _assert_within_limits(rx200, q, t)
    assert 0 < np.max(np.abs(q[0] - q0)) < 0.01
    np.testing.assert_allclose(q[-1], q_t[-1], atol=1e-9)
    # without q0: the first row is the first command
    q_t[:5] = np.nan
    q = track_path(q_t, t, _limiter(rx200))
    assert np.isnan(q[:5]).all() and np.array_equal(q[5], q_t[5])


def test_track_path_warns_only_of_real_clips(caplog):
    """Random targets over the so101's range, arriving with the estimated velocity: track_path's
    unchecked fast pass leaves the limits here (it clips), so the path is tracked again with
    every plan checked. Those discarded clips are no warning: the checked pass needs none, and
    nothing is logged at WARNING; the commands keep every limit."""
    from ocra_torch.command.jerk import _track

    so101 = load_robot("so101", dtype=torch.float64)[0]
    rng = np.random.default_rng(0)
    t = np.arange(300) / 30.0
    q_t = rng.uniform(so101.lower_np, so101.upper_np, (300, so101.dof))
    fast = _limiter(so101, target_velocity="estimate")
    for pl in fast._planners:
        pl.check_positions = False
    _track(q_t, t, fast)
    assert fast.clipped > 0  # the case this test is about: the fast pass does clip
    lim = _limiter(so101, target_velocity="estimate")
    with caplog.at_level("DEBUG", logger="ocra_torch.command.jerk"):
        q = track_path(q_t, t, lim)
    assert lim.clipped == 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"], caplog.text
    assert [r for r in caplog.records if r.levelname == "DEBUG"]  # the fast pass's clips, at debug
    _assert_within_limits(so101, q, t, "so101 estimate")


def test_bad_input_is_refused_with_a_clear_error(rx200):
    lim = _limiter(rx200)
    with pytest.raises(RuntimeError, match="reset"):
        lim.step(rx200.home_q_np(), 0.1)
    lim.reset(rx200.home_q_np())
    with pytest.raises(ValueError, match="dt_s"):
        lim.step(rx200.home_q_np(), -0.1)
    with pytest.raises(ValueError, match="finite"):
        lim.step(np.full(rx200.dof, np.nan), 0.1)
    with pytest.raises(ValueError, match="5 values"):
        lim.step(np.zeros(3), 0.1)
    np.testing.assert_array_equal(lim.step(rx200.upper_np, 0.0), rx200.home_q_np())  # no time: no motion
    for bad in (dict(jerk_scale=0.0), dict(velocity_scale=math.inf), dict(target_velocity="fast"), dict(synchronization="phase")):
        with pytest.raises(ValueError):
            JerkLimitConfig(**bad)


def test_scales_scale_the_limits(rx200):
    """velocity/acceleration/jerk_scale 0.5: the commands keep half the limits."""
    lim = _limiter(rx200, velocity_scale=0.5, acceleration_scale=0.5, jerk_scale=0.5)
    T = 200
    t = np.arange(T) / 30.0
    q = track_path(_square_wave_targets(rx200, T, 30.0, seed=4), t, lim)
    rep = motion_report(q, t, 0.5 * rx200.velocity_np, 0.5 * rx200.acceleration_np, 0.5 * rx200.jerk_np, rtol=RTOL)
    assert (rep.velocity_violations, rep.acceleration_violations, rep.jerk_violations) == (0, 0, 0)
    assert rep.peak_acceleration_ratio > 0.99  # and uses them
