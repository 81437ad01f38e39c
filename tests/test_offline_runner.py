"""`ocra retarget` end to end: many inputs, outputs, failures, resume, parallel workers, Ray."""

import json
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ocra_torch.app.cli import main
from ocra_torch.targets.motion import demo_arm_motion
from ocra_torch.offline import table
from ocra_torch.offline.outputs import OutputConfig
from ocra_torch.offline.runner import OfflineConfig, expand_inputs, load_offline_config, run_batch
from ocra_torch.io.trajectory import read_npz

QUICK = textwrap.dedent(
    """\
    retarget:
      chunk_frames: 32
      multistart: {num_starts: 4, max_iter: 40}
    """
)


def write_clip(path: Path, duration_s=1.0, fps=30.0):
    m = demo_arm_motion(fps=fps, duration_s=duration_s)
    kp = table.KeypointTable(m.t_s, m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw)
    return (table.write_csv if path.suffix == ".csv" else table.write_npz)(kp, path)


@pytest.fixture
def dataset(tmp_path):
    d = tmp_path / "data"
    (d / "session2").mkdir(parents=True)
    write_clip(d / "a.csv")
    write_clip(d / "session2" / "b.npz", duration_s=0.7)
    (d / "broken.csv").write_text("t_s,shoulder_x\n0,1\n")
    (d / "README.txt").write_text("not motion")
    cfg = tmp_path / "quick.yaml"
    cfg.write_text(QUICK)
    return d, cfg


def test_expand_inputs_walks_folders_and_globs(dataset):
    d, _ = dataset
    found = [p.name for p in expand_inputs([str(d)])]
    assert found == ["a.csv", "broken.csv", "b.npz"]
    assert [p.name for p in expand_inputs([str(d / "*.csv"), str(d / "a.csv")])] == ["a.csv", "broken.csv"]
    with pytest.raises(FileNotFoundError, match="no input matches"):
        expand_inputs([str(d / "*.bvh")])


def test_cli_run_outputs_failures_and_resume(dataset, tmp_path, capsys):
    d, cfg = dataset
    out = tmp_path / "out"
    rc = main(["retarget", str(d), "--out", str(out), "--config", str(cfg), "--quiet", "--bag", "--rrd", "--plot"])
    text = capsys.readouterr().out
    assert rc == 1  # broken.csv failed, the others went on
    assert "FAILED" in text and "broken.csv" in text and "header lacks column(s)" in text
    for name, frames in (("a", 30), ("b", 21)):
        folder = out / name
        s = json.loads((folder / f"{name}.summary.json").read_text())
        assert s["frames"] == frames and s["valid_frames"] == frames and s["velocity_violations"] == 0
        assert set(s["files"]) == {"npz", "csv", "png", "rrd", "bag"}
        tr = read_npz(folder / f"{name}.npz")
        assert tr.q_rad.shape == (frames, 5) and tr.valid.all()
        assert (folder / f"{name}.csv").read_text().count("\n") == frames + 1
    run = json.loads((out / "run_summary.json").read_text())
    assert run["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    assert "a.csv" in (out / "run_summary.md").read_text()

    # A second run with the same settings skips the complete inputs and still reports the broken one.
    same = replace(load_offline_config(cfg), outputs=OutputConfig(bag=True, rrd=True, plot=True))
    quiet = dict(echo=lambda *a: None, show_progress=False)
    results = run_batch([str(d)], out, same, **quiet)
    assert [r.status for r in results] == ["skipped", "failed", "skipped"]
    # A missing output or a changed input redoes that input only ...
    (out / "a" / "a.png").unlink()
    write_clip(d / "session2" / "b.npz", duration_s=0.8)
    results = run_batch([str(d)], out, same, **quiet)
    assert [r.status for r in results] == ["done", "failed", "done"]
    assert json.loads((out / "b" / "b.summary.json").read_text())["frames"] == 24
    # ... and other settings redo everything (fewer files do not: tests/test_offline_overhead.py).
    other = replace(same, retarget=replace(same.retarget, chunk_frames=16))
    results = run_batch([str(d)], out, other, **quiet)
    assert [r.status for r in results] == ["done", "failed", "done"]


def test_editing_the_robot_description_redoes_its_outputs(dataset, tmp_path):
    """The skip-if-complete check covers the robot description, not only its name: a copy of
    the rx200's YAML and URDF; a comment added to the YAML changes nothing (skipped), a changed
    loss weight in it or an edited URDF redoes the input, and the summary records the hashes."""
    import shutil

    from ocra_torch.robots import BUILTIN_DIR

    d, cfg = dataset
    robot = tmp_path / "robot"
    shutil.copytree(BUILTIN_DIR / "rx200", robot / "rx200")
    yaml_path = robot / "arm.yaml"
    yaml_text = (BUILTIN_DIR / "rx200.yaml").read_text()
    yaml_path.write_text(yaml_text)
    out = tmp_path / "out"
    base = replace(load_offline_config(cfg), robot=str(yaml_path))
    quiet = dict(echo=lambda *a: None, show_progress=False)
    clip = [str(d / "a.csv")]
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["done"]
    first = json.loads((out / "a" / "a.summary.json").read_text())["settings"]["robot_description"]
    loss_first = read_npz(out / "a" / "a.npz").loss
    assert set(first) == {"config_sha256", "urdf_sha256"}

    yaml_path.write_text("# a comment only\n" + yaml_text)
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["skipped"]
    reweighted = re.sub(r"^loss: .*$", "loss: {alpha: 0.6, beta: 0.4, gamma: 1.34}", yaml_text, count=1, flags=re.M)
    assert reweighted != yaml_text
    yaml_path.write_text(reweighted)
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["done"]
    second = json.loads((out / "a" / "a.summary.json").read_text())["settings"]["robot_description"]
    assert second["config_sha256"] != first["config_sha256"] and second["urdf_sha256"] == first["urdf_sha256"]
    # solved with the new weights (this process's cached model is not the old one)
    assert not np.allclose(read_npz(out / "a" / "a.npz").loss, loss_first)
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["skipped"]
    urdf = robot / "rx200" / "rx200.urdf"
    urdf.write_text(urdf.read_text().replace("</robot>", "<!-- edited -->\n</robot>"))
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["done"]


def test_recording_holds_human_chain_and_robot_for_every_frame(dataset, tmp_path):
    from ocra_torch.viz import read_rrd

    d, cfg = dataset
    out = tmp_path / "out"
    run_batch([str(d / "a.csv")], out, load_offline_config(cfg), echo=lambda *a: None, show_progress=False)
    rec = read_rrd(out / "a" / "a.rrd")
    tr = read_npz(out / "a" / "a.npz")
    assert np.allclose(rec.t_s, tr.t_s)
    assert np.isfinite(rec.human_points_m).all() and rec.human_points_m.shape == (30, 3, 3)
    tracks = rec.joint_tracks["commanded"]
    assert set(tracks) >= set(tr.joint_names)
    for track in tracks.values():
        assert np.isfinite(track.translation_m).all() and len(track.translation_m) == 30
    assert np.allclose(rec.scalars["loss"], tr.loss)


def test_killed_write_leaves_no_summary_and_is_redone(dataset, tmp_path, monkeypatch):
    d, cfg = dataset
    out = tmp_path / "out"

    def killed(*a, **k):
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr("ocra_torch.viz.plot.write_plot", killed)
    with pytest.raises(KeyboardInterrupt):
        run_batch([str(d / "a.csv")], out, load_offline_config(cfg), echo=lambda *a: None, show_progress=False)
    folder = out / "a"
    assert not (folder / "a.summary.json").exists()
    assert not [f for f in folder.iterdir() if f.name.endswith(".tmp")]
    monkeypatch.undo()
    results = run_batch([str(d / "a.csv")], out, load_offline_config(cfg), echo=lambda *a: None, show_progress=False)
    assert results[0].status == "done" and (folder / "a.summary.json").exists()


def test_parallel_jobs_give_the_same_trajectories(dataset, tmp_path):
    d, cfg = dataset
    base = load_offline_config(cfg)
    serial, par = tmp_path / "serial", tmp_path / "par"
    inputs = [str(d / "a.csv"), str(d / "session2")]
    run_batch(inputs, serial, base, echo=lambda *a: None, show_progress=False)
    res = run_batch(inputs, par, replace(base, jobs=2), echo=lambda *a: None, show_progress=False)
    assert [r.status for r in res] == ["done", "done"]
    for name in ("a", "b"):
        a, b = read_npz(serial / name / f"{name}.npz"), read_npz(par / name / f"{name}.npz")
        # Worker processes use fewer torch threads: sums reduce in another order (differences ~1e-7 rad).
        assert np.allclose(a.q_rad, b.q_rad, atol=1e-5)


def test_offline_config_yaml_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("retarget: {mode: sequence, chunk: 10}\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['chunk'\]"):
        load_offline_config(p)
    assert isinstance(load_offline_config(None), OfflineConfig)


RAY_DRIVER = textwrap.dedent(
    """\
    import json, sys
    from ocra_torch.offline.runner import load_offline_config, run_batch
    from dataclasses import replace
    cfg = replace(load_offline_config(sys.argv[1]), ray_address="local", jobs=2)
    res = run_batch(sys.argv[3:], sys.argv[2], cfg, echo=lambda *a: None, show_progress=False)
    print(json.dumps([r.status for r in res]))
    """
)


def test_ray_local_cluster(dataset, tmp_path):
    """Fan-out over a local Ray instance, inside a loopback-only network namespace."""
    pytest.importorskip("ray")
    if os.geteuid() != 0 or not Path("/usr/bin/unshare").exists():
        pytest.skip("needs root and unshare for a loopback-only network namespace")
    d, cfg = dataset
    drv = tmp_path / "ray_driver.py"
    drv.write_text(RAY_DRIVER)
    out = tmp_path / "ray_out"
    cmd = f"{sys.executable} {drv} {cfg} {out} {d / 'a.csv'} {d / 'session2'} {d / 'broken.csv'}"
    netns = f"ip link set lo up; exec {cmd}"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_DISABLE_DOCKER_CPU_WARNING="1")
    p = subprocess.run(["unshare", "-n", "sh", "-c", netns], capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads(p.stdout.strip().splitlines()[-1]) == ["done", "done", "failed"]
    for name in ("a", "b"):
        assert (out / name / f"{name}.summary.json").exists()


def test_video_input_runs_through_the_camera_tracker(shared_dir, tmp_path):
    """A real video: MediaPipe pose + hands per frame (the live tracker's code), then retargeting."""
    pytest.importorskip("mediapipe")
    video = shared_dir / "media" / "mps_gesture_test_video.mp4"
    if not video.exists():
        pytest.skip(f"{video} is absent")
    cfg = tmp_path / "quick.yaml"
    cfg.write_text(QUICK)
    out = tmp_path / "out"
    res = run_batch([str(video)], out, load_offline_config(cfg), echo=lambda *a: None, show_progress=False)
    assert [r.status for r in res] == ["done"], res[0].error
    s = res[0].summary
    assert s["kind"] == "video" and s["frames"] == 195
    assert s["valid_frames"] >= 150  # the person is in every frame; a few arm poses may be rejected
    tr = read_npz(out / "mps_gesture_test_video" / "mps_gesture_test_video.npz")
    assert np.allclose(np.diff(tr.t_s), 1 / 25, atol=1e-3)
    assert np.isfinite(tr.q_rad[tr.valid]).all()


def test_loss_weights_are_a_setting_the_outputs_depend_on(dataset, tmp_path):
    """``loss_weights`` (``ocra retarget --loss-weights``, or the config file's key) replaces the
    robot config's weights: the input is solved again (not skipped as complete) with another
    loss, and the summary records the weights."""
    d, cfg = dataset
    out = tmp_path / "out"
    base = load_offline_config(cfg)
    quiet = dict(echo=lambda *a: None, show_progress=False)
    clip = [str(d / "a.csv")]
    assert [r.status for r in run_batch(clip, out, base, **quiet)] == ["done"]
    loss_own = read_npz(out / "a" / "a.npz").loss
    paper = replace(base, loss_weights=(0.67, 0.33, 1.34))
    assert [r.status for r in run_batch(clip, out, paper, **quiet)] == ["done"]
    assert not np.allclose(read_npz(out / "a" / "a.npz").loss, loss_own)
    assert json.loads((out / "a" / "a.summary.json").read_text())["settings"]["loss_weights"] == [0.67, 0.33, 1.34]
    assert [r.status for r in run_batch(clip, out, paper, **quiet)] == ["skipped"]
    yaml_cfg = tmp_path / "weights.yaml"
    yaml_cfg.write_text(Path(cfg).read_text() + "loss_weights: [0.67, 0.33, 1.34]\n")
    assert load_offline_config(yaml_cfg).loss_weights == (0.67, 0.33, 1.34)
    # bad weights are an error when the config is made, before any input is read
    for bad, match in (((-1.0, 0.33, 1.34), "alpha"), ((0.67, 0.33), "three numbers")):
        with pytest.raises(ValueError, match=match):
            replace(base, loss_weights=bad)
    yaml_cfg.write_text(Path(cfg).read_text() + "loss_weights: [0.67, .nan, 1.34]\n")
    with pytest.raises(ValueError, match="beta"):
        load_offline_config(yaml_cfg)
    assert main(["retarget", *clip, "--out", str(out), "--config", str(cfg), "--quiet", "--loss-weights", "0.67,0.33,1.34"]) == 0
