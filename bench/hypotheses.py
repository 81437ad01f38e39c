"""The live multi-hypothesis search on the shared clips, with and without it
(``python bench/hypotheses.py [--robots rx200,panda] [--motion-dir DIR | --demo]``; docs/solvers.md).

Each clip (``--demo``: the built-in demo motion, 8 s at 30 Hz, as ``ocra demo`` makes it),
normalised onto the robot as ``ocra retarget`` does it but without the input filter, runs
through a ``Retargeter`` (no input filter either: every run solves the targets the per-frame
best solved) at the clip's clock (the default jerk-limited command) with the search off, at its defaults
and with ``hold_per_travel=0`` (a move as soon as a branch is better by the margin). Per robot: the share of frames whose solution is worse than the
per-frame best (``bench.motion.run_best``: 64-start L-BFGS with restarts, and every run's own
solution) by more than 1e-4,
the branch moves, the commanded EE error and the frame time.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

SETTINGS = {"off": None, "defaults": {}, "hold_per_travel=0": {"hold_per_travel": 0.0}}
GAP = 1e-4


def run_robot(name: str, motion_dir: Path | None) -> list[dict]:
    from ocra_torch import native
    from ocra_torch.app.demo import motion_to_frames
    from ocra_torch.bench.motion import MotionBenchConfig, read_clips, run_best
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets
    from ocra_torch.retargeter import Retargeter, RetargeterConfig
    from ocra_torch.robots import load_robot
    from ocra_torch.solvers.hypotheses import HypothesisConfig
    from ocra_torch.targets.motion import demo_arm_motion

    model, cfg = load_robot(name)
    obj = native.objective_for(model, cfg.loss)
    if motion_dir is None:
        demo = demo_arm_motion(fps=30.0, duration_s=8.0)
        sources = [(demo.t_s, motion_to_frames(demo))]
    else:
        sources = [(t_s, frames) for _, t_s, frames in read_clips(motion_dir)]
    clips = []
    for t_s, frames in sources:
        targets, valid = prepare_targets(model, frames, RetargetConfig(filter=None), t_s)
        _, best = run_best(model, targets, valid, cfg.loss, MotionBenchConfig())  # 64 starts per frame
        clips.append((t_s, targets, valid, np.where(np.isfinite(best), best, np.inf)))
    runs = {}
    for label, setting in SETTINGS.items():
        hyp = None if setting is None else HypothesisConfig(**setting)
        f_sol, ee, ms, moves = [], [], [], 0
        for t_s, targets, valid, best in clips:
            rt = Retargeter(model, cfg.loss, RetargeterConfig(hypotheses=hyp, filter=None))
            rt.warm_up()
            f = np.full(len(targets), np.nan)
            for k in np.flatnonzero(valid):
                r = rt.solve(targets[int(k)], float(t_s[k]))
                if r.ok:
                    f[k] = obj.evaluate(r.q_solution_rad[None], targets[int(k)].packed())[0][0]
                    ee.append(r.ee_error_m)
                    ms.append(r.solve_time_s * 1e3)
            moves += rt.switches
            f_sol.append(f)
        runs[label] = (f_sol, ee, ms, moves)
    # the best known per frame: the multi-start's, or any run's own solution
    bests = [np.fmin(c[3], np.fmin.reduce([runs[lab][0][i] for lab in runs])) for i, c in enumerate(clips)]
    rows = []
    for label, (f_sol, ee, ms, moves) in runs.items():
        f = np.concatenate(f_sol)
        b = np.concatenate(bests)
        ok = np.isfinite(f)
        rows.append({
            "robot": name, "search": label, "worse": float((f[ok] > b[ok] + GAP).mean()), "moves": moves,
            "ee_median_mm": 1e3 * float(np.median(ee)), "ee_mean_mm": 1e3 * float(np.mean(ee)), "frame_median_ms": float(np.median(ms)),
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    from ocra_torch.bench.workloads import default_motion_dir

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="rx200,panda")
    p.add_argument("--motion-dir", type=Path, default=None)
    p.add_argument("--demo", action="store_true", help="the built-in demo motion instead of the clips")
    args = p.parse_args(argv)
    motion_dir = None if args.demo else (args.motion_dir or default_motion_dir())
    if motion_dir is not None and not motion_dir.is_dir():
        raise SystemExit(f"no motion clips at {motion_dir}: pass --motion-dir DIR (a folder of .bvh files)")
    torch.set_num_threads(1)
    print("| robot | search | solution worse than per-frame best | branch moves | commanded EE error median / mean | frame median |")
    print("|---|---|---|---|---|---|")
    for name in args.robots.split(","):
        for r in run_robot(name, motion_dir):
            print(f"| {r['robot']} | {r['search']} | {100 * r['worse']:.1f} % | {r['moves']} | {r['ee_median_mm']:.0f} / "
                  f"{r['ee_mean_mm']:.0f} mm | {r['frame_median_ms']:.2f} ms |")  # fmt: skip


if __name__ == "__main__":
    main()
