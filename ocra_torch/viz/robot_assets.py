"""A robot's URDF in a recording: meshes and static transforms through rerun's URDF loader.

rerun's loader resolves ``package://`` mesh URIs only through ``ROS_PACKAGE_PATH`` /
``AMENT_PREFIX_PATH``; example-robot-data's URDFs (panda, ur5, so101) use
``package://example-robot-data/...``. So the loader is handed a temporary copy of the URDF
whose mesh file names are absolute paths (:func:`resolve_mesh_uris`).

Each robot instance (``commanded``, ``actual``) is loaded with its own entity prefix
(``robot_<instance>``) and frame prefix (``<instance>/``), so two copies of one URDF live
side by side. The URDF root frame is tied to the viewer's root frame ``tf#/`` by a static
transform, which makes the robot root frame the frame that everything else (human chain,
EE marker) is logged in.
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.robot import RobotModel
from ..model.urdf import origin_matrix, parse_urdf
from . import layout
from ._rerun import rr

log = logging.getLogger(__name__)

_MESH_FILENAME = re.compile(r"""(<mesh\b[^>]*?\bfilename\s*=\s*)(["'])(.*?)\2""", re.DOTALL)
ROOT_FRAME = "tf#/"  # the viewer's implicit root frame (entity path "/")


def _package_dir(package: str, urdf_dir: Path) -> Path | None:
    """Where ``package://<package>/`` points: example-robot-data, an ancestor folder, or ROS paths."""
    if package == "example-robot-data":
        from ..robots import example_robot_data_dir

        try:
            return example_robot_data_dir().parent
        except FileNotFoundError:
            return None
    for folder in (urdf_dir, *urdf_dir.parents):
        xml = folder / "package.xml"
        if folder.name == package or (xml.is_file() and f"<name>{package}</name>" in xml.read_text(errors="replace")):
            return folder
    for var, sub in (("ROS_PACKAGE_PATH", ""), ("AMENT_PREFIX_PATH", "share")):
        for entry in filter(None, os.environ.get(var, "").split(os.pathsep)):
            candidate = Path(entry) / sub / package
            if candidate.is_dir():
                return candidate
    return None


def resolve_mesh_uri(uri: str, urdf_dir: Path) -> str | None:
    """An absolute file path for a URDF mesh file name, or None when it cannot be found."""
    if uri.startswith("package://"):
        package, _, rest = uri[len("package://") :].partition("/")
        base = _package_dir(package, urdf_dir)
        return str(base / rest) if base is not None else None
    if uri.startswith("file://"):
        return uri[len("file://") :]
    path = Path(uri)
    return str(path if path.is_absolute() else (urdf_dir / path).resolve())


def resolve_mesh_uris(urdf_text: str, urdf_dir: Path) -> tuple[str, list[str]]:
    """URDF text with every ``<mesh filename=...>`` made absolute; also the URIs that stayed unresolved."""
    unresolved: list[str] = []

    def repl(m: re.Match) -> str:
        path = resolve_mesh_uri(m.group(3), urdf_dir)
        if path is None or not Path(path).is_file():
            unresolved.append(m.group(3))
            return m.group(0)
        return f"{m.group(1)}{m.group(2)}{path}{m.group(2)}"

    return _MESH_FILENAME.sub(repl, urdf_text), unresolved


def _matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


@dataclass(frozen=True)
class RobotAsset:
    """One robot instance in a recording: the URDF tree the loader saw and its frame names."""

    instance: str
    model: RobotModel
    urdf_root_link: str
    visual_paths: dict[str, tuple[tuple[str, str], ...]]  # link -> ((entity path, geometry type), ...)

    def frame(self, link: str) -> str:
        """Transform-frame name of ``link`` in this instance."""
        return layout.frame_prefix(self.instance) + link

    @property
    def entity_root(self) -> str:
        return layout.robot_root(self.instance)


def _urdf_root_to_model_root(model: RobotModel, robot) -> np.ndarray:
    """T_urdfroot_modelroot at the URDF joints' zero values (identity when the model root is the URDF root)."""
    T = np.eye(4)
    link = model.root_link
    while link in robot.parent_map:
        joint_name, parent = robot.parent_map[link]
        j = robot.joint_map[joint_name]
        o = j.origin
        T = origin_matrix(o.xyz if o else None, o.rpy if o else None) @ T
        link = parent
    return T


def log_robot(rec, model: RobotModel, instance: str, cfg: layout.VizConfig) -> RobotAsset:
    """Log one robot instance's meshes and static transforms (static), and return what was logged."""
    from rerun.urdf import UrdfTree

    urdf_path = Path(model.urdf_source)
    if not urdf_path.is_file():
        raise FileNotFoundError(
            f"the robot model {model.name!r} was not built from a URDF file ({model.urdf_source}); "
            "recordings need the URDF on disk to load its meshes: build the model from a file path"
        )
    text = urdf_path.read_text()
    resolved, unresolved = resolve_mesh_uris(text, urdf_path.parent)
    if unresolved:
        log.warning(
            "%s: %d mesh file(s) could not be resolved and will be missing: %s", urdf_path, len(unresolved), unresolved[:5]
        )
    robot = parse_urdf(text, str(urdf_path))
    with tempfile.TemporaryDirectory(prefix="ocra-viz-urdf-") as tmp:
        copy = Path(tmp) / urdf_path.name
        copy.write_text(resolved)
        tree = UrdfTree.from_file_path(
            copy,
            layout.robot_root(instance),
            frame_prefix=layout.frame_prefix(instance),
            static_transform_entity_path=layout.robot_static_tf(instance),
        )
        tree.log_urdf_to_recording(rec)  # reads the meshes now, while the copy exists
    visual_paths = {}
    for link in robot.links:
        paths = tree.get_visual_geometry_paths(link.name)
        kinds = [type(v.geometry).__name__.lower() for v in link.visuals]
        visual_paths[link.name] = tuple(zip(paths, kinds))
    asset = RobotAsset(instance, model, tree.root_link().name, visual_paths)
    _log_root_tf(rec, asset, _urdf_root_to_model_root(model, robot))
    tint = cfg.tint(instance)
    if tint is not None:
        _log_tint(rec, asset, tint)
    return asset


def _log_root_tf(rec, asset: RobotAsset, T_urdfroot_modelroot: np.ndarray) -> None:
    """Place the URDF root so that the model's root link coincides with the viewer root ``tf#/``."""
    T = np.linalg.inv(T_urdfroot_modelroot)  # T_modelroot_urdfroot
    rec.log(
        layout.robot_root_link_tf(asset.instance),
        rr.Transform3D(
            translation=T[:3, 3],
            quaternion=rr.Quaternion(xyzw=_matrix_to_quat_xyzw(T[:3, :3])),
            parent_frame=ROOT_FRAME,
            child_frame=asset.frame(asset.urdf_root_link),
        ),
        static=True,
    )


def _log_tint(rec, asset: RobotAsset, rgba: layout.Rgba) -> None:
    """Recolour an instance's visual geometry (static), e.g. the actual robot in translucent cyan."""
    for entries in asset.visual_paths.values():
        for path, kind in entries:
            if kind == "mesh":
                rec.log(path, rr.Asset3D.from_fields(albedo_factor=rgba), static=True)
            elif kind == "box":
                rec.log(path, rr.Boxes3D.from_fields(colors=[rgba]), static=True)
            elif kind == "cylinder":
                rec.log(path, rr.Cylinders3D.from_fields(colors=[rgba]), static=True)
            elif kind == "sphere":
                rec.log(path, rr.Ellipsoids3D.from_fields(colors=[rgba]), static=True)
