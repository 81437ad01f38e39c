"""SLSQP: reference settings, bounds, sanitisation, acceptance rule, warm starts."""

import math

import numpy as np
import pytest
import torch

from ocra_torch.human import HumanFrames
from ocra_torch.loss import LossConfig
from ocra_torch.objective import ee_error_m, fk_targets, ocra_loss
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


def test_loss_and_grad_match_torch(rx200):
    model, cfg, solver = rx200
    q = model.random_q(1, torch.Generator().manual_seed(1))[0]
    target = fk_targets(model, model.random_q(1, torch.Generator().manual_seed(2))[0])
    solver.set_target(target)
    f, g = solver.loss_and_grad(q.numpy())
    qq = q.clone().requires_grad_(True)
    ft = ocra_loss(model, qq, target, cfg.loss).total
    (gt,) = torch.autograd.grad(ft, qq)
    assert f == pytest.approx(float(ft.detach()), rel=1e-14)
    np.testing.assert_allclose(g, gt.numpy(), rtol=1e-12, atol=1e-15)


def test_nonfinite_loss_is_sanitised_as_the_reference(rx200):
    model, _, solver = rx200
    nan_target = HumanFrames.from_arrays([0, 0, 0.1], [0.1, 0, 0.2], [float("nan"), 0, 0.3], [0, 0, 0, 1])
    solver.set_target(nan_target)
    f, g = solver.loss_and_grad(model.home_q().numpy())
    assert f == 1e6
    assert np.all(np.isfinite(g)) and np.all(g == 0)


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


# --------------------------------------------------------------------------- the fast path
# SLSQP now evaluates the loss with the native kernels (C) or ocra_torch.scalar_loss (plain
# Python floats) and runs SciPy's SLSQP kernel through solvers.slsqp_driver; each must
# reproduce the former path.
from ocra_torch.bench import smooth_stream  # noqa: E402
from ocra_torch import native  # noqa: E402
from ocra_torch.solvers.slsqp_driver import lean_driver_available, slsqp_bounded  # noqa: E402


@pytest.mark.skipif(not lean_driver_available(), reason="this SciPy has no SLSQP kernel entry point; minimize is used")
@pytest.mark.parametrize("name", ["rx200", "panda"])
def test_lean_driver_reproduces_minimize_bit_for_bit(name):
    model, cfg = load_robot(name)
    q_true = smooth_stream(model, 40, 30.0)
    targets = fk_targets(model, q_true)
    lean = SlsqpSolver(model, cfg.loss)
    slow = SlsqpSolver(model, cfg.loss, SlsqpConfig(driver="minimize"))
    qa = qb = q_true[0].numpy().copy()
    for k in range(40):
        a = lean.solve(targets[k], qa, warm=k > 0)
        b = slow.solve(targets[k], qb, warm=k > 0)
        assert np.array_equal(a.q_rad, b.q_rad) and a.loss == b.loss
        assert (a.status, a.nit, a.nfev, a.accepted, a.message) == (b.status, b.nit, b.nfev, b.accepted, b.message)
        qa, qb = a.q_rad, b.q_rad


def test_lean_driver_on_a_quadratic_with_bounds():
    c = np.array([0.3, -2.0, 5.0])

    def fg(x):
        return float(((x - c) ** 2).sum()), 2 * (x - c)

    lo, hi = np.array([-1.0, -1.0, -np.inf]), np.array([1.0, 1.0, np.inf])
    r = slsqp_bounded(fg, np.zeros(3), lo, hi, maxiter=50, ftol=1e-12)
    np.testing.assert_allclose(r.x, [0.3, -1.0, 5.0], atol=1e-8)
    assert r.success and r.nfev >= 1
    m = slsqp_bounded(fg, np.zeros(3), lo, hi, maxiter=50, ftol=1e-12, lean=False)
    np.testing.assert_allclose(m.x, r.x, atol=0)


@pytest.mark.parametrize("evaluator", ["scalar", "native"])
@pytest.mark.parametrize("kind", ["exact", "reference"])
def test_fast_evaluators_match_torch_evaluator_along_a_stream(kind, evaluator):
    """Same solutions as the autograd evaluator, to rounding (targets 1 cm off exact matches,
    where the loss is differentiable and rounding is not amplified)."""
    from dataclasses import replace

    model, cfg = load_robot("rx200")
    lc = replace(cfg.loss, kind=kind)
    q_true = smooth_stream(model, 30, 30.0)
    t = fk_targets(model, q_true)
    ph = torch.arange(30, dtype=torch.float64)[:, None] * torch.tensor([0.3, 0.5, 0.7], dtype=torch.float64)
    off = 0.01 * torch.sin(ph + 1.0)  # never 0: no exact match, where the gradient is not defined
    targets = t.with_positions(t.p_shoulder_m + off, t.p_elbow_m - off, t.p_hand_m + off.flip(-1))
    if evaluator == "native" and not native.available():
        pytest.skip(f"native kernels unavailable: {native.error()}")
    fast = SlsqpSolver(model, lc, SlsqpConfig(evaluator=evaluator))
    assert fast.evaluator == evaluator
    ref = SlsqpSolver(model, lc, SlsqpConfig(evaluator="torch", driver="minimize"))
    qa = qb = q_true[0].numpy().copy()
    for k in range(30):
        a = fast.solve(targets[k], qa, warm=k > 0)
        b = ref.solve(targets[k], qb, warm=k > 0)
        assert np.abs(a.q_rad - b.q_rad).max() < 1e-9
        assert a.loss == pytest.approx(b.loss, rel=1e-9, abs=1e-15)
        assert (a.status, a.nit) == (b.status, b.nit)
        qa, qb = a.q_rad, b.q_rad


def test_config_rejects_unknown_evaluator_and_driver():
    with pytest.raises(ValueError, match="evaluator"):
        SlsqpConfig(evaluator="jax")
    with pytest.raises(ValueError, match="driver"):
        SlsqpConfig(driver="fortran")
