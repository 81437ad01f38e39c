"""``ocra bench --motion DIR`` (bench/motion.py): the metrics against known answers, the live
run on a reachable stream, and the command on one short clip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from ocra_torch.retargeter import RetargeterConfig

from ocra_torch.app.cli import main
from ocra_torch.bench.motion import (
    ALL_CLIPS,
    BEST,
    LIVE,
    OFFLINE,
    REFERENCE,
    STILL_ARM,
    MotionBenchConfig,
    Run,
    at_limit,
    best_of_all,
    frame_metrics,
    jerk_rms,
    joint_travel,
    live_inputs,
    losses,
    motion_targets,
    path_length_m,
    pi_copy,
    run_live,
    still_arm_frames,
)
from ocra_torch.bench.workloads import STREAM_FPS, stream_targets
from ocra_torch.robots import load_robot

MOTION = Path(__file__).resolve().parents[2] / "shared" / "motion"


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200", dtype=torch.float64)


@pytest.fixture(scope="module")
def stream(rx200):
    model, _ = rx200
    q, targets = stream_targets(model, 40)
    return q.numpy(), targets, np.arange(40) / STREAM_FPS


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_metrics_are_exact_on_the_robots_own_fk_stream(rx200, stream):
    model, cfg = rx200
    q, targets, t = stream
    best = losses(model, q, targets, cfg.loss)
    r = frame_metrics(model, q, t, targets, cfg.loss, best, solve_s=0.5).summary()
    assert r["ee_mm_median"] < 1e-6 and r["ee_mm_p95"] < 1e-6
    assert r["upper_cos_median"] == pytest.approx(1.0, abs=1e-12) and r["fore_cos_median"] == pytest.approx(1.0, abs=1e-12)
    assert r["orientation_deg_median"] < 1e-5 and r["tool_axis_deg_median"] < 1e-5
    assert r["worse_share"] == 0.0 and r["velocity_violations"] == 0
    assert r["frames"] == 40 and r["frames_per_s"] == pytest.approx(80.0)


def test_a_turned_waist_gives_the_turned_directions_and_worse_frames(rx200, stream):
    """Turning the rx200's waist (a vertical axis) by 0.5 rad turns every arm direction by Rz(0.5):
    the cosines are u . Rz u / |u|^2 of the target's own directions, the tool axis is off by the
    angle between its x and Rz x, and every frame is worse than the truth."""
    model, cfg = rx200
    q, targets, t = stream
    best = losses(model, q, targets, cfg.loss)
    q_turned = q.copy()
    q_turned[:, 0] += 0.5
    fm = frame_metrics(model, q_turned, t, targets, cfg.loss, best, solve_s=1.0)
    R = _rz(0.5)
    for name, (a, b) in {"upper_cos": ("p_shoulder_m", "p_elbow_m"), "fore_cos": ("p_elbow_m", "p_hand_m")}.items():
        u = (getattr(targets, b) - getattr(targets, a)).numpy()
        want = np.einsum("ti,ti->t", u, u @ R.T) / np.einsum("ti,ti->t", u, u)
        np.testing.assert_allclose(getattr(fm, name), want, atol=1e-9)
    with torch.no_grad():
        x = model.fk(torch.as_tensor(q)).R_root_ee[..., :, 0].numpy()
    want_deg = np.degrees(np.arccos(np.clip(np.einsum("ti,ti->t", x, x @ R.T), -1, 1)))
    np.testing.assert_allclose(fm.approach_deg, want_deg, atol=1e-6)
    assert fm.summary()["worse_share"] == 1.0
    assert frame_metrics(model, q_turned, t, targets, cfg.loss, best, 1.0, worse_tol=1e9).summary()["worse_share"] == 0.0


def test_jerk_rms_of_a_cubic_is_six_times_its_leading_coefficient_on_any_clock():
    t = np.cumsum(np.random.default_rng(3).uniform(0.02, 0.05, 30))  # uneven frame times
    q = np.stack([1.5 * t**3 - t**2 + 2, -2.0 * t**3 + 4 * t], axis=1)  # jerks 9 and -12 rad/s^3
    assert jerk_rms(q, t, np.array([False, False])) == pytest.approx(math.sqrt((9.0**2 + 12.0**2) / 2), rel=1e-6)
    assert jerk_rms(q[:, :1] * 0 + 0.3 * t[:, None], t, np.array([False])) == pytest.approx(0.0, abs=1e-6)  # a ramp has none
    assert math.isnan(jerk_rms(q[:3], t[:3], np.array([False, False])))  # under 4 frames: none to measure


def test_jerk_of_a_continuous_joint_ignores_its_wrap_and_a_nan_frame_is_skipped():
    t = np.arange(40) / 30.0
    q = 3.0 + 2.0 * t**3  # crosses pi: wrapped it jumps by 2 pi
    wrapped = ((q + math.pi) % (2 * math.pi) - math.pi)[:, None]
    assert jerk_rms(wrapped, t, np.array([True])) == pytest.approx(12.0, rel=1e-6)
    assert jerk_rms(wrapped, t, np.array([False])) > 1e3  # a bounded joint's jump is real
    holed = q[:, None].copy()
    holed[17] = np.nan
    assert jerk_rms(holed, t, np.array([False])) == pytest.approx(12.0, rel=1e-6)  # divided differences across the gap


def test_at_limit_marks_frames_with_a_joint_within_the_tolerance_of_a_finite_limit():
    lower, upper = np.array([-1.0, -np.inf]), np.array([1.0, np.inf])
    q = np.array([[0.0, 5.0], [0.9995, 0.0], [-1.0, 0.0], [0.5, -1e6], [np.nan, 0.0], [-0.998, 0.0]])
    np.testing.assert_array_equal(at_limit(q, lower, upper), [False, True, True, False, False, False])
    np.testing.assert_array_equal(at_limit(q, lower, upper, tol=0.01), [False, True, True, False, False, True])


def test_joint_travel_and_path_length():
    q = np.array([[3.0, 0.0], [-3.0, 1.0], [np.nan, np.nan], [-3.0, -1.0]])
    # continuous joint 0: 3 -> -3 is 2 pi - 6 the short way; the NaN row is skipped
    assert joint_travel(q, np.array([True, False])) == pytest.approx((2 * math.pi - 6.0) + 1.0 + 2.0)
    assert joint_travel(q, np.array([False, False])) == pytest.approx(6.0 + 1.0 + 2.0)  # a +-2 pi joint: the long way counts
    p = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [np.nan, 0.0, 0.0], [0.3, 0.4, 1.0]])
    assert path_length_m(p) == pytest.approx(1.5)


def test_per_frame_best_takes_the_lower_loss_of_every_method(rx200, stream):
    model, cfg = rx200
    q, targets, t = stream
    home = np.tile(model.home_q_np(), (len(t), 1))
    f_home = losses(model, home, targets, cfg.loss)
    truth = q.copy()
    truth[::2] = np.nan  # this method answers every other frame only
    run, f = best_of_all(model, Run(home, 2.0), f_home, [Run(truth, 1.0)], targets, cfg.loss)
    np.testing.assert_allclose(run.q_rad[1::2], q[1::2], atol=1e-12)
    np.testing.assert_array_equal(run.q_rad[::2], home[::2])
    np.testing.assert_allclose(f[1::2], losses(model, q, targets, cfg.loss)[1::2])
    assert np.all(f[1::2] < f_home[1::2]) and run.solve_s == 2.0


def test_live_run_tracks_a_reachable_stream_within_the_velocity_limits(rx200, stream):
    model, cfg = rx200
    q, targets, t = stream
    run = run_live(model, cfg.loss, t, targets, RetargeterConfig(filter=None, command=None))  # exact targets: no filter lag
    assert run.extra["no_command"] == 0
    r = frame_metrics(model, run.q_rad, t, targets, cfg.loss, losses(model, q, targets, cfg.loss), run.solve_s,
                      q_cmd_rad=run.q_cmd_rad).summary()  # fmt: skip
    assert r["ee_mm_median"] < 0.01 and r["velocity_violations"] == 0 and r["worse_share"] <= 0.05
    # no command generator: each command is its solution, so both shares count the same frames
    fm = frame_metrics(model, run.q_rad, t, targets, cfg.loss, losses(model, q, targets, cfg.loss), run.solve_s,
                       q_cmd_rad=run.q_cmd_rad, q_solution_rad=run.q_solution_rad)  # fmt: skip
    np.testing.assert_array_equal(fm.solution_worse, fm.worse)


def test_live_solution_share_judges_the_solutions_and_not_the_lagging_commands(rx200, stream):
    """The stream at ten times its pace outruns the rx200's acceleration limits: the commands trail
    the solutions and are worse than the truth on most frames, while the solutions (the warm
    solve on the exact targets) are not; a solution moved off its branch counts."""
    model, cfg = rx200
    q, targets, t = stream
    t_fast = t / 10
    run = run_live(model, cfg.loss, t_fast, targets, RetargeterConfig(filter=None))
    best = losses(model, q, targets, cfg.loss)
    fm = frame_metrics(model, run.q_rad, t_fast, targets, cfg.loss, best, run.solve_s, q_cmd_rad=run.q_cmd_rad,
                       q_solution_rad=run.q_solution_rad)  # fmt: skip
    r = fm.summary()
    assert len(fm.solution_worse) == len(t) and r["solution_worse_share"] <= 0.05 < 0.5 < r["worse_share"]
    q_off = run.q_solution_rad.copy()
    q_off[::2, 0] += 0.5  # every other solution's waist turned away
    fm_off = frame_metrics(model, run.q_rad, t_fast, targets, cfg.loss, best, run.solve_s, q_solution_rad=q_off)
    assert fm_off.solution_worse[::2].all() and fm_off.summary()["solution_worse_share"] >= 0.5


def test_pi_copy_has_one_turn_per_joint_and_the_same_kinematics():
    assert pi_copy("panda") is None  # no joint with a full turn of range
    ur5, _ = load_robot("ur5", dtype=torch.float64)
    copy = pi_copy("ur5")
    mid = (ur5.lower_np + ur5.upper_np) / 2
    np.testing.assert_allclose(copy.lower_np, mid - math.pi)
    np.testing.assert_allclose(copy.upper_np, mid + math.pi)
    assert copy.joint_names == ur5.joint_names and np.all(ur5.upper_np - ur5.lower_np >= 2 * math.pi - 1e-9)
    q = copy.random_q(16, torch.Generator().manual_seed(2))
    links = [ur5.shoulder_link, ur5.elbow_link, ur5.ee_link]
    torch.testing.assert_close(copy.link_positions(q, links), ur5.link_positions(q, links), rtol=0, atol=1e-12)
    torch.testing.assert_close(copy.fk(q).R_root_ee, ur5.fk(q).R_root_ee, rtol=0, atol=1e-12)


def test_still_arm_input_has_the_stated_noise_and_a_steady_hand_frame():
    t, frames = still_arm_frames(seconds=10.0, hz=30.0, noise_m=0.01, seed=4)
    assert len(t) == 300 and t[-1] == pytest.approx(299 / 30)
    for name in ("p_shoulder_m", "p_elbow_m", "p_hand_m"):
        std = getattr(frames, name).numpy().std(axis=0)
        assert np.all(np.abs(std - 0.01) < 0.0015), (name, std)
    quat = frames.quat_hand_xyzw.numpy()
    assert np.abs(quat - quat[0]).max() < 1e-12  # the knuckles follow the wrist: the same hand frame
    _, noisy = still_arm_frames(seconds=10.0, hz=30.0, noise_m=0.01, seed=4, noisy_hand=True)
    dev = np.degrees(2 * np.arccos(np.clip(np.abs(noisy.quat_hand_xyzw.numpy() @ quat[0]), 0, 1)))
    assert 3.0 < np.median(dev) < 30.0
    _, again = still_arm_frames(seconds=10.0, hz=30.0, noise_m=0.01, seed=4)
    assert torch.equal(again.p_elbow_m, frames.p_elbow_m)  # seeded


@pytest.mark.parametrize("noisy_hand", [False, True])
def test_the_still_arm_target_holds_from_the_first_frame_in_every_draw(noisy_hand):
    """Issue 13's still arm on the panda, whose 0.95 m arm turns 1 cm of human noise into the
    most target jitter of the built-ins: through the live Retargeter, over the whole 10 s from
    the first frame, the gripper travels at most 2 cm in each of the bench's 10 noise draws
    (the filter of before, bands 2 jitters wide that followed a falling estimate: 3.59 / 3.38 cm
    in its worst draw)."""
    from ocra_torch.bench.motion import still_arm_row

    model, cfg = load_robot("panda", dtype=torch.float64)
    row = still_arm_row(model, cfg.loss, MotionBenchConfig(), noisy_hand)
    assert row["seeds"] == 10 and row["gripper_travel_cm"] <= 2.0, row


def test_live_inputs_never_filter_twice(rx200, monkeypatch):
    """A Retargeter that filters its own input is fed the clip unfiltered and judged on it
    filtered with its settings; one that does not gets the targets as ``ocra retarget`` makes them."""
    from dataclasses import replace

    import ocra_torch.bench.motion as motion
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets
    from ocra_torch.targets.filter import FilterConfig

    model, _ = rx200
    t, frames = still_arm_frames(seconds=2.0)
    prepared, _ = prepare_targets(model, frames, RetargetConfig(), t)
    monkeypatch.setattr(motion, "_retargeter_filter", lambda: None)
    fed, solved = live_inputs(model, frames, t, prepared)
    assert fed is prepared and solved is prepared
    own = FilterConfig(min_cutoff_hz=0.5)
    monkeypatch.setattr(motion, "_retargeter_filter", lambda: own)
    fed, solved = live_inputs(model, frames, t, prepared)
    raw, _ = prepare_targets(model, frames, replace(RetargetConfig(), filter=None), t)
    want, _ = prepare_targets(model, frames, replace(RetargetConfig(), filter=own), t)
    np.testing.assert_array_equal(fed.packed(), raw.packed())
    np.testing.assert_array_equal(solved.packed(), want.packed())
    assert not np.array_equal(solved.packed(), fed.packed())


def test_targets_read_the_all_clips_and_still_arm_rows():
    rows = [
        {"robot": "panda", "clip": ALL_CLIPS, "method": BEST, "orientation_deg_median": 6.0, "tool_axis_deg_median": 25.0},
        {"robot": "panda", "clip": ALL_CLIPS, "method": LIVE, "worse_share": 0.01, "solution_worse_share": 0.03, "velocity_violations": 2},
        {"robot": "panda", "clip": STILL_ARM, "method": LIVE, "gripper_travel_cm": 1.5, "seconds": 10.0},
    ]
    got = {t["target"]: (t["value"], t["met"]) for t in motion_targets(rows)}
    assert got == {
        "panda: per-frame best orientation error median (deg)": (6.0, True),
        "panda: per-frame best tool-axis error median (deg)": (25.0, False),
        "panda: live frames worse than the per-frame best by > 1e-4": (0.01, True),
        "panda: live solutions (before the command generator) worse than the per-frame best by > 1e-4": (0.03, False),
        "panda: live steps beyond the velocity limit": (2, False),
        "panda: still arm, gripper travel per 10 s (cm)": (1.5, True),
    }


def test_config_and_command_line_refuse_bad_values(tmp_path, capsys):
    with pytest.raises(ValueError, match="max_frames"):
        MotionBenchConfig(max_frames=2)
    with pytest.raises(SystemExit):
        main(["bench", "--motion", str(tmp_path), "--motion-frames", "2"])
    assert "--motion-frames" in capsys.readouterr().err
    assert main(["bench", "--motion", str(tmp_path)]) == 2  # a folder without clips
    assert "no .bvh clips" in capsys.readouterr().err


def test_bench_motion_command_on_one_short_clip(tmp_path, capsys):
    if not MOTION.is_dir():
        pytest.skip(f"shared motion clips not found at {MOTION} (they should sit beside the repository)")
    clip = sorted(MOTION.glob("*.bvh"))[0]
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / clip.name).symlink_to(clip)  # one clip, read where it lies
    out = tmp_path / "motion.json"
    args = ["bench", "--motion", str(clips), "--motion-robots", "rx200", "--motion-frames", "60", "--motion-best-of", "8", "--json", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "#### rx200" in text and "#### Still arm (live)" in text and "#### Targets" in text
    for method in (BEST, LIVE, OFFLINE, REFERENCE):
        assert f"| {clip.stem} | {method} |" in text and f"| {ALL_CLIPS} | {method} |" in text
    data = json.loads(out.read_text())
    assert out.with_suffix(".md").read_text().strip() in text
    rows = {(r["clip"], r["method"]): r for r in data["rows"]}
    assert {m for c, m in rows if c == clip.stem} == {BEST, LIVE, OFFLINE, REFERENCE}
    best, live, off = (rows[(clip.stem, m)] for m in (BEST, LIVE, OFFLINE))
    assert best["frames"] == live["frames"] == off["frames"] == 60
    assert live["velocity_violations"] == 0 and off["velocity_violations"] == 0
    assert 0.0 <= live["worse_share"] <= 1.0 and live["frames_per_s"] > 0 and "no_command" in live
    assert 0.0 <= live["solution_worse_share"] <= 1.0 and math.isnan(off["solution_worse_share"])
    assert best["worse_share"] == 0.0  # the lowest loss of every method on each frame (and unwrapped: the same poses)
    still = rows[(STILL_ARM, LIVE)]
    assert still["frames"] == 300 and still["gripper_travel_cm"] >= 0
    assert data["reference"] and data["wall_s"] > 0
