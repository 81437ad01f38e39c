"""The camera tracker alone (publishes /human/skeletal_data, /human/gripper_cmd, /mocap/state).

    ros2 launch ocra_torch camera.launch.py robot:=rx200 source:=webcam preview:=true
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

# the robots with a config/<robot>.yaml (tests/test_launch_files.py checks the two agree)
ROBOTS = ["rx200", "panda", "ur5", "so101"]
BOOL = ["true", "false"]


def _nodes(context):
    arg = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params = str(Path(get_package_share_directory("ocra_torch")) / "config" / f"{arg('robot')}.yaml")
    return [Node(package="ocra_torch", executable="camera_tracker", output="screen",
                 parameters=[params, {"source": arg("source"), "preview": arg("preview") == "true"}])]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("robot", default_value="rx200", choices=ROBOTS, description="whose proportions the arm is scaled to"),
        DeclareLaunchArgument("source", default_value="oakd", description="oakd, oakd:rgb, webcam, webcam:N or a video file"),
        DeclareLaunchArgument("preview", default_value="true", choices=BOOL, description="show the camera preview (c: calibrate again)"),
        OpaqueFunction(function=_nodes),
    ])
