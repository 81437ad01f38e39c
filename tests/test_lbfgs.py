"""The torch L-BFGS on known functions, and the batched multi-start L-BFGS: exact solutions of
reachable targets, limits, seeds, determinism."""

import math

import numpy as np
import pytest
import torch

from ocra_torch.loss.terms import LossConfig
from ocra_torch.loss.objective import ee_error_m, fk_targets, ocra_loss
from ocra_torch.robots import builtin_robots, load_robot
from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart, make_starts
from ocra_torch.solvers.lbfgs_step import LbfgsStep
from ocra_torch.solvers.reparam import START_MARGIN, Reparam


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200")


def shifted_rosenbrock(a: torch.Tensor, b: float = 100.0):
    """Row i: (a_i - x)^2 + b (y - x^2)^2 over z = (x, y); its one minimum is (a_i, a_i^2), value 0."""

    def evaluate(z: torch.Tensor):
        x, y = z[:, 0], z[:, 1]
        f = (a - x) ** 2 + b * (y - x * x) ** 2
        g = torch.stack([-2 * (a - x) - 4 * b * x * (y - x * x), 2 * b * (y - x * x)], dim=-1)
        return f, g

    return evaluate


def test_generic_lbfgs_finds_the_minima_of_shifted_rosenbrock_functions():
    a = torch.tensor([1.0, -0.5, 2.0, 0.3], dtype=torch.float64)
    z0 = torch.tensor([[-1.2, 1.0], [1.5, -1.0], [0.0, 0.0], [-2.0, 3.0]], dtype=torch.float64)
    step = LbfgsStep(shifted_rosenbrock(a), LbfgsConfig(history=6, initial_step=0.1))
    st, it = step.run(step.start(z0), max_iter=1000)
    assert it < 1000 and not bool(st.active.any()), "every row should have converged"
    torch.testing.assert_close(st.z, torch.stack([a, a * a], dim=-1), rtol=0, atol=1e-6)
    assert float(st.f.max()) < 1e-12


def test_generic_lbfgs_rows_are_independent_quadratics_with_a_nonzero_minimum():
    """Convex quadratics 0.5 (z - c)' A (z - c) + m, different per row: minimiser c, value m; a
    row's iterates do not depend on the rows solved beside it; a non-finite start stays put."""
    gen = torch.Generator().manual_seed(3)
    N, n = 5, 7
    B = torch.randn(N, n, n, generator=gen, dtype=torch.float64)
    A = B @ B.transpose(1, 2) + 0.1 * torch.eye(n, dtype=torch.float64)  # condition number ~1e3
    c = torch.randn(N, n, generator=gen, dtype=torch.float64)
    m = torch.tensor([0.0, 1.0, -2.5, 1e3, 0.25], dtype=torch.float64)

    def quadratic(rows):
        def evaluate(z):
            d = z - c[rows]
            Ad = (A[rows] @ d[..., None])[..., 0]
            return 0.5 * (d * Ad).sum(-1) + m[rows], Ad

        return evaluate

    cfg = LbfgsConfig(history=8, ftol_rel=1e-15, ftol_abs=0.0, gtol=1e-9)
    z0 = torch.randn(N, n, generator=gen, dtype=torch.float64) * 3
    step = LbfgsStep(quadratic(torch.arange(N)), cfg, f_min=None)
    st, _ = step.run(step.start(z0), max_iter=500)
    # (at f ~ 1e3 a change of z by 1e-6 moves f by less than its rounding: z is known to ~1e-6)
    torch.testing.assert_close(st.z, c, rtol=0, atol=1e-5)
    torch.testing.assert_close(st.f, m, rtol=1e-14, atol=1e-12)

    alone = LbfgsStep(quadratic(torch.tensor([2])), cfg, f_min=None)
    st2, _ = alone.run(alone.start(z0[2:3]), max_iter=500)
    torch.testing.assert_close(st2.z[0], st.z[2], rtol=0, atol=1e-12)

    z_bad = z0.clone()
    z_bad[1] = float("nan")
    st3, _ = step.run(step.start(z_bad), max_iter=50)
    assert not bool(st3.active[1]) and bool(torch.isnan(st3.z[1]).all())
    torch.testing.assert_close(st3.z[0], c[0], rtol=0, atol=1e-4)


def test_generic_lbfgs_restart_replaces_only_the_chosen_rows():
    a = torch.tensor([1.0, 2.0], dtype=torch.float64)
    step = LbfgsStep(shifted_rosenbrock(a), LbfgsConfig())
    st, _ = step.run(step.start(torch.zeros(2, 2, dtype=torch.float64)), max_iter=5)
    z_new = torch.tensor([[5.0, 5.0], [7.0, 7.0]], dtype=torch.float64)
    re = step.restart(st, torch.tensor([False, True]), z_new)
    torch.testing.assert_close(re.z[0], st.z[0])
    torch.testing.assert_close(re.z[1], z_new[1])
    assert float(re.rho[:, 1].abs().max()) == 0 and float(re.alpha[1]) == 1.0
    torch.testing.assert_close(re.f[1], shifted_rosenbrock(a)(z_new)[0][1])


def test_reparam_round_trip_gradient_and_numpy_agree(shared_urdf):
    """q(z(q)) = q inside the limits, continuous joints untouched; the margin moves a q on a
    limit inside it; grad_z is autograd's chain rule; numpy and torch give the same numbers."""
    model, _ = load_robot(urdf=shared_urdf("kinova_gen3"), ee_link="end_effector_link")  # bounded and continuous joints
    rp = Reparam(model)
    q = model.random_q(50, torch.Generator().manual_seed(2))
    torch.testing.assert_close(rp.q(rp.z(q)), q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rp.q(rp.z(q.numpy())), q.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rp.z(q.numpy(), START_MARGIN), rp.z(q, START_MARGIN).numpy(), rtol=1e-15, atol=1e-15)
    on_limit = model.clamp(torch.where(model.bounded, model.upper, torch.full_like(model.upper, 7.0)))
    inside = rp.q(rp.z(on_limit, START_MARGIN))
    b = model.bounded
    assert bool((inside[b] < model.upper[b]).all()) and bool((inside[b] > model.lower[b]).all())
    torch.testing.assert_close(inside[~b], on_limit[~b], rtol=0, atol=0)  # continuous: q = z
    z = rp.z(q).requires_grad_(True)
    w = torch.randn(model.dof, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    (g_z,) = torch.autograd.grad((rp.q(z) * w).sum(), z)
    torch.testing.assert_close(rp.grad_z(w.expand_as(q), z.detach()), g_z, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("name", sorted(builtin_robots()))
def test_acceptance_reachable_targets_solved_to_1mm(name):
    """Issue acceptance: FK targets of random in-limit configurations, K=16, >= 99% below 1 mm."""
    model, cfg = load_robot(name)
    q_true = model.random_q(200, torch.Generator().manual_seed(7))
    targets = fk_targets(model, q_true)
    res = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=16))
    err = ee_error_m(model, res.q_rad, targets)
    frac = float((err < 1e-3).double().mean())
    assert frac >= 0.99, f"{name}: only {frac:.3f} of frames below 1 mm"
    assert bool(((res.q_rad >= model.lower) & (res.q_rad <= model.upper)).all())


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_every_start_stays_within_limits(rx200, backend):
    model, cfg = rx200
    # Targets far outside the workspace push the joints onto their limits.
    targets = fk_targets(model, model.random_q(16, torch.Generator().manual_seed(3)))
    far = targets.with_positions(targets.p_shoulder_m, targets.p_elbow_m * 4, targets.p_hand_m * 6)
    res = lbfgs_multistart(model, far, cfg.loss, LbfgsConfig(num_starts=8, max_iter=60, backend=backend), return_all=True)
    q = res.q_all
    assert q.shape == (16, 8, model.dof)
    assert bool(((q >= model.lower) & (q <= model.upper)).all())
    at_limit = (q - model.lower).abs().lt(1e-6) | (q - model.upper).abs().lt(1e-6)
    assert bool(at_limit.any()), "unreachable targets should drive some joints onto a limit"
    assert torch.isfinite(res.terms.total).all()


def test_deterministic_under_seed_and_seed_matters(rx200):
    model, cfg = rx200
    targets = fk_targets(model, model.random_q(6, torch.Generator().manual_seed(5)))
    lc = LbfgsConfig(num_starts=4, max_iter=5, restart_every=0, seed=123)
    a = lbfgs_multistart(model, targets, cfg.loss, lc, return_all=True)
    b = lbfgs_multistart(model, targets, cfg.loss, lc, return_all=True)
    c = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=4, max_iter=5, restart_every=0, seed=124), return_all=True)
    assert torch.equal(a.q_all, b.q_all)
    assert not torch.equal(a.q_all, c.q_all)


def test_best_start_is_the_minimum_of_all_starts(rx200):
    model, cfg = rx200
    targets = fk_targets(model, model.random_q(10, torch.Generator().manual_seed(8)))
    res = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=6, max_iter=20), return_all=True)
    assert torch.equal(res.loss_all.argmin(1), res.best_start)
    picked = res.q_all[torch.arange(10), res.best_start]
    assert torch.equal(picked, res.q_rad)
    recomputed = ocra_loss(model, res.q_rad, targets, cfg.loss).total
    torch.testing.assert_close(recomputed, res.terms.total)


def test_warm_start_at_the_truth_stays_there(rx200):
    model, cfg = rx200
    q_true = model.random_q(5, torch.Generator().manual_seed(9))
    targets = fk_targets(model, q_true)
    res = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=1, max_iter=10, restart_every=0), warm=q_true)
    assert float(ee_error_m(model, res.q_rad, targets).max()) < 1e-9


def test_warm_start_near_the_truth_converges(rx200):
    model, cfg = rx200
    q_true = model.random_q(20, torch.Generator().manual_seed(10))
    targets = fk_targets(model, q_true)
    q0 = model.clamp(q_true + 0.03)
    res = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=1, max_iter=60, restart_every=0), warm=q0)
    assert float(ee_error_m(model, res.q_rad, targets).median()) < 1e-5


def test_user_seeds_are_used(rx200):
    model, cfg = rx200
    q_true = model.random_q(3, torch.Generator().manual_seed(12))
    targets = fk_targets(model, q_true)
    starts = make_starts(model, 3, 5, seeds=q_true[:, None, :])
    assert starts.shape == (3, 5, model.dof)
    torch.testing.assert_close(starts[:, 0], q_true)
    res = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=2, max_iter=1, restart_every=0), seeds=q_true[:, None, :])
    assert float(ee_error_m(model, res.q_rad, targets).max()) < 1e-9


def test_starts_order_warm_then_seeds_then_random(rx200):
    model, _ = rx200
    warm = model.home_q().expand(2, -1)
    seeds = model.random_q(3, torch.Generator().manual_seed(1))
    s = make_starts(model, 2, 8, warm=warm, seeds=seeds, generator=torch.Generator().manual_seed(2))
    assert s.shape == (2, 8, model.dof)
    torch.testing.assert_close(s[:, 0], warm)
    torch.testing.assert_close(s[:, 1:4], seeds.expand(2, -1, -1))
    assert bool(((s >= model.lower) & (s <= model.upper)).all())
    with pytest.raises(ValueError, match="warm must be"):
        make_starts(model, 2, 4, warm=torch.zeros(3, model.dof, dtype=model.dtype))


def test_continuous_joints_unbounded_and_solved(shared_urdf):
    model, _ = load_robot(urdf=shared_urdf("kinova_gen3"), ee_link="end_effector_link")
    assert not bool(model.bounded.all())
    q_true = model.random_q(30, torch.Generator().manual_seed(13))
    targets = fk_targets(model, q_true)
    res = lbfgs_multistart(model, targets, LossConfig(), LbfgsConfig(num_starts=16))
    assert float((ee_error_m(model, res.q_rad, targets) < 1e-3).double().mean()) >= 0.9


def test_float32_solves(rx200):
    model, cfg = rx200
    m32 = model.to(torch.float32)
    targets = fk_targets(model, model.random_q(20, torch.Generator().manual_seed(14))).to(torch.float32)
    res = lbfgs_multistart(m32, targets, cfg.loss, LbfgsConfig(num_starts=16))
    assert res.q_rad.dtype == torch.float32
    err = ee_error_m(m32, res.q_rad, targets)
    assert float((err < 1e-3).double().mean()) >= 0.9


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_matches_cpu(rx200):
    model, cfg = rx200
    targets = fk_targets(model, model.random_q(8, torch.Generator().manual_seed(15)))
    lc = LbfgsConfig(num_starts=4, max_iter=20, restart_every=0, check_every=0)
    cpu = lbfgs_multistart(model, targets, cfg.loss, lc)
    gpu = lbfgs_multistart(model.to(device="cuda"), targets.to(device="cuda"), cfg.loss, lc)
    torch.testing.assert_close(gpu.terms.total.cpu(), cpu.terms.total, rtol=1e-6, atol=1e-9)


def test_rejects_bad_target_shape(rx200):
    model, cfg = rx200
    t = fk_targets(model, model.random_q(4, torch.Generator().manual_seed(1)).reshape(2, 2, -1))
    with pytest.raises(ValueError, match="batch shape"):
        lbfgs_multistart(model, t, cfg.loss)


def test_single_frame_target_is_accepted(rx200):
    model, cfg = rx200
    q = model.random_q(1, torch.Generator().manual_seed(16))[0]
    res = lbfgs_multistart(model, fk_targets(model, q), cfg.loss, LbfgsConfig(num_starts=16))
    assert res.q_rad.shape == (1, model.dof)
    assert math.isfinite(float(res.terms.total[0]))
