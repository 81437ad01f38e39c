# All metadata (name, version, dependencies, packages, console scripts) lives in pyproject.toml.
# This file exists for colcon (ament_python needs a setup.py), adds the ROS 2 package files (the
# ament index marker, package.xml, launch files and the per-robot parameter files; a pip install
# puts them under <prefix>/share as well, where they do no harm) and builds the native kernel.
#
# The native kernel (ocra_torch/native/csrc) is a plain C shared library loaded with ctypes, built
# as the extension ocra_torch.native._kernel. It is optional: without a C compiler the install
# still succeeds and every caller uses the torch path (ocra_torch.native.error() says why).
# OCRA_NATIVE_CFLAGS replaces -march=native (e.g. "-march=x86-64-v3" for a portable build).
import os
import shlex
from glob import glob

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.errors import CompileError, LinkError

PACKAGE = "ocra_torch"
CSRC = "ocra_torch/native/csrc"
# libmvec (glibc's vector math) for the vectorised loops; without it, OCRA_NO_MVEC (scalar math)
NO_MVEC = ("OCRA_NO_MVEC", None)


def kernel_extension() -> Extension:
    arch = shlex.split(os.environ.get("OCRA_NATIVE_CFLAGS", "-march=native"))
    return Extension(
        "ocra_torch.native._kernel",
        sources=[f"{CSRC}/{name}.c" for name in ("robot", "eval", "lbfgs", "viterbi", "pool", "peak")],
        depends=[f"{CSRC}/{name}.h" for name in ("ocra", "eval_lanes", "vecmath")],
        extra_compile_args=[
            "-O3", *arch, "-std=c99", "-pthread", "-fno-math-errno", "-fopenmp-simd",
            # sin and cos apart: fused into a scalar sincos they do not vectorise
            "-fno-builtin-sin", "-fno-builtin-cos",
            "-fvisibility=hidden",  # only the OCRA_API functions are exported
            "-fno-wrapv", "-g0",  # undo Python's CFLAGS: wrapping ints and debug info
        ],  # fmt: skip
        extra_link_args=["-pthread"],
        libraries=["mvec", "m"],
        optional=True,  # no compiler: the install goes on, and the torch path is used
    )


class BuildKernel(build_ext):
    """``build_ext`` that, where the kernel does not build with libmvec, builds it again
    without (``-DOCRA_NO_MVEC``: the same loops with scalar math calls)."""

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except (CompileError, LinkError) as exc:
            if "mvec" not in ext.libraries:
                raise
            print(f"warning: {ext.name} did not build ({exc}); trying again without libmvec (OCRA_NO_MVEC: scalar math)")
            ext.libraries = [lib for lib in ext.libraries if lib != "mvec"]
            ext.define_macros = [*ext.define_macros, NO_MVEC]
            super().build_extension(ext)


dist = setup(
    ext_modules=[kernel_extension()],
    cmdclass={"build_ext": BuildKernel},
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
