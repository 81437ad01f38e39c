# All metadata (name, version, dependencies, packages, console scripts) lives in pyproject.toml.
# This file exists for colcon (ament_python needs a setup.py) and adds the ROS 2 package files:
# the ament index marker, package.xml, launch files and the per-robot parameter files. A pip
# install puts them under <prefix>/share as well, where they do no harm.
from glob import glob

from setuptools import setup

PACKAGE = "ocra_torch"

dist = setup(
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
    ],
)

# colcon reads this Distribution back with ast.literal_eval(repr(...)) (colcon-python-setup-py),
# which cannot parse the SpecifierSet that setuptools makes of requires-python: hand it the
# plain string. setup() has already done its work when it returns, so nothing else sees this.
for obj in (dist, getattr(dist, "metadata", None)):
    spec = getattr(obj, "python_requires", None)
    if spec is not None and not isinstance(spec, str):
        obj.python_requires = str(spec)
