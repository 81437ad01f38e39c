"""``ocra live`` (tracker -> Retargeter -> LiveLogger in one process, no ROS), on the synthetic
arm and on the real video, read back from the saved recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun", reason="rerun-sdk comes with the viz extra: pip install -e '.[viz]'")

VIDEO = Path(__file__).resolve().parents[2] / "shared" / "media" / "mps_gesture_test_video.mp4"


def test_ocra_live_synthetic_recording(tmp_path, capsys):
    import torch

    from ocra_torch.app.cli import main
    from ocra_torch.robots import load_robot
    from ocra_torch.viz.recording import read_rrd

    rrd = tmp_path / "live.rrd"
    threads = torch.get_num_threads()
    try:
        assert main(["live", "--source", "synthetic", "--viewer", "save", "--rrd", str(rrd), "--fast", "--duration", "3"]) == 0
    finally:
        torch.set_num_threads(threads)  # `ocra live --threads` sets it for the process
    assert "90 frames, 90 with an arm, 90 commanded" in capsys.readouterr().out
    rec = read_rrd(rrd)
    model = load_robot("rx200")[0]
    assert len(rec.frame) == 90
    assert np.isfinite(rec.human_points_m).all()
    # normalised to the robot: the rx200's upper arm, its shoulder point
    upper = np.linalg.norm(rec.human_points_m[:, 1] - rec.human_points_m[:, 0], axis=1)
    assert np.allclose(upper, model.proportions().upper_arm_m)
    assert set(rec.joint_tracks) == {"commanded"} and set(model.joint_names) <= set(rec.joint_tracks["commanded"])
    for key in ("loss", "eps_s", "eps_o", "eps_ee", "solve_time_ms", "gripper_open"):
        assert np.isfinite(rec.scalars[key]).all(), key
    assert set(np.unique(rec.scalars["gripper_open"])) == {0.0, 1.0}


def test_ocra_live_on_the_real_video(tmp_path):
    pytest.importorskip("mediapipe", reason="MediaPipe comes with the camera extra: pip install -e '.[camera]'")
    if not VIDEO.is_file():
        pytest.skip(f"shared media not found at {VIDEO}")
    from ocra_torch.app.live import LiveConfig, run_live
    from ocra_torch.robots import load_robot
    from ocra_torch.viz.recording import read_rrd

    model, cfg = load_robot("rx200")
    rrd = tmp_path / "video.rrd"
    live = LiveConfig(source=str(VIDEO), viewer="save", rrd_path=str(rrd), realtime=False, max_frames=70)
    summary = run_live(model, cfg.loss, live)
    assert summary.frames == 70 and summary.commanded >= 10 and summary.commanded == summary.tracked
    rec = read_rrd(rrd)
    assert len(rec.frame) == 70
    has_arm = np.isfinite(rec.human_points_m).all(axis=(1, 2))
    assert has_arm.sum() == summary.tracked
    ee = rec.ee_positions_m["commanded"]
    assert np.isfinite(ee[has_arm]).all()  # every tracked frame was commanded


def test_live_config_unknown_source_is_a_clear_error():
    from ocra_torch.app.live import LiveConfig, arm_stream

    with pytest.raises(ValueError, match="unknown frame source"):
        next(arm_stream(LiveConfig(source="no/such/thing")))
