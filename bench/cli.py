"""``ocra bench``: the parsed options (defined in ``ocra_torch.app.cli``) to a run, its printout and files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .config import SUITE, BenchConfig


def cmd_bench(args: argparse.Namespace) -> int:
    """``--offline``, ``--quality`` and ``--motion`` run their own measurement; otherwise the chosen sections."""
    if args.offline:
        return _bench_offline(args)
    if args.quality:
        return _bench_quality(args)
    if getattr(args, "motion", None):
        return _bench_motion(args)
    from .run import run_bench

    if args.sections:
        sections = tuple(args.sections.split(","))
    else:
        sections = SUITE if args.compare_reference else BenchConfig.sections
    batch_sizes = tuple(int(b) for b in args.batch_sizes.split(","))
    cfg = BenchConfig(
        robots=tuple(args.robots.split(",")),
        device=args.device,
        batch_sizes=batch_sizes,
        stream_frames=args.frames,
        cold_frames=args.cold_frames,
        sections=sections,
        compare_reference=args.compare_reference,
        live_repeats=args.repeats,
        live_pause_ms=args.live_pause_ms,
        offline_frames=args.offline_frames,
        offline_chunk=args.offline_chunk,
        quality_random=args.quality_random,
        quality_clip_frames=args.quality_clip_frames,
        best_of=args.best_of,
        motion_dir=args.motion_dir,
        backend=args.backend,
        fk_batch_sizes=batch_sizes,
    )
    run_bench(cfg, json_path=args.json, markdown_path=args.markdown)
    return 0


def _bench_offline(args: argparse.Namespace) -> int:
    from .offline_modes import bench_modes

    motion = getattr(args, "motion", None) or getattr(args, "motion_dir", None)
    clips = sorted(Path(motion).glob("*.bvh")) if motion else []
    if motion and not clips:
        raise FileNotFoundError(f"{motion}: no .bvh clips for --offline")
    r = bench_modes(tuple(args.robots.split(",")), clips, args.device)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2))
    return 0


def _bench_quality(args: argparse.Namespace) -> int:
    from .quality import QualityConfig, format_markdown, run_quality

    cfg = QualityConfig(
        robots=tuple(args.robots.split(",")),
        stream_frames=args.frames,
        clips=not args.no_clips,
        motion_dir=args.motion_dir,
        clip_frames=args.quality_clip_frames,
        best_of=args.best_of,
        backend=args.backend,
    )
    results = run_quality(cfg)
    md = format_markdown(results)
    print(md.split("### Targets", 1)[-1].strip() if "### Targets" in md else "")
    return _write_results(args, results, md)


def _write_results(args: argparse.Namespace, results: dict, md: str) -> int:
    """``--json`` and ``--markdown`` (default: beside the JSON) of a section's results."""
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    md_path = args.markdown or (str(Path(args.json).with_suffix(".md")) if args.json else None)
    if md_path:
        Path(md_path).write_text(md)
    return 0


def _bench_motion(args: argparse.Namespace) -> int:
    """``--motion DIR``: fidelity per clip and robot (``bench/motion.py``); prints the tables."""
    from .motion import MotionBenchConfig, format_markdown, run_motion_bench

    if not Path(args.motion).is_dir():
        raise FileNotFoundError(f"{args.motion}: not a folder (--motion takes a folder of .bvh clips)")
    cfg = MotionBenchConfig(
        robots=tuple(r for r in args.motion_robots.split(",") if r),
        max_frames=args.motion_frames,
        best_of=args.motion_best_of,
        backend=args.backend,
    )
    results = run_motion_bench(args.motion, cfg, echo=lambda s: print(s, flush=True))
    md = format_markdown(results)
    print(md)
    return _write_results(args, results, md)
