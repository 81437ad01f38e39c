"""This environment's cv2 is LeRobot's opencv-python-headless, and MediaPipe's pose and hands
(installed without its opencv-contrib-python) run on it: the teleoperator's camera source
tracks an arm in real photos."""

from __future__ import annotations

import importlib.metadata as md

import pytest

from conftest import SHARED_DIR


def test_one_cv2_the_headless_one():
    dists = {d.metadata["Name"].lower() for d in md.distributions()}
    assert "opencv-python-headless" in dists
    assert not dists & {"opencv-contrib-python", "opencv-python", "opencv-contrib-python-headless"}


def test_the_camera_source_tracks_an_arm_in_photos():
    images = sorted((SHARED_DIR / "media").glob("four_*.jpg"))[:3]
    if not images:
        pytest.skip(f"no photos at {SHARED_DIR / 'media'} (the shared data folder should sit beside the repository)")
    from lerobot_teleoperator_ocra.streams import open_arm_stream

    found = 0
    for img in images:  # each photo on its own stream (a still image, no T-pose)
        for s in open_arm_stream(str(img), realtime=False, calibrate=False):
            if s.arm is not None:
                found += 1
                upper = float((s.arm.p_elbow_m - s.arm.p_shoulder_m).norm())
                assert 0.08 < upper < 0.45
    assert found >= 2, f"an arm in only {found} of {len(images)} photos"
