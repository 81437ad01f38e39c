"""ocra_node: skeleton -> the real arm through FollowJointTrajectory and GripperCommand goals.

Each accepted solution becomes a one-point goal on ``arm_action`` whose duration follows the
reference's rule, ``max(min_goal_duration_s, ceil(max |q_goal - q_now| / goal_max_velocity_rad_s))``
with ``q_now`` the measured joints, and ``goal_time_tolerance_s``. With
``wait_for_goal_result`` (the reference) no new solve starts before the goal has finished.
The gripper gets a GripperCommand goal (position open/closed, ``gripper_max_effort``) only
when the operator's command changes. The node waits for the action servers at start, and
does not send while one is missing; rejected or failed goals are logged.

Each command is the jerk-limited generator's state (``Retargeter``); a one-point goal ends at
rest, so after a goal has succeeded (``wait_for_goal_result``) the generator is told the arm is
at rest there (``Retargeter.settle``). When the watchdog fires while the command is moving
(goals not awaited), the stop goes out as one FollowJointTrajectory goal with its points
(every ``brake_sample_s``, at rest at the last).
"""

from __future__ import annotations

import sys

import numpy as np

from .actions import ActionSpec, GoalClient, follow_joint_trajectory_spec, gripper_command_spec
from .control import goal_duration_s
from .control_node import ControlNode
from .runtime import run
from .settings import HardwareSettings


class OcraNode(ControlNode):
    def __init__(self, arm_spec: ActionSpec | None = None, gripper_spec: ActionSpec | None = None, **node_kwargs) -> None:
        super().__init__("ocra_node", HardwareSettings, **node_kwargs)
        s = self.settings
        self.arm = GoalClient(self, arm_spec or follow_joint_trajectory_spec(), s.arm_action)
        self.gripper = None
        if s.gripper_action:
            self.gripper = GoalClient(self, gripper_spec or gripper_command_spec(), s.gripper_action)
        self._waited_for_servers = False
        self._q_last_goal: np.ndarray | None = None
        self._gripper_sent: bool | None = None
        self._handle = None
        self.start_solver()

    def needs_joint_states(self) -> bool:
        return self.settings.require_joint_states

    def _servers_ready(self) -> bool:
        s = self.settings
        if not self._waited_for_servers:
            self._waited_for_servers = True
            for client in filter(None, (self.arm, self.gripper)):
                self.get_logger().info(f"waiting up to {s.server_wait_s} s for the action server {client.name}")
                if not client.wait_for_server(s.server_wait_s):
                    self.get_logger().warn(f"action server {client.name} is not available yet")
        if not self.arm.ready():
            self.get_logger().warn(f"action server {self.arm.name} not available: not sending", throttle_duration_sec=2.0)
            return False
        return True

    def can_send(self) -> bool:
        return self._servers_ready()  # may wait for the servers: the skeleton's age is checked after it

    def send_command(self, q_rad: np.ndarray, result) -> bool:
        s = self.settings
        q_now = self.q_measured if self.q_measured is not None else self._q_last_goal
        q_now = q_rad if q_now is None else q_now
        duration = goal_duration_s(q_rad, q_now, s.goal_max_velocity_rad_s, s.min_goal_duration_s, s.round_up_goal_duration)
        goal = self.arm.spec.build_goal(self.joint_names, q_rad, duration, s.goal_time_tolerance_s)
        handle = self.arm.send(goal)
        if handle is None:
            return False
        self._q_last_goal = q_rad
        self._handle = (handle, duration)
        return True

    def after_command(self) -> None:
        """Solver thread, after the command was published: wait for the goal (the reference's pacing)."""
        if self._handle is None:
            return
        handle, duration = self._handle
        self._handle = None
        if self.settings.wait_for_goal_result:
            if self.arm.wait_result(handle, duration + self.settings.goal_time_tolerance_s + 2.0) and self._retargeter is not None:
                self._retargeter.settle()  # the goal ended at rest at its point

    def send_brake(self, t_s: np.ndarray, q_rad: np.ndarray) -> bool:
        s = self.settings
        handle = self.arm.send(self.arm.spec.build_goal(self.joint_names, q_rad, t_s, s.goal_time_tolerance_s))
        if handle is None:
            return False
        self._q_last_goal = q_rad[-1]
        return True

    def on_gripper_change(self, is_open: bool) -> None:
        s = self.settings
        if self.gripper is None or is_open == self._gripper_sent:
            return
        if not self.gripper.ready():
            self.get_logger().warn(f"gripper action server {self.gripper.name} not available", throttle_duration_sec=2.0)
            return
        position = s.gripper_open_position if is_open else s.gripper_closed_position
        self.gripper.send_async(self.gripper.spec.build_goal(position, s.gripper_max_effort))
        self._gripper_sent = is_open


def main(args: list[str] | None = None) -> int:
    return run(OcraNode, args)


if __name__ == "__main__":
    sys.exit(main())
