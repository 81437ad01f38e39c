"""ocra_sim_node against a skeleton stream, with real rclpy in a loopback-only namespace.

The driver (this file run as a script) starts the installed ``ocra_sim_node`` executable with
``config/rx200.yaml`` and publishes a skeleton made by the robot's own FK along a smooth
joint motion q*(t) (so every target is reachable and the right answer is known), in phases:
track, pause (watchdog), resume, bad messages only, bad and good mixed. It records every
message in and out; the tests below assert on that record. One-point trajectories are the
commands; a multi-point one is the stop the node sends when its watchdog fires.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import REPO, run_driver, stop_process, stop_spinning  # noqa: E402

FPS = 30.0
PHASES = (("warmup", 4.0), ("track", 4.0), ("pause", 1.5), ("resume", 4.0), ("bad", 1.2), ("mixed", 3.0))
BAD_KINDS = ("nan", "two_poses", "wrong_frame", "zero_quat")
WATCHDOG_S = 0.5


def joint_motion(model, t_s: np.ndarray) -> np.ndarray:
    """A smooth q*(t) (T, dof) inside the joint limits, slow enough for the velocity limit."""
    lo, hi = model.lower_np, model.upper_np
    lo = np.where(np.isfinite(lo), lo, -math.pi)
    hi = np.where(np.isfinite(hi), hi, math.pi)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    k = np.arange(model.dof)
    amp = np.minimum(0.25 * half, 0.6)
    q = mid + amp * np.sin(2 * math.pi * (0.08 + 0.02 * k) * t_s[:, None] + 0.7 * k)
    q[:, 1] = mid[1] + 0.3 * half[1] + 0.15 * np.sin(2 * math.pi * 0.1 * t_s)  # shoulder lifted off its limit
    return q


def fk_skeleton(model, q: np.ndarray):
    """(T, 3, 3) shoulder/elbow/EE landmark positions and (T, 4) EE quaternions (x, y, z, w)."""
    import torch

    from ocra_torch.model.rotations import matrix_to_quat_xyzw_np

    qt = torch.as_tensor(q, dtype=torch.float64)
    p = model.link_positions(qt, [model.shoulder_link, model.elbow_link, model.ee_link]).numpy()
    R = model.fk(qt).R_root_ee.numpy()
    return p, matrix_to_quat_xyzw_np(R)


# ---------------------------------------------------------------------- driver (in the namespace)
def driver(out_path: str) -> None:
    import subprocess
    import threading

    import rclpy
    from geometry_msgs.msg import Pose, PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from ocra_torch.robots import load_robot

    model, _ = load_robot("rx200")
    n_total = int(sum(d for _, d in PHASES) * FPS) + 10
    t_grid = np.arange(n_total) / FPS
    q_star = joint_motion(model, t_grid)
    P, Q = fk_skeleton(model, q_star)

    node_proc = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "ocra_sim_node"),
            "--ros-args",
            "--params-file", str(REPO / "config" / "rx200.yaml"),
            "-p", "normalize:=none",  # the FK skeleton is already in the robot's frame and lengths (and: -p beats the file)
            "-p", "input_filter:=false",  # an exact, noiseless skeleton: tracked without the filter's lag
            "-p", f"watchdog_s:={WATCHDOG_S}",
            "-p", "group_command_topic:=/forward_position_controller/commands",
        ],
        stdout=sys.stdout,
        stderr=sys.stderr,
    )
    rclpy.init()
    node = Node("sim_test_driver")
    rec = {"traj": [], "cmd": [], "group": [], "info": [], "sent": []}
    node.create_subscription(
        JointTrajectory, "/arm_controller/joint_trajectory",
        lambda m: rec["traj"].append([time.time(), list(m.joint_names), list(m.points[0].positions),
                                      m.points[0].time_from_start.sec + 1e-9 * m.points[0].time_from_start.nanosec, len(m.points),
                                      [list(pt.positions) for pt in m.points],
                                      [pt.time_from_start.sec + 1e-9 * pt.time_from_start.nanosec for pt in m.points]]), 100)
    node.create_subscription(
        JointState, "/ocra/commanded_joints",
        lambda m: rec["cmd"].append([time.time(), m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, list(m.position)]), 100)
    node.create_subscription(
        Float64MultiArray, "/forward_position_controller/commands", lambda m: rec["group"].append([time.time(), list(m.data)]), 100)
    node.create_subscription(Float64MultiArray, "/ocra/solve_info", lambda m: rec["info"].append(list(m.data)), 100)
    pub = node.create_publisher(PoseArray, "/human/skeletal_data", 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()

    def message(k: int, kind: str, t_pub: float) -> PoseArray:
        msg = PoseArray()
        msg.header.frame_id = "wrong_frame" if kind == "wrong_frame" else "mocap_world"
        sec = math.floor(t_pub)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int((t_pub - sec) * 1e9)
        for i in range(2 if kind == "two_poses" else 3):
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in P[k, i])
            if i == 2:
                x, y, z, w = (float(v) for v in Q[k])
                pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
                    (0.0, 0.0, 0.0, 0.0) if kind == "zero_quat" else (x, y, z, w))
            else:
                pose.orientation.w = 1.0
            msg.poses.append(pose)
        if kind == "nan":
            msg.poses[1].position.y = float("nan")
        return msg

    try:
        t_wait = time.time()
        while pub.get_subscription_count() < 1:
            if time.time() - t_wait > 60 or node_proc.poll() is not None:
                raise RuntimeError("ocra_sim_node did not subscribe to the skeleton")
            time.sleep(0.05)
        rec["node_up_s"] = time.time() - t_wait
        k, bad_i, phases = 0, 0, {}
        for phase, dur in PHASES:
            t_start = time.time()
            phases[phase] = [t_start, t_start + dur]
            n = int(dur * FPS)
            for i in range(n):
                time.sleep(max(0.0, t_start + i / FPS - time.time()))
                if phase == "pause":
                    k += 1  # the human keeps moving while nothing is received
                    continue
                kind = "good"
                if phase == "bad" or (phase == "mixed" and i % 2 == 1):
                    kind, bad_i = BAD_KINDS[bad_i % len(BAD_KINDS)], bad_i + 1
                t_pub = time.time()
                msg = message(k, kind, t_pub)
                pub.publish(msg)
                rec["sent"].append([t_pub, msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, k, kind, phase])
                k += 1
            time.sleep(max(0.0, t_start + dur - time.time()))  # the next phase starts when this window ends
        time.sleep(1.2)  # the watchdog fires at the end of the stream: its stop arrives
        rec["phases"] = phases
    finally:
        stop_process(node_proc)
        stop_spinning([executor], [spin])
    rec["fps"] = FPS
    rec["node_exit"] = node_proc.returncode
    Path(out_path).write_text(json.dumps(rec))


# ---------------------------------------------------------------------- tests (pytest process)
@pytest.fixture(scope="module")
def run(tmp_path_factory):
    t0 = time.perf_counter()
    data = run_driver(__file__, tmp_path_factory.mktemp("sim") / "sim.json", timeout_s=300)
    data["wall_s"] = time.perf_counter() - t0
    return data


@pytest.fixture(scope="module")
def rx200():
    from ocra_torch.robots import load_robot

    return load_robot("rx200")[0]


def _in(t, window, margin_lo=0.0, margin_hi=0.0):
    return window[0] + margin_lo <= t <= window[1] + margin_hi


def _commands(run):
    """The one-point trajectories (the commands)."""
    return [tr for tr in run["traj"] if tr[4] == 1]


def _stops(run):
    """The multi-point trajectories (the watchdog's stops)."""
    return [tr for tr in run["traj"] if tr[4] > 1]


def _skeleton_commands(run):
    """/ocra/commanded_joints messages of commands built from a skeleton (stamped with it); the
    others are the stops' last points."""
    stamps = {round(s[1], 6) for s in run["sent"]}
    return [c for c in run["cmd"] if round(c[1], 6) in stamps]


def test_trajectories_have_joint_names_one_point_and_limits(run, rx200):
    traj = _commands(run)
    assert len(traj) > 50, f"only {len(traj)} trajectories received"
    for t, names, q, tfs, n_points, *_ in run["traj"]:
        assert names == list(rx200.joint_names)
        assert n_points > 1 or tfs == pytest.approx(0.15)
        assert np.all(np.asarray(q) >= rx200.lower_np - 1e-9) and np.all(np.asarray(q) <= rx200.upper_np + 1e-9)
    # the optional joint-group command carries the same positions (not the stops)
    assert len(run["group"]) == len(traj)
    assert np.allclose([g[1] for g in run["group"]], [tr[2] for tr in traj])


def test_commands_track_the_stream(run, rx200):
    """The commanded robot's EE follows the target FK (position and orientation)."""
    import torch

    from ocra_torch.model.rotations import matrix_to_quat_xyzw_np

    sent = {round(s[1], 6): s for s in run["sent"]}
    n_total = max(s[2] for s in run["sent"]) + 1
    q_star = joint_motion(rx200, np.arange(n_total) / run["fps"])
    P, Q = fk_skeleton(rx200, q_star)
    err_m, err_deg = [], []
    for t_recv, stamp, q in _skeleton_commands(run):
        s = sent[round(stamp, 6)]
        if s[4] != "track":
            continue
        fk = rx200.fk(torch.tensor(q, dtype=torch.float64))
        err_m.append(np.linalg.norm(fk.p_root_ee.numpy() - P[s[2], 2]))
        q_ee = matrix_to_quat_xyzw_np(fk.R_root_ee.numpy())
        err_deg.append(2 * np.degrees(np.arccos(min(1.0, abs(float(q_ee @ Q[s[2]]))))))
    assert len(err_m) > 0.5 * 4.0 * run["fps"], f"only {len(err_m)} commands in the 4 s tracking phase"
    print(f"\ntracking: EE error median {1e3 * np.median(err_m):.2f} mm, max {1e3 * np.max(err_m):.2f} mm; "
          f"orientation error median {np.median(err_deg):.1f} deg, max {np.max(err_deg):.1f} deg")
    # The command trails the exact solution by the jerk-limited generator's lag (target velocity
    # zero: about a joint's stopping distance; command.track_path of this motion at a steady
    # 30 Hz: 7.8 mm median, 12.8 mm max)
    assert np.median(err_m) < 0.02 and np.max(err_m) < 0.06
    assert np.median(err_deg) < 6.0


def test_watchdog_stops_output_and_resumes(run):
    pause, resume = run["phases"]["pause"], run["phases"]["resume"]
    during = [t for t, *_ in _commands(run) if _in(t, pause, WATCHDOG_S + 0.25)]
    assert during == [], f"{len(during)} trajectories while the stream was stopped"
    stops = [t for t, *_ in _stops(run) if _in(t, pause)]
    # one stop, when the watchdog fired: watchdog_s after the last skeleton (published one frame before the pause)
    assert len(stops) == 1 and stops[0] >= pause[0] - 1 / run["fps"] + WATCHDOG_S, (stops, pause)
    assert "watchdog" in run["log"] and "holding" in run["log"]
    after = [t for t, *_ in _commands(run) if _in(t, resume)]
    assert len(after) > 0.5 * (resume[1] - resume[0] - 3.0) * run["fps"], "output did not resume"
    print(f"\nwatchdog: first command {after[0] - resume[0]:.2f} s after the stream came back (fresh multi-start)")
    assert after[0] - resume[0] < 3.0


def test_bad_messages_produce_no_command(run, rx200):
    bad_window = run["phases"]["bad"]
    bad_stamps = {round(s[1], 6) for s in run["sent"] if s[3] != "good"}
    good_stamps = {round(s[1], 6) for s in run["sent"] if s[3] == "good"}
    # every command was built from a good message; the others are the stops' ends
    stop_ends = [tr[5][-1] for tr in _stops(run)]
    for c in run["cmd"]:
        stamp = round(c[1], 6)
        assert stamp not in bad_stamps
        assert stamp in good_stamps or any(np.allclose(c[2], q) for q in stop_ends)
    # no command came out while only bad messages arrived (after the last good one's solve);
    # the watchdog's stop did, built from the last command alone: it starts where that command was
    during = [t for t, *_ in _commands(run) if _in(t, bad_window, 0.2)]
    assert during == []
    last = [tr for tr in _commands(run) if tr[0] < bad_window[0] + 0.2][-1]
    stop = [tr for tr in _stops(run) if _in(tr[0], bad_window)]
    assert len(stop) == 1
    step = np.abs(np.asarray(stop[0][5][0]) - np.asarray(last[2]))
    assert np.all(step <= rx200.velocity_np * (0.02 + 1 / FPS) + 1e-9), step  # a step of the motion on, at most
    # interleaved with good ones, the good ones still drive the robot
    mixed = [c for c in _skeleton_commands(run) if _in(c[0], run["phases"]["mixed"], 0.0, 0.3)]
    assert mixed, "no command from the good messages interleaved with bad ones"
    # Only bad ones for 1.2 s tripped the watchdog, so the first good one starts a fresh
    # multi-start (its duration depends on the machine); after it, the good ones drive the robot.
    good_after = [s for s in run["sent"] if s[4] == "mixed" and s[3] == "good" and s[0] > mixed[0][0]]
    assert len(good_after) >= 5, "the mixed phase ended before the first command: the multi-start took > 2.5 s"
    assert len(mixed) - 1 >= 0.5 * len(good_after), f"{len(mixed) - 1} commands from {len(good_after)} good messages"
    assert "dropped a skeleton message" in run["log"]


def test_watchdog_stop_comes_to_rest_within_the_limits(run, rx200):
    """Each stop: points every brake_sample_s (0.02 s) after the last command, the last at rest
    (its final step no longer than a deceleration from rest takes), within the joint limits and,
    by divided differences, the velocity, acceleration and jerk limits."""
    from ocra_torch.command import motion_report

    stops = _stops(run)
    starts = [run["phases"][k][0] for k in ("pause", "bad")] + [run["phases"]["mixed"][1]]
    assert len(stops) == 3, "one stop per stale period: the pause, the bad-only phase, the end of the stream"
    assert all(start < tr[0] < start + 1.0 for start, tr in zip(starts, stops))
    for _, _, _, _, n, points, times in stops:
        q, t = np.asarray(points), np.asarray(times)
        assert n >= 3 and np.allclose(np.diff(t[:-1]), 0.02, atol=1e-6) and t[0] == pytest.approx(0.02, abs=1e-6)
        assert np.all(q >= rx200.lower_np - 1e-9) and np.all(q <= rx200.upper_np + 1e-9)
        rep = motion_report(q, t, rx200.velocity_np, rx200.acceleration_np, rx200.jerk_np, rtol=1e-5)
        assert (rep.velocity_violations, rep.acceleration_violations, rep.jerk_violations) == (0, 0, 0), rep
        v_last = np.abs(q[-1] - q[-2]) / (t[-1] - t[-2])
        assert np.all(v_last <= rx200.acceleration_np * (t[-1] - t[-2]) + 1e-6), v_last  # at rest at the end
    # the commanded topic reports where each stop ends
    ends = [c[2] for c in run["cmd"] if round(c[1], 6) not in {round(s[1], 6) for s in run["sent"]}]
    assert len(ends) == 3 and all(np.allclose(e, tr[5][-1]) for e, tr in zip(ends, stops))


def test_end_to_end_latency(run, capsys):
    lat = np.array([t_recv - stamp for t_recv, stamp, _ in _skeleton_commands(run)])
    solve = np.array([i[6] for i in run["info"] if i[0] == 1.0])
    with capsys.disabled():
        print(
            f"\n[ocra_sim_node latency, skeleton published -> /ocra/commanded_joints received] "
            f"median {1e3 * np.median(lat):.1f} ms, p95 {1e3 * np.percentile(lat, 95):.1f} ms, max {1e3 * lat.max():.1f} ms "
            f"over {len(lat)} commands; solve median {1e3 * np.median(solve):.1f} ms; driver run {run['wall_s']:.0f} s"
        )
    assert np.median(lat) < 0.15


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])


def test_solve_info_reports_the_multi_hypothesis_search(run):
    """The solve info carries the branch search's fields; the node runs without the search by
    default (``hypotheses`` 0): no branch move, no alternative loss."""
    from ocra_torch.nodes.conversions import SOLVE_INFO_FIELDS

    ix = {k: SOLVE_INFO_FIELDS.index(k) for k in ("ok", "switched", "alt_loss", "switches")}
    solved = [i for i in run["info"] if i[ix["ok"]] == 1.0]
    assert len(solved) > 10
    assert all(len(i) == len(SOLVE_INFO_FIELDS) for i in run["info"])
    assert all(i[ix["switched"]] == 0.0 and i[ix["switches"]] == 0.0 for i in run["info"])
    assert all(math.isnan(i[ix["alt_loss"]]) for i in solved)
