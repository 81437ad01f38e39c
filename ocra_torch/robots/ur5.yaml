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
