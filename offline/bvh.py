"""BVH motion-capture reader and arm extraction (human -> ``HumanFrames``).

``read_bvh`` parses a BVH file (hierarchy + motion) into a :class:`BvhMotion`;
:meth:`BvhMotion.global_transforms` runs forward kinematics for every frame;
:func:`arm_frames` turns one arm of the skeleton into the solver's input
(:class:`ocra_torch.targets.human.HumanFrames`, metres, robot axes x forward, y left, z up).

BVH conventions used here
-------------------------
* Every joint's local transform is ``T(t) @ R``: ``t`` is its OFFSET, except that
  each position channel present (``Xposition`` ...) *replaces* that component of
  the OFFSET; ``R`` is the product of the per-axis rotations (degrees) in the order
  the channels are listed, e.g. ``Zrotation Xrotation Yrotation`` gives
  ``R = Rz @ Rx @ Ry``. A joint may have any number of channels (0, 3, 6, ...) in
  any order. World transform: ``G_j = G_parent(j) @ T(t_j) @ R_j``.

Axes and units (:func:`arm_frames`)
-----------------------------------
Positions are scaled to metres (``units``) and expressed in robot axes
(x forward, y left, z up). The file's up axis is ``up_axis`` (+Y or +Z).

* ``body_frame='fixed'``: a constant change of axes, origin at the file origin.
  For a **y-up** file the actor is taken to face the file's **+Z** (the Bandai
  Namco actors face roughly +Z at frame 0), so left = up x forward = +Y x +Z = **+X**:
  ``x_r = z_f, y_r = x_f, z_r = y_f``. For a **z-up** file the actor is taken to
  face **-Y** (what a y-up file facing +Z becomes after the usual +90 deg turn about
  X), so left = +Z x -Y = **+X** again: ``x_r = -y_f, y_r = x_f, z_r = z_f``.
  Both are proper rotations (no mirroring).
* ``body_frame='torso'`` (default; SPEC section 2 "Body frame"): per frame, a frame
  built from both glenohumeral shoulders and the up axis: ``z`` = up,
  ``y`` = unit(left shoulder - right shoulder) made orthogonal to ``z``,
  ``x = y x z`` (forward), origin at the mid-point of the two shoulders. The arm
  and the hand rotation are expressed in it, so the actor turning round (about
  the vertical) or walking does not move the targets. The fixed axes above are
  applied first, so the torso frame's up is the robot z of the fixed frame.

Hand frame
----------
The product's hand-frame convention (``ocra_torch.targets.motion``): x along the hand
pointing away from the body; for the right hand y from the pinky side to the
index side and z = x x y out of the back of the hand; the left hand is the mirror
image ``M R M`` (``M = diag(1, -1, 1)``), i.e. x along the hand, z still out of
the back of the hand and y = z x x (from the index side to the pinky side).

It is built from the wrist joint's world rotation with a constant, signed
permutation of the wrist's local axes (found from the skeleton, the same for all
frames):

* x: the hand bone's direction in wrist-local coordinates, snapped to the
  nearest local axis (+-X, +-Y or +-Z). The bone is the mean offset of the wrist's
  children (joints and End Site) where that is not negligible; otherwise (the
  Bandai ``byebye`` clip has a zero-length End Site) the wrist's own OFFSET
  direction, i.e. the forearm's direction in the rest pose, continued. In the
  Bandai skeletons this is local -X for ``Hand_R`` and +X for ``Hand_L``.
* z (back of the hand): a wrist-local axis other than the bone axis.
  - Presets with a known convention (:data:`HAND_BACK_AXES`): ``bandai``: local
    **-Y** for ``Hand_R`` and **+Y** for ``Hand_L``. The Bandai rest pose is a
    degenerate straight line, so this was established from the real clips, where
    with these choices the back of the hand points backwards (towards the actor)
    while waving good-bye with the hand raised (palm to the person waved at),
    up in the extended straight punches (knuckles up, palm down) and laterally
    (palm to the thigh) when the arm hangs; the opposite sign contradicts all three.
    It is an assumption about the rig, not something the file states.
  - Otherwise: the local axis, other than the bone axis, nearest the file's up
    axis in the rest pose (all channels zero, where every local axis equals the
    world axis), i.e. the rest pose is assumed to have the palms facing down, as
    in the usual T-pose rests of CMU (cgspeed) and Mixamo files. Not checked on
    real CMU / Mixamo data here.
  - ``hand_back_axis`` (e.g. ``'-y'``) forces the wrist-local axis.
* y = z x x for both hands, which with the choices above gives pinky -> index
  for the right hand and index -> pinky for the left, as the product wants.

The quaternion is made with :func:`ocra_torch.model.rotations.matrix_to_quat_xyzw_np`
and flipped where needed so that consecutive frames have a non-negative dot.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from numbers import Real

import numpy as np
import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.model.rotations import matrix_to_quat_xyzw_np

__all__ = [
    "BvhError",
    "BvhMotion",
    "read_bvh",
    "parse_bvh",
    "JOINT_MAPS",
    "detect_joint_map",
    "arm_frames",
    "UNITS_TO_M",
    "HAND_BACK_AXES",
    "FRAME_TIME_RANGE_S",
]

_POS_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ROT_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_CANON = {c.lower(): c for c in _POS_CHANNELS + _ROT_CHANNELS}

#: The frame times (s) a motion-capture file can have: 10 kHz to one frame per 10 s.
FRAME_TIME_RANGE_S = (1e-4, 10.0)

#: metres per file unit for the named units.
UNITS_TO_M: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}

#: A human upper arm and forearm (m): ``units="auto"`` takes the named unit that puts both in
#: this range (the nearest to a 0.3 m upper arm where two do); outside it a read arm is implausible.
HUMAN_SEGMENT_RANGE_M = (0.15, 0.5)
_TYPICAL_UPPER_ARM_M = 0.3
_LENGTH_SAMPLE_FRAMES = 64

_ARM_KEYS = ("right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow", "left_wrist")

#: Joint-name presets: shoulder = glenohumeral joint, elbow, wrist, for both arms.
JOINT_MAPS: dict[str, dict[str, str]] = {
    # Bandai Namco Research Motion Dataset: "Shoulder_R" is the clavicle, "UpperArm_R" the ball joint.
    "bandai": {
        "right_shoulder": "UpperArm_R",
        "right_elbow": "LowerArm_R",
        "right_wrist": "Hand_R",
        "left_shoulder": "UpperArm_L",
        "left_elbow": "LowerArm_L",
        "left_wrist": "Hand_L",
    },
    # CMU mocap in the cgspeed BVH conversion ("RightShoulder" is the clavicle there too).
    "cmu": {
        "right_shoulder": "RightArm",
        "right_elbow": "RightForeArm",
        "right_wrist": "RightHand",
        "left_shoulder": "LeftArm",
        "left_elbow": "LeftForeArm",
        "left_wrist": "LeftHand",
    },
    # Mixamo exports.
    "mixamo": {
        "right_shoulder": "mixamorig:RightArm",
        "right_elbow": "mixamorig:RightForeArm",
        "right_wrist": "mixamorig:RightHand",
        "left_shoulder": "mixamorig:LeftArm",
        "left_elbow": "mixamorig:LeftForeArm",
        "left_wrist": "mixamorig:LeftHand",
    },
}


#: preset -> side -> wrist-local axis pointing out of the back of the hand (see the module docstring).
HAND_BACK_AXES: dict[str, dict[str, str]] = {"bandai": {"right": "-y", "left": "+y"}}


class BvhError(ValueError):
    """A BVH file that cannot be read or used; the message names the file and where."""


# ---------------------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)  # eq=False: numpy fields; equality and hash by identity
class BvhMotion:
    """A parsed BVH file.

    Attributes:
        path: the file it came from (or a label for parsed text).
        joint_names: (J,) joint names in file order (parents come before children).
        parents: (J,) parent index per joint, -1 for a root.
        offsets: (J, 3) OFFSET of each joint, file units.
        channels: per joint, its channel names in file order (canonical spelling).
        end_sites: joint index -> (3,) End Site offset of that joint, file units.
        frame_time_s: seconds per frame.
        values: (T, total_channels) motion values (degrees for rotations).
    """

    path: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray]
    frame_time_s: float
    values: np.ndarray
    _index: dict[str, int] = field(default=None, init=False, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.joint_names)})

    # ------------------------------------------------------------------ basics
    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time_s

    @property
    def channel_starts(self) -> tuple[int, ...]:
        """Column in ``values`` of each joint's first channel."""
        starts, k = [], 0
        for ch in self.channels:
            starts.append(k)
            k += len(ch)
        return tuple(starts)

    def times_s(self) -> np.ndarray:
        """(T,) frame times in seconds, ``k * frame_time_s``."""
        return np.arange(self.n_frames, dtype=np.float64) * self.frame_time_s

    def children(self, j: int) -> list[int]:
        return [i for i, p in enumerate(self.parents) if p == j]

    def joint_index(self, name: str) -> int:
        """Index of joint ``name``; a BvhError listing the joints if there is none."""
        try:
            return self._index[name]
        except KeyError:
            raise BvhError(
                f"{self.path}: no joint named {name!r}; the joints are: {', '.join(self.joint_names)}"
            ) from None

    def with_values(self, values: np.ndarray) -> "BvhMotion":
        """The same skeleton with other motion values (e.g. edited in memory)."""
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != self.values.shape[1]:
            raise BvhError(f"{self.path}: values must be (T, {self.values.shape[1]}), got {values.shape}")
        return BvhMotion(
            self.path, self.joint_names, self.parents, self.offsets, self.channels, self.end_sites,
            self.frame_time_s, values,
        )

    # ------------------------------------------------------------------ FK
    def local_transforms(self, joints=None) -> np.ndarray:
        """(T, J, 4, 4) each joint's transform relative to its parent, file units; ``joints``
        (indices): only those, ``(T, len(joints), 4, 4)`` in that order."""
        T = self.n_frames
        joints = range(self.n_joints) if joints is None else joints
        out = np.zeros((T, len(joints), 4, 4), dtype=np.float64)
        out[..., 3, 3] = 1.0
        starts = self.channel_starts  # computed per access: once here
        for i, j in enumerate(joints):
            chs, start = self.channels[j], starts[j]
            t = np.broadcast_to(self.offsets[j], (T, 3)).copy()
            R = None
            for k, ch in enumerate(chs):
                v = self.values[:, start + k]
                if ch in _POS_CHANNELS:
                    t[:, _POS_CHANNELS.index(ch)] = v
                else:
                    Rk = _axis_rotation(ch[0], np.deg2rad(v))
                    R = Rk if R is None else R @ Rk
            out[:, i, :3, :3] = np.eye(3) if R is None else R
            out[:, i, :3, 3] = t
        return out

    def global_transforms(self, joints=None) -> np.ndarray:
        """(T, J, 4, 4) world transform of every joint at every frame, file units; ``joints``
        (indices): only those, ``(T, len(joints), 4, 4)`` in that order, from the transforms of
        them and their ancestors alone (an arm of a full-body skeleton is a few of its joints).

        Forward kinematics ``G_j = G_parent @ L_j``, vectorised over frames.
        """
        if joints is None:
            need = list(range(self.n_joints))
        else:
            chain: set[int] = set()
            for j in joints:
                while j >= 0 and j not in chain:
                    chain.add(j)
                    j = self.parents[j]
            need = sorted(chain)  # a parent precedes its children in a BVH
        L = self.local_transforms(need)
        at = {j: i for i, j in enumerate(need)}
        G = np.empty_like(L)
        for i, j in enumerate(need):
            p = self.parents[j]
            G[:, i] = L[:, i] if p < 0 else G[:, at[p]] @ L[:, i]
        return G if joints is None else G[:, [at[j] for j in joints]]


def _axis_rotation(axis: str, a: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotation by angles ``a`` (radians) about the named axis ('X', 'Y' or 'Z')."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3), dtype=np.float64)
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


# ---------------------------------------------------------------------------- parsing


def read_bvh(path) -> BvhMotion:
    """Read a BVH file. Raises :class:`BvhError` (naming file and line or frame) if malformed."""
    p = os.fspath(path)
    try:
        with open(p, "r", encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError as e:
        raise BvhError(f"{p}: cannot read the file ({e.strerror or e})") from e
    return parse_bvh(text, p)


def parse_bvh(text: str, path: str = "<string>") -> BvhMotion:
    """Parse BVH text; ``path`` is only used in messages and stored in the result."""
    lines = text.splitlines()
    if not any(ln.strip() for ln in lines):
        raise BvhError(f"{path}: the file is empty; expected a BVH file starting with HIERARCHY")

    # Split at the MOTION line.
    motion_line = None
    for i, ln in enumerate(lines):
        if ln.strip().upper() == "MOTION":
            motion_line = i
            break
    hier_end = motion_line if motion_line is not None else len(lines)
    tokens = [(tok, i + 1) for i in range(hier_end) for tok in _split_braces(lines[i])]
    parser = _HierarchyParser(tokens, lines, path)
    parser.parse()
    if motion_line is None:
        raise BvhError(
            f"{path}: line {len(lines)}: end of file after the hierarchy; expected a MOTION section"
        )
    n_ch = sum(len(c) for c in parser.channels)
    frame_time, values = _parse_motion(lines, motion_line, n_ch, path)
    return BvhMotion(
        path=path,
        joint_names=tuple(parser.names),
        parents=tuple(parser.parents),
        offsets=np.array(parser.offsets, dtype=np.float64).reshape(-1, 3),
        channels=tuple(tuple(c) for c in parser.channels),
        end_sites=parser.end_sites,
        frame_time_s=frame_time,
        values=values,
    )


def _split_braces(line: str) -> list[str]:
    return line.replace("{", " { ").replace("}", " } ").split()


class _HierarchyParser:
    def __init__(self, tokens: list[tuple[str, int]], lines: list[str], path: str):
        self.toks = tokens
        self.pos = 0
        self.lines = lines
        self.path = path
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float]] = []
        self.channels: list[list[str]] = []
        self.end_sites: dict[int, np.ndarray] = {}

    # -- token helpers
    def _line(self) -> int:
        if self.pos < len(self.toks):
            return self.toks[self.pos][1]
        return self.toks[-1][1] if self.toks else 1

    def _err(self, expected: str, line: int | None = None) -> BvhError:
        if self.pos < len(self.toks):
            got = f"got {self.toks[self.pos][0]!r}"
        else:
            got = "got the end of the hierarchy (MOTION or the end of the file)"
        return BvhError(f"{self.path}: line {line or self._line()}: expected {expected}, {got}")

    def _peek(self) -> str | None:
        return self.toks[self.pos][0] if self.pos < len(self.toks) else None

    def _next(self, expected: str) -> tuple[str, int]:
        if self.pos >= len(self.toks):
            raise self._err(expected)
        t = self.toks[self.pos]
        self.pos += 1
        return t

    def _expect(self, word: str) -> int:
        if self._peek() is None or self._peek().upper() != word.upper():
            raise self._err(repr(word))
        return self._next(word)[1]

    def _number(self, what: str) -> float:
        tok, ln = self._next(what)
        try:
            v = float(tok)
        except ValueError:
            self.pos -= 1
            raise self._err(what) from None
        if not math.isfinite(v):
            self.pos -= 1
            raise self._err(f"a finite {what}")
        return v

    # -- grammar
    def parse(self) -> None:
        if self._peek() is None or self._peek().upper() != "HIERARCHY":
            raise self._err("'HIERARCHY' as the first word of a BVH file")
        self.pos += 1
        if self._peek() is None or self._peek().upper() != "ROOT":
            raise self._err("'ROOT <name>'")
        while self._peek() is not None and self._peek().upper() == "ROOT":
            self._joint(-1)
        if self._peek() is not None:
            raise self._err("'ROOT' or 'MOTION' after the closing '}' of the root")

    def _name(self, kw_line: int) -> str:
        parts = []
        while self.pos < len(self.toks) and self.toks[self.pos][1] == kw_line and self.toks[self.pos][0] not in "{}":
            parts.append(self.toks[self.pos][0])
            self.pos += 1
        if not parts:
            raise self._err("a joint name", kw_line)
        return " ".join(parts)

    def _joint(self, parent: int) -> None:
        _, kw_line = self._next("'ROOT' or 'JOINT'")
        name = self._name(kw_line)
        if name in self.names:
            raise BvhError(f"{self.path}: line {kw_line}: duplicate joint name {name!r}")
        j = len(self.names)
        self.names.append(name)
        self.parents.append(parent)
        self.offsets.append([0.0, 0.0, 0.0])
        self.channels.append([])
        self._expect("{")
        self._expect("OFFSET")
        self.offsets[j] = [self._number("an OFFSET number") for _ in range(3)]
        if self._peek() is not None and self._peek().upper() == "CHANNELS":
            self.pos += 1
            tok, ln = self._next("a channel count")
            try:
                n = int(tok)
            except ValueError:
                self.pos -= 1
                raise self._err("a channel count (an integer)") from None
            if n < 0:
                self.pos -= 1
                raise self._err("a non-negative channel count")
            chs = []
            for _ in range(n):
                tok, ln = self._next(f"{n} channel names for joint {name!r}")
                canon = _CHANNEL_CANON.get(tok.lower())
                if canon is None:
                    self.pos -= 1
                    raise self._err(
                        f"a channel name (one of {', '.join(_POS_CHANNELS + _ROT_CHANNELS)}) for joint {name!r}"
                    )
                if canon in chs:
                    raise BvhError(f"{self.path}: line {ln}: channel {canon} listed twice for joint {name!r}")
                chs.append(canon)
            self.channels[j] = chs
        while True:
            tok = self._peek()
            if tok is None:
                raise self._err(f"'}}' closing joint {name!r} (opened on line {kw_line})")
            up = tok.upper()
            if up == "JOINT":
                self._joint(j)
            elif up == "END":
                self._end_site(j)
            elif tok == "}":
                self.pos += 1
                return
            else:
                raise self._err(f"'JOINT', 'End Site' or '}}' inside joint {name!r}")

    def _end_site(self, j: int) -> None:
        self._expect("End")
        self._expect("Site")
        if j in self.end_sites:
            raise BvhError(f"{self.path}: line {self._line()}: a second End Site for joint {self.names[j]!r}")
        self._expect("{")
        self._expect("OFFSET")
        self.end_sites[j] = np.array([self._number("an End Site OFFSET number") for _ in range(3)])
        self._expect("}")


_FRAMES_RE = re.compile(r"^\s*Frames\s*:?\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:?\s*(\S+)\s*$", re.IGNORECASE)


def _parse_motion(lines: list[str], motion_line: int, n_ch: int, path: str) -> tuple[float, np.ndarray]:
    i = motion_line + 1
    n = len(lines)

    def next_nonblank(i: int) -> int:
        while i < n and not lines[i].strip():
            i += 1
        return i

    i = next_nonblank(i)
    m = _FRAMES_RE.match(lines[i]) if i < n else None
    if m is None:
        raise BvhError(f"{path}: line {min(i, n - 1) + 1}: expected 'Frames: <count>' after MOTION")
    try:
        n_frames = int(m.group(1))
    except ValueError:
        raise BvhError(f"{path}: line {i + 1}: expected an integer frame count, got {m.group(1)!r}") from None
    if n_frames < 0:
        raise BvhError(f"{path}: line {i + 1}: expected a non-negative frame count, got {n_frames}")
    i = next_nonblank(i + 1)
    m = _FRAME_TIME_RE.match(lines[i]) if i < n else None
    if m is None:
        raise BvhError(f"{path}: line {min(i, n - 1) + 1}: expected 'Frame Time: <seconds>' after 'Frames:'")
    try:
        frame_time = float(m.group(1))
    except ValueError:
        frame_time = float("nan")
    lo, hi = FRAME_TIME_RANGE_S
    if not (lo <= frame_time <= hi):  # NaN fails too
        raise BvhError(
            f"{path}: line {i + 1}: expected a positive frame time of {lo:g} to {hi:g} s per frame "
            f"({1 / hi:g} to {1 / lo:g} frames per second), got {m.group(1)!r}; fix the 'Frame Time:' line"
        )

    # the common case, a well-formed block, in one call of numpy's C reader; anything it does
    # not take as exactly n_frames x n_ch finite numbers goes through the loop below, which
    # names the line and the fault
    rows = [ln for ln in lines[i + 1 :] if ln.strip()]
    if len(rows) == n_frames and n_frames > 0:
        try:
            values = np.loadtxt(rows, dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            values = None
        if values is not None and values.shape == (n_frames, n_ch) and np.isfinite(values).all():
            return frame_time, values
    # never more rows than lines left (a corrupt 'Frames: 10**12' must not allocate terabytes)
    values = np.empty((min(n_frames, n - i - 1), n_ch), dtype=np.float64)
    k = 0
    for li in range(i + 1, n):
        s = lines[li].split()
        if not s:
            continue
        if k >= n_frames:
            raise BvhError(
                f"{path}: line {li + 1}: frame {k} present but the header says 'Frames: {n_frames}' "
                f"(frames are numbered from 0); expected no more motion data"
            )
        if len(s) != n_ch:
            raise BvhError(
                f"{path}: frame {k} (line {li + 1}): expected {n_ch} values (the hierarchy's channels), got {len(s)}"
            )
        try:
            row = np.array(s, dtype=np.float64)
        except ValueError:
            bad = next((t for t in s if not _is_float(t)), "?")
            raise BvhError(f"{path}: frame {k} (line {li + 1}): expected numbers, got {bad!r}") from None
        if not np.isfinite(row).all():
            c = int(np.flatnonzero(~np.isfinite(row))[0])
            raise BvhError(
                f"{path}: frame {k} (line {li + 1}): expected finite numbers, got {s[c]!r} in value {c}"
            )
        values[k] = row
        k += 1
    if k != n_frames:
        raise BvhError(
            f"{path}: frame {k} (line {n}): the header says 'Frames: {n_frames}' but the file ends after {k} frame(s)"
        )
    return frame_time, values


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


# ---------------------------------------------------------------------------- arm extraction


def detect_joint_map(motion: BvhMotion) -> str:
    """Name of the first preset in :data:`JOINT_MAPS` whose joints are all in ``motion``."""
    names = set(motion.joint_names)
    for key, jm in JOINT_MAPS.items():
        if all(v in names for v in jm.values()):
            return key
    looked = "; ".join(
        f"{key} looks for {', '.join(jm.values())} (not found: {', '.join(v for v in jm.values() if v not in names)})"
        for key, jm in JOINT_MAPS.items()
    )
    raise BvhError(
        f"{motion.path}: no joint-map preset matches this skeleton's arm joints: {looked}. "
        f"Pass joint_map= (a preset name or a dict with keys {', '.join(_ARM_KEYS)}). "
        f"The joints are: {', '.join(motion.joint_names)}"
    )


def _check_joints_present(motion: BvhMotion, jm: dict[str, str], keys: list[str]) -> None:
    """BvhError naming every joint of ``jm`` (for ``keys``) that the file lacks, and the file's joints."""
    missing = [f"{jm[k]} ({k})" for k in keys if jm[k] not in motion.joint_names]
    if missing:
        raise BvhError(
            f"{motion.path}: looked for the arm joint(s) {', '.join(missing)} and did not find them; "
            f"the joints are: {', '.join(motion.joint_names)}. Pass joint_map= with this file's joint names"
        )


def _resolve_joint_map(motion: BvhMotion, joint_map) -> tuple[dict[str, str], str | None]:
    """(joint map, preset name or None)."""
    if joint_map is None:
        key = detect_joint_map(motion)
        return JOINT_MAPS[key], key
    if isinstance(joint_map, str):
        if joint_map not in JOINT_MAPS:
            raise BvhError(f"{motion.path}: unknown joint_map preset {joint_map!r}; presets: {', '.join(JOINT_MAPS)}")
        return JOINT_MAPS[joint_map], joint_map
    if isinstance(joint_map, dict):
        key = next((k for k, v in JOINT_MAPS.items() if v == joint_map), None)
        return dict(joint_map), key
    raise BvhError(f"{motion.path}: joint_map must be None, a preset name or a dict, got {type(joint_map).__name__}")


def arm_segment_lengths(motion: BvhMotion, side: str = "right", joint_map: str | dict | None = None) -> tuple[float, float]:
    """The ``side`` upper arm and forearm lengths in file units: medians over at most
    :data:`_LENGTH_SAMPLE_FRAMES` evenly spaced frames (bones are rigid; this runs before
    :func:`arm_frames` does the full FK of every frame, and must not repeat it)."""
    jm, _ = _resolve_joint_map(motion, joint_map)
    keys = [f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"]
    missing = [k for k in keys if k not in jm]
    if missing:
        raise BvhError(f"{motion.path}: joint_map lacks the key(s) {', '.join(missing)}")
    _check_joints_present(motion, jm, keys)
    s, e, w = (motion.joint_index(jm[k]) for k in keys)
    if motion.n_frames == 0:
        return math.nan, math.nan
    step = max(1, -(-motion.n_frames // _LENGTH_SAMPLE_FRAMES))
    p = motion.with_values(motion.values[::step]).global_transforms([s, e, w])[:, :, :3, 3]
    upper = float(np.median(np.linalg.norm(p[:, 1] - p[:, 0], axis=-1)))
    fore = float(np.median(np.linalg.norm(p[:, 2] - p[:, 1], axis=-1)))
    return upper, fore


def detect_units(motion: BvhMotion, side: str = "right", joint_map: str | dict | None = None) -> tuple[str, float]:
    """``(name, metres per file unit)`` of the named unit (:data:`UNITS_TO_M`) in which the arm's
    segments are a human's (:data:`HUMAN_SEGMENT_RANGE_M`); BvhError, naming the lengths, where
    no unit does (give the units explicitly, e.g. a number of metres per unit)."""
    upper, fore = arm_segment_lengths(motion, side, joint_map)
    if not (math.isfinite(upper) and math.isfinite(fore)):
        return "cm", UNITS_TO_M["cm"]  # no frame to measure (Frames: 0): nothing is scaled anyway
    lo, hi = HUMAN_SEGMENT_RANGE_M
    fits = [(n, k) for n, k in UNITS_TO_M.items() if lo <= upper * k <= hi and lo <= fore * k <= hi]
    if not fits:
        raise BvhError(
            f"{motion.path}: cannot tell the file's units: the {side} upper arm is {upper:.4g} and the forearm "
            f"{fore:.4g} file units long, a human arm ({lo}-{hi} m) in none of {', '.join(UNITS_TO_M)}; give the "
            "units (--units cm|m|mm|inch or metres per file unit, e.g. --units 0.0564 for CMU's ASF-derived files)"
        )
    return min(fits, key=lambda f: abs(math.log(upper * f[1] / _TYPICAL_UPPER_ARM_M)))


def units_scale(units) -> float:
    """Metres per file unit of ``units`` (a name of :data:`UNITS_TO_M` or a positive number)."""
    if isinstance(units, str):
        if units not in UNITS_TO_M:
            raise ValueError(f"units must be one of {', '.join(UNITS_TO_M)} or a positive float, got {units!r}")
        return UNITS_TO_M[units]
    if isinstance(units, Real) and not isinstance(units, bool) and math.isfinite(float(units)) and float(units) > 0:
        return float(units)
    raise ValueError(
        f"units must be one of {', '.join(UNITS_TO_M)} or a positive float (metres per unit), got {units!r}"
    )


def file_to_robot_axes(up_axis: str = "y") -> np.ndarray:
    """(3, 3) rotation A with ``p_robot = A @ p_file`` for the fixed body frame (see the module docstring)."""
    if up_axis == "y":  # forward +Z, left +X, up +Y
        return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if up_axis == "z":  # forward -Y, left +X, up +Z
        return np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


_AXIS_NAMES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}


def _snap_axis(v: np.ndarray) -> np.ndarray:
    i = int(np.argmax(np.abs(v)))
    out = np.zeros(3)
    out[i] = math.copysign(1.0, v[i])
    return out


def hand_axes_local(motion: BvhMotion, wrist: int, up_axis: str = "y", hand_back_axis: str | None = None) -> np.ndarray:
    """(3, 3) columns: the hand frame's x, y, z in the wrist joint's local axes (see the module docstring)."""
    tiny = 1e-9 * max(1.0, float(np.abs(motion.offsets).max(initial=0.0)))
    kids = [motion.offsets[c] for c in motion.children(wrist)]
    if wrist in motion.end_sites:
        kids.append(motion.end_sites[wrist])
    kids = [k for k in kids if np.linalg.norm(k) > tiny]
    bone = np.mean(kids, axis=0) if kids else None
    if bone is None or np.linalg.norm(bone) <= tiny:
        bone = motion.offsets[wrist]
    if np.linalg.norm(bone) <= tiny:
        raise BvhError(
            f"{motion.path}: joint {motion.joint_names[wrist]!r} has no usable bone direction "
            "(no non-zero child, End Site or own OFFSET)"
        )
    x = _snap_axis(bone)
    if hand_back_axis is not None:
        if hand_back_axis.lower() not in _AXIS_NAMES:
            raise ValueError(f"hand_back_axis must be one of {', '.join(_AXIS_NAMES)}, got {hand_back_axis!r}")
        i, s = _AXIS_NAMES[hand_back_axis.lower()]
        z = np.zeros(3)
        z[i] = s
        if abs(z @ x) > 0.5:
            raise ValueError(f"hand_back_axis {hand_back_axis!r} is the hand bone's own axis")
    else:
        up = np.zeros(3)
        up["xyz".index(up_axis)] = 1.0
        z = up - (up @ x) * x
        if np.linalg.norm(z) < 0.5:  # the bone itself is vertical at rest: use the forward axis
            fwd = file_to_robot_axes(up_axis)[0]  # row 0: the file direction that is robot +x
            z = fwd - (fwd @ x) * x
        z = _snap_axis(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def arm_frames(
    motion: BvhMotion,
    side: str = "right",
    joint_map: str | dict | None = None,
    units: str | float = "auto",
    up_axis: str = "y",
    body_frame: str = "torso",
    dtype: torch.dtype = torch.float64,
    hand_back_axis: str | None = None,
) -> tuple[np.ndarray, HumanFrames]:
    """One arm of a BVH motion as solver input.

    Args:
        motion: from :func:`read_bvh`.
        side: 'right' or 'left' (the actor's side); the result has that ``side``.
        joint_map: a preset name of :data:`JOINT_MAPS`, a dict with the keys
            ``right_shoulder, right_elbow, right_wrist, left_shoulder, left_elbow,
            left_wrist`` (glenohumeral shoulder, elbow, wrist), or None to detect.
        units: file units: 'cm', 'm', 'mm', 'inch', metres per file unit, or 'auto'
            (:func:`detect_units`: from the arm's segment lengths, or a BvhError).
        up_axis: the file's up axis, 'y' or 'z'.
        body_frame: 'torso' (per-frame frame from both shoulders and up, origin at
            their mid-point) or 'fixed' (constant axis change, file origin).
        dtype: torch dtype of the HumanFrames tensors.
        hand_back_axis: optional wrist-local axis ('+x', '-y', ...) that points out
            of the back of the hand, overriding the preset's (:data:`HAND_BACK_AXES`)
            or the rest-pose rule.

    Returns:
        ``(t_s, frames)``: (T,) times in seconds and a (T,)-batch HumanFrames.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if body_frame not in ("torso", "fixed"):
        raise ValueError(f"body_frame must be 'torso' or 'fixed', got {body_frame!r}")
    A = file_to_robot_axes(up_axis)
    scale = detect_units(motion, side, joint_map)[1] if units == "auto" else units_scale(units)
    jm, preset = _resolve_joint_map(motion, joint_map)
    if hand_back_axis is None and preset is not None:
        hand_back_axis = HAND_BACK_AXES.get(preset, {}).get(side)
    need = [f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"]
    if body_frame == "torso":
        need += ["right_shoulder", "left_shoulder"]
    missing = [k for k in dict.fromkeys(need) if k not in jm]
    if missing:
        raise BvhError(f"{motion.path}: joint_map lacks the key(s) {', '.join(missing)}; it needs {', '.join(need)}")
    _check_joints_present(motion, jm, list(dict.fromkeys(need)))
    idx = {k: motion.joint_index(jm[k]) for k in dict.fromkeys(need)}

    order = list(dict.fromkeys(idx.values()))
    G = motion.global_transforms(order)  # the arm's joints (and their ancestors) only
    col = {k: order.index(j) for k, j in idx.items()}
    pos = lambda k: scale * (G[:, col[k], :3, 3] @ A.T)  # noqa: E731  (T, 3) robot axes, metres
    s, e, h = pos(f"{side}_shoulder"), pos(f"{side}_elbow"), pos(f"{side}_wrist")
    C = hand_axes_local(motion, idx[f"{side}_wrist"], up_axis, hand_back_axis)
    H = A @ G[:, col[f"{side}_wrist"], :3, :3] @ C  # (T, 3, 3) hand frame in robot axes

    if body_frame == "torso":
        rs, ls = pos("right_shoulder"), pos("left_shoulder")
        z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), rs.shape)
        y = ls - rs
        y = y - (y @ np.array([0.0, 0.0, 1.0]))[:, None] * z
        n = np.linalg.norm(y, axis=-1)
        if (n < 1e-9).any():
            k = int(np.flatnonzero(n < 1e-9)[0])
            raise BvhError(
                f"{motion.path}: frame {k}: the shoulders are vertically aligned, so there is no torso frame; "
                "use body_frame='fixed'"
            )
        y = y / n[:, None]
        x = np.cross(y, z)
        B = np.stack([x, y, z], axis=-1)  # (T, 3, 3) columns: torso axes in robot-fixed axes
        o = 0.5 * (rs + ls)
        to_body = lambda p: np.einsum("tji,tj->ti", B, p - o)  # noqa: E731  B^T (p - o)
        s, e, h = to_body(s), to_body(e), to_body(h)
        H = np.swapaxes(B, -1, -2) @ H

    q = matrix_to_quat_xyzw_np(H)
    if len(q) > 1:
        flips = np.einsum("ti,ti->t", q[1:], q[:-1]) < 0
        sign = np.concatenate([[1.0], np.cumprod(np.where(flips, -1.0, 1.0))])
        q = q * sign[:, None]
    frames = HumanFrames.from_arrays(s, e, h, q, side=side, dtype=dtype)
    return motion.times_s(), frames
