"""fake_skeleton_pub: a synthetic or recorded skeleton stream in real time, no camera needed.

``mode``: ``arc`` (a sweep of the arm in front of the shoulder), ``demo`` (the built-in demo
motion: reach, wave, circle) or ``replay`` (``file``: BVH, rosbag2, CSV, NPZ or video through
the offline readers). Publishes the skeleton PoseArray, the gripper Bool and the state
String (TRACKING) at ``rate_hz``, each frame at its own time after the start.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from std_msgs.msg import Bool, String

from .conversions import frames_to_pose_array
from .params import declare
from .runtime import run
from .settings import FakeSkeletonSettings
from .streams import gripper_at, make_clip


class FakeSkeletonPub(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("fake_skeleton_pub", **node_kwargs)
        s = self.settings = declare(self, FakeSkeletonSettings)
        if not s.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {s.rate_hz}")
        self.clip = make_clip(s.mode, s.rate_hz, s.duration_s, s.side, s.file)
        self.pub_skeleton = self.create_publisher(PoseArray, s.skeleton_topic, 10)
        self.pub_gripper = self.create_publisher(Bool, s.gripper_topic, 10)
        self.pub_state = self.create_publisher(String, s.state_topic, 10)
        self.published = 0
        self._t0 = time.monotonic()
        self._ended = False
        self.create_timer(1.0 / s.rate_hz, self._tick)
        self.get_logger().info(
            f"publishing {self.clip.source} ({len(self.clip.t_s)} frames) on {s.skeleton_topic} at {s.rate_hz} Hz"
        )

    def _tick(self) -> None:
        s = self.settings
        t = time.monotonic() - self._t0
        k = self.clip.index_at(t, s.loop)
        if k is None:
            if not self._ended:
                self._ended = True
                self.get_logger().info("end of the clip (loop is off): no more skeletons")
            return
        stamp = self.get_clock().now().to_msg()
        self.pub_skeleton.publish(frames_to_pose_array(self.clip.frames[k], s.frame_id, stamp))
        self.pub_gripper.publish(Bool(data=gripper_at(self.clip, k, t, s.gripper_period_s)))
        self.pub_state.publish(String(data="TRACKING"))
        self.published += 1


def main(args: list[str] | None = None) -> int:
    return run(FakeSkeletonPub, args)


if __name__ == "__main__":
    sys.exit(main())
