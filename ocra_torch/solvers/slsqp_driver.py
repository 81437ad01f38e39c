"""SciPy's SLSQP for a bound-constrained problem, driven with less per-call overhead.

``scipy.optimize.minimize(method="SLSQP", jac=True, bounds=...)`` wraps the objective in
``MemoizeJac`` and ``ScalarFunction`` and validates bounds and constraints on every call:
about 0.2 ms per solve and 0.05 ms per evaluation, comparable to the whole loss + gradient
of a small arm. ``slsqp_bounded`` runs the same compiled SLSQP iteration
(``scipy.optimize._slsqplib.slsqp``, SciPy >= 1.16) with the same state, workspace and call
sequence as ``scipy.optimize._slsqp_py._minimize_slsqp`` does for bounds and no other
constraints, so its iterates, result, exit mode, iteration and evaluation counts are the same
as ``minimize``'s, bit for bit (``tests/test_slsqp_driver.py`` checks it). Where SciPy lacks that
entry point, it calls ``minimize`` itself.

The reverse-communication loop: SLSQP updates ``x`` in place and asks for the loss
(``mode == 1``) or the gradient (``mode == -1``) at it, or stops (any other mode). The loss and
gradient come from one call, cached for the last ``x`` (what ``MemoizeJac`` does).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

try:  # SciPy >= 1.16: the C port of SLSQP with a state dictionary
    from scipy.optimize._slsqplib import slsqp as _slsqp_kernel

    _slsqp_kernel.__call__  # noqa: B018
except ImportError:  # older SciPy: fall back to minimize
    _slsqp_kernel = None

EXIT_MESSAGES = {
    -1: "Gradient evaluation required (g & a)",
    0: "Optimization terminated successfully",
    1: "Function evaluation required (f & c)",
    2: "More equality constraints than independent variables",
    3: "More than 3*n iterations in LSQ subproblem",
    4: "Inequality constraints incompatible",
    5: "Singular matrix E in LSQ subproblem",
    6: "Singular matrix C in LSQ subproblem",
    7: "Rank-deficient equality constraint subproblem HFTI",
    8: "Positive directional derivative for linesearch",
    9: "Iteration limit reached",
}


@dataclass(frozen=True)
class SlsqpRun:
    x: np.ndarray
    fun: float
    status: int
    nit: int
    nfev: int

    @property
    def success(self) -> bool:
        return self.status == 0

    @property
    def message(self) -> str:
        return EXIT_MESSAGES.get(self.status, f"exit mode {self.status}")


def lean_driver_available() -> bool:
    return _slsqp_kernel is not None


def slsqp_bounded(
    fun_and_grad: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    maxiter: int,
    ftol: float,
    lean: bool = True,
) -> SlsqpRun:
    """Minimise ``fun_and_grad`` (returns loss and gradient) within ``[lower, upper]`` (``+-inf``
    where unbounded) from ``x0``; ``lean=False`` (or no lean entry point) goes through ``minimize``."""
    x = np.clip(np.asarray(x0, dtype=np.float64).reshape(-1), lower, upper)
    if not lean or _slsqp_kernel is None:
        return _via_minimize(fun_and_grad, x, lower, upper, maxiter, ftol)
    n = x.shape[0]
    xl = np.where(np.isfinite(lower), lower, np.nan).astype(np.float64)
    xu = np.where(np.isfinite(upper), upper, np.nan).astype(np.float64)
    state = {
        "acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0, "h3": 0.0, "h4": 0.0,
        "t": 0.0, "t0": 0.0, "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0, "reset": 0, "iter": 0,
        "itermax": int(maxiter), "line": 0, "m": 0, "meq": 0, "mode": 0, "n": n,
    }  # fmt: skip
    indices = np.zeros(max(2 * n + 2, 1), dtype=np.int32)
    # SciPy's workspace size for m = meq = 0, topped up as it does when there are no inequalities.
    buffer = np.zeros(max(n * (n + 1) // 2 + 8 * n * n + 35 * n + 28 + 2 * n * (n + 1), 1), dtype=np.float64)
    mult = np.zeros(max(1, 2 * n + 2), dtype=np.float64)
    C = np.zeros((1, n), dtype=np.float64, order="F")
    d = np.zeros(1, dtype=np.float64)

    f_eval, g_eval = fun_and_grad(x.copy())
    f_eval, g_eval = float(f_eval), np.atleast_1d(np.asarray(g_eval, dtype=np.float64))
    x_eval = x.copy()
    nfev = 1
    fx, g = f_eval, g_eval
    while True:
        _slsqp_kernel(state, fx, g, C, d, x, mult, xl, xu, buffer, indices)
        mode = state["mode"]
        if mode == 1 or mode == -1:
            if not np.array_equal(x, x_eval):
                f_eval, g_eval = fun_and_grad(x.copy())
                f_eval, g_eval = float(f_eval), np.atleast_1d(np.asarray(g_eval, dtype=np.float64))
                x_eval = x.copy()
                nfev += mode == 1  # SciPy counts loss evaluations; a gradient at a new x re-evaluates uncounted
            if mode == 1:
                fx = f_eval
            else:
                g = g_eval
        else:
            break
    return SlsqpRun(x, fx, int(mode), int(state["iter"]), nfev)


def _via_minimize(fun_and_grad, x, lower, upper, maxiter, ftol) -> SlsqpRun:
    from scipy.optimize import Bounds, minimize

    res = minimize(
        fun_and_grad, x, jac=True, method="SLSQP", bounds=Bounds(lower, upper, keep_feasible=True),
        options={"maxiter": maxiter, "ftol": ftol},
    )  # fmt: skip
    return SlsqpRun(np.asarray(res.x, dtype=np.float64), float(res.fun), int(res.status), int(res.nit), int(res.nfev))
