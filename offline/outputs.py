"""What one retargeted input leaves on disk, and how a later run knows it is complete.

Per input, in its own folder ``OUT/<name>/``: ``<name>.npz`` and ``<name>.csv`` (the joint
trajectory, :mod:`ocra_torch.io.trajectory`), optionally ``<name>.rrd`` (rerun recording of the
human chain and the robot), ``<name>.png`` (joint angles and loss terms over time) and
``<name>_joint_states/`` (rosbag2 of sensor_msgs/JointState), and last ``<name>.summary.json``.

Every file is written atomically (temporary file, then rename), and the summary, which
lists the other files with the input's fingerprint and the settings, is written after all
of them: a run killed at any moment leaves either a complete set or no summary, and the
next run redoes exactly the inputs without a valid summary.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_text
from ..io.trajectory import write_csv, write_npz

SUMMARY_VERSION = 1


@dataclass(frozen=True)
class OutputConfig:
    csv: bool = True
    rrd: bool = True  # needs the viz extra (rerun-sdk)
    plot: bool = True  # needs the viz extra (matplotlib)
    bag: bool = False  # rosbag2 of sensor_msgs/JointState (needs the ros extra: rosbags)
    bag_storage: str = "mcap"  # mcap or sqlite3
    bag_topic: str = "/joint_states"


def fingerprint(path: str | Path) -> dict:
    """Content hash of an input file (or of every file in a bag folder) and its size."""
    p = Path(path)
    files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
    h = hashlib.sha256()
    size = 0
    for f in files:
        h.update(str(f.relative_to(p) if p.is_dir() else f.name).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
                size += len(block)
    return {"sha256": h.hexdigest(), "bytes": size}


def settings_digest(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


def output_name(path: str | Path, taken: set[str]) -> str:
    """A folder name for an input: its stem, made unique among ``taken``."""
    p = Path(path)
    stem = p.name if p.is_dir() else p.stem
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}_{k}", k + 1
    taken.add(name)
    return name


def summary_path(out_dir: Path, name: str) -> Path:
    return out_dir / name / f"{name}.summary.json"


def is_complete(out_dir: Path, name: str, fp: dict, digest: str) -> bool:
    """True when a previous run left a summary for this very input and these settings,
    and every file it lists is still there."""
    sp = summary_path(out_dir, name)
    try:
        s = json.loads(sp.read_text())
    except (OSError, ValueError):
        return False
    if s.get("version") != SUMMARY_VERSION or s.get("input_fingerprint") != fp or s.get("settings_digest") != digest:
        return False
    return all((sp.parent / f).exists() for f in s.get("files", {}).values())


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def clip_summary(result, clip, robot_name: str, mode: str) -> dict:
    tr = result.trajectory
    v = tr.valid
    pct = lambda a, q: _finite(float(np.percentile(a[v], q))) if v.any() else None  # noqa: E731
    return {
        "input": clip.path,
        "kind": clip.source,
        "robot": robot_name,
        "mode": mode,
        "frames": int(len(tr.t_s)),
        "valid_frames": int(v.sum()),
        "invalid_frames": result.invalid_frames,
        "unreachable_frames": result.unreachable_frames,
        "velocity_violations": result.velocity_violations,
        "velocity_clipped_frames": result.velocity_clipped_frames,
        "duration_s": float(clip.t_s[-1] - clip.t_s[0]) if len(clip.t_s) else 0.0,
        "solve_time_s": result.solve_time_s,
        "frames_per_s": _finite(result.frames_per_s),
        "loss_mean": _finite(float(np.mean(tr.loss[v]))) if v.any() else None,
        "loss_p95": pct(tr.loss, 95),
        "ee_error_median_m": pct(tr.ee_error_m, 50),
        "ee_error_p95_m": pct(tr.ee_error_m, 95),
        "eps_o_median": pct(tr.eps_o, 50),
        "notes": list(clip.notes),
        **{k: v for k, v in result.extra.items()},
    }


def write_outputs(out_dir: Path, name: str, model, clip, result, cfg: OutputConfig, summary: dict) -> dict:
    """Write every output of one input; the summary JSON last. Returns the summary."""
    folder = out_dir / name
    folder.mkdir(parents=True, exist_ok=True)
    tr = result.trajectory
    files = {"npz": write_npz(tr, folder / f"{name}.npz")}
    if cfg.csv:
        files["csv"] = write_csv(tr, folder / f"{name}.csv")
    if cfg.plot:
        from ..viz.plot import write_plot

        files["png"] = write_plot(tr, folder / f"{name}.png")
    if cfg.rrd:
        from ..viz.recording import write_rrd

        terms = {c: getattr(tr, c) for c in ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")}
        extra = None if clip.gripper_open is None else {"gripper_open": np.asarray(clip.gripper_open, dtype=np.float64)}
        files["rrd"] = write_rrd(
            folder / f"{name}.rrd", model, tr.t_s, tr.q_rad, human=result.targets, terms=terms, extra_scalars=extra
        )
    if cfg.bag:
        from .bag import write_joint_state_bag

        files["bag"] = write_joint_state_bag(
            folder / f"{name}_joint_states", tr.t_s, tr.joint_names, tr.q_rad, tr.valid, cfg.bag_topic, cfg.bag_storage
        )
    summary = dict(summary, files={k: os.path.relpath(p, folder) for k, p in files.items()}, version=SUMMARY_VERSION)
    text = json.dumps(summary, indent=2, sort_keys=True)
    atomic_write_text(summary_path(out_dir, name), text)
    return summary


def config_dict(cfg) -> dict:
    return asdict(cfg)
