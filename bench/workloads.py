"""The benchmark workloads, defined once: streams, long sequences, random targets, motion clips.

- **rx200 stream** (issue 7): the rx200's five arm joints with their URDF limits, ``t = k / 30``,
  ``q(t) = clip(q_mid + amp sin(2 pi f t + phase), lower, upper)``, ``q_mid`` the middle of the
  limits, ``amp = [1.0, 0.5, 0.6, 0.6, 1.0]`` rad, ``f = [0.1, 0.17, 0.23, 0.29, 0.13]`` Hz,
  ``phase = numpy.random.default_rng(1).uniform(0, 6, 5)``; targets from the robot's own FK
  (shoulder = upper-arm link origin, elbow = forearm link origin, hand = EE origin and
  orientation), so every target is reachable.
- **panda stream**: the same construction for the panda (elbow = link 4) with
  ``amp = [0.8, 0.5, 0.8, 0.5, 0.8, 0.5, 0.8]`` rad, ``f = [0.1, 0.17, 0.23, 0.29, 0.13, 0.19, 0.11]`` Hz
  and ``phase = default_rng(1).uniform(0, 6, 7)``.
- Any other robot: ``amp = min(0.6 half-range, 1)`` and the frequencies above, cycled.
- The long offline sequence is the same formula over more frames (10,000 = 333 s at 30 fps).
- **Random reachable targets**: FK targets of configurations uniform within the limits.
- **Motion clips**: the BVH clips of ``../shared/motion`` (torso frame), normalised onto the robot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..targets.normalize import normalize_to_robot
from ..loss.objective import fk_targets
from ..offline.bvh import arm_frames, read_bvh
from ..model.robot import RobotModel

STREAM_FPS = 30.0
_FREQ_HZ = (0.1, 0.17, 0.23, 0.29, 0.13, 0.19, 0.11)
_AMP_RAD = {
    "rx200": (1.0, 0.5, 0.6, 0.6, 1.0),
    "panda": (0.8, 0.5, 0.8, 0.5, 0.8, 0.5, 0.8),
}


def stream_q(model: RobotModel, frames: int, fps: float = STREAM_FPS) -> torch.Tensor:
    """``(frames, dof)`` joint motion of the named stream (module docstring), float64 on the CPU."""
    lo, hi = model.lower_np, model.upper_np
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    mid = (lo_f + hi_f) / 2
    amp = _AMP_RAD.get(model.name)
    if amp is None or len(amp) != model.dof:
        amp = np.minimum(0.6 * (hi_f - lo_f) / 2, 1.0)
    amp = np.asarray(amp, dtype=np.float64)
    f_hz = np.array([_FREQ_HZ[i % len(_FREQ_HZ)] for i in range(model.dof)])
    phase = np.random.default_rng(1).uniform(0, 6, model.dof)
    t = np.arange(frames)[:, None] / fps
    q = np.clip(mid + amp * np.sin(2 * np.pi * f_hz * t + phase), lo, hi)
    return torch.tensor(q, dtype=torch.float64)


def stream_targets(model: RobotModel, frames: int, fps: float = STREAM_FPS) -> tuple[torch.Tensor, HumanFrames]:
    """``(q_true (frames, dof), targets (frames,))`` of the named stream, float64 on the CPU."""
    m64 = model.to(torch.float64, "cpu")
    q = stream_q(m64, frames, fps)
    return q, fk_targets(m64, q)


def random_targets(model: RobotModel, n: int, seed: int) -> tuple[torch.Tensor, HumanFrames]:
    """FK targets of ``n`` configurations uniform within the limits (float64, CPU)."""
    m64 = model.to(torch.float64, "cpu")
    q = m64.random_q(n, torch.Generator().manual_seed(seed))
    return q, fk_targets(m64, q)


def default_motion_dir() -> Path:
    """``../shared/motion`` beside the repository (where the project's shared data lives)."""
    return Path(__file__).resolve().parents[2] / "shared" / "motion"


def clip_targets(model: RobotModel, motion_dir: Path | None = None, max_frames: int | None = None) -> dict[str, HumanFrames]:
    """Every BVH clip of ``motion_dir``, right arm in the torso frame, normalised onto ``model``
    (float64, CPU); ``{}`` when there is none. ``max_frames`` keeps the first frames of each."""
    motion_dir = Path(motion_dir) if motion_dir is not None else default_motion_dir()
    out: dict[str, HumanFrames] = {}
    if not motion_dir.is_dir():
        return out
    m64 = model.to(torch.float64, "cpu")
    arm = m64.proportions()
    for path in sorted(motion_dir.glob("*.bvh")):
        _, human = arm_frames(read_bvh(path))
        if max_frames is not None:
            human = human[:max_frames]
        out[path.stem] = normalize_to_robot(human.to(torch.float64, "cpu"), arm)
    return out
