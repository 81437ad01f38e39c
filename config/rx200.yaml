# ROS 2 parameters for Interbotix ReactorX 200 (the reference's robot): every node of ocra_torch, SPEC section 1 defaults.
# One /** section: each node reads the names it declares; -p name:=value on the command line wins.
#   ros2 launch ocra_torch sim.launch.py robot:=rx200
#   ocra_sim_node --ros-args --params-file config/rx200.yaml
# Joints: waist, shoulder, elbow, wrist_angle, wrist_rotate; loss weights come from the robot config
# (0.1, 2.0, 13.4: docs/robots.md, five-joint arms); add alpha: / beta: / gamma: to override.
/**:
  ros__parameters:
    # robot and skeleton (all nodes)
    robot: rx200  # built-in robot name or robot YAML file
    urdf: ""  # another arm: its URDF file (needs ee_link); overrides robot
    ee_link: ""  # end-effector link (with urdf, or to override the robot's)
    chain: ""  # chain-point preset of the robot config ('' = default)
    workspace: default  # where the human arm lands about the robot shoulder: default (the robot config's) | identity | R,P,Y degrees
    skeleton_topic: /human/skeletal_data  # geometry_msgs/PoseArray: shoulder, elbow, hand
    frame_id: mocap_world  # the skeleton's frame_id; messages in another frame are dropped
    gripper_topic: /human/gripper_cmd  # std_msgs/Bool: True = open
    state_topic: /mocap/state  # std_msgs/String: CALIBRATION or TRACKING
    side: right  # the human arm the skeleton describes: right or left (a left arm is mirrored)
    # control nodes (ocra_node and ocra_sim_node)
    normalize: direction  # direction | uniform | metric | none (skeleton already in robot frame and lengths)
    obey_mocap_state: true  # send nothing while the tracker reports CALIBRATION
    commanded_topic: /ocra/commanded_joints  # sensor_msgs/JointState: every command sent
    solve_info_topic: /ocra/solve_info  # std_msgs/Float64MultiArray: ok, loss terms, EE error, solve time
    joint_states_topic: /joint_states  # sensor_msgs/JointState: the robot's measured joints (read by name)
    watchdog_s: 0.5  # no valid skeleton for this long: stop sending and hold
    max_skeleton_age_s: 0.5  # skeletons stamped longer ago than this are rejected, and no command leaves from one older than this
    max_future_stamp_s: 0.05  # skeletons stamped more than this ahead of the node's clock are rejected (clock skew allowed)
    loss_kind: exact  # exact | reference (SPEC section 4 as written)
    warm_solver: lbfgs  # lbfgs (warm L-BFGS, exact) | slsqp (the reference's)
    jerk_limited: true  # jerk-limited commands (Ruckig): each joint within its velocity, acceleration and jerk limits; false: the solution as it is
    velocity_scale: 1.0  # command velocity limit as a multiple of the URDF velocity
    acceleration_scale: 1.0  # command acceleration limit as a multiple of the robot YAML's (motion_limits)
    jerk_scale: 1.0  # command jerk limit as a multiple of the robot YAML's (motion_limits)
    target_velocity: zero  # zero (arrive at each solution at rest: closest on fast motion) | estimate (closest on slow motion); docs/solvers.md
    synchronization: time  # time (joints arrive together: straight for the solution, a still arm gives a still gripper) | joint (each joint as fast as it can)
    brake_sample_s: 0.02  # watchdog: the stop trajectory sent is sampled this often (s)
    reach_margin: 1.05  # targets farther than margin x robot reach are not solved
    max_segment_m: 1.5  # an arm segment longer than this (m) is corrupt data: no command (raise for a robot with longer segments)
    input_filter: true  # One Euro filter + deadband on the targets: a still arm gives a still robot (docs/tracking.md)
    hypotheses: 0  # other IK branches tracked beside the warm solve (0: off; docs/solvers.md)
    torch_threads: 1  # torch CPU threads (1: fastest for one-frame solves; 0 = torch's default)
    # ocra_sim_node
    trajectory_topic: /arm_controller/joint_trajectory  # trajectory_msgs/JointTrajectory: one point per command; the watchdog's stop as several
    time_from_start_s: 0.15  # time_from_start of the trajectory point
    group_command_topic: ""  # also publish std_msgs/Float64MultiArray here (a joint-group controller); '' = off
    # ocra_node
    arm_action: /joint_impedance_controller/follow_joint_trajectory  # control_msgs/action/FollowJointTrajectory
    min_goal_duration_s: 2.0  # goal duration = max(this, ceil(max |q_goal - q_now| / goal_max_velocity))
    goal_max_velocity_rad_s: 1.0  # v_max of the goal-duration rule (SPEC gives no value; 1 rad/s)
    round_up_goal_duration: true  # the reference rounds the duration up to whole seconds
    goal_time_tolerance_s: 1.0  # goal_time_tolerance of each goal
    wait_for_goal_result: true  # no new solve while an arm goal is running (the reference)
    gripper_action: /gripper_controller/gripper_cmd  # control_msgs/action/GripperCommand; '' = no gripper
    gripper_open_position: 0.0  # GripperCommand position for open
    gripper_closed_position: 1.0  # GripperCommand position for closed
    gripper_max_effort: 50.0  # GripperCommand max_effort
    server_wait_s: 10.0  # how long to wait for each action server at start (then keep trying)
    require_joint_states: true  # send no goal before the robot's joint states are known
    # camera_tracker
    source: oakd  # oakd | oakd:rgb | webcam | webcam:N | a video file | an image, folder or glob
    realtime: true  # video files: pace the frames at the file's rate
    loop_video: false  # video files: start again at the end
    image_fps: 1.0  # image sources: frames per second
    require_calibration: true  # hold a T-pose before tracking starts
    calibration_frames: 45  # consecutive T-pose frames needed
    use_depth: true  # correct the arm with the aligned depth where valid (OAK-D)
    pose_model: ""  # '' = legacy MediaPipe pose from the wheel; else a pose_landmarker .task file
    hand_model: ""  # '' = legacy MediaPipe hands from the wheel; else a hand_landmarker .task file
    pinch_close_below: 0.4  # pinch ratio below this: closed
    pinch_open_above: 0.7  # pinch ratio above this: open
    pinch_vote_frames: 5  # majority vote over this many frames
    preview: false  # show the camera image with the skeleton (keys: c = recalibrate, q = quit)
    wait_for_subscribers_s: 0.0  # before the first frame, wait up to this long for a subscriber on each output topic
    # fake_skeleton_pub
    mode: arc  # arc | demo | replay
    file: ""  # replay: the recorded file (BVH, rosbag2, CSV, NPZ, video)
    rate_hz: 30.0  # publishing rate
    loop: true  # start again at the end
    duration_s: 8.0  # demo: motion length
    gripper_period_s: 4.0  # arc/demo: the gripper toggles every half period (0 = always open)
    # visualizer
    viewer: spawn  # spawn (native viewer) | serve (web viewer) | save (.rrd file)
    bind_address: 127.0.0.1  # spawn / serve: the address the viewer listens on (0.0.0.0 = every interface)
    rrd_path: ""  # save: the .rrd file to write
