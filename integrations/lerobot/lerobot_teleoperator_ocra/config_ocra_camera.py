"""The teleoperator's config, registered with LeRobot as ``--teleop.type=ocra_camera``."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.teleoperators.config import TeleoperatorConfig

TYPE_NAME = "ocra_camera"


@TeleoperatorConfig.register_subclass(TYPE_NAME)
@dataclass(kw_only=True)
class OcraCameraConfig(TeleoperatorConfig):
    # where the arm comes from: a camera index (0, or webcam:N), a video file, an image / folder,
    # 'synthetic' (the demo motion) or a recorded motion clip (.bvh, .csv, .npz, rosbag2)
    source: str = "0"
    side: str = "right"  # the operator's arm that drives the robot (a left arm is mirrored)
    calibrate: bool | None = None  # hold a T-pose before tracking starts; None: for cameras only
    realtime: bool = True  # files: play at their own clock
    loop: bool = False  # motion clips: start again at the end
    robot: str = "so101"  # the ocra-torch robot the arm is retargeted onto (its joints are the follower's motors)
    normalize: str = "direction"  # direction | uniform | metric | none (ocra_torch.targets.normalize)
    # safety, as the ROS control nodes: no good frame for this long -> the stop from the last
    # command (each joint to rest within its limits), then hold there until the arm is back
    stale_after_s: float = 0.5
    brake_sample_s: float = 0.02  # the stop is sampled this often
    first_action_timeout_s: float = 60.0  # get_action waits this long for the first tracked arm, then raises
    # units: must match the follower's use_degrees (LeRobot 0.7.1's default: true). false: the
    # follower's -100..100 range, which needs its calibration file (follower_calibration)
    use_degrees: bool = True
    follower_calibration: str | None = None
    # per-motor sign (+1 / -1) and offset (degrees) from our URDF's joint angle to LeRobot's
    # degrees; the defaults (+1, 0) hold for an SO-101 calibrated with lerobot-calibrate
    joint_sign: dict[str, float] = field(default_factory=dict)
    joint_offset_deg: dict[str, float] = field(default_factory=dict)
    # the command before the first tracked arm and the start of the jerk-limited command, in
    # LeRobot degrees per motor; motors not given start at 0 (the calibration's middle pose)
    start_deg: dict[str, float] = field(default_factory=dict)
    gripper_open_pos: float = 100.0  # the gripper's 0..100 value for an open hand
    gripper_closed_pos: float = 0.0  # ... and for a pinch
    gripper_speed_per_s: float = 200.0  # the gripper command moves at most this much (0..100 units) a second
    torch_threads: int = 1  # torch CPU threads (1: fastest for one-frame solves; 0: torch's default)

    def __post_init__(self) -> None:
        if self.side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {self.side!r}")
        for name in ("stale_after_s", "brake_sample_s", "first_action_timeout_s", "gripper_speed_per_s"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
