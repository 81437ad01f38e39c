# TheRobotStudio SO-101, from the example-robot-data package.
name: so101
description: TheRobotStudio SO-101, 5-DOF arm + gripper (example-robot-data)
urdf: example-robot-data://so_arm_description/urdf/so101.urdf
root_link: base_link
ee_link: gripper_frame_link
shoulder_link: upper_arm_link
elbow_link: lower_arm_link
chain_links: [upper_arm_link, lower_arm_link, gripper_frame_link]
chain_presets:
  detailed: [upper_arm_link, lower_arm_link, wrist_link, gripper_frame_link]
# the gripper points along the EE link's z: the hand's x (wrist -> index knuckle) maps to +z,
# its y to the axis the fingers close along (docs/robots.md, tool frame)
tool_axes: [+z, +x]
loss: {alpha: 0.67, beta: 0.33, gamma: 1.34}
# the human arm about the robot shoulder (docs/robots.md, workspace mapping): the identity. Pitched up
# 75 deg (--workspace-rpy 0,-75,0) a hanging arm reaches over the table and the shoulder leaves its limit,
# but with five joints the EE error doubles on the demo motion and live on the clips
workspace: {rpy_deg: [0, 0, 0], offset_m: [0, 0, 0], scale: 1}
# acceleration (rad/s^2) and jerk (rad/s^3) limits of the commanded motion (hobby servos; ours, no vendor value)
motion_limits: {acceleration: 5.0, jerk: 50.0}
