"""The nodes' packaging and configuration, without starting ROS: parameters, the per-robot
YAML files, the console scripts, the ROS-free library, the skeleton streams. The launch files
are checked in tests/test_launch_files.py, the colcon build in tests/test_colcon_build.py."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from ocra_torch.targets.human import ArmPlausibility

REPO = Path(__file__).resolve().parents[1]
NODES = ("camera_tracker", "ocra_node", "ocra_sim_node", "fake_skeleton_pub", "visualizer")
ROBOTS = ("rx200", "panda", "ur5", "so101")
ROS_MODULES = ("rclpy", "geometry_msgs", "sensor_msgs", "std_msgs", "trajectory_msgs", "builtin_interfaces",
               "action_msgs", "rcl_interfaces", "control_msgs", "launch", "launch_ros")


def all_settings():
    from ocra_torch.nodes import settings as S

    return (S.SimSettings, S.HardwareSettings, S.TrackerSettings, S.FakeSkeletonSettings, S.VisualizerSettings)


# ---------------------------------------------------------------------- parameters
class FakeNode:
    """Stands in for rclpy's Node in ``params.declare``: returns the overrides or the defaults."""

    def __init__(self, **overrides) -> None:
        self.overrides, self.declared = overrides, {}

    def declare_parameter(self, name, default, descriptor):
        self.declared[name] = (default, descriptor)
        return SimpleNamespace(value=self.overrides.get(name, default))


def test_declare_uses_defaults_and_coerces_overrides():
    pytest.importorskip("rcl_interfaces", reason="needs the ros2 extra")
    from ocra_torch.nodes.params import declare
    from ocra_torch.nodes.settings import SimSettings

    node = FakeNode(watchdog_s=1, time_from_start_s="0.2", obey_mocap_state="false", torch_threads=2.0)
    s = declare(node, SimSettings)
    assert s.watchdog_s == 1.0 and isinstance(s.watchdog_s, float)
    assert s.time_from_start_s == 0.2 and s.obey_mocap_state is False and s.torch_threads == 2
    assert s.skeleton_topic == "/human/skeletal_data" and s.frame_id == "mocap_world"  # SPEC defaults
    assert set(node.declared) == {f.name for f in dataclasses.fields(SimSettings)}
    assert node.declared["watchdog_s"][1].dynamic_typing and "stop sending" in node.declared["watchdog_s"][1].description
    with pytest.raises(ValueError, match="parameter 'watchdog_s': expected a float, got 'soon'"):
        declare(FakeNode(watchdog_s="soon"), SimSettings)
    with pytest.raises(ValueError, match="parameter 'torch_threads': expected a int"):
        declare(FakeNode(torch_threads=1.5), SimSettings)


def test_spec_section_1_defaults():
    from ocra_torch.nodes.settings import HardwareSettings, SimSettings

    sim, hw = SimSettings(), HardwareSettings()
    assert (sim.skeleton_topic, sim.gripper_topic, sim.state_topic) == ("/human/skeletal_data", "/human/gripper_cmd", "/mocap/state")
    assert (sim.commanded_topic, sim.joint_states_topic) == ("/ocra/commanded_joints", "/joint_states")
    assert (sim.trajectory_topic, sim.time_from_start_s) == ("/arm_controller/joint_trajectory", 0.15)
    assert hw.arm_action == "/joint_impedance_controller/follow_joint_trajectory"
    assert (hw.min_goal_duration_s, hw.goal_time_tolerance_s, hw.round_up_goal_duration) == (2.0, 1.0, True)
    assert hw.gripper_action == "/gripper_controller/gripper_cmd"
    assert (hw.gripper_open_position, hw.gripper_closed_position, hw.gripper_max_effort) == (0.0, 1.0, 50.0)
    assert sim.watchdog_s == 0.5


# ---------------------------------------------------------------------- config/<robot>.yaml
@pytest.mark.parametrize("robot", ROBOTS)
def test_robot_yaml_sets_every_parameter_of_every_node(robot):
    from ocra_torch.robots import load_robot

    data = yaml.safe_load((REPO / "config" / f"{robot}.yaml").read_text())
    assert list(data) == ["/**"], "one wildcard section, so -p on the command line wins"
    params = data["/**"]["ros__parameters"]
    declared = {}
    for cls in all_settings():
        for f in dataclasses.fields(cls):
            declared.setdefault(f.name, f.default)
    unknown = set(params) - set(declared)
    assert not unknown, f"keys no node declares (typos?): {unknown}"
    missing = set(declared) - set(params) - {"alpha", "beta", "gamma"}  # NaN defaults: the robot config's
    assert not missing, f"parameters missing from config/{robot}.yaml: {missing}"
    assert params["robot"] == robot
    for k, v in params.items():
        d = declared[k]
        assert type(v) is type(d) or (isinstance(d, float) and isinstance(v, (int, float))), (k, v, d)
    load_robot(params["robot"])


# The launch files: tests/test_launch_files.py.


# ---------------------------------------------------------------------- installed entry points, data files
def test_console_scripts_for_every_node():
    eps = {ep.name: ep for ep in importlib.metadata.entry_points(group="console_scripts")}
    for name in NODES:
        assert name in eps, f"console script {name} is not installed; pip install -e ."
        assert eps[name].value == f"ocra_torch.nodes.{name}:main"
        assert (Path(sys.executable).parent / name).exists()
    pytest.importorskip("rclpy", reason="loading the node modules needs the ros2 extra")
    for name in NODES:
        assert callable(eps[name].load())


def test_setup_py_data_files_for_colcon(monkeypatch):
    import setuptools

    got = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: got.update(kw))
    monkeypatch.chdir(REPO)
    exec(compile((REPO / "setup.py").read_text(), "setup.py", "exec"), {"__name__": "__main__"})
    files = dict(got["data_files"])
    assert files["share/ament_index/resource_index/packages"] == ["resource/ocra_torch"]
    assert files["share/ocra_torch"] == ["package.xml"]
    assert {Path(f).name for f in files["share/ocra_torch/config"]} == {f"{r}.yaml" for r in ROBOTS}
    assert {Path(f).name for f in files["share/ocra_torch/launch"]} == {"sim.launch.py", "hardware.launch.py", "camera.launch.py"}
    for paths in files.values():
        assert all((REPO / p).is_file() for p in paths)
    xml = (REPO / "package.xml").read_text()
    assert "<name>ocra_torch</name>" in xml and "<build_type>ament_python</build_type>" in xml
    assert "script_dir=$base/lib/ocra_torch" in (REPO / "setup.cfg").read_text()


def test_library_has_no_ros_imports():
    pattern = re.compile(rf"^\s*(from|import)\s+({'|'.join(ROS_MODULES)})\b", re.M)
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "ocra_torch").rglob("*.py") if pattern.search(p.read_text())]
    assert offenders == [], f"ROS imports inside the library (they belong in nodes/): {offenders}"


# ---------------------------------------------------------------------- streams and control logic
def test_skeleton_streams():
    from ocra_torch.nodes.streams import arc_clip, demo_clip, gripper_at, make_clip

    arc = arc_clip(fps=30.0, period_s=5.0)
    assert len(arc.t_s) == 150 and bool(arc.frames.valid_mask().all())
    upper = (arc.frames.p_elbow_m - arc.frames.p_shoulder_m).norm(dim=-1)
    assert np.allclose(upper.numpy(), 0.30)
    assert arc.index_at(0.0, True) == 0 and arc.index_at(5.0 + 1.5 / 30, True) == 1 and arc.index_at(7.0, False) is None
    assert gripper_at(arc, 0, 0.5, 4.0) is True and gripper_at(arc, 0, 2.5, 4.0) is False and gripper_at(arc, 0, 3.0, 0.0)
    demo = demo_clip(duration_s=2.0)
    assert len(demo.t_s) == 60 and demo.source == "demo"
    with pytest.raises(ValueError, match="needs the file parameter"):
        make_clip("replay", 30.0, 8.0, "right", "")
    with pytest.raises(ValueError, match="mode must be one of"):
        make_clip("dance", 30.0, 8.0, "right", "")


def test_replay_clip_from_a_bvh():
    bvh = REPO.parent / "shared" / "motion" / "dataset-1_call_normal_001.bvh"
    if not bvh.is_file():
        pytest.skip(f"shared motion clip not found at {bvh}")
    from ocra_torch.nodes.streams import replay_clip

    clip = replay_clip(str(bvh))
    assert clip.t_s[0] == 0.0 and np.all(np.diff(clip.t_s) > 0) and bool(clip.frames.valid_mask().all())


def test_watchdog_latest_slot_and_command_clock():
    from ocra_torch.nodes.control import CommandClock, LatestSlot, Watchdog

    w = Watchdog(0.5)
    assert w.stale and not w.check(10.0)
    assert w.feed(10.0) is True and not w.stale  # started
    assert not w.check(10.4) and w.check(10.6) and w.stale and not w.check(11.0)
    assert w.feed(11.0) is True and w.feed(11.1) is False
    # expired() reads the clock: stale past the timeout even before check() has run
    assert not w.expired(11.5) and w.expired(11.7) and not w.stale
    assert Watchdog(0.5).expired(0.0)  # nothing received yet
    slot = LatestSlot()
    for k in range(3):
        slot.put(k)
    assert slot.take(0.01) == 2 and slot.dropped == 2 and slot.take(0.01) is None
    # wake() ends a waiting take (the watchdog hands the solver thread its stop this way)
    import threading

    out = []
    waiter = threading.Thread(target=lambda: out.append(slot.take(600.0)))
    waiter.start()
    slot.wake()
    waiter.join(60.0)
    assert out == [None]
    slot.put(7)
    slot.wake()
    assert slot.take(0.01) == 7 and slot.take(0.01) is None  # an item still comes out; the wake is used up
    clock = CommandClock(max_step_s=0.15)
    assert clock.tick(100.0) == 0.0 and clock.tick(100.05) == pytest.approx(0.05)
    assert clock.tick(102.0) == pytest.approx(0.2)  # a 1.95 s gap counts as 0.15 s


def test_loss_and_retargeter_config_from_parameters():
    from ocra_torch.command import JerkLimitConfig
    from ocra_torch.loss.terms import LossConfig
    from ocra_torch.nodes.control import loss_config, retargeter_config
    from ocra_torch.nodes.settings import SimSettings
    from ocra_torch.retargeter import RetargeterConfig

    base = LossConfig(alpha=0.67, beta=0.33, gamma=1.34)
    assert loss_config(base, SimSettings()) == dataclasses.replace(base, kind="exact")
    assert loss_config(base, SimSettings(beta=0.5, loss_kind="reference")).beta == 0.5
    rc = retargeter_config(SimSettings())
    assert rc.command == RetargeterConfig().command and math.isinf(rc.stale_after_s)  # the library's live command generator
    assert rc.command.synchronization == "time"
    assert retargeter_config(SimSettings(jerk_limited=False)).command is None
    scaled = retargeter_config(SimSettings(velocity_scale=0.5, acceleration_scale=0.25, jerk_scale=2.0, target_velocity="estimate",
                                           synchronization="joint"))  # fmt: skip
    assert scaled.command == JerkLimitConfig(velocity_scale=0.5, acceleration_scale=0.25, jerk_scale=2.0, target_velocity="estimate",
                                             synchronization="joint")  # fmt: skip
    for bad in (dict(jerk_scale=0.0), dict(target_velocity="fast"), dict(synchronization="phase"), dict(brake_sample_s=0.0)):
        with pytest.raises(ValueError, match="parameter"):
            retargeter_config(SimSettings(**bad))
    assert rc.hypotheses is None  # the branch search is off by default, as in the library
    assert retargeter_config(SimSettings(hypotheses=5)).hypotheses.num_hypotheses == 5
    assert rc.filter is not None and retargeter_config(SimSettings(input_filter=False)).filter is None
    assert rc.plausibility == ArmPlausibility()  # the library's limits by default
    assert retargeter_config(SimSettings(max_segment_m=3.0)).plausibility.max_segment_m == 3.0
    with pytest.raises(ValueError, match="parameter max_segment_m"):
        retargeter_config(SimSettings(max_segment_m=0.0))


def test_max_segment_parameter_reaches_the_skeleton_check():
    """A skeleton with a 2 m forearm (a long robot's arm, fed with normalize none) is corrupt
    data under the default 1.5 m and a valid arm once max_segment_m is raised above it."""
    pytest.importorskip("geometry_msgs", reason="the skeleton message needs the ros2 extra")
    from geometry_msgs.msg import Pose, PoseArray

    from ocra_torch.nodes.conversions import BadSkeleton, pose_array_to_frames
    from ocra_torch.nodes.control import retargeter_config
    from ocra_torch.nodes.settings import SimSettings

    msg = PoseArray()
    msg.header.frame_id = "torso"
    for x, y, z in ((0.0, 0.0, 0.0), (0.0, 0.0, -1.2), (2.0, 0.0, -1.2)):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    with pytest.raises(BadSkeleton, match="implausibly long forearm"):
        pose_array_to_frames(msg, "torso", "right", retargeter_config(SimSettings()).plausibility)
    frames = pose_array_to_frames(msg, "torso", "right", retargeter_config(SimSettings(max_segment_m=3.0)).plausibility)
    assert bool(frames.valid_mask(ArmPlausibility(max_segment_m=3.0)))


def test_workspace_parameter():
    from ocra_torch.nodes.control import workspace_param
    from ocra_torch.targets.normalize import WorkspaceMap

    assert workspace_param("default") is None and workspace_param("") is None
    assert workspace_param("identity") == WorkspaceMap()
    assert workspace_param(" 0, -75, 0 ") == WorkspaceMap(rpy_deg=(0.0, -75.0, 0.0))
    for bad in ("up", "0,-75", "a,b,c"):
        with pytest.raises(ValueError, match="parameter workspace"):
            workspace_param(bad)


def test_target_maker_mirrors_a_left_arm_and_normalises():
    from ocra_torch.targets.human import HumanFrames
    from ocra_torch.robots import load_robot
    from ocra_torch.tracking.target import TargetMaker

    arm = load_robot("rx200")[0].proportions()
    left = HumanFrames.from_arrays([0, 0.2, 1.4], [0.1, 0.45, 1.2], [0.4, 0.4, 1.1], [0, 0, 0, 1], side="left")
    t = TargetMaker(arm)(left)
    assert t.side == "right"
    assert float((t.p_elbow_m - t.p_shoulder_m).norm()) == pytest.approx(arm.upper_arm_m)
    assert float(t.p_elbow_m[1] - t.p_shoulder_m[1]) < 0  # the left arm out to the left drives the robot out to its right
    with pytest.raises(ValueError, match="normalize must be one of"):
        TargetMaker(arm, "stretch")
