"""ROS 2 adapters over the ocra_torch library (installed as ``ocra_torch.nodes``).

The nodes themselves arrive with the ROS 2 issue; this package holds no solver code.
"""
