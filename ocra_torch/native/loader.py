"""Finding and loading the compiled kernel (``_kernel``, built by ``setup.py`` at install).

The library is the extension ``ocra_torch.native._kernel`` (C sources in ``csrc/``), located
without importing it (it is a plain shared library, called through ctypes). Nothing is
compiled here: where the install could not build it, or ``OCRA_NATIVE=0`` is set, the kernel is
unavailable, ``error()`` says why and how to fix it, and callers use the torch path.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import threading

import numpy as np

from .layout import kernel_layout

ENV_SWITCH = "OCRA_NATIVE"
MODULE = __name__.rpartition(".")[0] + "._kernel"
_REBUILD = "reinstall with a C compiler (gcc) present: pip install -e . (scripts/dev.sh does it)"

_LOCK = threading.Lock()
_LAYOUT_ROOM = 256  # ints for ocra_layout's answer; today's layout is kernel_layout(), 12 ints
_LIB: ctypes.CDLL | None = None
_ERROR: str | None = None

_dptr = ctypes.POINTER(ctypes.c_double)
_iptr = ctypes.POINTER(ctypes.c_int)
_c_int, _vp = ctypes.c_int, ctypes.c_void_p
# name: (restype, argtypes) of every function of the library's interface
_SIGNATURES = {
    "ocra_layout": (None, [_iptr]),
    "ocra_robot_size": (_c_int, []),
    "ocra_init": (_c_int, [_vp, _iptr, _dptr]),
    "ocra_eval": (None, [_vp, _c_int, _dptr, _dptr, _c_int, _dptr, _dptr, _dptr]),
    "ocra_eval_mt": (_c_int, [_vp, _c_int, _dptr, _dptr, _c_int, _dptr, _dptr, _dptr, _c_int]),
    "ocra_lbfgs": (None, [_vp, _c_int, _c_int, _dptr, _dptr, _dptr, _iptr, _dptr, _c_int, _iptr, _dptr, _iptr]),
    "ocra_warm_step": (None, [_vp, _dptr, _dptr, ctypes.c_double, _dptr, _dptr, _iptr, _dptr, _dptr, _dptr, _iptr]),
    "ocra_sweep": (_c_int, [_vp, _c_int, _c_int, _c_int, _dptr, _dptr, _dptr, _iptr, _dptr]),
    "ocra_track": (_c_int, [_vp, _c_int, _c_int, _c_int, _c_int, _iptr, _dptr, _dptr, _dptr, _dptr, _c_int, _iptr, _c_int,
                            ctypes.c_double, _iptr, _iptr, _dptr, _iptr, _dptr]),
    "ocra_viterbi": (_c_int, [_c_int, _c_int, _c_int, _dptr, _dptr, _dptr, _dptr, _iptr, _dptr, _c_int, _dptr, ctypes.c_double,
                              _iptr]),
    "ocra_peak_scalar": (None, [_c_int, _c_int, _dptr]),
    "ocra_peak_simd": (None, [_c_int, _c_int, _dptr]),
}


def disabled() -> bool:
    """True where ``OCRA_NATIVE=0`` switches the kernel off (read at every call)."""
    return os.environ.get(ENV_SWITCH, "1") == "0"


def kernel_path() -> str | None:
    """Path of the built library, or None where it was not built (found as the import system
    would find the extension module, without importing it)."""
    spec = importlib.util.find_spec(MODULE)
    return None if spec is None or not spec.has_location else spec.origin


def _load() -> ctypes.CDLL:
    path = kernel_path()
    if path is None:
        raise RuntimeError(f"the native kernel is not built (no {MODULE} extension); {_REBUILD}")
    try:
        lib = ctypes.CDLL(path)
        for name, (restype, argtypes) in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
    except (OSError, AttributeError) as exc:
        raise RuntimeError(f"cannot load the native kernel {path} ({exc}); rebuild it: {_REBUILD}") from exc
    want = kernel_layout()
    # room for a newer library's longer layout (it writes all of its own): a mismatch is then
    # this error, never a write past the buffer
    got = np.full(_LAYOUT_ROOM, -1, dtype=np.int32)
    lib.ocra_layout(got.ctypes.data_as(_iptr))
    if tuple(int(v) for v in got[: len(want)]) != want or got[len(want)] != -1:
        raise RuntimeError(
            f"the native kernel {path} is out of date (array layout {tuple(int(v) for v in got[got != -1])}, this package "
            f"expects {want}); "
            f"rebuild it: {_REBUILD}"
        )
    return lib


def library() -> ctypes.CDLL | None:
    """The loaded library, loaded on first use; None when unavailable (see :func:`error`)."""
    global _LIB, _ERROR
    if disabled():
        return None
    with _LOCK:
        if _LIB is None and _ERROR is None:
            try:
                _LIB = _load()
            except RuntimeError as exc:
                _ERROR = str(exc)
    return _LIB


def available() -> bool:
    """True where the kernel is built, loads, and is not switched off by ``OCRA_NATIVE=0``."""
    return library() is not None


def error() -> str | None:
    """Why the kernel is unavailable and how to fix that; None when it is available."""
    if disabled():
        return f"switched off by {ENV_SWITCH}=0 in the environment (unset it to use the native kernel)"
    library()
    return _ERROR


def require() -> ctypes.CDLL:
    """The library, or a RuntimeError saying why it is unavailable."""
    lib = library()
    if lib is None:
        raise RuntimeError(f"native kernel unavailable: {error()}")
    return lib


def dptr(a: np.ndarray | None):
    """A float64 array's data as ``double*`` (NULL for None)."""
    return None if a is None else a.ctypes.data_as(_dptr)


def iptr(a: np.ndarray):
    """An int32 array's data as ``int*``."""
    return a.ctypes.data_as(_iptr)
