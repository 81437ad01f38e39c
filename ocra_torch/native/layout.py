"""The layouts of the arrays passed to the C kernel, mirroring ``csrc/ocra.h`` once.

Targets: ``TARGET_SIZE`` float64 per frame (``TGT_*``): shoulder, elbow, hand positions (m, robot
root frame), hand quaternion x y z w: the layout of ``HumanFrames.packed()``. Terms: ``TERM_*``
per configuration. Robot and loss: an int header (``RIP_*``) and a float header of loss weights
(``RDP_*``) before the per-frame arrays. L-BFGS: an int and a float parameter array (``LIP_*``,
``LDP_*``). :func:`kernel_layout` is what ``ocra_layout`` in the C library must report; the
loader refuses a library that reports anything else.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..targets.human import PACKED_SIZE, PACKED_SLICES

# The target layout is HumanFrames.packed()'s (ocra_torch.targets.human): TGT_SHOULDER, TGT_ELBOW,
# TGT_HAND, TGT_QUAT; TARGET_SLICES["p_hand_m"] == slice(6, 9)
TARGET_SIZE = PACKED_SIZE
TARGET_SLICES: dict[str, slice] = dict(sorted(PACKED_SLICES.items(), key=lambda item: item[1].start))
TARGET_FIELDS: tuple[tuple[str, int], ...] = tuple((name, sl.stop - sl.start) for name, sl in TARGET_SLICES.items())
# a configuration's terms outputs (TERM_*): the loss terms and the EE-to-hand distance (m)
TERM_FIELDS = ("eps_s", "eps_o", "eps_ee", "ee_m")
ROBOT_INT_HEADER = ("nf", "nth", "dof", "m", "identity", "has_cee", "reference")  # RIP_*
ROBOT_FLOAT_HEADER = ("alpha", "beta", "gamma", "k", "p")  # RDP_*
LBFGS_INTS = ("max_iter", "history", "check_every", "n_restarts")  # LIP_*
LBFGS_FLOATS = ("c1", "backtrack", "ftol_rel", "ftol_abs", "gtol", "initial_step", "restart_progress")  # LDP_*
# the live warm step's outputs (WARM_*): the loss at the solver's solution, then the loss and terms at
# that solution clipped into the limits, then the loss and terms at the previous solution (NaN: none)
WARM_FIELDS = ("f_solution", "loss", *TERM_FIELDS, "prev_loss", *(f"prev_{name}" for name in TERM_FIELDS))
# the branch choice's weights (VIT_*): offline.sequence.SequenceConfig's of the same names
VITERBI_WEIGHTS = ("w_speed", "w_violation", "w_time")


def kernel_layout() -> tuple[int, ...]:
    """The constants ``ocra_layout`` reports (its order: ``LAYOUT_SIZE`` in ocra.h)."""
    starts = tuple(TARGET_SLICES[name].start for name in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw"))
    return (
        TARGET_SIZE, *starts, len(TERM_FIELDS), len(ROBOT_INT_HEADER), len(ROBOT_FLOAT_HEADER), len(LBFGS_INTS), len(LBFGS_FLOATS),
        len(WARM_FIELDS), len(VITERBI_WEIGHTS),
    )  # fmt: skip


def pack(names: Sequence[str], values: Mapping[str, float], dtype) -> np.ndarray:
    """``values`` in the order of ``names`` (one of the headers above), every name required."""
    missing = set(names) ^ set(values)
    if missing:
        raise KeyError(f"kernel layout {names}: missing or unknown fields {sorted(missing)}")
    return np.array([values[n] for n in names], dtype=dtype)


def target_vector(p_shoulder_m, p_elbow_m, p_hand_m, quat_hand_xyzw, out: np.ndarray | None = None) -> np.ndarray:
    """One frame's target fields (sequences of 3, 3, 3, 4 floats) as the kernel's ``(TARGET_SIZE,)``."""
    out = np.empty(TARGET_SIZE) if out is None else out
    for (name, _), value in zip(TARGET_FIELDS, (p_shoulder_m, p_elbow_m, p_hand_m, quat_hand_xyzw)):
        out[TARGET_SLICES[name]] = value
    return out


def target_array(target) -> np.ndarray:
    """A ``HumanFrames`` of any batch shape as the kernel's targets ``(..., TARGET_SIZE)``, float64
    on the CPU (``HumanFrames.packed()``)."""
    return target.packed()


def lbfgs_params(cfg, n_restarts: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An ``LbfgsConfig`` as the kernel's parameter arrays ``(ip (LIP_SIZE,) int32, dp (LDP_SIZE,))``."""
    ints = {"max_iter": cfg.max_iter, "history": cfg.history, "check_every": cfg.check_every, "n_restarts": n_restarts}
    return pack(LBFGS_INTS, ints, np.int32), pack(LBFGS_FLOATS, {n: getattr(cfg, n) for n in LBFGS_FLOATS}, np.float64)
