"""camera_tracker on the real video and images of ../shared/media, with real rclpy in a
loopback-only namespace: it publishes a plausible arm (the elbow between shoulder and hand,
segment lengths equal to the robot's after normalisation, the robot's shoulder point)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import run_driver  # noqa: E402

MEDIA = Path(__file__).resolve().parents[2] / "shared" / "media"
VIDEO = MEDIA / "mps_gesture_test_video.mp4"
IMAGES = str(MEDIA / "*_*-*.jpg")  # the call_* and four_* gesture photos


def driver(out_path: str) -> None:
    import subprocess
    import threading

    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Bool, String

    rclpy.init()
    node = Node("camera_test_driver")
    result = {}
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    for name, source, frames in (("video", str(VIDEO), 195), ("images", IMAGES, 10)):
        rec = {"skeleton": [], "gripper": [], "state": []}
        ns = f"/{name}"
        subs = [
            node.create_subscription(PoseArray, ns + "/skeleton", lambda m, r=rec: r["skeleton"].append(
                [m.header.frame_id, [[p.position.x, p.position.y, p.position.z] for p in m.poses],
                 [m.poses[2].orientation.x, m.poses[2].orientation.y, m.poses[2].orientation.z, m.poses[2].orientation.w]]), 1000),
            node.create_subscription(Bool, ns + "/gripper", lambda m, r=rec: r["gripper"].append(bool(m.data)), 1000),
            node.create_subscription(String, ns + "/state", lambda m, r=rec: r["state"].append([time.time(), m.data]), 1000),
        ]
        proc = subprocess.Popen(
            [str(Path(sys.executable).parent / "camera_tracker"), "--ros-args", "-r", f"__node:=tracker_{name}",
             "-p", f"source:={source}", "-p", "require_calibration:=false", "-p", "realtime:=false", "-p", "image_fps:=5.0", "-p", "wait_for_subscribers_s:=60.0",
             "-p", f"skeleton_topic:={ns}/skeleton", "-p", f"gripper_topic:={ns}/gripper", "-p", f"state_topic:={ns}/state"],
            stdout=sys.stdout, stderr=sys.stderr)
        t0 = time.time()
        # the node publishes the state every frame: done when every frame's state arrived, or
        # when it has been quiet for long (a lost message), or at the time limit
        while time.time() - t0 < 240 and proc.poll() is None and len(rec["state"]) < frames:
            time.sleep(0.5)
            if rec["state"] and time.time() - rec["state"][-1][0] > 30.0:
                break
        time.sleep(1.0)  # the last skeleton and gripper messages
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            print(f"camera_tracker ({name}) ignored SIGTERM for 20 s: killed", flush=True)
            proc.kill()
            proc.wait()
        for s in subs:
            node.destroy_subscription(s)
        rec["frames"] = len(rec["state"])
        rec["wall_s"] = time.time() - t0
        result[name] = rec
    Path(out_path).write_text(json.dumps(result))
    executor.shutdown()
    spin.join(5.0)
    node.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    if not VIDEO.is_file():
        pytest.skip(f"shared media not found at {MEDIA} (it should sit beside the repository)")
    pytest.importorskip("mediapipe", reason="MediaPipe comes with the camera extra: pip install -e '.[camera]'")
    return run_driver(__file__, tmp_path_factory.mktemp("camera") / "camera.json", timeout_s=600)


@pytest.fixture(scope="module")
def robot_arm():
    from ocra_torch.robots import load_robot

    return load_robot("rx200")[0].proportions()


def check_plausible(rec, robot_arm):
    s0 = robot_arm.p_root_shoulder.numpy()
    for frame_id, pts, quat in rec["skeleton"]:
        assert frame_id == "mocap_world" and len(pts) == 3
        s, e, h = (np.asarray(p) for p in pts)
        u = h - s
        assert 0.0 < float((e - s) @ u / (u @ u)) < 1.0, "the elbow is not between shoulder and hand"
        assert np.linalg.norm(e - s) == pytest.approx(robot_arm.upper_arm_m, abs=1e-6)  # 1 um
        assert np.linalg.norm(h - e) == pytest.approx(robot_arm.forearm_m, abs=1e-6)
        assert np.allclose(s, s0)
        assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-9)


def test_camera_tracker_on_the_video(run, robot_arm):
    rec = run["video"]
    assert "[tracker_video]: frame source ended after 195 frames" in run["log"]
    # what arrived (a few messages may be lost on a heavily loaded machine)
    assert rec["frames"] >= 0.9 * 195, f"{rec['frames']} state messages for the 195-frame video"
    assert len(rec["skeleton"]) >= 0.7 * 195
    assert {s for _, s in rec["state"]} == {"TRACKING"}
    assert len(rec["gripper"]) >= 0.9 * 195
    check_plausible(rec, robot_arm)
    print(f"\ncamera_tracker: {rec['frames']} video frames, {len(rec['skeleton'])} skeletons in {rec['wall_s']:.1f} s")


def test_camera_tracker_on_images(run, robot_arm):
    rec = run["images"]
    assert "[tracker_images]: frame source ended after 10 frames" in run["log"]
    assert len(rec["skeleton"]) >= 8
    check_plausible(rec, robot_arm)


if __name__ == "__main__" and "--driver" in sys.argv:
    driver(sys.argv[sys.argv.index("--driver") + 1])
