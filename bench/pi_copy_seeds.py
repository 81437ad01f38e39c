"""Sequence mode on a robot with full-turn joints against its one-turn copy, over several random
seeds (``python bench/pi_copy_seeds.py [--robot ur5] [--seeds 4] [--motion-dir DIR]``;
docs/benchmarks.md, "ur5 +-pi copy").

``ocra bench --motion`` compares the ur5's offline joint travel with that of its +-pi copy
(``bench.motion.pi_copy``: the same poses, one joint value each) at one seed. Both solve with
random starts (the keyframe multi-starts and the branch tracks' fresh lanes), drawn over ranges
that differ between the two robots, so two solves of one clip differ by chance as well. This
runs both at ``--seeds`` seeds (the multi-start's ``seed`` and the tracks' ``seed_value``) on
every clip and prints, per clip and seed, the joint travel of each and their ratio, and per seed
the ratio over all clips: the spread to read the motion bench's single-seed ratio against.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch


def seed_config(seed: int):
    from ocra_torch.offline.retarget import RetargetConfig

    cfg = RetargetConfig()
    tracks = replace(cfg.sequence.tracks, seed_value=seed)
    return replace(cfg, multistart=replace(cfg.multistart, seed=seed), sequence=replace(cfg.sequence, tracks=tracks))


def travels(robot: str, motion_dir: Path, seeds: int) -> dict[str, list[tuple[float, float]]]:
    """``{clip: [(travel, copy's travel) per seed]}`` in rad, sequence mode's default timing."""
    from ocra_torch.bench.motion import joint_travel, pi_copy, read_clips
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets, retarget_targets
    from ocra_torch.robots import load_robot

    model, rcfg = load_robot(robot, dtype=torch.float64)
    copy = pi_copy(robot)
    if copy is None:
        raise SystemExit(f"{robot} has no joint with a full turn of range: nothing to compare")
    continuous = ~model.bounded.cpu().numpy()
    out: dict[str, list[tuple[float, float]]] = {}
    for clip, t_s, frames in read_clips(motion_dir, None):
        targets, valid = prepare_targets(model, frames, RetargetConfig(), t_s)
        row = []
        for seed in range(seeds):
            cfg = seed_config(seed)
            a = retarget_targets(model, t_s, targets, valid, rcfg.loss, cfg).trajectory.q_rad
            b = retarget_targets(copy, t_s, targets, valid, rcfg.loss, cfg).trajectory.q_rad
            row.append((joint_travel(a, continuous), joint_travel(b, continuous)))
        out[clip] = row
    return out


def main(argv: list[str] | None = None) -> None:
    from ocra_torch.bench.workloads import default_motion_dir

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="ur5")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--motion-dir", type=Path, default=None, help="BVH clips (default: the shared motion clips)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    res = travels(args.robot, args.motion_dir or default_motion_dir(), args.seeds)
    for clip, row in res.items():
        print(f"{clip}: " + ", ".join(f"seed {s}: {a:.1f} / {b:.1f} rad = {a / b:.2f}x" for s, (a, b) in enumerate(row)))
    tot = np.array([[sum(r[s][k] for r in res.values()) for k in (0, 1)] for s in range(args.seeds)])
    ratios = [a / b for row in res.values() for a, b in row]
    print("all clips: " + ", ".join(f"seed {s}: {a:.1f} / {b:.1f} rad = {a / b:.3f}x" for s, (a, b) in enumerate(tot)))
    print(f"per clip and seed: {min(ratios):.2f}x to {max(ratios):.2f}x the copy's travel, median {np.median(ratios):.2f}x")


if __name__ == "__main__":
    main()
