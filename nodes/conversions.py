"""Messages <-> library types, in one place for every node.

Skeleton (SPEC section 1): ``geometry_msgs/PoseArray`` in frame ``mocap_world``; poses[0]
shoulder, poses[1] elbow, poses[2] hand (metres); the orientation of poses[2] is the hand
quaternion (x, y, z, w), the others identity.
``/ocra/solve_info``: ``std_msgs/Float64MultiArray`` whose ``layout.dim[0].label`` lists
the field names (``SOLVE_INFO_FIELDS``) in the order of ``data``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ocra_torch.targets.human import DEFAULT_PLAUSIBILITY, ArmPlausibility, HumanFrames

SOLVE_INFO_FIELDS = (
    "ok", "loss", "eps_s", "eps_o", "eps_ee", "ee_error_m", "solve_time_s", "rate_limited", "skeleton_stamp_s",
    # the command decision: 1 when a command went out; the skeleton's age (node clock - stamp) at
    # that decision; since the start, skeletons rejected by their stamp and solutions dropped
    # because their skeleton aged past the limit during the solve
    "sent", "skeleton_age_s", "rejected_stale", "rejected_future", "dropped_late",
    # the multi-hypothesis search: 1 when the stream moved to another IK branch on this solve,
    # the loss of the best other branch tracked (NaN without the search), branch moves since the start
    "switched", "alt_loss", "switches",
)
STAMP_COUNTS = ("rejected_stale", "rejected_future", "dropped_late")


class BadSkeleton(ValueError):
    """A skeleton message that no command may be built from; the text says why."""


def stamp_to_s(stamp: Time) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float) -> Time:
    sec = math.floor(t_s)
    return Time(sec=int(sec), nanosec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


def s_to_duration(t_s: float) -> Duration:
    sec = math.floor(t_s)
    return Duration(sec=int(sec), nanosec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


# ---------------------------------------------------------------------- skeleton
def pose_array_to_frames(msg: PoseArray, frame_id: str, side: str = "right", plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> HumanFrames:
    """A valid skeleton message -> one frame (batch ``()``); raises :class:`BadSkeleton` otherwise
    (``plausible``: the segment and position limits beyond which an arm is corrupt data)."""
    if msg.header.frame_id != frame_id:
        raise BadSkeleton(f"frame_id {msg.header.frame_id!r}, expected {frame_id!r}")
    if len(msg.poses) < 3:
        raise BadSkeleton(f"{len(msg.poses)} pose(s), need 3 (shoulder, elbow, hand)")
    p = [[q.position.x, q.position.y, q.position.z] for q in msg.poses[:3]]
    o = msg.poses[2].orientation
    quat = [o.x, o.y, o.z, o.w]
    frames = HumanFrames.from_arrays(p[0], p[1], p[2], quat, side=side)
    for what, mask in frames.problems(plausible):
        if bool(mask):
            raise BadSkeleton(f"the arm has {what}")
    return frames


def frames_to_pose_array(frames: HumanFrames, frame_id: str, stamp: Time) -> PoseArray:
    """One frame (batch ``()``) -> the skeleton message."""
    msg = PoseArray()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    pts = (frames.p_shoulder_m, frames.p_elbow_m, frames.p_hand_m)
    q = [float(v) for v in frames.quat_hand_xyzw.reshape(4)]
    for k, p in enumerate(pts):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p.reshape(3))
        if k == 2:
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        else:
            pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


# ---------------------------------------------------------------------- joints
def joint_state(names: Sequence[str], q_rad: np.ndarray, stamp: Time) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in q_rad]
    return msg


def positions_by_name(msg: JointState, names: Sequence[str]) -> np.ndarray | None:
    """The positions of ``names`` (in that order) from a JointState, or None when one is missing."""
    index = {n: i for i, n in enumerate(msg.name)}
    if any(n not in index or index[n] >= len(msg.position) for n in names):
        return None
    q = np.array([msg.position[index[n]] for n in names], dtype=np.float64)
    return q if np.all(np.isfinite(q)) else None


def trajectory(names: Sequence[str], q_rad: np.ndarray, time_from_start_s) -> JointTrajectory:
    """A trajectory, header stamp zero = start now: one point (``q_rad`` ``(dof,)``, one time) or
    several (``q_rad`` ``(N, dof)`` at ``time_from_start_s`` ``(N,)``, increasing)."""
    q = np.asarray(q_rad, dtype=np.float64)
    times = np.atleast_1d(np.asarray(time_from_start_s, dtype=np.float64))
    q = q[None] if q.ndim == 1 else q
    if q.shape[0] != times.shape[0] or q.shape[1] != len(names):
        raise ValueError(f"trajectory: {q.shape[0]} points of {q.shape[1]} joints at {times.shape[0]} times for joints {list(names)}")
    msg = JointTrajectory()
    msg.joint_names = list(names)
    msg.points = [JointTrajectoryPoint(positions=[float(v) for v in qk], time_from_start=s_to_duration(float(tk)))
                  for qk, tk in zip(q, times)]  # fmt: skip
    return msg


def group_command(q_rad: np.ndarray) -> Float64MultiArray:
    return Float64MultiArray(data=[float(v) for v in q_rad])


# ---------------------------------------------------------------------- solve info
def solve_info(result, skeleton_stamp_s: float, sent: bool, skeleton_age_s: float, counts: dict[str, int]) -> Float64MultiArray:
    """One solve's report; ``result`` None for a skeleton rejected before solving (loss terms NaN)."""
    nan = math.nan
    values = {
        "ok": 1.0 if result is not None and result.ok else 0.0,
        "loss": nan if result is None else result.loss,
        "eps_s": nan if result is None else result.eps_s,
        "eps_o": nan if result is None else result.eps_o,
        "eps_ee": nan if result is None else result.eps_ee,
        "ee_error_m": nan if result is None else result.ee_error_m,
        "solve_time_s": 0.0 if result is None else result.solve_time_s,
        "rate_limited": 1.0 if result is not None and result.rate_limited else 0.0,
        "skeleton_stamp_s": skeleton_stamp_s,
        "sent": 1.0 if sent else 0.0,
        "skeleton_age_s": skeleton_age_s,
        **{k: float(counts.get(k, 0)) for k in STAMP_COUNTS},
        "switched": 1.0 if result is not None and result.switched else 0.0,
        "alt_loss": nan if result is None else result.alt_loss,
        "switches": float(counts.get("switches", 0)),
    }
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(SOLVE_INFO_FIELDS), size=len(SOLVE_INFO_FIELDS), stride=len(SOLVE_INFO_FIELDS))]
    msg.data = [float(values[k]) for k in SOLVE_INFO_FIELDS]
    return msg


def parse_solve_info(msg: Float64MultiArray) -> dict[str, float]:
    labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else list(SOLVE_INFO_FIELDS)
    return {k: float(v) for k, v in zip(labels, msg.data)}
