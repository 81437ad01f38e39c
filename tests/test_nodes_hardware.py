"""ocra_node's action paths against real rclpy action servers, and fake_skeleton_pub as its input.

control_msgs is not on PyPI, so FollowJointTrajectory and GripperCommand cannot be had here.
``ocra_node``'s action code is generic over the action type (``nodes.actions.ActionSpec``);
the driver runs it with ``test_msgs/action/Fibonacci`` (the ``ros2-test`` extra) standing in
for both actions: the goal builder records the real goal content (joint names, positions,
duration, tolerance; gripper position and effort) and sends its index as ``order``, and the
driver's action servers accept, reject or abort goals by plan and execute them for the goal's
duration while publishing simulated joint states. What this cannot cover: the real
control_msgs goal and result messages on the wire (their field filling is tested on stand-in
objects below, ``fill_*_goal``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import run_driver  # noqa: E402

MIN_GOAL_S = 0.3
# Times from the moment the node and fake_skeleton_pub are both up:
SERVER_AT_S = 1.5  # the action servers appear
JOINT_STATES_AT_S = 2.5  # the robot's joint states start
STREAM_STOP_S = 14.0  # fake_skeleton_pub is stopped
END_S = 16.5
REJECT, ABORT = {1}, {3}  # arm goal indices the server rejects / aborts


def driver(out_path: str) -> None:
    import subprocess
    import threading

    import rclpy
    from rclpy.action import ActionServer, GoalResponse
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from test_msgs.action import Fibonacci

    from ocra_torch.nodes.actions import ActionSpec
    from ocra_torch.nodes.ocra_node import OcraNode
    from ocra_torch.robots import load_robot

    model, _ = load_robot("rx200")
    names = list(model.joint_names)
    rec = {"arm_built": [], "grip_built": [], "arm_server": [], "grip_server": [], "cmd": [], "skeleton": [], "replay": []}
    t0 = time.time() + 1e6  # reset once everything is up
    lock = threading.Lock()

    def build_arm(joint_names, q_rad, duration_s, tolerance_s):
        with lock:
            rec["arm_built"].append([time.time() - t0, list(joint_names), [float(v) for v in q_rad], duration_s, tolerance_s])
            return Fibonacci.Goal(order=len(rec["arm_built"]) - 1)

    def build_grip(position, max_effort):
        with lock:
            rec["grip_built"].append([time.time() - t0, position, max_effort])
            return Fibonacci.Goal(order=len(rec["grip_built"]) - 1)

    fake = subprocess.Popen(
        [str(Path(sys.executable).parent / "fake_skeleton_pub"), "--ros-args",
         "-p", "mode:=demo", "-p", "gripper_period_s:=2.0"],
        stdout=sys.stdout, stderr=sys.stderr)
    replay = subprocess.Popen(
        [str(Path(sys.executable).parent / "fake_skeleton_pub"), "--ros-args", "-r", "__node:=replay_pub",
         "-p", "mode:=replay", "-p", f"file:={REPLAY_BVH}", "-p", "skeleton_topic:=/replay/skeletal_data",
         "-p", "gripper_topic:=/replay/gripper", "-p", "state_topic:=/replay/state"],
        stdout=sys.stdout, stderr=sys.stderr) if REPLAY_BVH.is_file() else None
    rclpy.init()
    overrides = [
        Parameter("min_goal_duration_s", value=MIN_GOAL_S),
        Parameter("round_up_goal_duration", value=False),
        Parameter("goal_max_velocity_rad_s", value=2.0),
        Parameter("server_wait_s", value=4.0),
    ]
    ocra = OcraNode(ActionSpec(Fibonacci, build_arm), ActionSpec(Fibonacci, build_grip), parameter_overrides=overrides)
    drv = Node("hw_test_driver")
    group = ReentrantCallbackGroup()
    q_robot = {"q": model.home_q_np() + 0.1, "goal": None}

    def arm_goal_cb(request):
        i = request.order
        with lock:
            rec["arm_server"].append([time.time() - t0, i, "reject" if i in REJECT else "accept"])
        return GoalResponse.REJECT if i in REJECT else GoalResponse.ACCEPT

    active = {"n": 0, "max": 0}

    def arm_execute(handle):
        i = handle.request.order
        with lock:
            _, _, q_goal, duration, _ = rec["arm_built"][i]
            active["n"] += 1
            active["max"] = max(active["max"], active["n"])
        q_from, t_start = q_robot["q"].copy(), time.time()
        q_robot["goal"] = (q_from, np.asarray(q_goal), t_start, duration)
        time.sleep(duration)
        with lock:
            active["n"] -= 1
            rec["arm_server"].append([time.time() - t0, i, "done"])
        if i in ABORT:
            handle.abort()
        else:
            handle.succeed()
        return Fibonacci.Result()

    def grip_execute(handle):
        with lock:
            rec["grip_server"].append([time.time() - t0, handle.request.order])
        handle.succeed()
        return Fibonacci.Result()

    servers = {}

    def start_servers():
        servers["arm"] = ActionServer(drv, Fibonacci, "/joint_impedance_controller/follow_joint_trajectory",
                                      execute_callback=arm_execute, goal_callback=arm_goal_cb, callback_group=group)
        servers["grip"] = ActionServer(drv, Fibonacci, "/gripper_controller/gripper_cmd",
                                       execute_callback=grip_execute, callback_group=group)

    pub_js = drv.create_publisher(JointState, "/joint_states", 10)

    def publish_joint_states():
        if time.time() - t0 < JOINT_STATES_AT_S:
            return
        g = q_robot["goal"]
        if g is not None:
            q_from, q_to, t_start, duration = g
            a = min(1.0, (time.time() - t_start) / max(duration, 1e-6))
            q_robot["q"] = q_from + a * (q_to - q_from)
        msg = JointState(name=names, position=[float(v) for v in q_robot["q"]])
        msg.header.stamp = drv.get_clock().now().to_msg()
        pub_js.publish(msg)

    drv.create_timer(0.02, publish_joint_states, callback_group=group)
    from geometry_msgs.msg import PoseArray
    from std_msgs.msg import Bool

    drv.create_subscription(JointState, "/ocra/commanded_joints", lambda m: rec["cmd"].append([time.time() - t0, list(m.position)]), 100)
    drv.create_subscription(PoseArray, "/human/skeletal_data",
                            lambda m: rec["skeleton"].append([time.time() - t0, m.header.frame_id, len(m.poses),
                                                              [[p.position.x, p.position.y, p.position.z] for p in m.poses]]), 100)
    drv.create_subscription(PoseArray, "/replay/skeletal_data",
                            lambda m: rec["replay"].append([time.time() - t0, m.header.frame_id,
                                                            [[p.position.x, p.position.y, p.position.z] for p in m.poses]]), 100)
    grip_topic = []
    drv.create_subscription(Bool, "/human/gripper_cmd", lambda m: grip_topic.append([time.time() - t0, bool(m.data)]), 100)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(ocra)
    executor.add_node(drv)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        t_wait = time.time()
        while not rec["skeleton"] or (replay is not None and not rec["replay"]):
            if time.time() - t_wait > 60:
                raise RuntimeError("fake_skeleton_pub did not start publishing")
            time.sleep(0.05)
        t0 = time.time()
        rec["skeleton"].clear()
        rec["replay"].clear()
        time.sleep(SERVER_AT_S)
        start_servers()
        time.sleep(STREAM_STOP_S - SERVER_AT_S)
        fake.terminate()
        fake.wait(10)
        rec["stream_stop_s"] = time.time() - t0
        time.sleep(END_S - STREAM_STOP_S)
    finally:
        for p in (fake, replay):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(10)
        ocra.shutdown()
        executor.shutdown()
        spin.join(5.0)
        rclpy.try_shutdown()
    rec.update(max_active=active["max"], gripper_topic=grip_topic, counts=ocra.counts, arm_client=vars_of(ocra.arm),
               joint_names=names, t_end=time.time() - t0)
    Path(out_path).write_text(json.dumps(rec))


def vars_of(client) -> dict:
    return {k: getattr(client, k) for k in ("accepted", "rejected", "succeeded", "failed")}


SHARED = Path(__file__).resolve().parents[2] / "shared"
REPLAY_BVH = SHARED / "motion" / "dataset-1_byebye_active_001.bvh"


# ---------------------------------------------------------------------- tests (pytest process)
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_driver(__file__, tmp_path_factory.mktemp("hw") / "hw.json", timeout_s=300)


def test_goals_wait_for_servers_and_joint_states(run):
    built = run["arm_built"]
    assert built, "no arm goal was sent"
    assert built[0][0] >= JOINT_STATES_AT_S, "a goal was built before the robot's joint states were known"
    assert all(b[0] >= SERVER_AT_S for b in built)
    assert "waiting up to" in run["log"]


def test_one_goal_at_a_time_with_the_timing_rule(run):
    assert run["max_active"] == 1
    for t, names, q, duration, tol in run["arm_built"]:
        assert names == run["joint_names"]
        assert duration >= MIN_GOAL_S and tol == 1.0
    # with wait_for_goal_result, consecutive goals are at least one goal duration apart
    starts = [b[0] for b in run["arm_built"]]
    accepted = [b for b in run["arm_built"] if run["arm_built"].index(b) not in REJECT]
    assert len(accepted) >= 5
    gaps = np.diff(starts)
    durations = np.array([b[3] for b in run["arm_built"][:-1]])
    ok_gap = [g >= d - 0.05 for g, d, i in zip(gaps, durations, range(len(gaps))) if i not in REJECT]
    assert all(ok_gap)


def test_rejected_and_aborted_goals_are_survived(run):
    n = len(run["arm_built"])
    assert n > max(REJECT | ABORT) + 2, "the node stopped sending after a rejection or abort"
    assert "goal rejected" in run["log"] and "aborted" in run["log"]
    assert run["arm_client"]["rejected"] == len(REJECT)
    # only accepted goals are published as commands
    assert run["arm_client"]["accepted"] == len(run["cmd"]) == n - len(REJECT)
    assert run["counts"]["errors"] == 0


def test_gripper_goals_only_on_change(run):
    grip = run["grip_built"]
    assert len(grip) >= 3, "the gripper toggles every second but few goals were sent"
    positions = [g[1] for g in grip]
    assert all(a != b for a, b in zip(positions, positions[1:])), positions
    assert set(positions) <= {0.0, 1.0} and all(g[2] == 50.0 for g in grip)
    assert len(run["grip_server"]) == len(grip)
    # one goal per change of the Bool topic (published every frame), not one per message
    assert len(grip) < len(run["gripper_topic"]) / 5


def test_watchdog_stops_goals_when_the_stream_stops(run):
    stop = run["stream_stop_s"]
    late = [b for b in run["arm_built"] if b[0] > stop + 0.5 + 0.2]
    assert late == []
    assert "watchdog" in run["log"]


def test_fake_skeleton_pub_streams(run):
    sk = run["skeleton"]
    assert len(sk) > 0
    times = np.array([s[0] for s in sk])
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert 25 < rate < 35, f"fake_skeleton_pub published at {rate:.1f} Hz, expected 30"
    assert all(s[1] == "mocap_world" and s[2] == 3 for s in sk)


def test_fake_skeleton_pub_replays_a_bvh(run):
    """Replay of a BVH: every message is a frame of the clip, and they advance in real time."""
    if not REPLAY_BVH.is_file():
        pytest.skip(f"shared motion clip not found at {REPLAY_BVH}")
    rp = run["replay"]
    assert len(rp) > 30
    from ocra_torch.offline.bvh import arm_frames, read_bvh

    t_clip, frames = arm_frames(read_bvh(REPLAY_BVH))
    clip = np.stack([frames.p_shoulder_m.numpy(), frames.p_elbow_m.numpy(), frames.p_hand_m.numpy()], axis=1)
    idx = []
    for _, frame_id, pts in rp:
        assert frame_id == "mocap_world"
        d = np.abs(clip - np.asarray(pts)[None]).max(axis=(1, 2))
        k = int(np.argmin(d))
        assert d[k] < 1e-9, "a replayed skeleton is not a frame of the clip"
        idx.append(k)
    steps = np.diff(idx) % len(clip)  # the clip loops
    assert np.median(steps) == 1  # one clip frame per message at the clip's 30 fps
    elapsed = rp[-1][0] - rp[0][0]
    assert abs(sum(steps) * float(t_clip[1] - t_clip[0]) - elapsed) < 0.5


# ---------------------------------------------------------------------- no ROS traffic
def test_goal_duration_rule():
    from ocra_torch.nodes.control import goal_duration_s

    q_now = np.zeros(3)
    assert goal_duration_s(np.array([0.1, 0.0, 0.0]), q_now, 1.0, 2.0, True) == 2.0
    assert goal_duration_s(np.array([0.0, -2.5, 0.3]), q_now, 1.0, 2.0, True) == 3.0
    assert goal_duration_s(np.array([0.0, -2.5, 0.3]), q_now, 1.0, 2.0, False) == pytest.approx(2.5)
    assert goal_duration_s(np.array([0.0, 0.0, 0.6]), q_now, 2.0, 0.1, False) == pytest.approx(0.3)


def test_goal_filling_on_stand_in_messages():
    pytest.importorskip("rclpy")
    from ocra_torch.nodes.actions import fill_follow_joint_trajectory_goal, fill_gripper_goal

    goal = fill_follow_joint_trajectory_goal(SimpleNamespace(), ["a", "b"], np.array([0.5, -1.0]), 2.25, 1.0)
    assert goal.trajectory.joint_names == ["a", "b"]
    (pt,) = goal.trajectory.points
    assert list(pt.positions) == [0.5, -1.0]
    assert (pt.time_from_start.sec, pt.time_from_start.nanosec) == (2, 250_000_000)
    assert (goal.goal_time_tolerance.sec, goal.goal_time_tolerance.nanosec) == (1, 0)
    g = fill_gripper_goal(SimpleNamespace(command=SimpleNamespace()), 1.0, 50.0)
    assert g.command.position == 1.0 and g.command.max_effort == 50.0


def test_missing_control_msgs_is_a_clear_error():
    pytest.importorskip("rclpy")
    import importlib.util

    if importlib.util.find_spec("control_msgs") is not None:
        pytest.skip("control_msgs is installed here")
    from ocra_torch.nodes.actions import follow_joint_trajectory_spec, gripper_command_spec

    for spec in (follow_joint_trajectory_spec, gripper_command_spec):
        with pytest.raises(ImportError, match="control_msgs is not installed.*ros-jazzy-control-msgs"):
            spec()


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])
