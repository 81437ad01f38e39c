"""ROS 2 adapters over the ocra_torch library (installed as ``ocra_torch.nodes``); no solver code here.

Executables (console scripts; ``ros2 run ocra_torch <name>`` after ``colcon build``):
``camera_tracker``, ``ocra_node`` (hardware), ``ocra_sim_node``, ``fake_skeleton_pub``,
``visualizer``. Shared pieces: ``conversions`` (every message <-> library type), ``settings``
and ``params`` (ROS parameters from dataclasses), ``control`` and ``control_node`` (what both
control nodes share), ``actions`` (action clients), ``streams`` (fake skeleton streams),
``runtime`` (start/spin/stop). See docs/ros.md.
"""
