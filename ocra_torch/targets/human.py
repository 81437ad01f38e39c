"""The human arm as the solver sees it: batched shoulder, elbow, hand and hand orientation.

Positions are metres in the robot root frame (x forward, y left, z up); the hand
orientation is a unit quaternion (x, y, z, w). Every field has shape ``(*batch, ...)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import torch

SIDES = ("right", "left")
MIN_SEGMENT_M = 1e-6  # a shorter upper arm or forearm has no direction
QUAT_NORM_TOL = 1e-3  # |‖q‖ - 1| above this means the quaternion was not normalised

# One frame packed as 13 float64: the layout of ``HumanFrames.packed()`` and of the native
# kernel's targets (mirrored once in ocra_torch/native/csrc/ocra.h).
PACKED_SLICES = {"p_shoulder_m": slice(0, 3), "p_elbow_m": slice(3, 6), "p_hand_m": slice(6, 9), "quat_hand_xyzw": slice(9, 13)}
PACKED_SIZE = 13


@dataclass(frozen=True)
class ArmPlausibility:
    """Limits beyond which an arm frame is corrupt data, not an arm (such frames are invalid).

    The same limits serve the raw human input (BVH, bags, tables, the camera) and the targets
    fed to the retargeter at robot scale, so they bound both:

    * ``min_segment_m``: shoulder-elbow and elbow-hand shorter than this have no direction.
    * ``max_segment_m`` (1.5 m): human upper arms and forearms are 0.2-0.45 m (0.243 / 0.223 m
      in the shared Bandai clips); robot-scale targets are the robot's own segments (so101
      about 0.11 m, rx200 0.2 m, panda 0.32-0.38 m, ur5 0.39-0.43 m, the largest cobots such
      as the UR20 0.73-0.86 m). Nothing real reaches 1.5 m; a hand 10 m from the elbow, a
      file in millimetres read as metres or a tracking glitch does.
    * ``max_abs_position_m`` (1 km): any coordinate beyond it. Capture volumes, camera ranges
      and robot frames are tens of metres at most; 1 km is far below where float64 loses
      millimetres or squared distances overflow, so 1e300 positions are caught before they
      are solved as directions.

    Raise ``max_segment_m`` for a robot whose segments exceed 1.5 m.
    """

    min_segment_m: float = MIN_SEGMENT_M
    max_segment_m: float = 1.5
    max_abs_position_m: float = 1e3

    def __post_init__(self) -> None:
        values = (self.min_segment_m, self.max_segment_m, self.max_abs_position_m)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise ValueError(f"ArmPlausibility limits must be finite numbers (m), got {values}")
        if not (0 < self.min_segment_m < self.max_segment_m and self.max_abs_position_m > 0):
            raise ValueError(
                "ArmPlausibility needs 0 < min_segment_m < max_segment_m and max_abs_position_m > 0, got "
                f"{self.min_segment_m}, {self.max_segment_m}, {self.max_abs_position_m}"
            )


DEFAULT_PLAUSIBILITY = ArmPlausibility()


def packed_problems(x: np.ndarray, plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> list[tuple[str, np.ndarray]]:
    """(description, bool mask ``(*b,)``) per kind of problem, for packed frames ``x`` ``(*b, 13)``.

    A frame with any problem cannot be retargeted: a non-finite value, a segment shorter or
    longer than ``plausible`` allows, a position beyond ``plausible.max_abs_position_m``, a
    zero or unnormalised hand quaternion.
    """
    qt = x[..., PACKED_SLICES["quat_hand_xyzw"]]
    # squared lengths against squared limits; NaN compares False, and the new range checks
    # skip non-finite frames, so a NaN / inf frame is reported once, as non-finite
    # (few numpy calls: this runs on every live frame)
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(x).all(-1)
        seg = x[..., 3:9] - x[..., 0:6]  # (elbow - shoulder, hand - elbow)
        seg2 = seg * seg
        upper2 = seg2[..., 0:3].sum(-1)
        fore2 = seg2[..., 3:6].sum(-1)
        qn2 = (qt * qt).sum(-1)
        far = np.abs(x[..., 0:9]).max(-1) > plausible.max_abs_position_m
    lo, hi = plausible.min_segment_m, plausible.max_segment_m
    what = _problem_texts(plausible)
    return [
        (what[0], ~finite),
        (what[1], far & finite),
        (what[2], upper2 < lo * lo),
        (what[3], fore2 < lo * lo),
        # an inf coordinate is also "far", so ~far leaves non-finite frames to the first entry
        (what[4], (upper2 > hi * hi) & ~far),
        (what[5], (fore2 > hi * hi) & ~far),
        (what[6], qn2 < 1e-18),
        (what[7], ((qn2 > (1 + QUAT_NORM_TOL) ** 2) | (qn2 < (1 - QUAT_NORM_TOL) ** 2)) & (qn2 >= 1e-18)),
    ]


def frame_problem(x, plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> str | None:
    """The first problem of one packed frame ``x`` ``(13,)``, as :func:`packed_problems` names it
    (its first entry whose mask is set), or None for a valid frame: the same checks in the same
    order, on Python floats (the live path's form; numpy's per-call overhead on 13 numbers cost
    more than the rest of the checks; ``tests/test_human.py`` holds the two equal)."""
    z = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
    what = _problem_texts(plausible)
    if not math.isfinite(sum(z)):  # NaN / inf anywhere (or values near 1e308: then by each value)
        if not all(math.isfinite(v) for v in z):
            return what[0]
    far = max(abs(v) for v in z[0:9]) > plausible.max_abs_position_m
    if far:
        return what[1]
    u0, u1, u2 = z[3] - z[0], z[4] - z[1], z[5] - z[2]
    f0, f1, f2 = z[6] - z[3], z[7] - z[4], z[8] - z[5]
    upper2, fore2 = u0 * u0 + u1 * u1 + u2 * u2, f0 * f0 + f1 * f1 + f2 * f2
    lo, hi = plausible.min_segment_m, plausible.max_segment_m
    if upper2 < lo * lo:
        return what[2]
    if fore2 < lo * lo:
        return what[3]
    if upper2 > hi * hi:
        return what[4]
    if fore2 > hi * hi:
        return what[5]
    qn2 = z[9] * z[9] + z[10] * z[10] + z[11] * z[11] + z[12] * z[12]
    if qn2 < 1e-18:
        return what[6]
    if qn2 > (1 + QUAT_NORM_TOL) ** 2 or qn2 < (1 - QUAT_NORM_TOL) ** 2:
        return what[7]
    return None


@functools.lru_cache(maxsize=16)
def _problem_texts(plausible: ArmPlausibility) -> tuple[str, ...]:
    """The descriptions of :func:`packed_problems`, in its order (built once per limits: this
    runs on every live frame)."""
    lo, hi = plausible.min_segment_m, plausible.max_segment_m
    return (
        "a non-finite (NaN or inf) value",
        f"a position more than {plausible.max_abs_position_m:g} m from the origin",
        f"a zero-length upper arm (shoulder-elbow < {lo:g} m)",
        f"a zero-length forearm (elbow-hand < {lo:g} m)",
        f"an implausibly long upper arm (shoulder-elbow > {hi:g} m; positions must be metres)",
        f"an implausibly long forearm (elbow-hand > {hi:g} m; positions must be metres)",
        "a zero hand quaternion",
        f"an unnormalised hand quaternion (|norm - 1| > {QUAT_NORM_TOL})",
    )


@dataclass(frozen=True)
class HumanFrames:
    """One arm over ``*batch`` frames. ``side`` says which arm it is ('right' or 'left')."""

    p_shoulder_m: torch.Tensor  # (*b, 3)
    p_elbow_m: torch.Tensor  # (*b, 3)
    p_hand_m: torch.Tensor  # (*b, 3)
    quat_hand_xyzw: torch.Tensor  # (*b, 4)
    side: str = "right"

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {self.side!r}")
        shapes = {
            "p_shoulder_m": tuple(self.p_shoulder_m.shape),
            "p_elbow_m": tuple(self.p_elbow_m.shape),
            "p_hand_m": tuple(self.p_hand_m.shape),
        }
        q = tuple(self.quat_hand_xyzw.shape)
        if any(s[-1:] != (3,) for s in shapes.values()) or q[-1:] != (4,):
            raise ValueError(f"positions must be (*batch, 3) and the quaternion (*batch, 4); got {shapes}, quat {q}")
        if len({s[:-1] for s in shapes.values()} | {q[:-1]}) != 1:
            raise ValueError(f"all fields must share one batch shape; got {shapes}, quat {q}")

    @classmethod
    def from_arrays(
        cls,
        shoulder,
        elbow,
        hand,
        quat_xyzw,
        side: str = "right",
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ) -> "HumanFrames":
        """Build from anything array-like (lists, numpy, tensors)."""
        t = lambda a: torch.as_tensor(np.array(a) if not torch.is_tensor(a) else a, dtype=dtype, device=device)  # noqa: E731
        return cls(t(shoulder), t(elbow), t(hand), t(quat_xyzw), side)

    @property
    def batch_shape(self) -> torch.Size:
        return self.p_hand_m.shape[:-1]

    def __len__(self) -> int:
        if not self.batch_shape:
            raise TypeError("len() of an unbatched HumanFrames (one frame, batch shape ())")
        return self.batch_shape[0]

    def __getitem__(self, idx) -> "HumanFrames":
        return HumanFrames(
            self.p_shoulder_m[idx], self.p_elbow_m[idx], self.p_hand_m[idx], self.quat_hand_xyzw[idx], self.side
        )

    def to(self, dtype: torch.dtype | None = None, device: str | torch.device | None = None) -> "HumanFrames":
        f = lambda a: a.to(dtype=dtype or a.dtype, device=device or a.device)  # noqa: E731
        return HumanFrames(f(self.p_shoulder_m), f(self.p_elbow_m), f(self.p_hand_m), f(self.quat_hand_xyzw), self.side)

    def unsqueeze(self, dim: int) -> "HumanFrames":
        """Insert a batch axis (e.g. for K starts): ``dim`` counts batch axes only."""
        d = dim if dim >= 0 else dim - 1
        f = lambda a: a.unsqueeze(d)  # noqa: E731
        return HumanFrames(f(self.p_shoulder_m), f(self.p_elbow_m), f(self.p_hand_m), f(self.quat_hand_xyzw), self.side)

    def mirrored(self) -> "HumanFrames":
        """The same motion reflected across the x-z plane (y -> -y), side swapped.

        Lets a left arm drive a robot set up for a right arm (or back). The hand
        rotation R becomes M R M with M = diag(1, -1, 1): quaternion (x, y, z, w) -> (-x, y, -z, w).
        """
        m = torch.tensor([1.0, -1.0, 1.0], dtype=self.p_hand_m.dtype, device=self.p_hand_m.device)
        mq = torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=self.p_hand_m.dtype, device=self.p_hand_m.device)
        other = "left" if self.side == "right" else "right"
        return HumanFrames(self.p_shoulder_m * m, self.p_elbow_m * m, self.p_hand_m * m, self.quat_hand_xyzw * mq, other)

    def with_positions(self, shoulder: torch.Tensor, elbow: torch.Tensor, hand: torch.Tensor) -> "HumanFrames":
        return replace(self, p_shoulder_m=shoulder, p_elbow_m=elbow, p_hand_m=hand)

    # ------------------------------------------------------------------ validation
    def packed(self) -> np.ndarray:
        """The frames as float64 numpy ``(*batch, 13)`` on the CPU (``PACKED_SLICES``)."""
        fields = (self.p_shoulder_m, self.p_elbow_m, self.p_hand_m, self.quat_hand_xyzw)
        if self.p_hand_m.dim() == 1:  # one live frame: 13 Python floats cost less than torch's cat and dispatch
            return np.array(fields[0].tolist() + fields[1].tolist() + fields[2].tolist() + fields[3].tolist())
        try:  # one concatenation (checking each field first cost more)
            x = torch.cat(fields, dim=-1)
        except RuntimeError:  # the fields on different devices
            return torch.cat([a.detach().to("cpu", torch.float64) for a in fields], dim=-1).numpy()
        if x.dtype != torch.float64 or x.requires_grad or x.device.type != "cpu":
            x = x.detach().to("cpu", torch.float64)
        return x.numpy()

    def problems(self, plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> list[tuple[str, torch.Tensor]]:
        """(description, per-frame bool mask of frames with that problem), for each kind of problem
        (:func:`packed_problems`, with the limits ``plausible``)."""
        dev = self.p_hand_m.device
        return [
            (what, torch.from_numpy(np.asarray(mask)).to(dev)) for what, mask in packed_problems(self.packed(), plausible)
        ]

    def valid_mask(self, plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> torch.Tensor:
        """``(*batch,)`` bool: True where the frame can be retargeted."""
        bad = torch.zeros(self.batch_shape, dtype=torch.bool, device=self.p_hand_m.device)
        for _, mask in self.problems(plausible):
            bad |= mask
        return ~bad

    def check(self, plausible: ArmPlausibility = DEFAULT_PLAUSIBILITY) -> None:
        """Raise ValueError naming the first problem and the first frame that has it."""
        for what, mask in self.problems(plausible):
            if bool(mask.any()):
                where = "" if mask.dim() == 0 else f" at frame {tuple(int(i) for i in mask.nonzero()[0])}"
                n = int(mask.sum())
                raise ValueError(
                    f"human arm has {what}{where} ({n} frame(s) affected); drop or repair these frames "
                    "(HumanFrames.valid_mask() marks them) before retargeting"
                )
