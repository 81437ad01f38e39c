"""The torch definition of FK + loss + gradient (``ocra_torch.loss.objective``: ``model.fk`` and
``ocra_terms`` under autograd) against central finite differences, at generic points and at
the edge cases (exact matches, identity orientation, zero-length segments, joints on limits).

This is the truth that the native kernel is tested against (tests/test_kinematics_native.py).
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.loss.objective import fk_targets, flat_targets, loss_and_grad, ocra_loss
from ocra_torch.robots import load_robot

KINDS = ("exact", "reference")
SETUPS = [("rx200", None), ("rx200", "reference"), ("panda", None), ("so101", None)]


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
    ident = HumanFrames(t2.p_shoulder_m, t2.p_elbow_m, t2.p_hand_m, fk_targets(model, q2).quat_hand_xyzw)
    zero_upper = t2.with_positions(t2.p_elbow_m, t2.p_elbow_m, t2.p_hand_m)
    lim = torch.where(torch.rand(6, model.dof, generator=g, dtype=torch.float64) < 0.5, model.lower, model.upper)
    lim = torch.where(model.bounded, lim, q2)
    return [("exact_match", q, exact), ("identity_orientation", q2, ident), ("zero_upper_arm", q2, zero_upper), ("limits", lim, t2)]


def central_differences(model, q, tg, lc, h=1e-6):
    cols = []
    for j in range(model.dof):
        e = torch.zeros(model.dof, dtype=torch.float64)
        e[j] = h
        cols.append((loss_and_grad(model, q + e, tg, lc)[0].total - loss_and_grad(model, q - e, tg, lc)[0].total) / (2 * h))
    return torch.stack(cols, -1)


def general_model(tmp_path):
    from test_kinematics import GENERAL_ARM, GENERAL_CHAIN

    from ocra_torch.model.robot import RobotModel

    path = tmp_path / "general.urdf"
    path.write_text(GENERAL_ARM)
    return RobotModel(path, "tip", chain_links=GENERAL_CHAIN, shoulder_link="l1", elbow_link="l3")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", SETUPS)
def test_gradient_matches_finite_differences(name, chain, kind):
    model, cfg = load_robot(name, chain=chain)
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 16, 2)
    tg = flat_targets(t, torch.Size([16]), 16)
    terms, g = loss_and_grad(model, q, tg, lc)
    assert terms.total.shape == (16,) and g.shape == (16, model.dof)
    torch.testing.assert_close(g, central_differences(model, q, tg, lc), atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_general_arm_with_mimic_prismatic_and_continuous_joints(kind, tmp_path):
    from ocra_torch.loss.terms import LossConfig

    model = general_model(tmp_path)
    lc = LossConfig(kind=kind)
    q, t = generic(model, 16, 9)
    tg = flat_targets(t, torch.Size([16]), 16)
    _, g = loss_and_grad(model, q, tg, lc)
    torch.testing.assert_close(g, central_differences(model, q, tg, lc), atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_loss_and_grad_equals_ocra_loss_under_autograd(kind):
    model, cfg = load_robot("panda")
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 12, 3)
    terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([12]), 12), lc)
    qa = q.clone().requires_grad_(True)
    ref = ocra_loss(model, qa, t, lc)
    (ga,) = torch.autograd.grad(ref.total.sum(), qa)
    for a, b in zip(terms, ref):
        torch.testing.assert_close(a, b.detach(), atol=0, rtol=0)
        assert not a.requires_grad
    torch.testing.assert_close(g, ga, atol=0, rtol=0)


def test_ocra_loss_broadcasts_and_differentiates_in_the_targets():
    model, cfg = load_robot("rx200")
    q, t = generic(model, 4, 4)
    qk = q[:, None, :].expand(4, 3, model.dof)  # (B, K, dof) against (B, 1) targets
    terms = ocra_loss(model, qk, t.unsqueeze(1), cfg.loss)
    assert terms.total.shape == (4, 3)
    torch.testing.assert_close(terms.total[:, 1], ocra_loss(model, q, t, cfg.loss).total)
    h = t.p_hand_m.clone().requires_grad_(True)
    f = ocra_loss(model, q, t.with_positions(t.p_shoulder_m, t.p_elbow_m, h), cfg.loss).total.sum()
    (gh,) = torch.autograd.grad(f, h)
    hh = 1e-6
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = hh
        fp = ocra_loss(model, q, t.with_positions(t.p_shoulder_m, t.p_elbow_m, t.p_hand_m + e), cfg.loss).total
        fm = ocra_loss(model, q, t.with_positions(t.p_shoulder_m, t.p_elbow_m, t.p_hand_m - e), cfg.loss).total
        torch.testing.assert_close(gh[:, k], (fp - fm) / (2 * hh), atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_edge_cases_give_finite_gradients(kind):
    model, cfg = load_robot("rx200")
    lc = replace(cfg.loss, kind=kind)
    for label, q, t in edge_cases(model, 5):
        n = q.shape[0]
        tg = flat_targets(t, torch.Size([n]), n)
        terms, g = loss_and_grad(model, q, tg, lc)
        assert torch.isfinite(terms.total).all() and torch.isfinite(g).all(), label
        if label == "exact_match" and kind == "exact":
            assert float(terms.total.abs().max()) < 1e-20, label  # the exact loss is 0 at an exact match
        if label in ("identity_orientation", "limits"):  # differentiable there
            torch.testing.assert_close(g, central_differences(model, q, tg, lc), atol=1e-7, rtol=1e-5, msg=label)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
@pytest.mark.parametrize("kind", KINDS)
def test_cuda_matches_cpu(kind):
    model, cfg = load_robot("panda")
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 64, 12)
    tg = flat_targets(t, torch.Size([64]), 64)
    terms, g = loss_and_grad(model, q, tg, lc)
    mg = model.to(device="cuda")
    terms_c, g_c = loss_and_grad(mg, q.cuda(), tuple(a.cuda() for a in tg), lc)
    torch.testing.assert_close(terms_c.total.cpu(), terms.total, atol=1e-14, rtol=1e-12)
    torch.testing.assert_close(g_c.cpu(), g, atol=1e-13, rtol=1e-11)
