"""ocra_node: a solve that waited for the arm's action server sends nothing from its (now old) skeleton.

``ocra_node`` waits up to ``server_wait_s`` for its action servers before its first goal, on
the solver thread, with the skeleton of that solve in hand. Here the servers appear 1.5 s after
the node logs that it waits for them (joint states not required, so the first solve starts
at once): the goal built from that skeleton, then more than 1.5 s old, must be dropped (counted as ``dropped_late``), and the goals
after it come from fresh skeletons. The node runs as ``test_nodes_hardware``'s does
(Fibonacci standing in for both actions), with fake_skeleton_pub as its input.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import run_driver, stop_process, stop_spinning  # noqa: E402

SERVERS_AFTER_S = 1.5  # after the node's "waiting up to ... for the action server"
RUN_S = 5.0
MAX_AGE_S = 0.5


def driver(out_path: str) -> None:
    import signal
    import subprocess
    import threading

    import rclpy
    from rclpy.action import ActionServer
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from test_msgs.action import Fibonacci

    from ocra_torch.nodes.conversions import parse_solve_info

    node_json = Path(out_path).with_suffix(".node.json")
    hw = str(Path(__file__).resolve().parent / "test_nodes_hardware.py")
    node_proc = subprocess.Popen(
        [sys.executable, hw, "--node", str(node_json), "--ros-args", "-p", "require_joint_states:=false",
         "-p", "server_wait_s:=10.0", "-p", "min_goal_duration_s:=0.2", "-p", "round_up_goal_duration:=false",
         "-p", f"max_skeleton_age_s:={MAX_AGE_S}"],
        stdout=sys.stdout, stderr=subprocess.PIPE, text=True)
    waiting = threading.Event()

    def echo_node_log() -> None:
        for line in node_proc.stderr:
            sys.stderr.write(line)
            if "waiting up to" in line:
                waiting.set()

    threading.Thread(target=echo_node_log, daemon=True).start()
    fake = subprocess.Popen([str(Path(sys.executable).parent / "fake_skeleton_pub"), "--ros-args", "-p", "mode:=demo"],
                            stdout=sys.stdout, stderr=sys.stderr)
    rclpy.init()
    drv = Node("server_wait_driver")
    rec = {"cmd": [], "info": [], "goals": []}
    drv.create_subscription(JointState, "/ocra/commanded_joints",
                            lambda m: rec["cmd"].append([time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec]), 100)
    drv.create_subscription(Float64MultiArray, "/ocra/solve_info", lambda m: rec["info"].append(parse_solve_info(m)), 100)
    group = ReentrantCallbackGroup()

    def execute(handle):
        rec["goals"].append(time.time())
        time.sleep(handle.request.order / 1000.0)
        handle.succeed()
        return Fibonacci.Result()

    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(drv)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        t_wait = time.time()
        while not waiting.is_set():  # the first solve is done and waits for the servers
            if time.time() - t_wait > 120 or node_proc.poll() is not None:
                raise RuntimeError("ocra_node did not start waiting for its action servers")
            time.sleep(0.05)
        time.sleep(SERVERS_AFTER_S)
        rec["servers_at"] = time.time()
        ActionServer(drv, Fibonacci, "/joint_impedance_controller/follow_joint_trajectory", execute_callback=execute,
                     callback_group=group)
        ActionServer(drv, Fibonacci, "/gripper_controller/gripper_cmd", execute_callback=execute, callback_group=group)
        time.sleep(RUN_S)
    finally:
        fake.terminate()
        fake.wait(10)
        stop_process(node_proc, signal.SIGINT, 20.0)
        stop_spinning([executor], [spin])
    rec["counts"] = json.loads(node_json.read_text())["counts"]
    Path(out_path).write_text(json.dumps(rec))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_driver(__file__, tmp_path_factory.mktemp("srv") / "srv.json", timeout_s=240)


def test_the_skeleton_that_waited_for_the_server_sends_nothing(run):
    assert "waiting up to 10.0 s for the action server" in run["log"]
    assert run["counts"]["dropped_late"] >= 1, run["counts"]
    # no command came from the skeleton that waited (> 1.5 s old when the server appeared)
    ages = [t - stamp for t, stamp in run["cmd"]]
    assert ages and max(ages) < 1.0, ages[:5]
    sent = [i for i in run["info"] if i["sent"] == 1.0]
    assert len(sent) == len(run["cmd"]) >= 2 and max(i["skeleton_age_s"] for i in sent) <= MAX_AGE_S


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])
