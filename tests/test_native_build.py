"""The native kernel's build and loading: built by the install (setup.py) whenever it is not
switched off, its array layouts those of the C header, clear errors where it is missing, stale
or switched off, and the build's retry without libmvec. Nothing here compiles."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ocra_torch import native
from ocra_torch.native import layout, loader
from ocra_torch.loss.objective import fk_targets
from ocra_torch.robots import load_robot

REPO = Path(__file__).resolve().parents[1]
CSRC = REPO / "ocra_torch" / "native" / "csrc"
switched_off = pytest.mark.skipif(loader.disabled(), reason="OCRA_NATIVE=0: the native kernel is switched off")


@switched_off
def test_kernel_is_built_and_loads_unless_switched_off():
    """A missing or broken build must fail here, not pass silently on the torch fallback."""
    assert native.available(), f"the native kernel is unavailable: {native.error()}"
    assert native.error() is None
    path = Path(native.kernel_path())
    assert path.is_file() and path.parent == Path(native.__file__).parent and path.name.startswith("_kernel.")


def test_switched_off_by_the_environment():
    code = (
        "from ocra_torch import native\n"
        "from ocra_torch.robots import load_robot\n"
        "from ocra_torch.solvers.lbfgs import LbfgsConfig, resolve_backend\n"
        "print(native.available())\n"
        "print(resolve_backend(LbfgsConfig(), load_robot('rx200')[0]))\n"
        "print(native.error())\n"
    )
    env = {**os.environ, "OCRA_NATIVE": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True)
    available, backend, why = out.stdout.strip().splitlines()
    assert (available, backend) == ("False", "torch")
    assert "OCRA_NATIVE=0" in why and "unset" in why


def _header_defines() -> dict[str, int]:
    text = (CSRC / "ocra.h").read_text()
    return {m[1]: int(m[2]) for m in re.finditer(r"^#define (\w+) (\d+)\b", text, re.M)}


def _fields(defines: dict[str, int], prefix: str, extra: tuple[str, ...]) -> tuple[str, ...]:
    """Field names of one layout in the header, ordered by their offsets (``extra``: not fields)."""
    items = [(v, k[len(prefix) :].lower()) for k, v in defines.items() if k.startswith(prefix) and k[len(prefix) :] not in extra]
    assert [v for v, _ in sorted(items)] == list(range(len(items))), f"{prefix}* offsets are not 0..n-1"
    return tuple(name for _, name in sorted(items))


def test_python_layout_mirrors_the_c_header():
    d = _header_defines()
    assert d["TGT_SIZE"] == layout.TARGET_SIZE == 13
    for name, macro in (("p_shoulder_m", "TGT_SHOULDER"), ("p_elbow_m", "TGT_ELBOW"), ("p_hand_m", "TGT_HAND"), ("quat_hand_xyzw", "TGT_QUAT")):
        assert layout.TARGET_SLICES[name].start == d[macro]
    assert _fields(d, "TERM_", ()) == layout.TERM_FIELDS and d["TERMS_SIZE"] == len(layout.TERM_FIELDS)
    assert _fields(d, "RIP_", ("HEADER",)) == layout.ROBOT_INT_HEADER and d["RIP_HEADER"] == len(layout.ROBOT_INT_HEADER)
    assert _fields(d, "RDP_", ("HEADER",)) == layout.ROBOT_FLOAT_HEADER and d["RDP_HEADER"] == len(layout.ROBOT_FLOAT_HEADER)
    assert _fields(d, "LIP_", ("SIZE", "PRED_ONLY")) == layout.LBFGS_INTS and d["LIP_SIZE"] == d["LIP_PRED_ONLY"] == len(layout.LBFGS_INTS)
    assert _fields(d, "LDP_", ("SIZE",)) == layout.LBFGS_FLOATS and d["LDP_SIZE"] == len(layout.LBFGS_FLOATS)
    assert d["LAYOUT_SIZE"] == len(layout.kernel_layout())


@switched_off
def test_built_library_reports_the_header_layout():
    """The loaded library was built from the current header (else it must be rebuilt)."""
    got = np.zeros(len(layout.kernel_layout()), dtype=np.int32)
    native.library().ocra_layout(loader.iptr(got))
    assert tuple(got) == layout.kernel_layout()


def test_target_array_places_every_field_at_its_slice():
    model, _ = load_robot("panda")
    t = fk_targets(model, model.random_q(6, torch.Generator().manual_seed(1)).reshape(2, 3, -1))
    a = native.target_array(t)
    assert a.shape == (2, 3, 13) and a.dtype == np.float64
    for name, width in layout.TARGET_FIELDS:
        np.testing.assert_array_equal(a[..., layout.TARGET_SLICES[name]], getattr(t, name).numpy())
        assert getattr(t, name).shape[-1] == width
    row = t[1][2]
    v = native.target_vector(row.p_shoulder_m.tolist(), row.p_elbow_m.tolist(), row.p_hand_m.tolist(), row.quat_hand_xyzw.tolist())
    np.testing.assert_array_equal(v, a[1, 2])


def test_lbfgs_params_follow_the_layout():
    from ocra_torch.solvers.lbfgs import LbfgsConfig

    cfg = LbfgsConfig(max_iter=17, history=5, check_every=3, gtol=2e-9, c1=3e-4)
    ip, dp = native.lbfgs_params(cfg, n_restarts=2)
    assert ip.dtype == np.int32 and dp.dtype == np.float64
    assert dict(zip(layout.LBFGS_INTS, ip.tolist())) == {"max_iter": 17, "history": 5, "check_every": 3, "n_restarts": 2}
    assert dict(zip(layout.LBFGS_FLOATS, dp.tolist()))["gtol"] == 2e-9 and dp[layout.LBFGS_FLOATS.index("c1")] == 3e-4


@pytest.fixture
def fresh_loader(monkeypatch):
    """The loader as in a new process (nothing loaded, no error yet), restored afterwards."""
    monkeypatch.delenv("OCRA_NATIVE", raising=False)
    monkeypatch.setattr(loader, "_LIB", None)
    monkeypatch.setattr(loader, "_ERROR", None)
    return monkeypatch


def test_missing_build_says_how_to_fix_it(fresh_loader):
    fresh_loader.setattr(loader, "kernel_path", lambda: None)
    assert not native.available()
    assert "not built" in native.error() and "pip install -e ." in native.error()
    with pytest.raises(RuntimeError, match="not built"):
        native.objective_for(load_robot("rx200")[0], load_robot("rx200")[1].loss)


def test_unloadable_library_says_how_to_fix_it(fresh_loader, tmp_path):
    bad = tmp_path / "_kernel.so"
    bad.write_bytes(b"not a shared library")
    fresh_loader.setattr(loader, "kernel_path", lambda: str(bad))
    assert not native.available()
    assert "cannot load" in native.error() and str(bad) in native.error() and "pip install -e ." in native.error()


@switched_off
def test_stale_library_is_refused(fresh_loader):
    """A library built from older sources (another layout) is not used."""
    fresh_loader.setattr(loader, "kernel_layout", lambda: (14, *layout.kernel_layout()[1:]))
    assert not native.available()
    assert "out of date" in native.error() and "pip install -e ." in native.error()


def _run_setup_py(monkeypatch) -> dict:
    """setup()'s keyword arguments, with setup() itself stubbed out (no build)."""
    import setuptools

    got: dict = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: got.update(kw))
    monkeypatch.chdir(REPO)
    exec(compile((REPO / "setup.py").read_text(), "setup.py", "exec"), {"__name__": "__main__"})
    return got


def test_setup_builds_every_c_file_as_an_optional_extension(monkeypatch):
    monkeypatch.delenv("OCRA_NATIVE_CFLAGS", raising=False)
    (ext,) = _run_setup_py(monkeypatch)["ext_modules"]
    assert ext.name == loader.MODULE == "ocra_torch.native._kernel" and ext.optional
    rel = lambda paths: {str(p.relative_to(REPO)) for p in paths}  # noqa: E731
    assert set(ext.sources) == rel(CSRC.glob("*.c")) and set(ext.depends) == rel(CSRC.glob("*.h"))
    assert "-march=native" in ext.extra_compile_args and "mvec" in ext.libraries
    monkeypatch.setenv("OCRA_NATIVE_CFLAGS", "-march=x86-64-v3 -mtune=generic")
    (ext,) = _run_setup_py(monkeypatch)["ext_modules"]
    assert "-march=native" not in ext.extra_compile_args
    assert {"-march=x86-64-v3", "-mtune=generic", "-O3"} <= set(ext.extra_compile_args)


def test_build_retries_without_libmvec_where_it_does_not_link(monkeypatch):
    from setuptools.command.build_ext import build_ext
    from setuptools.dist import Distribution
    from setuptools.errors import CompileError, LinkError

    got = _run_setup_py(monkeypatch)
    (ext,) = got["ext_modules"]
    tried = []

    def fake_build(self, e):  # the base class's build: no libmvec on this machine
        tried.append((list(e.libraries), list(e.define_macros)))
        if "mvec" in e.libraries:
            raise LinkError("/usr/bin/ld: cannot find -lmvec")

    monkeypatch.setattr(build_ext, "build_extension", fake_build)
    got["cmdclass"]["build_ext"](Distribution()).build_extension(ext)
    assert tried == [(["mvec", "m"], []), (["m"], [("OCRA_NO_MVEC", None)])]

    def broken(self, e):  # both builds fail: the error reaches setuptools (optional: install without the kernel)
        tried.append(list(e.libraries))
        raise CompileError("syntax error")

    monkeypatch.setattr(build_ext, "build_extension", broken)
    (ext,) = _run_setup_py(monkeypatch)["ext_modules"]
    tried.clear()
    with pytest.raises(CompileError):
        got["cmdclass"]["build_ext"](Distribution()).build_extension(ext)
    assert tried == [["mvec", "m"], ["m"]]
