"""Action clients for the hardware node, usable from the solver thread.

control_msgs (FollowJointTrajectory, GripperCommand) is not on PyPI: on a ROS 2 machine it
comes with ``ros-jazzy-control-msgs``; in a pip-only install it is missing and
``follow_joint_trajectory_spec()`` says so. The client code is generic over the action type
(an :class:`ActionSpec` pairs a type with its goal builder), so it runs the same with any
action, which is how the tests drive it against a real rclpy action server.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from action_msgs.msg import GoalStatus

from .conversions import s_to_duration, trajectory

CONTROL_MSGS_HINT = (
    "control_msgs is not installed (it is not on PyPI): on a ROS 2 Jazzy machine `apt install "
    "ros-jazzy-control-msgs` and source /opt/ros/jazzy/setup.bash, or build control_msgs in your workspace"
)
STATUS_NAMES = {
    GoalStatus.STATUS_UNKNOWN: "unknown",
    GoalStatus.STATUS_ACCEPTED: "accepted",
    GoalStatus.STATUS_EXECUTING: "executing",
    GoalStatus.STATUS_CANCELING: "canceling",
    GoalStatus.STATUS_SUCCEEDED: "succeeded",
    GoalStatus.STATUS_CANCELED: "canceled",
    GoalStatus.STATUS_ABORTED: "aborted",
}


@dataclass(frozen=True)
class ActionSpec:
    """An action type, how to build its goal, and how to read a failure from its result."""

    action_type: Any
    build_goal: Callable[..., Any]
    result_error: Callable[[Any], str] = lambda result: ""  # '' = success


def fill_follow_joint_trajectory_goal(goal, names: Sequence[str], q_rad: np.ndarray, duration_s: float, tolerance_s: float):
    """One-point FollowJointTrajectory goal: reach ``q_rad`` after ``duration_s``."""
    goal.trajectory = trajectory(names, q_rad, duration_s)
    goal.goal_time_tolerance = s_to_duration(tolerance_s)
    return goal


def fill_gripper_goal(goal, position: float, max_effort: float):
    goal.command.position = float(position)
    goal.command.max_effort = float(max_effort)
    return goal


def _fjt_error(result) -> str:
    code = getattr(result, "error_code", 0)
    return "" if code == 0 else f"error_code {code}: {getattr(result, 'error_string', '')}"


def follow_joint_trajectory_spec() -> ActionSpec:
    try:
        from control_msgs.action import FollowJointTrajectory
    except ImportError:
        raise ImportError(CONTROL_MSGS_HINT) from None
    return ActionSpec(
        FollowJointTrajectory,
        lambda *a: fill_follow_joint_trajectory_goal(FollowJointTrajectory.Goal(), *a),
        _fjt_error,
    )


def gripper_command_spec() -> ActionSpec:
    try:
        from control_msgs.action import GripperCommand
    except ImportError:
        raise ImportError(CONTROL_MSGS_HINT) from None
    return ActionSpec(
        GripperCommand,
        lambda *a: fill_gripper_goal(GripperCommand.Goal(), *a),
        lambda r: "" if getattr(r, "reached_goal", True) or getattr(r, "stalled", False) else "gripper did not reach the goal",
    )


def _wait(future, timeout_s: float) -> bool:
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    return done.wait(timeout_s) or future.done()


class GoalClient:
    """One action client. ``send``/``wait_result`` block the calling (non-executor) thread."""

    def __init__(self, node, spec: ActionSpec, name: str) -> None:
        from rclpy.action import ActionClient

        self.node, self.spec, self.name = node, spec, name
        self.client = ActionClient(node, spec.action_type, name)
        self.accepted = self.rejected = self.succeeded = self.failed = 0

    def ready(self) -> bool:
        return self.client.server_is_ready()

    def wait_for_server(self, timeout_s: float) -> bool:
        return self.client.wait_for_server(timeout_sec=timeout_s)

    def send(self, goal, timeout_s: float = 2.0):
        """The accepted goal's handle, or None (rejected, or no answer in ``timeout_s``)."""
        future = self.client.send_goal_async(goal)
        if not _wait(future, timeout_s):
            self.node.get_logger().warn(f"{self.name}: no answer to the goal in {timeout_s} s")
            return None
        handle = future.result()
        if handle is None or not handle.accepted:
            self.rejected += 1
            self.node.get_logger().warn(f"{self.name}: goal rejected", throttle_duration_sec=2.0)
            return None
        self.accepted += 1
        return handle

    def wait_result(self, handle, timeout_s: float) -> bool:
        """Wait for the goal to finish; True when it succeeded. A failure is logged."""
        future = handle.get_result_async()
        if not _wait(future, timeout_s):
            self.failed += 1
            self.node.get_logger().warn(f"{self.name}: no result within {timeout_s:.1f} s")
            return False
        return self._judge(future.result())

    def _judge(self, response) -> bool:
        status = response.status
        error = self.spec.result_error(response.result) if status == GoalStatus.STATUS_SUCCEEDED else ""
        if status == GoalStatus.STATUS_SUCCEEDED and not error:
            self.succeeded += 1
            return True
        self.failed += 1
        self.node.get_logger().warn(f"{self.name}: goal {STATUS_NAMES.get(status, status)} {error}".rstrip())
        return False

    def send_async(self, goal) -> None:
        """Fire and forget (from the executor thread); rejection and failure are logged."""

        def on_response(future) -> None:
            handle = future.result()
            if handle is None or not handle.accepted:
                self.rejected += 1
                self.node.get_logger().warn(f"{self.name}: goal rejected")
                return
            self.accepted += 1
            handle.get_result_async().add_done_callback(lambda f: self._judge(f.result()))

        self.client.send_goal_async(goal).add_done_callback(on_response)
