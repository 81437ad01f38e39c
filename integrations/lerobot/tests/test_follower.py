"""The teleoperator's actions drive LeRobot's own SO-101 follower (``SOFollower``, its
``SerialMotorsBus`` and rustypot) on a fake servo bus: the goals that reach the servos are
the actions, within the joint limits; and ``lerobot-teleoperate`` itself runs the pair."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_teleoperator_ocra import OcraCamera, OcraCameraConfig
from lerobot_teleoperator_ocra.motors import STS3215_MAX_RES
from lerobot_teleoperator_ocra.streams import clip_stream

from conftest import SO101_IDS


def goal_degrees(bus, cal: dict, name: str) -> np.ndarray:
    """The raw goals the servo got, in LeRobot degrees (0 at the middle of the calibrated range)."""
    c = cal[name]
    mid = (c["range_min"] + c["range_max"]) / 2
    return (np.array(bus.goals[SO101_IDS[name]], dtype=float) - mid) * 360.0 / STS3215_MAX_RES


def follower(port: str, cal_dir: Path, robot_id: str, use_degrees: bool = True):
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    return SO101Follower(SO101FollowerConfig(port=port, id=robot_id, calibration_dir=cal_dir, use_degrees=use_degrees))


def test_actions_reach_the_follower_servos_within_the_limits(fake_follower, motion_clips, tmp_path):
    bus, cal_dir, robot_id, cal = fake_follower
    robot = follower(bus.port, cal_dir, robot_id)
    robot.connect(calibrate=False)
    teleop = OcraCamera(OcraCameraConfig(calibration_dir=tmp_path / "teleop"), stream=[])
    teleop.connect()
    clock = 0.0
    teleop._clock = lambda: clock
    sent = []
    try:
        assert robot.is_calibrated
        for s in clip_stream(motion_clips[0], realtime=False):
            clock = s.t_s
            teleop.step(s)
            if teleop._cmd is None:
                continue
            action = teleop.action_at(clock)
            sent.append(robot.send_action(action))
        obs = robot.get_observation()
    finally:
        teleop.disconnect()
        robot.disconnect()
    assert len(sent) > 100
    model = teleop.model
    for k, j in enumerate(model.joint_names):
        want = np.array([a[f"{j}.pos"] for a in sent])
        got = goal_degrees(bus, cal, j)[-len(sent):]  # configure() writes no goal; every goal is an action
        np.testing.assert_allclose(got, want, atol=360.0 / STS3215_MAX_RES)  # one encoder tick
        lo, hi = np.degrees(model.lower_np[k]), np.degrees(model.upper_np[k])
        assert np.all((got >= lo - 0.09) & (got <= hi + 0.09)), j
        assert np.ptp(got) > 5.0, f"{j} did not move"
        assert obs[f"{j}.pos"] == pytest.approx(got[-1], abs=0.09)  # the servo is where it was sent
    grip = np.array(bus.goals[SO101_IDS["gripper"]][-len(sent):], dtype=float)
    c = cal["gripper"]
    assert np.all(grip == c["range_max"])  # BVH has no pinch: open, 100 = the calibrated maximum


def test_the_range_units_give_the_same_servo_goals_as_degrees(fake_follower, tmp_path, so101):
    """use_degrees=false: our -100..100 values, through LeRobot's own range normalisation,
    put the servos where the degrees do."""
    bus, cal_dir, robot_id, cal = fake_follower
    model = so101[0]
    rng = np.random.default_rng(3)
    q = rng.uniform(model.lower_np, model.upper_np, size=(20, model.dof))
    from lerobot_teleoperator_ocra.motors import MotorMap, load_calibration

    calibration = load_calibration(cal_dir / f"{robot_id}.json")
    deg_map = MotorMap(model.joint_names)
    range_map = MotorMap(model.joint_names, use_degrees=False, calibration=calibration)
    ticks = {}
    for use_degrees, m in ((True, deg_map), (False, range_map)):
        robot = follower(bus.port, cal_dir, robot_id, use_degrees)
        robot.connect(calibrate=False)
        try:
            for qk in q:
                robot.send_action(m.action(qk, 50.0))
        finally:
            robot.disconnect()
        ticks[use_degrees] = {j: np.array(bus.goals[SO101_IDS[j]][-len(q):]) for j in model.joint_names}
    for j in model.joint_names:
        assert np.all(np.abs(ticks[True][j] - ticks[False][j]) <= 1), j


def test_lerobot_teleoperate_drives_the_follower(fake_follower, motion_clips, tmp_path, so101):
    """The real CLI: lerobot-teleoperate --teleop.type=ocra_camera with a recorded clip as the
    source, against the SO-101 follower on the fake bus."""
    bus, cal_dir, robot_id, cal = fake_follower
    exe = Path(sys.executable).with_name("lerobot-teleoperate")
    cmd = [str(exe), "--robot.type=so101_follower", f"--robot.port={bus.port}", f"--robot.id={robot_id}",
           f"--robot.calibration_dir={cal_dir}", "--teleop.type=ocra_camera", f"--teleop.source={motion_clips[0]}",
           f"--teleop.calibration_dir={tmp_path / 'teleop'}", "--teleop_time_s=3", "--fps=30"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-4000:])
    model = so101[0]
    n = len(bus.goals[1])
    assert n > 30, f"only {n} goals reached the servos"
    for k, j in enumerate(model.joint_names):
        got = goal_degrees(bus, cal, j)
        lo, hi = np.degrees(model.lower_np[k]), np.degrees(model.upper_np[k])
        assert np.all((got >= lo - 0.09) & (got <= hi + 0.09)), j
    assert np.ptp(goal_degrees(bus, cal, "shoulder_lift")) > 5.0, "the arm did not move"



def test_lerobot_record_records_an_episode(fake_follower, motion_clips, tmp_path, so101):
    """lerobot-record with the ocra_camera teleoperator: one episode, loadable, its actions
    the goals the servos got."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    bus, cal_dir, robot_id, cal = fake_follower
    exe = Path(sys.executable).with_name("lerobot-record")
    root = tmp_path / "recorded"
    cmd = [str(exe), "--robot.type=so101_follower", f"--robot.port={bus.port}", f"--robot.id={robot_id}",
           f"--robot.calibration_dir={cal_dir}", "--teleop.type=ocra_camera", f"--teleop.source={motion_clips[0]}",
           f"--teleop.calibration_dir={tmp_path / 'teleop'}", "--dataset.repo_id=local/ocra_record", f"--dataset.root={root}",
           "--dataset.num_episodes=1", "--dataset.episode_time_s=2", "--dataset.reset_time_s=0",
           "--dataset.single_task=wave", "--dataset.push_to_hub=false", "--display_data=false"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-4000:])
    ds = LeRobotDataset("local/ocra_record", root=root)
    assert ds.meta.total_episodes == 1 and len(ds) > 20 and ds[0]["task"] == "wave"
    action = np.stack([ds[k]["action"].numpy() for k in range(len(ds))])
    model = so101[0]
    for k, j in enumerate(model.joint_names):  # every recorded action is a goal the servo got
        got = goal_degrees(bus, cal, j)
        assert np.all(np.min(np.abs(action[:, k, None] - got[None, :]), axis=1) <= 360.0 / STS3215_MAX_RES), j
