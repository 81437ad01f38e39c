"""The control nodes' logic that needs no ROS: newest-only hand-over, stamp checks, watchdog
and its monitor thread, command clock, goal timing."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ocra_torch.command.jerk import JerkLimitConfig
from ocra_torch.retargeter import RetargeterConfig
from ocra_torch.solvers.hypotheses import HypothesisConfig
from ocra_torch.targets.filter import FilterConfig
from ocra_torch.targets.human import ArmPlausibility
from ocra_torch.targets.normalize import WorkspaceMap

from .settings import ControlSettings


class LatestSlot:
    """Hands the newest item from the executor thread to the solver thread; older ones are dropped."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._item = None
        self._woken = False
        self.dropped = 0  # items overwritten before the solver took them

    def put(self, item) -> None:
        with self._cv:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._cv.notify()

    def take(self, timeout_s: float):
        """The newest item (and empty the slot), or None after ``timeout_s`` or a :meth:`wake`."""
        with self._cv:
            if self._item is None and not self._woken:
                self._cv.wait_for(lambda: self._item is not None or self._woken, timeout_s)
            item, self._item, self._woken = self._item, None, False
            return item

    def wake(self) -> None:
        """Make the waiting (or the next) :meth:`take` return now, with whatever the slot holds."""
        with self._cv:
            self._woken = True
            self._cv.notify()

    def clear(self) -> None:
        with self._cv:
            self._item = None


class Watchdog:
    """Stale when no valid input arrived for ``timeout_s``. ``feed`` and ``check`` report changes.

    Thread-safe: the executor thread feeds it, the monitor thread checks it and the solver
    thread asks ``expired`` right before each command."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout_s}")
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._last: float | None = None
        self.stale = True  # nothing received yet: nothing may be sent

    def feed(self, t_s: float) -> bool:
        """A valid input at ``t_s``; True when this ends a stale period."""
        with self._lock:
            self._last = t_s
            was, self.stale = self.stale, False
            return was

    def check(self, t_s: float) -> bool:
        """True when the input has just gone stale at ``t_s``."""
        with self._lock:
            if self.stale or self._last is None:
                return False
            if t_s - self._last > self.timeout_s:
                self.stale = True
                return True
            return False

    def expired(self, t_s: float) -> bool:
        """Stale at ``t_s`` by the clock, whether or not ``check`` has run since (the solver
        thread asks this, so a late check cannot let a command through)."""
        with self._lock:
            return self.stale or self._last is None or t_s - self._last > self.timeout_s

    def since_last_s(self, t_s: float) -> float:
        with self._lock:
            return math.inf if self._last is None else t_s - self._last

    def deadline_s(self) -> float:
        """When the input goes stale if nothing more arrives (inf while stale)."""
        with self._lock:
            return math.inf if self.stale or self._last is None else self._last + self.timeout_s


class WatchdogMonitor:
    """Runs ``watchdog.check`` on a thread of its own, waking at the watchdog's deadline
    (``time.monotonic`` clock), and calls ``on_stale(late_s)`` once per stale period, with
    ``late_s`` how long after the deadline it noticed. An executor timer would fire only when
    the executor gets to it (measured: 54-97 ms late under load); this thread wakes at the
    deadline itself, and at least every ``poll_s`` to see a new feed."""

    def __init__(self, watchdog: Watchdog, on_stale: Callable[[float], None], poll_s: float) -> None:
        if not poll_s > 0:
            raise ValueError(f"poll period must be > 0 s, got {poll_s}")
        self.watchdog, self.on_stale, self.poll_s = watchdog, on_stale, poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        while not self._stop.is_set():
            deadline = self.watchdog.deadline_s()
            now = time.monotonic()
            if self.watchdog.check(now):
                self.on_stale(now - deadline)
                continue
            self._stop.wait(max(0.0, min(deadline - now, self.poll_s)) + 1e-4)


@dataclass(frozen=True)
class StampGate:
    """Accepts a skeleton by its header stamp, on the receiving node's clock: not older than
    ``max_age_s``, not later than ``max_future_s`` ahead (clock skew between machines)."""

    max_age_s: float
    max_future_s: float

    def __post_init__(self) -> None:
        if not (self.max_age_s > 0 and math.isfinite(self.max_age_s)):
            raise ValueError(f"max_skeleton_age_s must be a finite number > 0 s, got {self.max_age_s}")
        if not (self.max_future_s >= 0 and math.isfinite(self.max_future_s)):
            raise ValueError(f"max_future_stamp_s must be a finite number >= 0 s, got {self.max_future_s}")

    def verdict(self, stamp_s: float, now_s: float) -> str | None:
        """None when acceptable, else ``"stale"`` or ``"future"``."""
        age_s = now_s - stamp_s
        if age_s > self.max_age_s:
            return "stale"
        if -age_s > self.max_future_s:
            return "future"
        return None


def goal_duration_s(q_goal: np.ndarray, q_now: np.ndarray, v_max_rad_s: float, min_s: float, round_up: bool) -> float:
    """The reference's rule: ``max(min_s, ceil(max |q_goal - q_now| / v_max))`` (no ceil when not ``round_up``)."""
    t = float(np.max(np.abs(np.asarray(q_goal) - q_now))) / v_max_rad_s
    return max(min_s, math.ceil(t) if round_up else t)


def retargeter_config(s: ControlSettings) -> RetargeterConfig:
    """The stream solver's settings from the node parameters.

    The Retargeter's own lost-stream test is off (``stale_after_s`` infinite): the node's
    watchdog decides, sends the stop from the last command (``Retargeter.brake``), and after it
    fired the node starts a fresh Retargeter seeded with where the robot is, at rest
    (``CommandClock`` keeps slow solves from looking like a lost stream).
    """
    command = None
    if s.jerk_limited:
        try:
            command = JerkLimitConfig(velocity_scale=s.velocity_scale, acceleration_scale=s.acceleration_scale,
                                      jerk_scale=s.jerk_scale, target_velocity=s.target_velocity,
                                      synchronization=s.synchronization)  # fmt: skip
        except ValueError as exc:
            raise ValueError(f"parameters velocity_scale / acceleration_scale / jerk_scale / target_velocity / synchronization: "
                             f"{exc}") from None
    if not (math.isfinite(s.brake_sample_s) and s.brake_sample_s > 0):
        raise ValueError(f"parameter brake_sample_s must be a finite number > 0 s, got {s.brake_sample_s}")
    hyp = replace(HypothesisConfig(), num_hypotheses=s.hypotheses) if s.hypotheses > 0 else None
    try:
        plausible = ArmPlausibility(max_segment_m=s.max_segment_m)
    except ValueError as exc:
        raise ValueError(f"parameter max_segment_m: {exc}") from None
    return RetargeterConfig(warm_solver=s.warm_solver, stale_after_s=math.inf, command=command, reach_margin=s.reach_margin,
                            hypotheses=hyp, filter=FilterConfig() if s.input_filter else None,
                            plausibility=plausible)  # fmt: skip


def workspace_param(text: str):
    """The ``workspace`` parameter: None (the robot's own map) for ``default``, the identity for
    ``identity``, else a rotation ``R,P,Y`` in degrees about the robot shoulder."""
    text = text.strip()
    if text in ("", "default"):
        return None
    if text == "identity":
        return WorkspaceMap()
    try:
        rpy = tuple(float(v) for v in text.split(","))
    except ValueError:
        rpy = ()
    if len(rpy) != 3:
        raise ValueError(f"parameter workspace: {text!r} is not 'default', 'identity' or three degrees 'R,P,Y' (e.g. 0,-75,0)")
    return WorkspaceMap(rpy_deg=rpy)

class CommandClock:
    """The time given to the Retargeter's command generator (how far its jerk-limited state moves).

    It advances by the real time between solves, but by at most ``max_step_s``: a command
    that the controller executes within ``max_step_s`` (the sim trajectory's time_from_start)
    must not carry a step sized for a longer gap after a slow solve.
    """

    def __init__(self, max_step_s: float = math.inf) -> None:
        self.max_step_s = max_step_s
        self._t = 0.0
        self._wall: float | None = None

    def tick(self, wall_s: float) -> float:
        if self._wall is not None:
            self._t += min(max(wall_s - self._wall, 0.0), self.max_step_s)
        self._wall = wall_s
        return self._t


def loss_config(base, s: ControlSettings):
    """The robot config's loss weights, with the parameters that are set (not NaN) replacing them."""
    over = {k: getattr(s, k) for k in ("alpha", "beta", "gamma") if math.isfinite(getattr(s, k))}
    return replace(base, kind=s.loss_kind, **over)
