"""The visualizer node's recording, read back with rerun's own reader (``read_rrd``): it holds
the human chain, the commanded and the actual robot and the loss series.

Driver (in a loopback-only namespace): fake_skeleton_pub (demo) -> ocra_sim_node, an "actual
robot" that follows the commands (the driver republishes them on /joint_states), and the
visualizer writing an .rrd file.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nodes_harness import REPO, run_driver  # noqa: E402

RUN_S = 8.0


def driver(out_path: str, rrd_path: str) -> None:
    import signal
    import subprocess
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    bin_dir = Path(sys.executable).parent
    params = ["--params-file", str(REPO / "config" / "rx200.yaml")]
    viz = subprocess.Popen([str(bin_dir / "visualizer"), "--ros-args", *params, "-p", "viewer:=save", "-p", f"rrd_path:={rrd_path}"],
                           stdout=sys.stdout, stderr=sys.stderr)
    sim = subprocess.Popen([str(bin_dir / "ocra_sim_node"), "--ros-args", *params], stdout=sys.stdout, stderr=sys.stderr)
    fake = subprocess.Popen([str(bin_dir / "fake_skeleton_pub"), "--ros-args", *params, "-p", "mode:=demo", "-p", "gripper_period_s:=2.0"],
                            stdout=sys.stdout, stderr=sys.stderr)
    rclpy.init()
    node = Node("viz_test_driver")
    rec = {"cmd": []}
    pub = node.create_publisher(JointState, "/joint_states", 10)

    def on_cmd(msg: JointState) -> None:
        rec["cmd"].append(list(msg.position))
        pub.publish(JointState(name=list(msg.name), position=[0.95 * v for v in msg.position]))  # a robot that lags

    node.create_subscription(JointState, "/ocra/commanded_joints", on_cmd, 100)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        t0 = time.time()
        while not rec["cmd"]:
            if time.time() - t0 > 90:
                raise RuntimeError("no command from ocra_sim_node")
            time.sleep(0.1)
        time.sleep(RUN_S)
    finally:
        viz.send_signal(signal.SIGINT)  # the visualizer closes (renames) its .rrd on shutdown
        rec["viz_exit"] = viz.wait(20)
        for p in (fake, sim):
            p.terminate()
            p.wait(10)
        Path(out_path).write_text(json.dumps(rec))
        executor.shutdown()
        spin.join(5.0)
        rclpy.try_shutdown()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    pytest.importorskip("rerun", reason="rerun-sdk comes with the viz extra: pip install -e '.[viz]'")
    d = tmp_path_factory.mktemp("viz")
    rrd = d / "live.rrd"
    data = run_driver(__file__, d / "viz.json", str(rrd), timeout_s=300)
    data["rrd"] = rrd
    return data


def test_visualizer_recording_holds_both_robots_human_and_loss(run):
    from ocra_torch.robots import load_robot
    from ocra_torch.viz.recording import read_rrd

    assert run["viz_exit"] == 0, "the visualizer did not shut down cleanly"
    assert run["rrd"].is_file(), "no .rrd was written"
    rec = read_rrd(run["rrd"])
    n = len(rec.frame)
    assert n > 2 * RUN_S  # logged at 30 Hz while data arrives
    human = rec.human_points_m
    ok = np.isfinite(human).all(axis=(1, 2))
    assert ok.any(), "no human chain was recorded"
    # frames logged before the first skeleton arrived have none (how many depends on how fast the
    # processes start); from the first one on, every frame holds the chain
    first = int(np.argmax(ok))
    assert ok[first:].mean() > 0.95 and n - first > 2 * RUN_S, (first, n, ok[first:].mean())
    model = load_robot("rx200")[0]
    arm = model.proportions()
    # the chain is drawn as the solver sees it: normalised to the robot (rx200 lengths)
    assert np.allclose(np.linalg.norm(human[ok, 1] - human[ok, 0], axis=1), arm.upper_arm_m)
    assert set(rec.joint_tracks) == {"commanded", "actual"}
    for inst in ("commanded", "actual"):
        tracks = rec.joint_tracks[inst]
        assert set(model.joint_names) <= set(tracks)
        assert np.isfinite(rec.ee_positions_m[inst]).all(axis=1).sum() > RUN_S
    # the commanded EE is the FK of a command the node sent
    import torch

    cmds = torch.tensor(run["cmd"], dtype=torch.float64)
    ee_sent = model.fk(cmds).p_root_ee.numpy()
    ee_rec = rec.ee_positions_m["commanded"]
    ee_rec = ee_rec[np.isfinite(ee_rec).all(axis=1)]
    d = np.linalg.norm(ee_rec[:, None] - ee_sent[None], axis=2).min(axis=1)
    assert np.median(d) < 1e-4
    for key in ("loss", "eps_s", "eps_o", "eps_ee", "solve_time_ms", "gripper_open"):
        assert key in rec.scalars, f"no {key} series; series: {sorted(rec.scalars)}"
        assert np.isfinite(rec.scalars[key]).sum() > RUN_S
    g = rec.scalars["gripper_open"]
    assert set(np.unique(g[np.isfinite(g)])) == {0.0, 1.0}


if __name__ == "__main__" and "--driver" in sys.argv:
    i = sys.argv.index("--driver")
    driver(sys.argv[i + 1], sys.argv[i + 2])
