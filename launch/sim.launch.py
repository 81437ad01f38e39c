"""Simulation: fake_skeleton_pub (or the camera) -> ocra_sim_node -> the simulator's controller, plus the visualiser.

    ros2 launch ocra_torch sim.launch.py robot:=rx200 input:=fake mode:=demo viz:=true
    ros2 launch ocra_torch sim.launch.py robot:=panda input:=camera source:=webcam

Every node reads config/<robot>.yaml from this package's share folder.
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
    nodes = [Node(package="ocra_torch", executable="ocra_sim_node", parameters=[params], output="screen")]
    if arg("input") == "fake":
        nodes.append(Node(package="ocra_torch", executable="fake_skeleton_pub", output="screen",
                          parameters=[params, {"mode": arg("mode"), "file": arg("file")}]))
    elif arg("input") == "camera":
        nodes.append(Node(package="ocra_torch", executable="camera_tracker", output="screen",
                          parameters=[params, {"source": arg("source"), "preview": arg("preview") == "true"}]))
    else:
        raise ValueError(f"input must be 'fake' or 'camera', got {arg('input')!r}")
    if arg("viz") == "true":
        nodes.append(Node(package="ocra_torch", executable="visualizer", output="screen", parameters=[params]))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("robot", default_value="rx200", choices=ROBOTS, description="built-in robot: rx200, panda, ur5, so101"),
        DeclareLaunchArgument("input", default_value="fake", choices=["fake", "camera"], description="fake (fake_skeleton_pub) or camera (camera_tracker)"),
        DeclareLaunchArgument("mode", default_value="arc", choices=["arc", "demo", "replay"], description="fake input: arc, demo or replay"),
        DeclareLaunchArgument("file", default_value="", description="fake input, replay mode: the recorded file"),
        DeclareLaunchArgument("source", default_value="oakd", description="camera input: oakd, webcam, a video file"),
        DeclareLaunchArgument("preview", default_value="false", choices=BOOL, description="camera input: show the preview window"),
        DeclareLaunchArgument("viz", default_value="true", choices=BOOL, description="start the rerun visualiser"),
        OpaqueFunction(function=_nodes),
    ])
