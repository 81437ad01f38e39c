"""A LeRobot teleoperator that drives the follower from a camera: tracker -> Retargeter -> ``<motor>.pos``.

A worker thread reads the arm stream (``streams``: camera tracker, video, synthetic or a
recorded clip), normalises each arm to the robot (``TargetMaker``) and solves it with the
stream ``Retargeter`` (input checks, reach filter, joint limits, the jerk-limited command);
``get_action()`` returns the newest command in the follower's units (``motors.MotorMap``), the
gripper from the pinch moved at most ``gripper_speed_per_s``. Safety, as the ROS control nodes:

- a bad frame (no arm seen, still calibrating, NaN, beyond reach, a failed solve) gives no new
  command: ``get_action`` keeps returning the last one, and the frame does not count as fresh;
- a command whose frame is older than ``stale_after_s`` when its solve ends is withdrawn;
- stale stream (no new command for ``stale_after_s``): the stop from the last command
  (``Retargeter.brake``: each joint to rest within its velocity, acceleration and jerk limits),
  played out over the next ``get_action`` calls, then a hold at its end, the gripper held; the
  next good frame starts a fresh stream from there (the Retargeter's lost-stream path);
- before the first tracked arm, ``get_action`` waits (up to ``first_action_timeout_s``) and
  sends nothing; the first command starts at rest at ``start_deg`` (the calibration's middle
  pose by default) and moves on jerk-limited.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable, Iterable

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator
from lerobot.utils.errors import DeviceAlreadyConnectedError, DeviceNotConnectedError

from ocra_torch.retargeter import Retargeter, RetargeterConfig
from ocra_torch.robots import load_robot
from ocra_torch.tracking.target import TargetMaker

from .config_ocra_camera import TYPE_NAME, OcraCameraConfig
from .motors import GRIPPER, MotorMap, load_calibration
from .streams import ArmSample, open_arm_stream

_LOG = logging.getLogger(__name__)


class OcraCamera(Teleoperator):
    """``--teleop.type=ocra_camera``. ``stream`` (tests, scripts) replaces the config's source;
    ``clock`` is the monotonic clock freshness is measured on."""

    config_class = OcraCameraConfig
    name = TYPE_NAME

    def __init__(self, config: OcraCameraConfig, stream: Iterable[ArmSample] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        super().__init__(config)
        self.config = config
        self._stream_override = stream
        self._clock = clock
        self.model, robot_cfg = load_robot(config.robot)
        self._loss = robot_cfg.loss
        calibration = load_calibration(config.follower_calibration) if config.follower_calibration else None
        self.motors = MotorMap(
            self.model.joint_names, config.joint_sign, config.joint_offset_deg, config.use_degrees, calibration,
            config.gripper_open_pos, config.gripper_closed_pos,
        )
        unknown = sorted(set(config.start_deg) - {*self.model.joint_names, GRIPPER})
        if unknown:
            raise ValueError(f"start_deg names unknown motors {unknown}; the motors are {list(self.motors.keys)}")
        start = np.array([float(config.start_deg.get(j, 0.0)) for j in self.model.joint_names])
        q_start = np.radians((start - self.motors.offset_deg) * self.motors.sign)
        self._q_start = np.clip(q_start, self.model.lower_np, self.model.upper_np)
        self._gripper = float(config.start_deg.get(GRIPPER, config.gripper_open_pos))
        self._targets = TargetMaker(self.model.proportions(), config.normalize)
        self._rt: Retargeter | None = None
        self._lock = threading.Lock()  # the Retargeter and the command state
        self._first = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._stream = None
        self._connected = False
        self._error: BaseException | None = None
        self._cmd: np.ndarray | None = None  # q_rad of the newest command
        self._t_fresh = -math.inf  # clock time of the frame of the newest command
        self._stop_plan: tuple[float, np.ndarray, np.ndarray] | None = None  # (clock start, t_s, q_rad) of the stop
        self._gripper_open = True
        self._t_call: float | None = None
        self.last_reason = ""
        self.counts = {"frames": 0, "no_arm": 0, "failed": 0, "commands": 0, "dropped_late": 0, "errors": 0, "brakes": 0}

    # ------------------------------------------------------------------ LeRobot's interface
    @property
    def action_features(self) -> dict:
        return {k: float for k in self.motors.keys}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True  # nothing to calibrate: the T-pose calibration is the tracker's, at every start

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass

    def connect(self, calibrate: bool = True) -> None:
        if self._connected:
            raise DeviceAlreadyConnectedError(f"{self} is already connected")
        if self.config.torch_threads > 0:
            import torch

            torch.set_num_threads(self.config.torch_threads)
        cfg = self.config
        self._rt = Retargeter(self.model, self._loss, RetargeterConfig(stale_after_s=cfg.stale_after_s), q_initial_rad=self._q_start)
        warm_s = self._rt.warm_up()
        _LOG.info("ocra_camera: %s, joints %s; solver warmed up in %.2f s", self.model.name, list(self.model.joint_names), warm_s)
        if self._stream_override is not None:
            self._stream = self._stream_override
        else:
            self._stream = open_arm_stream(cfg.source, cfg.side, cfg.realtime, cfg.calibrate, cfg.loop)
        self._stop.clear()
        self._connected = True
        self._thread = threading.Thread(target=self._worker, name="ocra-camera", daemon=True)
        self._thread.start()

    def disconnect(self) -> None:
        if not self._connected:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                _LOG.warning("ocra_camera: the arm stream did not stop within 5 s")
        close = getattr(self._stream, "close", None)
        if close is not None and (self._thread is None or not self._thread.is_alive()):
            close()  # a generator's close runs its finally: the camera and the tracker are released
        self._connected = False

    def get_action(self) -> dict[str, float]:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self} is not connected; call connect() first")
        if not self._first.wait(self.config.first_action_timeout_s):
            if self._error is not None:
                raise RuntimeError(f"ocra_camera: the arm stream failed: {self._error}") from self._error
            raise TimeoutError(
                f"ocra_camera: no tracked arm within {self.config.first_action_timeout_s} s from {self.config.source!r} "
                f"(last problem: {self.last_reason or 'no arm in view'}); stand in view of the camera (hold a T-pose "
                "first with calibration), or raise --teleop.first_action_timeout_s"
            )
        return self.action_at(self._clock())

    # ------------------------------------------------------------------ the stream
    def _worker(self) -> None:
        try:
            for sample in self._stream:
                if self._stop.is_set():
                    return
                self.step(sample)
        except Exception as exc:  # a dead camera: get_action holds (stale) and reports it
            self._error = exc
            _LOG.error("ocra_camera: the arm stream stopped: %s: %s", type(exc).__name__, exc)

    def step(self, sample: ArmSample) -> bool:
        """One frame of the stream (the worker's loop; tests call it directly). Returns whether
        it gave a new command."""
        t_arrived = self._clock()
        self.counts["frames"] += 1
        if sample.gripper_open is not None:
            self._gripper_open = bool(sample.gripper_open)
        if sample.arm is None:
            self.counts["no_arm"] += 1
            self.last_reason = "no arm in this frame"
            return False
        try:
            target = self._targets(sample.arm)
            with self._lock:
                r = self._rt.solve(target, t_s=sample.t_s)
                if not r.ok:
                    self.counts["failed"] += 1
                    self.last_reason = r.reason
                    return False
                if self._clock() - t_arrived > self.config.stale_after_s:  # the solve outlived the frame
                    self._rt.withdraw()
                    self.counts["dropped_late"] += 1
                    return False
                self._cmd, self._t_fresh, self._stop_plan = r.q_rad.copy(), t_arrived, None
                self.counts["commands"] += 1
        except Exception as exc:  # never let one frame end the stream
            self.counts["errors"] += 1
            self.last_reason = f"{type(exc).__name__}: {exc}"
            _LOG.exception("ocra_camera: a frame failed")
            return False
        self._first.set()
        return True

    def action_at(self, now: float) -> dict[str, float]:
        """The action at clock time ``now``: the newest command, or the stop and hold when stale."""
        cfg = self.config
        with self._lock:
            if self._cmd is None:
                raise RuntimeError("ocra_camera: no command yet (no tracked arm)")
            stale = now - self._t_fresh > cfg.stale_after_s
            if stale and self._stop_plan is None:
                t_s, q_rad = self._rt.brake(cfg.brake_sample_s)
                self._stop_plan = (now, t_s, q_rad)
                self.counts["brakes"] += 1
                _LOG.warning("ocra_camera: no tracked arm for %.2f s: stopping the arm (%.2f s) and holding", cfg.stale_after_s, t_s[-1])
            if self._stop_plan is not None:
                t0, t_s, q_rad = self._stop_plan
                k = int(np.searchsorted(t_s, now - t0, side="right")) - 1
                q = q_rad[min(max(k, 0), len(t_s) - 1)]
            else:
                q = self._cmd
            dt = 0.0 if self._t_call is None else min(max(now - self._t_call, 0.0), 1.0)
            self._t_call = now
            if not stale:  # the gripper holds while the arm does
                goal = self.motors.gripper_value(self._gripper_open)
                step = cfg.gripper_speed_per_s * dt
                self._gripper += float(np.clip(goal - self._gripper, -step, step))
            return self.motors.action(q, self._gripper)
