"""URDF parsing (pytorch-kinematics' parser) into the root -> EE path of a serial arm.

The result is plain float64 numpy data, read straight from the URDF text, so the chain
built from it is exact in float64 (pytorch-kinematics' own URDF loader goes through
float32 and is off by about 1e-7 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pytorch_kinematics.urdf_parser_py import urdf as pk_urdf
from pytorch_kinematics.urdf_parser_py.xml_reflection import core as pk_xml_core

ACTUATED_TYPES = ("revolute", "continuous", "prismatic")
SUPPORTED_TYPES = ACTUATED_TYPES + ("fixed",)
MAX_ORIGIN_M = 1e3  # an origin translation beyond this is corrupt data, not a robot (FK would lose all precision)


@dataclass(frozen=True)
class PathJoint:
    """One joint on the root -> EE path, with its origin as an exact float64 transform."""

    name: str
    type: str  # 'revolute' | 'continuous' | 'prismatic' | 'fixed'
    parent: str
    child: str
    T_parent_joint: np.ndarray  # (4, 4) float64, origin of the joint in the parent link
    axis: np.ndarray  # (3,) float64 unit axis in the joint frame
    lower: float  # rad or m; -inf where unbounded
    upper: float
    velocity: float  # rad/s or m/s; inf where the URDF gives none
    mimic: tuple[str, float, float] | None  # (source joint, multiplier, offset)


@dataclass(frozen=True)
class ArmPath:
    """The kinematic path of a URDF from ``root_link`` to ``ee_link``."""

    robot_name: str
    source: str  # file path or '<string>'
    root_link: str
    ee_link: str
    joints: tuple[PathJoint, ...]  # in order from the root
    all_links: tuple[str, ...]
    all_joints: dict[str, tuple[str, tuple[str, float, float] | None]]  # name -> (type, mimic)

    @property
    def links(self) -> tuple[str, ...]:
        return (self.root_link,) + tuple(j.child for j in self.joints)


def origin_matrix(xyz, rpy) -> np.ndarray:
    """URDF origin (xyz, rpy fixed-axis X-Y-Z) -> 4x4 float64 transform."""
    x, y, z = (0.0, 0.0, 0.0) if xyz is None else (float(v) for v in xyz)
    r, p, w = (0.0, 0.0, 0.0) if rpy is None else (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(w), math.sin(w)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = (x, y, z)
    return T


def _mimic(j: pk_urdf.Joint) -> tuple[str, float, float] | None:
    """(source joint, multiplier, offset) of a mimic joint (URDF defaults 1 and 0), else None."""
    if j.mimic is None:
        return None
    mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
    return (j.mimic.joint, mult, 0.0 if j.mimic.offset is None else float(j.mimic.offset))


def parse_urdf(text: str, source: str = "<string>") -> pk_urdf.Robot:
    """Parse URDF text with pytorch-kinematics' parser; parser chatter is kept off stderr."""
    messages: list[str] = []
    previous = pk_xml_core.on_error
    pk_xml_core.on_error = messages.append
    try:
        robot = pk_urdf.URDF.from_xml_string(text.encode("utf-8"))
    except Exception as exc:  # the parser raises many kinds (XML, assertion, key errors)
        raise ValueError(
            f"could not parse URDF {source}: {type(exc).__name__}: {exc}. "
            "Check that it is a complete URDF file (expand .xacro files with xacro first)."
        ) from None
    finally:
        pk_xml_core.on_error = previous
    if not robot.links:
        raise ValueError(f"could not parse URDF {source}: it defines no <link>")
    check_tree(robot, source)
    check_numbers(robot, source)
    return robot


def _duplicates(names) -> list[str]:
    seen: set[str] = set()
    return sorted({n for n in names if n in seen or seen.add(n)})


def check_tree(robot: pk_urdf.Robot, source: str = "<string>") -> None:
    """Raise ValueError unless the links and joints of ``robot`` form one tree.

    Unique link and joint names, every joint between two existing links, at most one parent
    joint per link, one root link and no cycle: what walking up from a link needs to end.
    """
    fix = "a URDF must be a tree: one root link, every other link the child of exactly one joint"
    for what, names in (("link", [link.name for link in robot.links]), ("joint", [j.name for j in robot.joints])):
        dup = _duplicates(names)
        if dup:
            raise ValueError(f"URDF {source}: duplicate {what} name(s) {dup}; {what} names must be unique")
    links = {link.name for link in robot.links}
    parents: dict[str, list[tuple[str, str]]] = {}
    for j in robot.joints:
        for role, name in (("parent", j.parent), ("child", j.child)):
            if name not in links:
                raise ValueError(
                    f"URDF {source}: joint {j.name!r} names {role} link {name!r}, which is not defined; "
                    "add the <link> or correct the joint"
                )
        parents.setdefault(j.child, []).append((j.name, j.parent))
    several = {child: ps for child, ps in parents.items() if len(ps) > 1}
    if several:
        child, ps = sorted(several.items())[0]
        described = ", ".join(f"joint {jn!r} from {parent!r}" for jn, parent in ps)
        raise ValueError(f"URDF {source}: link {child!r} has {len(ps)} parents ({described}); {fix}")
    roots = [link.name for link in robot.links if link.name not in parents]
    if len(roots) > 1:
        raise ValueError(f"URDF {source}: {len(roots)} root links {roots} (links that no joint has as child); {fix}")
    children: dict[str, list[str]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j.child)
    reached, todo = set(roots), list(roots)
    while todo:
        for c in children.get(todo.pop(), ()):
            if c not in reached:
                reached.add(c)
                todo.append(c)
    cycle = [link.name for link in robot.links if link.name not in reached]
    if cycle:
        in_cycle = sorted(j.name for j in robot.joints if j.child in cycle)
        raise ValueError(
            f"URDF {source}: the joints {in_cycle} form a cycle through the links {cycle} "
            f"(no root link above them); {fix}"
        )


def _check_values(source: str, where: str, attr: str, values, max_abs: float = math.inf) -> None:
    if values is None:
        return
    for v in values if isinstance(values, (list, tuple)) else (values,):
        if not math.isfinite(float(v)):
            raise ValueError(f"URDF {source}: {where} has a non-finite {attr} ({values}); give finite numbers")
        if abs(float(v)) > max_abs:
            raise ValueError(
                f"URDF {source}: {where} has {attr} {values}, beyond {max_abs:g}; "
                "that is no robot geometry (check the units and the file)"
            )


def check_numbers(robot: pk_urdf.Robot, source: str = "<string>") -> None:
    """Raise ValueError naming the joint or link and the attribute for a NaN / inf origin,
    axis, limit or mimic value, an origin translation beyond ``MAX_ORIGIN_M`` or a zero axis
    of a moving joint."""
    for j in robot.joints:
        where = f"joint {j.name!r}"
        if j.origin is not None:
            _check_values(source, where, "origin xyz (m)", j.origin.xyz, MAX_ORIGIN_M)
            _check_values(source, where, "origin rpy (rad)", j.origin.rpy)
        _check_values(source, where, "axis", j.axis)
        if j.axis is not None and j.type in ACTUATED_TYPES and not any(float(a) != 0 for a in j.axis):
            raise ValueError(
                f"URDF {source}: {where} ({j.type}) has a zero axis {j.axis}; give its rotation / translation axis"
            )
        if j.limit is not None:
            for attr in ("lower", "upper", "velocity", "effort"):
                _check_values(source, where, f"limit {attr}", getattr(j.limit, attr, None))
        if j.mimic is not None:
            _check_values(source, where, "mimic multiplier", j.mimic.multiplier)
            _check_values(source, where, "mimic offset", j.mimic.offset)
    for link in robot.links:
        parts = [("inertial", link.inertial)] if link.inertial is not None else []
        parts += [("visual", v) for v in link.visuals] + [("collision", c) for c in link.collisions]
        for part, element in parts:
            origin = getattr(element, "origin", None)
            if origin is not None:
                _check_values(source, f"link {link.name!r} ({part})", "origin xyz (m)", origin.xyz, MAX_ORIGIN_M)
                _check_values(source, f"link {link.name!r} ({part})", "origin rpy (rad)", origin.rpy)


def read_urdf_text(urdf: str | Path) -> tuple[str, str]:
    """(text, source) from a path or from URDF text itself (a string starting with '<')."""
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        return urdf, "<string>"
    path = Path(urdf)
    if not path.is_file():
        raise FileNotFoundError(f"URDF file not found: {path}")
    return path.read_text(), str(path)


def arm_path(urdf: str | Path, ee_link: str, root_link: str | None = None) -> ArmPath:
    """Extract the root -> EE path of ``urdf`` (a file path or URDF text).

    Raises ValueError naming the problem and the fix for a URDF that is not a tree or has
    non-finite / absurd numbers (:func:`check_tree`, :func:`check_numbers`), an unknown
    link, an EE that is not below the root, an unsupported joint type on the path, a
    velocity limit <= 0 on a moving path joint (a ``<limit>`` without ``velocity`` does not
    parse; a joint without ``<limit>`` has no velocity limit), or a path with no actuated joint.
    """
    text, source = read_urdf_text(urdf)
    robot = parse_urdf(text, source)
    links = tuple(link.name for link in robot.links)
    known = set(links)
    for role, name in (("end-effector", ee_link), ("root", root_link)):
        if name is not None and name not in known:
            raise ValueError(
                f"unknown {role} link {name!r} in {source}; links are: {', '.join(links)}"
            )
    roots = [name for name in links if name not in robot.parent_map]
    if root_link is None:
        if len(roots) != 1:
            raise ValueError(f"{source} has {len(roots)} root links {roots}; pass root_link explicitly")
        root_link = roots[0]

    chain: list[pk_urdf.Joint] = []
    link = ee_link
    while link != root_link:
        if link not in robot.parent_map:
            raise ValueError(
                f"no path from root link {root_link!r} to end-effector link {ee_link!r} in {source}: "
                f"{ee_link!r} is not below {root_link!r}. Choose a root link that is an ancestor of the EE "
                f"(the URDF root is {roots[0] if roots else '?'!r})."
            )
        joint_name, parent = robot.parent_map[link]
        chain.append(robot.joint_map[joint_name])
        link = parent
    chain.reverse()

    path_joints = []
    for j in chain:
        if j.type not in SUPPORTED_TYPES:
            raise ValueError(
                f"joint {j.name!r} on the path to {ee_link!r} in {source} has type {j.type!r}; "
                f"only {', '.join(SUPPORTED_TYPES)} joints are supported on an arm path"
            )
        axis = np.array([1.0, 0.0, 0.0] if j.axis is None else [float(a) for a in j.axis])
        if j.type != "fixed":
            axis = axis / np.abs(axis).max()  # scaled first, so a huge axis does not overflow the norm
            axis = axis / np.linalg.norm(axis)
        lower, upper, velocity = -math.inf, math.inf, math.inf
        if j.limit is not None:
            if j.type in ("revolute", "prismatic"):
                lower = float(j.limit.lower) if j.limit.lower is not None else 0.0
                upper = float(j.limit.upper) if j.limit.upper is not None else 0.0
            if j.type in ACTUATED_TYPES and j.limit.velocity is not None:
                velocity = float(j.limit.velocity)
                if not velocity > 0:
                    raise ValueError(
                        f"joint {j.name!r} on the path to {ee_link!r} in {source} has limit velocity={velocity:g}; "
                        "the velocity limit must be > 0 (rad/s or m/s): give the joint's real top speed"
                    )
        if lower > upper:
            raise ValueError(f"joint {j.name!r} in {source} has lower limit {lower} > upper {upper}")
        mimic = _mimic(j)
        origin = j.origin
        T = origin_matrix(origin.xyz if origin else None, origin.rpy if origin else None)
        path_joints.append(
            PathJoint(j.name, j.type, j.parent, j.child, T, axis, lower, upper, velocity, mimic)
        )
    if not any(pj.type in ACTUATED_TYPES for pj in path_joints):
        raise ValueError(
            f"end-effector link {ee_link!r} in {source} has no actuated joint between it and root "
            f"{root_link!r}; pick an EE link further down the arm"
        )
    all_joints = {j.name: (j.type, _mimic(j)) for j in robot.joints}
    return ArmPath(robot.name or "", source, root_link, ee_link, tuple(path_joints), links, all_joints)
