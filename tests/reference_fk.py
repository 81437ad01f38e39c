"""Independent float64 forward kinematics for URDF files, used as a test oracle.

Only ``xml.etree.ElementTree`` and numpy are used: no URDF library and no
pytorch_kinematics, so that the library under test is checked against code
that shares nothing with it.

Conventions (URDF specification):

* ``<origin xyz rpy>`` gives ``T = Trans(xyz) @ Rz(yaw) @ Ry(pitch) @ Rx(roll)``
  (roll/pitch/yaw about the fixed parent axes, applied X then Y then Z).
  A missing ``<origin>`` (or a missing attribute) is zero / identity.
* ``<axis xyz>`` is expressed in the joint frame and normalised; when it is
  missing the axis is ``(1, 0, 0)``.
* The child frame of a joint with value ``v`` is
  ``T_parent @ T_origin @ M(v)`` where ``M`` is a rotation of ``v`` about the
  axis (revolute, continuous; Rodrigues' formula), a translation of ``v``
  along the axis (prismatic), or the identity (fixed).
* A joint with ``<mimic joint=J multiplier=m offset=o>`` takes
  ``v = m * v_J + o`` (defaults ``m = 1``, ``o = 0``); any value given for it
  in ``q`` is ignored.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections import deque

import numpy as np

SUPPORTED_JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")


def _floats(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    """Parse ``n`` whitespace-separated floats; ``None`` gives ``default``."""
    if text is None:
        return np.full(n, default, dtype=np.float64)
    parts = text.split()
    if len(parts) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return np.array([float(p) for p in parts], dtype=np.float64)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis XYZ: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    roll, pitch, yaw = (float(v) for v in rpy)
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def axis_angle_to_matrix(axis, angle: float) -> np.ndarray:
    """Rodrigues: ``R = I + sin(a) K + (1 - cos(a)) K^2`` for a unit axis."""
    x, y, z = (float(v) for v in axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def make_transform(rotation: np.ndarray, translation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


class ReferenceFK:
    """Parsed URDF kinematic tree with exact float64 forward kinematics.

    Attributes
    ----------
    robot_name:
        The ``name`` attribute of ``<robot>``.
    links:
        Link names in file order.
    joints:
        ``name -> dict`` in file order; each dict has ``type``, ``parent``,
        ``child``, ``origin`` (4x4 float64), ``xyz``, ``rpy``, ``axis`` (unit
        3-vector), ``limit`` (dict of floats for the attributes present, or
        ``None``) and ``mimic`` (``(joint, multiplier, offset)`` or ``None``).
    root_link:
        The one link that is nobody's child.
    """

    def __init__(self, urdf_path: str | os.PathLike):
        self.path = os.fspath(urdf_path)
        root = ET.parse(self.path).getroot()
        if root.tag != "robot":
            raise ValueError(f"{self.path}: root element is <{root.tag}>, not <robot>")
        self.robot_name: str = root.get("name", "")

        self.links: list[str] = [el.get("name") for el in root.findall("link")]
        if len(set(self.links)) != len(self.links):
            raise ValueError(f"{self.path}: duplicate link names")
        link_set = set(self.links)

        self.joints: dict[str, dict] = {}
        for el in root.findall("joint"):
            name = el.get("name")
            if name in self.joints:
                raise ValueError(f"{self.path}: duplicate joint {name!r}")
            jtype = el.get("type")
            if jtype not in SUPPORTED_JOINT_TYPES:
                raise NotImplementedError(f"joint {name!r}: type {jtype!r} is not supported")
            parent = el.find("parent").get("link")
            child = el.find("child").get("link")
            for ln in (parent, child):
                if ln not in link_set:
                    raise ValueError(f"joint {name!r} names unknown link {ln!r}")

            origin_el = el.find("origin")
            xyz = _floats(None if origin_el is None else origin_el.get("xyz"), 3)
            rpy = _floats(None if origin_el is None else origin_el.get("rpy"), 3)

            axis_el = el.find("axis")
            if axis_el is None or axis_el.get("xyz") is None:
                axis = np.array([1.0, 0.0, 0.0])
            else:
                axis = _floats(axis_el.get("xyz"), 3)
                norm = float(np.linalg.norm(axis))
                if jtype != "fixed":
                    if norm == 0.0:
                        raise ValueError(f"joint {name!r}: zero axis")
                    axis = axis / norm

            limit_el = el.find("limit")
            limit = None
            if limit_el is not None:
                limit = {k: float(v) for k, v in limit_el.attrib.items()}

            mimic_el = el.find("mimic")
            mimic = None
            if mimic_el is not None:
                mimic = (
                    mimic_el.get("joint"),
                    float(mimic_el.get("multiplier", "1")),
                    float(mimic_el.get("offset", "0")),
                )

            self.joints[name] = {
                "type": jtype,
                "parent": parent,
                "child": child,
                "xyz": xyz,
                "rpy": rpy,
                "origin": make_transform(rpy_to_matrix(rpy), xyz),
                "axis": axis,
                "limit": limit,
                "mimic": mimic,
            }

        for name, j in self.joints.items():
            if j["mimic"] is not None and j["mimic"][0] not in self.joints:
                raise ValueError(f"joint {name!r} mimics unknown joint {j['mimic'][0]!r}")

        # Tree structure: every link is the child of at most one joint; one root.
        self.parent_joint: dict[str, str] = {}
        self.child_joints: dict[str, list[str]] = {ln: [] for ln in self.links}
        for name, j in self.joints.items():
            if j["child"] in self.parent_joint:
                raise ValueError(f"link {j['child']!r} has two parent joints")
            self.parent_joint[j["child"]] = name
            self.child_joints[j["parent"]].append(name)
        roots = [ln for ln in self.links if ln not in self.parent_joint]
        if len(roots) != 1:
            raise ValueError(f"{self.path}: expected one root link, found {roots}")
        self.root_link: str = roots[0]

        # Joints in breadth-first order from the root (parents before children).
        self.joint_order: list[str] = []
        queue = deque([self.root_link])
        while queue:
            ln = queue.popleft()
            for jn in self.child_joints[ln]:
                self.joint_order.append(jn)
                queue.append(self.joints[jn]["child"])
        if len(self.joint_order) != len(self.joints):
            raise ValueError(f"{self.path}: kinematic graph is not a tree")

    # ------------------------------------------------------------------ info

    @property
    def actuated_joints(self) -> list[str]:
        """Movable, non-mimic joints in file order."""
        return [
            n for n, j in self.joints.items() if j["type"] != "fixed" and j["mimic"] is None
        ]

    # -------------------------------------------------------------------- FK

    def joint_values(self, q: dict[str, float] | None = None) -> dict[str, float]:
        """Value of every joint (fixed joints 0), with mimic joints resolved."""
        q = {} if q is None else dict(q)
        unknown = set(q) - set(self.joints)
        if unknown:
            raise KeyError(f"unknown joint(s): {sorted(unknown)}")

        values: dict[str, float] = {}

        def value(name: str, seen: tuple[str, ...] = ()) -> float:
            if name in values:
                return values[name]
            if name in seen:
                raise ValueError(f"mimic cycle through {name!r}")
            j = self.joints[name]
            if j["type"] == "fixed":
                v = 0.0
            elif j["mimic"] is not None:
                src, mult, off = j["mimic"]
                v = mult * value(src, seen + (name,)) + off
            else:
                v = float(q.get(name, 0.0))
            values[name] = v
            return v

        for name in self.joints:
            value(name)
        return values

    def joint_motion(self, name: str, value: float) -> np.ndarray:
        """4x4 motion of joint ``name`` at ``value`` (applied after its origin)."""
        j = self.joints[name]
        if j["type"] in ("revolute", "continuous"):
            return make_transform(axis_angle_to_matrix(j["axis"], value), np.zeros(3))
        if j["type"] == "prismatic":
            return make_transform(np.eye(3), j["axis"] * value)
        return np.eye(4)

    def link_transforms(self, q: dict[str, float] | None = None) -> dict[str, np.ndarray]:
        """``T_root_link`` (4x4 float64) for every link at joint values ``q``."""
        values = self.joint_values(q)
        out = {self.root_link: np.eye(4)}
        for name in self.joint_order:
            j = self.joints[name]
            out[j["child"]] = out[j["parent"]] @ j["origin"] @ self.joint_motion(name, values[name])
        return {ln: out[ln] for ln in self.links}
