"""Action clients for the hardware node, usable from the solver thread (their rclpy calls run on
the executor thread, :class:`ExecutorCall`).

control_msgs (FollowJointTrajectory, GripperCommand) is not on PyPI: on a ROS 2 machine it
comes with ``ros-jazzy-control-msgs``; in a pip-only install it is missing and
``follow_joint_trajectory_spec()`` says so. The client code is generic over the action type
(an :class:`ActionSpec` pairs a type with its goal builder), so it runs the same with any
action, which is how the tests drive it against a real rclpy action server.
"""

from __future__ import annotations

import threading
import time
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


def fill_follow_joint_trajectory_goal(goal, names: Sequence[str], q_rad: np.ndarray, duration_s, tolerance_s: float):
    """FollowJointTrajectory goal: reach ``q_rad`` ``(dof,)`` after ``duration_s``, or pass the
    points ``q_rad`` ``(N, dof)`` at ``duration_s`` ``(N,)`` (the watchdog's stop)."""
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


class ExecutorCall:
    """Run a function on the node's executor thread and wait for its value.

    rclpy's ActionClient is not thread-safe: ``send_goal_async`` sends the request and only then
    registers it, so a response that the executor thread processes in between is dropped
    ("Ignoring unexpected goal response") and the goal looks unanswered (seen in CI: a rejection
    read as "no answer in 2 s"); ``get_result_async`` has the same window. Calls from the solver
    thread therefore go through a guard condition to the executor thread. A call that is not run
    within its timeout is cancelled: it never runs later (no late goal is sent to a robot).
    """

    def __init__(self, node) -> None:
        self._lock = threading.Lock()
        self._jobs: list = []
        self._gc = node.create_guard_condition(self._run_jobs)

    def __call__(self, fn: Callable[[], Any], timeout_s: float) -> Any:
        job = {"fn": fn, "started": False, "cancelled": False, "finished": threading.Event()}
        with self._lock:
            self._jobs.append(job)
        self._gc.trigger()
        if not job["finished"].wait(timeout_s):
            with self._lock:
                if not job["started"]:
                    job["cancelled"] = True
                    raise TimeoutError(f"the executor did not run the call within {timeout_s} s")
            job["finished"].wait()  # running on the executor thread right now: it ends soon
        if "error" in job:
            raise job["error"]
        return job["value"]

    def _run_jobs(self) -> None:
        while True:
            with self._lock:
                if not self._jobs:
                    return
                job = self._jobs.pop(0)
                if job["cancelled"]:
                    continue
                job["started"] = True
            try:
                job["value"] = job["fn"]()
            except Exception as exc:  # handed to the caller
                job["error"] = exc
            finally:
                job["finished"].set()


def _registered(future, done: threading.Event):
    """``future`` with ``done`` set when it completes (on the executor thread)."""
    future.add_done_callback(lambda _f: done.set())
    return future


class GoalClient:
    """One action client. ``send``/``wait_result`` block the calling (non-executor) thread; the
    rclpy calls themselves run on the executor thread (:class:`ExecutorCall`)."""

    def __init__(self, node, spec: ActionSpec, name: str) -> None:
        from rclpy.action import ActionClient

        self.node, self.spec, self.name = node, spec, name
        self.client = ActionClient(node, spec.action_type, name)
        self._call = ExecutorCall(node)
        self.accepted = self.rejected = self.succeeded = self.failed = 0

    def _start(self, make_future, timeout_s: float):
        """Run ``make_future()`` (an rclpy call returning a future) on the executor thread; the
        future once done within ``timeout_s``, else None."""
        t0 = time.monotonic()
        done = threading.Event()
        try:
            future = self._call(lambda: _registered(make_future(), done), timeout_s)
        except TimeoutError:
            return None
        if not done.wait(max(0.0, timeout_s - (time.monotonic() - t0))) and not future.done():
            return None
        return future

    def ready(self) -> bool:
        return self.client.server_is_ready()

    def wait_for_server(self, timeout_s: float) -> bool:
        return self.client.wait_for_server(timeout_sec=timeout_s)

    def send(self, goal, timeout_s: float = 2.0):
        """The accepted goal's handle, or None (rejected, or no answer in ``timeout_s``)."""
        future = self._start(lambda: self.client.send_goal_async(goal), timeout_s)
        if future is None:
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
        future = self._start(handle.get_result_async, timeout_s)
        if future is None:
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
