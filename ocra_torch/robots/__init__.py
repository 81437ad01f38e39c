"""Robot configurations: built-in robots by name, YAML files, or a URDF path + EE link.

A robot config (one small YAML per robot, next to this file for the built-ins) names the
URDF, the end-effector link, the human-landmark links, the chain points, the default
loss weights and the default workspace map (where the human arm lands about the robot's
shoulder: ``workspace: {rpy_deg: [r, p, y], offset_m: [x, y, z], scale: s}``, docs/robots.md) and
the acceleration and jerk limits of the commanded motion (``motion_limits: {acceleration: ...,
jerk: ...}``: one number, one per joint, or joint name -> number).
``urdf`` is a path relative to the YAML file, an absolute path, or
``example-robot-data://<path under its robots/ folder>`` for robots that the
example-robot-data package installs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Mapping

import torch

from ..config import from_dict, load_yaml
from ..loss.terms import LossConfig
from ..model.robot import MotionLimits, RobotModel, WorkspaceMap

BUILTIN_DIR = Path(__file__).resolve().parent
ERD_SCHEME = "example-robot-data://"
DEFAULT_ROBOT = "rx200"


@dataclass(frozen=True)
class RobotConfig:
    """Everything robot-specific: which URDF, which links, which default weights."""

    urdf: str
    ee_link: str
    name: str = ""
    description: str = ""
    root_link: str | None = None
    shoulder_link: str | None = None
    elbow_link: str | None = None
    chain_links: tuple[str, ...] | None = None  # None: shoulder, elbow, EE
    chain_presets: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    fixed_joints: Mapping[str, float] = field(default_factory=dict)
    # the EE link's axes that the hand frame's x (approach: wrist -> index knuckle) and y (grasp:
    # the fingers close along it) map to, [+-]x|y|z (RobotModel tool_axes, docs/robots.md)
    tool_axes: tuple[str, str] = ("+x", "+y")
    loss: LossConfig = LossConfig()
    # the human arm's default placement about the robot's shoulder (rotation, offset, scale);
    # WorkspaceMap() is the identity (the reference's normalisation)
    workspace: WorkspaceMap = WorkspaceMap()
    # acceleration and jerk limits of the commanded motion (model.robot.MotionLimits; the URDF
    # gives the velocity limits); MotionLimits() is the default rule of docs/robots.md
    motion_limits: MotionLimits = MotionLimits()
    base_dir: str = ""  # where a relative ``urdf`` is resolved; set by the loader

    def urdf_path(self) -> Path:
        """Resolve ``urdf`` to a file on disk."""
        if self.urdf.startswith(ERD_SCHEME):
            return example_robot_data_dir() / self.urdf[len(ERD_SCHEME) :]
        p = Path(self.urdf).expanduser()
        return p if p.is_absolute() else Path(self.base_dir or ".") / p

    def chain(self, preset: str | None = None) -> tuple[str, ...] | None:
        if preset in (None, "default"):
            return self.chain_links
        if preset not in self.chain_presets:
            raise ValueError(
                f"robot {self.name!r} has no chain preset {preset!r}; presets: {['default', *self.chain_presets]}"
            )
        return tuple(self.chain_presets[preset])

    def build(
        self,
        chain: str | None = None,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ) -> RobotModel:
        """The RobotModel for this config, with the default chain or a named preset."""
        return RobotModel(
            self.urdf_path(),
            self.ee_link,
            root_link=self.root_link,
            chain_links=self.chain(chain),
            shoulder_link=self.shoulder_link,
            elbow_link=self.elbow_link,
            fixed_joints=self.fixed_joints,
            tool_axes=self.tool_axes,
            workspace=self.workspace,
            motion_limits=self.motion_limits,
            name=self.name or None,
            dtype=dtype,
            device=device,
        )


def example_robot_data_dir() -> Path:
    """The ``robots/`` folder that the example-robot-data wheel installs."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise FileNotFoundError(
            "the example-robot-data package is not installed; `pip install example-robot-data` "
            "(a dependency of ocra-torch) provides the panda, ur5 and so101 URDFs"
        ) from None
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))
    if not path.is_dir():
        raise FileNotFoundError(f"example-robot-data is installed but {path} is missing; reinstall it")
    return path


def builtin_robots() -> dict[str, Path]:
    """Built-in robot name -> its YAML file."""
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.yaml"))}


def config_path(source: str | Path) -> Path:
    """The YAML file of a built-in robot name or a YAML file path; ValueError naming the choices."""
    builtins = builtin_robots()
    if isinstance(source, str) and source in builtins:
        return builtins[source]
    path = Path(source)
    if not path.is_file():
        raise ValueError(
            f"unknown robot {str(source)!r}: not a built-in ({', '.join(builtins)}) and not a YAML file; "
            "for another arm pass its URDF path and EE link (--urdf PATH --ee LINK)"
        )
    return path


def load_config(source: str | Path) -> RobotConfig:
    """A RobotConfig from a built-in name or a YAML file path."""
    path = config_path(source)
    data = load_yaml(path)
    data.setdefault("name", path.stem)
    if data.get("chain_presets") is None:
        data.pop("chain_presets", None)
    data["base_dir"] = str(path.parent)
    return from_dict(RobotConfig, data, where=str(path))


def load_robot(
    name: str | Path | None = None,
    *,
    urdf: str | Path | None = None,
    ee_link: str | None = None,
    chain: str | None = None,
    tool_axes: tuple[str, str] | None = None,
    workspace: WorkspaceMap | None = None,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> tuple[RobotModel, RobotConfig]:
    """Load a robot by built-in name / YAML path, or from ``urdf`` + ``ee_link``; ``tool_axes``
    (approach, grasp: ``[+-]x|y|z`` of the EE link) replaces the config's tool frame, ``workspace``
    its default workspace map (a robot from a bare URDF has the identity)."""
    if urdf is not None:
        if ee_link is None:
            raise ValueError("loading a robot from a URDF needs its end-effector link name (ee_link / --ee)")
        cfg = RobotConfig(urdf=str(Path(urdf).resolve()), ee_link=ee_link, name=Path(urdf).stem)
    else:
        cfg = load_config(name or DEFAULT_ROBOT)
        if ee_link is not None and ee_link != cfg.ee_link:
            # Another EE: the config's landmarks and chain may not lie on the new path.
            cfg = replace(cfg, ee_link=ee_link, chain_links=None, shoulder_link=None, elbow_link=None, chain_presets={})
    if tool_axes is not None:
        cfg = replace(cfg, tool_axes=(str(tool_axes[0]), str(tool_axes[1])))
    if workspace is not None:
        if not isinstance(workspace, WorkspaceMap):
            raise TypeError(f"workspace must be a WorkspaceMap, got {type(workspace).__name__}")
        cfg = replace(cfg, workspace=workspace)
    return cfg.build(chain, dtype=dtype, device=device), cfg
