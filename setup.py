# colcon (ament_python) needs a setup.py; all metadata lives in pyproject.toml.
from setuptools import setup

setup()
