"""Property tests (Hypothesis) of every input parser: BVH, CSV and NPZ keypoint tables, rosbag2
skeleton messages, URDF and robot YAML configs.

For any input, mutated from a valid one or made up:
* the parser returns, or raises one of the project's input errors (a ValueError subclass
  such as BvhError / TableError / BagError / ConfigError, or FileNotFoundError) with a
  message; nothing else escapes;
* it returns within a hard time bound (``time_bound``) besides Hypothesis' deadline;
* no frame that comes out marked valid has a non-finite or implausible value (checked here
  against ``ArmPlausibility`` directly, not through ``packed_problems``).

Deterministic (``derandomize=True``, no example database) so CI cannot flake; the whole file
runs in well under a minute.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ocra_torch.model.robot import RobotModel  # noqa: E402
from ocra_torch.offline import table  # noqa: E402
from ocra_torch.offline.bvh import FRAME_TIME_RANGE_S, BvhError, arm_frames, parse_bvh  # noqa: E402
from ocra_torch.offline.inputs import load_clip  # noqa: E402
from ocra_torch.robots import BUILTIN_DIR, RobotConfig, load_config  # noqa: E402
from ocra_torch.targets.human import DEFAULT_PLAUSIBILITY, HumanFrames  # noqa: E402
from time_bound import time_bound  # noqa: E402

HARD_BOUND_S = 20.0  # per example; a parse of these small inputs takes milliseconds


def fuzz_settings(n: int):
    return settings(
        max_examples=n,
        derandomize=True,
        database=None,
        deadline=timedelta(seconds=5),
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


def parse_or_input_error(fn, *args, errors=(ValueError, FileNotFoundError), **kwargs):
    """``fn(*args)`` under the hard bound: its result, or None for an allowed input error."""
    with time_bound(HARD_BOUND_S):
        try:
            return fn(*args, **kwargs)
        except errors as exc:
            assert str(exc).strip(), f"{type(exc).__name__} without a message"
            return None


def assert_valid_frames_are_plausible(frames: HumanFrames) -> None:
    """Every frame marked valid is finite, has segments within the limits, positions within
    ``max_abs_position_m`` and a unit quaternion (an independent restatement of the checks)."""
    lim = DEFAULT_PLAUSIBILITY
    x = frames.packed().reshape(-1, 13)
    v = x[frames.valid_mask().numpy().reshape(-1)]
    assert np.isfinite(v).all(), "a non-finite frame is marked valid"
    assert (np.abs(v[:, :9]) <= lim.max_abs_position_m).all(), "a far-away position is marked valid"
    for a, b, what in ((0, 3, "upper arm"), (3, 6, "forearm")):
        seg = np.linalg.norm(v[:, b : b + 3] - v[:, a : a + 3], axis=1)
        assert (seg >= lim.min_segment_m * (1 - 1e-9)).all(), f"a zero-length {what} is marked valid"
        assert (seg <= lim.max_segment_m * (1 + 1e-9)).all(), f"an implausibly long {what} is marked valid"
    qn = np.linalg.norm(v[:, 9:13], axis=1)
    assert (np.abs(qn - 1) <= 1e-3 + 1e-9).all(), "a bad quaternion is marked valid"


# ---------------------------------------------------------------------------- value strategies
SPECIAL = ["nan", "-nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "0", "-0", "-1", "1e400", "abc", "", "0x10", "1,5"]
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-3.0, max_value=3.0),
    st.sampled_from([0.0, 1e300, -1e300, 9e205, 1e16, 10.0, 1e-7]),
)
tokens = st.one_of(st.sampled_from(SPECIAL), numbers.map(repr), st.text(max_size=6))


def mutate_lines(text: str, data) -> str:
    """A few random line / token edits of ``text``: replace, delete, duplicate, insert."""
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(0, 4), label="n_edits")):
        if not lines:
            break
        i = data.draw(st.integers(0, len(lines) - 1), label="line")
        op = data.draw(st.sampled_from(["token", "token", "token", "delete", "duplicate", "insert"]), label="op")
        if op == "token":
            words = lines[i].split() or [""]
            k = data.draw(st.integers(0, len(words) - 1), label="word")
            words[k] = data.draw(tokens, label="token")
            lines[i] = " ".join(words)
        elif op == "delete":
            lines.pop(i)
        elif op == "duplicate":
            lines.insert(i, lines[i])
        else:
            lines.insert(i, data.draw(st.text(max_size=20), label="inserted"))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- BVH
def _bvh_arm(side: str, sgn: int) -> str:
    return f"""    JOINT {side}Shoulder
    {{
      OFFSET {sgn * 5} 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT {side}Arm
      {{
        OFFSET {sgn * 10} 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT {side}ForeArm
        {{
          OFFSET {sgn * 30} 0 0
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT {side}Hand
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


N_BVH_CH = 6 + 3 + 2 * 4 * 3
BVH_HIERARCHY = f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {{
    OFFSET 0 40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
{_bvh_arm('Left', 1)}{_bvh_arm('Right', -1)}  }}
}}
"""


@st.composite
def bvh_texts(draw):
    n = draw(st.integers(0, 3), label="frames")
    values = st.lists(st.floats(-90, 90), min_size=N_BVH_CH, max_size=N_BVH_CH)
    rows = [" ".join(f"{v:.3f}" for v in draw(values, label="row")) for _ in range(n)]
    bad_times = st.sampled_from(["1e300", "0", "-0.04", "nan", "inf", "1e-5", "11", "1e400"])
    frame_time = draw(st.one_of(st.sampled_from(["0.0333333", "0.008333"]), bad_times, tokens), label="frame_time")
    count = draw(st.one_of(st.just(str(n)), st.just("0"), st.integers(-2, 10**13).map(str), tokens), label="count")
    text = BVH_HIERARCHY + f"MOTION\nFrames: {count}\nFrame Time: {frame_time}\n" + "\n".join(rows) + "\n"
    return mutate_lines(text, draw(st.data()))


@fuzz_settings(60)
@given(text=bvh_texts(), side=st.sampled_from(["right", "left"]), body=st.sampled_from(["torso", "fixed"]))
def test_bvh_parser_fuzz(text, side, body):
    motion = parse_or_input_error(parse_bvh, text, "fuzz.bvh", errors=(BvhError,))
    if motion is None:
        return
    assert motion.values.shape == (motion.n_frames, sum(len(c) for c in motion.channels))
    lo, hi = FRAME_TIME_RANGE_S
    assert lo <= motion.frame_time_s <= hi
    out = parse_or_input_error(arm_frames, motion, side=side, body_frame=body, errors=(BvhError,))
    if out is not None:
        t_s, frames = out
        assert len(t_s) == motion.n_frames and np.isfinite(t_s).all()
        assert_valid_frames_are_plausible(frames)


# ---------------------------------------------------------------------------- keypoint tables
@st.composite
def keypoint_tables(draw, max_frames: int = 6):
    T = draw(st.integers(1, max_frames), label="T")
    t = np.cumsum(draw(st.lists(st.floats(1e-3, 1.0), min_size=T, max_size=T)))
    base = np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.3, 0.25, 0.0, 0.0, 0.0, 0.0, 1.0])
    a = np.tile(base, (T, 1))
    for _ in range(draw(st.integers(0, 6), label="n_values")):
        a[draw(st.integers(0, T - 1)), draw(st.integers(0, 12))] = draw(numbers)
    return table.KeypointTable(t, a[:, 0:3], a[:, 3:6], a[:, 6:9], a[:, 9:13])


@pytest.fixture(scope="module")
def work_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@fuzz_settings(50)
@given(kp=keypoint_tables(), data=st.data())
def test_csv_reader_fuzz(work_dir, kp, data):
    path = table.write_csv(kp, work_dir / "fuzz.csv")
    path.write_text(mutate_lines(path.read_text(), data))
    clip = parse_or_input_error(load_clip, path, errors=(table.TableError,))
    if clip is not None:
        assert np.isfinite(clip.t_s).all() and (np.diff(clip.t_s) > 0).all()
        assert_valid_frames_are_plausible(clip.frames)


NPZ_DTYPES = [np.float64, np.float64, np.float32, np.int64, np.bool_, np.complex128, np.str_, object]


@st.composite
def npz_payloads(draw):
    kp = draw(keypoint_tables())
    arrays = {n: getattr(kp, n) for n in table.NPZ_ARRAYS}
    for _ in range(draw(st.integers(0, 3), label="n_edits")):
        name = draw(st.sampled_from(table.NPZ_ARRAYS + ("gripper_open", "side")), label="array")
        op = draw(st.sampled_from(["dtype", "shape", "scalar", "drop", "value"]), label="op")
        a = np.asarray(arrays.get(name, np.zeros(len(kp.t_s))))
        if op == "dtype":
            dtype = draw(st.sampled_from(NPZ_DTYPES))
            if dtype is object:
                arrays[name] = np.array([None] * a.size, dtype=object)
            else:
                try:
                    arrays[name] = np.array(a.tolist(), dtype=dtype)
                except (ValueError, TypeError, OverflowError):  # e.g. text that is no number: keep it
                    pass
        elif op == "shape":
            arrays[name] = a.reshape(-1)[: draw(st.integers(0, a.size))]
        elif op == "scalar":
            arrays[name] = np.array(draw(st.one_of(numbers, st.text(max_size=5))))
        elif op == "drop":
            arrays.pop(name, None)
        elif a.size and a.dtype.kind in "biuf":
            a = a.astype(np.float64, copy=True)
            a.reshape(-1)[draw(st.integers(0, a.size - 1))] = draw(numbers)
            arrays[name] = a
    return arrays, draw(st.sampled_from(["npz", "npz", "npz", "npy", "junk"]), label="container")


@fuzz_settings(50)
@given(payload=npz_payloads())
def test_npz_reader_fuzz(work_dir, payload):
    arrays, container = payload
    path = work_dir / "fuzz.npz"
    with open(path, "wb") as fh:
        if container == "npz":
            np.savez(fh, **arrays)
        elif container == "npy":  # a plain array under an .npz name
            np.save(fh, np.zeros((4, 3)))
        else:
            fh.write(b"PK\x03\x04 not really a zip")
    clip = parse_or_input_error(load_clip, path, errors=(table.TableError,))
    if clip is not None:
        assert clip.t_s.ndim == 1 and np.isfinite(clip.t_s).all() and (np.diff(clip.t_s) > 0).all()
        assert_valid_frames_are_plausible(clip.frames)


# ---------------------------------------------------------------------------- rosbag2 skeleton messages
from ocra_torch.offline.bag import BagError, _typestore, read_skeleton_bag, skeleton_row, write_skeleton_bag  # noqa: E402

try:
    TS = _typestore()
except ImportError:  # rosbags is in the `ros` extra
    TS = None
needs_rosbags = pytest.mark.skipif(TS is None, reason="rosbags is not installed (pip install 'ocra-torch[ros]')")
GOOD_POSES = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.25, 0.0]]


@st.composite
def pose_arrays(draw):
    PoseArray, Pose = TS.types["geometry_msgs/msg/PoseArray"], TS.types["geometry_msgs/msg/Pose"]
    Point, Quat = TS.types["geometry_msgs/msg/Point"], TS.types["geometry_msgs/msg/Quaternion"]
    Header, Time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    n = draw(st.sampled_from([3, 3, 3, 0, 1, 2, 4]), label="n_poses")
    pts = [list(GOOD_POSES[i % 3]) for i in range(n)]
    quats = [[0.0, 0.0, 0.0, 1.0] for _ in range(n)]
    for _ in range(draw(st.integers(0, 4), label="n_values")) if n else ():
        i = draw(st.integers(0, n - 1))
        target = draw(st.sampled_from([pts, quats]))
        target[i][draw(st.integers(0, len(target[i]) - 1))] = draw(numbers)
    frame = draw(st.sampled_from(["mocap_world", "mocap_world", "camera_link", ""]), label="frame_id")
    poses = [Pose(position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]))
             for p, q in zip(pts, quats)]
    return PoseArray(header=Header(stamp=Time(sec=1, nanosec=0), frame_id=frame), poses=poses)


@needs_rosbags
@fuzz_settings(100)
@given(msg=pose_arrays())
def test_skeleton_message_conversion_fuzz(msg):
    row, problem = parse_or_input_error(skeleton_row, msg, "mocap_world")
    if problem is not None:
        assert np.isnan(row).all()
        return
    frames = HumanFrames.from_arrays(row[0:3], row[3:6], row[6:9], row[9:13])
    assert_valid_frames_are_plausible(frames)


@needs_rosbags
@fuzz_settings(12)
@given(kp=keypoint_tables(max_frames=4), frame_id=st.sampled_from(["mocap_world", "camera_link"]))
def test_skeleton_bag_reader_fuzz(work_dir, kp, frame_id):
    import shutil

    bag = work_dir / "fuzz_bag"
    shutil.rmtree(bag, ignore_errors=True)
    write_skeleton_bag(bag, kp.t_s, kp.p_shoulder_m, kp.p_elbow_m, kp.p_hand_m, kp.quat_hand_xyzw, frame_id=frame_id)
    rec = parse_or_input_error(read_skeleton_bag, bag, errors=(BagError,))
    clip = parse_or_input_error(load_clip, bag, errors=(BagError,))
    assert rec is not None and clip is not None
    assert_valid_frames_are_plausible(clip.frames)
    valid = clip.frames.valid_mask().numpy()
    np.testing.assert_array_equal(rec.valid, valid)  # the reader's own flag agrees with the arm checks
    if frame_id != "mocap_world":
        assert not valid.any() and "frame_id 'camera_link' instead of 'mocap_world'" in clip.notes[0]


# ---------------------------------------------------------------------------- URDF
RX200_URDF = BUILTIN_DIR / "rx200" / "rx200.urdf"
RX200_EE = "rx200/ee_gripper_link"
URDF_ATTRS = {  # element tag -> attributes whose values are fuzzed
    "origin": ("xyz", "rpy"),
    "axis": ("xyz",),
    "limit": ("lower", "upper", "velocity", "effort"),
    "mimic": ("multiplier", "offset"),
}
vectors = st.lists(tokens, min_size=1, max_size=4).map(" ".join)


@st.composite
def urdf_texts(draw):
    root = ET.fromstring(RX200_URDF.read_text())
    links = [e.get("name") for e in root.iter("link")]
    for _ in range(draw(st.integers(1, 4), label="n_edits")):
        op = draw(st.sampled_from(["attr", "attr", "attr", "remove", "duplicate", "extra_joint", "rename"]), label="op")
        if op == "attr":
            tag = draw(st.sampled_from(sorted(URDF_ATTRS)))
            elems = list(root.iter(tag))
            if elems:
                e = draw(st.sampled_from(elems))
                e.set(draw(st.sampled_from(URDF_ATTRS[tag])), draw(st.one_of(tokens, vectors)))
        elif op == "remove":
            removable = ("link", "joint", "parent", "child", "origin", "limit", "axis")
            parents = [(p, c) for p in root.iter() for c in p if c.tag in removable]
            p, c = draw(st.sampled_from(parents))
            p.remove(c)
        elif op == "duplicate":
            kids = [c for c in root if c.tag in ("link", "joint")]
            root.append(ET.fromstring(ET.tostring(draw(st.sampled_from(kids)))))
        elif op == "extra_joint":
            j = ET.SubElement(root, "joint", name=f"extra{draw(st.integers(0, 9))}", type="revolute")
            ET.SubElement(j, "parent", link=draw(st.sampled_from(links + ["ghost"])))
            ET.SubElement(j, "child", link=draw(st.sampled_from(links + ["ghost"])))
            ET.SubElement(j, "limit", lower="-1", upper="1", effort="1", velocity="1")
        else:
            elems = [e for e in root.iter() if e.tag in ("parent", "child")]
            draw(st.sampled_from(elems)).set("link", draw(st.sampled_from(links + ["ghost"])))
    return ET.tostring(root, encoding="unicode")


@fuzz_settings(60)
@given(text=urdf_texts())
def test_urdf_parser_fuzz(text):
    model = parse_or_input_error(RobotModel, text, RX200_EE, errors=(ValueError,))
    if model is None:
        return
    for j in model.path.joints:
        assert np.isfinite(j.T_parent_joint).all() and np.isfinite(j.axis).all()
        if j.type != "fixed":
            assert abs(np.linalg.norm(j.axis) - 1) < 1e-12
    assert not np.isnan(model.lower_np).any() and not np.isnan(model.upper_np).any()
    assert (model.lower_np <= model.upper_np).all() and (model.velocity_np > 0).all()
    import torch

    assert torch.isfinite(model.fk(model.home_q()).p_root_chain).all()


# ---------------------------------------------------------------------------- robot YAML configs
yaml_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(10**400), 10**400), numbers, st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6,
)
CONFIG_KEYS = [f for f in RobotConfig.__dataclass_fields__ if f != "base_dir"] + ["bogus"]


@st.composite
def robot_configs(draw):
    data = dict(yaml.safe_load((BUILTIN_DIR / "rx200.yaml").read_text()))
    data["urdf"] = str(RX200_URDF)
    for _ in range(draw(st.integers(1, 3), label="n_edits")):
        key = draw(st.sampled_from(CONFIG_KEYS), label="key")
        if draw(st.booleans()):
            data.pop(key, None)
        elif key == "fixed_joints":
            bad = st.sampled_from([10**400, math.inf, -math.inf, math.nan, "abc", True, 0.1, "1e-3"])
            joint = draw(st.sampled_from(["waist", "waist", "elbow", "gripper", "nope"]))
            data[key] = {joint: draw(st.one_of(bad, yaml_values))}
        elif key == "loss":
            data[key] = {draw(st.sampled_from(["alpha", "beta", "gamma", "kind", "zeta"])): draw(yaml_values)}
        else:
            data[key] = draw(yaml_values)
    return data


@fuzz_settings(40)
@given(data=robot_configs(), raw=st.booleans())
def test_robot_yaml_config_fuzz(work_dir, data, raw):
    path = work_dir / "fuzz_robot.yaml"
    try:
        path.write_text(yaml.safe_dump(data) if not raw else str(data))
    except (yaml.YAMLError, ValueError):  # not representable as YAML (e.g. a huge int as a key): nothing to test
        return
    cfg = parse_or_input_error(load_config, path)
    if cfg is None:
        return
    model = parse_or_input_error(cfg.build)
    if model is not None:
        assert all(math.isfinite(v) for v in model._b_np)
