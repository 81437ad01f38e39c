"""Live multi-hypothesis search: a stream that starts in a worse IK branch moves to the best one,
safely (every command step within the velocity limit), and reports it."""

import math

import numpy as np
import pytest
import torch

from ocra_torch.bench import smooth_stream
from ocra_torch.loss.objective import fk_targets, ocra_loss
from ocra_torch.retargeter import Retargeter, RetargeterConfig
from ocra_torch.robots import load_robot
from ocra_torch import native
from ocra_torch.solvers.hypotheses import HypothesisConfig, HypothesisSearch, search_runs
from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart

FPS = 30.0


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200")


@pytest.fixture(scope="module")
def stuck(rx200):
    """A reachable stream (the robot's own FK: loss 0 at the true joints) and a start from
    which a one-start solve of its first frame ends in a worse branch (found, not assumed)."""
    model, cfg = rx200
    q_true = smooth_stream(model, 60, FPS)
    # then 3 s still at the last pose: time for the rate-limited command to arrive
    q_true = q_true[torch.cat([torch.arange(60), torch.full((90,), 59)])]
    targets = fk_targets(model, q_true)
    gen = torch.Generator().manual_seed(3)
    one = LbfgsConfig(num_starts=1, max_iter=300, restart_every=0)
    for q0 in model.random_q(64, gen):
        r = lbfgs_multistart(model, targets[0], cfg.loss, one, warm=q0[None])
        if float(r.terms.total[0]) > 1e-2:
            return targets, q0.numpy()
    pytest.fail("no start of 64 ends in a worse branch of the first frame")


def _stream(model, loss, targets, q0, hypotheses):
    cfg = RetargeterConfig(multistart=LbfgsConfig(num_starts=1, max_iter=300, restart_every=0), hypotheses=hypotheses,
                           filter=None)  # exact targets: the robot's own FK
    rt = Retargeter(model, loss, cfg, q_initial_rad=q0)
    return rt, [rt.solve(targets[k], k / FPS) for k in range(len(targets))]


def test_without_the_search_the_stream_stays_in_the_worse_branch(rx200, stuck):
    model, cfg = rx200
    targets, q0 = stuck
    rt, res = _stream(model, cfg.loss, targets, q0, None)
    assert all(r.ok for r in res)
    assert min(r.loss for r in res) > 1e-3  # never finds the exact match
    assert rt.switches == 0 and not any(r.switched for r in res)
    assert all(math.isnan(r.alt_loss) for r in res)


def test_the_search_moves_the_stream_to_the_exact_branch_within_the_velocity_limit(rx200, stuck):
    model, cfg = rx200
    targets, q0 = stuck
    rt, res = _stream(model, cfg.loss, targets, q0, HypothesisConfig(backend="native" if native.available() else "torch"))
    assert all(r.ok for r in res)
    first = next(k for k, r in enumerate(res) if r.switched)
    # it waited at least as long as the move takes at the URDF velocities (hold_per_travel 1)
    d = np.abs(res[first].q_solution_rad - res[first - 1].q_solution_rad)
    assert first / FPS >= float(np.max(d / model.velocity_np)) - 2 / FPS
    assert first <= 90  # and moved while the stream still moves
    assert rt.switches >= 1 and rt.switches == sum(r.switched for r in res)
    # the solution is exact (the targets are the robot's own FK) from the switch on ...
    sol_loss = [float(ocra_loss(model, torch.from_numpy(r.q_solution_rad), targets[k], cfg.loss).total)
                for k, r in enumerate(res)]  # fmt: skip
    assert max(sol_loss[first:]) < 1e-6
    # ... and the command gets there without a jump: every step within dt * the URDF velocity
    q = np.array([r.q_rad for r in res])
    step = np.abs(np.diff(q, axis=0))
    assert np.all(step <= model.velocity_np / FPS * (1 + 1e-9) + 1e-12)
    assert res[first].rate_limited  # the branch is far: the command travels over several frames
    assert np.all(q >= model.lower_np - 1e-12) and np.all(q <= model.upper_np + 1e-12)
    assert res[-1].loss < 1e-6  # the command has arrived
    # the alternative reported is a real solution's loss, never better than the exact one's
    assert all(r.alt_loss >= -1e-12 for r in res[1:])


def test_hypotheses_are_deterministic_and_reset_with_the_stream(rx200, stuck):
    model, cfg = rx200
    targets, q0 = stuck
    hyp = HypothesisConfig(backend="native" if native.available() else "torch")
    _, a = _stream(model, cfg.loss, targets[:20], q0, hyp)
    rt, b = _stream(model, cfg.loss, targets[:20], q0, hyp)
    assert all(np.array_equal(x.q_rad, y.q_rad) for x, y in zip(a, b))
    rt.reset()
    assert rt.switches == 0


def test_the_torch_search_finds_the_branch_too(rx200, stuck):
    model, cfg = rx200
    targets, q0 = stuck
    rt, res = _stream(model, cfg.loss, targets[:12], q0, HypothesisConfig(backend="torch", hold_per_travel=0.0))
    first = next(k for k, r in enumerate(res) if r.switched)
    assert first <= 10
    assert float(ocra_loss(model, torch.from_numpy(res[-1].q_solution_rad), targets[11], cfg.loss).total) < 1e-6


def test_auto_backend_runs_only_with_the_native_kernel():
    assert search_runs(HypothesisConfig()) == native.available()
    assert search_runs(HypothesisConfig(backend="torch")) and not search_runs(None)


def test_search_unit_switch_rule(rx200, stuck):
    model, cfg = rx200
    targets, _ = stuck
    tgt = targets[0].packed()
    q_home = model.home_q_np()
    backend = "torch" if not native.available() else "auto"
    # far moves wait for the time they take: with a huge factor, no switch within 5 frames
    patient = HypothesisSearch(model, cfg.loss, HypothesisConfig(num_hypotheses=4, hold_per_travel=1e6, backend=backend))
    assert not any(patient.update(targets[0], tgt, q_home, math.inf).switch for _ in range(5))
    hs = HypothesisSearch(model, cfg.loss, HypothesisConfig(num_hypotheses=4, hold_frames=2, hold_per_travel=0.0, backend=backend))
    # a warm solution with an infinite loss: any finite hypothesis is better, but only after hold_frames
    u1 = hs.update(targets[0], tgt, q_home, math.inf)
    assert not u1.switch and u1.q_rad is not None and math.isfinite(u1.loss)
    u2 = hs.update(targets[0], tgt, q_home, math.inf)
    assert u2.switch and hs.switches == 1
    # a warm solution that is already the best: never a switch
    hs.reset()
    for _ in range(5):
        u = hs.update(targets[0], tgt, q_home, -1.0)
        assert not u.switch
    assert hs.q_rad.shape == (4, model.dof)
    assert np.all(hs.q_rad >= model.lower_np) and np.all(hs.q_rad <= model.upper_np)


@pytest.mark.parametrize("bad", [dict(num_hypotheses=0), dict(max_iter=0), dict(hold_frames=0), dict(explore_frames=0),
                                 dict(margin_abs=-1.0), dict(same_branch_rad=0.0), dict(backend="gpu"),
                                 dict(hold_per_travel=-1.0)])  # fmt: skip
def test_config_errors_name_the_field(bad):
    with pytest.raises(ValueError, match="HypothesisConfig"):
        HypothesisConfig(**bad)
