"""Safety as in the ROS control nodes: bad frames give no new action, a stale stream stops and
holds, a late solve is withdrawn; the gripper from the pinch, rate-limited. Driven frame by
frame on a test clock (``OcraCamera.step`` / ``action_at``), against an independent Retargeter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lerobot_teleoperator_ocra import OcraCamera, OcraCameraConfig
from lerobot_teleoperator_ocra.streams import ArmSample
from ocra_torch.retargeter import Retargeter, RetargeterConfig
from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.motion import demo_arm_motion
from ocra_torch.tracking.target import TargetMaker

DT = 1.0 / 30.0


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def demo_samples(n: int) -> list[ArmSample]:
    m = demo_arm_motion(fps=30.0, duration_s=n / 30.0 + 0.1)
    frames = HumanFrames.from_arrays(m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw)
    return [ArmSample(float(m.t_s[k]), frames[k], True) for k in range(n)]


@pytest.fixture
def teleop(tmp_path):
    clock = Clock()
    t = OcraCamera(OcraCameraConfig(calibration_dir=tmp_path, gripper_speed_per_s=300.0), stream=[], clock=clock)
    t.connect()
    yield t, clock
    t.disconnect()


def reference(teleop: OcraCamera) -> tuple[Retargeter, TargetMaker]:
    m = teleop.model
    return Retargeter(m, teleop._loss, RetargeterConfig(stale_after_s=0.5), q_initial_rad=np.zeros(m.dof)), TargetMaker(m.proportions())


def joints(action: dict, teleop: OcraCamera) -> np.ndarray:
    return np.array([action[f"{j}.pos"] for j in teleop.model.joint_names])


def test_actions_are_the_retargeter_commands_in_degrees(teleop):
    t, clock = teleop
    rt, targets = reference(t)
    for s in demo_samples(40):
        clock.t = 100.0 + s.t_s
        assert t.step(s)
        r = rt.solve(targets(s.arm), t_s=s.t_s)
        np.testing.assert_allclose(joints(t.action_at(clock.t), t), np.degrees(r.q_rad), atol=1e-9)
    assert t.counts["commands"] == 40 and t.counts["brakes"] == 0


def test_a_bad_frame_gives_no_new_action(teleop):
    t, clock = teleop
    samples = demo_samples(12)
    for s in samples[:10]:
        clock.t = 100.0 + s.t_s
        t.step(s)
    before = t.action_at(clock.t)
    a = samples[10].arm
    nan_arm = HumanFrames.from_arrays(a.p_shoulder_m, a.p_elbow_m, a.p_hand_m * math.nan, a.quat_hand_xyzw)
    no_forearm = HumanFrames.from_arrays(a.p_shoulder_m, a.p_elbow_m, a.p_elbow_m, a.quat_hand_xyzw)
    for arm, why in ((None, "no arm"), (nan_arm, "invalid input"), (no_forearm, "invalid input")):
        clock.t += DT / 3
        assert not t.step(ArmSample(samples[10].t_s, arm, True))
        assert why in t.last_reason
        assert t.action_at(clock.t) == before  # within stale_after_s: the last action, held
    assert t.counts["no_arm"] == 1 and t.counts["failed"] == 2


def test_a_stale_stream_stops_the_arm_then_holds_and_comes_back_continuously(teleop):
    t, clock = teleop
    rt, targets = reference(t)
    samples = demo_samples(45)
    for s in samples[:30]:  # moving fast at the end (the demo's reach)
        clock.t = 100.0 + s.t_s
        t.step(s)
        rt.solve(targets(s.arm), t_s=s.t_s)
    moving = joints(t.action_at(clock.t), t)
    t_last = clock.t
    # frames keep coming but none has an arm: nothing new, then the stop
    clock.t = t_last + 0.4
    t.step(ArmSample(samples[30].t_s, None, True))
    assert np.array_equal(joints(t.action_at(clock.t), t), moving)
    stop_t, stop_q = rt.brake(0.02)  # the independent stop from the same last command
    assert len(stop_t) > 2, "the arm should be moving when the stream is lost"
    t0 = t_last + 0.6
    got = []
    for k in range(len(stop_t) + 5):
        clock.t = t0 + k * 0.02 + (0.01 if k else 0.0)  # mid-sample: the k-th sample of the stop
        a = t.action_at(clock.t)
        got.append(joints(a, t))
        t.step(ArmSample(samples[30].t_s, None, False))  # a pinch while the stream is stale ...
        assert a["gripper.pos"] == 100.0  # ... is held while the arm is
    n = len(stop_t)
    np.testing.assert_allclose(np.array(got[:n]), np.degrees(stop_q), atol=1e-4)
    assert all(np.array_equal(g, got[n - 1]) for g in got[n:])  # then a hold at the stop's end
    assert t.counts["brakes"] == 1
    lo, hi = np.degrees(t.model.lower_np), np.degrees(t.model.upper_np)
    assert np.all((np.array(got) >= lo - 1e-9) & (np.array(got) <= hi + 1e-9))
    # the arm is back: a fresh stream from where the stop ended, within the velocity limits
    s = samples[31]
    clock.t += 1.0
    assert t.step(ArmSample(s.t_s + 2.0, s.arm, True))
    step_deg = np.abs(joints(t.action_at(clock.t), t) - got[-1])
    assert np.all(step_deg <= np.degrees(t.model.velocity_np) * 0.5 + 1e-9)


def test_a_command_whose_solve_outlived_its_frame_is_withdrawn(tmp_path):
    times = iter([100.0, 100.01, 100.02, 100.62])  # arrival, solved; arrival, solved 0.6 s later

    class LateClock:
        t = 100.0

        def __call__(self):
            self.t = next(times, self.t)
            return self.t

    t = OcraCamera(OcraCameraConfig(calibration_dir=tmp_path), stream=[], clock=LateClock())
    t.connect()
    try:
        s = demo_samples(2)
        assert t.step(s[0])
        first = t._cmd.copy()
        assert not t.step(s[1])
        assert t.counts["dropped_late"] == 1 and np.array_equal(t._cmd, first)
    finally:
        t.disconnect()


def test_the_gripper_follows_the_pinch_at_its_rate(teleop):
    t, clock = teleop
    samples = demo_samples(30)
    values = []
    for k, s in enumerate(samples):
        clock.t = 100.0 + s.t_s
        t.step(ArmSample(s.t_s, s.arm, k < 5))  # the hand pinches from frame 5 on
        values.append(t.action_at(clock.t)["gripper.pos"])
    v = np.array(values)
    assert np.all(v[:5] == 100.0) and v[-1] == 0.0
    assert np.all(np.abs(np.diff(v)) <= 300.0 * DT + 1e-6)  # gripper_speed_per_s
    assert np.all(np.diff(v[4:]) <= 0)


def test_no_tracked_arm_times_out_with_a_clear_message(tmp_path):
    t = OcraCamera(OcraCameraConfig(calibration_dir=tmp_path, first_action_timeout_s=0.2), stream=[ArmSample(0.0, None, True)])
    t.connect()
    try:
        with pytest.raises(TimeoutError, match="no tracked arm"):
            t.get_action()
    finally:
        t.disconnect()
