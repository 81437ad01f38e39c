"""The robot: URDF reading, the robot model (joints, limits, chain points) and its batched FK."""
