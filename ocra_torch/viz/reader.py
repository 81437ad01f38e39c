"""Read an ocra-torch recording back (rerun's own .rrd reader): frames, human chain, joints, scalars.

Used by tests and tools to check what a recording holds. Everything comes out aligned to
the recording's frames (the ``frame`` timeline), NaN where a frame has no value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import layout
from ._rerun import rr  # noqa: F401  (the import error names the viz extra)


@dataclass(frozen=True)
class JointTrack:
    """Per-frame Transform3D of one joint: T_parent_child as translation (T, 3) m and quaternion (T, 4) xyzw."""

    parent_frame: str
    child_frame: str
    translation_m: np.ndarray
    quat_xyzw: np.ndarray

    def matrices(self) -> np.ndarray:
        """(T, 4, 4) T_parent_child, NaN on frames without a transform."""
        return pose_matrices(self.translation_m, self.quat_xyzw)


@dataclass(frozen=True)
class StaticTransform:
    """A static Transform3D (URDF origins of joints, the root placement)."""

    parent_frame: str
    child_frame: str
    translation_m: np.ndarray  # (3,)
    quat_xyzw: np.ndarray  # (4,)

    def matrix(self) -> np.ndarray:
        return pose_matrices(self.translation_m[None], self.quat_xyzw[None])[0]


@dataclass(frozen=True)
class RecordingContents:
    """What a recording holds, per frame (index ``k`` = position in ``frame``)."""

    frame: np.ndarray  # (T,) frame indices present, sorted
    t_s: np.ndarray  # (T,) s
    human_points_m: np.ndarray  # (T, 3, 3) shoulder, elbow, hand; NaN where absent / cleared
    joint_tracks: dict[str, dict[str, JointTrack]]  # instance -> joint name -> track
    static_transforms: dict[str, StaticTransform]  # child frame -> transform
    ee_positions_m: dict[str, np.ndarray]  # instance -> (T, 3), NaN where cleared
    ee_colors: dict[str, np.ndarray]  # instance -> (T, 4) uint8, 0 where cleared
    scalars: dict[str, np.ndarray]  # series name -> (T,), NaN where absent
    components: dict[str, set[str]] = field(default_factory=dict)  # entity path -> component names (static + temporal)

    def index_of(self, frames: np.ndarray) -> np.ndarray:
        """Positions of the given frame indices in this recording (a KeyError-like ValueError if missing)."""
        pos = np.searchsorted(self.frame, frames)
        if np.any(pos >= len(self.frame)) or np.any(self.frame[np.minimum(pos, len(self.frame) - 1)] != frames):
            raise ValueError("some of the requested frames are not in the recording")
        return pos


def pose_matrices(translation: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) from translation (N, 3) and quaternion (N, 4) xyzw (normalised here)."""
    t = np.asarray(translation, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    T = np.zeros(t.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


# ---------------------------------------------------------------------------- arrow helpers
def _rows(col, width: int) -> tuple[np.ndarray, np.ndarray]:
    """A list<...> component column -> (per-row instance counts, -1 for null rows; values (sum, width))."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    counts = pc.list_value_length(col).fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)
    flat = col.flatten()
    if pa.types.is_fixed_size_list(flat.type):
        flat = flat.flatten()
    values = np.asarray(flat.to_numpy(zero_copy_only=False))
    return counts, values.reshape(-1, width) if width > 1 else values


def _strings(col) -> list[str | None]:
    return [r[0] if r else None for r in col.to_pylist()]


def _unescape(part: str) -> str:
    return re.sub(r"\\(.)", r"\1", part)


@dataclass
class _Collected:
    frames: list[np.ndarray] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)
    columns: dict[tuple[str, str], list[tuple[np.ndarray, object]]] = field(default_factory=dict)
    static: dict[tuple[str, str], list[object]] = field(default_factory=dict)
    components: dict[str, set[str]] = field(default_factory=dict)


def _collect(path: Path) -> _Collected:
    from rerun.chunk import RrdReader

    out = _Collected()
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        entity = chunk.entity_path
        comps = [n for n in rb.schema.names if ":" in n]
        out.components.setdefault(entity, set()).update(comps)
        if chunk.is_static:
            for c in comps:
                out.static.setdefault((entity, c), []).append(rb.column(c))
            continue
        if layout.TIMELINE_FRAME not in rb.schema.names:
            continue
        frames = np.asarray(rb.column(layout.TIMELINE_FRAME).to_numpy(zero_copy_only=False), dtype=np.int64)
        out.frames.append(frames)
        if layout.TIMELINE_TIME in rb.schema.names:
            ns = rb.column(layout.TIMELINE_TIME).cast("int64").to_numpy(zero_copy_only=False)
            out.times.append(np.stack([frames, np.asarray(ns, dtype=np.int64)]))
        for c in comps:
            out.columns.setdefault((entity, c), []).append((frames, rb.column(c)))
    return out


def _aligned(col_parts, frame_pos: dict, n: int, width: int, per_frame: int) -> np.ndarray:
    """Values of one component on the recording's frames: (n, per_frame, width), NaN where absent."""
    out = np.full((n, per_frame, width), np.nan)
    for frames, col in col_parts:
        counts, values = _rows(col, width)
        values = np.asarray(values, dtype=np.float64).reshape(-1, width)
        offsets = np.concatenate([[0], np.cumsum(np.maximum(counts, 0))])
        for r, f in enumerate(frames):
            if counts[r] == per_frame:
                out[frame_pos[int(f)]] = values[offsets[r] : offsets[r + 1]]
            elif counts[r] > 0:
                raise ValueError(f"frame {f}: {counts[r]} instances where {per_frame} were expected")
    return out


def read_rrd(path: str | Path) -> RecordingContents:
    """Read a recording written by :func:`write_rrd` or :class:`LiveLogger` (its first recording store)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    c = _collect(path)
    frame = np.unique(np.concatenate(c.frames)) if c.frames else np.zeros(0, np.int64)
    n = len(frame)
    pos = {int(f): i for i, f in enumerate(frame)}
    t_s = np.full(n, np.nan)
    for ft in c.times:
        t_s[[pos[int(f)] for f in ft[0]]] = ft[1] * 1e-9

    def col(entity: str, comp: str):
        return c.columns.get(("/" + entity.strip("/"), comp), [])

    human = _aligned(col(layout.HUMAN_POINTS, "Points3D:positions"), pos, n, 3, 3)

    tracks: dict[str, dict[str, JointTrack]] = {}
    ee_pos, ee_col = {}, {}
    for inst in layout.ROBOT_INSTANCES:
        prefix = f"/{layout.robot_root(inst)}/joints/"
        for (entity, comp), parts in c.columns.items():
            if not entity.startswith(prefix) or comp != "Transform3D:translation":
                continue
            name = _unescape(entity[len(prefix) :])
            parent = _strings(c.columns[(entity, "Transform3D:parent_frame")][0][1])[0]
            child = _strings(c.columns[(entity, "Transform3D:child_frame")][0][1])[0]
            tr = _aligned(parts, pos, n, 3, 1)[:, 0]
            quat = _aligned(c.columns[(entity, "Transform3D:quaternion")], pos, n, 4, 1)[:, 0]
            tracks.setdefault(inst, {})[name] = JointTrack(parent, child, tr, quat)
        ee = col(layout.robot_ee(inst), "Points3D:positions")
        if ee:
            ee_pos[inst] = _aligned(ee, pos, n, 3, 1)[:, 0]
            rgba = _aligned(col(layout.robot_ee(inst), "Points3D:colors"), pos, n, 1, 1)[:, 0, 0]
            u = np.where(np.isfinite(rgba), rgba, 0).astype(np.uint32)
            ee_col[inst] = np.stack([(u >> 24) & 255, (u >> 16) & 255, (u >> 8) & 255, u & 255], -1).astype(np.uint8)

    statics: dict[str, StaticTransform] = {}
    for (entity, comp), cols in c.static.items():
        if comp != "Transform3D:child_frame":
            continue
        for k, child_col in enumerate(cols):
            parents = _strings(c.static[(entity, "Transform3D:parent_frame")][k])
            _, tr = _rows(c.static[(entity, "Transform3D:translation")][k], 3)
            _, qt = _rows(c.static[(entity, "Transform3D:quaternion")][k], 4)
            for r, child in enumerate(_strings(child_col)):
                statics[child] = StaticTransform(parents[r], child, np.asarray(tr[r], float), np.asarray(qt[r], float))

    scalars = {}
    for (entity, comp), parts in c.columns.items():
        key = layout.scalar_key(entity)
        if key is not None and comp == "Scalars:scalars":
            scalars[key] = _aligned(parts, pos, n, 1, 1)[:, 0, 0]

    return RecordingContents(frame, t_s, human, tracks, statics, ee_pos, ee_col, scalars, c.components)
