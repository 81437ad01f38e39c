"""A serial robot arm built from a URDF: optimisation joints, limits, chain points, batched FK.

Forward kinematics is the batched chain product of ``ocra_torch.model.kinematics``, built from the
exact float64 URDF values (``ocra_torch.model.urdf``), so float64 FK agrees with an exact
computation to ~1e-15 m, and float32 is the same chain in float32 arithmetic.
Fixed joints whose links are not needed are folded into the next frame, so the FK
walks only the frames that matter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

from .kinematics import ChainSpec, TorchChain
from .rotations import rpy_to_matrix, tool_rotation
from .urdf import ACTUATED_TYPES, ArmPath, arm_path


@dataclass(frozen=True)
class FKResult:
    """Batched FK output. ``p_root_chain`` ``(*b, m, 3)`` m; ``R_root_ee`` ``(*b, 3, 3)``."""

    p_root_chain: torch.Tensor
    R_root_ee: torch.Tensor
    p_root_ee: torch.Tensor


@dataclass(frozen=True)
class WorkspaceMap:
    """Where the human arm lands about the robot's shoulder (docs/robots.md, workspace mapping).

    The human arm, taken about its own shoulder in the torso frame (x forward, y left, z up), is
    turned by ``rpy_deg`` about the robot's shoulder point, scaled by ``scale`` (``uniform`` and
    ``metric`` normalisation; in ``direction`` mode the lengths are the robot's, so only 1 is
    accepted there), and its elbow and hand are moved by ``offset_m`` (root frame; the shoulder
    target stays on the robot's shoulder point). The hand orientation turns with the arm.
    ``rpy_deg`` is the URDF convention (fixed axes X, Y, Z: ``Rz(yaw) Ry(pitch) Rx(roll)``): a
    negative pitch raises the arm forward, ``(0, -45, 0)`` puts a hanging arm forward-down at
    45 degrees. ``WorkspaceMap()`` is the identity: the reference's normalisation.
    """

    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "rpy_deg", _three_numbers(self.rpy_deg, "rpy_deg", "degrees (roll, pitch, yaw)"))
        object.__setattr__(self, "offset_m", _three_numbers(self.offset_m, "offset_m", "metres (x, y, z)"))
        if not _is_finite_number(self.scale) or not float(self.scale) > 0:
            raise ValueError(f"workspace scale must be a finite number > 0, got {self.scale!r}")
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def is_identity(self) -> bool:
        return self.rpy_deg == (0.0, 0.0, 0.0) and self.offset_m == (0.0, 0.0, 0.0) and self.scale == 1.0

    def rotation(self) -> torch.Tensor:
        """``R_root_human`` (3, 3) float64 of ``rpy_deg``."""
        return rpy_to_matrix(torch.tensor([math.radians(a) for a in self.rpy_deg], dtype=torch.float64))

    def describe(self) -> str:
        """One line for logs and summaries."""
        if self.is_identity:
            return "identity"
        (r, p, y), (ox, oy, oz) = self.rpy_deg, self.offset_m
        parts = [f"rpy {r:g},{p:g},{y:g} deg"] if self.rpy_deg != (0.0, 0.0, 0.0) else []
        parts += [f"offset {ox:g},{oy:g},{oz:g} m"] if self.offset_m != (0.0, 0.0, 0.0) else []
        parts += [f"scale {self.scale:g}"] if self.scale != 1.0 else []
        return ", ".join(parts)


# Defaults of MotionLimits for a joint whose robot YAML gives no value (a bare --urdf arm): full
# URDF speed reached in 0.25 s, full acceleration in 0.1 s (docs/robots.md, "Motion limits").
ACCELERATION_PER_VELOCITY = 4.0  # 1/s
JERK_PER_ACCELERATION = 10.0  # 1/s


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint acceleration (rad/s^2 or m/s^2) and jerk (rad/s^3 or m/s^3) limits of the commanded
    motion, beside the URDF's velocity limits (robot YAML ``motion_limits:``, docs/robots.md).

    Each is ``None`` (the default rule: ``ACCELERATION_PER_VELOCITY`` x the joint's URDF velocity,
    ``JERK_PER_ACCELERATION`` x its acceleration), one number for every joint, a list in joint order,
    or a mapping joint name -> number (joints not named take the default rule).
    """

    acceleration: float | Sequence[float] | Mapping[str, float] | None = None
    jerk: float | Sequence[float] | Mapping[str, float] | None = None

    def resolve(self, joint_names: Sequence[str], velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(acceleration (dof,), jerk (dof,))`` for joints ``joint_names`` with URDF velocities
        ``velocity``. A joint whose URDF gives no velocity limit (inf) has no default acceleration
        or jerk limit either (inf), unless given here."""
        a = _per_joint(self.acceleration, joint_names, ACCELERATION_PER_VELOCITY * np.asarray(velocity, float), "acceleration")
        j = _per_joint(self.jerk, joint_names, JERK_PER_ACCELERATION * a, "jerk")
        return a, j


def _per_joint(value, joint_names: Sequence[str], default: np.ndarray, what: str) -> np.ndarray:
    n = len(joint_names)
    if value is None:
        return default.copy()  # the rule: inf where the URDF has no velocity limit
    elif isinstance(value, Mapping):
        unknown = sorted(set(value) - set(joint_names))
        if unknown:
            raise ValueError(f"motion_limits {what}: {unknown} are not optimised joints; joints: {list(joint_names)}")
        given = np.array([jn in value for jn in joint_names])
        out = np.array([float(value[jn]) if jn in value else default[i] for i, jn in enumerate(joint_names)])
        if not np.all(np.isfinite(out[given]) & (out[given] > 0)):
            raise ValueError(f"motion_limits {what} must be finite and > 0 for every joint named, got {dict(value)}")
        return out
    elif _is_finite_number(value):
        out = np.full(n, float(value))
    else:
        out = np.asarray(value, dtype=float).reshape(-1)
        if out.shape != (n,):
            raise ValueError(
                f"motion_limits {what}: {len(out)} values for {n} joints {list(joint_names)}; give one number, "
                "one per joint in this order, or a mapping joint name -> value"
            )
    if not np.all(np.isfinite(out) & (out > 0)):
        raise ValueError(f"motion_limits {what} must be finite and > 0 for every joint, got {out.tolist()}")
    return out


@dataclass(frozen=True)
class ArmProportions:
    """The robot arm's shoulder point (root frame, m) and segment lengths (m) at its home pose,
    and the robot's default workspace map (what ``normalize_to_robot`` applies unless told otherwise)."""

    p_root_shoulder: torch.Tensor  # (3,)
    upper_arm_m: float
    forearm_m: float
    reach_m: float  # largest shoulder point -> EE distance found over the joint range
    workspace: WorkspaceMap = field(default_factory=WorkspaceMap)

    @property
    def arm_m(self) -> float:
        """Upper arm + forearm (m): the arm's length along its segments."""
        return self.upper_arm_m + self.forearm_m


@dataclass(frozen=True)
class _FrameSpec:
    name: str  # link name
    T_parent_frame: np.ndarray  # (4, 4) float64
    joint_name: str | None  # None for fixed frames
    joint_type: str  # 'fixed' | 'revolute' | 'prismatic' (pk's names)
    axis: np.ndarray


class RobotModel:
    """An arm: joints on the root -> EE path, their limits, chain points and batched FK.

    ``q`` always means the optimisation joints, in ``joint_names`` order, shape ``(*b, dof)``.
    Joints on the path that are not optimised (``fixed_joints``) are held at their value;
    mimic joints follow their source joint.
    """

    def __init__(
        self,
        urdf: str | Path,
        ee_link: str,
        *,
        root_link: str | None = None,
        chain_links: Sequence[str] | None = None,
        shoulder_link: str | None = None,
        elbow_link: str | None = None,
        fixed_joints: Mapping[str, float] | None = None,
        tool_axes: tuple[str, str] = ("+x", "+y"),
        workspace: WorkspaceMap | None = None,
        motion_limits: MotionLimits | None = None,
        name: str | None = None,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ) -> None:
        path = arm_path(urdf, ee_link, root_link)
        self.path: ArmPath = path
        self.name = name or path.robot_name
        self.urdf_source = path.source
        self.root_link = path.root_link
        self.ee_link = ee_link
        self.dtype = dtype
        self.device = torch.device(device)
        fixed_joints = dict(fixed_joints or {})

        by_name = {j.name: j for j in path.joints}
        for jn, value in fixed_joints.items():
            j = by_name.get(jn)
            if j is None or j.type not in ACTUATED_TYPES:
                movable = [n for n, pj in by_name.items() if pj.type in ACTUATED_TYPES]
                raise ValueError(
                    f"fixed_joints: {jn!r} is not on the path {path.root_link!r} -> {ee_link!r} as a movable joint; "
                    f"movable joints on the path: {movable}"
                )
            if not _is_finite_number(value):
                raise ValueError(f"fixed_joints: {jn!r} = {value!r} is not a finite number (rad or m)")
            if not (j.lower <= float(value) <= j.upper):
                raise ValueError(f"fixed_joints: {jn!r} = {value} is outside its limits [{j.lower}, {j.upper}]")

        # Optimisation variables: actuated, not mimic, not held.
        opt = [j for j in path.joints if j.type in ACTUATED_TYPES and j.mimic is None and j.name not in fixed_joints]
        if not opt:
            raise ValueError(f"no joint left to optimise on the path to {ee_link!r} (all are fixed or mimic)")
        self.joint_names: tuple[str, ...] = tuple(j.name for j in opt)
        self.dof = len(opt)
        self.joint_types: tuple[str, ...] = tuple(j.type for j in opt)
        lower = np.array([j.lower for j in opt])
        upper = np.array([j.upper for j in opt])
        self.lower_np, self.upper_np = lower, upper
        self.velocity_np = np.array([j.velocity for j in opt])
        # acceleration and jerk limits of the commanded motion (robot YAML motion_limits:)
        self.motion_limits = motion_limits if motion_limits is not None else MotionLimits()
        self.acceleration_np, self.jerk_np = self.motion_limits.resolve(self.joint_names, self.velocity_np)
        self.fixed_joints = fixed_joints

        # Map q_opt -> the values of every actuated path joint (pk's variables): A q + b.
        actuated = [j for j in path.joints if j.type in ACTUATED_TYPES]
        A = np.zeros((len(actuated), self.dof))
        b = np.zeros(len(actuated))
        col = {n: i for i, n in enumerate(self.joint_names)}
        for r, j in enumerate(actuated):
            if j.name in fixed_joints:
                b[r] = float(fixed_joints[j.name])
            elif j.mimic is not None:
                src, mult, off = j.mimic
                if src in col:
                    A[r, col[src]] = mult
                    b[r] = off
                elif src in fixed_joints:
                    b[r] = mult * float(fixed_joints[src]) + off
                else:
                    raise ValueError(
                        f"mimic joint {j.name!r} follows {src!r}, which is not an optimised joint on the "
                        f"path to {ee_link!r}; hold it with fixed_joints={{'{j.name}': value}}"
                    )
            else:
                A[r, col[j.name]] = 1.0
        self._A_np, self._b_np = A, b

        self.path_links = tuple(path.links)
        self.shoulder_link = shoulder_link or self._auto_shoulder()
        self.elbow_link = elbow_link or self._auto_elbow()
        self._check_links("landmark", (self.shoulder_link, self.elbow_link))
        # Default chain: the three landmarks, the robot's counterpart of the human's shoulder,
        # elbow and hand; a reachable human arm is then matched exactly (loss 0).
        chain_links = tuple(chain_links) if chain_links is not None else (self.shoulder_link, self.elbow_link, ee_link)
        self._check_links("chain point", chain_links)
        if len(chain_links) < 2:
            raise ValueError("the robot chain needs at least 2 chain links (a polyline of one segment)")
        self.chain_links = chain_links
        # the tool frame (approach, grasp axes of the EE link): what the loss compares with the hand frame
        self.tool_axes = (str(tool_axes[0]), str(tool_axes[1]))
        self._R_ee_tool = tool_rotation(*self.tool_axes)
        # the default workspace map of the human arm about the shoulder (ArmProportions.workspace)
        if workspace is not None and not isinstance(workspace, WorkspaceMap):
            raise TypeError(f"workspace must be a WorkspaceMap or None, got {type(workspace).__name__}")
        self.workspace = workspace if workspace is not None else WorkspaceMap()

        self._frames = self._frame_specs(set(chain_links) | {self.shoulder_link, self.elbow_link, ee_link})
        self._build_tensors()

    # ------------------------------------------------------------------ construction
    def _check_links(self, role: str, names: Sequence[str]) -> None:
        for n in names:
            if n not in self.path_links:
                what = "is not on" if n in self.path.all_links else "does not exist in the URDF, so it is not on"
                raise ValueError(
                    f"{role} link {n!r} {what} the path {self.root_link!r} -> {self.ee_link!r} "
                    f"of {self.urdf_source}; links on the path are: {', '.join(self.path_links)}"
                )

    def _frame_specs(self, needed: set[str]) -> list[_FrameSpec]:
        frames = [_FrameSpec(self.root_link, np.eye(4), None, "fixed", np.array([0.0, 0.0, 1.0]))]
        pending = np.eye(4)
        for j in self.path.joints:
            T = pending @ j.T_parent_joint
            if j.type in ACTUATED_TYPES:
                jt = "prismatic" if j.type == "prismatic" else "revolute"
                frames.append(_FrameSpec(j.child, T, j.name, jt, j.axis))
                pending = np.eye(4)
            elif j.child in needed:
                frames.append(_FrameSpec(j.child, T, None, "fixed", np.array([0.0, 0.0, 1.0])))
                pending = np.eye(4)
            else:
                pending = T
        return frames

    def _build_tensors(self) -> None:
        if "_spec" not in self.__dict__:  # dtype-free constants, shared by .to() copies
            self._spec = ChainSpec.from_frames(
                [f.name for f in self._frames],
                [f.joint_type for f in self._frames],
                [f.T_parent_frame for f in self._frames],
                [f.axis for f in self._frames],
                self._A_np,
                self._b_np,
                self._R_ee_tool,
            )
        self._kin = TorchChain(self._spec, self.dtype, self.device)
        idx = {name: k for k, name in enumerate(self._spec.names)}
        self._frame_idx = idx
        self._chain_frames = tuple(idx[n] for n in self.chain_links)
        self._ee_idx = idx[self.ee_link]
        kw = dict(dtype=self.dtype, device=self.device)
        self.lower = torch.tensor(self.lower_np, **kw)
        self.upper = torch.tensor(self.upper_np, **kw)
        self.velocity_limit = torch.tensor(self.velocity_np, **kw)

    def _auto_shoulder(self) -> str:
        # The human shoulder corresponds to the pivot of the second actuated joint.
        act = [j for j in self.path.joints if j.type in ACTUATED_TYPES]
        return (act[1] if len(act) > 1 else act[0]).child

    def _home_axes_origins(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per path link: (world axis of its parent joint, world origin) at the home pose."""
        actuated = [j.name for j in self.path.joints if j.type in ACTUATED_TYPES]
        values = dict(zip(actuated, self._A_np @ self.home_q_np() + self._b_np))  # mimic and held joints too
        T = np.eye(4)
        out = {self.root_link: (np.array([0.0, 0.0, 1.0]), np.zeros(3))}
        for j in self.path.joints:
            T = T @ j.T_parent_joint
            axis_world = T[:3, :3] @ j.axis
            if j.type in ACTUATED_TYPES:
                T = T @ _joint_motion(j.type, j.axis, values[j.name])
            out[j.child] = (axis_world, T[:3, 3].copy())
        return out

    def _auto_elbow(self) -> str:
        # The elbow: the first actuated joint after the shoulder whose axis (at home) is
        # parallel to the shoulder joint's axis; else the middle actuated joint.
        act = [j for j in self.path.joints if j.type in ACTUATED_TYPES]
        home = self._home_axes_origins()
        names = [j.child for j in act]
        s = names.index(self.shoulder_link) if self.shoulder_link in names else 0
        a_s = home[names[s]][0]
        for j in act[s + 1 :]:
            if abs(float(np.dot(home[j.child][0], a_s))) > 0.99:
                return j.child
        return act[min(len(act) - 1, (s + len(act)) // 2)].child

    # ------------------------------------------------------------------ properties
    @property
    def bounded(self) -> torch.Tensor:
        """(dof,) bool: True where the joint has finite position limits."""
        return torch.isfinite(self.lower) & torch.isfinite(self.upper)

    def home_q_np(self) -> np.ndarray:
        """Home configuration: zero, clipped into the joint limits."""
        return np.clip(np.zeros(self.dof), self.lower_np, self.upper_np)

    def home_q(self) -> torch.Tensor:
        return torch.tensor(self.home_q_np(), dtype=self.dtype, device=self.device)

    def path_joint_values_np(self, q_rad: np.ndarray) -> np.ndarray:
        """``(*b, n)`` values of every moving joint on the root -> EE path, in path order
        (optimised ones, mimic joints following their source, held joints at their value),
        from ``q_rad`` ``(*b, dof)``: the map the FK itself applies."""
        return np.asarray(q_rad) @ self._A_np.T + self._b_np

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def to(self, dtype: torch.dtype | None = None, device: str | torch.device | None = None) -> "RobotModel":
        """This model with its tensors in ``dtype`` on ``device`` (itself when nothing changes).

        Models are never modified after construction, so sharing one is safe.
        """
        dtype = dtype or self.dtype
        device = torch.device(device) if device is not None else self.device
        if dtype == self.dtype and device == self.device:
            return self
        new = object.__new__(RobotModel)
        new.__dict__.update(self.__dict__)
        new.dtype = dtype
        new.device = device
        new._build_tensors()
        return new

    def __repr__(self) -> str:
        return (
            f"RobotModel({self.name!r}, dof={self.dof}, joints={list(self.joint_names)}, "
            f"ee={self.ee_link!r}, chain={list(self.chain_links)}, dtype={self.dtype}, device={self.device})"
        )

    # ------------------------------------------------------------------ kinematics
    @property
    def chain(self) -> TorchChain:
        """The batched chain (``ocra_torch.model.kinematics``) in this model's dtype and device."""
        return self._kin

    @property
    def chain_spec(self) -> ChainSpec:
        """The chain's float64 constants (frame 0 the root; ``theta = A q + b``)."""
        return self._spec

    def frame_index(self, link: str) -> int:
        """Index of a kept link in :attr:`chain_spec` (chain links, landmarks and the EE are kept)."""
        if link not in self._frame_idx:
            raise ValueError(f"link {link!r} is not kept by this model; kept: {list(self._frame_idx)}")
        return self._frame_idx[link]

    def fk(self, q: torch.Tensor) -> FKResult:
        """Chain points and EE pose for ``q`` ``(*b, dof)`` rad/m."""
        batch = q.shape[:-1]
        poses = self._kin.poses(q.reshape(-1, self.dof))
        p_chain = poses.p_frames[:, list(self._chain_frames)]
        return FKResult(
            p_chain.reshape(*batch, len(self.chain_links), 3),
            poses.R_ee.reshape(*batch, 3, 3),
            poses.p_frames[:, self._ee_idx].reshape(*batch, 3),
        )

    def link_positions(self, q: torch.Tensor, links: Sequence[str]) -> torch.Tensor:
        """Origins ``(*b, len(links), 3)`` of named links that the model keeps (chain, landmarks, EE)."""
        missing = [n for n in links if n not in self._frame_idx]
        if missing:
            raise ValueError(f"links {missing} are not kept by this model; kept: {list(self._frame_idx)}")
        batch = q.shape[:-1]
        poses = self._kin.poses(q.reshape(-1, self.dof))
        idx = [self._frame_idx[n] for n in links]
        return poses.p_frames[:, idx].reshape(*batch, len(links), 3)

    def random_q(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n, dof)`` configurations uniform within the limits (continuous joints in [-pi, pi])."""
        lo = torch.where(self.bounded, self.lower, torch.full_like(self.lower, -math.pi))
        hi = torch.where(self.bounded, self.upper, torch.full_like(self.upper, math.pi))
        u = torch.rand(n, self.dof, generator=generator, dtype=self.dtype, device="cpu").to(self.device)
        return lo + (hi - lo) * u

    def proportions(self, n_samples: int = 4096, seed: int = 0) -> ArmProportions:
        """The robot's arm measured from its model (never hard-coded); cached per model.

        Shoulder point: the shoulder landmark at home (the arm's base joints do not move it
        on usual arms). Upper arm, forearm, reach: the largest shoulder->elbow, elbow->EE
        and shoulder point->EE distances over the joint range, i.e. the arm stretched out; each is
        found from the best of home plus ``n_samples`` random in-limit configurations and
        refined by a bounded local maximisation (L-BFGS-B), so it is not a sampling
        underestimate. ``workspace``: the model's default workspace map (``RobotModel(workspace=)``,
        from the robot YAML's ``workspace:``).
        """
        key = (n_samples, seed)
        cache = self.__dict__.setdefault("_proportions_cache", {})  # shared by .to() copies: same geometry
        if key not in cache:
            cache[key] = self._measure_proportions(n_samples, seed)
        arm = cache[key]
        return ArmProportions(
            arm.p_root_shoulder.to(dtype=self.dtype, device=self.device), arm.upper_arm_m, arm.forearm_m, arm.reach_m, self.workspace
        )

    def _measure_proportions(self, n_samples: int, seed: int) -> ArmProportions:
        from scipy.optimize import minimize

        m = self.to(torch.float64, "cpu")
        g = torch.Generator().manual_seed(seed)
        q = torch.cat([m.home_q()[None], m.random_q(n_samples, g)])
        links = [m.shoulder_link, m.elbow_link, m.ee_link]
        p = m.link_positions(q, links)
        p0 = p[0, 0].detach().clone()  # the shoulder point (home): targets are placed against it
        # the reach from the shoulder point, not from the shoulder link where that moves with
        # the base joint (SO-101): the distance the reach check measures
        pairs = {"upper": (0, 1), "fore": (1, 2), "reach": (None, 2)}
        bounds = [
            (lo if math.isfinite(lo) else None, hi if math.isfinite(hi) else None)
            for lo, hi in zip(m.lower_np, m.upper_np)
        ]
        best = {}
        for name, (i, j) in pairs.items():
            d = (p[:, j] - (p0 if i is None else p[:, i])).norm(dim=-1)
            k = int(d.argmax())

            def neg_dist(x: np.ndarray, i=i, j=j) -> tuple[float, np.ndarray]:
                qq = torch.tensor(x, requires_grad=True)
                pp = m.link_positions(qq, links)
                dist = (pp[j] - (p0 if i is None else pp[i])).norm()
                (grad,) = torch.autograd.grad(dist, qq)
                return -float(dist.detach()), -grad.numpy()

            res = minimize(neg_dist, q[k].numpy(), jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 100})
            best[name] = max(float(d[k]), -float(res.fun))
        return ArmProportions(p0, best["upper"], best["fore"], best["reach"])


def _joint_motion(joint_type: str, axis: np.ndarray, value: float) -> np.ndarray:
    T = np.eye(4)
    if joint_type == "prismatic":
        T[:3, 3] = axis * value
        return T
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T[:3, :3] = np.eye(3) + math.sin(value) * k + (1 - math.cos(value)) * (k @ k)
    return T


def _three_numbers(value, name: str, unit: str) -> tuple[float, float, float]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3 or not all(map(_is_finite_number, value)):
        raise ValueError(f"workspace {name} must be 3 finite numbers in {unit}, e.g. [0, 0, 0]; got {value!r}")
    return tuple(float(v) for v in value)


def _is_finite_number(value) -> bool:
    """True for a real number that converts to a finite float (not a bool, NaN, inf or a huge int)."""
    if isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError, OverflowError):
        return False
