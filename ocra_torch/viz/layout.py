"""Where things go in a recording (entity paths, timelines) and how they look (colours, thresholds).

Everything that names an entity path lives here, so the writers, the live logger, the reader
and the docs (docs/visualisation.md) agree. Plain data; only ``joint_entity`` imports rerun
(for its entity-path escaping).
"""

from __future__ import annotations

from dataclasses import dataclass

TIMELINE_TIME = "time"  # duration, seconds from the first frame's t_s origin (t_s as given)
TIMELINE_FRAME = "frame"  # sequence, the frame index

HUMAN_POINTS = "human/points"  # Points3D: shoulder, elbow, hand (robot root frame, m)
HUMAN_CHAIN = "human/chain"  # LineStrips3D: one strip shoulder -> elbow -> hand
HUMAN_HAND_AXES = "human/hand_axes"  # Arrows3D: x, y, z of the hand orientation at the hand

ROBOT_INSTANCES = ("commanded", "actual")
SCALARS = "scalars"
LOSS_TERM_KEYS = ("loss", "eps_s", "eps_o", "eps_ee")  # plotted together under scalars/loss/


def robot_root(instance: str) -> str:
    """Entity prefix of one robot instance (the URDF loader puts its meshes below it)."""
    return f"robot_{instance}"


def frame_prefix(instance: str) -> str:
    """Prefix of the transform-frame names of one instance: link ``L`` is frame ``f'{instance}/{L}'``."""
    return f"{instance}/"


def robot_static_tf(instance: str) -> str:
    """Entity of the URDF's static joint transforms (written by the URDF loader)."""
    return f"{robot_root(instance)}/tf_static"


def robot_root_link_tf(instance: str) -> str:
    """Entity of the static transform that places the URDF root in the viewer's root frame ``tf#/``."""
    return f"{robot_root(instance)}/root_tf"


def robot_ee(instance: str) -> str:
    """Points3D at the end effector (robot root frame), coloured by the frame's loss."""
    return f"{robot_root(instance)}/ee"


def joint_entity(instance: str, joint_name: str) -> str:
    """Entity that carries the per-frame Transform3D of one path joint (parent link -> child link)."""
    from ._rerun import rr

    return f"{robot_root(instance)}/joints/{rr.escape_entity_path_part(joint_name)}"


def scalar_entity(key: str) -> str:
    """Entity of one scalar series: ``loss`` is ``scalars/loss/total``, its terms ``scalars/loss/<key>``,
    anything else ``scalars/<key>``."""
    if key == "loss":
        return f"{SCALARS}/loss/total"
    if key in LOSS_TERM_KEYS:
        return f"{SCALARS}/loss/{key}"
    return f"{SCALARS}/{key}"


def scalar_key(entity: str) -> str | None:
    """The series name of a scalar entity (inverse of :func:`scalar_entity`), None for other entities."""
    parts = entity.strip("/").split("/")
    if parts[0] != SCALARS or len(parts) < 2:
        return None
    if parts[1:] == ["loss", "total"]:
        return "loss"
    return parts[-1]


Rgba = tuple[int, int, int, int]


@dataclass(frozen=True)
class VizConfig:
    """How a recording looks. Thresholds apply to the per-frame loss total (``terms['loss']``).

    The EE marker is ``good`` when loss < ``loss_good_below``, ``ok`` when loss <
    ``loss_ok_below``, ``bad`` otherwise, and ``no_loss`` when the frame has no loss.
    The defaults sit around the built-in demo's median (0.045) and 95th percentile (0.16)
    on the rx200: green is a typical good match, red a frame worth looking at.
    """

    loss_good_below: float = 0.05
    loss_ok_below: float = 0.15
    good: Rgba = (40, 200, 80, 255)
    ok: Rgba = (240, 200, 40, 255)
    bad: Rgba = (220, 50, 40, 255)
    no_loss: Rgba = (200, 200, 200, 255)
    ee_radius_m: float = 0.015
    human_point_radius_m: float = 0.012
    human_line_radius_m: float = 0.005
    human_color: Rgba = (255, 140, 0, 255)  # orange
    hand_axis_length_m: float = 0.06
    hand_axis_radius_m: float = 0.003
    actual_tint: Rgba | None = (0, 200, 255, 140)  # cyan, semi-transparent; None keeps the URDF colours
    commanded_tint: Rgba | None = None

    def __post_init__(self) -> None:
        if not (0 <= self.loss_good_below <= self.loss_ok_below):
            raise ValueError(
                f"VizConfig thresholds must satisfy 0 <= loss_good_below <= loss_ok_below, "
                f"got {self.loss_good_below} and {self.loss_ok_below}"
            )

    def tint(self, instance: str) -> Rgba | None:
        return self.actual_tint if instance == "actual" else self.commanded_tint
