"""Per-frame recording content, computed for N frames at once (N = 1 for the live logger).

Each function returns :class:`Series`: one entity, one archetype, field arrays for the
frames it covers and, for archetypes with several instances per frame, how many rows each
frame has. ``emit_columns`` (whole trajectories) and ``emit_rows`` (live, one frame) in
``recording.py`` send the same Series, so both front ends log exactly the same thing.

Frames without data (NaN joints, an invalid human frame, a NaN scalar) are skipped for
transforms and scalars and written as empty rows (cleared) for the human chain and EE
marker, so nothing NaN is ever logged.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..model.robot import RobotModel
from ..model.urdf import ACTUATED_TYPES, PathJoint
from . import layout


@dataclass(frozen=True)
class Series:
    """Rows for one entity: ``fields`` are archetype field arrays, first axis the rows.

    ``frames`` (n,) are the frame indices (into the caller's t_s) that get a row;
    ``lengths`` (n,) is the number of instances per frame for partitioned archetypes
    (Points3D, Arrows3D, ...), or None when each frame is one row (Transform3D, Scalars).
    """

    entity: str
    archetype: str  # attribute name on the rerun module: "Points3D", "Transform3D", ...
    frames: np.ndarray
    fields: dict[str, object]
    lengths: np.ndarray | None = None


# ---------------------------------------------------------------------------- robot
def check_q(model: RobotModel, q_rad: np.ndarray, what: str = "q_rad") -> np.ndarray:
    """``q_rad`` as a float64 (N, dof) array; a wrong width names the expected joints."""
    q = np.asarray(q_rad, dtype=np.float64)
    if q.ndim == 1:
        q = q[None]
    if q.ndim != 2 or q.shape[1] != model.dof:
        raise ValueError(
            f"{what} must be (frames, {model.dof}) for {model.name!r}, one column per joint "
            f"{list(model.joint_names)}; got shape {tuple(np.shape(q_rad))}"
        )
    return q


def actuated_path_joints(model: RobotModel) -> list[PathJoint]:
    """The moving joints on the root -> EE path (optimised, mimic and held ones), in path order."""
    return [j for j in model.path.joints if j.type in ACTUATED_TYPES]


def path_joint_values(model: RobotModel, q_rad: np.ndarray) -> np.ndarray:
    """(N, n_actuated_path) values of every moving path joint: q maps through mimic / held joints."""
    # The model's own map, so the recording can never disagree with the FK about mimic or held joints.
    return model.path_joint_values_np(q_rad)


def _axis_quat_xyzw(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    half = 0.5 * angle_rad[:, None]
    return np.concatenate([np.sin(half) * axis[None, :], np.cos(half)], axis=1)


def _quat_mul_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b for (N, 4) or (4,) xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(np.broadcast_to(a, np.broadcast_shapes(a.shape, b.shape)), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.broadcast_to(b, np.broadcast_shapes(a.shape, b.shape)), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


_ORIGIN_QUATS: "weakref.WeakKeyDictionary[RobotModel, tuple[np.ndarray, ...]]" = weakref.WeakKeyDictionary()


def origin_quats(model: RobotModel) -> tuple[np.ndarray, ...]:
    """xyzw quaternion of each moving path joint's URDF origin rotation (cached per model)."""
    cached = _ORIGIN_QUATS.get(model)
    if cached is None:
        from .robot_assets import _matrix_to_quat_xyzw

        cached = tuple(_matrix_to_quat_xyzw(j.T_parent_joint[:3, :3]) for j in actuated_path_joints(model))
        _ORIGIN_QUATS[model] = cached
    return cached


def joint_transform(joint: PathJoint, value: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T_parent_child of a joint at ``value`` (N,): translation (N, 3) m and quaternion (N, 4) xyzw.

    T_parent_child = origin @ motion(value), the URDF convention (motion about / along ``axis``
    given in the joint frame); ``q0`` is the origin rotation as an xyzw quaternion.
    """
    T0 = joint.T_parent_joint
    n = value.shape[0]
    if joint.type == "prismatic":
        translation = T0[:3, 3][None, :] + (value[:, None] * joint.axis[None, :]) @ T0[:3, :3].T
        quat = np.broadcast_to(q0, (n, 4)).copy()
    else:
        translation = np.broadcast_to(T0[:3, 3], (n, 3)).copy()
        quat = _quat_mul_xyzw(q0, _axis_quat_xyzw(joint.axis, value))
    return translation, quat


def valid_q_rows(q: np.ndarray) -> np.ndarray:
    """(N,) bool: rows with every joint finite."""
    return np.isfinite(q).all(axis=1)


def robot_series(
    model: RobotModel,
    instance: str,
    frames: np.ndarray,
    q_rad: np.ndarray,
    loss: np.ndarray | None,
    cfg: layout.VizConfig,
) -> list[Series]:
    """Per-joint transforms of one robot instance and its EE marker, for the frames given."""
    ok = valid_q_rows(q_rad)
    q_ok, f_ok = q_rad[ok], frames[ok]
    out: list[Series] = []
    if ok.any():
        values = path_joint_values(model, q_ok)
        for k, (joint, q0) in enumerate(zip(actuated_path_joints(model), origin_quats(model))):
            translation, quat = joint_transform(joint, values[:, k], q0)
            prefix = layout.frame_prefix(instance)
            out.append(
                Series(
                    layout.joint_entity(instance, joint.name),
                    "Transform3D",
                    f_ok,
                    {
                        "translation": translation,
                        "quaternion": quat,
                        "parent_frame": [prefix + joint.parent] * len(f_ok),
                        "child_frame": [prefix + joint.child] * len(f_ok),
                    },
                )
            )
    p_ee = np.full((len(frames), 3), np.nan)
    if ok.any():
        m = model.to(torch.float64, "cpu")
        with torch.no_grad():
            p_ee[ok] = m.fk(torch.as_tensor(q_ok)).p_root_ee.numpy()
    colors = ee_colors(loss if loss is not None else np.full(len(frames), np.nan), cfg)
    out.append(
        Series(
            layout.robot_ee(instance),
            "Points3D",
            frames,
            {"positions": p_ee[ok], "colors": colors[ok], "radii": np.full(int(ok.sum()), cfg.ee_radius_m)},
            lengths=ok.astype(np.int64),
        )
    )
    return out


def ee_colors(loss: np.ndarray, cfg: layout.VizConfig) -> np.ndarray:
    """(N, 4) uint8 RGBA per frame: good / ok / bad by the loss thresholds, grey where no loss."""
    loss = np.asarray(loss, dtype=np.float64)
    out = np.empty((len(loss), 4), dtype=np.uint8)
    out[:] = cfg.no_loss
    finite = np.isfinite(loss)
    out[finite & (loss < cfg.loss_good_below)] = cfg.good
    out[finite & (loss >= cfg.loss_good_below) & (loss < cfg.loss_ok_below)] = cfg.ok
    out[finite & (loss >= cfg.loss_ok_below)] = cfg.bad
    return out


# ---------------------------------------------------------------------------- human
def human_arrays(human: HumanFrames, n_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3, 3) shoulder/elbow/hand points m, (N, 3, 3) hand rotation matrices, (N,) valid."""
    if tuple(human.batch_shape) != (n_frames,):
        raise ValueError(
            f"human must be a HumanFrames of batch shape ({n_frames},), one frame per t_s entry, "
            f"in the robot root frame (normalise it first); got batch shape {tuple(human.batch_shape)}"
        )
    from scipy.spatial.transform import Rotation

    p = torch.stack([human.p_shoulder_m, human.p_elbow_m, human.p_hand_m], dim=-2).detach().cpu().double().numpy()
    quat = human.quat_hand_xyzw.detach().cpu().double().numpy()
    valid = human.valid_mask().cpu().numpy()
    R = np.tile(np.eye(3), (n_frames, 1, 1))
    if valid.any():
        R[valid] = Rotation.from_quat(quat[valid]).as_matrix()
    return p, R, valid


def human_series(frames: np.ndarray, human: HumanFrames, cfg: layout.VizConfig) -> list[Series]:
    """Human chain points, line strip and hand axes for the frames given (invalid frames cleared)."""
    p, R, valid = human_arrays(human, len(frames))
    n_ok = int(valid.sum())
    p_ok = p[valid]  # (n_ok, 3, 3)
    hand = p_ok[:, 2]  # (n_ok, 3)
    axes = np.swapaxes(R[valid], 1, 2) * cfg.hand_axis_length_m  # rows: x, y, z axes of the hand
    axis_colors = np.tile(np.array([[230, 40, 40, 255], [40, 200, 40, 255], [40, 80, 230, 255]], np.uint8), (n_ok, 1))
    lengths3 = valid.astype(np.int64) * 3
    return [
        Series(
            layout.HUMAN_POINTS,
            "Points3D",
            frames,
            {
                "positions": p_ok.reshape(-1, 3),
                "colors": np.tile(np.array(cfg.human_color, np.uint8), (3 * n_ok, 1)),
                "radii": np.full(3 * n_ok, cfg.human_point_radius_m),
            },
            lengths=lengths3,
        ),
        Series(
            layout.HUMAN_CHAIN,
            "LineStrips3D",
            frames,
            {
                "strips": p_ok,
                "colors": np.tile(np.array(cfg.human_color, np.uint8), (n_ok, 1)),
                "radii": np.full(n_ok, cfg.human_line_radius_m),
            },
            lengths=valid.astype(np.int64),
        ),
        Series(
            layout.HUMAN_HAND_AXES,
            "Arrows3D",
            frames,
            {
                "origins": np.repeat(hand, 3, axis=0),
                "vectors": axes.reshape(-1, 3),
                "colors": axis_colors,
                "radii": np.full(3 * n_ok, cfg.hand_axis_radius_m),
            },
            lengths=lengths3,
        ),
    ]


# ---------------------------------------------------------------------------- scalars
def scalar_series(frames: np.ndarray, scalars: Mapping[str, np.ndarray]) -> list[Series]:
    """One Scalars series per key; non-finite values are skipped (not logged)."""
    out = []
    for key, values in scalars.items():
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape[0] != len(frames):
            raise ValueError(f"scalar {key!r} has {v.shape[0]} values for {len(frames)} frames")
        ok = np.isfinite(v)
        if ok.any():
            out.append(Series(layout.scalar_entity(key), "Scalars", frames[ok], {"scalars": v[ok]}))
    return out


def merge_scalars(*sources: Mapping[str, np.ndarray] | None) -> dict[str, np.ndarray]:
    """One dict of scalar series; a key given twice is an error (it would be two series on one entity)."""
    out: dict[str, np.ndarray] = {}
    for src in sources:
        for key, values in (src or {}).items():
            if key in out:
                raise ValueError(f"scalar {key!r} is given twice (in terms and extra_scalars); give it once")
            if "/" in key or not key:
                raise ValueError(f"scalar name {key!r} must be a non-empty name without '/'")
            out[key] = values
    return out
