"""What ocra_node and ocra_sim_node share: skeleton in, safe joint command out.

Executor thread: the subscriptions (skeleton with depth 1, gripper, mocap state, joint
states) and the watchdog timer; they only validate and store. Solver thread: takes the
newest valid skeleton, solves with the library's ``Retargeter`` (reach filter, joint
limits, the jerk-limited command generator, ``ok=False`` on bad input) and hands the command
to the subclass's ``send_command``. Safety:
- no command from an invalid message (wrong frame_id, fewer than 3 poses, NaN, a
  degenerate arm): it is dropped with a warning and does not feed the watchdog;
- no command from a stale or future skeleton: one stamped more than ``max_skeleton_age_s``
  ago, or more than ``max_future_stamp_s`` ahead of the node's clock, is rejected (counted
  in the solve info, does not feed the watchdog);
- watchdog: no valid skeleton for ``watchdog_s`` -> the stop from the last command is sent
  once (``Retargeter.brake``: each joint to rest within its velocity, acceleration and jerk
  limits, sampled every ``brake_sample_s``; the subclass's ``send_brake``), built from the last
  command alone, then nothing more is sent until a valid skeleton arrives; the next stream
  starts afresh, at rest at the measured joints (else where the stop ended). Both changes are
  logged. The bound includes a
  solve in flight: right before a command leaves, the solver thread checks the clock (not
  the watchdog's thread) and drops it when its skeleton arrived more than ``watchdog_s`` ago
  or is stamped more than ``max_skeleton_age_s`` ago; the watchdog's own thread wakes at the
  deadline (last arrival + ``watchdog_s``) to log, clear the slot and call ``on_stale``;
- an exception anywhere in a solve is logged and the node carries on.
"""

from __future__ import annotations

import math
import threading
import time
import traceback

import numpy as np
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String

from ocra_torch.retargeter import Retargeter, RetargetResult
from ocra_torch.robots import load_robot
from ocra_torch.tracking.target import TargetMaker

from .control import CommandClock, LatestSlot, StampGate, Watchdog, WatchdogMonitor, loss_config, retargeter_config, workspace_param
from .conversions import BadSkeleton, joint_state, pose_array_to_frames, positions_by_name, s_to_stamp, solve_info, stamp_to_s
from .params import declare
from .settings import ControlSettings

# Newest only: a slow solve must never build a backlog. Best effort accepts reliable and
# best-effort publishers alike.
NEWEST_ONLY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
CALIBRATION = "CALIBRATION"


def load_robot_from(s) -> tuple:
    """(RobotModel, RobotConfig) named by the robot parameters."""
    return load_robot(s.robot or None, urdf=s.urdf or None, ee_link=s.ee_link or None, chain=s.chain or None,
                      workspace=workspace_param(s.workspace))  # fmt: skip



class ControlNode(Node):
    """Base of the two control nodes; subclasses implement ``send_command``."""

    def __init__(self, node_name: str, settings_cls: type[ControlSettings] = ControlSettings, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        s = self.settings = declare(self, settings_cls)
        if s.torch_threads > 0:
            import torch

            torch.set_num_threads(s.torch_threads)
        self.model, robot_cfg = load_robot_from(s)
        self.joint_names = self.model.joint_names
        self.loss = loss_config(robot_cfg.loss, s)
        self.rt_cfg = retargeter_config(s)
        self.targets = TargetMaker(self.model.proportions(), s.normalize)
        self.watchdog = Watchdog(s.watchdog_s)
        self.max_age_s = s.max_skeleton_age_s
        self.stamp_gate = StampGate(self.max_age_s, s.max_future_stamp_s)
        self.slot = LatestSlot()
        self.q_measured: np.ndarray | None = None
        self.mocap_state = ""
        self.gripper_open: bool | None = None
        self.counts = {"received": 0, "bad": 0, "solved": 0, "failed": 0, "sent": 0, "errors": 0,
                       "rejected_stale": 0, "rejected_future": 0, "dropped_late": 0, "switches": 0, "brakes": 0}
        self.q_last_cmd: np.ndarray | None = None
        self._retargeter: Retargeter | None = None
        self._restart = False  # set by the watchdog's resume: the solver thread starts a fresh stream
        self._brake = threading.Event()  # set by the watchdog: the solver thread sends the stop
        self.clock = CommandClock(self.max_step_s())
        self._ever_fed = False
        log = self.get_logger()
        # Pay a first solve's one-time costs now, before any subscription can deliver a frame.
        warm_s = Retargeter(self.model, self.loss, self.rt_cfg).warm_up()
        log.info(f"solver warmed up in {warm_s:.2f} s")

        self.create_subscription(PoseArray, s.skeleton_topic, self._on_skeleton, NEWEST_ONLY)
        self.create_subscription(Bool, s.gripper_topic, self._on_gripper, 10)
        self.create_subscription(String, s.state_topic, self._on_state, 10)
        self.create_subscription(JointState, s.joint_states_topic, self._on_joint_states, NEWEST_ONLY)
        self.pub_commanded = self.create_publisher(JointState, s.commanded_topic, 10)
        self.pub_info = self.create_publisher(Float64MultiArray, s.solve_info_topic, 10)
        self.monitor = WatchdogMonitor(self.watchdog, self._on_watchdog_stale, poll_s=min(0.05, s.watchdog_s / 10))

        self._running = True
        self._worker = threading.Thread(target=self._worker_loop, name=f"{node_name}-solver", daemon=True)
        log.info(
            f"{self.model.name}: joints {list(self.joint_names)}; skeleton {s.skeleton_topic} (frame {s.frame_id!r}, "
            f"normalize {s.normalize}); watchdog {s.watchdog_s} s; skeletons accepted from {self.max_age_s} s old "
            f"to {s.max_future_stamp_s} s ahead"
        )

    # ------------------------------------------------------------------ executor thread
    def _on_skeleton(self, msg: PoseArray) -> None:
        self.counts["received"] += 1
        try:
            frames = pose_array_to_frames(msg, self.settings.frame_id, self.settings.side, self.rt_cfg.plausibility)
        except BadSkeleton as exc:
            self.counts["bad"] += 1
            self.get_logger().warn(f"dropped a skeleton message: {exc}", throttle_duration_sec=2.0)
            return
        if self.settings.obey_mocap_state and self.mocap_state == CALIBRATION:
            return
        stamp_s = stamp_to_s(msg.header.stamp)
        now_s = self.now_s()
        if stamp_s <= 0:
            stamp_s = now_s  # an unstamped publisher: its arrival counts as its stamp
        verdict = self.stamp_gate.verdict(stamp_s, now_s)
        if verdict is not None:
            self._reject(verdict, stamp_s, now_s - stamp_s)
            return
        now = time.monotonic()
        if self.watchdog.feed(now):
            self.get_logger().info("skeleton stream back: sending commands again" if self._ever_fed else "skeleton stream started")
            self._restart = self._ever_fed
            if self.gripper_open is not None:
                self.on_gripper_change(self.gripper_open)  # a change made while holding goes out now
        self._ever_fed = True
        self.slot.put((frames, stamp_s, now))

    def now_s(self) -> float:
        """The node's clock (ROS time: system time, or /clock with use_sim_time), the clock of header stamps."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, verdict: str, stamp_s: float, age_s: float) -> None:
        self.counts[f"rejected_{verdict}"] += 1
        what = f"stamped {age_s:.3f} s ago (limit {self.max_age_s} s)" if verdict == "stale" else (
            f"stamped {-age_s:.3f} s in the future (tolerance {self.settings.max_future_stamp_s} s)")
        self.get_logger().warn(f"rejected a skeleton {what}: no command from it", throttle_duration_sec=2.0)
        self.pub_info.publish(solve_info(None, stamp_s, False, age_s, self.counts))

    def _on_watchdog_stale(self, late_s: float) -> None:
        """The watchdog's thread, at the deadline (``late_s`` after it)."""
        self.slot.clear()
        self.get_logger().warn(
            f"watchdog: no valid skeleton on {self.settings.skeleton_topic} for {self.settings.watchdog_s} s; "
            f"stopping the arm and holding (no commands sent) until it comes back (noticed {1e3 * late_s:.1f} ms "
            "after the deadline)"
        )
        self._brake.set()  # the solver thread, which owns the Retargeter, sends the stop
        self.slot.wake()
        self.on_stale()

    def _on_gripper(self, msg: Bool) -> None:
        if self.gripper_open is not None and bool(msg.data) == self.gripper_open:
            return
        self.gripper_open = bool(msg.data)
        if not self.watchdog.stale:
            self.on_gripper_change(self.gripper_open)

    def _on_state(self, msg: String) -> None:
        if msg.data != self.mocap_state:
            self.get_logger().info(f"mocap state: {msg.data}")
        self.mocap_state = msg.data

    def _on_joint_states(self, msg: JointState) -> None:
        q = positions_by_name(msg, self.joint_names)
        if q is not None:
            self.q_measured = q

    # ------------------------------------------------------------------ solver thread
    def _worker_loop(self) -> None:
        while self._running:
            if self._brake.is_set():
                self._brake.clear()
                try:
                    self._send_brake()
                except Exception as exc:
                    if not self.context.ok():
                        return
                    self.counts["errors"] += 1
                    self.get_logger().error(f"the stop failed with {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            item = self.slot.take(0.1)
            if item is None:
                continue
            try:
                self._solve_and_send(*item)
            except Exception as exc:  # the node must survive anything a solve throws
                if not self.context.ok():
                    return  # shutting down: publishers are gone
                self.counts["errors"] += 1
                self.get_logger().error(f"solve failed with {type(exc).__name__}: {exc}\n{traceback.format_exc()}")

    def retargeter(self) -> Retargeter | None:
        """Built at the first solve and after the watchdog: multi-start first, seeded with the
        measured joints when known, else the last command, and its command starting at rest there."""
        if self._restart:
            self._restart, self._retargeter = False, None
        if self._retargeter is None:
            if self.needs_joint_states() and self.q_measured is None:
                self.get_logger().warn(
                    f"waiting for the robot's joint states on {self.settings.joint_states_topic} before commanding",
                    throttle_duration_sec=2.0,
                )
                return None
            seed = self.q_measured if self.q_measured is not None else self.q_last_cmd
            self._retargeter = Retargeter(self.model, self.loss, self.rt_cfg, q_initial_rad=seed)
        return self._retargeter

    def _solve_and_send(self, frames, stamp_s: float, t_recv: float) -> None:
        if self.watchdog.expired(time.monotonic()):
            return
        rt = self.retargeter()
        if rt is None:
            return
        result = rt.solve(self.targets(frames), t_s=self.clock.tick(time.monotonic()))
        if not result.ok:
            self.counts["failed"] += 1
            self.pub_info.publish(solve_info(result, stamp_s, False, self.now_s() - stamp_s, self.counts))
            self.get_logger().warn(f"no command: {result.reason}", throttle_duration_sec=2.0)
            return
        self.counts["solved"] += 1
        self.counts["switches"] += int(result.switched)
        if not self.can_send():
            rt.withdraw()  # not sent: the command generator goes back to what the robot was last given
            self.pub_info.publish(solve_info(result, stamp_s, False, self.now_s() - stamp_s, self.counts))
            return
        age_s = self.now_s() - stamp_s  # right before sending: a solve in flight counts
        sent = not self._too_old(age_s, t_recv) and self.send_command(result.q_rad, result)
        if not sent:
            rt.withdraw()
        self.pub_info.publish(solve_info(result, stamp_s, sent, age_s, self.counts))
        if sent:
            self.counts["sent"] += 1
            self.q_last_cmd = result.q_rad
            self.pub_commanded.publish(joint_state(self.joint_names, result.q_rad, s_to_stamp(stamp_s)))
            self.after_command()

    def _send_brake(self) -> None:
        """Solver thread, after the watchdog fired: the stop from the last command (built from it
        alone), sent once; nothing when the command is at rest or none was sent."""
        rt = self._retargeter
        if rt is None or self.q_last_cmd is None or rt.command_at_rest:
            self.get_logger().info("watchdog: the command is at rest: no stop to send")
            return
        t_s, q_rad = rt.brake(self.settings.brake_sample_s)
        if len(t_s) < 2 or not self.can_send():
            return
        if self.send_brake(t_s[1:], q_rad[1:]):  # t = 0 is the last command itself
            self.counts["brakes"] += 1
            self.q_last_cmd = q_rad[-1]
            self.pub_commanded.publish(joint_state(self.joint_names, q_rad[-1], s_to_stamp(self.now_s())))
            self.get_logger().info(f"watchdog: sent the stop ({len(t_s) - 1} points, at rest after {t_s[-1]:.3f} s)")

    def _too_old(self, age_s: float, t_recv: float) -> bool:
        """True (and counted) when the stream went stale, or this skeleton aged past the limits, during the solve."""
        now = time.monotonic()
        if self.watchdog.expired(now) or now - t_recv > self.settings.watchdog_s or age_s > self.max_age_s:
            self.counts["dropped_late"] += 1
            self.get_logger().warn(
                f"dropped a command: its skeleton was {age_s:.3f} s old (arrived {now - t_recv:.3f} s ago) when the "
                f"solve ended", throttle_duration_sec=2.0)
            return True
        return False

    # ------------------------------------------------------------------ for subclasses
    def needs_joint_states(self) -> bool:
        return False

    def can_send(self) -> bool:
        """Whether a command can go out now (checked before the skeleton's age, so any waiting
        here counts in that age). Runs on the solver thread."""
        return True

    def max_step_s(self) -> float:
        """The longest time one command's velocity-limited step may cover (see CommandClock)."""
        return math.inf

    def send_command(self, q_rad: np.ndarray, result: RetargetResult) -> bool:
        """Send one command; True when it went out. Runs on the solver thread."""
        raise NotImplementedError

    def send_brake(self, t_s: np.ndarray, q_rad: np.ndarray) -> bool:
        """Send the stop: positions ``q_rad`` ``(N, dof)`` at ``t_s`` ``(N,)`` s from now, at rest at
        the last; True when it went out. Runs on the solver thread."""
        raise NotImplementedError

    def after_command(self) -> None:
        """Called on the solver thread after a command went out and was published."""

    def on_stale(self) -> None:
        """The watchdog fired (the watchdog's thread)."""

    def on_gripper_change(self, is_open: bool) -> None:
        """The operator's gripper command changed (executor thread)."""

    def start_solver(self) -> None:
        """Start the solver and watchdog threads; subclasses call this at the end of their constructor."""
        self._worker.start()
        self.monitor.start()

    def shutdown(self) -> None:
        self._running = False
        self.monitor.stop()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)
