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
# the loss weights: with five joints the tool pose fixes the arm up to its branch (elbow up or down),
# so the chain-shape term has no redundancy to shape and mostly pulls the hand and the tool off the
# target: against the EE term it weighs 67x less than with the paper's 0.67 / 0.33 / 1.34, the
# orientation 0.6x. Ten times the ratios 0.01 / 0.2 / 1.34, so that the loss keeps the paper's scale
# (sequence mode's costs are in loss units). docs/robots.md, five-joint arms: the tool axis
# 27 -> 19 / 16 deg median on the shared clips (rx200 / so101), the EE as close to the hand
loss: {alpha: 0.1, beta: 2.0, gamma: 13.4}
# the human arm about the robot shoulder (docs/robots.md, workspace mapping): the identity. Pitched up
# 75 deg (--workspace-rpy 0,-75,0) a hanging arm reaches over the table and the shoulder leaves its limit,
# but with five joints the EE error doubles on the demo motion and the loss rises on the clips
workspace: {rpy_deg: [0, 0, 0], offset_m: [0, 0, 0], scale: 1}
# acceleration (rad/s^2) and jerk (rad/s^3) limits of the commanded motion (hobby servos; ours, no vendor value)
motion_limits: {acceleration: 5.0, jerk: 50.0}
