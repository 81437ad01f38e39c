# Universal Robots UR5 (CB3), from the example-robot-data package. The shoulder point is
# shoulder_link: on the base joint axis, so the pan does not move it (upper_arm_link does).
name: ur5
description: Universal Robots UR5, 6-DOF arm (example-robot-data)
urdf: example-robot-data://ur_description/urdf/ur5_robot.urdf
root_link: base_link
ee_link: ee_link
shoulder_link: shoulder_link
elbow_link: forearm_link
chain_links: [shoulder_link, forearm_link, ee_link]
chain_presets:
  detailed: [shoulder_link, forearm_link, wrist_1_link, ee_link]
loss: {alpha: 0.67, beta: 0.33, gamma: 1.34}
# the human arm about the robot shoulder (docs/robots.md, workspace mapping): the identity; a pitch
# lowers no limit share here (the UR5's joints have +-2 pi) and worsens the p90 loss on the clips
workspace: {rpy_deg: [0, 0, 0], offset_m: [0, 0, 0], scale: 1}
# acceleration (rad/s^2) and jerk (rad/s^3) limits of the commanded motion: the acceleration of the
# UR MoveIt configurations (chosen conservatively there; the arm itself is torque-limited), jerk ours
motion_limits: {acceleration: 5.0, jerk: 50.0}
