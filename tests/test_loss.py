"""Tests for ocra_torch.loss.terms and ocra_torch.loss.objective (the OCRA loss, SPEC section 4).

Expected values are computed by hand (closed forms with ``math``) or by a small NumPy
transcription of the SPEC formulas below, never by calling the library's own helpers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.loss.terms import LossConfig, LossTerms, ocra_terms, segment_distances, softmin_exact, softmin_reference
from ocra_torch.loss.objective import ee_error_m, fk_targets, ocra_loss
from ocra_torch.robots import load_robot

F64 = torch.float64
KINDS = ("reference", "exact")


def t64(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


# --------------------------------------------------------------------------- independent NumPy maths
def np_seg_dist(p, a, b) -> float:
    """SPEC seg_dist, scalar NumPy."""
    p, a, b = (np.asarray(x, dtype=np.float64) for x in (p, a, b))
    u = b - a
    uu = float(u @ u)
    t = min(max(float((p - a) @ u) / uu, 0.0), 1.0) if uu > 1e-6 else 0.0
    return float(np.linalg.norm(p - (a + t * u)))


def np_dists(p, P) -> list[float]:
    return [np_seg_dist(p, P[i], P[i + 1]) for i in range(len(P) - 1)]


def np_softmin_ref(d, k) -> float:
    return -math.log(sum(math.exp(-k * x) for x in d)) / k


def np_softmin_pow(d, p) -> float:
    if min(d) == 0.0:
        return 0.0
    return sum(x ** (-p) for x in d) ** (-1.0 / p)


def np_length(P) -> float:
    return sum(float(np.linalg.norm(np.subtract(P[i + 1], P[i]))) for i in range(len(P) - 1))


def np_quat_mul(a, b):
    """Hamilton product, (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def np_axis_angle_matrix(axis, angle) -> np.ndarray:
    """Rodrigues' formula."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def np_axis_angle_quat_xyzw(axis, angle) -> np.ndarray:
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    return np.array([*(math.sin(angle / 2) * k), math.cos(angle / 2)])


def np_reference_terms(R, rot_ee_wxyz, s, e, h, quat_xyzw, alpha, beta, gamma, k=10.0):
    """The SPEC section 4 loss, verbatim, in NumPy (the robot EE quaternion is given, w first)."""
    H = [np.asarray(s, float), np.asarray(e, float), np.asarray(h, float)]
    R = [np.asarray(r, float) for r in R]
    length = np_length(H) + np_length(R) + 1e-8
    cd = [np_softmin_ref(np_dists(e, R), k), np_softmin_ref(np_dists(h, R), k)]
    cd += [np_softmin_ref(np_dists(r, H), k) for r in R]
    eps_s = sum(cd) / length
    t = np.array([quat_xyzw[3], *quat_xyzw[:3]])
    Qd = np_quat_mul(rot_ee_wxyz, t * np.array([1, -1, -1, -1]))
    eps_o = 2 * math.atan2(math.sqrt(max(float(Qd[1:] @ Qd[1:]), 1e-12)), abs(Qd[0])) / math.pi
    eps_ee = float(np.linalg.norm(R[-1] - H[2])) / length
    return alpha * eps_s**2 + beta * eps_o**2 + gamma * eps_ee**2, eps_s, eps_o, eps_ee


# --------------------------------------------------------------------------- hand-made geometry
# Human: s=(0,0,0) -> e=(1,0,0) -> h=(1,1,0), len(H) = 2.
# Robot: r0=(0,0,0) -> r1=(0,1,0) -> r2=(2,1,0), len(R) = 1 + 2 = 3.
S, E, Hh = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0)
CHAIN = [(0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (2.0, 1.0, 0.0)]
L_HAND = 2.0 + 3.0 + 1e-8
# Segment distances, by hand:
#   e  to R: seg r0r1 (x=0, y in [0,1]) nearest (0,0,0): 1;  seg r1r2 (y=1, x in [0,2]) nearest (1,1,0): 1
#   h  to R: nearest (0,1,0): 1;  on r1r2: 0
#   r0 to H: on s-e: 0;  to e-h nearest e: 1
#   r1 to H: nearest s: 1;  nearest h: 1
#   r2 to H: projection on s-e clipped to e: sqrt(2);  to e-h nearest h: 1
D_HUMAN = [[1.0, 1.0], [1.0, 0.0]]
D_ROBOT = [[0.0, 1.0], [1.0, 1.0], [math.sqrt(2.0), 1.0]]


def hand_terms(R_ee=None, quat_xyzw=(0.0, 0.0, 0.0, 1.0), **cfg_kw) -> LossTerms:
    R_ee = torch.eye(3, dtype=F64) if R_ee is None else t64(R_ee)
    return ocra_terms(t64(CHAIN), R_ee, t64(S), t64(E), t64(Hh), t64(quat_xyzw), LossConfig(**cfg_kw))


def test_segment_distances_hand_geometry():
    d = segment_distances(t64([E, Hh]), t64(CHAIN))
    assert d.shape == (2, 2)
    np.testing.assert_allclose(d.numpy(), D_HUMAN, rtol=0, atol=1e-15)
    d = segment_distances(t64(CHAIN), t64([S, E, Hh]))
    assert d.shape == (3, 2)
    np.testing.assert_allclose(d.numpy(), D_ROBOT, rtol=0, atol=1e-15)


def test_segment_distances_clip_and_interior():
    a, b = (0.0, 0.0, 0.0), (2.0, 0.0, 0.0)
    pts = [
        (-3.0, 4.0, 0.0),  # t < 0: distance to a = 5
        (1.5, 0.0, -2.0),  # interior: perpendicular distance 2
        (5.0, 0.0, 4.0),  # t > 1: distance to b = sqrt(9 + 16) = 5
        (2.0, 0.0, 0.0),  # on the end point: 0
    ]
    d = segment_distances(t64(pts), t64([a, b]))
    assert d.shape == (4, 1)
    np.testing.assert_allclose(d[:, 0].numpy(), [5.0, 2.0, 5.0, 0.0], rtol=0, atol=1e-15)


def test_segment_distances_short_segment_measures_from_start():
    # |u| = 9e-4 m: |u|^2 = 8.1e-7 <= 1e-6 -> distance to the start point, even beyond the end.
    p = (1.0, 0.0, 0.0)
    short = segment_distances(t64([p]), t64([(0.0, 0.0, 0.0), (9e-4, 0.0, 0.0)]))
    assert float(short) == pytest.approx(1.0, abs=1e-15)
    # |u| = 1.1e-3 m: |u|^2 = 1.21e-6 > 1e-6 -> the ordinary (clipped) segment distance.
    long = segment_distances(t64([p]), t64([(0.0, 0.0, 0.0), (1.1e-3, 0.0, 0.0)]))
    assert float(long) == pytest.approx(1.0 - 1.1e-3, abs=1e-15)
    # A zero-length segment: the distance to its (only) point; finite gradient.
    q = t64([[0.3, 0.4, 0.0]]).requires_grad_(True)
    P = t64([(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]).requires_grad_(True)
    dz = segment_distances(q, P)
    assert float(dz.detach()) == pytest.approx(0.5, abs=1e-15)
    dz.sum().backward()
    assert torch.isfinite(q.grad).all() and torch.isfinite(P.grad).all()
    np.testing.assert_allclose(q.grad.numpy(), [[0.6, 0.8, 0.0]], atol=1e-15)


def test_segment_distances_match_numpy_on_random_geometry():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(2, 6, 3))
    P = rng.normal(size=(2, 5, 3))
    P[1, 2] = P[1, 1] + 1e-4  # one short segment
    d = segment_distances(t64(p), t64(P)).numpy()
    assert d.shape == (2, 6, 4)
    expected = np.array([[np_dists(p[b, i], P[b]) for i in range(6)] for b in range(2)])
    np.testing.assert_allclose(d, expected, rtol=1e-13, atol=1e-14)


def test_softmins_hand_values_and_bounds():
    d = t64([[1.0, 1.0], [1.0, 0.0], [math.sqrt(2.0), 1.0], [0.3, 0.7]])
    ref = softmin_reference(d, 10.0).numpy()
    expected_ref = [
        1.0 - math.log(2.0) / 10.0,
        -math.log(math.exp(-10.0) + 1.0) / 10.0,
        -math.log(math.exp(-10.0 * math.sqrt(2.0)) + math.exp(-10.0)) / 10.0,
        -math.log(math.exp(-3.0) + math.exp(-7.0)) / 10.0,
    ]
    np.testing.assert_allclose(ref, expected_ref, rtol=1e-14, atol=1e-15)
    ex = softmin_exact(d, 6.0).numpy()
    expected_ex = [2.0 ** (-1 / 6), 0.0, (2.0**-3 + 1.0) ** (-1 / 6), (0.3**-6 + 0.7**-6) ** (-1 / 6)]
    np.testing.assert_allclose(ex, expected_ex, rtol=1e-14, atol=1e-15)
    # Bounds: reference in [min - ln(n)/k, min]; power mean in [n^(-1/p) min, min].
    rng = np.random.default_rng(2)
    dd = t64(rng.uniform(0.01, 2.0, size=(50, 4)))
    mn = dd.min(-1).values
    r = softmin_reference(dd, 10.0)
    assert (r <= mn + 1e-15).all() and (r >= mn - math.log(4) / 10.0 - 1e-15).all()
    x = softmin_exact(dd, 6.0)
    assert (x <= mn * (1 + 1e-14)).all() and (x >= mn * 4 ** (-1 / 6) * (1 - 1e-14)).all()


def test_softmin_exact_gradient_finite_at_zero():
    d = t64([0.0, 0.5, 1.0]).requires_grad_(True)
    out = softmin_exact(d, 6.0)
    assert float(out.detach()) == 0.0
    out.backward()
    assert torch.isfinite(d.grad).all()


@pytest.mark.parametrize("k", [10.0, 3.0, 50.0])
def test_reference_terms_hand_computed(k):
    t = hand_terms(kind="reference", softmin_k_per_m=k)
    sm = lambda d: -math.log(sum(math.exp(-k * x) for x in d)) / k  # noqa: E731
    cd = [sm(d) for d in D_HUMAN + D_ROBOT]
    eps_s = sum(cd) / L_HAND
    eps_ee = 1.0 / L_HAND  # |r2 - h| = |(1, 0, 0)|
    eps_o = 2 * math.atan2(1e-6, 1.0) / math.pi  # identity: sqrt(max(0, 1e-12)) = 1e-6
    assert float(t.eps_s) == pytest.approx(eps_s, rel=1e-13)
    assert float(t.eps_ee) == pytest.approx(eps_ee, rel=1e-13)
    assert float(t.eps_o) == pytest.approx(eps_o, rel=1e-9)
    total = 0.67 * eps_s**2 + 0.33 * eps_o**2 + 1.34 * eps_ee**2
    assert float(t.total) == pytest.approx(total, rel=1e-13)


def test_reference_sharpness_changes_value_as_formula():
    a = hand_terms(kind="reference", softmin_k_per_m=10.0)
    b = hand_terms(kind="reference", softmin_k_per_m=100.0)
    # k = 100: each soft minimum is within ln(2)/100 below the hard minimum [1, 0, 0, 1, 1].
    hard = (1.0 + 0.0 + 0.0 + 1.0 + 1.0) / L_HAND
    assert float(b.eps_s) <= hard
    assert abs(float(b.eps_s) - hard) < 3 * math.log(2) / 100 / L_HAND
    assert float(a.eps_s) < float(b.eps_s) - 0.01  # looser soft minimum: more negative bias
    # The exact kind ignores k.
    e1 = hand_terms(kind="exact", softmin_k_per_m=10.0)
    e2 = hand_terms(kind="exact", softmin_k_per_m=100.0)
    assert float(e1.total) == float(e2.total)


@pytest.mark.parametrize("p", [6.0, 2.0, 1.0])
def test_exact_terms_hand_computed(p):
    t = hand_terms(kind="exact", softmin_power=p)
    pm = lambda d: 0.0 if min(d) == 0 else sum(x**-p for x in d) ** (-1 / p)  # noqa: E731
    cd = [pm(d) for d in D_HUMAN + D_ROBOT]
    # cd = [2^(-1/p), 0, 0, 2^(-1/p), (2^(-p/2) + 1)^(-1/p)]; RSS aggregate scaled by sqrt(5).
    assert cd[1] == 0.0 and cd[2] == 0.0
    eps_s = math.sqrt(5) * math.sqrt(sum(c * c for c in cd)) / L_HAND
    assert float(t.eps_s) == pytest.approx(eps_s, rel=1e-13)
    assert float(t.eps_ee) == pytest.approx(1.0 / L_HAND, rel=1e-13)
    assert float(t.eps_o) == 0.0  # exactly 0 at the identity
    assert float(t.total) == pytest.approx(0.67 * eps_s**2 + 1.34 / L_HAND**2, rel=1e-13)


def test_power_changes_exact_only():
    a, b = hand_terms(kind="exact", softmin_power=6.0), hand_terms(kind="exact", softmin_power=2.0)
    assert float(a.eps_s) > float(b.eps_s) + 0.01  # a smaller p averages more
    r1, r2 = hand_terms(kind="reference", softmin_power=6.0), hand_terms(kind="reference", softmin_power=2.0)
    assert float(r1.total) == float(r2.total)


def test_length_normalisation_uses_both_chain_lengths():
    # Scaling the whole scene by c: distances and lengths scale alike, so eps_s, eps_ee stay.
    # (Up to the 1e-8 in l.) A separate robot-only stretch changes l and thus the terms.
    base = hand_terms(kind="exact")
    c = 3.0
    scaled = ocra_terms(
        c * t64(CHAIN), torch.eye(3, dtype=F64), c * t64(S), c * t64(E), c * t64(Hh),
        t64([0, 0, 0, 1.0]), LossConfig(kind="exact"),
    )
    assert float(scaled.eps_s) == pytest.approx(float(base.eps_s), rel=1e-8)
    assert float(scaled.eps_ee) == pytest.approx(float(base.eps_ee), rel=1e-8)
    # Robot chain (0,0,0) -> (0,1,0) -> (2,1,0) -> (2,1,0): a zero-length last segment adds
    # nothing to len(R); moving the EE on changes it by exactly the extra length.
    longer = ocra_terms(
        t64([*CHAIN, (2.0, 1.0, 5.0)]), torch.eye(3, dtype=F64), t64(S), t64(E), t64(Hh),
        t64([0, 0, 0, 1.0]), LossConfig(kind="exact"),
    )
    # |r3 - h| = |(1, 0, 5)| = sqrt(26); l = 2 + 3 + 5 + 1e-8.
    assert float(longer.eps_ee) == pytest.approx(math.sqrt(26.0) / (10.0 + 1e-8), rel=1e-13)


@pytest.mark.parametrize("kind", KINDS)
def test_orientation_term_known_rotations(kind):
    ident = hand_terms(kind=kind).eps_o
    expected_ident = 2 * math.atan2(1e-6, 1.0) / math.pi if kind == "reference" else 0.0
    assert float(ident) == pytest.approx(expected_ident, rel=1e-9, abs=0.0)
    for axis in ([0, 0, 1], [1, 0, 0], [1, -2, 0.5]):
        for angle, expected in ((math.pi / 2, 0.5), (math.pi, 1.0), (0.3, 0.3 / math.pi), (2.5, 2.5 / math.pi)):
            R = np_axis_angle_matrix(axis, angle)
            got = float(hand_terms(R, kind=kind).eps_o)
            assert got == pytest.approx(expected, abs=1e-12), (axis, angle)
            # The same rotation as the target, with q and -q: error 0 (reference: its 1e-6 floor).
            qt = np_axis_angle_quat_xyzw(axis, angle)
            for sign in (1.0, -1.0):
                same = float(hand_terms(R, tuple(sign * qt), kind=kind).eps_o)
                assert same == pytest.approx(expected_ident, abs=1e-12)
    # Rotation 90 deg about z, target 30 deg about z: 60 deg apart -> 1/3; q and -q identical.
    R = np_axis_angle_matrix([0, 0, 1], math.pi / 2)
    qt = np_axis_angle_quat_xyzw([0, 0, 1], math.pi / 6)
    a = float(hand_terms(R, tuple(qt), kind=kind).eps_o)
    b = float(hand_terms(R, tuple(-qt), kind=kind).eps_o)
    assert a == pytest.approx(1.0 / 3.0, abs=1e-12)
    assert a == b


def test_total_weights_configurable():
    R = np_axis_angle_matrix([0, 1, 1], 1.0)
    base = hand_terms(R, kind="exact")
    s, o, e = float(base.eps_s), float(base.eps_o), float(base.eps_ee)
    assert o == pytest.approx(1.0 / math.pi, abs=1e-12)
    for alpha, beta, gamma in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (0.6, 0.4, 1.2), (2.0, 0.0, 5.0)):
        t = hand_terms(R, kind="exact", alpha=alpha, beta=beta, gamma=gamma)
        assert float(t.total) == pytest.approx(alpha * s**2 + beta * o**2 + gamma * e**2, rel=1e-14, abs=1e-300)
        # The terms themselves do not depend on the weights.
        assert (float(t.eps_s), float(t.eps_o), float(t.eps_ee)) == (s, o, e)


def test_reference_kind_matches_numpy_transcription_on_random_geometry():
    rng = np.random.default_rng(3)
    for m in (2, 3, 5):
        R = rng.normal(size=(m, 3))
        s, e, h = rng.normal(size=(3, 3))
        axis, angle = rng.normal(size=3), rng.uniform(0, math.pi)
        Rm = np_axis_angle_matrix(axis, angle)
        q_ee = np_axis_angle_quat_xyzw(axis, angle)
        q_ee_wxyz = np.array([q_ee[3], *q_ee[:3]])
        qt = rng.normal(size=4)
        qt /= np.linalg.norm(qt)
        w = (0.6, 0.4, 1.2)
        exp = np_reference_terms(R, q_ee_wxyz, s, e, h, qt, *w)
        got = ocra_terms(
            t64(R), t64(Rm), t64(s), t64(e), t64(h), t64(qt),
            LossConfig(kind="reference", alpha=w[0], beta=w[1], gamma=w[2]),
        )
        np.testing.assert_allclose([float(x) for x in (got.total, got.eps_s, got.eps_o, got.eps_ee)], exp, rtol=1e-11)


def test_ocra_terms_broadcast_shapes():
    # Chain batch (4, 1), targets batch (3,) -> (4, 3); an unbatched R_ee broadcasts too.
    rng = np.random.default_rng(4)
    chain = t64(rng.normal(size=(4, 1, 3, 3)))
    s, e, h = (t64(rng.normal(size=(3, 3))) for _ in range(3))
    qt = t64(np.tile([0, 0, 0, 1.0], (3, 1)))
    t = ocra_terms(chain, torch.eye(3, dtype=F64), s, e, h, qt, LossConfig())
    for x in t:
        assert x.shape == (4, 3)
    single = ocra_terms(chain[2, 0], torch.eye(3, dtype=F64), s[1], e[1], h[1], qt[1], LossConfig())
    assert float(t.total[2, 1]) == pytest.approx(float(single.total), rel=1e-14)


# --------------------------------------------------------------------------- config validation
@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kind="pyroki"), "kind"),
        (dict(alpha=-0.1), "alpha"),
        (dict(beta=float("nan")), "beta"),
        (dict(gamma=float("inf")), "gamma"),
        (dict(softmin_k_per_m=0.0), "softmin_k_per_m"),
        (dict(softmin_k_per_m=-1.0), "softmin_k_per_m"),
        (dict(softmin_k_per_m=float("nan")), "softmin_k_per_m"),
        (dict(softmin_power=0.5), "softmin_power"),
        (dict(softmin_power=float("nan")), "softmin_power"),
    ],
)
def test_loss_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        LossConfig(**kw)


def test_loss_config_accepts_valid_edge_values():
    c = LossConfig(kind="reference", alpha=0.0, beta=0.0, gamma=0.0, softmin_k_per_m=1e-3, softmin_power=1.0)
    assert (c.kind, c.alpha, c.softmin_power) == ("reference", 0.0, 1.0)
    assert LossConfig().kind == "exact" and (LossConfig().alpha, LossConfig().beta, LossConfig().gamma) == (0.67, 0.33, 1.34)


def test_loss_config_rejects_infinite_sharpness():
    with pytest.raises(ValueError, match="softmin_k_per_m"):
        LossConfig(kind="reference", softmin_k_per_m=float("inf"))


# --------------------------------------------------------------------------- robots: batching, gradients
@pytest.fixture(scope="module", params=["rx200", "panda"])
def robot(request):
    model, _ = load_robot(request.param)
    return model


def random_targets(model, n: int, gen: torch.Generator, noise_m: float = 0.05) -> HumanFrames:
    """FK landmarks of random configurations, jittered, with random unit quaternions."""
    tgt = fk_targets(model, model.random_q(n, gen))
    jit = lambda a: a + noise_m * torch.randn(a.shape, generator=gen, dtype=F64)  # noqa: E731
    quat = torch.randn(n, 4, generator=gen, dtype=F64)
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return HumanFrames(jit(tgt.p_shoulder_m), jit(tgt.p_elbow_m), jit(tgt.p_hand_m), quat)


def test_batched_loss_matches_frame_loop(robot):
    gen = torch.Generator().manual_seed(5)
    B, K = 3, 4
    target = random_targets(robot, B, gen).unsqueeze(1)  # batch (B, 1)
    q = robot.random_q(B * K, gen).reshape(B, K, robot.dof)
    for kind in KINDS:
        cfg = LossConfig(kind=kind)
        terms = ocra_loss(robot, q, target, cfg)
        for x in terms:
            assert x.shape == (B, K)
        for b in range(B):
            for k in range(K):
                one = ocra_loss(robot, q[b, k], target[b, 0], cfg)
                assert one.total.shape == ()
                for name in LossTerms._fields:
                    assert float(getattr(terms, name)[b, k]) == pytest.approx(float(getattr(one, name)), rel=1e-12, abs=1e-15)
        # Different starts against one target give different losses (the batch axis is real).
        assert terms.total[0].unique().numel() == K


def test_ee_error_and_eps_ee_agree(robot):
    gen = torch.Generator().manual_seed(6)
    q = robot.random_q(5, gen)
    target = random_targets(robot, 5, gen)
    err = ee_error_m(robot, q, target)
    p_ee = robot.fk(q).p_root_ee
    np.testing.assert_allclose(err.numpy(), (p_ee - target.p_hand_m).norm(dim=-1).numpy(), rtol=1e-14)
    assert (err > 1e-3).all()
    chain = robot.fk(q).p_root_chain.numpy()
    H = torch.stack([target.p_shoulder_m, target.p_elbow_m, target.p_hand_m], -2).numpy()
    l = np.array([np_length(H[i]) + np_length(chain[i]) + 1e-8 for i in range(5)])
    eps_ee = ocra_loss(robot, q, target, LossConfig()).eps_ee
    np.testing.assert_allclose(eps_ee.numpy(), err.numpy() / l, rtol=1e-12)
    np.testing.assert_allclose(ee_error_m(robot, q, fk_targets(robot, q)).numpy(), 0.0, atol=1e-15)


def loss_and_grad(model, q, target, cfg):
    q = q.clone().requires_grad_(True)
    total = ocra_loss(model, q, target, cfg).total
    (g,) = torch.autograd.grad(total.sum(), q)
    return total.detach(), g


def central_fd(model, q, target, cfg, h=1e-6):
    """(N, dof) central differences of the total, all perturbations in one batched call."""
    N, dof = q.shape
    E = h * torch.eye(dof, dtype=F64)
    qp = q[None] + E[:, None, :]  # (dof, N, dof)
    qm = q[None] - E[:, None, :]
    with torch.no_grad():
        fp = ocra_loss(model, qp, target, cfg).total
        fm = ocra_loss(model, qm, target, cfg).total
    return ((fp - fm) / (2 * h)).T  # (N, dof)


def assert_grad_matches_fd(g, fd, rel=1e-6, floor=1e-9):
    err = (g - fd).abs()
    tol = rel * g.abs() + floor
    worst = float((err / tol).max())
    assert worst <= 1.0, f"max |g - fd| / (rel |g| + floor) = {worst:.3g}; max err {float(err.max()):.3g}"
    assert torch.isfinite(g).all()


@pytest.mark.parametrize("kind", KINDS)
def test_gradient_matches_finite_differences_random(robot, kind):
    gen = torch.Generator().manual_seed(7)
    N = 8
    q = robot.random_q(N, gen)
    target = random_targets(robot, N, gen)
    cfg = LossConfig(kind=kind)
    total, g = loss_and_grad(robot, q, target, cfg)
    assert (total > 1e-4).all()
    assert (g.abs().max(-1).values > 1e-3).all()  # gradients of a reasonable size
    assert_grad_matches_fd(g, central_fd(robot, q, target, cfg))


@pytest.mark.parametrize("kind", KINDS)
def test_gradient_matches_finite_differences_at_identity_orientation(robot, kind):
    gen = torch.Generator().manual_seed(8)
    N = 6
    q = robot.random_q(N, gen)
    own = fk_targets(robot, q)
    target = random_targets(robot, N, gen)
    target = HumanFrames(target.p_shoulder_m, target.p_elbow_m, target.p_hand_m, own.quat_hand_xyzw)
    cfg = LossConfig(kind=kind)
    terms = ocra_loss(robot, q, target, cfg)
    expected_o = 2 * math.atan2(1e-6, 1.0) / math.pi if kind == "reference" else 0.0
    np.testing.assert_allclose(terms.eps_o.numpy(), expected_o, rtol=1e-6, atol=1e-7)
    total, g = loss_and_grad(robot, q, target, cfg)
    assert_grad_matches_fd(g, central_fd(robot, q, target, cfg))
    # Only the orientation weight: the gradient is ~0 at the identity (a minimum of eps_o^2).
    cfg_o = LossConfig(kind=kind, alpha=0.0, beta=1.0, gamma=0.0)
    _, g_o = loss_and_grad(robot, q, target, cfg_o)
    assert torch.isfinite(g_o).all() and float(g_o.abs().max()) < 1e-12


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("degenerate", ["elbow_at_shoulder", "hand_at_elbow", "both"])
def test_gradient_matches_finite_differences_zero_length_human_segments(robot, kind, degenerate):
    gen = torch.Generator().manual_seed(9)
    N = 5
    q = robot.random_q(N, gen)
    t = random_targets(robot, N, gen)
    s, e, h = t.p_shoulder_m, t.p_elbow_m, t.p_hand_m
    if degenerate in ("elbow_at_shoulder", "both"):
        e = s.clone()
    if degenerate in ("hand_at_elbow", "both"):
        h = e.clone()
    target = HumanFrames(s, e, h, t.quat_hand_xyzw)
    cfg = LossConfig(kind=kind)
    total, g = loss_and_grad(robot, q, target, cfg)
    assert torch.isfinite(total).all()
    assert_grad_matches_fd(g, central_fd(robot, q, target, cfg))


@pytest.mark.parametrize("kind", KINDS)
def test_gradient_finite_with_degenerate_robot_and_human(robot, kind):
    # Everything collapsed at once: human arm a single point, at the robot's own shoulder.
    gen = torch.Generator().manual_seed(10)
    q = robot.random_q(3, gen)
    own = fk_targets(robot, q)
    s = own.p_shoulder_m
    target = HumanFrames(s, s.clone(), s.clone(), own.quat_hand_xyzw)
    total, g = loss_and_grad(robot, q, target, LossConfig(kind=kind))
    assert torch.isfinite(total).all() and torch.isfinite(g).all()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("field", ["p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw"])
def test_nan_target_gives_nan_loss_in_that_frame_only(robot, kind, field):
    # A bad landmark must surface as NaN, never as a plausible finite loss.
    gen = torch.Generator().manual_seed(13)
    q = robot.random_q(3, gen)
    t = random_targets(robot, 3, gen)
    fields = {n: getattr(t, n).clone() for n in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")}
    fields[field][1, 0] = float("nan")
    total = ocra_loss(robot, q, HumanFrames(**fields), LossConfig(kind=kind)).total
    assert torch.isnan(total[1])
    assert torch.isfinite(total[[0, 2]]).all()


def test_exact_match(robot):
    gen = torch.Generator().manual_seed(11)
    N = 6
    q = robot.random_q(N, gen)
    target = fk_targets(robot, q)
    # exact kind: loss ~0, gradient ~0 (and central differences agree: a smooth minimum)
    cfg = LossConfig(kind="exact")
    terms = ocra_loss(robot, q, target, cfg)
    assert float(terms.total.max()) < 1e-20
    total, g = loss_and_grad(robot, q, target, cfg)
    assert torch.isfinite(g).all()
    assert float(g.abs().max()) < 1e-9
    fd = central_fd(robot, q, target, cfg)
    assert float(fd.abs().max()) < 1e-6
    # reference kind: biased, clearly above 0 at the truth; gradient finite (not NaN).
    cfg_r = LossConfig(kind="reference")
    total_r, g_r = loss_and_grad(robot, q, target, cfg_r)
    assert float(total_r.min()) > 1e-4
    assert torch.isfinite(g_r).all()
    # ... and it is not a stationary point of the reference loss (SPEC section 5).
    assert float(g_r.abs().max()) > 1e-4


def test_float32_loss_close_to_float64():
    model, _ = load_robot("rx200")
    gen = torch.Generator().manual_seed(12)
    q = model.random_q(4, gen)
    target = random_targets(model, 4, gen)
    ref = ocra_loss(model, q, target, LossConfig()).total
    m32 = model.to(dtype=torch.float32)
    got = ocra_loss(m32, q.float(), target.to(dtype=torch.float32), LossConfig()).total
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got.double().numpy(), ref.numpy(), rtol=1e-4)
