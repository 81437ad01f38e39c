"""Time-optimal retiming (offline/retime.py) against known solutions and finite differences.

Feasibility is checked here with the test's own finite differences at the frame times (the step
velocity and the second divided difference on the non-uniform clock, leaving and reaching rest at
the ends); optimality against the analytic rest-to-rest profile of a straight move (trapezoid or
triangle), and on curved paths against a finite-difference-feasible timing that SciPy's SLSQP
finds from ours (a shorter one would show ours is not time-optimal).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from ocra_torch.offline.retime import RetimeResult, fd_motion, retime_path

SLACK = 1e-9  # relative rounding slack of the feasibility check


def fd_ratios(q: np.ndarray, t: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """Max |velocity| / v and |acceleration| / a by finite differences over the valid rows of
    ``q``, at rest before the first and after the last (written out here, not offline.retime's)."""
    ok = np.isfinite(q).all(axis=1)
    q, t = q[ok], t[ok]
    if len(q) < 2:
        return 0.0, 0.0
    rv, ra = 0.0, 0.0
    vel = [(q[k + 1] - q[k]) / (t[k + 1] - t[k]) for k in range(len(q) - 1)]
    for k, vk in enumerate(vel):
        rv = max(rv, float(np.max(np.abs(vk) / v)))
    # leaving rest: reaching vel[0] on average over the first step takes 2 vel[0] / h0
    acc = [2 * vel[0] / (t[1] - t[0]), 2 * vel[-1] / (t[-1] - t[-2])]
    for k in range(1, len(q) - 1):
        acc.append((vel[k] - vel[k - 1]) / (0.5 * (t[k + 1] - t[k - 1])))
    for ak in acc:
        ra = max(ra, float(np.max(np.abs(ak) / a)))
    return rv, ra


def assert_feasible(q, t, v, a):
    t = np.asarray(t)
    assert np.isfinite(t).all() and t[0] == 0.0 and (np.diff(t) > 0).all(), "times must start at 0 and increase"
    rv, ra = fd_ratios(q, t, v, a)
    assert rv <= 1 + SLACK, f"velocity {rv:.6f} x the limit"
    assert ra <= 1 + SLACK, f"acceleration {ra:.6f} x the limit"


def rest_to_rest_s(d: float, v: float, a: float) -> float:
    """Time-optimal straight move by ``d`` from rest to rest: trapezoid, or triangle when short."""
    d = abs(d)
    return d / v + v / a if d > v * v / a else 2 * math.sqrt(d / a)


def move_s(dq: np.ndarray, v: np.ndarray, a: np.ndarray) -> float:
    """Time-optimal straight move by ``dq`` from rest to rest: the slowest joint's."""
    return max(rest_to_rest_s(d, vj, aj) for d, vj, aj in zip(dq, v, a))


def fd_optimum_s(q: np.ndarray, v: np.ndarray, a: np.ndarray, t0: np.ndarray) -> float:
    """A shorter finite-difference-feasible timing of the poses ``q`` (SLSQP from ``t0``)."""
    dq = np.diff(q, axis=0)

    def cons(y):
        h = np.exp(y)
        vel = dq / h[:, None]
        acc = 2 * np.diff(vel, axis=0) / (h[1:] + h[:-1])[:, None]
        ends = np.abs(np.stack([2 * vel[0] / h[0], 2 * vel[-1] / h[-1]]))
        return np.concatenate([(v - np.abs(vel)).ravel(), (a - np.abs(acc)).ravel(), (a - ends).ravel()])

    res = minimize(lambda y: np.exp(y).sum(), np.log(np.diff(t0)), jac=lambda y: np.exp(y), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": cons}], options={"maxiter": 300, "ftol": 1e-12})  # fmt: skip
    h = np.exp(res.x)
    rv, ra = fd_ratios(q, np.concatenate([[0.0], np.cumsum(h)]), v, a)
    assert rv <= 1 + 1e-6 and ra <= 1 + 1e-6, "the SLSQP timing must be feasible to compare against"
    return float(h.sum())


# -- finite differences -------------------------------------------------------------------------


def test_fd_motion_is_exact_on_a_parabola_on_an_uneven_clock():
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.01, 0.3, 30)])
    c = np.array([1.5, -0.25])
    q = c * t[:, None] ** 2
    vel, acc = fd_motion(q, t)
    mid = 0.5 * (t[1:] + t[:-1])
    np.testing.assert_allclose(vel, 2 * c * mid[:, None], rtol=1e-12)  # the step velocity: q' at the step's middle
    np.testing.assert_allclose(acc[1:-1], np.broadcast_to(2 * c, acc[1:-1].shape), rtol=1e-9)  # q'' exactly
    np.testing.assert_allclose(acc[0], 2 * vel[0] / (t[1] - t[0]))
    assert fd_motion(q, t, at_rest=False)[1].shape == (len(t) - 2, 2)


def test_feasibility_check_catches_a_clock_that_is_too_fast():
    """The check itself must fail: the analytic rest-to-rest clock of a straight move passes, the
    same clock 2 % faster does not."""
    D, v, a, n = 3.0, 1.0, 2.0, 400
    T = rest_to_rest_s(D, v, a)
    t = np.linspace(0.0, T, n)
    ta = v / a  # speed-up time of the trapezoid
    pos = np.where(t < ta, 0.5 * a * t**2, np.where(t > T - ta, D - 0.5 * a * (T - t) ** 2, 0.5 * a * ta**2 + v * (t - ta)))
    q = pos[:, None]
    rv, ra = fd_ratios(q, t, np.array([v]), np.array([a]))
    assert rv <= 1 + 1e-9 and ra <= 1 + 1e-6
    rv, ra = fd_ratios(q, t / 1.02, np.array([v]), np.array([a]))
    assert rv > 1.01 and ra > 1.03


# -- known solutions ----------------------------------------------------------------------------


@pytest.mark.parametrize("D, n", [(3.0, 200), (0.4, 200), (3.0, 2000), (12.0, 60)])
def test_straight_move_takes_the_analytic_time_optimal_duration(D, n):
    """One joint along a line sampled at n frames: the trapezoid (D > v^2/a) or triangle."""
    v, a = np.array([1.0]), np.array([2.0])
    q = np.linspace(0.0, D, n)[:, None]
    r = retime_path(q, v, a)
    assert isinstance(r, RetimeResult)
    assert_feasible(q, r.t_s, v, a)
    best = rest_to_rest_s(D, 1.0, 2.0)
    assert best * (1 - 1e-3) <= r.duration_s <= 1.01 * best  # the target is 5 %; on a line the spline is exact
    assert r.duration_s == r.t_s[-1]
    assert r.velocity_ratio <= 1 + SLACK and r.acceleration_ratio <= 1 + SLACK


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unevenly_sampled_line_is_still_the_trapezoid(seed):
    """Dense frames near both ends of a short move along one line in two joints, one long jump
    between them: the path (so the optimum: a triangle) is the same line, but the jump must speed
    up and slow down inside one step (one TOPP-RA grid interval there would cross it at the entry
    speed: 35 % longer). On a line only TOPP-RA's discretisation errs, hence 1 %."""
    rng = np.random.default_rng(seed)
    u = np.sort(np.concatenate([rng.uniform(0, 0.1, 30), rng.uniform(0.9, 1.0, 30), [0.0, 1.0]]))
    q = u[:, None] * np.array([0.4, -0.2])
    v, a = np.array([1.0, 1.0]), np.array([2.0, 2.0])
    r = retime_path(q, v, a)
    assert_feasible(q, r.t_s, v, a)
    best = rest_to_rest_s(0.4, 1.0, 2.0)
    assert best * (1 - 1e-3) <= r.duration_s <= 1.01 * best


def test_scaled_joints_on_a_line_are_limited_by_the_slowest():
    """Several joints moving in proportion: the line's own limits are the tightest ratios."""
    c = np.array([1.0, -2.0, 0.5, 0.0])
    v, a = np.array([1.0, 1.5, 2.0, 1.0]), np.array([4.0, 3.0, 1.0, 1.0])
    u = np.linspace(0.0, 2.0, 300)
    q = u[:, None] * c + np.array([0.1, 0.2, -0.3, 0.4])
    nz = c != 0
    v_line, a_line = (v[nz] / np.abs(c[nz])).min(), (a[nz] / np.abs(c[nz])).min()
    r = retime_path(q, v, a)
    assert_feasible(q, r.t_s, v, a)
    best = rest_to_rest_s(2.0, v_line, a_line)
    assert best * (1 - 1e-3) <= r.duration_s <= 1.01 * best


@pytest.mark.parametrize("dof, n, seed", [(2, 80, 0), (3, 120, 1)])
def test_curved_multi_joint_path_is_within_5_percent_of_a_finite_difference_optimum(dof, n, seed):
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    amp, freq, phase = rng.uniform(0.5, 2, dof), rng.uniform(0.5, 1.5, dof), rng.uniform(0, 6, dof)
    q = amp * np.sin(2 * np.pi * freq * s[:, None] + phase)
    v, a = rng.uniform(1, 3, dof), rng.uniform(2, 8, dof)
    r = retime_path(q, v, a)
    assert_feasible(q, r.t_s, v, a)
    assert r.duration_s <= 1.05 * fd_optimum_s(q, v, a, r.t_s)


def test_hold_between_two_moves_is_a_stop_with_the_source_spacing():
    """A -> B, three frames still at B, B -> C: two rest-to-rest moves and the held steps."""
    v, a = np.array([1.0, 2.0]), np.array([2.0, 2.0])
    A, B, C = np.array([0.0, 0.0]), np.array([2.0, 1.0]), np.array([2.5, -1.0])
    ab = A + np.linspace(0, 1, 100)[:, None] * (B - A)
    bc = B + np.linspace(0, 1, 50)[:, None] * (C - B)
    q = np.concatenate([ab, np.repeat(B[None], 3, axis=0), bc])
    t_src = np.arange(len(q)) / 30.0
    r = retime_path(q, v, a, t_src_s=t_src)
    assert_feasible(q, r.t_s, v, a)
    assert r.segments == 2
    held = np.diff(r.t_s)[99:103]  # the four steps between identical poses B
    np.testing.assert_allclose(held, 1 / 30.0, rtol=1e-9)
    best = move_s(B - A, v, a) + move_s(C - B, v, a)
    moving = r.duration_s - held.sum()
    assert best * (1 - 1e-3) <= moving <= 1.05 * best
    # without source times a held step takes hold_dt_s
    r2 = retime_path(q, v, a, hold_dt_s=0.5)
    np.testing.assert_allclose(np.diff(r2.t_s)[99:103], 0.5, rtol=1e-9)


@pytest.mark.parametrize("noise", [1e-7, 1e-11])
def test_nearly_repeated_poses_do_not_break_the_spline(noise):
    """Solver noise on a still pose before a move (above and below the hold threshold): no
    failure, no crawl through it."""
    rng = np.random.default_rng(3)
    still = noise * rng.standard_normal((20, 2))
    move = np.linspace(0, 1, 60)[:, None] * np.array([1.5, -0.7])
    q = np.concatenate([still, move[1:] + still[-1]])
    v, a = np.array([1.0, 1.0]), np.array([3.0, 3.0])
    r = retime_path(q, v, a)
    assert_feasible(q, r.t_s, v, a)
    assert r.splits == 0
    best = rest_to_rest_s(1.5, 1.0, 3.0)
    assert r.duration_s <= 1.05 * best + 19 / 30.0  # the still frames at most as holds


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_uneven_random_walk_meets_the_limits_by_local_tightening(seed):
    """Steps from 1e-4 to 1 rad in random directions (as retargeted clips have): feasible at the
    frames by finite differences, never slower than stopping at every pose, and with the limits met
    by TOPP-RA's own timing (tightened where frames exceeded them), not by slowing all down."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 1, (150, 3)) * np.exp(rng.uniform(np.log(1e-4), 0.0, (150, 1)))
    q = np.cumsum(steps, axis=0)
    v, a = np.array([2.0, 1.5, 3.0]), np.array([5.0, 4.0, 6.0])
    r = retime_path(q, v, a)
    assert_feasible(q, r.t_s, v, a)
    stop_everywhere = sum(move_s(dq, v, a) for dq in np.diff(q, axis=0))
    assert r.duration_s < stop_everywhere
    assert r.time_scale < 1.01


def test_tiny_step_beside_a_long_one_falls_back_to_a_stop():
    """Three poses of a retargeted rx200 clip: a 1e-6 rad step, then a 3.6 rad move. With one grid
    interval per step TOPP-RA crawls across the move and, refined, fails (badly conditioned): the
    stretch is cut at the middle pose, which costs nothing here (the robot is at rest there)."""
    q = np.array([
        [-2.24712817, -1.88495559, 0.95765394, -1.74532925, -2.20681072],
        [-2.24712911, -1.88495559, 0.95765387, -1.74532925, -2.20681184],
        [-2.22737381, -1.88495559, -0.79100286, 1.83206655, -2.28709159],
    ])  # fmt: skip
    v, a = np.array([np.pi, 1.0, np.pi, np.pi, np.pi]), np.full(5, 5.0)
    for per_pose in (0.0, 4.0):
        r = retime_path(q, v, a, grid_per_pose=per_pose)
        assert_feasible(q, r.t_s, v, a)
        best = move_s(q[1] - q[0], v, a) + move_s(q[2] - q[1], v, a)
        assert r.duration_s <= 1.05 * best


# -- gaps, degenerate paths, pace ---------------------------------------------------------------


def test_gaps_are_bridged_and_get_times_between_their_neighbours():
    u = np.linspace(0, 1, 80)
    q = np.stack([np.sin(3 * u), u**2], axis=1)
    v, a = np.array([1.0, 1.0]), np.array([2.0, 2.0])
    gappy = q.copy()
    gaps = [0, 1, 10, 11, 12, 40, 79]
    gappy[gaps] = np.nan
    t_src = np.cumsum(np.r_[0.0, np.full(79, 1 / 30)])
    r = retime_path(gappy, v, a, t_src_s=t_src)
    valid = np.setdiff1d(np.arange(80), gaps)
    alone = retime_path(q[valid], v, a)  # the same path without the gap rows
    np.testing.assert_allclose(r.t_s[valid] - r.t_s[valid[0]], alone.t_s, rtol=1e-9, atol=1e-12)
    assert np.isnan(gappy[gaps]).all()  # the caller's poses are untouched
    assert (np.diff(r.t_s) > 0).all() and r.t_s[0] == 0.0
    # inner gap 10-12 evenly between frames 9 and 13 (even source clock); leading and trailing ones at the source spacing
    np.testing.assert_allclose(np.diff(r.t_s[9:14]), (r.t_s[13] - r.t_s[9]) / 4, rtol=1e-9)
    np.testing.assert_allclose(np.diff(r.t_s[:3]), 1 / 30, rtol=1e-9)
    np.testing.assert_allclose(r.t_s[79] - r.t_s[78], 1 / 30, rtol=1e-9)
    assert_feasible(gappy, r.t_s, v, a)


@pytest.mark.parametrize("valid_rows", [[], [3]])
def test_zero_or_one_valid_pose_keeps_the_source_clock(valid_rows):
    q = np.full((6, 3), np.nan)
    q[valid_rows] = 0.3
    t_src = np.array([1.0, 1.1, 1.3, 1.4, 1.9, 2.0])
    r = retime_path(q, np.ones(3), np.ones(3), t_src_s=t_src)
    np.testing.assert_allclose(r.t_s, t_src - 1.0)
    r = retime_path(q, np.ones(3), np.ones(3), hold_dt_s=0.25)
    np.testing.assert_allclose(r.t_s, np.arange(6) * 0.25)
    assert r.segments == 0 and r.grid_points == 0
    assert retime_path(np.zeros((0, 3)), np.ones(3), np.ones(3)).t_s.shape == (0,)


def test_still_robot_never_divides_by_zero():
    q = np.tile([0.5, -0.2], (50, 1))
    r = retime_path(q, np.ones(2), np.ones(2))
    np.testing.assert_allclose(np.diff(r.t_s), 1 / 30)
    assert r.velocity_ratio == 0.0 and r.acceleration_ratio == 0.0


def test_source_pace_is_never_faster_than_the_source():
    """A slow source the robot can follow keeps its clock; a fast part stretches."""
    u = np.linspace(0, 1, 200)
    q = np.stack([0.3 * np.sin(2 * np.pi * u), 0.2 * u], axis=1)
    v, a = np.array([2.0, 2.0]), np.array([5.0, 5.0])
    slow_t = u * 20.0  # 20 s for a 0.3 rad wave: well within the limits
    r = retime_path(q, v, a, t_src_s=slow_t, source_pace=True)
    assert_feasible(q, r.t_s, v, a)
    assert (np.diff(r.t_s) >= np.diff(slow_t) * (1 - 1e-9)).all()
    assert r.duration_s <= 1.05 * 20.0  # only the start and the end, from and to rest
    fast_t = u * 0.5
    r_fast = retime_path(q, v, a, t_src_s=fast_t, source_pace=True)
    free = retime_path(q, v, a)
    assert_feasible(q, r_fast.t_s, v, a)
    assert (np.diff(r_fast.t_s) >= np.diff(fast_t) * (1 - 1e-9)).all()
    assert r_fast.duration_s > 0.5 and r_fast.duration_s >= free.duration_s * (1 - 0.02)


def test_continuous_joints_must_be_unwrapped():
    u = np.linspace(0, 1, 50)
    q = np.stack([4 * np.pi * u, 0.1 * u], axis=1)  # two full turns, unwrapped
    v, a, cont = np.array([3.0, 1.0]), np.array([5.0, 1.0]), np.array([True, False])
    r = retime_path(q, v, a, continuous=cont)
    assert_feasible(q, r.t_s, v, a)
    wrapped = q.copy()
    wrapped[:, 0] = np.angle(np.exp(1j * q[:, 0]))
    with pytest.raises(ValueError, match="unwrap"):
        retime_path(wrapped, v, a, continuous=cont)
    retime_path(wrapped, v, a)  # the same path on a bounded joint is a real move (steps of 2 pi)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(q_rad=np.zeros(5)), r"shape \(T, dof\)"),
        (dict(v_max=np.ones(3)), r"v_max must have shape \(2,\)"),
        (dict(a_max=np.array([1.0, 0.0])), "a_max must be finite and > 0"),
        (dict(v_max=np.array([1.0, np.nan])), "v_max must be finite and > 0"),
        (dict(a_max=np.array([1.0, np.inf])), "a_max must be finite and > 0"),
        (dict(continuous=np.array([1, 0])), "bool mask"),
        (dict(t_src_s=np.zeros(10)), "strictly increasing"),
        (dict(t_src_s=np.arange(9.0)), r"shape \(10,\)"),
        (dict(source_pace=True), "pass t_src_s"),
        (dict(hold_dt_s=0.0), "hold_dt_s"),
        (dict(grid_per_pose=-1.0), "grid_per_pose"),
        (dict(q_rad=np.full((10, 2), np.inf)), "infinite"),
    ],
)
def test_bad_input_names_the_problem(kwargs, match):
    args = dict(q_rad=np.zeros((10, 2)), v_max=np.ones(2), a_max=np.ones(2))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        retime_path(**args)


# -- real clips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_retargeted_clip_retimes_without_violations(robot, shared_dir):
    torch = pytest.importorskip("torch")
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.offline.retarget import RetargetConfig, retarget_clip
    from ocra_torch.robots import load_robot

    path = shared_dir / "motion" / "dataset-1_call_normal_001.bvh"
    if not path.is_file():
        pytest.skip(f"shared motion clip not found: {path}")
    clip = load_clip(path)
    model, rcfg = load_robot(robot, dtype=torch.float64)
    n = 90
    res = retarget_clip(model, clip.t_s[:n], clip.frames[:n], rcfg.loss, RetargetConfig(mode="multistart"))
    q = res.trajectory.q_rad
    v, a = model.velocity_np, model.acceleration_np
    r = retime_path(q, v, a, continuous=~model.bounded.cpu().numpy(), t_src_s=clip.t_s[:n])
    assert_feasible(q, r.t_s, v, a)
    ok = np.isfinite(q).all(axis=1)
    dq = np.abs(np.diff(q[ok], axis=0))
    # independent bounds: no step is shorter than its slowest joint at full speed; stopping at every
    # pose (a held step taking its source spacing) is feasible, so the optimum is no longer than that
    assert r.duration_s >= (dq / v).max(axis=1).sum()
    stop_everywhere = sum(max(move_s(row, v, a), 1 / 30) for row in dq)
    assert r.duration_s < stop_everywhere
    assert r.time_scale < 1.01  # the limits met by TOPP-RA's own timing, not by slowing all down
