"""visualizer: a rerun view of a running teleoperation, fed from the topics.

Draws, through ``ocra_torch.viz.recording.LiveLogger``: the human chain (the skeleton,
normalised as the control node does), the commanded robot (``/ocra/commanded_joints``) and
the actual one (``/joint_states``) with the URDF meshes, the EE coloured by loss
(good / ok / bad), the loss terms and the solve time (``/ocra/solve_info``) over time, and
the gripper command. ``viewer``: ``spawn`` (native viewer), ``serve`` (web viewer) or
``save`` (``rrd_path``); the viewers listen on ``bind_address`` (127.0.0.1: this machine
only). At ``rate_hz`` the newest data is logged as one frame when something new has arrived.
"""

from __future__ import annotations

import sys
import threading
import time

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from ocra_torch.tracking.target import TargetMaker

from .control_node import NEWEST_ONLY, load_robot_from
from .conversions import BadSkeleton, parse_solve_info, pose_array_to_frames, positions_by_name
from .params import declare
from .runtime import run
from .settings import VisualizerSettings

TERM_KEYS = ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")


class Visualizer(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("visualizer", **node_kwargs)
        s = self.settings = declare(self, VisualizerSettings)
        from ocra_torch.viz.recording import LiveLogger

        self.model, _ = load_robot_from(s)
        self.targets = TargetMaker(self.model.proportions(), s.normalize)
        self.logger = LiveLogger(self.model, s.viewer, s.rrd_path or None, bind_address=s.bind_address)
        self._lock = threading.Lock()
        self._latest: dict = {}
        self._new = False
        self._t0 = time.monotonic()
        self.frames_logged = 0
        self.create_subscription(PoseArray, s.skeleton_topic, self._on_skeleton, NEWEST_ONLY)
        self.create_subscription(JointState, s.commanded_topic, lambda m: self._joints("q_cmd_rad", m), 10)
        self.create_subscription(JointState, s.joint_states_topic, lambda m: self._joints("q_actual_rad", m), NEWEST_ONLY)
        self.create_subscription(Float64MultiArray, s.solve_info_topic, self._on_info, 10)
        self.create_subscription(Bool, s.gripper_topic, lambda m: self._put("gripper_open", bool(m.data)), 10)
        self.create_timer(1.0 / s.rate_hz, self._tick)
        where = {"save": f"to {s.rrd_path}", "serve": f"web viewer {self.logger.web_url}", "spawn": "native viewer"}[s.viewer]
        self.get_logger().info(f"visualising {self.model.name} ({where})")

    def _put(self, key: str, value) -> None:
        with self._lock:
            self._latest[key] = value
            self._new = True

    def _on_skeleton(self, msg: PoseArray) -> None:
        try:
            frames = pose_array_to_frames(msg, self.settings.frame_id, self.settings.side)
        except BadSkeleton:
            return  # the control node reports bad skeletons
        self._put("human", self.targets(frames))

    def _joints(self, key: str, msg: JointState) -> None:
        q = positions_by_name(msg, self.model.joint_names)
        if q is not None:
            self._put(key, q)

    def _on_info(self, msg: Float64MultiArray) -> None:
        info = parse_solve_info(msg)
        self._put("terms", {k: info[k] for k in TERM_KEYS if k in info})
        self._put("solve_time_s", info.get("solve_time_s"))

    def _tick(self) -> None:
        with self._lock:
            if not self._new:
                return
            latest, self._new = dict(self._latest), False
        self.logger.log_frame(time.monotonic() - self._t0, **latest)
        self.frames_logged += 1

    def shutdown(self) -> None:
        path = self.logger.close()
        if path is not None:
            self.get_logger().info(f"wrote {path} ({self.frames_logged} frames)")


def main(args: list[str] | None = None) -> int:
    return run(Visualizer, args)


if __name__ == "__main__":
    sys.exit(main())
