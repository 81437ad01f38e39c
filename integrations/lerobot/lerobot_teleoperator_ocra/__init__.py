"""ocra-torch's camera teleoperator for LeRobot (``--teleop.type=ocra_camera``) and the export of
retargeted clips as LeRobot datasets (``ocra-lerobot export``); docs/lerobot.md.

LeRobot imports this package by its distribution name (``register_third_party_plugins``: every
installed distribution named ``lerobot_teleoperator_*``); importing it registers the config.
"""

from .config_ocra_camera import OcraCameraConfig
from .ocra_camera import OcraCamera

__all__ = ["OcraCamera", "OcraCameraConfig"]
