"""Trajectory-level consistency: one IK branch along the clip, chosen among branch tracks.

Per-frame multi-start solves give candidate solutions per frame; picking each frame's best on
its own jumps between IK branches (elbow up / down, wrist flips) whenever two branches score
alike, and a warm start never leaves the basin it began in. ``sequence`` mode instead takes
each frame's candidates from branch tracks (``solvers.tracks``: keyframe multi-starts followed
forward and backward frame by frame, so a branch is available along the whole clip), then
:func:`select_path`: dynamic programming (Viterbi) over them. A frame costs its loss; a
transition costs ``w_speed`` times the mean squared joint speed as a fraction of the velocity
limit, plus ``w_violation`` per unit by which the fastest joint exceeds it (retime: ``w_time``
per second the step adds). The path of least total cost is both good and continuous. Its
timing (the jerk-limited tracking at the clip's clock, or the time-optimal retiming) is
``offline.retarget``'s last step.

Periodic joints (continuous ones, and revolute joints whose range spans 2 pi or more, like the
UR5's +-2 pi: ``model.branches``) are selected in one canonical turn, a step of those that can
pass the turn's edge (``crossable_joints``: half a turn of range or more beyond one) costed
modulo 2 pi, and along the path each takes, of its equivalent values within the limits, the
one nearest the frame before. The branch tracks compare them modulo 2 pi too (lanes a turn
apart are one branch).
Frames without a target (NaN) are gaps: the step across a gap may take the gap's time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import native
from ..command.jerk import JerkLimitConfig
from ..model.branches import nearest_equivalent, wrap_angle
from ..solvers.tracks import TrackConfig


@dataclass(frozen=True)
class SequenceConfig:
    w_speed: float = 1e-4  # per mean squared (speed / limit): a tie-breaker between near-equal branches
    w_violation: float = 1.0  # per unit of (speed / limit - 1) of the fastest joint, in the selection
    # 'source': keep the clip's clock (fast human motion is followed as fast as the robot can);
    # 'retime': keep each frame's best pose and stretch the time between frames where the
    # robot needs longer than the human took (the output clock then runs slower than the clip's).
    timing: str = "source"
    w_time: float = 0.03  # retime: loss units per second of added time, in the selection
    # retime: no step faster than at the clip's clock (the clip only stretches); False: the
    # time-optimal clock, which also speeds up where the person moved slower than the robot can
    retime_pace: bool = False
    # retime: the retimed path then tracked jerk-limited on its new clock (``command``), so the
    # output keeps the jerk limits too: TOPP-RA limits velocity and acceleration only, and its
    # acceleration switches between frames (jerk RMS 1,000-12,000 rad/s^3 on the shared clips).
    # Off by default: the tracking lags that path, mean loss 1.5x (rx200) / 2.0x (panda) the
    # per-frame best instead of 1.00x / 1.03x (docs/offline.md)
    retime_jerk: bool = False
    # the per-frame candidates: keyframe multi-starts tracked forward and backward (solvers.tracks)
    tracks: TrackConfig = TrackConfig()
    # the limits of the output motion (scales of the URDF velocity and the robot YAML's acceleration
    # and jerk; command.jerk.JerkLimitConfig, as live): the branch choice's speed costs, the
    # retiming and the jerk-limited tracking all use them
    command: JerkLimitConfig = JerkLimitConfig()

    def __post_init__(self) -> None:
        if self.timing not in ("source", "retime"):
            raise ValueError(f"timing must be 'source' or 'retime', got {self.timing!r}")


def select_path(
    cand_q: np.ndarray,
    cand_loss: np.ndarray,
    t_s: np.ndarray,
    v_max: np.ndarray,
    continuous: np.ndarray,
    cfg: SequenceConfig = SequenceConfig(),
    q_prev: np.ndarray | None = None,
    t_prev: float | None = None,
) -> np.ndarray:
    """Viterbi over candidates ``(T, K, dof)`` with losses ``(T, K)``; returns ``(T,)`` indices.

    ``q_prev`` / ``t_prev``: the committed state before this chunk, which the first
    transition is costed from. Rows whose losses are all non-finite are gaps (index -1).
    ``continuous`` joints step modulo 2 pi; a joint with a limited range of a full turn or more
    is given here in one canonical turn (``branches.canonical``) and unwrapped afterwards.
    The kernel's ``ocra_viterbi`` runs it where built; :func:`_select_path_numpy` is the definition.
    """
    if native.available():  # the same recursion in the kernel (csrc/viterbi.c), ~1 us a frame
        weights = {"w_speed": cfg.w_speed, "w_violation": cfg.w_violation, "w_time": cfg.w_time}
        return native.viterbi(cand_q, cand_loss, t_s, v_max, continuous, weights, cfg.timing == "retime", q_prev, t_prev)
    return _select_path_numpy(cand_q, cand_loss, t_s, v_max, continuous, cfg, q_prev, t_prev)


def _select_path_numpy(cand_q, cand_loss, t_s, v_max, continuous, cfg, q_prev, t_prev) -> np.ndarray:
    """:func:`select_path` in numpy: the definition the kernel is tested against, and the fallback."""
    T, K, _ = cand_q.shape
    finite = np.isfinite(cand_loss)
    idx = np.flatnonzero(finite.any(axis=1))  # the valid frames, in order
    choice = np.full(T, -1, dtype=np.int64)
    if not len(idx):
        return choice
    cost = np.where(finite[idx], cand_loss[idx], np.inf)  # (V, K)
    q = cand_q[idx]
    acc = cost[0].copy()
    if q_prev is not None and t_prev is not None and np.isfinite(q_prev).all():
        acc = acc + transition_costs(np.asarray(q_prev)[None, None], q[:1], np.array([t_s[idx[0]] - t_prev]), v_max, continuous, cfg)[0, 0]
    trans = transition_costs(q[:-1], q[1:], np.diff(t_s[idx]), v_max, continuous, cfg)  # (V-1, K, K)
    back = np.empty((len(idx), K), dtype=np.int64)
    cols = np.arange(K)
    for v in range(1, len(idx)):
        total = acc[:, None] + trans[v - 1]
        back[v] = b = total.argmin(axis=0)
        acc = total[b, cols] + cost[v]
    pick = int(np.argmin(acc))
    for v in range(len(idx) - 1, -1, -1):
        choice[idx[v]] = pick
        pick = back[v, pick] if v else pick
    return choice


def transition_costs(
    qa: np.ndarray, qb: np.ndarray, dt_s: np.ndarray, v_max: np.ndarray, continuous: np.ndarray, cfg: SequenceConfig
) -> np.ndarray:
    """The cost of each step from candidates ``qa`` (S, Ka, dof) to ``qb`` (S, Kb, dof) over ``dt_s``
    (S,): ``(S, Ka, Kb)``. Source timing: ``w_speed`` x the mean squared joint speed as a fraction of
    its limit, plus ``w_violation`` per unit the fastest joint exceeds it; retime: ``w_time`` per
    second the step adds beyond ``dt_s``."""
    d = qb[:, None, :, :] - qa[:, :, None, :]
    d = np.where(continuous, wrap_angle(d), d)
    dt = np.maximum(dt_s, 1e-9)[:, None, None, None]
    speed = np.abs(d) / (v_max * dt)
    over = np.maximum(speed.max(-1) - 1.0, 0.0)
    if cfg.timing == "retime":  # the cost of a step is the time it adds
        return cfg.w_time * over * dt[..., 0]
    return cfg.w_speed * (speed**2).mean(-1) + cfg.w_violation * over


def unwrap_path(
    q_rad: np.ndarray, periodic: np.ndarray, q_prev: np.ndarray | None = None,
    lower: np.ndarray | None = None, upper: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Periodic joints: add multiples of 2 pi so each valid step is the shortest one that stays
    within ``lower`` / ``upper`` (default unlimited)."""
    q = q_rad.copy()
    if not np.any(periodic):
        return q
    lo = np.full(q.shape[-1], -np.inf) if lower is None else lower
    hi = np.full(q.shape[-1], np.inf) if upper is None else upper
    ref = q_prev
    for t in range(len(q)):
        if not np.isfinite(q[t]).all():
            continue
        if ref is not None and np.isfinite(ref).all():
            q[t] = nearest_equivalent(q[t], ref, periodic, lo, hi)
        ref = q[t]
    return q
