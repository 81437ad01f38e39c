"""03 - a BVH mocap clip -> a robot joint trajectory, with the offline API (`ocra retarget` from Python).

The steps `ocra retarget` runs for each input, one clip at a time: read the clip (one arm in
robot axes, metres), retarget every frame at once, write the trajectory (.npz, .csv, and with
the viz extra a rerun .rrd and a .png plot) and its summary JSON into ``OUT/<clip name>/``.
For many files, resumable and in parallel, call ``ocra_torch.offline.runner.run_batch``
(exactly the command) instead.

    .venv/bin/python examples/03_offline_from_bvh.py CLIP.bvh --out DIR [--robot rx200]
        [--mode sequence|multistart|per-frame] [--timing source|retime] [--max-frames N] [--no-rrd] [--no-plot]
"""

from __future__ import annotations

import argparse
import importlib.util
from dataclasses import replace
from pathlib import Path

from ocra_torch.offline.inputs import load_clip
from ocra_torch.offline.outputs import OutputConfig, clip_summary, write_outputs
from ocra_torch.offline.retarget import MODES, RetargetConfig, retarget_clip
from ocra_torch.offline.sequence import SequenceConfig
from ocra_torch.robots import load_robot


def num(x: float | None, spec: str = ".4g", scale: float = 1.0) -> str:
    """A number of the summary, or '-' where it has none (e.g. no valid frame)."""
    return "-" if x is None else format(scale * x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clip", help="a BVH file (also works: .csv / .npz keypoint tables, a rosbag2, a video)")
    ap.add_argument("--out", required=True, help="output folder; the clip's files go to OUT/<clip name>/")
    ap.add_argument("--robot", default="rx200", help="built-in robot name or robot YAML (default rx200)")
    ap.add_argument("--side", default="right", choices=("right", "left"), help="which arm of the recording")
    ap.add_argument("--mode", default="sequence", choices=MODES,
                    help="sequence (default: one IK branch, within the joint-velocity limits), multistart, per-frame")
    ap.add_argument("--timing", default="source", choices=("source", "retime"),
                    help="sequence mode: keep the clip's clock (default) or stretch it where the robot is slower")
    ap.add_argument("--max-frames", type=int, default=None, help="retarget only the first N frames")
    ap.add_argument("--no-rrd", action="store_true", help="no rerun recording")
    ap.add_argument("--no-plot", action="store_true", help="no PNG plot")
    args = ap.parse_args(argv)
    if args.max_frames is not None and args.max_frames < 1:
        ap.error("--max-frames must be at least 1")

    model, cfg = load_robot(args.robot)
    # The reader is picked by the file type; BVH units (cm), up axis and joint names
    # (Bandai-Namco, CMU, Mixamo) are detected or set with InputConfig fields.
    clip = load_clip(args.clip, side=args.side)
    if args.max_frames is not None:
        n = args.max_frames
        clip = replace(clip, t_s=clip.t_s[:n], frames=clip.frames[:n])
    print(f"{clip.path}: {clip.n_frames} frames of the {args.side} arm ({clip.t_s[-1] - clip.t_s[0]:.2f} s)")

    rcfg = RetargetConfig(mode=args.mode, sequence=SequenceConfig(timing=args.timing))
    result = retarget_clip(model, clip.t_s, clip.frames, cfg.loss, rcfg)  # normalises, then solves every frame

    name = Path(args.clip).stem
    summary = clip_summary(result, clip, model.name, args.mode)
    # The .rrd needs rerun-sdk and the .png matplotlib (the viz extra); without them, skip both.
    viz = all(importlib.util.find_spec(m) is not None for m in ("rerun", "matplotlib"))
    if not viz and not (args.no_rrd and args.no_plot):
        print("  (no .rrd / .png: the viz extra is not installed: pip install 'ocra-torch[viz]')")
    outputs = OutputConfig(rrd=viz and not args.no_rrd, plot=viz and not args.no_plot)
    summary = write_outputs(Path(args.out), name, model, clip, result, outputs, summary)  # summary JSON last

    print(f"robot {model.name}, mode {args.mode}" + (f", timing {args.timing}" if args.mode == "sequence" else ""))
    print(f"  frames            {summary['frames']} ({summary['valid_frames']} valid, "
          f"{summary['unreachable_frames']} beyond reach)")
    print(f"  loss              mean {num(summary['loss_mean'])}, p95 {num(summary['loss_p95'])}")
    print(f"  EE error          median {num(summary['ee_error_median_m'], '.1f', 1e3)} mm, "
          f"p95 {num(summary['ee_error_p95_m'], '.1f', 1e3)} mm")
    print(f"  velocity          {summary['velocity_violations']} steps above a URDF joint-velocity limit")
    print(f"  acceleration      {summary['acceleration_violations']} frames above a joint-acceleration limit")
    if "time_stretch" in summary:
        print(f"  time stretch      {summary['time_stretch']:.2f}x (the robot's clock against the clip's)")
    if "lag_s" in summary:
        print(f"  lag               {summary['lag_s']:.2f} s behind the chosen poses (the robot is slower than the person)")
    print(f"  solve             {summary['solve_time_s']:.2f} s ({num(summary['frames_per_s'], '.0f')} frames/s)")
    folder = Path(args.out) / name
    for kind, rel in sorted(summary["files"].items()):
        print(f"  {kind:4s} {folder / rel}")
    print(f"  summary {folder / (name + '.summary.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
