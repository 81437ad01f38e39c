"""Native CPU kernel: FK + loss + analytic gradient, the multi-start L-BFGS and the sequence
sweeps, in C (``csrc/``), float64 on the CPU.

The C sources are compiled at install (``pip install -e .``; ``setup.py`` builds the extension
``ocra_torch.native._kernel`` with ``-O3 -march=native``, or ``$OCRA_NATIVE_CFLAGS`` in place of
``-march=native``) and loaded here with ctypes; the robot and the loss are passed as data, so
one library serves every robot. Where the install had no C compiler the build is skipped,
``available()`` is False, ``error()`` says why, and every caller uses the torch path (set
``OCRA_NATIVE=0`` to force that at run time).

Why: on a CPU the loss and gradient of one configuration is a few thousand floating-point
operations, which the tensor paths spend far more time dispatching than computing (a
microsecond or more per operation); here one call evaluates any number of configurations,
16 at a time in SIMD registers, split over persistent C worker threads.

Modules: ``layout`` (the array layouts, mirroring ``csrc/ocra.h``), ``loader`` (finding
and loading the library), ``objective`` (one robot and loss: evaluate, lbfgs, sweep, the
one-configuration evaluators, the branch tracks), ``viterbi`` (the branch choice of sequence
mode), ``peak`` (the CPU's peak rate), ``chunks`` (work over threads).
"""

from __future__ import annotations

from .layout import TARGET_FIELDS, TARGET_SIZE, TARGET_SLICES, TERM_FIELDS, lbfgs_params, target_array, target_vector
from .loader import available, error, kernel_path, library
from .objective import NativeObjective, SingleEval, WarmStep, objective_for
from .peak import peak_rate
from .viterbi import viterbi

__all__ = [
    "TARGET_FIELDS",
    "TARGET_SIZE",
    "TARGET_SLICES",
    "TERM_FIELDS",
    "NativeObjective",
    "SingleEval",
    "WarmStep",
    "available",
    "error",
    "kernel_path",
    "lbfgs_params",
    "library",
    "objective_for",
    "peak_rate",
    "target_array",
    "target_vector",
    "viterbi",
]
