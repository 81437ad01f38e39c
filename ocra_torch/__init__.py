"""ocra-torch: OCRA human-to-robot arm retargeting in PyTorch, for any URDF arm."""

__version__ = "0.1.0"
