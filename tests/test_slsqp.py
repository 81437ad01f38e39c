"""SLSQP: reference settings, bounds, sanitisation, acceptance rule, warm starts, the minimize call and its evaluators."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.optimize import Bounds, minimize

from ocra_torch import native
from ocra_torch.targets.human import HumanFrames
from ocra_torch.loss.terms import LossConfig
from ocra_torch.loss.objective import ee_error_m, fk_targets, ocra_loss
from ocra_torch.robots import load_robot
from ocra_torch.solvers.slsqp import SlsqpConfig, SlsqpSolver


@pytest.fixture(scope="module")
def rx200():
    model, cfg = load_robot("rx200")
    return model, cfg, SlsqpSolver(model, cfg.loss)


def test_reference_defaults():
    c = SlsqpConfig()
    assert (c.maxiter_cold, c.maxiter_warm, c.ftol_for("reference"), c.keep_feasible) == (50, 10, 1e-4, True)
    assert c.ftol_for("exact") == 1e-6 and SlsqpConfig(ftol=1e-3).ftol_for("exact") == 1e-3


def test_warm_solve_reduces_loss_and_respects_bounds(rx200):
    model, cfg, solver = rx200
    q_true = model.random_q(20, torch.Generator().manual_seed(3))
    targets = fk_targets(model, q_true)
    for k in range(20):
        q0 = model.clamp(q_true[k] + 0.05).numpy()
        r = solver.solve(targets[k], q0, warm=True)
        f0 = float(ocra_loss(model, torch.from_numpy(q0), targets[k], cfg.loss).total)
        assert r.accepted
        assert r.loss <= f0
        assert np.all(r.q_rad >= model.lower_np - 1e-12) and np.all(r.q_rad <= model.upper_np + 1e-12)
        assert r.nit <= SlsqpConfig().maxiter_warm


def test_cold_solve_gets_the_larger_budget(rx200):
    model, _, solver = rx200
    target = fk_targets(model, model.random_q(1, torch.Generator().manual_seed(4))[0])
    q0 = ((model.lower + model.upper) / 2).numpy()
    cold = solver.solve(target, q0, warm=False)
    warm = solver.solve(target, q0, warm=True)
    assert warm.nit <= 10
    assert cold.nit <= 50
    assert cold.loss <= warm.loss + 1e-12


def test_iteration_limit_is_accepted_by_the_reference_rule(rx200):
    model, _, solver = rx200
    target = fk_targets(model, model.random_q(1, torch.Generator().manual_seed(5))[0])
    r = solver.solve(target, model.home_q().numpy(), maxiter=1)
    assert r.status == 9  # iteration limit
    assert r.accepted
    strict = SlsqpSolver(model, LossConfig(), SlsqpConfig(accept_iteration_limit=False))
    assert not strict.solve(target, model.home_q().numpy(), maxiter=1).accepted


def test_tight_tolerance_reaches_the_exact_solution_from_nearby(rx200):
    model, cfg, _ = rx200
    solver = SlsqpSolver(model, cfg.loss, SlsqpConfig(ftol=1e-14))
    q_true = model.random_q(5, torch.Generator().manual_seed(6))
    targets = fk_targets(model, q_true)
    for k in range(5):
        r = solver.solve(targets[k], model.clamp(q_true[k] + 0.02).numpy(), maxiter=200)
        assert float(ee_error_m(model, torch.from_numpy(r.q_rad), targets[k])) < 1e-4


def test_rejects_batched_target(rx200):
    model, _, solver = rx200
    t = fk_targets(model, model.random_q(2, torch.Generator().manual_seed(7)))
    with pytest.raises(ValueError, match="one frame"):
        solver.solve(t, model.home_q().numpy())


def test_start_outside_bounds_is_clipped(rx200):
    model, _, solver = rx200
    target = fk_targets(model, model.random_q(1, torch.Generator().manual_seed(8))[0])
    q0 = model.upper_np + 1.0
    r = solver.solve(target, q0)
    assert np.all(r.q_rad <= model.upper_np + 1e-12)
    assert math.isfinite(r.loss)


# --------------------------------------------------------------------------- minimize and the evaluators
# solve() is scipy.optimize.minimize (public API) with the reference's arguments; the loss and
# gradient come from the native kernel or the torch definition (autograd), which must agree.
EVALUATORS = ["native", "torch"]


def _evaluator_or_skip(evaluator):
    if evaluator == "native" and not native.available():
        pytest.skip(f"native kernels unavailable: {native.error()}")


def smooth_path(model, frames, seed=1):
    """``(frames, dof)`` in-limit joint motion at 30 fps: mid-range + a slow sine per joint."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.lower_np), model.lower_np, -math.pi)
    hi = np.where(np.isfinite(model.upper_np), model.upper_np, math.pi)
    amp = np.minimum(0.6 * (hi - lo) / 2, 1.0)
    f_hz, phase = rng.uniform(0.1, 0.3, model.dof), rng.uniform(0, 6, model.dof)
    t_s = np.arange(frames)[:, None] / 30.0
    return torch.tensor((lo + hi) / 2 + amp * np.sin(2 * np.pi * f_hz * t_s + phase), dtype=torch.float64)


def offset_stream(model, frames):
    """FK targets of a smooth path with the human points moved 1 cm at most (never 0: no exact
    match, where the gradient is not defined and rounding could choose the path)."""
    q_true = smooth_path(model, frames)
    t = fk_targets(model, q_true)
    ph = torch.arange(frames, dtype=torch.float64)[:, None] * torch.tensor([0.3, 0.5, 0.7], dtype=torch.float64)
    off = 0.01 * torch.sin(ph + 1.0)
    return q_true, t.with_positions(t.p_shoulder_m + off, t.p_elbow_m - off, t.p_hand_m + off.flip(-1))


@pytest.mark.parametrize("evaluator", EVALUATORS)
def test_gradient_matches_central_differences(evaluator):
    _evaluator_or_skip(evaluator)
    model, cfg = load_robot("panda")
    solver = SlsqpSolver(model, cfg.loss, SlsqpConfig(evaluator=evaluator))
    _, targets = offset_stream(model, 3)
    q = model.random_q(3, torch.Generator().manual_seed(11)).numpy()
    h = 1e-6
    for k in range(3):
        solver.set_target(targets[k])
        _, g = solver.loss_and_grad(q[k])
        fd = [(solver.loss_and_grad(q[k] + h * e)[0] - solver.loss_and_grad(q[k] - h * e)[0]) / (2 * h) for e in np.eye(model.dof)]
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("evaluator", EVALUATORS)
def test_evaluators_match_autograd_of_ocra_loss_and_sanitise(evaluator):
    _evaluator_or_skip(evaluator)
    model, cfg = load_robot("rx200")
    solver = SlsqpSolver(model, cfg.loss, SlsqpConfig(evaluator=evaluator))
    assert solver.evaluator == evaluator
    q = model.random_q(1, torch.Generator().manual_seed(1))[0]
    target = fk_targets(model, model.random_q(1, torch.Generator().manual_seed(2))[0])
    solver.set_target(target)
    f, g = solver.loss_and_grad(q.numpy())
    qq = q.clone().requires_grad_(True)
    ft = ocra_loss(model, qq, target, cfg.loss).total
    (gt,) = torch.autograd.grad(ft, qq)
    assert f == pytest.approx(float(ft.detach()), rel=1e-14)
    np.testing.assert_allclose(g, gt.numpy(), rtol=1e-12, atol=1e-15)
    solver.set_target(HumanFrames.from_arrays([0, 0, 0.1], [0.1, 0, 0.2], [float("nan"), 0, 0.3], [0, 0, 0, 1]))
    f, g = solver.loss_and_grad(model.home_q().numpy())
    assert f == 1e6 and np.all(g == 0)


def test_auto_evaluator_falls_back_to_torch_without_native(monkeypatch):
    model, cfg = load_robot("rx200")
    monkeypatch.setattr(native, "available", lambda: False)
    solver = SlsqpSolver(model, cfg.loss)
    assert solver.evaluator == "torch"
    q_true = model.random_q(3, torch.Generator().manual_seed(12))
    targets = fk_targets(model, q_true)
    for k in range(3):
        r = solver.solve(targets[k], model.clamp(q_true[k] + 0.05).numpy())
        assert r.accepted and r.loss < float(solver.terms(model.clamp(q_true[k] + 0.05).numpy(), targets[k]).total)


@pytest.mark.parametrize("name", ["rx200", "panda"])
def test_solve_is_the_reference_minimize_call(name):
    """Bit for bit what the reference's call (SPEC section 5, parity/reference.py) gives with the
    same loss: minimize(SLSQP, jac=True, Bounds(keep_feasible), maxiter 50 cold / 10 warm,
    ftol 1e-4 on the reference loss), warm-started frame to frame. The stream ends on targets
    reached only beyond the upper limits, so the bounds are active there."""
    model, cfg = load_robot(name)
    lc = replace(cfg.loss, kind="reference")
    solver = SlsqpSolver(model, lc)
    q_true, targets = offset_stream(model, 20)
    q_beyond = torch.where(model.bounded, model.upper + 0.4, q_true[-1])
    frames = [targets[k] for k in range(20)] + [fk_targets(model, q_beyond)] * 3
    lo = np.where(np.isfinite(model.lower_np), model.lower_np, -np.inf)
    hi = np.where(np.isfinite(model.upper_np), model.upper_np, np.inf)
    qa = qb = model.clamp(q_true[0] + 0.1).numpy()
    for k, target in enumerate(frames):
        a = solver.solve(target, qa, warm=k > 0)
        solver.set_target(target)
        b = minimize(solver.loss_and_grad, np.clip(qb, lo, hi), jac=True, method="SLSQP", bounds=Bounds(lo, hi, keep_feasible=True),
                     options={"maxiter": 10 if k > 0 else 50, "ftol": 1e-4})  # fmt: skip
        assert np.array_equal(a.q_rad, b.x) and a.loss == b.fun
        assert (a.status, a.nit, a.nfev, a.message) == (b.status, b.nit, b.nfev, b.message)
        assert a.accepted == (b.success or b.status == 9)
        qa, qb = a.q_rad, b.x
    assert np.any(np.abs(qa - hi) < 1e-9), "the last solutions should sit on an upper limit"


@pytest.mark.parametrize("kind", ["exact", "reference"])
def test_native_evaluator_matches_torch_evaluator_along_a_stream(kind):
    """Same solutions as the autograd evaluator, to rounding."""
    _evaluator_or_skip("native")
    model, cfg = load_robot("rx200")
    lc = replace(cfg.loss, kind=kind)
    q_true, targets = offset_stream(model, 15)
    fast = SlsqpSolver(model, lc, SlsqpConfig(evaluator="native"))
    ref = SlsqpSolver(model, lc, SlsqpConfig(evaluator="torch"))
    qa = qb = q_true[0].numpy().copy()
    for k in range(15):
        a = fast.solve(targets[k], qa, warm=k > 0)
        b = ref.solve(targets[k], qb, warm=k > 0)
        assert np.abs(a.q_rad - b.q_rad).max() < 1e-9
        assert a.loss == pytest.approx(b.loss, rel=1e-9, abs=1e-15)
        assert (a.status, a.nit) == (b.status, b.nit)
        qa, qb = a.q_rad, b.q_rad


def test_config_rejects_unknown_evaluator():
    with pytest.raises(ValueError, match="evaluator"):
        SlsqpConfig(evaluator="scalar")
