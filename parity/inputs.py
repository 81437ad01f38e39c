"""What a comparison with the reference feeds it: targets in its argument form, smooth joint streams.

Public and free of JAX, so the benchmarks (``ocra_torch.bench``) use the same inputs without the
parity extra. Dependencies go one way: bench imports parity, parity never imports bench.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..model.robot import RobotModel


def reference_args(targets: HumanFrames) -> tuple[np.ndarray, ...]:
    """``(p_shoulder_m, p_elbow_m, p_hand_m, quat_hand_xyzw)`` as numpy arrays ``(*b, 3)`` x 3 and
    ``(*b, 4)``: the target arguments of ``ReferenceOCRA.solve / terms / value_and_grad``."""
    return tuple(a.detach().cpu().numpy() for a in (targets.p_shoulder_m, targets.p_elbow_m, targets.p_hand_m, targets.quat_hand_xyzw))


def smooth_stream(model: RobotModel, frames: int, fps: float, seed: int = 1) -> torch.Tensor:
    """``(frames, dof)`` smooth in-limit joint motion (rad): ``q_mid + amp sin(2 pi f t + phase)``, clipped
    to the limits; ``amp = min(0.6 half-range, 1)``, ``f`` in [0.1, 0.3] Hz and ``phase`` drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_np, model.upper_np
    # unbounded (continuous) joints swing around 0 as if limited to +-pi
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    mid, half = (lo_f + hi_f) / 2, (hi_f - lo_f) / 2
    amp = np.minimum(0.6 * half, 1.0)
    f_hz = rng.uniform(0.1, 0.3, model.dof)
    phase = rng.uniform(0, 6, model.dof)
    t_s = np.arange(frames)[:, None] / fps
    q = np.clip(mid + amp * np.sin(2 * np.pi * f_hz * t_s + phase), lo, hi)
    return torch.tensor(q, dtype=model.dtype, device=model.device)
