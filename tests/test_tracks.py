"""Branch tracks (solvers.tracks) and the branch choice in the kernel (native.viterbi), against
known solutions, the torch fallback and the numpy definition."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.loss.objective import ee_error_m, fk_targets, ocra_loss
from ocra_torch.loss.terms import LossConfig
from ocra_torch.offline.sequence import SequenceConfig, _select_path_numpy, select_path
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs import LbfgsConfig
from ocra_torch.solvers.tracks import TrackConfig, best_distinct, branch_candidates, keyframes

needs_native = pytest.mark.skipif(not native.available(), reason=f"native kernel not built: {native.error()}")
MS = LbfgsConfig(num_starts=8, max_iter=300, restart_every=15)


def _joint_wave(model, T: int, seed: int = 0) -> np.ndarray:
    """A smooth joint trajectory well inside the limits: ``(T, dof)``."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_np, model.upper_np
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    phase, freq = rng.uniform(0, 2 * np.pi, model.dof), rng.uniform(0.2, 0.6, model.dof)
    t = np.arange(T) / 30.0
    return mid + 0.5 * half * np.sin(2 * np.pi * freq * t[:, None] + phase)


def test_keyframes_cover_both_ends():
    assert keyframes(1, 48).tolist() == [0]
    assert keyframes(100, 48).tolist() == [0, 48, 96, 99]
    assert keyframes(97, 48).tolist() == [0, 48, 96]


def test_best_distinct_takes_the_lowest_distinct_then_copies_the_best():
    q = np.array([[0.0, 0.0], [0.0, 0.0005], [1.0, 0.0], [2.0, 0.0]])
    f = np.array([0.3, 0.1, 0.2, np.inf])
    # rows 1 (0.1) and 0 are one basin; row 3 has no finite loss: never a seed; the slot left takes the best
    assert best_distinct(q, f, 3, np.array([False, False]), 1e-3).tolist() == [1, 2, 1]
    assert best_distinct(q[:2], f[:2], 3, np.array([False, False]), 1e-3).tolist() == [1, 1, 1]  # one basin: the best again
    # a joint compared modulo 2 pi (continuous, or a range of a full turn): q and q + 2 pi are one pose
    q2 = np.array([[0.5, 0.0], [0.5 + 2 * np.pi, 0.0], [1.0, 0.0]])
    f2 = np.array([0.1, 0.2, 0.3])
    assert best_distinct(q2, f2, 2, np.array([True, False]), 1e-3).tolist() == [0, 2]
    assert best_distinct(q2, f2, 2, np.array([False, False]), 1e-3).tolist() == [0, 1]


@needs_native
@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_tracks_follow_a_reachable_stream_to_zero_loss(robot, request):
    """Targets from the robot's own FK along a smooth joint wave: every frame has an exact
    solution (loss 0), and the tracks find one at every frame, from keyframe multi-starts."""
    model = request.getfixturevalue(robot)
    q_true = _joint_wave(model, 150)
    tg = fk_targets(model, torch.as_tensor(q_true))
    q, f, _ = branch_candidates(model, tg, LossConfig(), MS, TrackConfig(key_every=48))
    assert q.shape == (150, 4 * TrackConfig().lanes, model.dof) and f.shape == (150, 4 * TrackConfig().lanes)
    best = f.min(axis=1)
    # 15 warm iterations a frame (TrackConfig.warm): converged to ~1e-6 on the 7-joint panda (the
    # hand within a millimetre), ~1e-12 on the rx200
    assert np.all(best < 1e-5), f"worst frame loss {best.max():.2e}"
    # the losses are the losses of the returned configurations
    k = np.argmin(f, axis=1)
    L = ocra_loss(model, torch.as_tensor(q[np.arange(150), k]), tg, LossConfig()).total.numpy()
    np.testing.assert_allclose(L, best, atol=1e-10)
    ee = ee_error_m(model, torch.as_tensor(q[np.arange(150), k]), tg).numpy()
    assert ee.max() < 1e-3, f"EE error up to {ee.max() * 1e3:.2f} mm on a reachable stream"
    assert np.all(q >= model.lower_np - 1e-12) and np.all(q <= model.upper_np + 1e-12)


@needs_native
def test_a_lane_stays_on_its_branch(rx200):
    """Seeded with the true trajectory's first pose, a lane tracks it frame by frame: the forward
    lane nearest q_true at frame 0 is still within a hair of q_true at the next keyframe."""
    q_true = _joint_wave(rx200, 49, seed=3)
    tg = fk_targets(rx200, torch.as_tensor(q_true))
    q, f, _ = branch_candidates(rx200, tg, LossConfig(), MS, TrackConfig(key_every=48))
    K = 2 * TrackConfig().lanes  # the forward chain's lanes
    lane = np.argmin(np.abs(q[0, :K] - q_true[0]).max(axis=1))
    if np.abs(q[0, lane] - q_true[0]).max() > 1e-4:
        pytest.skip("the multi-start found another exact branch at frame 0")
    err = np.abs(q[:48, lane] - q_true[:48]).max()
    assert err < 1e-2, f"forward lane left the branch: max joint error {err:.2e} rad"  # other branches: > 0.1 rad away


def test_without_the_kernel_each_frame_gets_its_own_multistart(rx200):
    """The torch backend (no native kernel, or a GPU model): the candidates are each frame's own
    multi-start solutions, exact on a reachable stream."""
    q_true = _joint_wave(rx200, 12, seed=5)
    tg = fk_targets(rx200, torch.as_tensor(q_true))
    ms = replace(MS, num_starts=4, backend="torch")
    q, f, fresh = branch_candidates(rx200, tg, LossConfig(), ms, TrackConfig(), warm_first=q_true[0])
    assert q.shape == (12, 4, rx200.dof) and f.shape == (12, 4) and fresh == 0
    assert f.min(axis=1).max() < 1e-8


@needs_native
def test_result_does_not_depend_on_the_thread_count(panda):
    q_true = _joint_wave(panda, 200, seed=1)
    tg = fk_targets(panda, torch.as_tensor(q_true + 0.05))  # mostly unreachable: real work
    a = branch_candidates(panda, tg, LossConfig(), MS, TrackConfig(), threads=1)
    b = branch_candidates(panda, tg, LossConfig(), MS, TrackConfig(), threads=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@needs_native
def test_duplicate_lanes_restart_afresh(rx200):
    """All seeds in one basin: each frame restarts at most ``reseed_per_frame`` duplicates per
    direction, so the lanes spread over other basins instead of all following one."""
    q_true = _joint_wave(rx200, 60, seed=2)
    tg = fk_targets(rx200, torch.as_tensor(q_true))
    cfg = TrackConfig(key_every=59, reseed_per_frame=1, lanes=4)
    q, f, fresh = branch_candidates(rx200, tg, LossConfig(), LbfgsConfig(num_starts=1, max_iter=300), cfg)
    # one start per keyframe: 7 duplicate lanes a chain, at most one restarted per frame
    assert 1 <= fresh <= 2 * 58
    distinct_at_end = len({tuple(np.round(r, 3)) for r in q[57, :8]})
    assert distinct_at_end >= 2


@needs_native
@pytest.mark.parametrize("timing", ["source", "retime"])
def test_kernel_viterbi_equals_the_numpy_definition(timing):
    rng = np.random.default_rng(0)
    cfg = SequenceConfig(timing=timing)
    for trial in range(30):
        T, K, n = int(rng.integers(1, 200)), int(rng.integers(1, 12)), int(rng.integers(1, 8))
        q = rng.normal(size=(T, K, n)) * 2
        f = rng.random((T, K))
        f[rng.random((T, K)) < 0.1] = np.inf
        f[rng.random(T) < 0.05] = np.inf  # whole gaps
        t = np.cumsum(rng.random(T) * 0.05 + 0.01)
        v, wrap = rng.random(n) + 0.5, rng.random(n) < 0.3
        qp, tp = (rng.normal(size=n), t[0] - 0.03) if trial % 2 else (None, None)
        a = select_path(q, f, t, v, wrap, cfg, qp, tp)
        b = _select_path_numpy(q, f, t, v, wrap, cfg, qp, tp)
        np.testing.assert_array_equal(a, b)


def test_viterbi_takes_the_only_feasible_branch():
    """Two branches, 0 rad and 3 rad apart; branch B is cheaper per frame but reachable only by
    a jump faster than the limit, so the path stays on A until the gap of 2 s lets it move."""
    T = 6
    q = np.zeros((T, 2, 1))
    q[:, 1, 0] = 3.0
    f = np.tile([0.2, 0.1], (T, 1))
    t = np.array([0.0, 0.1, 0.2, 2.2, 2.3, 2.4])
    cfg = SequenceConfig(w_violation=10.0)
    pick = select_path(q, f, t, np.array([2.0]), np.array([False]), cfg, np.zeros(1), -0.1)
    assert pick.tolist() == [0, 0, 0, 1, 1, 1]
    np.testing.assert_array_equal(pick, _select_path_numpy(q, f, t, np.array([2.0]), np.array([False]), cfg, np.zeros(1), -0.1))
