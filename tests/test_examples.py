"""The numbered scripts in examples/ run as a user runs them (a subprocess each) and their
printed numbers and written files are right: checked against the URDF itself (parsed and
forward-kinematics'd by the independent oracle in reference_fk.py), the input's own frame
count and frame rate, and targets whose exact solution is known.

Real data comes from ../shared (motion clips, the gesture video); those tests skip with the
path they looked for when it is absent.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference_fk import ReferenceFK

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SHARED = ROOT.parent / "shared"
RX200_URDF = ROOT / "ocra_torch" / "robots" / "rx200" / "rx200.urdf"
RX200_EE = "rx200/ee_gripper_link"
BVH = SHARED / "motion" / "dataset-1_guide_active_001.bvh"
VIDEO = SHARED / "media" / "mps_gesture_test_video.mp4"
TIMEOUT_S = 300  # a generous ceiling for a loaded 2-core CPU; each script takes ~10-30 s


def run_example(script: str, *args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *map(str, args)],
        cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S,
    )
    assert "Traceback" not in proc.stderr, f"{script} crashed:\n{proc.stderr[-3000:]}"
    return proc


def must_succeed(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    return proc.stdout


def parse_q(text: str) -> dict[str, float]:
    """'waist=+0.1234 shoulder=-1.0000' -> {'waist': 0.1234, 'shoulder': -1.0}."""
    return {k: float(v) for k, v in re.findall(r"(\S+)=([-+]?[\d.]+(?:e[-+]?\d+)?|[-+]?inf|nan)", text)}


def path_joints(fk: ReferenceFK, ee_link: str) -> list[str]:
    """The oracle's actuated, non-mimic joints from the root to ``ee_link``, root first."""
    names, link = [], ee_link
    while link in fk.parent_joint:
        jn = fk.parent_joint[link]
        j = fk.joints[jn]
        if j["type"] != "fixed" and j["mimic"] is None:
            names.append(jn)
        link = j["parent"]
    return names[::-1]


def urdf_limits(fk: ReferenceFK, joints: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, velocity) straight from the URDF; continuous joints are unbounded."""
    lo, hi, v = [], [], []
    for jn in joints:
        j = fk.joints[jn]
        bounded = j["type"] != "continuous"
        lo.append(j["limit"]["lower"] if bounded else -math.inf)
        hi.append(j["limit"]["upper"] if bounded else math.inf)
        v.append(j["limit"]["velocity"])
    return np.array(lo), np.array(hi), np.array(v)


def link_position(fk: ReferenceFK, q: dict[str, float], link: str) -> np.ndarray:
    return fk.link_transforms(q)[link][:3, 3]


def assert_within_limits(q_rad: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float = 1e-6) -> None:
    assert np.all(q_rad >= lower - tol) and np.all(q_rad <= upper + tol), f"joints outside the URDF limits:\n{q_rad}"


def assert_velocity_limited(q_rad: np.ndarray, t_s: np.ndarray, v_max: np.ndarray, tol: float = 1e-6) -> None:
    """Every step between consecutive rows is within v_max * dt (rows are commanded frames)."""
    if len(t_s) < 2:
        return
    dq = np.abs(np.diff(q_rad, axis=0))
    allowed = v_max[None] * np.diff(t_s)[:, None]
    assert np.all(dq <= allowed + tol), f"steps above the URDF joint velocity: worst {float((dq - allowed).max()):.3g} rad"


# ---------------------------------------------------------------------------------- 01


def test_01_library_basics():
    n_reachable = 6
    out = must_succeed(run_example("01_library_basics.py", "--reachable", n_reachable))
    fk = ReferenceFK(RX200_URDF)
    joints = path_joints(fk, RX200_EE)
    lower, upper, _ = urdf_limits(fk, joints)
    assert f"robot rx200: {len(joints)} joints ({', '.join(joints)})" in out

    live = out.split("2) offline")[0]
    assert "ok=True" in live
    q_live = parse_q(re.search(r"q_rad: (.*)", live).group(1))
    assert list(q_live) == joints
    assert_within_limits(np.array(list(q_live.values())), lower, upper)
    loss_live = float(re.search(r"loss=(\S+) ee_error_mm=(\S+)", live).group(1))

    frames = re.findall(
        r"frame +(\d+) (README arm|reachable ) loss=(\S+) ee_error_mm=(\S+)\n(?: +q_true: (.*)\n)? +q_rad: +(.*)", out
    )
    assert [int(f[0]) for f in frames] == list(range(1 + n_reachable))

    # Frame 0 is the live frame again: the batched solve lands in the same basin.
    _, _, loss0, _, _, q0_text = frames[0]
    assert float(loss0) == pytest.approx(loss_live, rel=1e-3)
    q0 = parse_q(q0_text)
    assert np.allclose(link_position(fk, q0, RX200_EE), link_position(fk, q_live, RX200_EE), atol=1e-3)

    # Reachable frames: the targets are the robot's own pose at q_true, so the solver must
    # put the arm there again: the EE and the elbow where the oracle's FK of q_true puts them.
    for _, _, loss, ee_mm, q_true_text, q_text in frames[1:]:
        q_true, q = parse_q(q_true_text), parse_q(q_text)
        assert_within_limits(np.array(list(q.values())), lower, upper)
        assert float(loss) < 1e-9 and float(ee_mm) < 0.01
        for link in (RX200_EE, "rx200/forearm_link"):  # printed q has 4 decimals: ~0.1 mm of play
            err_m = np.linalg.norm(link_position(fk, q, link) - link_position(fk, q_true, link))
            assert err_m < 5e-4, f"{link} {1e3 * err_m:.2f} mm from where q_true puts it"


# ---------------------------------------------------------------------------------- 02

pytest_mediapipe = pytest.mark.skipif(
    importlib.util.find_spec("mediapipe") is None,
    reason="MediaPipe comes with the camera extra: pip install -e '.[camera]'",
)


def read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        r = csv.DictReader(fh)
        return list(r.fieldnames), list(r)


@pytest_mediapipe
def test_02_live_from_video_commands_the_real_clip(tmp_path):
    if not VIDEO.is_file():
        pytest.skip(f"shared video not found: {VIDEO} (../shared/media beside the repository)")
    import cv2

    cap = cv2.VideoCapture(str(VIDEO))
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    n = 60  # the right arm comes into view after about 1.4 s of this clip
    commands = tmp_path / "commands.csv"
    out = must_succeed(run_example("02_live_from_video.py", VIDEO, "--max-frames", n, "--csv", commands))

    fk = ReferenceFK(RX200_URDF)
    joints = path_joints(fk, RX200_EE)
    lower, upper, v_max = urdf_limits(fk, joints)
    header, rows = read_rows(commands)
    assert header == ["frame", "t_s", "status", "gripper_open", *joints, "loss", "ee_error_m"]
    assert [int(r["frame"]) for r in rows] == list(range(n))
    assert np.allclose([float(r["t_s"]) for r in rows], np.arange(n) / fps)

    status = [r["status"] for r in rows]
    persons = sum(s != "no person" for s in status)
    arms = sum(s not in ("no person", "no right arm") for s in status)
    ok = [r for r in rows if r["status"] == "ok"]
    summary = re.search(r"(\d+) frames: (\d+) with a person, (\d+) with the right arm, (\d+) commanded", out)
    assert tuple(map(int, summary.groups())) == (n, persons, arms, len(ok))
    assert persons >= 0.9 * n  # the woman is in every frame
    assert len(ok) >= 0.25 * n, f"only {len(ok)} of {n} frames commanded: {status}"

    # What a robot would be sent: finite, within the URDF limits, and never faster than the
    # URDF joint velocities from one command to the next.
    q = np.array([[float(r[j]) for j in joints] for r in ok])
    t = np.array([float(r["t_s"]) for r in ok])
    assert np.isfinite(q).all()
    assert_within_limits(q, lower, upper)
    assert_velocity_limited(q, t, v_max)
    assert all(np.isnan(float(r[joints[0]])) for r in rows if r["status"] != "ok")
    assert f"frame {int(ok[0]['frame']):4d}" in out  # one line per frame without --quiet


@pytest_mediapipe
def test_02_live_from_video_reports_no_person(tmp_path):
    """A synthetic video of moving shapes, no person: the script says so and exits 1, no traceback."""
    import cv2

    video = tmp_path / "shapes.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    assert w.isOpened(), "OpenCV cannot write an MJPG .avi here"
    for k in range(8):
        img = np.full((240, 320, 3), 90, np.uint8)
        cv2.rectangle(img, (20 + 20 * k, 60), (80 + 20 * k, 160), (40, 160, 220), -1)
        cv2.circle(img, (250, 40 + 15 * k), 25, (200, 60, 60), -1)
        w.write(img)
    w.release()

    commands = tmp_path / "commands.csv"
    proc = run_example("02_live_from_video.py", video, "--csv", commands, "--quiet")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "no person found in any of the 8 frames" in proc.stderr
    assert "8 frames: 0 with a person, 0 with the right arm, 0 commanded" in proc.stdout
    _, rows = read_rows(commands)
    assert [r["status"] for r in rows] == ["no person"] * 8


# ---------------------------------------------------------------------------------- 03


def bvh_header(path: Path) -> tuple[int, float]:
    """(frames, frame time in s) from the BVH's MOTION section."""
    text = path.read_text()
    frames = int(re.search(r"^\s*Frames:\s*(\d+)", text, flags=re.M).group(1))
    dt = float(re.search(r"^\s*Frame Time:\s*(\S+)", text, flags=re.M).group(1))
    return frames, dt


def test_03_offline_from_bvh(tmp_path):
    if not BVH.is_file():
        pytest.skip(f"shared motion clip not found: {BVH} (../shared/motion beside the repository)")
    n_frames, _ = bvh_header(BVH)
    # retime: the sequence mode at the robot's own pace (fast); every output file is written.
    out = must_succeed(run_example("03_offline_from_bvh.py", BVH, "--out", tmp_path, "--timing", "retime"))

    folder = tmp_path / BVH.stem
    summary = json.loads((folder / f"{BVH.stem}.summary.json").read_text())
    assert summary["frames"] == n_frames and summary["valid_frames"] == n_frames
    for rel in summary["files"].values():
        assert (folder / rel).is_file() and (folder / rel).stat().st_size > 0
    assert re.search(rf"frames +{n_frames} \({n_frames} valid", out)
    assert "0 steps above a URDF joint-velocity limit" in out

    with np.load(folder / f"{BVH.stem}.npz") as z:
        q, t, valid, names = z["q_rad"], z["t_s"], z["valid"], [str(n) for n in z["joint_names"]]
        ee_m = z["ee_error_m"]
    fk = ReferenceFK(RX200_URDF)
    joints = path_joints(fk, RX200_EE)
    lower, upper, v_max = urdf_limits(fk, joints)
    assert names == joints
    assert q.shape == (n_frames, len(joints)) and valid.all() and np.isfinite(q).all()
    assert_within_limits(q, lower, upper)
    # Retimed: the time-optimal clock of the poses, from the clip's first frame time, and the
    # robot keeps to its URDF joint velocities on that clock.
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert_velocity_limited(q, t, v_max)
    ee_median_mm = float(re.search(r"EE error +median ([\d.]+) mm", out).group(1))
    assert ee_median_mm == pytest.approx(1e3 * np.median(ee_m), abs=0.051)


# ---------------------------------------------------------------------------------- 04


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_04_custom_urdf_arm(tmp_path):
    from ocra_torch.targets.motion import demo_arm_motion  # the input motion the script retargets

    traj = tmp_path / "demo.npz"
    duration_s, fps = 8.0, 30.0
    out = must_succeed(run_example(
        "04_custom_urdf_arm.py", RX200_URDF, "--ee", RX200_EE, "--duration", duration_s, "--fps", fps, "--out", traj
    ))
    fk = ReferenceFK(RX200_URDF)
    joints = path_joints(fk, RX200_EE)
    lower, upper, v_max = urdf_limits(fk, joints)

    # The printed joint table is the URDF's path joints with the URDF's limits.
    table = re.findall(r"^  (\S+) +(revolute|continuous|prismatic) +(\S+) +(\S+) +(\S+)$", out, flags=re.M)
    assert [r[0] for r in table] == joints
    assert [r[1] for r in table] == [fk.joints[j]["type"] for j in joints]
    assert np.allclose([float(r[2]) for r in table], lower, atol=5e-5)
    assert np.allclose([float(r[3]) for r in table], upper, atol=5e-5)
    assert np.allclose([float(r[4]) for r in table], v_max, atol=5e-4)

    # The shoulder point and the upper arm, from the oracle's FK at q = 0 (the home pose):
    # only the elbow joint lies between the two links, so the upper arm is rigid.
    shoulder_link, elbow_link = re.search(r"shoulder = (\S+), elbow = (\S+),", out).groups()
    p_s, p_e = link_position(fk, {}, shoulder_link), link_position(fk, {}, elbow_link)
    m = re.search(r"shoulder at \((\S+), (\S+), (\S+)\) m, upper arm (\S+) m, forearm (\S+) m", out)
    assert np.allclose([float(x) for x in m.groups()[:3]], p_s, atol=1e-4)
    upper_arm_m, forearm_m = float(m.group(4)), float(m.group(5))
    assert upper_arm_m == pytest.approx(np.linalg.norm(p_e - p_s), abs=1e-4)

    T = round(duration_s * fps)
    assert f"{T}/{T} commanded" in out
    with np.load(traj) as z:
        q, t, ee_m = z["q_rad"], z["t_s"], z["ee_error_m"]
    assert q.shape == (T, len(joints)) and np.isfinite(q).all()
    assert np.allclose(t, np.arange(T) / fps)
    assert_within_limits(q, lower, upper)
    assert_velocity_limited(q, t, v_max)
    # the commands are jerk-limited too: a bare URDF's default motion limits (docs/robots.md),
    # by divided differences
    from ocra_torch.command import motion_report
    from ocra_torch.model.robot import ACCELERATION_PER_VELOCITY, JERK_PER_ACCELERATION

    a_max = ACCELERATION_PER_VELOCITY * v_max
    rep = motion_report(q, t, v_max, a_max, JERK_PER_ACCELERATION * a_max, rtol=1e-6)
    assert (rep.velocity_violations, rep.acceleration_violations, rep.jerk_violations) == (0, 0, 0), rep

    # The EE error it reports is the true one: the demo arm normalised by hand (shoulder to
    # the robot's shoulder point, each segment's direction scaled to the robot's lengths)
    # against where the oracle's FK puts the EE at each command.
    arm = demo_arm_motion(fps=fps, duration_s=duration_s)
    p_elbow = p_s + upper_arm_m * unit(arm.p_elbow_m - arm.p_shoulder_m)
    p_hand = p_elbow + forearm_m * unit(arm.p_hand_m - arm.p_elbow_m)
    # the Retargeter solves (and reports its error against) the target after its input filter
    from ocra_torch.targets.filter import FilterConfig, filter_frames

    packed = np.concatenate([np.broadcast_to(p_s, p_hand.shape), p_elbow, p_hand, arm.quat_hand_xyzw], axis=1)
    p_hand = filter_frames(packed, np.arange(T) / fps, FilterConfig(), upper_arm_m + forearm_m)[:, 6:9]
    p_ee = np.array([link_position(fk, dict(zip(joints, qk)), RX200_EE) for qk in q])
    true_ee_m = np.linalg.norm(p_ee - p_hand, axis=1)
    assert np.allclose(ee_m, true_ee_m, atol=2e-4)  # the printed forearm has 0.1 mm steps
    printed_mm = float(re.search(r"EE error median ([\d.]+) mm", out).group(1))
    assert printed_mm == pytest.approx(1e3 * np.median(true_ee_m), abs=0.2)
    # ... and it follows the motion: far closer than an arm left at its home pose would be
    # (the jerk-limited command trails the demo's fast waving: measured 0.40x home)
    home_ee_m = np.linalg.norm(link_position(fk, {}, RX200_EE) - p_hand, axis=1)
    assert np.median(true_ee_m) < 0.5 * np.median(home_ee_m)


@pytest.mark.parametrize("script", ["01_library_basics.py", "02_live_from_video.py", "03_offline_from_bvh.py", "04_custom_urdf_arm.py"])
def test_every_example_has_help(script, capsys):
    """--help prints the usage and exits 0 (in this process: a subprocess each would cost
    seconds of imports for an argparse check)."""
    spec = importlib.util.spec_from_file_location(f"example_{script[:2]}", EXAMPLES / script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage:") and module.__doc__.split("\n")[0] in text
