"""rosbag2 recordings (sqlite3 .db3 or .mcap) without a ROS install, through ``rosbags``.

Reads the tracker's topics (SPEC section 1): ``/human/skeletal_data`` geometry_msgs/PoseArray
(poses[0] shoulder, [1] elbow, [2] hand, the hand orientation in poses[2]) and
``/human/gripper_cmd`` std_msgs/Bool (True = open), and writes retargeted trajectories as
sensor_msgs/JointState. Message times are the header stamps where set, else the bag's
receive times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_dir
from ..targets.human import packed_problems

SKELETON_TOPIC = "/human/skeletal_data"
GRIPPER_TOPIC = "/human/gripper_cmd"
SKELETON_FRAME = "mocap_world"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
BOOL = "std_msgs/msg/Bool"
JOINT_STATE = "sensor_msgs/msg/JointState"


class BagError(ValueError):
    """A bag that cannot be read as a skeleton recording (the message names the bag and the fix)."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def is_bag(path: str | Path) -> bool:
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").exists()) or p.suffix in (".mcap", ".db3")


def _bag_dir(path: Path) -> Path:
    """rosbags reads bag folders; a lone .mcap / .db3 file is read from its folder."""
    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            raise BagError(f"{path}: a folder without metadata.yaml is not a rosbag2 recording")
        return path
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag file or folder")
    if (path.parent / "metadata.yaml").exists():
        return path.parent
    raise BagError(f"{path}: a bare {path.suffix} file without its metadata.yaml; give the bag folder instead")


@dataclass(frozen=True)
class SkeletonRecording:
    t_s: np.ndarray  # (T,) seconds from the first skeleton message
    p_shoulder_m: np.ndarray  # (T, 3), in the message frame
    p_elbow_m: np.ndarray
    p_hand_m: np.ndarray
    quat_hand_xyzw: np.ndarray  # (T, 4)
    gripper_open: np.ndarray | None  # (T,) bool, the last gripper command at each frame; None if no such topic
    # (T,) bool: False for messages that cannot be used: fewer than 3 poses or the wrong frame
    # (NaN rows, counted in ``problems``), or an arm that packed_problems rejects (non-finite,
    # zero-length or implausibly long segments, absurd positions, bad quaternion)
    valid: np.ndarray
    problems: tuple[str, ...]  # one line per kind of unusable message (fewer than 3 poses, wrong frame)


def skeleton_row(msg, frame_id: str | None = SKELETON_FRAME) -> tuple[np.ndarray, str | None]:
    """One PoseArray -> ``(13 float64 packed as HumanFrames.packed(), None)``, or
    ``(13 NaN, problem)`` when it has fewer than 3 poses or another frame_id than ``frame_id``
    (None accepts any). The arm itself is checked later, by ``packed_problems``."""
    if len(msg.poses) < 3:
        return np.full(13, math.nan), f"fewer than 3 poses ({len(msg.poses)})"
    if frame_id is not None and msg.header.frame_id != frame_id:
        return np.full(13, math.nan), f"frame_id {msg.header.frame_id!r} instead of {frame_id!r}"
    p = [msg.poses[i].position for i in range(3)]
    o = msg.poses[2].orientation
    return np.array([*(c for v in p for c in (v.x, v.y, v.z)), o.x, o.y, o.z, o.w], dtype=np.float64), None


def read_skeleton_bag(
    path: str | Path,
    skeleton_topic: str = SKELETON_TOPIC,
    gripper_topic: str = GRIPPER_TOPIC,
    frame_id: str | None = SKELETON_FRAME,
) -> SkeletonRecording:
    """All skeleton messages of a bag, in time order; unusable ones are NaN rows with ``valid`` False."""
    from rosbags.highlevel import AnyReader

    bag = _bag_dir(Path(path))
    try:
        reader = AnyReader([bag], default_typestore=_typestore())
        reader.open()
    except Exception as exc:  # rosbags raises its own errors for corrupt metadata / storage
        raise BagError(f"{bag}: cannot open the rosbag2 recording ({type(exc).__name__}: {exc})") from exc
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if skeleton_topic not in topics:
            raise BagError(
                f"{bag}: no topic {skeleton_topic!r}; the bag has {sorted(topics) or 'no topics'} "
                "(pass the skeleton topic name)"
            )
        if topics[skeleton_topic] != POSE_ARRAY:
            raise BagError(f"{bag}: topic {skeleton_topic!r} is {topics[skeleton_topic]}, expected {POSE_ARRAY}")
        rows, stamps, ok, why = [], [], [], {}
        grip_t, grip_v = [], []
        conns = [c for c in reader.connections if c.topic in (skeleton_topic, gripper_topic)]
        k = 0
        for conn, t_ns, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise BagError(f"{bag}: message {k} on {conn.topic} does not deserialise ({exc})") from exc
            k += 1
            if conn.topic == gripper_topic:
                if conn.msgtype == BOOL:
                    grip_t.append(t_ns)
                    grip_v.append(bool(msg.data))
                continue
            st = msg.header.stamp
            stamp_ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
            stamps.append(stamp_ns if stamp_ns > 0 else t_ns)
            row, problem = skeleton_row(msg, frame_id)
            if problem:
                why[problem.split(" (")[0]] = why.get(problem.split(" (")[0], 0) + 1
            rows.append(row)
            ok.append(problem is None)
    finally:
        reader.close()
    if not rows:
        raise BagError(f"{bag}: topic {skeleton_topic!r} has no messages")
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    t_ns = np.asarray(stamps, dtype=np.int64)[order]
    a = np.stack(rows)[order]
    bad_arm = np.zeros(len(a), dtype=bool)
    for _, mask in packed_problems(a):
        bad_arm |= mask
    arm_ok = ~bad_arm
    gripper = None
    if grip_t:
        gt = np.asarray(grip_t, dtype=np.int64)
        go = np.argsort(gt, kind="stable")
        gt, gv = gt[go], np.asarray(grip_v)[go]
        idx = np.searchsorted(gt, t_ns, side="right") - 1
        gripper = np.where(idx >= 0, gv[np.clip(idx, 0, None)], True)  # open until the first command
    return SkeletonRecording(
        t_s=(t_ns - t_ns[0]) / 1e9,
        p_shoulder_m=a[:, 0:3],
        p_elbow_m=a[:, 3:6],
        p_hand_m=a[:, 6:9],
        quat_hand_xyzw=a[:, 9:13],
        gripper_open=gripper,
        valid=np.asarray(ok)[order] & arm_ok,
        problems=tuple(f"{n} message(s) with {what}{_fix_for(what)}" for what, n in why.items()),
    )


def _fix_for(problem: str) -> str:
    if problem.startswith("frame_id"):
        return " (set input.frame_id in the --config file to the bag's frame, or to null to accept any)"
    return ""


def _header(ts, t_ns: int, frame_id: str):
    Time = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    return Header(stamp=Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000)), frame_id=frame_id)


def _storage(storage: str):
    from rosbags.rosbag2 import StoragePlugin

    if storage not in ("mcap", "sqlite3"):
        raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
    return StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3


def _write_bag(path: Path, storage: str, fill) -> Path:
    """Write a bag folder atomically: built beside the target, then renamed into place."""
    from rosbags.rosbag2 import Writer

    with atomic_dir(path) as inner:
        with Writer(inner, version=9, storage_plugin=_storage(storage)) as writer:
            fill(writer)
    return Path(path)


def write_joint_state_bag(
    path: str | Path,
    t_s: np.ndarray,
    joint_names: tuple[str, ...],
    q_rad: np.ndarray,
    valid: np.ndarray,
    topic: str = "/joint_states",
    storage: str = "mcap",
    t0_ns: int = 0,
) -> Path:
    """A bag folder with one sensor_msgs/JointState per valid frame (invalid frames are left out)."""
    ts = _typestore()
    JointState = ts.types[JOINT_STATE]

    def fill(writer) -> None:
        conn = writer.add_connection(topic, JOINT_STATE, typestore=ts)
        for k in np.flatnonzero(valid):
            t_ns = t0_ns + int(round(float(t_s[k]) * 1e9))
            msg = JointState(
                header=_header(ts, t_ns, ""),
                name=list(joint_names),
                position=np.asarray(q_rad[k], dtype=np.float64),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            writer.write(conn, t_ns, ts.serialize_cdr(msg, JOINT_STATE))

    return _write_bag(Path(path), storage, fill)


def write_skeleton_bag(
    path: str | Path,
    t_s: np.ndarray,
    p_shoulder_m: np.ndarray,
    p_elbow_m: np.ndarray,
    p_hand_m: np.ndarray,
    quat_hand_xyzw: np.ndarray,
    gripper_open: np.ndarray | None = None,
    storage: str = "mcap",
    frame_id: str = SKELETON_FRAME,
    t0_ns: int = 1_700_000_000_000_000_000,
) -> Path:
    """A bag of the tracker's topics (as a live session would record it), e.g. for tests and replay."""
    ts = _typestore()
    PoseArray, Pose = ts.types[POSE_ARRAY], ts.types["geometry_msgs/msg/Pose"]
    Point, Quat = ts.types["geometry_msgs/msg/Point"], ts.types["geometry_msgs/msg/Quaternion"]
    Bool = ts.types[BOOL]

    def fill(writer) -> None:
        sk = writer.add_connection(SKELETON_TOPIC, POSE_ARRAY, typestore=ts)
        gr = writer.add_connection(GRIPPER_TOPIC, BOOL, typestore=ts) if gripper_open is not None else None
        last = None
        for k in range(len(t_s)):
            t_ns = t0_ns + int(round(float(t_s[k]) * 1e9))
            ident = Quat(x=0.0, y=0.0, z=0.0, w=1.0)
            poses = [
                Pose(position=Point(x=float(p[k, 0]), y=float(p[k, 1]), z=float(p[k, 2])), orientation=ident)
                for p in (p_shoulder_m, p_elbow_m, p_hand_m)
            ]
            qx, qy, qz, qw = (float(c) for c in quat_hand_xyzw[k])
            poses[2] = Pose(position=poses[2].position, orientation=Quat(x=qx, y=qy, z=qz, w=qw))
            msg = PoseArray(header=_header(ts, t_ns, frame_id), poses=poses)
            writer.write(sk, t_ns, ts.serialize_cdr(msg, POSE_ARRAY))
            if gr is not None and (last is None or bool(gripper_open[k]) != last):
                last = bool(gripper_open[k])
                writer.write(gr, t_ns, ts.serialize_cdr(Bool(data=last), BOOL))

    return _write_bag(Path(path), storage, fill)


def read_joint_state_bag(path: str | Path, topic: str = "/joint_states") -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """``(t_s (N,), joint names, positions (N, dof))`` of a JointState bag (as written above)."""
    from rosbags.highlevel import AnyReader

    bag = _bag_dir(Path(path))
    t, q, names = [], [], None
    with AnyReader([bag], default_typestore=_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f"{bag}: no topic {topic!r}")
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            names = tuple(m.name)
            t.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
            q.append(np.asarray(m.position, dtype=np.float64))
    return np.asarray(t), names or (), np.stack(q) if q else np.zeros((0, 0))
