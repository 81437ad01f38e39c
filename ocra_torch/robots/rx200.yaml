# Interbotix ReactorX 200: the default robot. URDF written for ocra-torch (rx200/rx200.urdf).
name: rx200
description: Interbotix ReactorX 200, 5-DOF arm + gripper (built-in URDF, primitive geometry)
urdf: rx200/rx200.urdf
root_link: rx200/base_link
ee_link: rx200/ee_gripper_link
shoulder_link: rx200/upper_arm_link
elbow_link: rx200/forearm_link
chain_links: [rx200/upper_arm_link, rx200/forearm_link, rx200/ee_gripper_link]
chain_presets:
  # The list the reference (PyRoki version) ends up using, because of its chain-walk quirk.
  reference: [rx200/shoulder_link, rx200/forearm_link, rx200/gripper_link, rx200/gripper_bar_link, rx200/ee_gripper_link]
  # Every point where the arm's shape changes.
  detailed: [rx200/upper_arm_link, rx200/forearm_link, rx200/wrist_link, rx200/ee_gripper_link]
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
