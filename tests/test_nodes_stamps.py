"""Stale and future skeleton stamps, and the watchdog's bound, on a real ocra_sim_node.

The driver (this file run as a script, in a loopback-only network namespace) starts the
installed ``ocra_sim_node`` and publishes the robot's own FK skeleton (``test_nodes_sim``'s
joint motion) in phases, each frame stamped with the wall clock plus a phase's offset:
good frames, frames 5 s old, frames 1 h ahead, frames just inside the age limit (so old that
the solve itself ages them past it), frames 0.2 s old and 20 ms ahead (accepted), then
nothing (the watchdog). Every message in and out is recorded; the tests assert on that.

The ROS-free parts (``StampGate``, ``Watchdog``, ``WatchdogMonitor``) are tested directly.
"""

from __future__ import annotations

import json
import math
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import REPO, run_driver, stop_process, stop_spinning  # noqa: E402
from test_nodes_sim import fk_skeleton, joint_motion  # noqa: E402

FPS = 30.0
WATCHDOG_S = 0.5
MAX_AGE_S = 0.5
MAX_FUTURE_S = 0.05
EDGE_S = MAX_AGE_S - 1e-4  # accepted on arrival only when it arrives within 0.1 ms; a solve takes longer
# (phase, seconds, stamp offset from the wall clock)
PHASES = (
    ("good1", 2.0, 0.0), ("stale", 1.5, -5.0), ("good2", 3.0, 0.0), ("future", 1.5, 3600.0),
    ("good3", 3.0, 0.0), ("near", 1.5, -0.2), ("ahead", 1.5, 0.02), ("edge", 1.5, -EDGE_S),
    ("good4", 3.0, 0.0), ("stop", 1.5, None),
)
REJECTED = ("stale", "future")


# ---------------------------------------------------------------------- ROS-free parts
def test_stamp_gate_rejects_old_and_future_stamps():
    from ocra_torch.nodes.control import StampGate

    gate = StampGate(max_age_s=0.5, max_future_s=0.05)
    assert gate.verdict(100.0, 100.0) is None and gate.verdict(99.6, 100.0) is None and gate.verdict(100.04, 100.0) is None
    assert gate.verdict(95.0, 100.0) == "stale" and gate.verdict(99.49, 100.0) == "stale"
    assert gate.verdict(3700.0, 100.0) == "future" and gate.verdict(100.06, 100.0) == "future"
    for bad in ({"max_age_s": 0.0, "max_future_s": 0.05}, {"max_age_s": math.inf, "max_future_s": 0.05},
                {"max_age_s": 0.5, "max_future_s": -1.0}, {"max_age_s": 0.5, "max_future_s": math.nan}):
        with pytest.raises(ValueError, match="max_"):
            StampGate(**bad)


def test_watchdog_monitor_fires_at_the_deadline_once_per_stale_period():
    from ocra_torch.nodes.control import Watchdog, WatchdogMonitor

    wd = Watchdog(0.2)
    fired: list[tuple[float, float]] = []
    mon = WatchdogMonitor(wd, lambda late_s: fired.append((time.monotonic(), late_s)), poll_s=0.02)
    mon.start()
    try:
        t_feed = time.monotonic()
        for _ in range(10):  # fed every 50 ms for 0.5 s: never stale
            wd.feed(time.monotonic())
            t_feed = time.monotonic()
            time.sleep(0.05)
        assert fired == []
        time.sleep(1.0)  # then nothing: exactly one stop, not before the deadline
        assert len(fired) == 1 and wd.stale
        t_fired, late_s = fired[0]
        assert t_fired - t_feed >= 0.2 and late_s >= 0.0
        wd.feed(time.monotonic())  # a new stream, a new stop
        time.sleep(0.6)
        assert len(fired) == 2
    finally:
        mon.stop()
    print(f"\nwatchdog monitor: noticed {1e3 * late_s:.2f} ms after the deadline")


def test_watchdog_monitor_fires_while_another_thread_is_busy():
    """The stop does not wait for the thread that feeds it (an executor busy with callbacks)."""
    from ocra_torch.nodes.control import Watchdog, WatchdogMonitor

    wd = Watchdog(0.1)
    fired = threading.Event()
    busy = threading.Event()
    mon = WatchdogMonitor(wd, lambda late_s: fired.set(), poll_s=0.02)
    mon.start()
    try:
        wd.feed(time.monotonic())
        worker = threading.Thread(target=lambda: busy.wait(3.0))  # the "executor", blocked
        worker.start()
        assert fired.wait(2.0), "the watchdog did not fire while the other thread was blocked"
        busy.set()
        worker.join()
    finally:
        mon.stop()


# ---------------------------------------------------------------------- driver (in the namespace)
def driver(out_path: str) -> None:
    import subprocess

    import rclpy
    from geometry_msgs.msg import Pose, PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from ocra_torch.nodes.conversions import parse_solve_info
    from ocra_torch.robots import load_robot

    model, _ = load_robot("rx200")
    n_total = int(sum(d for _, d, _ in PHASES) * FPS) + 2000
    q_star = joint_motion(model, np.arange(n_total) / FPS)
    P, Q = fk_skeleton(model, q_star)

    node_proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "ocra_sim_node"), "--ros-args",
         "--params-file", str(REPO / "config" / "rx200.yaml"), "-p", "normalize:=none",
         "-p", f"watchdog_s:={WATCHDOG_S}", "-p", f"max_skeleton_age_s:={MAX_AGE_S}",
         "-p", f"max_future_stamp_s:={MAX_FUTURE_S}"],
        stdout=sys.stdout, stderr=sys.stderr)
    rclpy.init()
    node = Node("stamps_test_driver")
    rec = {"traj": [], "cmd": [], "info": [], "sent": []}
    node.create_subscription(JointTrajectory, "/arm_controller/joint_trajectory",
                             lambda m: rec["traj"].append([time.time(), len(m.points)]), 100)  # several points: a watchdog stop
    node.create_subscription(
        JointState, "/ocra/commanded_joints",
        lambda m: rec["cmd"].append([time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec]), 100)
    node.create_subscription(Float64MultiArray, "/ocra/solve_info", lambda m: rec["info"].append([time.time(), parse_solve_info(m)]), 100)
    pub = node.create_publisher(PoseArray, "/human/skeletal_data", 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()

    def message(k: int, stamp_s: float) -> PoseArray:
        msg = PoseArray()
        msg.header.frame_id = "mocap_world"
        sec = math.floor(stamp_s)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), min(int((stamp_s - sec) * 1e9), 999_999_999)
        for i in range(3):
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in P[k, i])
            if i == 2:
                pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in Q[k])
            else:
                pose.orientation.w = 1.0
            msg.poses.append(pose)
        return msg

    def publish(k: int, phase: str, offset_s: float) -> None:
        t_pub = time.time()
        msg = message(k, t_pub + offset_s)
        pub.publish(msg)
        rec["sent"].append([t_pub, msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, phase])

    try:
        t_wait = time.time()
        while pub.get_subscription_count() < 1:
            if time.time() - t_wait > 90 or node_proc.poll() is not None:
                raise RuntimeError("ocra_sim_node did not subscribe to the skeleton")
            time.sleep(0.05)
        k = 0
        while not rec["cmd"]:  # good frames until the first command (the cold multi-start)
            if time.time() - t_wait > 150:
                raise RuntimeError("no command from ocra_sim_node")
            publish(k, "warmup", 0.0)
            k += 1
            time.sleep(1.0 / FPS)
        phases = {}
        for phase, dur, offset_s in PHASES:
            t_start = time.time()
            phases[phase] = [t_start, t_start + dur]
            for i in range(int(dur * FPS)):
                time.sleep(max(0.0, t_start + i / FPS - time.time()))
                if offset_s is not None:
                    publish(k, phase, offset_s)
                k += 1
            time.sleep(max(0.0, t_start + dur - time.time()))
        rec["phases"] = phases
        time.sleep(0.5)
    finally:
        stop_process(node_proc)
        stop_spinning([executor], [spin])
    rec["node_exit"] = node_proc.returncode
    Path(out_path).write_text(json.dumps(rec))


# ---------------------------------------------------------------------- tests (pytest process)
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_driver(__file__, tmp_path_factory.mktemp("stamps") / "stamps.json", timeout_s=300)


def _phase_of_stamp(run) -> dict[float, str]:
    return {round(stamp, 6): phase for _, stamp, phase in run["sent"]}


def _sent_in(run, phase: str) -> int:
    return sum(1 for s in run["sent"] if s[2] == phase)


def _last_info_before(run, t: float) -> dict:
    infos = [i for t_i, i in run["info"] if t_i <= t]
    assert infos, "no solve info"
    return infos[-1]


def _skeleton_cmds(run) -> list:
    """Commanded-joints messages stamped with a skeleton's stamp (the others: the watchdog's stops' ends)."""
    phase_of = _phase_of_stamp(run)
    return [c for c in run["cmd"] if round(c[1], 6) in phase_of]


def test_no_command_from_a_stale_future_or_aged_skeleton(run):
    phase_of = _phase_of_stamp(run)
    phases = [phase_of.get(round(stamp, 6), "?") for _, stamp in run["cmd"]]
    stops = [t for t, n in run["traj"] if n > 1]
    assert phases.count("?") == len(stops), "a command whose stamp matches no skeleton sent, other than the stops"
    bad = [p for p in phases if p in (*REJECTED, "edge")]
    assert bad == [], f"{len(bad)} commands from rejected skeletons: {sorted(set(bad))}"
    # the limits are not too strict: 0.2 s old and 20 ms ahead are commanded (all of them with the
    # native kernel; a slow torch-fallback solve can age a 0.2-s-old skeleton past the limit)
    near = phases.count("near") + phases.count("ahead")
    assert near >= 1, "no command from skeletons 0.2 s old or 20 ms ahead"
    print(f"\n{near} commands from {_sent_in(run, 'near') + _sent_in(run, 'ahead')} skeletons 0.2 s old or 20 ms ahead")


def test_rejected_skeletons_do_not_feed_the_watchdog(run):
    """The stale and the future phases last 1.5 s: the watchdog stops the output in each."""
    for phase in REJECTED:
        t0, t1 = run["phases"][phase]
        during = [t for t, n in run["traj"] if n == 1 and t0 + WATCHDOG_S + 0.3 <= t <= t1]
        assert during == [], f"{len(during)} trajectories during the {phase} phase"
    assert len(re.findall(r"watchdog: no valid skeleton", run["log"])) >= 3  # stale, future, stop
    assert "rejected a skeleton stamped" in run["log"]


def test_rejections_are_counted_in_the_solve_info(run):
    n_stale, n_future = _sent_in(run, "stale"), _sent_in(run, "future")
    after_stale = _last_info_before(run, run["phases"]["good2"][0] + 0.3)
    after_future = _last_info_before(run, run["phases"]["good3"][0] + 0.3)
    # best-effort, depth 1: on loopback at 30 Hz no skeleton is lost, but allow a few
    assert 0.9 * n_stale <= after_stale["rejected_stale"] <= n_stale
    assert after_stale["rejected_future"] == 0
    assert 0.9 * n_future <= after_future["rejected_future"] <= n_future
    assert after_future["rejected_stale"] == after_stale["rejected_stale"]
    rejected = [i for _, i in run["info"] if i["ok"] == 0.0 and math.isnan(i["loss"])]
    assert rejected and all(i["sent"] == 0.0 for i in rejected)
    assert any(i["skeleton_age_s"] > 4.9 for i in rejected) and any(i["skeleton_age_s"] < -3599 for i in rejected)


def test_a_skeleton_aged_past_the_limit_during_its_solve_sends_nothing(run):
    """Stamped 0.1 ms inside the age limit: rejected on arrival or dropped after the solve; never sent."""
    n_edge = _sent_in(run, "edge")
    before = _last_info_before(run, run["phases"]["edge"][0])
    after = _last_info_before(run, run["phases"]["good4"][0] + 0.05)
    handled = (after["rejected_stale"] - before["rejected_stale"]) + (after["dropped_late"] - before["dropped_late"])
    assert 0.9 * n_edge <= handled <= n_edge + 1, (handled, n_edge)  # + 1: a slow solve of the phase before
    print(f"\nedge phase: {n_edge} sent, {after['rejected_stale'] - before['rejected_stale']:.0f} rejected on arrival, "
          f"{after['dropped_late'] - before['dropped_late']:.0f} dropped after the solve")


def test_no_command_from_a_skeleton_older_than_the_timeout(run):
    """The watchdog's bound, including a solve in flight: every command that went out was
    built from a skeleton at most MAX_AGE_S old at the moment of sending (the node's own
    check, reported in the solve info); the stop after the stream ended is measured."""
    sent = [i for _, i in run["info"] if i["sent"] == 1.0]
    assert len(sent) >= 10
    assert max(i["skeleton_age_s"] for i in sent) <= MAX_AGE_S
    assert len(sent) == len(_skeleton_cmds(run))  # every command is in the solve info, and vice versa
    t_last_pub = max(t for t, _, phase in run["sent"] if phase == "good4")
    last_cmd = max(t for t, _ in _skeleton_cmds(run))
    noticed = [float(x) for x in re.findall(r"noticed ([0-9.]+) ms after the deadline", run["log"])]
    assert noticed and min(noticed) >= 0.0
    print(f"\nstream stopped: last command received {1e3 * (last_cmd - t_last_pub):.0f} ms after the last skeleton "
          f"was published; watchdog noticed {noticed[-1]:.1f} ms after its deadline (last arrival + {WATCHDOG_S} s); "
          f"largest skeleton age at sending {1e3 * max(i['skeleton_age_s'] for i in sent):.1f} ms")


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])
