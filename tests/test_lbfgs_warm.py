"""WarmLbfgs: the one-frame warm L-BFGS of the live path, native and tensor, and starts on limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.bench.quality import errors
from ocra_torch.bench.workloads import stream_q
from ocra_torch.loss.objective import fk_targets
from ocra_torch.retargeter import predict_start
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs import LbfgsConfig
from ocra_torch.solvers.reparam import START_MARGIN
from ocra_torch.solvers.lbfgs_warm import WARM_LBFGS, WarmLbfgs

needs_native = pytest.mark.skipif(not native.available(), reason=f"native kernels unavailable: {native.error()}")


@pytest.fixture(scope="module", params=["rx200", "panda"])
def robot(request):
    return load_robot(request.param, dtype=torch.float64)


def _stream(model, frames=30):
    q = stream_q(model, frames)
    return q.numpy(), fk_targets(model, q)


def _track(model, solver, q_true, tg):
    """Frame after frame, each from the Retargeter's constant-velocity prediction."""
    q = np.empty_like(q_true)
    for k in range(len(q_true)):
        if k < 2:
            start = q_true[0] if k == 0 else q[0]
        else:
            start = predict_start(q[k - 1], q[k - 2], 1 / 30, 1 / 30, model.lower_np, model.upper_np)
        r = solver.solve(tg[k], start)
        assert r.accepted and math.isfinite(r.loss)
        q[k] = r.q_rad
    return q


@pytest.mark.parametrize("backend", [pytest.param("native", marks=needs_native), "torch"])
def test_warm_solves_reach_an_exact_match_along_a_reachable_stream(robot, backend):
    model, cfg = robot
    q_true, tg = _stream(model)
    solver = WarmLbfgs(model, cfg.loss, LbfgsConfig(**{**WARM_LBFGS.__dict__, "backend": backend}))
    assert solver.backend == backend
    q = _track(model, solver, q_true, tg)
    e = errors(model, q, tg)
    # SLSQP with the product's settings: 0.3-0.5 mm median on these streams (docs/loss.md)
    assert np.median(e["ee_m"]) < 2e-5 and np.median(e["elbow_m"]) < 2e-5 and np.median(e["orientation_deg"]) < 2e-2
    assert np.percentile(e["ee_m"], 95) < 5e-4 and np.percentile(e["elbow_m"], 95) < 5e-4
    assert np.all(q >= model.lower_np) and np.all(q <= model.upper_np)


@needs_native
def test_native_and_tensor_backends_take_the_same_iterates(robot):
    """The same algorithm in C and in tensors: from one start on one target, the same answer."""
    model, cfg = robot
    q_true, tg = _stream(model, 3)
    start = model.clamp(torch.as_tensor(q_true[1]) + 0.05).numpy()
    a = WarmLbfgs(model, cfg.loss, LbfgsConfig(**{**WARM_LBFGS.__dict__, "backend": "native"})).solve(tg[2], start)
    b = WarmLbfgs(model, cfg.loss, LbfgsConfig(**{**WARM_LBFGS.__dict__, "backend": "torch"})).solve(tg[2], start)
    np.testing.assert_allclose(a.q_rad, b.q_rad, atol=1e-6)
    assert a.loss == pytest.approx(b.loss, abs=1e-12)


@needs_native
@pytest.mark.parametrize("side", ["upper", "lower"])
def test_a_start_on_a_joint_limit_can_leave_it(robot, side):
    """A stream leaving a joint limit: the warm start is on the limit, the target 0.1 rad off it.
    On the limit q = c + r sin(z) is at the flat top of the sine: without the start margin
    that joint never moves (the negative control below); with it the solve reaches the target."""
    model, cfg = robot
    m64 = model
    limit = getattr(m64, f"{side}_np")
    inward = -0.1 if side == "upper" else 0.1
    for j in np.flatnonzero(m64.bounded.numpy()):
        q_true = m64.home_q_np()
        q_true[j] = limit[j] + inward
        tg = fk_targets(m64, torch.as_tensor(q_true))
        q0 = q_true.copy()
        q0[j] = limit[j]
        r = WarmLbfgs(m64, cfg.loss, LbfgsConfig(**{**WARM_LBFGS.__dict__, "max_iter": 100})).solve(tg, q0)
        e = errors(m64, r.q_rad[None], tg.unsqueeze(0))
        assert e["ee_m"][0] < 1e-5 and e["orientation_deg"][0] < 1e-2, f"joint {j} ({m64.joint_names[j]})"

        kernel = native.objective_for(m64, cfg.loss).warm_step(WARM_LBFGS, m64.lower_np, m64.upper_np)
        q, _, _ = kernel.run(tg.packed(), q0, 0.0, WARM_LBFGS.max_iter)  # no margin
        moved = abs(float(q[j]) - limit[j])
        assert moved < 0.05, f"joint {j} moved {moved} rad of the 0.1 towards its target without the margin"
    assert START_MARGIN > 0


@needs_native
def test_cold_solves_get_the_cold_budget_and_bad_targets_are_not_accepted(robot):
    model, cfg = robot
    q_true, tg = _stream(model, 1)
    solver = WarmLbfgs(model, cfg.loss, LbfgsConfig(**{**WARM_LBFGS.__dict__, "max_iter": 5}), cold_max_iter=150)
    home = model.home_q_np()
    warm = solver.solve(tg[0], home, warm=True)
    cold = solver.solve(tg[0], home, warm=False)
    assert warm.iterations == 5 < cold.iterations <= 150
    assert cold.loss < warm.loss
    bad = tg[0].with_positions(tg[0].p_shoulder_m, tg[0].p_elbow_m * float("nan"), tg[0].p_hand_m)
    r = solver.solve(bad, home)
    assert not r.accepted
    with pytest.raises(ValueError, match="one frame"):
        solver.solve(tg, home)


@needs_native
def test_step_is_the_solve_then_the_solutions_terms(robot):
    """WarmLbfgs.step (one kernel call) against its parts done separately: the solve, and the
    loss terms of the torch definition at the solution."""
    from ocra_torch.loss.objective import ocra_loss

    model, cfg = robot
    q_true, tg = _stream(model, 12)
    solver = WarmLbfgs(model, cfg.loss)
    def torch_terms(q, target):
        with torch.no_grad():
            t = ocra_loss(model, torch.as_tensor(q), target, cfg.loss)
            ee = float((model.fk(torch.as_tensor(q)).p_root_chain[-1] - target.p_hand_m).norm())
        return float(t.total), float(t.eps_s), float(t.eps_o), float(t.eps_ee), ee

    for k in range(2, 12):
        q0 = q_true[k - 1]
        q_prev = q_true[k - 2] + 0.01
        s = solver.step(tg[k].packed(), q0, q_prev)
        ref = solver.solve(tg[k], q0)
        np.testing.assert_array_equal(s.q_rad, ref.q_rad)
        assert s.accepted and s.loss == ref.loss
        np.testing.assert_allclose(s.terms, torch_terms(s.q_rad, tg[k]), rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(s.prev_terms, torch_terms(q_prev, tg[k]), rtol=1e-10, atol=1e-13)
        assert solver.step(tg[k].packed(), q0).prev_terms is None


@needs_native
def test_step_keeps_a_non_finite_solution_non_finite(robot):
    """A NaN start makes a NaN solution; the kernel's clip into the limits must not turn it into
    a finite joint value on a limit (fmin/fmax would), and a NaN target is not accepted."""
    model, cfg = robot
    q_true, tg = _stream(model, 2)
    solver = WarmLbfgs(model, cfg.loss)
    q0 = q_true[0].copy()
    q0[1] = np.nan
    s = solver.step(tg[1].packed(), q0)
    assert not s.accepted and np.isnan(s.q_rad[1])
    bad = tg[1].packed().copy()
    bad[3] = np.nan
    assert not solver.step(bad, q_true[0]).accepted
