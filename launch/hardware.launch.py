"""The real arm: camera_tracker -> ocra_node -> FollowJointTrajectory / GripperCommand, plus the visualiser.

    ros2 launch ocra_torch hardware.launch.py robot:=rx200 source:=oakd viz:=true
    ros2 launch ocra_torch hardware.launch.py robot:=rx200 security:=true keystore:=$HOME/ocra_keystore

The arm's controller (action servers) and its /joint_states come from the robot's own
bringup; ocra_node waits for them. Every node reads config/<robot>.yaml.

``security:=true`` runs every node with SROS2 (docs/ros.md, "Security"): ROS_SECURITY_ENABLE=true,
ROS_SECURITY_STRATEGY=Enforce (a node whose enclave is missing or invalid does not start,
it never falls back to open DDS) and ROS_SECURITY_KEYSTORE=``keystore`` (default: the
environment's ROS_SECURITY_KEYSTORE), each node in its own enclave ``/ocra/<executable>``.
The robot's bringup must run with security too, with enclaves of the same keystore.
"""

import os
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

# the robots with a config/<robot>.yaml (tests/test_launch_files.py checks the two agree)
ROBOTS = ["rx200", "panda", "ur5", "so101"]
BOOL = ["true", "false"]

ENCLAVE_ROOT = "/ocra"


def _security(arg, executables):
    """{executable: Node keyword arguments} that put each node in its enclave; {} when security is off."""
    if arg("security") not in ("true", "false"):
        raise ValueError(f"security must be true or false, got {arg('security')!r}")
    if arg("security") == "false":
        return {}
    keystore = arg("keystore") or os.environ.get("ROS_SECURITY_KEYSTORE", "")
    if not keystore:
        raise ValueError("security:=true needs keystore:=DIR (or ROS_SECURITY_KEYSTORE): the SROS2 keystore, see docs/ros.md")
    keystore = str(Path(keystore).expanduser().resolve())
    missing = [f"{ENCLAVE_ROOT}/{exe}" for exe in executables
               if not (Path(keystore) / "enclaves" / ENCLAVE_ROOT.strip("/") / exe).is_dir()]
    if missing:
        raise ValueError(f"keystore {keystore} has no enclave {', '.join(missing)}; create each with "
                         f"`ros2 security create_enclave {keystore} ENCLAVE` (docs/ros.md)")
    env = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce", "ROS_SECURITY_KEYSTORE": keystore}
    return {exe: {"additional_env": env, "ros_arguments": ["--enclave", f"{ENCLAVE_ROOT}/{exe}"]} for exe in executables}


def _nodes(context):
    arg = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params = str(Path(get_package_share_directory("ocra_torch")) / "config" / f"{arg('robot')}.yaml")
    wanted = ["camera_tracker", "ocra_node"] + (["visualizer"] if arg("viz") == "true" else [])
    secure = _security(arg, wanted)
    extra = {
        "camera_tracker": [{"source": arg("source"), "preview": arg("preview") == "true"}],
        "ocra_node": [],
        "visualizer": [],
    }
    return [Node(package="ocra_torch", executable=exe, output="screen", parameters=[params, *extra[exe]], **secure.get(exe, {}))
            for exe in wanted]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("robot", default_value="rx200", choices=ROBOTS, description="built-in robot: rx200, panda, ur5, so101"),
        DeclareLaunchArgument("source", default_value="oakd", description="oakd, oakd:rgb, webcam, webcam:N or a video file"),
        DeclareLaunchArgument("preview", default_value="true", choices=BOOL, description="show the camera preview (c: calibrate again)"),
        DeclareLaunchArgument("viz", default_value="true", choices=BOOL, description="start the rerun visualiser"),
        DeclareLaunchArgument("security", default_value="false", choices=BOOL,
                              description="true: SROS2, every node in its enclave /ocra/<executable>, strategy Enforce"),
        DeclareLaunchArgument("keystore", default_value="",
                              description="with security: the SROS2 keystore ('' = $ROS_SECURITY_KEYSTORE)"),
        OpaqueFunction(function=_nodes),
    ])
