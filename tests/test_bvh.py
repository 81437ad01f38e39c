"""BVH reader (ocra_torch.offline.bvh): parsing, FK, errors, and arm extraction on the real clips."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.offline.bvh import (
    JOINT_MAPS,
    BvhError,
    BvhMotion,
    arm_frames,
    detect_joint_map,
    read_bvh,
)
from ocra_torch.model.rotations import quat_xyzw_to_matrix_np

MOTION_DIR = Path(__file__).resolve().parents[2] / "shared" / "motion"

# file stem -> frames, right-wrist range relative to the right shoulder in file axes (X, Y, Z), m (README)
CLIPS = {
    "dataset-1_byebye_active_001": (229, (0.64, 0.51, 0.28)),
    "dataset-1_guide_active_001": (140, (0.37, 0.57, 0.50)),
    "dataset-1_punch_normal_002": (284, (0.18, 0.22, 0.32)),
    "dataset-1_call_normal_001": (171, (0.39, 0.42, 0.44)),
    "dataset-1_slash_normal_001": (402, (0.23, 0.80, 0.46)),
}


# ---------------------------------------------------------------------------- helpers


def _write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rx(d):
    a = math.radians(d)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(d):
    a = math.radians(d)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(d):
    a = math.radians(d)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_R = {"X": _rx, "Y": _ry, "Z": _rz}


def _euler(order: str, angles) -> np.ndarray:
    """Product of axis rotations in the given order, e.g. 'ZXY' -> Rz @ Rx @ Ry."""
    M = np.eye(3)
    for ax, a in zip(order, angles):
        M = M @ _R[ax](a)
    return M


@pytest.fixture(scope="module")
def clips() -> dict[str, BvhMotion]:
    if not MOTION_DIR.is_dir():
        pytest.skip(f"real BVH clips not found: expected the folder {MOTION_DIR} (shared/motion beside the repo)")
    missing = [s for s in CLIPS if not (MOTION_DIR / f"{s}.bvh").is_file()]
    if missing:
        pytest.skip(f"real BVH clips missing from {MOTION_DIR}: {', '.join(missing)}")
    return {s: read_bvh(MOTION_DIR / f"{s}.bvh") for s in CLIPS}


def _np(fr: HumanFrames):
    return [t.numpy() for t in (fr.p_shoulder_m, fr.p_elbow_m, fr.p_hand_m, fr.quat_hand_xyzw)]


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------- FK on hand-written files

THREE_JOINT = """HIERARCHY
ROOT Root
{
  OFFSET 100 200 300
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Mid
  {
    OFFSET 2 0.5 -1
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Tip
    {
      OFFSET 0.25 3 0.75
      CHANNELS 4 Xrotation Yposition Zrotation Yrotation
      End Site
      {
        OFFSET 0 0 1.5
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.04
0 0 0 0 0 0 0 0 0 0 0 0 0
1.5 -2 3 90 0 0 0 0 0 0 7 0 0
-4 5 0.5 33 -71 12.5 140 -20 65 -15 -2.5 80 -170
"""


def test_three_joint_fk_closed_form(tmp_path):
    m = read_bvh(_write(tmp_path, THREE_JOINT))
    assert m.joint_names == ("Root", "Mid", "Tip")
    assert m.parents == (-1, 0, 1)
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
    assert m.channels[2] == ("Xrotation", "Yposition", "Zrotation", "Yrotation")
    assert set(m.end_sites) == {2} and np.array_equal(m.end_sites[2], [0, 0, 1.5])
    assert m.values.shape == (3, 13) and m.frame_time_s == 0.04
    G = m.global_transforms()
    assert G.shape == (3, 3, 4, 4)

    # frame 0: all zero -> the root's position channels (0, 0, 0) replace its OFFSET; no rotation
    assert np.allclose(G[0, :, :3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(G[0, 0, :3, 3], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(G[0, 1, :3, 3], [2, 0.5, -1], atol=1e-12)
    # Tip's Yposition channel (0) replaces the OFFSET's y (3): local t = (0.25, 0, 0.75)
    np.testing.assert_allclose(G[0, 2, :3, 3], [2.25, 0.5, -0.25], atol=1e-12)

    # frame 1: root at (1.5, -2, 3), yaw Ry(90): x -> -z, z -> x; Tip's local t = (0.25, 7, 0.75)
    np.testing.assert_allclose(G[1, 0, :3, 3], [1.5, -2, 3], atol=1e-12)
    np.testing.assert_allclose(G[1, 1, :3, 3], [1.5 - 1, -2 + 0.5, 3 - 2], atol=1e-12)
    np.testing.assert_allclose(G[1, 2, :3, 3], [0.5 + 0.75, -1.5 + 7, 1 - 0.25], atol=1e-12)
    np.testing.assert_allclose(G[1, 2, :3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)

    # frame 2: general angles against explicitly written products in each joint's channel order
    R0 = _euler("YXZ", (33, -71, 12.5))
    R1 = _euler("ZXY", (140, -20, 65))
    R2 = _euler("XZY", (-15, 80, -170))
    t0 = np.array([-4, 5, 0.5])
    p1 = t0 + R0 @ [2, 0.5, -1]
    p2 = p1 + R0 @ R1 @ [0.25, -2.5, 0.75]
    np.testing.assert_allclose(G[2, 0, :3, 3], t0, atol=1e-12)
    np.testing.assert_allclose(G[2, 1, :3, 3], p1, atol=1e-12)
    np.testing.assert_allclose(G[2, 2, :3, 3], p2, atol=1e-12)
    np.testing.assert_allclose(G[2, 1, :3, :3], R0 @ R1, atol=1e-12)
    np.testing.assert_allclose(G[2, 2, :3, :3], R0 @ R1 @ R2, atol=1e-12)
    assert np.array_equal(G[:, :, 3], np.broadcast_to([0, 0, 0, 1.0], (3, 3, 4)))
    # rotation order matters: the reversed product is measurably different
    assert np.abs(R0 @ R1 @ R2 - _euler("YZX", (-170, 80, -15))).max() > 0.1
    assert np.abs(G[2, 2, :3, :3] - _euler("ZXY", (12.5, -71, 33)) @ R1 @ R2).max() > 0.1


def test_zero_channel_joint_and_multiple_roots(tmp_path):
    text = """HIERARCHY
ROOT A {
  OFFSET 1 2 3
  CHANNELS 3 Xrotation Yrotation Zrotation
  JOINT B {
    OFFSET 0 0 2
    CHANNELS 0
    End Site { OFFSET 1 0 0 }
  }
}
ROOT C
{
  OFFSET -1 -1 -1
  CHANNELS 3 Xposition Yposition Zposition
}
MOTION
Frames: 1
Frame Time: 0.5
90 0 0 4 5 6
"""
    m = read_bvh(_write(tmp_path, text.replace("\n", "\r\n")))
    assert m.parents == (-1, 0, -1) and m.channels[1] == ()
    G = m.global_transforms()
    np.testing.assert_allclose(G[0, 0, :3, 3], [1, 2, 3], atol=1e-12)  # no position channels: OFFSET
    np.testing.assert_allclose(G[0, 1, :3, 3], [1, 0, 3], atol=1e-12)  # Rx(90): z -> -y
    np.testing.assert_allclose(G[0, 2, :3, 3], [4, 5, 6], atol=1e-12)
    assert m.fps == 2.0 and np.array_equal(m.times_s(), [0.0])


def test_global_transforms_match_per_frame_loop(clips):
    """The vectorised FK equals a plain frame-by-frame recursion on a real clip."""
    m = clips["dataset-1_punch_normal_002"]
    G = m.global_transforms()
    starts = m.channel_starts
    for k in (0, 97, m.n_frames - 1):
        for j in range(m.n_joints):
            t = m.offsets[j].copy()
            R = np.eye(3)
            for c, ch in enumerate(m.channels[j]):
                v = m.values[k, starts[j] + c]
                if ch.endswith("position"):
                    t["XYZ".index(ch[0])] = v
                else:
                    R = R @ _R[ch[0]](v)
            L = np.eye(4)
            L[:3, :3], L[:3, 3] = R, t
            Gp = np.eye(4) if m.parents[j] < 0 else G[k, m.parents[j]]
            np.testing.assert_allclose(G[k, j], Gp @ L, atol=1e-9)


# ---------------------------------------------------------------------------- malformed files

BASE = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.1
0 0 0 0 0 0 0 0 0
1 2 3 10 20 30 40 50 60
"""


def _lines(edit):
    ls = BASE.splitlines()
    edit(ls)
    return "\n".join(ls) + "\n"


def _set(i, s):
    def f(ls):
        ls[i - 1] = s

    return f


def _delete(i):
    return lambda ls: ls.pop(i - 1)


MALFORMED = {
    # name: (text, substrings the message must contain besides the path)
    "empty": ("", ["empty"]),
    "blank": ("\n  \n\n", ["empty"]),
    "no_hierarchy": (_lines(_delete(1)), ["line 1", "HIERARCHY"]),
    "no_motion": (BASE.split("MOTION")[0], ["line 15", "MOTION"]),
    "missing_open_brace": (_lines(_delete(7)), ["line 7", "'{'", "OFFSET"]),
    "missing_close_brace": (_lines(_delete(15)), ["line 14", "'}'", "Hips"]),
    "extra_close_brace": (_lines(_set(15, "} }")), ["line 15", "'}'"]),
    "unknown_channel": (
        _lines(_set(9, "    CHANNELS 3 Zrotation Wrotation Yrotation")),
        ["line 9", "Wrotation", "channel name"],
    ),
    "channel_count": (_lines(_set(9, "    CHANNELS three Zrotation Xrotation Yrotation")), ["line 9", "channel count"]),
    "bad_offset": (_lines(_set(8, "    OFFSET 1 zero 0")), ["line 8", "'zero'", "OFFSET"]),
    "short_offset": (_lines(_set(8, "    OFFSET 1 0")), ["line 9", "OFFSET number"]),
    "no_frames_line": (_lines(_set(17, "Frame: 2")), ["line 17", "Frames"]),
    "no_frame_time": (_lines(_delete(18)), ["line 18", "Frame Time"]),
    "bad_frame_time": (_lines(_set(18, "Frame Time: -0.1")), ["line 18", "positive frame time"]),
    "too_few_values": (_lines(_set(20, "1 2 3 10 20 30 40 50")), ["frame 1", "line 20", "expected 9 values", "got 8"]),
    "too_many_values": (_lines(_set(19, "0 0 0 0 0 0 0 0 0 0")), ["frame 0", "line 19", "expected 9 values", "got 10"]),
    "non_numeric": (_lines(_set(20, "1 2 3 10 abc 30 40 50 60")), ["frame 1", "line 20", "'abc'"]),
    "nan": (_lines(_set(19, "0 0 0 0 nan 0 0 0 0")), ["frame 0", "line 19", "finite", "'nan'"]),
    "inf": (_lines(_set(20, "1 2 3 10 20 30 40 -inf 60")), ["frame 1", "line 20", "finite"]),
    "fewer_frames": (_lines(_set(17, "Frames: 3")), ["frame 2", "Frames: 3", "ends after 2"]),
    "more_frames": (_lines(_set(17, "Frames: 1")), ["frame 1", "line 20", "Frames: 1"]),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_file_errors_name_file_and_place(tmp_path, case):
    text, needles = MALFORMED[case]
    path = _write(tmp_path, text, f"bad_{case}.bvh")
    with pytest.raises(BvhError) as ei:
        read_bvh(path)
    msg = str(ei.value)
    assert str(path) in msg, msg
    for s in needles:
        assert s in msg, f"{s!r} not in {msg!r}"
    assert isinstance(ei.value, ValueError)


def test_base_file_is_valid(tmp_path):
    """The malformed cases are edits of a file that does parse (so each error comes from its edit)."""
    m = read_bvh(_write(tmp_path, BASE))
    assert m.values.shape == (2, 9)
    np.testing.assert_array_equal(m.values[1], [1, 2, 3, 10, 20, 30, 40, 50, 60])


def test_missing_file_is_bvh_error(tmp_path):
    with pytest.raises(BvhError, match="nope.bvh"):
        read_bvh(tmp_path / "nope.bvh")


def test_unknown_joint_map_lists_joints(tmp_path):
    m = read_bvh(_write(tmp_path, BASE))
    with pytest.raises(BvhError) as ei:
        detect_joint_map(m)
    msg = str(ei.value)
    assert "Hips" in msg and "Arm" in msg and "joint_map" in msg and "clip.bvh" in msg
    with pytest.raises(BvhError, match="Hips, Arm"):
        m.joint_index("RightHand")
    with pytest.raises(BvhError, match="Hips, Arm"):
        arm_frames(m, joint_map=dict(JOINT_MAPS["cmu"]))
    with pytest.raises(BvhError, match="bandai, cmu, mixamo"):
        arm_frames(m, joint_map="vicon")


@pytest.mark.parametrize("frame_time", ["1e300", "0", "-0.1", "nan", "inf", "-inf", "1e-5", "11", "0x10"])
def test_implausible_frame_time_is_rejected_with_the_range(tmp_path, frame_time):
    path = _write(tmp_path, _lines(_set(18, f"Frame Time: {frame_time}")))
    with pytest.raises(BvhError) as ei:
        read_bvh(path)
    msg = str(ei.value)
    assert str(path) in msg and "line 18" in msg and repr(frame_time) in msg
    assert "0.0001 to 10 s per frame" in msg


@pytest.mark.parametrize("frame_time", ["0.0001", "0.00833333", "10"])
def test_plausible_frame_times_are_accepted(tmp_path, frame_time):
    m = read_bvh(_write(tmp_path, _lines(_set(18, f"Frame Time: {frame_time}"))))
    assert m.frame_time_s == float(frame_time)


def test_zero_frames_parse_to_an_empty_clip(tmp_path):
    text = BASE.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.1\n"
    m = read_bvh(_write(tmp_path, text))
    assert m.n_frames == 0 and m.values.shape == (0, 9) and m.times_s().shape == (0,)


def test_zero_frames_of_a_real_skeleton_give_zero_arm_frames(clips, tmp_path):
    text = Path(clips["dataset-1_byebye_active_001"].path).read_text()
    text = text[: text.index("MOTION")] + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n"
    t_s, frames = arm_frames(read_bvh(_write(tmp_path, text)))
    assert t_s.shape == (0,) and tuple(frames.batch_shape) == (0,)


def test_huge_frame_count_is_an_error_not_an_allocation(tmp_path):
    path = _write(tmp_path, _lines(_set(17, "Frames: 1000000000000")))
    with pytest.raises(BvhError, match=r"Frames: 1000000000000.*ends after 2"):
        read_bvh(path)


def test_missing_arm_joints_are_named(tmp_path):
    m = read_bvh(_write(tmp_path, BASE))
    with pytest.raises(BvhError) as ei:
        detect_joint_map(m)
    msg = str(ei.value)
    for name in JOINT_MAPS["cmu"].values():
        assert name in msg  # every joint looked for
    assert "not found: RightArm, RightForeArm" in msg and "The joints are: Hips, Arm" in msg
    with pytest.raises(BvhError) as ei:
        arm_frames(m, joint_map="cmu", body_frame="fixed")
    msg = str(ei.value)
    assert "RightArm (right_shoulder), RightForeArm (right_elbow), RightHand (right_wrist)" in msg
    assert "did not find them" in msg and "the joints are: Hips, Arm" in msg


def test_one_missing_arm_joint_is_named_alone(tmp_path):
    names = dict(JOINT_MAPS["cmu"], right_elbow="RightElbowJoint")
    m = read_bvh(_write(tmp_path, _tpose_bvh(names)))
    with pytest.raises(BvhError) as ei:
        arm_frames(m, joint_map="cmu")
    msg = str(ei.value)
    assert "looked for the arm joint(s) RightForeArm (right_elbow) and did not find them" in msg
    assert "RightElbowJoint" in msg  # among the file's joints


# ---------------------------------------------------------------------------- presets on synthetic skeletons


def _tpose_bvh(names: dict[str, str], extra: str = "") -> str:
    """A tiny T-pose skeleton (y up, arms along +-X, facing +Z) with the given arm joint names."""

    def arm(side, sgn):
        return f"""    JOINT {extra}{side}Shoulder
    {{
      OFFSET {sgn * 5} 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT {names[f'{side.lower()}_shoulder']}
      {{
        OFFSET {sgn * 10} 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT {names[f'{side.lower()}_elbow']}
        {{
          OFFSET {sgn * 30} 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT {names[f'{side.lower()}_wrist']}
          {{
            OFFSET {sgn * 25} 0 0
            CHANNELS 3 Zrotation Xrotation Yrotation
            End Site
            {{
              OFFSET {sgn * 8} 0 0
            }}
          }}
        }}
      }}
    }}
"""

    return f"""HIERARCHY
ROOT {extra}Hips
{{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT {extra}Spine
  {{
    OFFSET 0 40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
{arm('Left', 1)}{arm('Right', -1)}  }}
}}
MOTION
Frames: 1
Frame Time: 0.0333333
0 100 0 {' '.join(['0'] * 3 * 10)}
"""


@pytest.mark.parametrize("preset", ["cmu", "mixamo", "bandai"])
def test_detect_presets_and_rest_pose_hand_frame(tmp_path, preset):
    extra = "mixamorig:" if preset == "mixamo" else ""
    m = read_bvh(_write(tmp_path, _tpose_bvh(JOINT_MAPS[preset], extra)))
    assert detect_joint_map(m) == preset
    t, fr = arm_frames(m, body_frame="fixed")
    s, e, h, q = _np(fr)
    # T-pose facing +Z: the right arm points to the actor's right, robot -y; lengths in metres
    np.testing.assert_allclose(e - s, [[0, -0.30, 0]], atol=1e-12)
    np.testing.assert_allclose(h - e, [[0, -0.25, 0]], atol=1e-12)
    np.testing.assert_allclose(s, [[0, -0.15, 1.40]], atol=1e-12)
    H = quat_xyzw_to_matrix_np(q)[0]
    np.testing.assert_allclose(H[:, 0], [0, -1, 0], atol=1e-12)  # along the hand, away from the body
    if preset == "bandai":  # the Bandai rig's convention (back of the right hand = local -Y)
        np.testing.assert_allclose(H[:, 2], [0, 0, -1], atol=1e-12)
    else:  # rest pose palm down: back of the hand up, index side forward
        np.testing.assert_allclose(H[:, 2], [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(H[:, 1], [1, 0, 0], atol=1e-12)
    # forcing the back-of-hand axis
    H2 = quat_xyzw_to_matrix_np(arm_frames(m, body_frame="fixed", hand_back_axis="+z")[1].quat_hand_xyzw.numpy())[0]
    np.testing.assert_allclose(H2[:, 2], [1, 0, 0], atol=1e-12)
    # left arm: mirror image of the right (rest-pose rule: M R M with M = diag(1, -1, 1))
    _, fl = arm_frames(m, side="left", body_frame="fixed")
    assert fl.side == "left"
    sl, el, hl, ql = _np(fl)
    np.testing.assert_allclose(sl, s * [1, -1, 1], atol=1e-12)
    np.testing.assert_allclose(hl, h * [1, -1, 1], atol=1e-12)
    if preset != "bandai":
        M = np.diag([1.0, -1.0, 1.0])
        np.testing.assert_allclose(quat_xyzw_to_matrix_np(ql)[0], M @ H @ M, atol=1e-12)


def test_up_axis_z_matches_rotated_y_up(clips):
    """A y-up clip turned into z-up (+90 deg about X: y -> z, z -> -y) reads the same with up_axis='z'."""
    m = clips["dataset-1_guide_active_001"]
    root = m.channel_starts[m.joint_index("joint_Root")]
    assert m.channels[0][3:] == ("Zrotation", "Xrotation", "Yrotation")
    assert np.all(m.values[:, root:root + 6] == 0), "test assumes the root joint does not move"
    v = m.values.copy()
    v[:, root + 4] = 90.0  # root Xrotation: R = Rx(90)
    mz = m.with_values(v)
    for body in ("fixed", "torso"):
        a, b = _np(arm_frames(m, body_frame=body)[1]), _np(arm_frames(mz, up_axis="z", body_frame=body)[1])
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-9)
    # and reading it with the wrong up axis does change things
    wrong = _np(arm_frames(mz, body_frame="fixed")[1])
    assert np.abs(wrong[2] - a[2]).max() > 0.1


# ---------------------------------------------------------------------------- the real clips


def test_real_clips_parse(clips):
    for stem, (n_frames, _) in CLIPS.items():
        m = clips[stem]
        assert m.n_frames == n_frames, stem
        assert m.values.shape == (n_frames, 132), stem
        assert m.n_joints == 22 and len(m.end_sites) == 5, stem
        assert all(len(c) == 6 for c in m.channels), stem
        assert abs(m.fps - 30.0) < 1e-3, stem
        assert detect_joint_map(m) == "bandai", stem
        assert m.joint_names[m.parents[m.joint_index("UpperArm_R")]] == "Shoulder_R"


def test_real_clips_arm_lengths_and_range(clips):
    for stem, (n_frames, rng) in CLIPS.items():
        m = clips[stem]
        for side in ("right", "left"):
            for body in ("torso", "fixed"):
                t, fr = arm_frames(m, side=side, body_frame=body)
                assert fr.side == side and fr.batch_shape == (n_frames,)
                assert fr.p_hand_m.dtype == torch.float64
                np.testing.assert_allclose(t, np.arange(n_frames) * 0.0333333, atol=1e-12)
                s, e, h, q = _np(fr)
                upper = np.linalg.norm(e - s, axis=1)
                fore = np.linalg.norm(h - e, axis=1)
                assert np.abs(upper - 0.243).max() < 2e-3, (stem, side, upper.min(), upper.max())
                assert np.abs(fore - 0.223).max() < 2e-3, (stem, side, fore.min(), fore.max())
                # the elbow is off the shoulder-wrist line
                assert np.all(upper + fore > np.linalg.norm(h - s, axis=1)), (stem, side)  # min slack ~6e-9 m (byebye)
                assert bool(fr.valid_mask().all())
        # README range of the right wrist relative to the right shoulder, in the file's axes (X, Y, Z);
        # the fixed robot axes are (x, y, z) = (file Z, file X, file Y)
        _, fr = arm_frames(m, body_frame="fixed")
        s, _, h, _ = _np(fr)
        span = np.ptp(h - s, axis=0)[[1, 2, 0]]
        np.testing.assert_allclose(span, rng, atol=0.015, err_msg=stem)


def test_torso_frame_shoulders(clips):
    m = clips["dataset-1_slash_normal_001"]
    r = _np(arm_frames(m, side="right")[1])[0]
    left = _np(arm_frames(m, side="left")[1])[0]
    # origin mid-way between the shoulders, y from right to left shoulder, no forward offset
    np.testing.assert_allclose(r + left, 0, atol=1e-12)
    np.testing.assert_allclose(r[:, 0], 0, atol=1e-12)
    assert np.all(r[:, 1] < -0.05) and np.all(left[:, 1] > 0.05)


def _yaw_and_shift(m: BvhMotion, yaw_deg: float, shift) -> BvhMotion:
    root = m.channel_starts[m.joint_index("joint_Root")]
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert np.all(m.values[:, root:root + 6] == 0), "test assumes the root joint does not move"
    v = m.values.copy()
    v[:, root:root + 3] += shift
    v[:, root + 5] += yaw_deg  # Yrotation about the up axis: R = Ry(yaw)
    return m.with_values(v)


def test_torso_frame_invariant_to_turning_and_walking(clips):
    for stem in ("dataset-1_byebye_active_001", "dataset-1_slash_normal_001"):
        m = clips[stem]
        moved = _yaw_and_shift(m, 90.0, [123.0, -4.5, 678.0])
        for side in ("right", "left"):
            a = _np(arm_frames(m, side=side)[1])
            b = _np(arm_frames(moved, side=side)[1])
            for x, y in zip(a[:3], b[:3]):
                np.testing.assert_allclose(y, x, atol=1e-9)
            dq = np.abs(np.einsum("ti,ti->t", a[3], b[3]))
            np.testing.assert_allclose(dq, 1.0, atol=1e-9)
            fa = _np(arm_frames(m, side=side, body_frame="fixed")[1])
            fb = _np(arm_frames(moved, side=side, body_frame="fixed")[1])
            for x, y in zip(fa[:3], fb[:3]):
                assert np.linalg.norm(x - y, axis=1).min() > 1.0  # the 6.8 m shift moves every frame
            assert np.abs(np.einsum("ti,ti->t", fa[3], fb[3])).min() < 0.9  # a 90 deg yaw moves the quaternion
            # fixed frame: the yaw is exactly a 90 deg turn about robot z of the motion (file +Z -> +X)
            Ry = _ry(90.0)
            A = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
            Rr = A @ Ry @ A.T
            np.testing.assert_allclose(fb[2] - fb[0], (fa[2] - fa[0]) @ Rr.T, atol=1e-9)


def test_hand_quaternion_unit_continuous_and_along_bone(clips):
    for stem, m in clips.items():
        G = m.global_transforms()
        for side, suffix in (("right", "R"), ("left", "L")):
            w = m.joint_index(f"Hand_{suffix}")
            for body in ("fixed", "torso"):
                _, fr = arm_frames(m, side=side, body_frame=body)
                s, e, h, q = _np(fr)
                np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
                assert np.all(np.einsum("ti,ti->t", q[1:], q[:-1]) >= 0), (stem, side, body)
                H = quat_xyzw_to_matrix_np(q)
                np.testing.assert_allclose(H @ np.swapaxes(H, 1, 2), np.broadcast_to(np.eye(3), H.shape), atol=1e-12)
                np.testing.assert_allclose(np.linalg.det(H), 1.0, atol=1e-12)
                # no jumps in the mapping: at most ~60 deg per frame (the fastest real wrist flick, in
                # guide at frame 35, turns 53 deg in one frame)
                assert np.abs(np.einsum("ti,ti->t", q[1:], q[:-1])).min() > 0.85, (stem, side, body)
            # x along the hand bone: wrist -> End Site where the End Site has length, else the forearm's
            # rest direction continued (the wrist OFFSET, in wrist-local axes)
            local = m.end_sites[w] if np.linalg.norm(m.end_sites[w]) > 0 else m.offsets[w]
            bone = _unit(G[:, w, :3, :3] @ local)  # file axes
            A = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
            _, fr = arm_frames(m, side=side, body_frame="fixed")
            H = quat_xyzw_to_matrix_np(fr.quat_hand_xyzw.numpy())
            np.testing.assert_allclose(H[:, :, 0], bone @ A.T, atol=2e-5)  # OFFSETs are off-axis by ~5e-6
            if np.linalg.norm(m.end_sites[w]) > 0:  # the End Site position itself lies on the hand x axis
                tip = (G[:, w] @ np.append(m.end_sites[w], 1.0))[:, :3]
                d = _unit((tip - G[:, w, :3, 3]) @ A.T)
                np.testing.assert_allclose(np.einsum("ti,ti->t", H[:, :, 0], d), 1.0, atol=1e-9)


def test_hand_back_points_as_expected(clips):
    """Physical checks of the hand frame in the torso frame (right hand; y pinky -> index, z back of the hand)."""
    def frames(stem):
        s, e, h, q = _np(arm_frames(clips[stem])[1])
        return h - s, quat_xyzw_to_matrix_np(q)

    # waving good-bye with the hand up: back of the hand towards the actor, index side medial (left)
    d, H = frames("dataset-1_byebye_active_001")
    up = d[:, 2] > 0.25
    assert up.sum() > 50
    assert H[up, 0, 2].mean() < -0.7 and H[up, 1, 1].mean() > 0.5 and H[up, 2, 0].mean() > 0.5
    # the extended straight punches: knuckles (back of the hand) up
    d, H = frames("dataset-1_punch_normal_002")
    out = d[:, 0] > 0.35
    assert out.sum() > 10
    assert H[out, 2, 2].mean() > 0.5
    # hanging arm: back of the right hand lateral (to the right, -y), and of the left hand to the left
    for side, sgn in (("right", -1), ("left", 1)):
        s, e, h, q = _np(arm_frames(clips["dataset-1_call_normal_001"], side=side)[1])
        low = (h - s)[:, 2] < -0.40
        assert low.sum() > 20
        assert sgn * quat_xyzw_to_matrix_np(q)[low, 1, 2].mean() > 0.5


def test_units_and_dtype(clips):
    m = clips["dataset-1_call_normal_001"]
    for body in ("torso", "fixed"):
        cm = _np(arm_frames(m, units="cm", body_frame=body)[1])
        metres = _np(arm_frames(m, units="m", body_frame=body)[1])
        mm = _np(arm_frames(m, units="mm", body_frame=body)[1])
        scale = _np(arm_frames(m, units=0.001, body_frame=body)[1])
        inch = _np(arm_frames(m, units="inch", body_frame=body)[1])
        for a, b, c, d, f in zip(cm[:3], metres[:3], mm[:3], inch[:3], scale[:3]):
            np.testing.assert_array_equal(c, f)
            np.testing.assert_allclose(b, 100 * a, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(c, 0.1 * a, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(d, 2.54 * a, rtol=1e-12, atol=1e-15)
            assert np.abs(b - a).max() > 1.0
        np.testing.assert_allclose(metres[3], cm[3], atol=1e-12)
    f32 = arm_frames(m, dtype=torch.float32)[1]
    assert f32.p_elbow_m.dtype == torch.float32 and f32.quat_hand_xyzw.dtype == torch.float32
    with pytest.raises(ValueError, match="units"):
        arm_frames(m, units="furlong")
    with pytest.raises(ValueError, match="units"):
        arm_frames(m, units=-1.0)
    with pytest.raises(ValueError, match="up_axis"):
        arm_frames(m, up_axis="x")
    with pytest.raises(ValueError, match="body_frame"):
        arm_frames(m, body_frame="world")
    with pytest.raises(ValueError, match="side"):
        arm_frames(m, side="middle")
