"""What one retargeted input leaves on disk, and how a later run knows it is complete.

Per input, in its own folder ``OUT/<name>/``: ``<name>.npz`` and ``<name>.csv`` (the joint
trajectory, :mod:`ocra_torch.io.trajectory`), optionally ``<name>.rrd`` (rerun recording of the
human chain and the robot), ``<name>.png`` (joint angles and loss terms over time) and
``<name>_joint_states/`` (rosbag2 of sensor_msgs/JointState), and last ``<name>.summary.json``.
The recording and the plot cost more than the solve of a short clip: by default
(:class:`OutputConfig` ``None``) they are written for a run of one input and skipped in a batch
of several (:meth:`OutputConfig.resolved`).

Every file is written atomically (temporary file, then rename), and the summary, which
lists the other files with the input's fingerprint and the settings, is written after all
of them: a run killed at any moment leaves either a complete set or no summary, and the
next run redoes exactly the inputs without a valid summary.

Each folder belongs to one input: its manifest ``OUT/<name>/ocra_input.json`` (written when
the folder is claimed, before anything else) holds the input's resolved path, size, mtime
and, once read, its content hash. :func:`plan_folder` picks every input's folder by it:
the folder that names this input, else a fresh ``<stem>``, ``<stem>_2``, ... that no other
input owns; a folder that belongs to another input (or to nothing this project wrote) is
never written into.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_text
from ..io.trajectory import write_csv, write_npz

SUMMARY_VERSION = 1
MANIFEST = "ocra_input.json"
MANIFEST_VERSION = 1


@dataclass(frozen=True)
class OutputConfig:
    csv: bool = True
    # The views: None (auto) writes them for a run of one input and skips them in a batch of
    # several, where they would cost more than the solves (resolved(); docs/offline.md).
    rrd: bool | None = None  # needs the viz extra (rerun-sdk)
    plot: bool | None = None  # needs the viz extra (matplotlib)
    bag: bool = False  # rosbag2 of sensor_msgs/JointState (needs the ros extra: rosbags)
    bag_storage: str = "mcap"  # mcap or sqlite3
    bag_topic: str = "/joint_states"

    def resolved(self, n_inputs: int) -> OutputConfig:
        """These outputs for a run of ``n_inputs`` inputs: an auto (None) ``rrd`` / ``plot`` is on
        for a single input and off for more."""
        single = n_inputs <= 1
        return replace(self, rrd=single if self.rrd is None else self.rrd, plot=single if self.plot is None else self.plot)

    def kinds(self) -> frozenset[str]:
        """The files these outputs write, by their key in a summary's ``files`` (auto counts as off)."""
        on = {"csv": self.csv, "png": self.plot, "rrd": self.rrd, "bag": self.bag}
        return frozenset({"npz", *(k for k, v in on.items() if v)})


# OutputConfig fields that only say which files to write: not part of the settings digest, so a
# run asking for fewer files skips an input that has more, and one asking for more redoes it
# (is_complete).
OUTPUT_SWITCHES = ("csv", "rrd", "plot", "bag")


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


def output_stem(path: str | Path) -> str:
    p = Path(path)
    return p.name if p.is_dir() else p.stem


# ---------------------------------------------------------------- which folder is whose


def input_identity(path: str | Path) -> dict:
    """The identity a folder's manifest records: resolved path, size in bytes, newest mtime."""
    p = Path(path).resolve()
    files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
    stats = [f.stat() for f in files]
    return {
        "input": str(p),
        "bytes": sum(st.st_size for st in stats),
        "mtime_ns": max((st.st_mtime_ns for st in stats), default=0),
    }


def read_manifest(folder: Path) -> dict | None:
    try:
        m = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and isinstance(m.get("input"), str) else None


def write_manifest(folder: Path, identity: dict, fp: dict | None = None) -> None:
    m = dict(identity, manifest_version=MANIFEST_VERSION)
    if fp is not None:
        m["sha256"] = fp["sha256"]
    atomic_write_text(folder / MANIFEST, json.dumps(m, indent=2, sort_keys=True))


def _legacy_summary(folder: Path) -> dict | None:
    """The summary of a folder written before manifests existed."""
    try:
        s = json.loads(summary_path(folder.parent, folder.name).read_text())
    except (OSError, ValueError):
        return None
    return s if isinstance(s, dict) and isinstance(s.get("input"), str) else None


def folder_owner(folder: Path) -> str | None:
    """The resolved input path a folder belongs to (manifest, else an older run's summary)."""
    m = read_manifest(folder)
    if m is not None:
        return m["input"]
    s = _legacy_summary(folder)
    return None if s is None else str(Path(s["input"]).resolve())


class FolderTaken(ValueError):
    """An output folder that belongs to another input."""


_NUMBERED = re.compile(r"^(?P<stem>.+)_(?P<k>\d+)$")


def folder_index(out_dir: Path) -> dict[str, list[tuple[int, str]]]:
    """The folders of ``out_dir`` by the stem they could be named after: ``clip`` and
    ``clip_2`` under ``clip`` (``clip_2`` also under ``clip_2``). Listed once per run."""
    index: dict[str, list[tuple[int, str]]] = {}
    try:
        entries = [e for e in out_dir.iterdir() if e.is_dir() and not e.is_symlink()]
    except FileNotFoundError:
        return index
    for e in entries:
        index.setdefault(e.name, []).append((1, e.name))
        m = _NUMBERED.match(e.name)
        if m:
            index.setdefault(m["stem"], []).append((int(m["k"]), e.name))
    return index


def _candidates(index: dict, stem: str) -> list[str]:
    """Existing folder names ``stem`` or ``stem_N``, in order of N."""
    return [n for _, n in sorted(index.get(stem, ()))]


def _moved_here(folder: Path, ident: dict, path: Path) -> bool:
    """A folder whose input is gone from its recorded path and had this input's content."""
    m = read_manifest(folder)
    if m is not None:
        if Path(m["input"]).exists() or m.get("bytes") != ident["bytes"] or "sha256" not in m:
            return False
        return m["sha256"] == fingerprint(path)["sha256"]
    s = _legacy_summary(folder)
    if s is None or Path(s["input"]).exists():
        return False
    fp = s.get("input_fingerprint") or {}
    return fp.get("bytes") == ident["bytes"] and fp == fingerprint(path)


def _is_free(folder: Path) -> bool:
    """No such folder yet, or an empty one (it holds nobody's results)."""
    if not folder.exists() and not folder.is_symlink():
        return True
    return folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir())


def plan_folder(out_dir: Path, path: str | Path, taken: set[str], index: dict | None = None) -> tuple[str, bool]:
    """The name of ``path``'s output folder in ``out_dir`` and whether to adopt it.

    In order: a folder whose manifest names this input; one that an older run (a summary,
    no manifest) wrote for it, or whose input moved away with the same content (adopt: its
    manifest is rewritten for this input); else the first free ``<stem>``, ``<stem>_2``, ...
    Names in ``taken`` (this run's) are passed over and the chosen one is added. Reads only;
    ``index`` is :func:`folder_index` of ``out_dir`` (listed here when not given)."""
    p = Path(path)
    me = str(p.resolve())
    stem = output_stem(p)
    index = folder_index(out_dir) if index is None else index
    names = [n for n in _candidates(index, stem) if n not in taken]
    manifests = {n: read_manifest(out_dir / n) for n in names}
    choice = next(((n, False) for n in names if manifests[n] is not None and manifests[n]["input"] == me), None)
    if choice is None:
        choice = next(((n, True) for n in names if manifests[n] is None and folder_owner(out_dir / n) == me), None)
    if choice is None:
        ident = input_identity(p)
        choice = next(((n, True) for n in names if _moved_here(out_dir / n, ident, p)), None)
    k = 1
    while choice is None:
        name = stem if k == 1 else f"{stem}_{k}"
        k += 1
        if name not in taken and _is_free(out_dir / name):
            choice = (name, False)
    taken.add(choice[0])
    return choice


def check_folder(folder: Path, path: str | Path, adopt: bool = False) -> None:
    """Raise FolderTaken unless ``folder`` may hold ``path``'s results: it is free, its
    manifest names ``path``, or ``adopt`` (see :func:`plan_folder`)."""
    if adopt or _is_free(folder):
        return
    m = read_manifest(folder)
    if m is not None and m["input"] == str(Path(path).resolve()):
        return
    who = f"it belongs to {m['input']}" if m is not None else f"it has no {MANIFEST} naming this input"
    raise FolderTaken(f"{folder}: output folder of another input ({who}); nothing was written there")


def claim_folder(folder: Path, path: str | Path, fp: dict, adopt: bool = False) -> None:
    """Create ``folder`` if needed and record ``path`` (identity and content hash) as its input."""
    check_folder(folder, path, adopt)
    folder.mkdir(parents=True, exist_ok=True)
    ident = input_identity(path)
    m = read_manifest(folder)
    if m is None or any(m.get(k) != v for k, v in ident.items()) or m.get("sha256") != fp["sha256"]:
        write_manifest(folder, ident, fp)


def summary_path(out_dir: Path, name: str) -> Path:
    return out_dir / name / f"{name}.summary.json"


def is_complete(out_dir: Path, name: str, fp: dict, digest: str, kinds=frozenset()) -> bool:
    """True when a previous run left a summary for this very input and these settings,
    every file it lists is still there, and it lists every kind of file in ``kinds``
    (``OutputConfig.kinds()``: a file asked for now that the earlier run did not write)."""
    sp = summary_path(out_dir, name)
    try:
        s = json.loads(sp.read_text())
    except (OSError, ValueError):
        return False
    if s.get("version") != SUMMARY_VERSION or s.get("input_fingerprint") != fp or s.get("settings_digest") != digest:
        return False
    files = s.get("files", {})
    return isinstance(files, dict) and set(kinds) <= set(files) and all((sp.parent / f).exists() for f in files.values())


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
        "acceleration_violations": result.acceleration_violations,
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
    """Write every output of one input; the summary JSON last. Returns the summary, with the
    seconds each file took under ``write_time_s``. An auto (None) ``rrd`` / ``plot`` is off
    here: :meth:`OutputConfig.resolved` decides it for a run."""
    folder = out_dir / name
    folder.mkdir(parents=True, exist_ok=True)
    tr = result.trajectory
    files: dict[str, Path] = {}
    took: dict[str, float] = {}

    def timed(kind: str, write) -> None:
        t0 = time.perf_counter()
        files[kind] = write()
        took[kind] = time.perf_counter() - t0

    timed("npz", lambda: write_npz(tr, folder / f"{name}.npz"))
    if cfg.csv:
        timed("csv", lambda: write_csv(tr, folder / f"{name}.csv"))
    if cfg.plot:
        from ..viz.plot import write_plot

        timed("png", lambda: write_plot(tr, folder / f"{name}.png"))
    if cfg.rrd:
        from ..viz.recording import write_rrd

        terms = {c: getattr(tr, c) for c in ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")}
        extra = None if clip.gripper_open is None else {"gripper_open": np.asarray(clip.gripper_open, dtype=np.float64)}
        timed("rrd", lambda: write_rrd(
            folder / f"{name}.rrd", model, tr.t_s, tr.q_rad, human=result.targets, terms=terms, extra_scalars=extra
        ))  # fmt: skip
    if cfg.bag:
        from .bag import write_joint_state_bag

        timed("bag", lambda: write_joint_state_bag(
            folder / f"{name}_joint_states", tr.t_s, tr.joint_names, tr.q_rad, tr.valid, cfg.bag_topic, cfg.bag_storage
        ))  # fmt: skip
    summary = dict(summary, files={k: os.path.relpath(p, folder) for k, p in files.items()}, version=SUMMARY_VERSION,
                   write_time_s=took)  # fmt: skip
    text = json.dumps(summary, indent=2, sort_keys=True)
    atomic_write_text(summary_path(out_dir, name), text)
    return summary
