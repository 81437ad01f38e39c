"""Tests for ocra_torch.targets.human (HumanFrames: shapes, construction, mirroring, validation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hypothesis import given, settings
from hypothesis import strategies as st

from ocra_torch.targets.human import DEFAULT_PLAUSIBILITY, ArmPlausibility, HumanFrames, frame_problem, packed_problems
from ocra_torch.model.rotations import quat_wxyz_to_matrix, quat_xyzw_to_wxyz

F64 = torch.float64
M = np.diag([1.0, -1.0, 1.0])


def make(batch=(4,), seed=0) -> HumanFrames:
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(*batch, 3, generator=g, dtype=F64)
    e = s + 0.3 * torch.randn(*batch, 3, generator=g, dtype=F64)
    h = e + 0.25 * torch.randn(*batch, 3, generator=g, dtype=F64)
    q = torch.randn(*batch, 4, generator=g, dtype=F64)
    return HumanFrames(s, e, h, q / q.norm(dim=-1, keepdim=True))


def rotmat_xyzw(q: torch.Tensor) -> np.ndarray:
    return quat_wxyz_to_matrix(quat_xyzw_to_wxyz(q)).numpy()


# --------------------------------------------------------------------------- shapes and construction
def test_shapes_and_batch():
    f = make((2, 3))
    assert f.batch_shape == (2, 3)
    assert len(f) == 2
    assert f.side == "right"


@pytest.mark.parametrize(
    "shapes",
    [
        dict(s=(4, 3), e=(4, 3), h=(3, 3), q=(4, 4)),  # batch mismatch
        dict(s=(4, 3), e=(4, 3), h=(4, 3), q=(5, 4)),  # quaternion batch mismatch
        dict(s=(4, 2), e=(4, 3), h=(4, 3), q=(4, 4)),  # not 3-vectors
        dict(s=(4, 3), e=(4, 3), h=(4, 3), q=(4, 3)),  # quaternion not 4-vector
        dict(s=(4, 3), e=(2, 4, 3), h=(4, 3), q=(4, 4)),  # broadcastable is not enough
        dict(s=(3,), e=(3,), h=(3,), q=(4, 4)),
    ],
)
def test_mismatched_shapes_raise(shapes):
    z = lambda k: torch.zeros(shapes[k], dtype=F64)  # noqa: E731
    with pytest.raises(ValueError, match="batch|positions"):
        HumanFrames(z("s"), z("e"), z("h"), z("q"))


def test_bad_side_raises():
    f = make((1,))
    with pytest.raises(ValueError, match="side"):
        HumanFrames(f.p_shoulder_m, f.p_elbow_m, f.p_hand_m, f.quat_hand_xyzw, side="middle")


def test_from_arrays_lists_numpy_tensors():
    s, e, h, q = [0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.2, 0.0], [0.0, 0.0, 0.0, 1.0]
    a = HumanFrames.from_arrays(s, e, h, q)
    b = HumanFrames.from_arrays(np.array(s), np.array(e), np.array(h), np.array(q), side="left")
    c = HumanFrames.from_arrays(torch.tensor(s), torch.tensor(e), torch.tensor(h), torch.tensor(q), dtype=torch.float32)
    for f in (a, b):
        assert f.p_hand_m.dtype == F64 and f.quat_hand_xyzw.dtype == F64
        assert f.batch_shape == ()
        np.testing.assert_array_equal(f.p_hand_m.numpy(), h)
        np.testing.assert_array_equal(f.quat_hand_xyzw.numpy(), q)
    assert a.side == "right" and b.side == "left"
    assert c.p_elbow_m.dtype == torch.float32
    np.testing.assert_array_equal(c.p_elbow_m.numpy(), np.float32(e))
    batched = HumanFrames.from_arrays([s, s], [e, e], [h, h], [q, q])
    assert batched.batch_shape == (2,)
    with pytest.raises(ValueError):
        HumanFrames.from_arrays([s, s], [e], [h, h], [q, q])


def test_indexing():
    f = make((5,))
    one = f[2]
    assert one.batch_shape == ()
    for name in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw"):
        np.testing.assert_array_equal(getattr(one, name).numpy(), getattr(f, name)[2].numpy())
    part = f[1:4]
    assert part.batch_shape == (3,)
    np.testing.assert_array_equal(part.p_hand_m.numpy(), f.p_hand_m[1:4].numpy())
    mask = torch.tensor([True, False, True, False, True])
    sel = f[mask]
    assert sel.batch_shape == (3,)
    np.testing.assert_array_equal(sel.quat_hand_xyzw.numpy(), f.quat_hand_xyzw[[0, 2, 4]].numpy())
    left = HumanFrames(f.p_shoulder_m, f.p_elbow_m, f.p_hand_m, f.quat_hand_xyzw, side="left")
    assert left[0].side == "left"
    f2 = make((2, 3))
    np.testing.assert_array_equal(f2[1, 2].p_elbow_m.numpy(), f2.p_elbow_m[1, 2].numpy())


@pytest.mark.parametrize("dim, expected", [(0, (1, 4)), (1, (4, 1)), (-1, (4, 1)), (-2, (1, 4))])
def test_unsqueeze_counts_batch_axes(dim, expected):
    f = make((4,))
    u = f.unsqueeze(dim)
    assert u.batch_shape == expected
    assert u.p_hand_m.shape == (*expected, 3)
    assert u.quat_hand_xyzw.shape == (*expected, 4)
    np.testing.assert_array_equal(u.p_hand_m.reshape(4, 3).numpy(), f.p_hand_m.numpy())
    np.testing.assert_array_equal(u.quat_hand_xyzw.reshape(4, 4).numpy(), f.quat_hand_xyzw.numpy())


def test_to_dtype():
    f = make((3,)).to(dtype=torch.float32)
    assert f.p_shoulder_m.dtype == torch.float32 and f.quat_hand_xyzw.dtype == torch.float32


# --------------------------------------------------------------------------- mirroring
def test_mirrored_positions_side_and_involution():
    f = make((6,))
    m = f.mirrored()
    assert m.side == "left" and m.mirrored().side == "right"
    for name in ("p_shoulder_m", "p_elbow_m", "p_hand_m"):
        a, b = getattr(f, name).numpy(), getattr(m, name).numpy()
        np.testing.assert_array_equal(b[:, 1], -a[:, 1])
        np.testing.assert_array_equal(b[:, [0, 2]], a[:, [0, 2]])
    mm = m.mirrored()
    for name in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw"):
        np.testing.assert_array_equal(getattr(mm, name).numpy(), getattr(f, name).numpy())


def test_mirrored_rotation_is_M_R_M():
    f = make((20,), seed=3)
    R = rotmat_xyzw(f.quat_hand_xyzw)
    Rm = rotmat_xyzw(f.mirrored().quat_hand_xyzw)
    np.testing.assert_allclose(Rm, M @ R @ M, atol=1e-14)
    # Still a proper rotation, and not the original one (the mirror really acts).
    np.testing.assert_allclose(np.linalg.det(Rm), 1.0, atol=1e-12)
    assert np.abs(Rm - R).max() > 1e-3


def test_mirrored_hand_frame_is_reflected_frame():
    # A hand frame 40 deg about z, at a point with y > 0; the mirrored frame is -40 deg about z.
    a = math.radians(40)
    f = HumanFrames.from_arrays([0, 0.1, 0], [0.3, 0.2, 0], [0.5, 0.3, 0.1], [0, 0, math.sin(a / 2), math.cos(a / 2)])
    m = f.mirrored()
    np.testing.assert_allclose(m.quat_hand_xyzw.numpy(), [0, 0, -math.sin(a / 2), math.cos(a / 2)], atol=1e-15)
    np.testing.assert_array_equal(m.p_hand_m.numpy(), [0.5, -0.3, 0.1])


# --------------------------------------------------------------------------- validation
def good_arm() -> dict:
    return dict(
        s=[0.0, 0.0, 0.0], e=[0.3, 0.0, 0.0], h=[0.3, 0.25, 0.0], q=[0.0, 0.0, 0.0, 1.0]
    )


def batch_with(frame: int, **bad) -> HumanFrames:
    """A batch of 4 good frames (distinct) in which ``frame`` gets the fields in ``bad``."""
    g = good_arm()
    rows = {k: [list(np.add(v, 0.01 * i)) if k != "q" else list(v) for i in range(4)] for k, v in g.items()}
    for k, v in bad.items():
        rows[k][frame] = v
    return HumanFrames.from_arrays(rows["s"], rows["e"], rows["h"], rows["q"])


def test_good_batch_is_valid():
    f = batch_with(0)
    assert f.valid_mask().tolist() == [True] * 4
    f.check()  # does not raise
    assert all(not bool(m.any()) for _, m in f.problems())
    single = HumanFrames.from_arrays(**dict(zip(["shoulder", "elbow", "hand", "quat_xyzw"], good_arm().values())))
    assert single.valid_mask().shape == () and bool(single.valid_mask())
    single.check()


NAN, INF = float("nan"), float("inf")
CASES = [
    ("nan_shoulder", dict(s=[0.0, NAN, 0.0]), "non-finite"),
    ("nan_hand", dict(h=[NAN, NAN, NAN]), "non-finite"),
    ("inf_elbow", dict(e=[INF, 0.0, 0.0]), "non-finite"),
    ("neg_inf_hand", dict(h=[0.3, -INF, 0.0]), "non-finite"),
    ("nan_quat", dict(q=[0.0, 0.0, NAN, 1.0]), "non-finite"),
    ("zero_upper_arm", dict(e=[0.02, 0.02, 0.02]), "zero-length upper arm"),  # e == s of frame 2
    ("zero_forearm", dict(h=[0.32, 0.02, 0.02]), "zero-length forearm"),  # h == e of frame 2
    ("zero_quat", dict(q=[0.0, 0.0, 0.0, 0.0]), "zero hand quaternion"),
    ("unnormalised_quat", dict(q=[0.0, 0.0, 0.0, 2.0]), "unnormalised hand quaternion"),
    ("slightly_unnormalised_quat", dict(q=[0.0, 0.0, 0.0, 1.002]), "unnormalised hand quaternion"),
    # implausible arms (frame 2: s = (0.02, 0.02, 0.02), e = (0.32, 0.02, 0.02), h = (0.32, 0.27, 0.02))
    ("hand_10m_away", dict(h=[10.32, 0.02, 0.02]), "implausibly long forearm"),
    ("long_upper_arm", dict(e=[1.6, 0.02, 0.02]), "implausibly long upper arm"),
    ("huge_hand", dict(h=[1e300, 0.02, 0.02]), "more than 1000 m from the origin"),
    ("elbow_at_9e205", dict(e=[9e205, 0.02, 0.02]), "more than 1000 m from the origin"),
    ("arm_2km_away", dict(s=[2000.02, 0.0, 0.0], e=[2000.32, 0.0, 0.0], h=[2000.32, 0.25, 0.0]), "more than 1000 m"),
]


@pytest.mark.parametrize("name, bad, message", CASES, ids=[c[0] for c in CASES])
def test_each_problem_is_named_with_its_frame(name, bad, message):
    f = batch_with(2, **bad)
    assert f.valid_mask().tolist() == [True, True, False, True]
    with pytest.raises(ValueError) as info:
        f.check()
    text = str(info.value)
    assert message in text
    assert "frame (2,)" in text
    assert "(1 frame(s) affected)" in text
    # Exactly one kind of problem is reported for this frame, and it is the named one.
    flagged = [what for what, mask in f.problems() if bool(mask.any())]
    assert len(flagged) == 1 and message in flagged[0]
    # The same frame on its own.
    with pytest.raises(ValueError, match=message):
        f[2].check()
    f[torch.tensor([0, 1, 3])].check()


def test_segment_length_threshold_is_one_micrometre():
    # Frame 1: s = (0.01, 0.01, 0.01), e = (0.31, 0.01, 0.01), h = (0.31, 0.26, 0.01).
    ok = batch_with(1, e=[0.01 + 2e-6, 0.01, 0.01], h=[0.01 + 4e-6, 0.01, 0.01], q=[0.0, 0.0, 0.0, 1.0005])
    assert ok.valid_mask().tolist() == [True] * 4
    ok.check()
    short_upper = batch_with(1, e=[0.01 + 5e-7, 0.01, 0.01])
    assert short_upper.valid_mask().tolist() == [True, False, True, True]
    with pytest.raises(ValueError, match=r"zero-length upper arm .* at frame \(1,\)"):
        short_upper.check()
    short_fore = batch_with(1, h=[0.31, 0.01 + 5e-7, 0.01])
    assert short_fore.valid_mask().tolist() == [True, False, True, True]
    with pytest.raises(ValueError, match=r"zero-length forearm .* at frame \(1,\)"):
        short_fore.check()


def test_several_bad_frames_in_2d_batch():
    base = batch_with(0)
    s = base.p_shoulder_m.reshape(2, 2, 3).clone()
    e = base.p_elbow_m.reshape(2, 2, 3).clone()
    h = base.p_hand_m.reshape(2, 2, 3).clone()
    q = base.quat_hand_xyzw.reshape(2, 2, 4).clone()
    h[1, 0, 2] = NAN
    q[0, 1] = 0.0
    q[1, 1] = 3.0 * q[1, 1]
    f = HumanFrames(s, e, h, q)
    assert f.valid_mask().tolist() == [[True, False], [False, False]]
    with pytest.raises(ValueError, match=r"non-finite .* at frame \(1, 0\)"):
        f.check()
    masks = dict(f.problems())
    assert masks["a zero hand quaternion"].tolist() == [[False, True], [False, False]]
    unnorm = next(m for what, m in masks.items() if "unnormalised" in what)
    assert unnorm.tolist() == [[False, False], [False, True]]
    # Dropping the first bad frame makes check() report the next problem.
    ok = HumanFrames(s, e, torch.nan_to_num(h, nan=0.5), q)
    with pytest.raises(ValueError, match=r"zero hand quaternion at frame \(0, 1\)"):
        ok.check()


def test_check_reports_first_frame_and_count():
    s = [[0.0, 0.0, 0.0]] * 5
    e = [[0.3, 0.0, 0.0]] * 5
    h = [[0.3, 0.25, 0.0]] * 5
    q = [[0.0, 0.0, 0.0, 1.0]] * 5
    e = [list(x) for x in e]
    e[3] = [0.0, 0.0, 0.0]
    e[1] = [0.0, 0.0, 0.0]
    f = HumanFrames.from_arrays(s, e, h, q)
    assert f.valid_mask().tolist() == [True, False, True, False, True]
    with pytest.raises(ValueError, match=r"upper arm .* at frame \(1,\) \(2 frame\(s\) affected\)"):
        f.check()


# --------------------------------------------------------------------------- plausibility limits
def test_huge_root_positions_are_invalid():
    # the whole arm moved by 1e300: the segments vanish in rounding, the positions are absurd
    g = good_arm()
    f = HumanFrames.from_arrays(*(np.add(g[k], 1e300) for k in "seh"), g["q"])
    flagged = [what for what, mask in f.problems() if bool(mask)]
    assert not bool(f.valid_mask()) and any("1000 m" in w for w in flagged)


def test_default_limits_accept_real_arm_scales():
    # human arms and the robot-scale targets (so101 ~0.11 m ... large cobots ~0.86 m), up to 1.5 m,
    # anywhere within 1 km of the origin
    for upper, fore in ((0.243, 0.223), (0.11, 0.13), (0.425, 0.392), (0.862, 0.728), (1.5, 1.5)):
        f = HumanFrames.from_arrays([500.0, -200.0, 1.0], [500.0 + upper, -200.0, 1.0],
                                    [500.0 + upper, -200.0 + fore, 1.0], [0.0, 0.0, 0.0, 1.0])
        assert bool(f.valid_mask()), (upper, fore)


def test_limits_are_configurable():
    f = batch_with(0)  # upper arms 0.3 m, forearms 0.25 m, coordinates up to 0.30, 0.31, 0.32, 0.33 m
    assert f.valid_mask(ArmPlausibility(max_segment_m=0.28)).tolist() == [False] * 4
    with pytest.raises(ValueError, match=r"implausibly long upper arm \(shoulder-elbow > 0.28 m"):
        f.check(ArmPlausibility(max_segment_m=0.28))
    assert f.valid_mask(ArmPlausibility(max_abs_position_m=0.315)).tolist() == [True, True, False, False]
    near = batch_with(2, e=[0.02 + 2e-3, 0.02, 0.02])  # a 2 mm upper arm
    assert near.valid_mask().tolist() == [True] * 4
    assert near.valid_mask(ArmPlausibility(min_segment_m=0.01)).tolist() == [True, True, False, True]
    wide = batch_with(2, h=[10.32, 0.02, 0.02])
    assert wide.valid_mask(ArmPlausibility(max_segment_m=20.0)).tolist() == [True] * 4


def test_default_limits_are_the_documented_ones():
    assert DEFAULT_PLAUSIBILITY == ArmPlausibility()
    assert (DEFAULT_PLAUSIBILITY.min_segment_m, DEFAULT_PLAUSIBILITY.max_segment_m,
            DEFAULT_PLAUSIBILITY.max_abs_position_m) == (1e-6, 1.5, 1e3)


@pytest.mark.parametrize("kw", [dict(max_segment_m=0.0), dict(min_segment_m=-1.0), dict(max_segment_m=math.nan),
                                dict(max_abs_position_m=0.0), dict(max_segment_m=math.inf), dict(min_segment_m=True)])
def test_bad_limits_are_rejected(kw):
    with pytest.raises(ValueError, match="ArmPlausibility"):
        ArmPlausibility(**kw)


def test_packed_problems_is_vectorised_over_any_batch():
    x = np.tile(batch_with(0).packed()[0], (3, 5, 1))
    x[1, 2, 6] = 50.0  # a hand 50 m out
    masks = dict(packed_problems(x))
    bad = np.zeros((3, 5), dtype=bool)
    bad[1, 2] = True
    np.testing.assert_array_equal(masks["an implausibly long forearm (elbow-hand > 1.5 m; positions must be metres)"], bad)
    assert sum(m for m in masks.values()).max() == 1  # each bad frame named once


_VALUES = st.one_of(st.floats(-2.0, 2.0), st.sampled_from([0.0, 1e-7, -1e-7, 0.5, 1.0, 1.0004, 1.002, 1e3, 1e4, 1e300,
                                                           -1e300, math.inf, -math.inf, math.nan]))


@settings(max_examples=400, deadline=None)
@given(st.lists(_VALUES, min_size=13, max_size=13), st.booleans())
def test_frame_problem_is_packed_problems_on_one_frame(values, near_valid):
    """The live path's one-frame check names the same first problem as the batched one."""
    x = np.asarray(values, dtype=np.float64)
    if near_valid:  # most live frames are valid: perturb a valid one in a few places
        base = batch_with(0).packed()[0]
        keep = np.isfinite(x) & (np.abs(x) < 1.5)
        x = np.where(keep, base, x)
    first = next((what for what, mask in packed_problems(x[None]) if mask[0]), None)
    assert frame_problem(x) == first
    assert frame_problem(x, ArmPlausibility(max_segment_m=0.3)) == next(
        (what for what, mask in packed_problems(x[None], ArmPlausibility(max_segment_m=0.3)) if mask[0]), None)


def test_frame_problem_accepts_a_valid_frame_and_names_each_problem():
    x = batch_with(0).packed()[0]
    assert frame_problem(x) is None
    bad = x.copy(); bad[6] = math.nan  # noqa: E702
    assert frame_problem(bad) == "a non-finite (NaN or inf) value"
    bad = x.copy(); bad[11:13] = 0.0; bad[9:11] = 0.0  # noqa: E702
    assert frame_problem(bad) == "a zero hand quaternion"
    bad = x.copy(); bad[3:6] = bad[0:3]  # noqa: E702
    assert frame_problem(bad) == "a zero-length upper arm (shoulder-elbow < 1e-06 m)"


def test_packed_is_the_fields_side_by_side_in_float64_whatever_their_dtype():
    """packed(): shoulder, elbow, hand, quaternion concatenated along the last axis, as float64
    numpy on the CPU, from float64, float32, mixed and autograd-tracked fields alike; a fresh
    array (writing to it leaves the frames unchanged)."""
    rng = np.random.default_rng(3)
    parts = [rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 4))]
    want = np.concatenate(parts, axis=-1)
    for dtypes in ([torch.float64] * 4, [torch.float32] * 4, [torch.float32, torch.float64, torch.float32, torch.float64]):
        tensors = [torch.tensor(p, dtype=d) for p, d in zip(parts, dtypes)]
        tensors[2].requires_grad_(True)
        frames = HumanFrames(*tensors)
        x = frames.packed()
        assert x.dtype == np.float64 and x.shape == (4, 13)
        tol = 0 if dtypes[0] == torch.float64 and dtypes[2] == torch.float64 else 1e-6
        np.testing.assert_allclose(x, want, rtol=0, atol=tol)
        x[:] = 0.0
        assert float(frames.p_hand_m.detach().abs().sum()) > 0
        np.testing.assert_allclose(frames[1].packed(), want[1], rtol=0, atol=tol)
