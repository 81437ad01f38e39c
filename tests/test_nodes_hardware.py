"""ocra_node's action paths against real rclpy action servers, and fake_skeleton_pub as its input.

control_msgs is not on PyPI, so FollowJointTrajectory and GripperCommand cannot be had here.
``ocra_node``'s action code is generic over the action type (``nodes.actions.ActionSpec``);
the test runs it, in a process of its own as on a robot, with ``test_msgs/action/Fibonacci``
(the ``ros2-test`` extra) standing in for both actions: the goal builders record the real goal
content (joint names, positions, duration, tolerance; gripper position and effort) and an arm
goal carries its duration in milliseconds as ``order``. The driver's action servers accept,
reject or abort goals by plan (by arrival index) and execute each for its duration while
publishing simulated joint states. What this cannot cover: the real control_msgs goal and
result messages on the wire (their field filling is tested on stand-in objects below,
``fill_*_goal``)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import run_driver, stop_process, stop_spinning  # noqa: E402

MIN_GOAL_S = 0.3
# Times from the moment the node and fake_skeleton_pub are both up:
SERVER_AT_S = 1.5  # the action servers appear
JOINT_STATES_AT_S = 2.5  # the robot's joint states start
STREAM_STOP_S = 14.0  # fake_skeleton_pub is stopped
END_S = 16.5
REJECT, ABORT = {1}, {3}  # arm goal indices the server rejects / aborts


def node_main(out_path: str, ros_args: list[str]) -> None:
    """ocra_node in a process of its own, as on a robot, with Fibonacci standing in for both
    actions. The goal builders record the real goal content; an arm goal carries its duration
    in milliseconds as ``order``. The record is written when the node is stopped (SIGINT)."""
    from test_msgs.action import Fibonacci

    from ocra_torch.nodes.actions import ActionSpec
    from ocra_torch.nodes.ocra_node import OcraNode
    from ocra_torch.nodes.runtime import run

    rec = {"arm_built": [], "grip_built": []}
    holder = {}

    def build_arm(joint_names, q_rad, duration_s, tolerance_s):
        """A one-point goal (q_rad (dof,), one duration) or the watchdog's stop (points (N, dof) at (N,) times)."""
        points = np.atleast_2d(q_rad)
        end_s = float(np.max(duration_s))
        rec["arm_built"].append([time.time(), list(joint_names), [float(v) for v in points[-1]], end_s, tolerance_s, len(points)])
        return Fibonacci.Goal(order=int(round(1000 * end_s)))

    def build_grip(position, max_effort):
        rec["grip_built"].append([time.time(), position, max_effort])
        return Fibonacci.Goal(order=len(rec["grip_built"]) - 1)

    def make_node(**kwargs):
        holder["node"] = OcraNode(ActionSpec(Fibonacci, build_arm), ActionSpec(Fibonacci, build_grip), **kwargs)
        return holder["node"]

    make_node.__name__ = "OcraNode"
    try:
        run(make_node, [sys.argv[0], *ros_args])
    finally:
        node = holder.get("node")
        if node is not None:
            rec.update(counts=node.counts, arm_client=vars_of(node.arm), joint_names=list(node.joint_names))
        Path(out_path).write_text(json.dumps(rec))


def driver(out_path: str) -> None:
    """The robot side: action servers (accept, reject or abort by plan, each goal executed for
    its duration), simulated joint states, and recorders; ocra_node and two fake_skeleton_pub
    run as their own processes."""
    import signal
    import subprocess
    import threading

    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.action import ActionServer, GoalResponse
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    from test_msgs.action import Fibonacci

    from ocra_torch.robots import load_robot

    model, _ = load_robot("rx200")
    names = list(model.joint_names)
    rec = {"arm_server": [], "grip_server": [], "cmd": [], "skeleton": [], "replay": []}
    lock = threading.Lock()
    node_json = Path(out_path).with_suffix(".node.json")
    script = str(Path(sys.executable).parent / "fake_skeleton_pub")
    node_proc = subprocess.Popen(
        [sys.executable, __file__, "--node", str(node_json), "--ros-args",
         "-p", f"min_goal_duration_s:={MIN_GOAL_S}", "-p", "round_up_goal_duration:=false",
         "-p", "goal_max_velocity_rad_s:=2.0", "-p", "server_wait_s:=4.0"],
        stdout=sys.stdout, stderr=sys.stderr)
    fake = subprocess.Popen([script, "--ros-args", "-p", "mode:=demo", "-p", "gripper_period_s:=2.0"],
                            stdout=sys.stdout, stderr=sys.stderr)
    replay = subprocess.Popen(
        [script, "--ros-args", "-r", "__node:=replay_pub",
         "-p", "mode:=replay", "-p", f"file:={REPLAY_BVH}", "-p", "skeleton_topic:=/replay/skeletal_data",
         "-p", "gripper_topic:=/replay/gripper", "-p", "state_topic:=/replay/state"],
        stdout=sys.stdout, stderr=sys.stderr) if REPLAY_BVH.is_file() else None
    rclpy.init()
    drv = Node("hw_test_driver")  # recorders and joint states: one thread (rclpy's multi-threaded
    srv = Node("hw_test_servers")  # executor costs ~5x per callback); the servers, whose execute
    group = ReentrantCallbackGroup()  # callbacks block for a goal's duration, get a pool of their own
    robot = {"q": model.home_q_np() + 0.1, "goal": None, "cmd": None}  # goal: (q_from, t_start, duration)
    state = {"t0": None, "goals": 0, "active": 0, "max_active": 0}

    def arm_goal_cb(request):
        with lock:
            i = state["goals"]
            state["goals"] += 1
            rec["arm_server"].append([time.time(), i, "reject" if i in REJECT else "accept", request.order / 1000.0])
        return GoalResponse.REJECT if i in REJECT else GoalResponse.ACCEPT

    def arm_execute(handle):
        duration = handle.request.order / 1000.0
        with lock:
            i = [r[1] for r in rec["arm_server"] if r[2] == "accept"][-1]
            state["active"] += 1
            state["max_active"] = max(state["max_active"], state["active"])
            robot["goal"] = (robot["q"].copy(), time.time(), duration)
        time.sleep(duration)
        with lock:
            state["active"] -= 1
            rec["arm_server"].append([time.time(), i, "done", duration])
        if i in ABORT:
            handle.abort()
        else:
            handle.succeed()
        return Fibonacci.Result()

    def grip_execute(handle):
        with lock:
            rec["grip_server"].append([time.time(), handle.request.order])
        handle.succeed()
        return Fibonacci.Result()

    servers = {}

    def start_servers():
        servers["arm"] = ActionServer(srv, Fibonacci, "/joint_impedance_controller/follow_joint_trajectory",
                                      execute_callback=arm_execute, goal_callback=arm_goal_cb, callback_group=group)
        servers["grip"] = ActionServer(srv, Fibonacci, "/gripper_controller/gripper_cmd",
                                       execute_callback=grip_execute, callback_group=group)

    pub_js = drv.create_publisher(JointState, "/joint_states", 10)

    def publish_joint_states():
        """The simulated arm moves linearly to the commanded joints over each goal's duration."""
        if state["t0"] is None or time.time() - state["t0"] < JOINT_STATES_AT_S:
            return
        with lock:
            g, cmd = robot["goal"], robot["cmd"]
            if g is not None and cmd is not None and cmd[0] >= g[1] - 0.5:
                q_from, t_start, duration = g
                a = min(1.0, (time.time() - t_start) / max(duration, 1e-6))
                robot["q"] = q_from + a * (np.asarray(cmd[1]) - q_from)
            q = robot["q"]
        msg = JointState(name=names, position=[float(v) for v in q])
        msg.header.stamp = drv.get_clock().now().to_msg()
        pub_js.publish(msg)

    def on_cmd(m):
        with lock:
            rec["cmd"].append([time.time(), list(m.position)])
            robot["cmd"] = (time.time(), list(m.position))

    def stamp(m):
        return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec

    drv.create_timer(0.02, publish_joint_states)
    drv.create_subscription(JointState, "/ocra/commanded_joints", on_cmd, 100)
    drv.create_subscription(PoseArray, "/human/skeletal_data",
                            lambda m: rec["skeleton"].append([time.time(), m.header.frame_id, len(m.poses),
                                                              [[p.position.x, p.position.y, p.position.z] for p in m.poses],
                                                              stamp(m)]), 100)
    drv.create_subscription(PoseArray, "/replay/skeletal_data",
                            lambda m: rec["replay"].append([time.time(), m.header.frame_id,
                                                            [[p.position.x, p.position.y, p.position.z] for p in m.poses]]), 100)
    grip_topic = []
    drv.create_subscription(Bool, "/human/gripper_cmd", lambda m: grip_topic.append([time.time(), bool(m.data)]), 100)
    executors = [SingleThreadedExecutor(), MultiThreadedExecutor(num_threads=3)]
    executors[0].add_node(drv)
    executors[1].add_node(srv)
    spins = [threading.Thread(target=e.spin, daemon=True) for e in executors]
    for t in spins:
        t.start()
    try:
        t_wait = time.time()
        # everything is up: both streams arrive and ocra_node (warmed up) subscribes
        while not rec["skeleton"] or (replay is not None and not rec["replay"]) or \
                drv.count_subscribers("/human/skeletal_data") < 2:
            if time.time() - t_wait > 90 or node_proc.poll() is not None:
                raise RuntimeError("ocra_node or fake_skeleton_pub did not come up")
            time.sleep(0.05)
        state["t0"] = t0 = time.time()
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
        stop_process(node_proc, signal.SIGINT, 20.0)
        stop_spinning(executors, spins)
    node_rec = json.loads(node_json.read_text())
    t0 = state["t0"]
    for key in ("arm_built", "grip_built"):
        rec[key] = [[r[0] - t0, *r[1:]] for r in node_rec[key]]
    for key in ("arm_server", "grip_server", "cmd", "skeleton", "replay"):
        rec[key] = [[r[0] - t0, *r[1:]] for r in rec[key]]
    rec.update(max_active=state["max_active"], gripper_topic=[[t - t0, v] for t, v in grip_topic],
               counts=node_rec["counts"], arm_client=node_rec["arm_client"], joint_names=names,
               node_exit=node_proc.returncode, t_end=time.time() - t0)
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
    for t, names, q, duration, tol, n_points in run["arm_built"]:
        assert names == run["joint_names"]
        assert duration >= MIN_GOAL_S and tol == 1.0
    # every built goal reached the server, in order, carrying its duration
    received = [r for r in run["arm_server"] if r[2] in ("accept", "reject")]
    assert [r[1] for r in received] == list(range(len(run["arm_built"])))
    assert np.allclose([r[3] for r in received], [b[3] for b in run["arm_built"]], atol=1e-3)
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
    # the client calls run on the executor thread: no response lost to rclpy's send/register race
    assert "unexpected goal response" not in run["log"]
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
    """No goal after the stream stopped; each goal awaited ended at rest (the generator is told so),
    so the watchdog has no stop to send."""
    stop = run["stream_stop_s"]
    late = [b for b in run["arm_built"] if b[0] > stop + 0.5 + 0.2]
    assert late == []
    assert all(b[5] == 1 for b in run["arm_built"])
    assert "watchdog" in run["log"] and "no stop to send" in run["log"]


def test_fake_skeleton_pub_streams(run):
    sk = run["skeleton"]
    assert len(sk) > 0
    times = np.array([s[4] for s in sk])  # the publisher's header stamps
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
    # the watchdog's stop: several points at their times
    stop = fill_follow_joint_trajectory_goal(SimpleNamespace(), ["a", "b"], np.array([[0.5, -1.0], [0.6, -1.1], [0.62, -1.12]]),
                                             np.array([0.02, 0.04, 0.055]), 1.0)  # fmt: skip
    assert [list(p.positions) for p in stop.trajectory.points] == [[0.5, -1.0], [0.6, -1.1], [0.62, -1.12]]
    assert [p.time_from_start.nanosec for p in stop.trajectory.points] == [20_000_000, 40_000_000, 55_000_000]
    with pytest.raises(ValueError, match="2 points"):
        fill_follow_joint_trajectory_goal(SimpleNamespace(), ["a", "b"], np.zeros((2, 2)), np.array([0.1]), 1.0)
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
elif __name__ == "__main__" and "--node" in sys.argv:
    i = sys.argv.index("--node")
    node_main(sys.argv[i + 1], sys.argv[i + 2:])
