"""The suite's ``quality`` section: how often a multi-start ends in a worse basin than the best one known.

For each workload (the motion clips normalised onto the robot, random reachable targets) and
each loss kind, the "best" loss of a frame is the lowest of: a 256-start solve of that frame
(the home pose and 255 random in-limit starts, restarts on) and every solver's own result.
A frame counts as a local minimum for a solver when its final loss exceeds that best by more
than ``gap`` (1e-4). Solvers:

- ``reference_slsqp``: the reference's SLSQP (reference loss only), warm-started along each
  clip from the home pose; on random targets a cold solve from the home pose (maxiter 50);
- ``k1``, ``k8``, ``k32``: our batched multi-start L-BFGS with K starts (the home pose and K-1
  random starts), ``iters`` iterations with restarts every ``restart_every``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from ..targets.human import HumanFrames
from ..loss.terms import LossConfig
from ..parity.inputs import reference_args
from ..model.robot import RobotModel
from ..solvers.lbfgs import LbfgsConfig, lbfgs_multistart

GAP = 1e-4


def _cat(parts: list[HumanFrames]) -> HumanFrames:
    return HumanFrames(*(torch.cat([getattr(p, f) for p in parts]) for f in ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")), parts[0].side)


def multistart_chunked(model: RobotModel, targets: HumanFrames, cfg: LbfgsConfig, loss: LossConfig,
                       chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """``(q (T, dof), loss (T,))``: multi-start L-BFGS per frame (the home pose and
    ``cfg.num_starts - 1`` random in-limit starts), ``chunk`` frames per batched solve."""
    home = model.home_q()[None]
    qs, fs = [], []
    for a in range(0, len(targets), chunk):
        t = targets[a : a + chunk].to(dtype=model.dtype, device=model.device)
        r = lbfgs_multistart(model, t, loss, cfg, seeds=home)
        qs.append(r.q_rad.detach().to("cpu", torch.float64))
        fs.append(r.terms.total.detach().to("cpu", torch.float64))
    return torch.cat(qs).numpy(), torch.cat(fs).numpy()


def multistart_losses(model: RobotModel, targets: HumanFrames, loss: LossConfig, k: int, iters: int, restart_every: int,
                      backend: str, chunk: int, seed: int = 0) -> np.ndarray:
    """``(T,)`` final loss per frame of :func:`multistart_chunked` with ``k`` starts."""
    cfg = LbfgsConfig(num_starts=k, max_iter=iters, restart_every=restart_every, backend=backend, seed=seed)
    return multistart_chunked(model, targets, cfg, loss, chunk)[1]


def _reference_losses(ref, segments: list[HumanFrames], warm: bool, q_home: np.ndarray) -> np.ndarray:
    out = []
    for seg in segments:
        q = q_home.copy()
        for i in range(len(seg)):
            r = ref.solve(reference_args(seg[i]), q, warm=warm and i > 0)
            if r.accepted and warm:
                q = r.q_rad
            out.append(r.loss)
    return np.array(out)


def bench_local_minima(
    models: dict[str, tuple[RobotModel, LossConfig]],
    workloads: dict[str, list[HumanFrames]],
    ks=(1, 8, 32),
    best_of: int = 256,
    iters: int = 300,
    restart_every: int = 15,
    ref=None,
    backend: str = "auto",
    chunk: int = 512,
) -> dict:
    """``models``: loss kind -> the robot model it runs on and the loss weights (the reference
    loss on the reference's chain with its weights, see ``bench.run.reference_chain_model``; same
    landmarks, so the same targets).
    ``workloads``: name -> list of target sequences (clips; or one batch of random targets).
    Returns per workload, loss kind and solver the fraction of local-minimum frames."""
    out: dict = {"gap": GAP, "best_of": best_of, "iterations": iters, "restart_every": restart_every, "workloads": {}}
    for wname, segments in workloads.items():
        targets = _cat(segments)
        w: dict = {"frames": len(targets)}
        for kind, (model, loss) in models.items():
            lc = replace(loss, kind=kind)
            finals = {f"k{k}": multistart_losses(model, targets, lc, k, iters, restart_every, backend, chunk) for k in ks}
            if ref is not None and kind == "reference":
                finals["reference_slsqp"] = _reference_losses(ref, segments, wname != "random", model.home_q_np())
            best = multistart_losses(model, targets, lc, best_of, iters, restart_every, backend, max(8, chunk * 8 // best_of))
            for v in finals.values():
                best = np.minimum(best, v)
            w[kind] = {name: {"frac_local_min": float((v > best + GAP).mean()), "loss_median": float(np.median(v))}
                       for name, v in finals.items()}
            w[kind]["best_loss_median"] = float(np.median(best))
        out["workloads"][wname] = w
    return out


def local_minima_targets(qres: dict) -> list[dict]:
    out = []
    for wname, w in qres["workloads"].items():
        v = w["exact"].get("k8")
        if v is not None:
            out.append({"target": f"K=8 local-minimum frames <= 1% ({wname}, exact loss)", "value": v["frac_local_min"],
                        "limit": 0.01, "met": v["frac_local_min"] <= 0.01})
    return out
