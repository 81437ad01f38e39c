# Franka Emika Panda, from the example-robot-data package.
name: panda
description: Franka Emika Panda, 7-DOF arm (example-robot-data)
urdf: example-robot-data://panda_description/urdf/panda.urdf
root_link: panda_link0
ee_link: panda_hand_tcp
shoulder_link: panda_link2
elbow_link: panda_link4
chain_links: [panda_link2, panda_link4, panda_hand_tcp]
chain_presets:
  detailed: [panda_link2, panda_link4, panda_link6, panda_hand_tcp]
# the gripper points along the EE link's z: the hand's x (wrist -> index knuckle) maps to +z,
# its y to the axis the fingers close along (docs/robots.md, tool frame)
tool_axes: [+z, +y]
loss: {alpha: 0.67, beta: 0.33, gamma: 1.34}
# the human arm about the robot shoulder (docs/robots.md, workspace mapping): pitched up 75 deg, so a
# hanging arm reaches forward 15 deg below horizontal, above the table, instead of straight down
workspace: {rpy_deg: [0, -75, 0], offset_m: [0, 0, 0], scale: 1}
# acceleration (rad/s^2) and jerk (rad/s^3) limits of the commanded motion: MoveIt's panda_moveit_config
# values for its Ruckig smoothing (a quarter of Franka's hardware acceleration limits)
motion_limits: {acceleration: [3.75, 1.875, 2.5, 3.125, 3.75, 5.0, 5.0], jerk: 300.0}
