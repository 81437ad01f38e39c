"""Branch selection, velocity enforcement and retiming on hand-made candidate sets."""

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.loss.terms import LossConfig
from ocra_torch.loss.objective import fk_targets, ocra_loss
from ocra_torch.offline.sequence import (
    SequenceConfig,
    enforce_velocity,
    frame_losses,
    joint_steps,
    refine_path,
    retime,
    select_path,
    speed_penalty,
    unwrap_path,
    velocity_violations,
)

V = np.array([1.0, 2.0])
BOUNDED = np.array([False, False])


def two_branches(T=50, dt=0.1):
    """Branch A moves slowly; branch B is a copy offset by 3 rad on joint 0.

    Per frame, B scores slightly better on odd frames and A on even frames: the
    per-frame best alternates between branches (a 3 rad jump every step)."""
    t = np.arange(T) * dt
    a = np.stack([0.2 * np.sin(t), 0.1 * t], axis=1)
    b = a + np.array([3.0, 0.0])
    cand = np.stack([a, b], axis=1)  # (T, 2, 2)
    loss = np.where(np.arange(T)[:, None] % 2 == 0, [[0.010, 0.011]], [[0.011, 0.010]])
    return t, cand, loss


def test_select_path_stays_on_one_branch():
    t, cand, loss = two_branches()
    greedy = loss.argmin(1)
    assert len(set(greedy)) == 2  # the per-frame best jumps
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert len(set(pick)) == 1
    path = cand[np.arange(len(t)), pick]
    assert not velocity_violations(path, t, V, BOUNDED).any()
    assert velocity_violations(cand[np.arange(len(t)), greedy], t, V, BOUNDED).all()


def test_select_path_takes_a_clearly_better_branch_when_it_can_reach_it():
    t, cand, loss = two_branches()
    loss = loss.copy()
    loss[:, 1] = 0.0  # B is far better everywhere: start there and stay
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert (pick == 1).all()
    # ... unless the previous chunk ended on A: then a 3 rad jump costs more than the gain
    pick = select_path(cand, loss * 0 + np.array([0.0, 1e-4]), t, V, BOUNDED, SequenceConfig(), q_prev=cand[0, 0], t_prev=-0.1)
    assert (pick == 0).all()


def test_select_path_skips_gaps():
    t, cand, loss = two_branches()
    loss = loss.copy()
    loss[10:13] = np.nan
    pick = select_path(cand, loss, t, V, BOUNDED, SequenceConfig())
    assert (pick[10:13] == -1).all() and (pick[:10] >= 0).all() and (pick[13:] >= 0).all()
    assert len(set(pick[pick >= 0])) == 1


def test_continuous_joints_wrap_and_unwrap():
    cont = np.array([True, False])
    q = np.array([[3.1, 0.0], [-3.1, 0.0], [-2.9, 0.0]])  # crosses +-pi by small steps
    d = joint_steps(q, cont)
    assert np.allclose(d[:, 0], [2 * np.pi - 6.2, 0.2])
    u = unwrap_path(q, cont)
    assert np.allclose(np.diff(u[:, 0]), [2 * np.pi - 6.2, 0.2])
    assert np.allclose(np.sin(u[:, 0]), np.sin(q[:, 0]))
    assert not velocity_violations(q, np.arange(3) * 0.1, np.array([3.0, 3.0]), cont).any()
    assert velocity_violations(q, np.arange(3) * 0.1, np.array([3.0, 3.0]), ~cont).any()


def test_enforce_velocity_clips_every_step_and_keeps_limits():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.02, 0.05, 200))
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 0.5])
    q = rng.uniform(lo, hi, (200, 2))
    q[50] = np.nan
    out, changed = enforce_velocity(q, t, V, lo, hi)
    assert changed > 100
    assert not velocity_violations(out, t, V, BOUNDED).any()
    ok = np.isfinite(out).all(1)
    assert np.isnan(out[50]).all() and ok.sum() == 199
    assert (out[ok] >= lo).all() and (out[ok] <= hi).all()
    # a path that already satisfies the limits is not touched
    slow = np.linspace([0, 0], [0.1, 0.1], 200)
    same, n = enforce_velocity(slow, t, V, lo, hi)
    assert n == 0 and np.array_equal(same, slow)


def test_retime_stretches_only_fast_steps():
    t = np.arange(5) * 0.1
    q = np.array([[0.0, 0.0], [0.05, 0.0], [0.55, 0.0], [0.6, 1.0], [0.6, 1.0]])
    t_out = retime(q, t, V, BOUNDED)
    assert np.allclose(np.diff(t_out), [0.1, 0.5, 0.5, 0.1])
    assert not velocity_violations(q, t_out, V, BOUNDED).any()


def test_refine_path_smooths_within_limits(rx200):
    """A reachable stream with noise injected into one frame: refinement pulls it back."""
    m = rx200
    T = 40
    t = np.arange(T) / 30.0
    q_true = torch.as_tensor(m.home_q_np() + 0.3 * np.sin(np.outer(t, [1.0, 0.7, 0.9, 0.5, 1.1])), dtype=m.dtype)
    tgt = fk_targets(m, q_true)
    q0 = q_true.clone()
    q0[20] += torch.tensor([0.3, -0.2, 0.2, 0.0, 0.4], dtype=m.dtype)
    out = refine_path(m, tgt, q0, t, LossConfig(), SequenceConfig())
    assert (out >= m.lower).all() and (out <= m.upper).all()
    assert float((out[20] - q_true[20]).abs().max()) < 0.02
    assert not velocity_violations(out.numpy(), t, m.velocity_np, ~m.bounded.numpy()).any()


def path_objective(m, tgt, q, t, cfg, w_hinge, q_prev=None, t_prev=None) -> float:
    """refine_path's objective written out: frame losses + speed term + squared hinge."""
    with torch.no_grad():
        f = ocra_loss(m, q, tgt, LossConfig()).total.sum()
        seq, tt = q, torch.as_tensor(t, dtype=q.dtype)
        if q_prev is not None:
            seq = torch.cat([torch.as_tensor(q_prev, dtype=q.dtype)[None], q])
            tt = torch.cat([torch.tensor([t_prev], dtype=q.dtype), tt])
        speed = torch.diff(seq, dim=0).abs() / (m.velocity_limit * torch.diff(tt)[:, None])
        f = f + cfg.w_speed * (speed**2).mean(-1).sum() + w_hinge * (torch.relu(speed - cfg.refine_speed_fraction) ** 2).sum()
    return float(f)


@pytest.mark.parametrize("anchored", [False, True])
@pytest.mark.parametrize("T", [1, 6])
def test_speed_penalty_value_and_gradient_match_autograd(anchored, T):
    gen = torch.Generator().manual_seed(T)
    q = torch.randn(T, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    anchor = torch.randn(1, 3, generator=gen, dtype=torch.float64) if anchored else None
    v_dt = 0.05 + torch.rand(T if anchored else T - 1, 3, generator=gen, dtype=torch.float64)
    f, g = speed_penalty(q.detach(), anchor, v_dt, 0.3, 7.0, 0.5)
    seq = q if anchor is None else torch.cat([anchor, q])
    s = torch.diff(seq, dim=0) / v_dt
    ref = 0.3 * (s**2).mean(-1).sum() + 7.0 * (torch.relu(s.abs() - 0.5) ** 2).sum()
    (g_ref,) = torch.autograd.grad(ref, q)
    assert float(f) == pytest.approx(float(ref.detach()), rel=1e-14, abs=1e-300)
    torch.testing.assert_close(g, g_ref, rtol=1e-12, atol=1e-14)
    if T > 1 or anchored:
        assert float(ref.detach()) > 0 and float(g.abs().max()) > 0


@pytest.mark.skipif(not native.available(), reason="native kernels unavailable")
def test_frame_losses_native_and_torch_agree(rx200):
    m = rx200
    q = m.random_q(12, torch.Generator().manual_seed(4))
    tgt = fk_targets(m, m.random_q(12, torch.Generator().manual_seed(5)))
    f_nat, g_nat = frame_losses(m, tgt, LossConfig())(q)
    f_t, g_t = frame_losses(m.to(torch.float32), tgt.to(torch.float32), LossConfig())(q.to(torch.float32))
    torch.testing.assert_close(f_t.double(), f_nat, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(g_t.double(), g_nat, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])  # native kernel / torch objective
def test_refine_path_never_returns_a_worse_path(rx200, dtype):
    """Two starts: a noisy path, which the refinement must improve, and an exact match that holds
    joints on their limits, where the iteration (starting just inside the limits) cannot get
    back to the start's objective: the start itself must come back."""
    m = rx200.to(dtype)
    cfg = SequenceConfig()
    T = 30
    t = np.arange(T) / 30.0
    prev_q, prev_t = m.home_q_np(), -1 / 30.0
    q_true = torch.as_tensor(m.home_q_np() + 0.2 * np.sin(np.outer(t, [1.0, 0.7, 0.9, 0.5, 1.1])), dtype=dtype)
    tgt = fk_targets(m, q_true)
    noisy = m.clamp(q_true + 0.1 * torch.randn(T, m.dof, generator=torch.Generator().manual_seed(6), dtype=dtype))
    f0 = path_objective(m, tgt, noisy, t, cfg, cfg.w_hinge[-1], prev_q, prev_t)
    out = refine_path(m, tgt, noisy, t, LossConfig(), cfg, prev_q, prev_t)
    f1 = path_objective(m, tgt, out, t, cfg, cfg.w_hinge[-1], prev_q, prev_t)
    assert f1 < 0.5 * f0
    assert (out >= m.lower).all() and (out <= m.upper).all()

    on_limits = q_true.clone()
    on_limits[:, 0] = m.upper[0]  # the waist held on its upper limit
    on_limits[:, 3] = m.lower[3]
    tgt_lim = fk_targets(m, on_limits)
    f0 = path_objective(m, tgt_lim, on_limits, t, cfg, cfg.w_hinge[-1])
    out = refine_path(m, tgt_lim, on_limits, t, LossConfig(), SequenceConfig(refine_iters=5))
    f1 = path_objective(m, tgt_lim, out, t, cfg, cfg.w_hinge[-1])
    assert f1 <= f0
    assert (out >= m.lower).all() and (out <= m.upper).all()


def test_config_errors():
    with pytest.raises(ValueError, match="timing"):
        SequenceConfig(timing="fast")
    with pytest.raises(ValueError, match="velocity_scale"):
        SequenceConfig(velocity_scale=0)


def test_carry_candidates_brings_a_missed_branch_into_the_frame():
    """Frame 1's own candidates miss the branch (q = 0) that frames 0 and 2 found: the forward and
    backward passes carry it in, re-scored on frame 1, so the path need not jump."""
    from ocra_torch.offline.sequence import carry_candidates

    cand_q = np.array([[[0.0], [3.0]], [[3.0], [2.9]], [[0.0], [3.0]]])  # (T=3, K=2, dof=1)
    cand_loss = np.array([[0.1, 0.5], [0.5, 0.6], [0.1, 0.5]])
    q, f = carry_candidates(cand_q, cand_loss, lambda t, qs: 0.1 + np.abs(qs[:, 0]) / 30.0)
    assert q.shape == (3, 6, 1) and f.shape == (3, 6)
    np.testing.assert_array_equal(q[:, :2], cand_q)  # the own candidates first, unchanged
    # frame 1 now holds q = 0 with its loss on frame 1, from the frame before and the frame after
    carried = q[1, 2:, 0][np.isfinite(f[1, 2:])]
    assert 0.0 in q[1, 2:4, 0] and 0.0 in q[1, 4:6, 0]
    assert np.all(f[1][q[1, :, 0] == 0.0] == 0.1) and len(set(q[1, 2:4, 0])) == 2  # each configuration once a pass
    assert len(carried) == 4
    assert np.isinf(f[0, 2:4]).all()  # nothing before the first frame to carry forward
    assert np.isinf(f[2, 4:6]).all()  # nor after the last backward
