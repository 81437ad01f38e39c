"""``ocra live``: camera (or a video, or a synthetic arm) -> tracker -> Retargeter -> rerun, in
one process and without ROS.

Per frame: the tracker (``ocra_torch.tracking.ArmTracker``, the ROS camera node's own logic)
gives the arm; once TRACKING it is mirrored/normalised to the robot (``TargetMaker``) and
solved by the stream ``Retargeter`` (reach filter, joint limits, the jerk-limited command:
velocity, acceleration and jerk limits; an arm lost for longer than ``stale_after_s`` brings
the command to rest over the gap); the ``LiveLogger`` (``ocra_torch.viz.recording``) draws the
human chain, the commanded robot with its meshes, the loss terms, the solve time and the gripper. The ``synthetic`` source is the
built-in demo motion, with the gripper toggling every 2 s.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..targets.motion import demo_arm_motion
from ..retargeter import Retargeter, RetargeterConfig
from ..model.robot import RobotModel
from ..tracking.target import TargetMaker

CAMERA_SOURCES = ("webcam", "oakd")


@dataclass(frozen=True)
class LiveConfig:
    source: str = "webcam"  # synthetic | webcam | webcam:N | oakd | oakd:rgb | a video file | images
    viewer: str = "spawn"  # spawn | serve | save (LiveLogger modes)
    viewer_bind: str = "127.0.0.1"  # spawn / serve: the viewer's listening address (0.0.0.0: every interface)
    rrd_path: str | None = None  # save: the .rrd file
    side: str = "right"
    normalize: str = "direction"
    realtime: bool = True  # synthetic and video sources: keep their own pace
    calibrate: bool | None = None  # T-pose first; None: for cameras only
    max_frames: int | None = None
    duration_s: float = 8.0  # synthetic: the demo motion's length
    preview: bool = False  # an OpenCV window with the skeleton drawn (c = calibrate again, q = quit)


@dataclass(frozen=True)
class LiveSummary:
    frames: int  # frames read from the source
    tracked: int  # frames with an arm while tracking
    commanded: int  # frames the Retargeter produced a command for
    median_solve_ms: float
    rrd_path: str | None

    def __str__(self) -> str:
        where = f"; wrote {self.rrd_path}" if self.rrd_path else ""
        return (
            f"{self.frames} frames, {self.tracked} with an arm, {self.commanded} commanded; "
            f"median solve {self.median_solve_ms:.1f} ms{where}"
        )


def _synthetic(cfg: LiveConfig) -> Iterator[tuple[float, HumanFrames | None, bool]]:
    m = demo_arm_motion(fps=30.0, duration_s=cfg.duration_s, side=cfg.side)
    frames = HumanFrames.from_arrays(m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw, side=cfg.side)
    t0 = time.monotonic()
    for k, t in enumerate(m.t_s):
        if cfg.realtime:
            time.sleep(max(0.0, t0 + float(t) - time.monotonic()))
        yield float(t), frames[k], (float(t) % 4.0) < 2.0


def _tracked(cfg: LiveConfig) -> Iterator[tuple[float, HumanFrames | None, bool]]:
    from ..tracking import ArmTracker, EstimatorConfig, TrackerConfig, open_source
    from ..tracking.sources import ImageFilesSource

    source = open_source(cfg.source, realtime=cfg.realtime)
    camera = cfg.source.startswith(CAMERA_SOURCES)
    calibrate = camera if cfg.calibrate is None else cfg.calibrate
    estimator = EstimatorConfig(static_images=isinstance(source, ImageFilesSource))
    tracker = ArmTracker(TrackerConfig(side=cfg.side, require_calibration=calibrate, estimator=estimator))
    t_first = None
    try:
        for frame in source:
            out = tracker.process(frame)
            if cfg.preview and not _show(frame, out, tracker, cfg.side):
                return
            t_first = frame.t_s if t_first is None else t_first
            yield frame.t_s - t_first, out.arm if out.tracking else None, out.gripper_open
    finally:
        source.close()
        tracker.close()


def _show(frame, out, tracker, side: str) -> bool:
    import cv2

    from ..tracking.draw import draw_tracking

    cv2.imshow("ocra live", draw_tracking(frame.bgr, out, side))
    key = cv2.waitKey(1) & 0xFF
    if key == ord("c"):
        tracker.recalibrate()
    return key != ord("q")


def arm_stream(cfg: LiveConfig) -> Iterator[tuple[float, HumanFrames | None, bool]]:
    """(t_s from the first frame, arm or None, gripper open) per frame of the source."""
    return _synthetic(cfg) if cfg.source == "synthetic" else _tracked(cfg)


def run_live(
    model: RobotModel,
    loss: LossConfig,
    cfg: LiveConfig = LiveConfig(),
    retarget: RetargeterConfig = RetargeterConfig(),
    logger=None,
) -> LiveSummary:
    """Run until the source ends, ``max_frames`` or Ctrl-C. ``logger``: a LiveLogger to use
    instead of one made from ``cfg.viewer`` (it is closed at the end either way)."""
    if logger is None:
        from ..viz.recording import LiveLogger

        logger = LiveLogger(model, cfg.viewer, cfg.rrd_path, instances=("commanded",), bind_address=cfg.viewer_bind)
    targets = TargetMaker(model.proportions(), cfg.normalize)
    rt = Retargeter(model, loss, retarget)
    frames = tracked = commanded = 0
    solve_ms: list[float] = []
    nan_q = np.full(model.dof, math.nan)
    try:
        for t_s, arm, gripper_open in arm_stream(cfg):
            if cfg.max_frames is not None and frames >= cfg.max_frames:
                break
            frames += 1
            if arm is None:
                logger.log_frame(t_s, gripper_open=gripper_open)
                continue
            tracked += 1
            target = targets(arm)
            r = rt.solve(target, t_s=t_s)
            solve_ms.append(1e3 * r.solve_time_s)
            terms = {"loss": r.loss, "eps_s": r.eps_s, "eps_o": r.eps_o, "eps_ee": r.eps_ee, "ee_error_m": r.ee_error_m}
            commanded += r.ok
            logger.log_frame(
                t_s,
                human=target,
                q_cmd_rad=r.q_rad if r.ok else nan_q,
                terms=terms if r.ok else None,
                solve_time_s=r.solve_time_s,
                gripper_open=gripper_open,
            )
    except KeyboardInterrupt:
        pass
    finally:
        path = logger.close()
    return LiveSummary(frames, tracked, commanded, float(np.median(solve_ms)) if solve_ms else math.nan, str(path) if path else None)
