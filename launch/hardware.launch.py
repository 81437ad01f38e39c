"""The real arm: camera_tracker -> ocra_node -> FollowJointTrajectory / GripperCommand, plus the visualiser.

    ros2 launch ocra_torch hardware.launch.py robot:=rx200 source:=oakd viz:=true

The arm's controller (action servers) and its /joint_states come from the robot's own
bringup; ocra_node waits for them. Every node reads config/<robot>.yaml.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    arg = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params = str(Path(get_package_share_directory("ocra_torch")) / "config" / f"{arg('robot')}.yaml")
    nodes = [
        Node(package="ocra_torch", executable="camera_tracker", output="screen",
             parameters=[params, {"source": arg("source"), "preview": arg("preview") == "true"}]),
        Node(package="ocra_torch", executable="ocra_node", output="screen", parameters=[params]),
    ]
    if arg("viz") == "true":
        nodes.append(Node(package="ocra_torch", executable="visualizer", output="screen", parameters=[params]))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("robot", default_value="rx200", description="built-in robot: rx200, panda, ur5, so101"),
        DeclareLaunchArgument("source", default_value="oakd", description="oakd, oakd:rgb, webcam, webcam:N or a video file"),
        DeclareLaunchArgument("preview", default_value="true", description="show the camera preview (c: calibrate again)"),
        DeclareLaunchArgument("viz", default_value="true", description="start the rerun visualiser"),
        OpaqueFunction(function=_nodes),
    ])
