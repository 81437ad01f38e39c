"""The plugin is found and built the way LeRobot's CLI does it."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_discovered_by_distribution_name_and_built_from_the_cli_arguments(tmp_path):
    # A fresh interpreter: nothing has imported the plugin before LeRobot's discovery runs.
    code = textwrap.dedent(f"""
        import sys
        import draccus
        from lerobot.scripts.lerobot_teleoperate import TeleoperateConfig
        from lerobot.teleoperators import TeleoperatorConfig, make_teleoperator_from_config
        from lerobot.utils.import_utils import register_third_party_plugins

        assert "lerobot_teleoperator_ocra" not in sys.modules
        assert "ocra_camera" not in TeleoperatorConfig.get_known_choices()
        register_third_party_plugins()
        assert "lerobot_teleoperator_ocra" in sys.modules
        assert "ocra_camera" in TeleoperatorConfig.get_known_choices()
        cfg = draccus.parse(TeleoperateConfig, args=[
            "--teleop.type=ocra_camera", "--teleop.source=synthetic", "--teleop.calibration_dir={tmp_path}",
            "--teleop.joint_sign={{wrist_roll: -1}}", "--teleop.joint_offset_deg={{shoulder_lift: 2.5}}",
            "--teleop.stale_after_s=0.3", "--robot.type=so101_follower", "--robot.port=/dev/null",
        ])
        teleop = make_teleoperator_from_config(cfg.teleop)
        print(type(teleop).__module__, type(teleop).__name__, teleop.name, cfg.teleop.type)
        print(sorted(teleop.action_features))
        print(teleop.motors.sign.tolist(), teleop.motors.offset_deg.tolist(), teleop.config.stale_after_s)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines[-3] == "lerobot_teleoperator_ocra.ocra_camera OcraCamera ocra_camera ocra_camera"
    assert lines[-2] == str(sorted(f"{m}.pos" for m in
                                   ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")))  # fmt: skip
    # the robot's joints in order: shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll
    assert lines[-1] == "[1.0, 1.0, 1.0, 1.0, -1.0] [0.0, 2.5, 0.0, 0.0, 0.0] 0.3"


def test_the_robot_joints_are_the_followers_motors(so101, tmp_path):
    """The default mapping's premise: our SO-101 joints are the follower's motors by name, and
    our URDF is TheRobotStudio's "new calibration" one (zero at the calibration's middle pose)."""
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    model, cfg = so101
    follower = SO101Follower(SO101FollowerConfig(port="/dev/null", id="x", calibration_dir=tmp_path))
    assert list(follower.bus.motors) == [*model.joint_names, "gripper"]
    assert set(follower.action_features) == {f"{m}.pos" for m in follower.bus.motors}
    assert '<robot name="so101_new_calib">' in cfg.urdf_path().read_text()
