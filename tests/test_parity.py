"""Parity of ocra-torch with the JAX/PyRoki reference (SPEC sections 3-5), in float64.

For every built-in robot (rx200, panda, ur5, so101), the rx200 "reference" chain preset and
every shared URDF (with its EE link and the default chain), both implementations get the
same joint vectors, the same chain-link list, the same targets and the same loss settings
(``kind="reference"``, the robot config's alpha / beta / gamma, k = 10 per metre), and we
compare forward kinematics, the loss and each of its terms, the gradient, whole SLSQP runs
over motion sequences, and our float32 path against the float64 reference.

Data is synthetic. Motion clips (BVH) exist in the shared folder, but ocra-torch has no BVH
reader yet, so the targets here are:

- random in-limit configurations, with targets from the FK of *another* random configuration
  plus a random offset (3 cm per axis) on shoulder, elbow and hand: generic, not exactly
  reachable targets, on which the reference gradient is finite (the main gradient check);
- edge cases: identity orientation error (the target quaternion is the robot's own EE
  quaternion), 180-degree orientation error (exactly, and 1e-6 rad short of it),
  zero-length human segments (elbow == shoulder, hand == elbow), joints exactly at their
  limits, unreachable hands (3x the arm's reach from the shoulder) and exact FK targets
  (the target is the robot's own pose);
- for SLSQP, 60-frame smooth joint streams (``ocra_torch.bench.smooth_stream``) turned into
  targets by the robot's FK, once exactly reachable and once with a smooth offset on the
  human points so that they are not.

Where the gradient cannot be compared entry for entry:
- the reference's gradient is NaN where a distance is exactly 0 (jnp.linalg.norm at 0, and
  the 0/0 projection onto a zero-length segment); ours is finite. Such frames are counted
  and reported, and their loss values are still compared;
- the loss is not differentiable at an exact 180-degree error (|Qd_w| at Qd_w = 0) nor at
  an exact match (a norm at 0): there each side's gradient depends on rounding noise, so
  the tests check what is defined there instead (one-sided gradients; see the tests);
- SLSQP on exactly reachable streams: the default chain's first point is the target
  shoulder at every q, so the reference zeroes NaN gradient entries at every evaluation
  and its path leaves ours; with that sanitisation mirrored on our side the paths agree.

Each reference is built once per robot (it jit-compiles) and is called one frame at a time
(the shapes ``ReferenceOCRA.solve`` uses too), so each jitted function compiles once per
robot. Run with ``-s`` to see the reported counts (non-finite reference gradients per edge
case, SLSQP divergences, float32 errors).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
import pytest
import torch

_PARITY = "parity tests need the 'parity' extra: pip install -e '.[parity]'"
pytest.importorskip("jax", reason=_PARITY)
pytest.importorskip("yourdfpy", reason=_PARITY)
pytest.importorskip("pyroki", reason=_PARITY)

from conftest import SHARED_ROBOT_NAMES  # noqa: E402

from ocra_torch.bench import smooth_stream  # noqa: E402
from ocra_torch.targets.human import HumanFrames  # noqa: E402
from ocra_torch.loss.terms import LossConfig  # noqa: E402
from ocra_torch.loss.objective import fk_targets, ocra_loss  # noqa: E402
from ocra_torch.parity.reference import ReferenceOCRA, ReferenceSettings  # noqa: E402
from ocra_torch.parity.compare import tool_quat_wxyz  # noqa: E402
from ocra_torch.model.robot import RobotModel  # noqa: E402
from ocra_torch.robots import RobotConfig, load_robot  # noqa: E402
from ocra_torch.model.rotations import matrix_to_quat_wxyz, quat_mul_wxyz, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz  # noqa: E402
from ocra_torch.solvers.slsqp import SlsqpConfig, SlsqpSolver  # noqa: E402

F64 = torch.float64
K_PER_M = 10.0

FK_TOL = 1e-10  # m, and quaternion components
LOSS_TOL = 1e-10  # absolute, relative where |value| > 1
GRAD_TOL = 1e-8  # absolute, relative where |value| > 1
SLSQP_Q_TOL = 1e-6  # rad
SLSQP_LOSS_TOL = 1e-8
MIN_COMPARED_FRACTION = 0.9

N_GENERIC = 200
N_EDGE = 12
EDGE_CASES = (
    "identity_orientation",
    "orientation_180",
    "orientation_near_180",
    "elbow_eq_shoulder",
    "hand_eq_elbow",
    "joint_limits",
    "unreachable",
    "exact_match",
)
N_FRAMES = N_GENERIC + N_EDGE * len(EDGE_CASES)  # per robot setup
TARGET_OFFSET_M = 0.03
UNREACHABLE_FACTOR = 3.0
NEAR_180_MARGIN_RAD = 1e-6  # orientation_near_180: a turn of pi - this, where |Qd_w| is smooth
ONE_SIDED_DELTA_RAD = 1e-10  # one-sided gradients at the 180-degree kink: pi - this, about +-axis


# ----------------------------------------------------------------------------- setups
@dataclass(frozen=True)
class Setup:
    id: str
    builtin: str | None = None  # built-in robot name
    chain: str | None = None  # chain preset of the built-in
    shared: str | None = None  # shared robot name (conftest.SHARED_ROBOTS)


SETUPS = (
    Setup("rx200", builtin="rx200"),
    Setup("rx200-reference-chain", builtin="rx200", chain="reference"),
    Setup("panda", builtin="panda"),
    Setup("ur5", builtin="ur5"),
    Setup("so101", builtin="so101"),
    *(Setup(f"shared-{n}", shared=n) for n in SHARED_ROBOT_NAMES),
)


@dataclass
class Case:
    """One robot setup: both implementations, a fixed batch of frames, and the reference outputs."""

    setup: Setup
    model: RobotModel
    cfg: RobotConfig
    loss_cfg: LossConfig
    ref: ReferenceOCRA
    reach_m: float
    q: torch.Tensor  # (N, dof) float64
    target: HumanFrames  # (N,) float64
    labels: np.ndarray  # (N,) 'generic' or an EDGE_CASES name
    ref_R: np.ndarray  # (N, m, 3)
    ref_quat: np.ndarray  # (N, 4) w, x, y, z
    ref_terms: tuple[np.ndarray, ...]  # total, eps_s, eps_o, eps_ee, each (N,)
    ref_value: np.ndarray  # (N,) from value_and_grad
    ref_grad: np.ndarray  # (N, dof)
    turn_axes: dict[str, np.ndarray]  # orientation_180 / _near_180: the EE-frame axis of each frame's turn

    def target_np(self, idx=slice(None)) -> tuple[np.ndarray, ...]:
        t = self.target
        return tuple(a[idx].numpy() for a in (t.p_shoulder_m, t.p_elbow_m, t.p_hand_m, t.quat_hand_xyzw))

    def mask(self, label: str) -> np.ndarray:
        return self.labels == label


_CASES: dict[str, Case] = {}


def _load(setup: Setup, request) -> tuple[RobotModel, RobotConfig]:
    if setup.shared is not None:
        robot = request.getfixturevalue("shared_robot")(setup.shared)  # skips when shared/ is absent
        return load_robot(urdf=robot.urdf, ee_link=robot.ee_link)
    return load_robot(setup.builtin, chain=setup.chain)


def _reference_loss(cfg: RobotConfig) -> tuple[LossConfig, ReferenceSettings]:
    a, b, g = cfg.loss.alpha, cfg.loss.beta, cfg.loss.gamma
    s = SlsqpConfig()
    return (
        LossConfig(kind="reference", alpha=a, beta=b, gamma=g, softmin_k_per_m=K_PER_M),
        ReferenceSettings(
            alpha=a, beta=b, gamma=g, k_per_m=K_PER_M, maxiter_cold=s.maxiter_cold, maxiter_warm=s.maxiter_warm, ftol=s.ftol_for("reference")
        ),
    )


def _own_quat_xyzw(model: RobotModel, q: torch.Tensor) -> torch.Tensor:
    return quat_wxyz_to_xyzw(matrix_to_quat_wxyz(model.fk(q).R_root_ee))


def _finite_limits(model: RobotModel) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint limits, with continuous joints given [-pi, pi] (the range random_q draws from)."""
    lo = torch.where(model.bounded, model.lower, torch.full_like(model.lower, -math.pi))
    hi = torch.where(model.bounded, model.upper, torch.full_like(model.upper, math.pi))
    return lo, hi


def _turn_wxyz(axis: torch.Tensor, angle: float) -> torch.Tensor:
    """(n, 3) unit axes -> (n, 4) quaternions (w, x, y, z) of a turn by ``angle`` about each."""
    w = torch.full((len(axis), 1), math.cos(angle / 2), dtype=F64)
    return torch.cat([w, axis * math.sin(angle / 2)], -1)


def _turned_target_quat(own_xyzw: torch.Tensor, axis: torch.Tensor, angle: float) -> torch.Tensor:
    """own (x) turn(axis, angle), (x, y, z, w): the orientation error is a turn by ``angle``."""
    return quat_wxyz_to_xyzw(quat_mul_wxyz(quat_xyzw_to_wxyz(own_xyzw), _turn_wxyz(axis, angle)))


def _frames(model: RobotModel, reach_m: float, seed: int) -> tuple[torch.Tensor, HumanFrames, np.ndarray, dict]:
    """The fixed batch of (q, target) pairs: N_GENERIC generic frames, then N_EDGE per edge case."""
    g = torch.Generator().manual_seed(seed)
    n = N_FRAMES
    q = model.random_q(n, g)
    other = fk_targets(model, model.random_q(n, g))
    off = lambda: TARGET_OFFSET_M * torch.randn(n, 3, generator=g, dtype=F64)  # noqa: E731
    s, e, h = other.p_shoulder_m + off(), other.p_elbow_m + off(), other.p_hand_m + off()
    quat = other.quat_hand_xyzw.clone()
    labels = np.array(["generic"] * N_GENERIC + [c for c in EDGE_CASES for _ in range(N_EDGE)])
    sel = {c: torch.from_numpy(labels == c) for c in EDGE_CASES}

    # Joints exactly at their limits: all lower, all upper, then per joint lower / upper / free.
    lo, hi = _finite_limits(model)
    k = int(sel["joint_limits"].sum())
    choice = torch.randint(0, 3, (k, model.dof), generator=g)
    choice[0], choice[1] = 0, 1
    choice[2 : k // 2] = choice[2 : k // 2] % 2  # these rows: every joint at a limit
    ql = q[sel["joint_limits"]]
    q[sel["joint_limits"]] = torch.where(choice == 0, lo.expand_as(ql), torch.where(choice == 1, hi.expand_as(ql), ql))

    own = _own_quat_xyzw(model, q)
    m = sel["identity_orientation"]
    quat[m] = own[m]
    axes = {}
    for name in ("orientation_180", "orientation_near_180"):
        m = sel[name]  # a (near) half turn about a random axis of the EE frame
        axis = torch.randn(int(m.sum()), 3, generator=g, dtype=F64)
        axes[name] = axis = axis / axis.norm(dim=-1, keepdim=True)
        if name == "orientation_180":  # own (x) (0, axis), exactly: cos(pi / 2) is not 0 in floating point
            half_turn = torch.cat([torch.zeros_like(axis[:, :1]), axis], -1)
            quat[m] = quat_wxyz_to_xyzw(quat_mul_wxyz(quat_xyzw_to_wxyz(own[m]), half_turn))
        else:
            quat[m] = _turned_target_quat(own[m], axis, math.pi - NEAR_180_MARGIN_RAD)
    m = sel["elbow_eq_shoulder"]
    e[m] = s[m]
    m = sel["hand_eq_elbow"]
    h[m] = e[m]
    m = sel["unreachable"]
    d = h[m] - s[m]
    h[m] = s[m] + UNREACHABLE_FACTOR * reach_m * d / d.norm(dim=-1, keepdim=True)
    m = sel["exact_match"]
    exact = fk_targets(model, q[m])
    s[m], e[m], h[m], quat[m] = exact.p_shoulder_m, exact.p_elbow_m, exact.p_hand_m, exact.quat_hand_xyzw
    return q, HumanFrames(s, e, h, quat), labels, {k: v.numpy() for k, v in axes.items()}


def get_case(setup: Setup, request) -> Case:
    if setup.id not in _CASES:
        model, cfg = _load(setup, request)
        loss_cfg, settings = _reference_loss(cfg)
        ref = ReferenceOCRA(cfg.urdf_path(), model.joint_names, model.chain_links, model.ee_link, settings,
                            q_ee_tool_wxyz=tool_quat_wxyz(model))  # the robot's tool frame, as ours
        reach = model.proportions(n_samples=512).reach_m
        q, target, labels, axes = _frames(model, reach, zlib.crc32(setup.id.encode()))
        case = Case(setup, model, cfg, loss_cfg, ref, reach, q, target, labels, *([None] * 5), axes)
        # One frame per call: the single-frame functions are what ref.solve uses, so each
        # compiles once per robot (a batched call would compile a second set).
        qn, tn = q.numpy(), case.target_np()
        stack = lambda outs: tuple(np.stack(x) for x in zip(*outs))  # noqa: E731
        case.ref_R, case.ref_quat = stack(ref.fk(qn[i]) for i in range(N_FRAMES))
        case.ref_terms = stack(ref.terms(qn[i], *(a[i] for a in tn)) for i in range(N_FRAMES))
        case.ref_value, case.ref_grad = stack(ref.value_and_grad(qn[i], *(a[i] for a in tn)) for i in range(N_FRAMES))
        _CASES[setup.id] = case
    return _CASES[setup.id]


@pytest.fixture(scope="module", params=SETUPS, ids=lambda s: s.id)
def case(request) -> Case:
    return get_case(request.param, request)


# ----------------------------------------------------------------------------- our side
@dataclass
class Ours:
    p_chain: np.ndarray
    quat_wxyz: np.ndarray
    terms: tuple[np.ndarray, ...]
    grad: np.ndarray


def ours(model: RobotModel, q: torch.Tensor, target: HumanFrames, loss_cfg: LossConfig) -> Ours:
    qq = q.detach().clone().requires_grad_(True)
    fk = model.fk(qq)
    terms = ocra_loss(model, qq, target, loss_cfg)
    (g,) = torch.autograd.grad(terms.total.sum(), qq)
    np64 = lambda t: t.detach().to(F64).numpy()  # noqa: E731
    return Ours(np64(fk.p_root_chain), np64(matrix_to_quat_wxyz(fk.R_root_ee)), tuple(np64(t) for t in terms), np64(g))


def quat_err(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame max component error up to sign (q and -q are the same rotation)."""
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


def rel_err(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """|a - ref| / max(1, |ref|): absolute error for values up to 1, relative above."""
    return np.abs(a - ref) / np.maximum(1.0, np.abs(ref))


def sanitised(v: np.ndarray) -> np.ndarray:
    """The reference's sanitisation of the loss value: non-finite -> 1e6."""
    return np.where(np.isfinite(v), v, 1e6)


@pytest.fixture(scope="module")
def ours64():
    cache: dict[str, Ours] = {}

    def get(c: Case) -> Ours:
        if c.setup.id not in cache:
            cache[c.setup.id] = ours(c.model, c.q, c.target, c.loss_cfg)
        return cache[c.setup.id]

    return get


# ----------------------------------------------------------------------------- the setups themselves
def test_settings_are_identical_on_both_sides():
    """The solver budgets and tolerances the parity runs rely on are the same numbers."""
    s, r = SlsqpConfig(), ReferenceSettings()
    assert (s.maxiter_cold, s.maxiter_warm, s.ftol_for("reference")) == (r.maxiter_cold, r.maxiter_warm, r.ftol) == (50, 10, 1e-4)
    assert s.keep_feasible and s.accept_iteration_limit and s.nonfinite_loss == 1e6


def test_case_uses_identical_inputs(case: Case):
    c = case
    assert c.ref.joint_names == c.model.joint_names
    assert c.ref_R.shape == (N_FRAMES, len(c.model.chain_links), 3)
    assert c.q.dtype == F64 and c.target.p_hand_m.dtype == F64
    L, st = c.loss_cfg, c.ref.settings
    assert L.kind == "reference"
    assert (L.alpha, L.beta, L.gamma, L.softmin_k_per_m) == (st.alpha, st.beta, st.gamma, st.k_per_m)
    assert (L.alpha, L.beta, L.gamma) == (c.cfg.loss.alpha, c.cfg.loss.beta, c.cfg.loss.gamma)
    # The same box for bounded joints. Continuous joints (kinova_gen3): ours are unbounded
    # (SPEC section 3), PyRoki gives the reference [-pi, pi]; the frames here stay within
    # [-pi, pi] and the SLSQP runs use robots without continuous joints.
    b = c.model.bounded.numpy()
    np.testing.assert_array_equal(c.ref.lower[b], c.model.lower_np[b])
    np.testing.assert_array_equal(c.ref.upper[b], c.model.upper_np[b])
    assert np.all(c.ref.lower[~b] == -math.pi) and np.all(c.ref.upper[~b] == math.pi)
    assert np.all(np.isinf(c.model.lower_np[~b])) and np.all(np.isinf(c.model.upper_np[~b]))
    lo, hi = (x.numpy() for x in _finite_limits(c.model))
    assert np.all(c.q.numpy() >= lo) and np.all(c.q.numpy() <= hi)


def test_edge_cases_are_what_they_claim(case: Case):
    c = case
    s, e, h, t = c.target_np()
    assert (c.labels == "generic").sum() == N_GENERIC and N_GENERIC >= 200
    eps_o = c.ref_terms[2]
    # atan2 floor of the reference: 2 atan2(sqrt(1e-12), 1) / pi
    assert np.all(eps_o[c.mask("identity_orientation")] <= 2 * math.atan(1e-6) / math.pi + 1e-12)
    assert np.all(eps_o[c.mask("orientation_180")] >= 1 - 1e-9)
    np.testing.assert_allclose(eps_o[c.mask("orientation_near_180")], 1 - NEAR_180_MARGIN_RAD / math.pi, atol=1e-9)
    assert np.all(eps_o[c.mask("generic")] > 1e-3)
    m = c.mask("elbow_eq_shoulder")
    assert np.array_equal(e[m], s[m])
    m = c.mask("hand_eq_elbow")
    assert np.array_equal(h[m], e[m])
    m = c.mask("joint_limits")
    lo, hi = (x.numpy() for x in _finite_limits(c.model))
    at_limit = (c.q.numpy()[m] == lo) | (c.q.numpy()[m] == hi)
    assert at_limit[: N_EDGE // 2].all() and at_limit.mean() > 0.6
    m = c.mask("unreachable")
    np.testing.assert_allclose(np.linalg.norm(h[m] - s[m], axis=-1), UNREACHABLE_FACTOR * c.reach_m, rtol=1e-12)
    # The EE is at most `reach` from the shoulder landmark, so it stays >= 2 reach from such a hand.
    assert np.all(np.linalg.norm(c.ref_R[m, -1] - h[m], axis=-1) >= (UNREACHABLE_FACTOR - 1) * c.reach_m - 1e-3)
    m = c.mask("exact_match")
    assert c.model.chain_links[-1] == c.model.ee_link
    assert np.abs(c.ref_R[m, -1] - h[m]).max() <= 1e-12
    assert np.all(c.ref_terms[3][m] <= 1e-12)


# ----------------------------------------------------------------------------- FK, loss, gradient
def test_fk_matches_reference(case: Case, ours64):
    c, o = case, ours64(case)
    p_err = np.abs(o.p_chain - c.ref_R).max(axis=(1, 2))
    q_err = quat_err(o.quat_wxyz, c.ref_quat)
    np.testing.assert_allclose(np.linalg.norm(c.ref_quat, axis=-1), 1.0, atol=1e-12)
    assert p_err.max() <= FK_TOL, f"chain point error {p_err.max():.3g} m at frame {p_err.argmax()} ({c.labels[p_err.argmax()]})"
    assert q_err.max() <= FK_TOL, f"EE quaternion error {q_err.max():.3g} at frame {q_err.argmax()} ({c.labels[q_err.argmax()]})"


@pytest.mark.parametrize("term", ["total", "eps_s", "eps_o", "eps_ee"])
def test_loss_terms_match_reference(case: Case, ours64, term: str):
    c, o = case, ours64(case)
    i = ["total", "eps_s", "eps_o", "eps_ee"].index(term)
    mine, ref = o.terms[i], c.ref_terms[i]
    assert np.all(np.isfinite(ref)) and np.all(np.isfinite(mine))
    err = rel_err(mine, ref)
    assert err.max() <= LOSS_TOL, f"{term} error {err.max():.3g} at frame {err.argmax()} ({c.labels[err.argmax()]})"
    if term == "total":  # value_and_grad's value is the same loss
        assert rel_err(mine, c.ref_value).max() <= LOSS_TOL


# Frames where the loss is not differentiable in q, so no gradient can be compared exactly:
# exact half turns (a kink of |Qd_w| at Qd_w = 0; test_gradient_at_the_180_degree_kink) and
# exact matches (robot points exactly on the human chain: the cone point of a Euclidean norm;
# test_gradient_at_exact_matches_is_not_defined).
NON_DIFFERENTIABLE = ("orientation_180", "exact_match")


def test_gradient_matches_reference(case: Case, ours64):
    c, o = case, ours64(case)
    assert np.all(np.isfinite(o.grad)), "our gradient must be finite everywhere"
    finite = np.isfinite(c.ref_grad)
    nonfinite_frame = ~finite.all(-1)
    counts = {lab: int(nonfinite_frame[c.mask(lab)].sum()) for lab in ("generic", *EDGE_CASES)}
    print(f"\n[parity] {c.setup.id}: frames with a non-finite reference gradient (of {N_GENERIC} generic, {N_EDGE} per edge case): {counts}")

    smooth = ~np.isin(c.labels, NON_DIFFERENTIABLE)
    strict = finite & smooth[:, None]
    err = np.where(strict, rel_err(o.grad, np.where(strict, c.ref_grad, 0.0)), 0.0)
    worst = np.unravel_index(err.argmax(), err.shape)
    assert err.max() <= GRAD_TOL, f"gradient error {err.max():.3g} at frame {worst[0]} ({c.labels[worst[0]]}), joint {worst[1]}"

    generic = c.mask("generic")
    compared = float((~nonfinite_frame[generic]).mean())
    assert compared >= MIN_COMPARED_FRACTION, f"only {compared:.0%} of the generic frames have a finite reference gradient"
    for lab in ("identity_orientation", "orientation_near_180", "joint_limits", "unreachable"):
        assert counts[lab] < N_EDGE, f"no {lab} frame has a finite reference gradient to compare"
    # Where the reference gradient is not finite its value is, and after its sanitisation
    # (non-finite loss -> 1e6) the loss still agrees with ours.
    assert np.all(np.isfinite(c.ref_value[nonfinite_frame]))
    assert rel_err(sanitised(o.terms[0]), sanitised(c.ref_value)).max() <= LOSS_TOL


def test_reference_gradient_is_nan_where_a_distance_is_exactly_zero(case: Case):
    """jnp.linalg.norm has a NaN gradient at 0, and the reference's 0/0 projection onto a
    zero-length segment, though not selected by its jnp.where, poisons the gradient too."""
    c = case
    nonfinite_frame = ~np.isfinite(c.ref_grad).all(-1)
    for lab in ("elbow_eq_shoulder", "hand_eq_elbow"):
        assert nonfinite_frame[c.mask(lab)].all(), f"{lab}: a zero-length human segment should give NaN"
    # A reference chain point exactly on a human point: that distance is exactly 0.
    s, e, h, _ = c.target_np()
    H = np.stack([s, e, h], 1)  # (N, 3, 3)
    on_point = (c.ref_R[:, :, None, :] == H[:, None, :, :]).all(-1).any((1, 2))
    assert nonfinite_frame[on_point].all()
    print(f"\n[parity] {c.setup.id}: frames with a reference chain point exactly on a target point: {int(on_point.sum())} "
          f"(all with a NaN reference gradient); NaN-gradient frames in all: {int(nonfinite_frame.sum())}/{N_FRAMES}")
    assert not on_point[c.mask("generic")].any()


def test_gradient_at_exact_matches_is_not_defined(case: Case, ours64):
    """At an exact match some distances are 0 or rounding noise (~1e-17 m); the gradient of a
    norm there is 0 (ours, when the distance is exactly 0), NaN (the reference) or the unit
    vector of the noise. So it is not compared; we check that it really is undefined (a
    1e-12 m move of the targets changes it by far more than GRAD_TOL) and that ours is
    finite. The loss itself is compared in test_loss_terms_match_reference."""
    c, o = case, ours64(case)
    m = torch.from_numpy(c.mask("exact_match"))
    t = c.target[m]
    g = torch.Generator().manual_seed(7)
    nudge = lambda a: a + 1e-12 * torch.randn(a.shape, generator=g, dtype=F64)  # noqa: E731
    moved = ours(c.model, c.q[m], t.with_positions(nudge(t.p_shoulder_m), nudge(t.p_elbow_m), nudge(t.p_hand_m)), c.loss_cfg)
    assert np.all(np.isfinite(o.grad[m.numpy()])) and np.all(np.isfinite(moved.grad))
    assert np.abs(moved.grad - o.grad[m.numpy()]).max() > 1e-3
    ref = c.ref_grad[m.numpy()]
    finite = np.isfinite(ref).all(-1)
    differ = int((rel_err(o.grad[m.numpy()][finite], ref[finite]).max(-1) > GRAD_TOL).sum())
    print(f"\n[parity] {c.setup.id}: exact matches: reference gradient finite in {int(finite.sum())}/{int(m.sum())} frames, differing from ours (noise-determined) in {differ}")


def test_gradient_at_the_180_degree_kink(case: Case, ours64):
    """At an exact half turn, Qd_w = 0 and |Qd_w| has a kink: the loss is not differentiable
    there, and which one-sided gradient each side returns depends on the sign of ~1e-17
    rounding noise in Qd_w (and at Qd_w == 0 exactly, torch's abs'(0) = 0 gives the mean of
    the two, jax's abs'(0) = 1 one of them). So here we require: the reference returns one
    of the two one-sided gradients, which we compute from targets turned by pi - delta about
    +axis and -axis; and ours is one of them or their mean, and finite."""
    c, o = case, ours64(case)
    m = c.mask("orientation_180")
    mt = torch.from_numpy(m)
    own = _own_quat_xyzw(c.model, c.q[mt])
    axis = torch.from_numpy(c.turn_axes["orientation_180"])
    sides = []
    for sgn in (1.0, -1.0):
        t = c.target[mt]
        t = HumanFrames(t.p_shoulder_m, t.p_elbow_m, t.p_hand_m, _turned_target_quat(own, sgn * axis, math.pi - ONE_SIDED_DELTA_RAD))
        sides.append(ours(c.model, c.q[mt], t, c.loss_cfg).grad)
    g_plus, g_minus = sides
    assert np.abs(g_plus - g_minus).max() > 1e-3  # the kink is real
    ref = c.ref_grad[m]
    assert np.all(np.isfinite(ref))
    err_ref = np.minimum(rel_err(g_plus, ref).max(-1), rel_err(g_minus, ref).max(-1))
    assert err_ref.max() <= GRAD_TOL, f"reference gradient at the kink is no one-sided gradient ({err_ref.max():.3g})"
    err_ours = np.minimum.reduce([rel_err(o.grad[m], g).max(-1) for g in (g_plus, g_minus, (g_plus + g_minus) / 2)])
    assert err_ours.max() <= GRAD_TOL, f"our gradient at the kink is no one-sided gradient nor their mean ({err_ours.max():.3g})"
    differ = int((rel_err(o.grad[m], ref).max(-1) > GRAD_TOL).sum())
    print(f"\n[parity] {c.setup.id}: at exact 180-degree errors ours and the reference take different sides of the kink in {differ}/{int(m.sum())} frames")


def test_parity_checks_can_fail(request, ours64):
    """The comparisons are sharp enough to see small differences."""
    c = get_case(SETUPS[0], request)
    o = ours64(c)
    bumped = ours(c.model, c.q + 1e-8, c.target, c.loss_cfg)  # 10 nrad on every joint
    assert np.abs(bumped.p_chain - c.ref_R).max() > FK_TOL
    assert quat_err(bumped.quat_wxyz, c.ref_quat).max() > FK_TOL
    L = c.loss_cfg
    for changed in (
        LossConfig(kind="reference", alpha=L.alpha, beta=L.beta, gamma=L.gamma * (1 + 1e-6), softmin_k_per_m=K_PER_M),
        LossConfig(kind="reference", alpha=L.alpha, beta=L.beta, gamma=L.gamma, softmin_k_per_m=K_PER_M * (1 + 1e-6)),
    ):
        other = ours(c.model, c.q, c.target, changed)
        assert rel_err(other.terms[0], c.ref_terms[0]).max() > LOSS_TOL
        finite = np.isfinite(c.ref_grad)
        assert np.where(finite, rel_err(other.grad, np.where(finite, c.ref_grad, 0)), 0).max() > GRAD_TOL
    assert quat_err(o.quat_wxyz[:, [0, 2, 1, 3]], c.ref_quat).max() > FK_TOL


# ----------------------------------------------------------------------------- float32
# float32 ocra-torch (model.to(torch.float32), targets in float32) against the float64
# reference on the 200 generic frames. Measured max errors, worst over the 10 setups (2-core
# CPU, torch 2.13 CPU): FK chain points 2.1e-7 m, EE quaternion 2.5e-7, loss and each term
# 4.4e-7 (absolute; all values < 1), gradient 6.5e-7 (absolute; |g| < 1 here). Asserted
# bounds: about 10x those.
F32_FK_TOL = 2e-6  # m
F32_QUAT_TOL = 3e-6
F32_LOSS_TOL = 5e-6
F32_GRAD_TOL = 7e-6


def test_float32_against_float64_reference(case: Case):
    c = case
    g = c.mask("generic")
    m32 = c.model.to(torch.float32)
    o = ours(m32, c.q[g].to(torch.float32), c.target[torch.from_numpy(g)].to(torch.float32), c.loss_cfg)
    assert np.all(np.isfinite(o.grad))
    p_err = np.abs(o.p_chain - c.ref_R[g]).max()
    q_err = quat_err(o.quat_wxyz, c.ref_quat[g]).max()
    loss_err = max(rel_err(o.terms[i], c.ref_terms[i][g]).max() for i in range(4))
    finite = np.isfinite(c.ref_grad[g])
    grad_err = np.where(finite, rel_err(o.grad, np.where(finite, c.ref_grad[g], 0)), 0).max()
    print(f"\n[parity] {c.setup.id} float32: FK {p_err:.2e} m, quat {q_err:.2e}, loss/terms {loss_err:.2e}, grad {grad_err:.2e}")
    assert p_err <= F32_FK_TOL
    assert q_err <= F32_QUAT_TOL
    assert loss_err <= F32_LOSS_TOL
    assert grad_err <= F32_GRAD_TOL


# ----------------------------------------------------------------------------- SLSQP over motion sequences
STREAM_FRAMES = 60
STREAM_FPS = 30.0


def _stream_targets(model: RobotModel, kind: str, seed: int) -> tuple[torch.Tensor, HumanFrames]:
    q_true = smooth_stream(model, STREAM_FRAMES, STREAM_FPS, seed=seed)
    tg = fk_targets(model, q_true)
    if kind == "offset":  # smooth offsets on the human points: not exactly reachable
        rng = np.random.default_rng(seed)
        t = np.arange(STREAM_FRAMES)[:, None] / STREAM_FPS

        def wave(amp):
            f, ph = rng.uniform(0.2, 0.6, 3), rng.uniform(0, 6, 3)
            return torch.tensor(amp * np.sin(2 * np.pi * f * t + ph), dtype=F64)

        tg = tg.with_positions(tg.p_shoulder_m + wave(0.02), tg.p_elbow_m + wave(0.05), tg.p_hand_m + wave(0.05))
    return q_true, tg


def _target_np(t: HumanFrames) -> tuple[np.ndarray, ...]:
    return tuple(a.numpy() for a in (t.p_shoulder_m, t.p_elbow_m, t.p_hand_m, t.quat_hand_xyzw))


@dataclass
class Lockstep:
    diverged: list  # (frame, max |dq| rad, loss ours - reference)
    max_dq_agree: float
    status_mismatch: int
    loss_ours: np.ndarray
    loss_ref: np.ndarray
    nonfinite_ref_evals: int  # matched runs only: evaluations where the reference gradient had non-finite entries


def _slsqp_lockstep(c: Case, tg: HumanFrames, q0: np.ndarray, match_reference_sanitisation: bool = False) -> Lockstep:
    """Both SLSQPs over a stream, each warm-started from its own previous accepted solution,
    the first frame cold. With ``match_reference_sanitisation`` our gradient entries are
    zeroed wherever the reference's gradient at the same point is non-finite (what the
    reference's sanitisation does to its own), to show that this alone explains a divergence."""
    solver = SlsqpSolver(c.model, c.loss_cfg)
    current: dict = {}
    nonfinite = 0
    if match_reference_sanitisation:
        plain = solver.loss_and_grad

        def matched(x):
            nonlocal nonfinite
            f, g = plain(x)
            _, g_ref = c.ref.value_and_grad(np.asarray(x, dtype=np.float64), *current["target"])
            bad = ~np.isfinite(g_ref)
            nonfinite += bool(bad.any())
            return f, np.where(bad, 0.0, g)

        solver.loss_and_grad = matched  # SlsqpSolver.solve minimises self.loss_and_grad

    qa, qb = q0.copy(), q0.copy()
    out = Lockstep([], 0.0, 0, np.zeros(len(tg)), np.zeros(len(tg)), 0)
    for k in range(len(tg)):
        tk = tg[k]
        current["target"] = _target_np(tk)
        ra = solver.solve(tk, qa, warm=k > 0)
        rb = c.ref.solve(current["target"], qb, warm=k > 0)
        assert np.all(np.isfinite(ra.q_rad)) and np.all(np.isfinite(rb.q_rad))
        # The reference's loss at its own solution is our loss there too.
        f_ours_at_ref = float(ocra_loss(c.model, torch.from_numpy(rb.q_rad), tk, c.loss_cfg).total)
        assert rel_err(np.array(f_ours_at_ref), np.array(rb.loss)) <= LOSS_TOL
        out.loss_ours[k], out.loss_ref[k] = ra.loss, rb.loss
        dq = float(np.abs(ra.q_rad - rb.q_rad).max())
        if dq <= SLSQP_Q_TOL:
            out.max_dq_agree = max(out.max_dq_agree, dq)
            out.status_mismatch += (ra.status, ra.accepted) != (rb.status, rb.accepted)
        else:
            out.diverged.append((k, dq, ra.loss - rb.loss))
        if ra.accepted:
            qa = ra.q_rad
        if rb.accepted:
            qb = rb.q_rad
    out.nonfinite_ref_evals = nonfinite
    return out


def _report(robot: str, stream: str, run: Lockstep) -> str:
    d = [(k, f"{dq:.1e} rad", f"dloss {dl:.1e}") for k, dq, dl in run.diverged]
    return (
        f"SLSQP {robot} {stream}: {len(d)}/{STREAM_FRAMES} frames diverged beyond {SLSQP_Q_TOL} rad {d[:6]}{' ...' if len(d) > 6 else ''}; "
        f"max |dq| on the others {run.max_dq_agree:.1e} rad; status/accepted mismatches there {run.status_mismatch}"
    )


def _assert_lockstep(run: Lockstep) -> None:
    for k, dq, dl in run.diverged:
        assert abs(dl) <= SLSQP_LOSS_TOL * max(1.0, abs(run.loss_ref[k])), (
            f"frame {k}: solutions differ by {dq:.3g} rad and final losses by {dl:.3g}"
        )
    assert run.status_mismatch == 0
    assert len(run.diverged) <= STREAM_FRAMES // 10


def _stream_case(robot: str, stream: str, request) -> tuple[Case, HumanFrames, np.ndarray]:
    c = get_case(next(s for s in SETUPS if s.id == robot), request)
    seed = zlib.crc32(f"{robot}-{stream}".encode()) % 1000
    q_true, tg = _stream_targets(c.model, stream, seed)
    g = torch.Generator().manual_seed(seed)
    q0 = c.model.clamp(q_true[0] + 0.1 * torch.randn(c.model.dof, generator=g, dtype=F64)).numpy()
    return c, tg, q0


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_slsqp_stream_matches_reference(request, robot: str):
    """Human points offset from the robot's own FK: no distance is ever exactly 0, the
    reference gradient is finite along the way, and the two SLSQP paths are the same."""
    c, tg, q0 = _stream_case(robot, "offset", request)
    run = _slsqp_lockstep(c, tg, q0)
    print(f"\n[parity] {_report(robot, 'offset', run)}")
    _assert_lockstep(run)


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_slsqp_reachable_stream_differs_only_by_the_reference_sanitisation(request, robot: str):
    """Targets exactly from the robot's FK. The default chain's first point (rx200
    upper_arm_link, panda panda_link2) lies on the base joint axis and is the target
    shoulder, so its distance to the human chain is exactly 0 at every q: the reference's
    gradient is NaN in the entries of the joints before it, and its sanitisation zeroes
    those entries (the whole gradient of those joints, not just the norm's part). Our
    gradient is finite there, so the plain paths diverge (reported); with the reference's
    sanitisation applied to our gradient the paths are the same."""
    c, tg, q0 = _stream_case(robot, "reachable", request)
    matched = _slsqp_lockstep(c, tg, q0, match_reference_sanitisation=True)
    plain = _slsqp_lockstep(c, tg, q0)
    print(f"\n[parity] {_report(robot, 'reachable (ours as is)', plain)}")
    better = int((plain.loss_ours < plain.loss_ref - SLSQP_LOSS_TOL).sum())
    worse = int((plain.loss_ours > plain.loss_ref + SLSQP_LOSS_TOL).sum())
    print(
        f"[parity]   final loss ours lower in {better}, higher in {worse} frames; median ours {np.median(plain.loss_ours):.3e}, "
        f"reference {np.median(plain.loss_ref):.3e}"
    )
    print(f"[parity] {_report(robot, 'reachable (reference sanitisation matched)', matched)}; "
          f"reference gradient non-finite in {matched.nonfinite_ref_evals} evaluations")
    assert matched.nonfinite_ref_evals > 0
    # Our finite gradient is no worse for it: lower final losses along the stream.
    assert np.median(plain.loss_ours) <= np.median(plain.loss_ref)
    _assert_lockstep(matched)
