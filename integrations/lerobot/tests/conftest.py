"""Fixtures of the LeRobot plugin's tests (run by ``scripts/dev.sh lerobot-test``, in .venv-lerobot).

Motion clips come from the shared data folder beside the repository (``../shared/motion``);
tests that need them skip, naming the path, when it is absent.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
SHARED_DIR = REPO.parent / "shared"
sys.path.insert(0, str(HERE))  # fake_feetech

SO101_IDS = {"shoulder_pan": 1, "shoulder_lift": 2, "elbow_flex": 3, "wrist_flex": 4, "wrist_roll": 5, "gripper": 6}


@pytest.fixture(scope="session")
def motion_clips() -> list[Path]:
    clips = sorted((SHARED_DIR / "motion").glob("*.bvh"))
    if not clips:
        pytest.skip(f"no motion clips at {SHARED_DIR / 'motion'} (the shared data folder should sit beside the repository)")
    return clips


@pytest.fixture(scope="session")
def so101():
    from ocra_torch.robots import load_robot

    return load_robot("so101")


def follower_calibration(model) -> dict[str, dict]:
    """A calibration as lerobot-calibrate writes it for an SO-101 whose recorded ranges span
    its URDF limits (homing: the middle pose at 2047; wrist_roll a full turn)."""
    cal = {}
    for name, i in SO101_IDS.items():
        if name == "wrist_roll":
            lo, hi = 0, 4095
        elif name == "gripper":
            lo, hi = 1900, 3400
        else:
            k = model.joint_names.index(name)
            half = int(np.ceil(max(-model.lower_np[k], model.upper_np[k]) * 4095 / (2 * np.pi))) + 20
            lo, hi = 2047 - half, 2047 + half
        cal[name] = {"id": i, "drive_mode": 0, "homing_offset": 10 * i - 30, "range_min": lo, "range_max": hi}
    return cal


@pytest.fixture
def fake_follower(tmp_path, so101):
    """``(fake servo bus, calibration dir, robot id, calibration)``: six STS3215 on a pty, already
    holding the calibration that the follower's calibration file has."""
    from fake_feetech import FakeFeetechBus

    cal = follower_calibration(so101[0])
    bus = FakeFeetechBus(list(SO101_IDS.values()),
                         calibration={c["id"]: (c["homing_offset"], c["range_min"], c["range_max"]) for c in cal.values()})  # fmt: skip
    cal_dir = tmp_path / "follower_calibration"
    cal_dir.mkdir()
    (cal_dir / "ocra_test.json").write_text(json.dumps(cal, indent=2))
    yield bus, cal_dir, "ocra_test", cal
    bus.close()
