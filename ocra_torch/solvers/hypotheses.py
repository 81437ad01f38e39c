"""Live multi-hypothesis search: K other IK branches tracked beside a stream's warm solve.

A warm-started per-frame solver follows the branch it started in (elbow up or down, wrist
flipped, a redundant arm's null-space posture) even when another branch fits the operator's
arm far better: on the shared clips the warm solution ends worse than the per-frame best on
28 % (rx200) and 45 % (panda) of frames, and a branch is only ever chosen on the first frame.

:class:`HypothesisSearch` keeps ``num_hypotheses`` other solutions and moves every one of them
on with the stream: each frame, all of them are warm-solved against the new target in one
batched L-BFGS call (a few iterations each: they converge over the frames, as the warm solve
does), and one slot (the worst, or one that fell into the branch of another or of the warm
solution) is re-seeded at a random configuration within the limits, so new branches keep being
found. :meth:`HypothesisSearch.update` says when a hypothesis has been better than the warm
solution by ``margin_abs + margin_rel * loss`` for ``hold_frames`` frames in a row: the stream
then moves to it (the :class:`~ocra_torch.retargeter.Retargeter` swaps the two; its jerk-limited command
generator moves the command there within the joint limits, never in a jump).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .. import native
from ..loss.terms import LossConfig
from ..model.branches import periodic_mask, wrap_angle
from ..model.robot import RobotModel
from ..targets.human import HumanFrames
from .lbfgs import LbfgsConfig, lbfgs_multistart, resolve_backend
from .reparam import START_MARGIN, Reparam


@dataclass(frozen=True)
class HypothesisConfig:
    """The live multi-hypothesis search (``RetargeterConfig.hypotheses``; None turns it off)."""

    # Measured on the shared clips (1,224 frames, live at 30 Hz; python bench/hypotheses.py,
    # docs/solvers.md): frames whose solution is worse than the per-frame best by > 1e-4,
    # rx200 / panda: 27.6 / 45.4 % without the search, 0.3 / 2.9 % with these and
    # hold_per_travel 0 (before the panda's workspace map: 8 hypotheses 1.9 / 4.3 %, 12 with
    # 20 iterations 1.3 / 4.0 %, against 0.8 / 3.1 % with 12 and 30).
    num_hypotheses: int = 12  # other branches tracked beside the warm solution
    max_iter: int = 30  # L-BFGS iterations per hypothesis and frame
    # a hypothesis must beat the warm solution's loss by margin_abs + margin_rel * loss ...
    margin_abs: float = 5e-5
    margin_rel: float = 0.0
    hold_frames: int = 1  # ... on this many frames in a row before the stream moves to it ...
    # ... and for this multiple of the time the move takes at the URDF joint velocities (a far
    # branch must stay better for longer than the trip there takes: the command is off the
    # target on the way); 0: hold_frames alone
    # Without it (0) the stream moved 42 / 96 times on the clips and the commanded hand ended
    # farther from the target (median 74 -> 111 / 82 -> 291 mm); on the built-in demo it
    # oscillated between branches (rx200 EE median 34 -> 588 mm).
    hold_per_travel: float = 1.0
    # a re-seeded slot converges over this many frames before it may be re-seeded for being the worst
    explore_frames: int = 8
    same_branch_rad: float = 0.05  # two solutions closer than this (max over joints) are one branch
    seed: int = 0  # seeds the re-seeding starts: same stream, same result
    # "auto": the native kernel where it is built, else no search (the torch L-BFGS costs tens of
    # milliseconds a frame for the 12 hypotheses); "native"; "torch" (any machine, slow)
    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.num_hypotheses < 1 or self.max_iter < 1 or self.hold_frames < 1 or self.explore_frames < 1:
            raise ValueError(
                "HypothesisConfig: num_hypotheses, max_iter, hold_frames and explore_frames must be >= 1, got "
                f"{self.num_hypotheses}, {self.max_iter}, {self.hold_frames}, {self.explore_frames}"
            )
        if self.backend not in ("auto", "native", "torch"):
            raise ValueError(f"HypothesisConfig: backend must be 'auto', 'native' or 'torch', got {self.backend!r}")
        if not (self.margin_abs >= 0 and self.margin_rel >= 0 and self.same_branch_rad > 0 and self.hold_per_travel >= 0):
            raise ValueError(
                "HypothesisConfig: margin_abs, margin_rel and hold_per_travel must be >= 0 and same_branch_rad > 0, got "
                f"{self.margin_abs}, {self.margin_rel}, {self.hold_per_travel}, {self.same_branch_rad}"
            )


@dataclass(frozen=True)
class HypothesisUpdate:
    """One frame of the search: the best hypothesis, and whether the stream should move to it."""

    q_rad: np.ndarray | None  # (dof,) the best hypothesis, within the limits (None: none finite)
    loss: float  # its loss (inf when none is finite)
    switch: bool  # better than the warm solution by the margin for hold_frames frames: move there


def search_runs(cfg: HypothesisConfig | None) -> bool:
    """Whether a search with ``cfg`` runs on this machine (``backend="auto"`` needs the native kernel)."""
    return cfg is not None and (cfg.backend != "auto" or native.available())


class HypothesisSearch:
    """The other branches of one stream (state: the hypotheses and the run of better frames)."""

    def __init__(self, model: RobotModel, loss: LossConfig, cfg: HypothesisConfig = HypothesisConfig()) -> None:
        self.cfg = cfg
        self._model = model.to(dtype=torch.float64, device="cpu")
        self._loss = loss
        self._lbfgs = LbfgsConfig(num_starts=cfg.num_hypotheses, max_iter=cfg.max_iter, restart_every=0, check_every=1,
                                  backend=cfg.backend)  # fmt: skip
        self._native = resolve_backend(self._lbfgs, self._model) == "native"
        self._obj = native.objective_for(self._model, loss) if self._native else None
        self._rp = Reparam(self._model)
        self._lo, self._hi = self._model.lower_np, self._model.upper_np
        self._v = self._model.velocity_np
        self._periodic = periodic_mask(self._model)
        self._gen = torch.Generator().manual_seed(cfg.seed)
        self.reset()

    def reset(self) -> None:
        """Forget the stream: random hypotheses, no branch move counted."""
        self.seed()
        self.switches = 0

    def seed(self, q_rad: np.ndarray | None = None) -> None:
        """New hypotheses (a new stream segment): ``q_rad`` ``(k, dof)`` first (e.g. a
        multi-start's other solutions), the rest random. The count of branch moves stays."""
        K, n = self.cfg.num_hypotheses, self._model.dof
        h = self._random(K)
        if q_rad is not None and len(q_rad):
            q_rad = np.asarray(q_rad, dtype=np.float64).reshape(-1, n)[:K]
            h[: len(q_rad)] = np.minimum(np.maximum(q_rad, self._lo), self._hi)
        self._q = h
        self._f = np.full(K, math.inf)
        self._age = np.zeros(K, dtype=np.int64)  # frames since each slot was (re-)seeded
        self._better_run = 0
        self._better_s = 0.0

    def _random(self, k: int) -> np.ndarray:
        """``(k, dof)`` uniform within the limits (``RobotModel.random_q``)."""
        return self._model.random_q(k, self._gen).numpy()

    def _step(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``|a - b|`` per joint, rows of ``a`` ``(k, dof)`` against ``b`` ``(dof,)``; full-turn
        joints compared modulo 2 pi."""
        d = a - b
        return np.abs(np.where(self._periodic, wrap_angle(d), d))

    def _distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Max joint distance between rows of ``a`` ``(k, dof)`` and ``b`` ``(dof,)``."""
        return self._step(a, b).max(-1)

    def _solve(self, target: HumanFrames, tgt: np.ndarray) -> None:
        """Warm-solve every hypothesis against ``target`` (packed: ``tgt`` (13,)), in place."""
        if self._native:
            z0 = self._rp.z(self._q, START_MARGIN)[None]
            z, f, _ = self._obj.lbfgs(tgt[None], z0, [], None, self._lbfgs, threads=1)
            q = self._rp.q(z[0])
            f = f[0]
        else:
            r = lbfgs_multistart(self._model, target, self._loss, self._lbfgs,
                                 warm=torch.from_numpy(self._q)[None], return_all=True)  # fmt: skip
            q = r.q_all[0].numpy()
            f = r.loss_all[0].numpy()
        self._q = np.minimum(np.maximum(q, self._lo), self._hi)
        self._f = np.where(np.isfinite(f), f, math.inf)

    def update(self, target: HumanFrames, tgt: np.ndarray, q_warm_rad: np.ndarray, f_warm: float,
               dt_s: float = 1.0 / 30.0) -> HypothesisUpdate:  # fmt: skip
        """One frame: move the hypotheses on to ``target`` (float64 CPU, batch shape ``()``;
        ``tgt``: its packed 13 floats), compare them with the warm solution ``q_warm_rad`` (loss
        ``f_warm``) and re-seed one slot. ``dt_s``: the time since the last frame."""
        self._solve(target, tgt)
        f = self._f
        # one slot explores: a hypothesis in the warm solution's branch or in a better one's, else the worst
        same = self._distance(self._q, q_warm_rad) < self.cfg.same_branch_rad
        order = np.argsort(f)
        for i, a in enumerate(order):
            if not same[a] and i and np.any(self._distance(self._q[order[:i]], self._q[a]) < self.cfg.same_branch_rad):
                same[a] = True
        b = int(order[0]) if not same[order[0]] else -1
        if b < 0:
            cand = np.flatnonzero(~same)
            b = int(cand[np.argmin(f[cand])]) if len(cand) else -1
        q_best = None if b < 0 or not math.isfinite(f[b]) else self._q[b].copy()
        f_best = math.inf if q_best is None else float(f[b])
        better = q_best is not None and (
            not math.isfinite(f_warm) or f_best < f_warm - (self.cfg.margin_abs + self.cfg.margin_rel * abs(f_warm))
        )
        self._better_run = self._better_run + 1 if better else 0
        self._better_s = self._better_s + max(dt_s, 0.0) if better else 0.0
        switch = self._better_run >= self.cfg.hold_frames
        if switch and self.cfg.hold_per_travel > 0:
            travel_s = float(np.max(self._step(q_best, q_warm_rad) / self._v))
            switch = self._better_s >= self.cfg.hold_per_travel * travel_s
        if switch:  # the warm solution becomes a hypothesis in its place
            self._q[b], self._f[b] = q_warm_rad, f_warm
            self._better_run, self._better_s = 0, 0.0
            self.switches += 1
        self._age += 1
        redo = np.flatnonzero(same)
        if not len(redo):  # no duplicate: the worst of the slots that had time to converge
            grown = [int(a) for a in order[::-1] if self._age[a] >= self.cfg.explore_frames and a != b]
            redo = grown[:1]
        if len(redo):
            slot = int(redo[0])
            self._q[slot] = self._random(1)[0]
            self._f[slot] = math.inf
            self._age[slot] = 0
        return HypothesisUpdate(q_best, f_best, switch)

    @property
    def native(self) -> bool:
        """True where the search runs on the native kernel (it then reads only the packed target)."""
        return self._native

    @property
    def q_rad(self) -> np.ndarray:
        """``(K, dof)`` the hypotheses now (a copy)."""
        return self._q.copy()
