"""The native C kernel (ocra_torch.native): the same loss and gradient as the torch definition
(autograd), the same multi-start L-BFGS as the tensor loop, and the sequence sweeps (its build
and loading: test_native_build.py).

The kernel is built at install (pip install -e .); these tests never compile. They fail where it
is missing (a broken build must not pass for a fallback) and skip only under OCRA_NATIVE=0."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.native import layout, loader
from ocra_torch.loss.objective import ee_error_m, flat_targets, fk_targets, loss_and_grad, ocra_loss
from ocra_torch.model.robot import RobotModel
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart, resolve_backend, sweep_refine

pytestmark = pytest.mark.skipif(loader.disabled(), reason="OCRA_NATIVE=0: the native kernel is switched off")
KINDS = ("exact", "reference")


def generic(model, n, seed):
    g = torch.Generator().manual_seed(seed)
    q = model.random_q(n, g)
    t = fk_targets(model, model.random_q(n, g))
    off = lambda: 0.03 * (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5)  # noqa: E731
    return q, t.with_positions(t.p_shoulder_m + off(), t.p_elbow_m + off(), t.p_hand_m + off())


def _tgt(t, n):
    return torch.cat(flat_targets(t, torch.Size([n]), n), -1).numpy()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", [("rx200", None), ("rx200", "reference"), ("panda", None), ("ur5", None), ("so101", None)])
def test_native_loss_terms_and_gradient_match_autograd(name, chain, kind):
    model, cfg = load_robot(name, chain=chain)
    lc = replace(cfg.loss, kind=kind)
    q, t = generic(model, 600, 1)  # > one chunk: the threaded split is exercised
    terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([600]), 600), lc)
    f, gn, tn = native.objective_for(model, lc).evaluate(q.numpy(), _tgt(t, 600), terms=True)
    np.testing.assert_allclose(f, terms.total.numpy(), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(tn, torch.stack(terms[1:], -1).numpy(), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(gn, g.numpy(), rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,chain", [("rx200", None), ("rx200", "reference"), ("panda", None), ("so101", None)])
@pytest.mark.parametrize("tail", [7, 2])
def test_vectorised_blocks_agree_with_the_one_configuration_kernel(name, chain, kind, tail):
    """Batches run in blocks of 16 lanes (a tail: a padded block of 8, or under 4 one by one),
    single calls through the same template at one lane: the same values to rounding (libmvec's
    vector math against libm's), also at the special points (exact matches, a target repeated
    with stride 0, a zero-length human segment, NaN inputs)."""
    model, cfg = load_robot(name, chain=chain)
    lc = replace(cfg.loss, kind=kind)
    obj = native.objective_for(model, lc)
    n = 16 * 5 + tail  # whole blocks and a tail
    q, t = generic(model, n, 4)
    q_match = model.random_q(n, torch.Generator().manual_seed(9))
    exact = fk_targets(model, q_match)
    q, tgt = q.numpy().copy(), _tgt(t, n)
    q[::5] = q_match.numpy()[::5]  # these lanes sit exactly on their targets
    tgt[::5] = _tgt(exact, n)[::5]
    tgt[3, layout.TARGET_SLICES["p_elbow_m"]] = tgt[3, layout.TARGET_SLICES["p_shoulder_m"]]  # a zero-length upper arm
    q[7, 1] = np.nan  # a bad joint value and a bad target: NaN out, in their lanes only
    tgt[12, layout.TARGET_SLICES["p_hand_m"].start + 2] = np.inf
    q[n - 1, 0] = np.nan  # in the tail too
    bad = (7, 12, n - 1)
    f, g, tm = obj.evaluate(q, tgt, threads=1, terms=True)
    assert np.isfinite(f[[i for i in range(n) if i not in bad]]).all()
    for i in range(n):
        f1, g1, t1 = obj.evaluate(q[i : i + 1], tgt[i], threads=1, terms=True)
        if i in bad:
            assert np.isnan(f[i]) and np.isnan(g[i]).all() and np.isnan(tm[i]).all() and np.isnan(f1[0])
            continue
        np.testing.assert_allclose(f[i], f1[0], rtol=1e-12, atol=1e-15, err_msg=f"frame {i}")
        np.testing.assert_allclose(tm[i], t1[0], rtol=1e-12, atol=1e-15, err_msg=f"frame {i}")
        if i % 5 == 0:  # at an exact match the (sub)gradient is chosen by rounding (docs/parity.md)
            assert np.isfinite(g[i]).all() and np.isfinite(g1[0]).all()
            if kind == "exact" and chain is None:  # a smooth minimum (loss 0 there): both about 0
                assert np.abs(g[i]).max() < 1e-6 and np.abs(g1[0]).max() < 1e-6
            continue
        np.testing.assert_allclose(g[i], g1[0], rtol=1e-9, atol=1e-12, err_msg=f"frame {i}")
    f0, g0 = obj.evaluate(q[:32], tgt[0], threads=1)  # one target for every configuration
    for i in (1, 17, 31):  # not an exact match of tgt[0]
        f1, g1 = obj.evaluate(q[i : i + 1], tgt[0], threads=1)
        if not np.isnan(f1[0]):
            np.testing.assert_allclose([f0[i], *g0[i]], [f1[0], *g1[0]], rtol=1e-9, atol=1e-12)


def test_native_general_arm_with_mimic_prismatic_and_tilted_axes(tmp_path):
    from test_kinematics import GENERAL_ARM, GENERAL_CHAIN

    path = tmp_path / "general.urdf"
    path.write_text(GENERAL_ARM)
    model = RobotModel(path, "tip", chain_links=GENERAL_CHAIN, shoulder_link="l1", elbow_link="l3")
    for kind in KINDS:
        _, cfg = load_robot("rx200")
        lc = replace(cfg.loss, kind=kind)
        q, t = generic(model, 50, 2)
        terms, g = loss_and_grad(model, q, flat_targets(t, torch.Size([50]), 50), lc)
        f, gn = native.NativeObjective(model, lc).evaluate(q.numpy(), _tgt(t, 50))
        np.testing.assert_allclose(f, terms.total.numpy(), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(gn, g.numpy(), rtol=1e-11, atol=1e-13)


def test_native_edge_cases_finite_and_nan_for_bad_input():
    model, cfg = load_robot("rx200")
    q = model.random_q(8, torch.Generator().manual_seed(3))
    exact = fk_targets(model, q)  # exact matches: zero distances
    terms, _ = loss_and_grad(model, q, flat_targets(exact, torch.Size([8]), 8), cfg.loss)
    f, g = native.objective_for(model, cfg.loss).evaluate(q.numpy(), _tgt(exact, 8))
    np.testing.assert_allclose(f, terms.total.numpy(), rtol=1e-12, atol=1e-15)
    assert np.isfinite(g).all()
    bad = _tgt(exact, 8)
    bad[2, layout.TARGET_SLICES["p_hand_m"].start] = math.nan
    f, g = native.objective_for(model, cfg.loss).evaluate(q.numpy(), bad)
    assert math.isnan(f[2]) and np.isnan(g[2]).all() and np.isfinite(f[[0, 1, 3]]).all()


def test_single_eval_matches_batched_eval():
    """SingleEval is the one-configuration evaluation bit for bit; a batch of 4 (a padded block of
    8 lanes) agrees to rounding."""
    model, cfg = load_robot("panda")
    q, t = generic(model, 4, 4)
    obj = native.objective_for(model, cfg.loss)
    tgt = _tgt(t, 4)
    f, g = obj.evaluate(q.numpy(), tgt)
    one = obj.single()
    for k in range(4):
        tk = t[k]
        one.set_target(tk.p_shoulder_m.tolist(), tk.p_elbow_m.tolist(), tk.p_hand_m.tolist(), tk.quat_hand_xyzw.tolist())
        fk, gk = one.loss_and_grad(q[k].numpy())
        f1, g1 = obj.evaluate(q[k : k + 1].numpy(), tgt[k])
        assert fk == f1[0] and np.array_equal(gk, g1[0])
        np.testing.assert_allclose([fk, *gk], [f[k], *g[k]], rtol=1e-12, atol=1e-15)
        one.set_packed_target(tgt[k])
        total, *eps, ee_m = one.terms(q[k].numpy())
        _, _, t1 = obj.evaluate(q[k : k + 1].numpy(), tgt[k], terms=True)
        assert total == fk and eps == t1[0].tolist()
        assert ee_m == pytest.approx(float(ee_error_m(model, q[k], tk)), rel=1e-12)


@pytest.mark.parametrize("name", ["rx200", "panda"])
def test_native_multistart_matches_the_tensor_loop(name):
    """Same starts, same iteration: without restarts or early exits the two agree start by
    start to rounding amplified by the iterations; the best loss per frame agrees tightly."""
    model, cfg = load_robot(name)
    q_true = model.random_q(24, torch.Generator().manual_seed(5))
    targets = fk_targets(model, q_true)
    lc = LbfgsConfig(num_starts=4, max_iter=25, restart_every=0, check_every=0)
    a = lbfgs_multistart(model, targets, cfg.loss, replace(lc, backend="torch"), return_all=True)
    b = lbfgs_multistart(model, targets, cfg.loss, replace(lc, backend="native"), return_all=True)
    assert a.iterations == b.iterations == 25
    close = (a.loss_all - b.loss_all).abs() <= 1e-9 + 1e-6 * a.loss_all.abs()
    assert float(close.double().mean()) >= 0.9
    torch.testing.assert_close(b.terms.total, ocra_loss(model, b.q_rad, targets, cfg.loss).total, atol=1e-15, rtol=1e-12)


def test_native_multistart_solves_reachable_targets_and_is_deterministic():
    model, cfg = load_robot("panda")
    q_true = model.random_q(100, torch.Generator().manual_seed(6))
    targets = fk_targets(model, q_true)
    lc = LbfgsConfig(num_starts=16, backend="native")
    r = lbfgs_multistart(model, targets, cfg.loss, lc)
    assert float((ee_error_m(model, r.q_rad, targets) < 1e-3).double().mean()) >= 0.97
    assert bool(((r.q_rad >= model.lower) & (r.q_rad <= model.upper)).all())
    r2 = lbfgs_multistart(model, targets, cfg.loss, lc)
    assert torch.equal(r.q_rad, r2.q_rad)


def test_backend_resolution():
    model, _ = load_robot("rx200")
    assert resolve_backend(LbfgsConfig(), model) == "native"
    assert resolve_backend(LbfgsConfig(), model.to(torch.float32)) == "torch"
    with pytest.raises(ValueError, match="float64 CPU"):
        resolve_backend(LbfgsConfig(backend="native"), model.to(torch.float32))
    with pytest.raises(ValueError, match="backend"):
        LbfgsConfig(backend="gpu")


@pytest.mark.parametrize("starts", ["predecessor", "both"])
def test_sweeps_never_increase_the_loss_and_spread_good_basins(starts):
    model, cfg = load_robot("rx200")
    q = torch.from_numpy(np.stack([np.linspace(lo, hi, 120) for lo, hi in zip(model.lower_np * 0.5, model.upper_np * 0.5)], 1))
    targets = fk_targets(model, q)
    first = lbfgs_multistart(model, targets, cfg.loss, LbfgsConfig(num_starts=2, max_iter=15, restart_every=0))
    swept = sweep_refine(model, targets, cfg.loss, first, LbfgsConfig(max_iter=60, restart_every=0), max_passes=3, starts=starts)
    assert 2 <= swept.iterations <= 3
    # every target is reachable: the propagated solutions reach the match on nearly every frame
    assert float((swept.terms.total < 1e-10).float().mean()) > 0.95 > float((first.terms.total < 1e-10).float().mean())
    assert bool((swept.terms.total <= first.terms.total + 1e-15).all())
    assert float(swept.terms.total.median()) < float(first.terms.total.median())
    torch.testing.assert_close(swept.terms.total, ocra_loss(model, swept.q_rad, targets, cfg.loss).total, atol=1e-15, rtol=1e-12)


def test_peak_rates_are_positive_and_simd_is_not_slower():
    s = native.peak_rate(False, threads=1, n=1024, depth=256, repeats=2)
    v = native.peak_rate(True, threads=1, n=1024, depth=256, repeats=2)
    assert s["gops_per_s"] > 0 and v["gops_per_s"] > 0
    assert v["gops_per_s"] > 0.5 * s["gops_per_s"]


@pytest.mark.filterwarnings("ignore:os.fork")  # the child runs only the C kernels (no JAX, no torch threads)
def test_threaded_evaluation_is_exact_concurrent_and_survives_fork():
    """ocra_eval_mt (persistent C workers): the same values as one thread, from two Python threads
    at once, and in a forked child (whose pool starts afresh: no worker of the parent exists there)."""
    import os
    import select
    import signal
    import threading

    model, cfg = load_robot("rx200")
    q, t = generic(model, 3000, 7)
    q, tgt = q.numpy(), _tgt(t, 3000)
    obj = native.objective_for(model, cfg.loss)
    f1, g1 = obj.evaluate(q, tgt, threads=1)
    f2, g2 = obj.evaluate(q, tgt, threads=2)  # the workers exist from here on
    np.testing.assert_array_equal(f2, f1)
    np.testing.assert_array_equal(g2, g1)
    out = {}

    def call(k):
        out[k] = obj.evaluate(q[::-1].copy() if k else q, tgt[::-1].copy() if k else tgt, threads=2)[0]

    threads = [threading.Thread(target=call, args=(k,)) for k in (0, 1)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60)
    np.testing.assert_array_equal(out[0], f1)
    np.testing.assert_allclose(out[1], f1[::-1], rtol=1e-12)  # the tail block (8 lanes) holds other frames
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: only the native kernels, then leave at once
        try:
            os.write(write_fd, obj.evaluate(q, tgt, threads=2)[0].tobytes())
        finally:
            os._exit(0)
    os.close(write_fd)
    ready, _, _ = select.select([read_fd], [], [], 60.0)
    data = b""
    while ready:
        chunk = os.read(read_fd, 1 << 16)
        if not chunk:
            break
        data += chunk
    os.close(read_fd)
    if not ready:
        os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    assert ready, "the forked child's threaded evaluation did not finish within 60 s"
    np.testing.assert_array_equal(np.frombuffer(data, dtype=np.float64), f1)
