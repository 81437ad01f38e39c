"""ocra_sim_node: skeleton -> JointTrajectory for a simulator's controller (SPEC section 1).

Publishes one-point ``trajectory_msgs/JointTrajectory`` on ``trajectory_topic`` with
``time_from_start_s`` (0.15 s), and optionally ``std_msgs/Float64MultiArray`` on
``group_command_topic`` for a joint-group position controller. When the watchdog fires, the
stop from the last command goes out once as one multi-point JointTrajectory (every
``brake_sample_s``, at rest at its last point); the group controller gets nothing more (it
holds its last command). The gripper is not commanded.
"""

from __future__ import annotations

import sys

import numpy as np
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from .control_node import ControlNode
from .conversions import group_command, trajectory
from .runtime import run
from .settings import SimSettings


class OcraSimNode(ControlNode):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("ocra_sim_node", SimSettings, **node_kwargs)
        s = self.settings
        self.pub_traj = self.create_publisher(JointTrajectory, s.trajectory_topic, 10)
        self.pub_group = self.create_publisher(Float64MultiArray, s.group_command_topic, 10) if s.group_command_topic else None
        self.start_solver()

    def max_step_s(self) -> float:
        return self.settings.time_from_start_s  # each point is reached within time_from_start

    def send_command(self, q_rad: np.ndarray, result) -> bool:
        self.pub_traj.publish(trajectory(self.joint_names, q_rad, self.settings.time_from_start_s))
        if self.pub_group is not None:
            self.pub_group.publish(group_command(q_rad))
        return True

    def send_brake(self, t_s: np.ndarray, q_rad: np.ndarray) -> bool:
        self.pub_traj.publish(trajectory(self.joint_names, q_rad, t_s))
        return True


def main(args: list[str] | None = None) -> int:
    return run(OcraSimNode, args)


if __name__ == "__main__":
    sys.exit(main())
