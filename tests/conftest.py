"""Shared test helpers: where the real robot descriptions live, and the reference FK.

The real URDFs are outside the repository, in the shared data folder beside it
(``../shared/robots``). Tests that need them ask for the ``shared_dir``,
``shared_urdf`` or ``shared_robot`` fixtures, which skip (with the path they looked
for) when that folder is absent.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, NamedTuple

import pytest

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # so test files can `from reference_fk import ReferenceFK`
    sys.path.insert(0, str(TESTS_DIR))

SHARED_DIR = Path(__file__).resolve().parents[2] / "shared"


class SharedRobot(NamedTuple):
    """A real robot description from the shared folder."""

    name: str
    urdf: Path
    ee_link: str


# name -> (URDF path under shared/robots, end-effector link)
SHARED_ROBOTS: dict[str, tuple[str, str]] = {
    "rx200": ("rx200/rx200.urdf", "rx200/ee_gripper_link"),
    "panda": ("panda/panda.urdf", "panda_hand_tcp"),
    "ur5": ("ur5/ur5.urdf", "ee_link"),
    "so101": ("so101/so101.urdf", "gripper_frame_link"),
    "kinova_gen3": ("kinova_gen3/gen3.urdf", "end_effector_link"),
}
SHARED_ROBOT_NAMES = tuple(SHARED_ROBOTS)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared data folder beside the repository; skips when it is absent."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"shared data folder not found at {SHARED_DIR} (it should sit beside the repository)")
    return SHARED_DIR


@pytest.fixture(scope="session")
def shared_urdf(shared_dir: Path) -> Callable[[str], Path]:
    """``shared_urdf(name)`` -> path of a shared robot's URDF (one of ``SHARED_ROBOTS``); skips if missing."""

    def get(name: str) -> Path:
        if name not in SHARED_ROBOTS:
            raise KeyError(f"no shared robot {name!r}; known: {', '.join(SHARED_ROBOTS)}")
        path = shared_dir / "robots" / SHARED_ROBOTS[name][0]
        if not path.is_file():
            pytest.skip(f"shared robot URDF not found: {path}")
        return path

    return get


@pytest.fixture(scope="session")
def shared_robot(shared_urdf: Callable[[str], Path]) -> Callable[[str], SharedRobot]:
    """``shared_robot(name)`` -> SharedRobot(name, urdf path, EE link); skips if missing."""

    def get(name: str) -> SharedRobot:
        return SharedRobot(name, shared_urdf(name), SHARED_ROBOTS[name][1])

    return get


@pytest.fixture(scope="session")
def rx200():
    """The built-in rx200 model (float64, CPU)."""
    from ocra_torch.robots import load_robot

    return load_robot("rx200")[0]


@pytest.fixture(scope="session")
def panda():
    """The built-in Panda model (float64, CPU), from example-robot-data."""
    from ocra_torch.robots import load_robot

    return load_robot("panda")[0]
