"""The fused FK + loss + analytic gradient (ocra_torch.fused, loss_grad, scalar_loss, soa) against
autograd of the plain composition (``ocra_loss_autograd``) and central finite differences.

Four implementations of one function: the autograd composition (the definition), the fused
batched tensors (``ocra_loss`` now), plain Python floats for one frame (SLSQP) and the
structure-of-arrays form (compiled solvers; run eagerly here). Values must agree to rounding,
gradients to 1e-12 relative where the loss is differentiable.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocra_torch.fused import flat_targets, loss_and_grad
from ocra_torch.human import HumanFrames
from ocra_torch.objective import fk_targets, ocra_loss, ocra_loss_autograd
from ocra_torch.robots import load_robot
from ocra_torch.scalar_loss import ScalarObjective
from ocra_torch.soa import SoaObjective

KINDS = ("exact", "reference")
SETUPS = [("rx200", None), ("rx200", "reference"), ("panda", None), ("so101", None)]


def _setup(name, chain):
    return load_robot(name, chain=chain)


def generic(model, n, seed, offset=0.03):
    """Random configurations and FK targets of other random configurations, offset."""
    g = torch.Generator().manual_seed(seed)
    q = model.random_q(n, g)
    t = fk_targets(model, model.random_q(n, g))
    off = lambda: offset * (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5)  # noqa: E731
    return q, t.with_positions(t.p_shoulder_m + off(), t.p_elbow_m + off(), t.p_hand_m + off())


def edge_cases(model, seed):
    """Exact matches, identity orientation, zero-length human segments, joints on limits."""
    g = torch.Generator().manual_seed(seed)
    q = model.random_q(6, g)
    exact = fk_targets(model, q)
    q2, t2 = generic(model, 6, seed + 1)
    ident = t2.with_positions(t2.p_shoulder_m, t2.p_elbow_m, t2.p_hand_m)
    ident = HumanFrames(ident.p_shoulder_m, ident.p_elbow_m, ident.p_hand_m, fk_targets(model, q2).quat_hand_xyzw)
    zero_upper = t2.with_positions(t2.p_elbow_m, t2.p_elbow_m, t2.p_hand_m)
    lim = torch.where(torch.rand(6, model.dof, generator=g, dtype=torch.float64) < 0.5, model.lower, model.upper)
    lim = torch.where(model.bounded, lim, q2)
    return [("exact_match", q, exact), ("identity_orientation", q2, ident), ("zero_upper_arm", q2, zero_upper), ("limits", lim, t2)]


def autograd_reference(model, q, t, lc):
    qq = q.clone().requires_grad_(True)
    terms = ocra_loss_autograd(model, qq, t, lc)
    (g,) = torch.autograd.grad(terms.total.sum(), qq)
    return terms, g


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", SETUPS)
def test_fused_values_and_gradient_match_autograd(name, chain, kind):
    model, cfg = _setup(name, chain)
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 64, 1)
    ref_terms, ref_g = autograd_reference(model, q, t, lc)
    terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([64]), 64), lc)
    for a, b in zip(terms, ref_terms):
        torch.testing.assert_close(a, b.detach(), atol=1e-15, rtol=1e-14)
    torch.testing.assert_close(g, ref_g, atol=1e-13, rtol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", [("rx200", None), ("panda", None)])
def test_fused_gradient_matches_finite_differences(name, chain, kind):
    model, cfg = _setup(name, chain)
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 16, 2)
    tg = flat_targets(t, torch.Size([16]), 16)
    _, g = loss_and_grad(model, q, tg, lc)
    h = 1e-6
    for j in range(model.dof):
        e = torch.zeros(model.dof, dtype=torch.float64)
        e[j] = h
        fd = (loss_and_grad(model, q + e, tg, lc)[0].total - loss_and_grad(model, q - e, tg, lc)[0].total) / (2 * h)
        torch.testing.assert_close(g[:, j], fd, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_ocra_loss_term_gradients_through_the_autograd_function(kind):
    model, cfg = load_robot("panda")
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 12, 3)
    for k in range(4):  # total, eps_s, eps_o, eps_ee
        qa = q.clone().requires_grad_(True)
        (ga,) = torch.autograd.grad(ocra_loss_autograd(model, qa, t, lc)[k].sum(), qa)
        qb = q.clone().requires_grad_(True)
        (gb,) = torch.autograd.grad(ocra_loss(model, qb, t, lc)[k].sum(), qb)
        torch.testing.assert_close(gb, ga, atol=1e-13, rtol=1e-12)


def test_ocra_loss_broadcasts_and_falls_back_to_autograd_for_target_gradients():
    model, cfg = load_robot("rx200")
    q, t = generic(model, 4, 4)
    qk = q[:, None, :].expand(4, 3, model.dof)  # (B, K, dof) against (B, 1) targets
    terms = ocra_loss(model, qk, t.unsqueeze(1), cfg.loss)
    assert terms.total.shape == (4, 3)
    torch.testing.assert_close(terms.total[:, 1], ocra_loss(model, q, t, cfg.loss).total)
    h = t.p_hand_m.clone().requires_grad_(True)
    f = ocra_loss(model, q, t.with_positions(t.p_shoulder_m, t.p_elbow_m, h), cfg.loss).total.sum()
    (gh,) = torch.autograd.grad(f, h)
    assert torch.isfinite(gh).all() and gh.abs().sum() > 0


@pytest.mark.parametrize("kind", KINDS)
def test_edge_cases_finite_and_equal_to_autograd(kind):
    model, cfg = load_robot("rx200")
    lc = replace(cfg.loss, kind=kind)
    for label, q, t in edge_cases(model, 5):
        n = q.shape[0]
        ref_terms, ref_g = autograd_reference(model, q, t, lc)
        terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([n]), n), lc)
        torch.testing.assert_close(terms.total, ref_terms.total.detach(), atol=1e-15, rtol=1e-13, msg=label)
        assert torch.isfinite(g).all(), label
        if label in ("identity_orientation", "limits"):  # differentiable there
            torch.testing.assert_close(g, ref_g, atol=1e-12, rtol=1e-10, msg=label)


# --------------------------------------------------------------------------- one frame, Python floats
def _scalar_eval(model, lc, q, t):
    so = ScalarObjective(model, lc)
    fs, gs = [], []
    for k in range(q.shape[0]):
        tk = t[k]
        so.set_target(tk.p_shoulder_m.tolist(), tk.p_elbow_m.tolist(), tk.p_hand_m.tolist(), tk.quat_hand_xyzw.tolist())
        f, g = so.loss_and_grad(q[k].numpy())
        fs.append(f)
        gs.append(g)
    return torch.tensor(fs, dtype=torch.float64), torch.from_numpy(np.stack(gs))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", SETUPS)
def test_scalar_objective_matches_fused(name, chain, kind):
    model, cfg = _setup(name, chain)
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 24, 7)
    terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([24]), 24), lc)
    f_s, g_s = _scalar_eval(model, lc, q, t)
    torch.testing.assert_close(f_s, terms.total, atol=1e-15, rtol=1e-13)
    torch.testing.assert_close(g_s, g, atol=1e-13, rtol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_scalar_objective_edge_cases_and_nan(kind):
    model, cfg = load_robot("panda")
    lc = replace(cfg.loss, kind=kind)
    for label, q, t in edge_cases(model, 8):
        n = q.shape[0]
        terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([n]), n), lc)
        f_s, g_s = _scalar_eval(model, lc, q, t)
        torch.testing.assert_close(f_s, terms.total, atol=1e-15, rtol=1e-13, msg=label)
        assert torch.isfinite(g_s).all(), label
        if label in ("identity_orientation", "limits"):
            torch.testing.assert_close(g_s, g, atol=1e-12, rtol=1e-10, msg=label)
    so = ScalarObjective(model, lc)
    so.set_target([0, 0, 0.3], [0.1, 0, 0.5], [math.nan, 0, 0.6], [0, 0, 0, 1])
    f, g = so.loss_and_grad(model.home_q_np())
    assert math.isnan(f) and np.isnan(g).all()


def test_scalar_objective_general_arm_with_mimic_and_prismatic(tmp_path):
    from test_kinematics import GENERAL_ARM, GENERAL_CHAIN

    from ocra_torch.loss import LossConfig
    from ocra_torch.robot import RobotModel

    path = tmp_path / "general.urdf"
    path.write_text(GENERAL_ARM)
    model = RobotModel(path, "tip", chain_links=GENERAL_CHAIN, shoulder_link="l1", elbow_link="l3")
    for kind in KINDS:
        lc = LossConfig(kind=kind)
        q, t = generic(model, 16, 9)
        ref_terms, ref_g = autograd_reference(model, q, t, lc)
        f_s, g_s = _scalar_eval(model, lc, q, t)
        torch.testing.assert_close(f_s, ref_terms.total.detach(), atol=1e-15, rtol=1e-13)
        torch.testing.assert_close(g_s, ref_g, atol=1e-13, rtol=1e-12)
        cols = [c for a in flat_targets(t, torch.Size([16]), 16) for c in a.T]
        f_o, g_o = SoaObjective(model, lc).loss_and_grad(list(q.T), cols)
        torch.testing.assert_close(f_o, ref_terms.total.detach(), atol=1e-15, rtol=1e-13)
        torch.testing.assert_close(torch.stack(g_o, -1), ref_g, atol=1e-13, rtol=1e-12)


# --------------------------------------------------------------------------- structure of arrays
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", SETUPS)
def test_soa_objective_matches_fused(name, chain, kind):
    model, cfg = _setup(name, chain)
    lc = replace(cfg.loss, kind=kind)
    cases = [("generic", *generic(model, 32, 10))] + edge_cases(model, 11)
    so = SoaObjective(model, lc)
    for label, q, t in cases:
        n = q.shape[0]
        tg = flat_targets(t, torch.Size([n]), n)
        terms, g = loss_and_grad(model, q, tg, lc)
        f_o, g_o = so.loss_and_grad(list(q.T), [c for a in tg for c in a.T])
        torch.testing.assert_close(f_o, terms.total, atol=1e-15, rtol=1e-13, msg=label)
        g_o = torch.stack(g_o, -1)
        assert torch.isfinite(g_o).all(), label
        if label in ("generic", "identity_orientation", "limits"):
            torch.testing.assert_close(g_o, g, atol=1e-13, rtol=1e-11, msg=label)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
@pytest.mark.parametrize("kind", KINDS)
def test_fused_and_soa_on_cuda_match_cpu(kind):
    model, cfg = load_robot("panda")
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 64, 12)
    tg = flat_targets(t, torch.Size([64]), 64)
    terms, g = loss_and_grad(model, q, tg, lc)
    mg = model.to(device="cuda")
    tg_c = tuple(a.cuda() for a in tg)
    terms_c, g_c = loss_and_grad(mg, q.cuda(), tg_c, lc)
    torch.testing.assert_close(terms_c.total.cpu(), terms.total, atol=1e-14, rtol=1e-12)
    torch.testing.assert_close(g_c.cpu(), g, atol=1e-13, rtol=1e-11)
    f_o, g_o = SoaObjective(mg, lc).loss_and_grad(list(q.cuda().T), [c for a in tg_c for c in a.T])
    torch.testing.assert_close(f_o.cpu(), terms.total, atol=1e-14, rtol=1e-12)
