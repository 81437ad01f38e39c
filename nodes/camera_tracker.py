"""camera_tracker: camera -> MediaPipe -> the operator's arm as the skeleton PoseArray.

Frame source ``source`` (OAK-D with depth aligned to RGB, webcam, video file, images); the
per-frame logic is ``ocra_torch.tracking.ArmTracker`` (calibration, axes, depth correction,
hand frame, pinch). Each tracked frame is normalised to the robot's proportions
(``normalize``), without the robot's workspace map (the control node that receives it applies
the map, once, when it normalises; docs/robots.md), and published: the skeleton (only while
TRACKING), the gripper Bool (every frame once tracking) and the state String (every frame). ``preview`` opens a window with the
skeleton drawn (keys: c = calibrate again, q = quit).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import replace

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from std_msgs.msg import Bool, String

from ocra_torch.targets.normalize import IDENTITY, NormalizeConfig, normalize_to_robot
from ocra_torch.tracking import (
    ArmTracker,
    CalibrationConfig,
    DepthConfig,
    EstimatorConfig,
    PinchConfig,
    TrackerConfig,
    open_source,
)

from .control_node import load_robot_from
from .conversions import frames_to_pose_array
from .params import declare
from .runtime import run
from .settings import TrackerSettings


def tracker_config(s: TrackerSettings) -> TrackerConfig:
    static = not (s.source.startswith(("webcam", "oakd")) or s.source.lower().endswith((".mp4", ".avi", ".mov", ".mkv", ".webm")))
    return TrackerConfig(
        side=s.side,
        require_calibration=s.require_calibration,
        pinch=PinchConfig(s.pinch_close_below, s.pinch_open_above, s.pinch_vote_frames),
        calibration=replace(CalibrationConfig(), frames_required=s.calibration_frames),
        depth=replace(DepthConfig(), enabled=s.use_depth),
        estimator=EstimatorConfig(static_images=static, pose_model=s.pose_model, hand_model=s.hand_model),
    )


class CameraTracker(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("camera_tracker", **node_kwargs)
        s = self.settings = declare(self, TrackerSettings)
        if s.normalize not in ("direction", "uniform", "metric"):
            raise ValueError(f"normalize must be direction, uniform or metric, got {s.normalize!r}")
        self.model, _ = load_robot_from(s)
        self.arm = self.model.proportions()
        # no workspace map here: the control node's normalisation applies it (twice would turn the arm twice)
        self.norm = NormalizeConfig(s.normalize, workspace=IDENTITY)
        self.tracker = ArmTracker(tracker_config(s))
        self.source = open_source(s.source, realtime=s.realtime, loop=s.loop_video, fps=s.image_fps)
        self.pub_skeleton = self.create_publisher(PoseArray, s.skeleton_topic, 10)
        self.pub_gripper = self.create_publisher(Bool, s.gripper_topic, 10)
        self.pub_state = self.create_publisher(String, s.state_topic, 10)
        self.counts = {"frames": 0, "published": 0, "no_arm": 0}
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="camera_tracker-capture", daemon=True)
        self._thread.start()
        self.get_logger().info(f"tracking the {s.side} arm from {self.source.name} for {self.model.name}")

    def _wait_for_subscribers(self) -> None:
        s = self.settings
        pubs = (self.pub_skeleton, self.pub_gripper, self.pub_state)
        t_end = time.monotonic() + s.wait_for_subscribers_s
        while self._running and time.monotonic() < t_end and any(p.get_subscription_count() == 0 for p in pubs):
            time.sleep(0.05)
        missing = [p.topic_name for p in pubs if p.get_subscription_count() == 0]
        if missing:
            self.get_logger().warn(f"starting with no subscriber on {missing} after {s.wait_for_subscribers_s} s")

    def _loop(self) -> None:
        s, log = self.settings, self.get_logger()
        last_state = ""
        if s.wait_for_subscribers_s > 0:
            self._wait_for_subscribers()
        try:
            for frame in self.source:
                if not self._running:
                    break
                out = self.tracker.process(frame)
                self.counts["frames"] += 1
                if out.state != last_state:
                    log.info(f"state: {out.state}")
                    last_state = out.state
                self.pub_state.publish(String(data=out.state))
                if out.tracking:
                    if out.arm is None:
                        self.counts["no_arm"] += 1
                    else:
                        target = normalize_to_robot(out.arm, self.arm, self.norm)
                        stamp = self.get_clock().now().to_msg()
                        self.pub_skeleton.publish(frames_to_pose_array(target, s.frame_id, stamp))
                        self.counts["published"] += 1
                    self.pub_gripper.publish(Bool(data=out.gripper_open))
                if s.preview and not self._show(frame, out):
                    break
            log.info(f"frame source ended after {self.counts['frames']} frames")
        except Exception as exc:  # a camera failure must be reported, not hang the node silently
            log.error(f"capture stopped: {type(exc).__name__}: {exc}")
        finally:
            self.source.close()

    def _show(self, frame, out) -> bool:
        import cv2

        from ocra_torch.tracking.draw import draw_tracking

        cv2.imshow("ocra camera_tracker", draw_tracking(frame.bgr, out, self.settings.side))
        key = cv2.waitKey(1) & 0xFF
        if key == ord("c"):
            self.tracker.recalibrate()
        return key != ord("q")

    def shutdown(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self.tracker.close()


def main(args: list[str] | None = None) -> int:
    return run(CameraTracker, args)


if __name__ == "__main__":
    sys.exit(main())
