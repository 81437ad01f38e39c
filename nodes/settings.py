"""Every node's parameters, with the reference values of SPEC section 1 as defaults.

Each dataclass is one node's parameter set (``params.declare`` turns the fields into ROS
parameters of the same names). ``config/<robot>.yaml`` sets the robot-specific ones for all
nodes at once (``/**: ros__parameters: ...``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import param

@dataclass(frozen=True)
class RobotSettings:
    robot: str = param("rx200", "built-in robot name or robot YAML file")
    urdf: str = param("", "another arm: its URDF file (needs ee_link); overrides robot")
    ee_link: str = param("", "end-effector link (with urdf, or to override the robot's)")
    chain: str = param("", "chain-point preset of the robot config ('' = default)")
    workspace: str = param(
        "default", "where the human arm lands about the robot shoulder: default (the robot config's) | identity | R,P,Y degrees")


@dataclass(frozen=True)
class SkeletonSettings:
    skeleton_topic: str = param("/human/skeletal_data", "geometry_msgs/PoseArray: shoulder, elbow, hand")
    frame_id: str = param("mocap_world", "the skeleton's frame_id; messages in another frame are dropped")
    gripper_topic: str = param("/human/gripper_cmd", "std_msgs/Bool: True = open")
    state_topic: str = param("/mocap/state", "std_msgs/String: CALIBRATION or TRACKING")
    side: str = param("right", "the human arm the skeleton describes: right or left (a left arm is mirrored)")


@dataclass(frozen=True)
class ControlSettings(RobotSettings, SkeletonSettings):
    """Shared by ocra_node and ocra_sim_node."""

    normalize: str = param("direction", "direction | uniform | metric | none (skeleton already in robot frame and lengths)")
    obey_mocap_state: bool = param(True, "send nothing while the tracker reports CALIBRATION")
    commanded_topic: str = param("/ocra/commanded_joints", "sensor_msgs/JointState: every command sent")
    solve_info_topic: str = param("/ocra/solve_info", "std_msgs/Float64MultiArray: ok, loss terms, EE error, solve time")
    joint_states_topic: str = param("/joint_states", "sensor_msgs/JointState: the robot's measured joints (read by name)")
    watchdog_s: float = param(0.5, "no valid skeleton for this long: stop sending and hold")
    max_skeleton_age_s: float = param(
        0.5, "skeletons stamped longer ago than this are rejected, and no command leaves from one older than this")
    max_future_stamp_s: float = param(0.05, "skeletons stamped more than this ahead of the node's clock are rejected (clock skew allowed)")
    loss_kind: str = param("exact", "exact | reference (SPEC section 4 as written)")
    alpha: float = param(math.nan, "shape weight (NaN = the robot config's)")
    beta: float = param(math.nan, "orientation weight (NaN = the robot config's)")
    gamma: float = param(math.nan, "end-effector weight (NaN = the robot config's)")
    warm_solver: str = param("lbfgs", "lbfgs (warm L-BFGS, exact) | slsqp (the reference's)")
    jerk_limited: bool = param(
        True, "jerk-limited commands (Ruckig): each joint within its velocity, acceleration and jerk limits; "
        "false: the solution is sent as it is (no motion limits)")
    velocity_scale: float = param(1.0, "command velocity limit as a multiple of the URDF velocity")
    acceleration_scale: float = param(1.0, "command acceleration limit as a multiple of the robot YAML's (motion_limits)")
    jerk_scale: float = param(1.0, "command jerk limit as a multiple of the robot YAML's (motion_limits)")
    target_velocity: str = param(
        "zero", "zero (the command heads for each solution to arrive at rest: closest on fast motion) | estimate "
        "(arrives moving with the solution stream: closest on slow motion); docs/solvers.md")
    synchronization: str = param(
        "time", "time (the joints of each plan arrive together: the command heads straight for the solution, a still "
        "arm gives a still gripper) | joint (each joint as fast as its own limits allow); docs/solvers.md")
    brake_sample_s: float = param(0.02, "watchdog: the stop trajectory sent is sampled this often (s)")
    reach_margin: float = param(1.05, "targets farther than margin x robot reach are not solved")
    max_segment_m: float = param(
        1.5, "an arm segment (in the skeleton, or of the target at robot scale) longer than this (m) is corrupt data: "
        "no command; raise it for a robot whose segments exceed it")
    input_filter: bool = param(True, "One Euro filter + deadband on the targets: a still arm gives a still robot (docs/tracking.md)")
    hypotheses: int = param(0, "other IK branches tracked beside the warm solve; the stream moves to one that stays better (0: off; docs/solvers.md)")
    torch_threads: int = param(1, "torch CPU threads (1: fastest for one-frame solves, measured 15 ms vs 108 ms on a busy 2-core CPU; 0 = torch's default)")


@dataclass(frozen=True)
class SimSettings(ControlSettings):
    trajectory_topic: str = param(
        "/arm_controller/joint_trajectory", "trajectory_msgs/JointTrajectory: one point per command; the watchdog's stop as several")
    time_from_start_s: float = param(0.15, "time_from_start of the trajectory point")
    group_command_topic: str = param("", "also publish std_msgs/Float64MultiArray here (a joint-group controller); '' = off")


@dataclass(frozen=True)
class HardwareSettings(ControlSettings):
    arm_action: str = param("/joint_impedance_controller/follow_joint_trajectory", "control_msgs/action/FollowJointTrajectory")
    min_goal_duration_s: float = param(2.0, "goal duration = max(this, ceil(max |q_goal - q_now| / goal_max_velocity))")
    goal_max_velocity_rad_s: float = param(1.0, "v_max of the goal-duration rule (SPEC gives no value; 1 rad/s)")
    round_up_goal_duration: bool = param(True, "the reference rounds the duration up to whole seconds")
    goal_time_tolerance_s: float = param(1.0, "goal_time_tolerance of each goal")
    wait_for_goal_result: bool = param(True, "no new solve while an arm goal is running (the reference)")
    gripper_action: str = param("/gripper_controller/gripper_cmd", "control_msgs/action/GripperCommand; '' = no gripper")
    gripper_open_position: float = param(0.0, "GripperCommand position for open")
    gripper_closed_position: float = param(1.0, "GripperCommand position for closed")
    gripper_max_effort: float = param(50.0, "GripperCommand max_effort")
    server_wait_s: float = param(10.0, "how long to wait for each action server at start (then keep trying)")
    require_joint_states: bool = param(True, "send no goal before the robot's joint states are known")


@dataclass(frozen=True)
class FakeSkeletonSettings(SkeletonSettings):
    mode: str = param("arc", "arc | demo | replay")
    file: str = param("", "replay: the recorded file (BVH, rosbag2, CSV, NPZ, video)")
    rate_hz: float = param(30.0, "publishing rate")
    loop: bool = param(True, "start again at the end")
    duration_s: float = param(8.0, "demo: motion length")
    gripper_period_s: float = param(4.0, "arc/demo: the gripper toggles every half period (0 = always open)")


@dataclass(frozen=True)
class TrackerSettings(RobotSettings, SkeletonSettings):
    source: str = param("oakd", "oakd | oakd:rgb | webcam | webcam:N | a video file | an image, folder or glob")
    realtime: bool = param(True, "video files: pace the frames at the file's rate")
    loop_video: bool = param(False, "video files: start again at the end")
    image_fps: float = param(1.0, "image sources: frames per second")
    normalize: str = param("direction", "direction | uniform | metric: scaling to the robot's proportions")
    require_calibration: bool = param(True, "hold a T-pose before tracking starts")
    calibration_frames: int = param(45, "consecutive T-pose frames needed")
    use_depth: bool = param(True, "correct the arm with the aligned depth where valid (OAK-D)")
    pose_model: str = param("", "'' = legacy MediaPipe pose from the wheel; else a pose_landmarker .task file")
    hand_model: str = param("", "'' = legacy MediaPipe hands from the wheel; else a hand_landmarker .task file")
    pinch_close_below: float = param(0.4, "pinch ratio below this: closed")
    pinch_open_above: float = param(0.7, "pinch ratio above this: open")
    pinch_vote_frames: int = param(5, "majority vote over this many frames")
    preview: bool = param(False, "show the camera image with the skeleton (keys: c = recalibrate, q = quit)")
    wait_for_subscribers_s: float = param(
        0.0, "before the first frame, wait up to this long for a subscriber on each output topic "
        "(a recorded source processed faster than real time then loses no frame to discovery)")


@dataclass(frozen=True)
class VisualizerSettings(RobotSettings, SkeletonSettings):
    commanded_topic: str = param("/ocra/commanded_joints", "the commanded robot")
    joint_states_topic: str = param("/joint_states", "the actual robot")
    solve_info_topic: str = param("/ocra/solve_info", "loss terms and solve time")
    normalize: str = param("direction", "as the control node's: the human chain is drawn as the solver sees it")
    viewer: str = param("spawn", "spawn (native viewer) | serve (web viewer) | save (.rrd file)")
    bind_address: str = param("127.0.0.1", "spawn / serve: the address the viewer listens on (0.0.0.0 = every interface)")
    rrd_path: str = param("", "save: the .rrd file to write")
    rate_hz: float = param(30.0, "how often the latest data is logged")
