"""``ocra retarget``: many recorded inputs -> robot joint trajectories, resumable and parallel.

Inputs are files, folders (searched recursively for every supported kind; a rosbag2 folder
counts as one input) and glob patterns. Each input is one task: read, normalise, retarget,
write its outputs (:mod:`.outputs`). Tasks run one after another, in ``jobs`` local worker
processes, or on a Ray cluster (``ray_address``; every worker must see the same ``out``
folder, e.g. a shared file system). An input whose outputs are complete for the same
content and settings is skipped; a failing input is reported and the others go on.
"""

from __future__ import annotations

import glob as globlib
import json
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import torch

from ..io.atomic import atomic_write_text
from ..config import from_dict, load_yaml
from .inputs import VIDEO_SUFFIXES, InputConfig, input_kind, load_clip
from .outputs import OutputConfig, clip_summary, fingerprint, is_complete, output_name, settings_digest, write_outputs
from .retarget import RetargetConfig, retarget_clip

SUFFIXES = (".bvh", ".csv", ".npz", ".mcap", ".db3") + VIDEO_SUFFIXES
RUN_SUMMARY = "run_summary"


@dataclass(frozen=True)
class OfflineConfig:
    robot: str = "rx200"  # built-in name or robot YAML
    urdf: str | None = None  # any other arm (with ee_link)
    ee_link: str | None = None
    device: str = "cpu"
    dtype: str = "float64"
    loss_kind: str | None = None  # None: the robot config's loss (exact by default)
    input: InputConfig = InputConfig()
    retarget: RetargetConfig = RetargetConfig()
    outputs: OutputConfig = OutputConfig()
    jobs: int = 1  # local worker processes
    threads_per_job: int | None = None  # torch threads per worker (default: cores / jobs)
    ray_address: str | None = None  # 'local' starts a local Ray instance
    force: bool = False  # redo inputs whose outputs are complete


def load_offline_config(path: str | Path | None, **overrides) -> OfflineConfig:
    cfg = OfflineConfig() if path is None else from_dict(OfflineConfig, load_yaml(path), where=str(path))
    return replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


def expand_inputs(specs: list[str]) -> list[Path]:
    """Files, folders and glob patterns -> a sorted, de-duplicated list of inputs."""
    from .bag import is_bag

    found: list[Path] = []
    for spec in specs:
        matches = [Path(m) for m in sorted(globlib.glob(spec, recursive=True))] if globlib.has_magic(spec) else [Path(spec)]
        if not matches:
            raise FileNotFoundError(f"{spec}: no input matches this pattern")
        for p in matches:
            if not p.exists():
                raise FileNotFoundError(f"{p}: no such input file or folder")
            if p.is_dir() and not is_bag(p):
                inside = []
                for root, dirs, files in os.walk(p):
                    r = Path(root)
                    for d in list(dirs):
                        if is_bag(r / d):
                            inside.append(r / d)
                            dirs.remove(d)
                    inside += [r / f for f in files if Path(f).suffix.lower() in SUFFIXES and not (r / "metadata.yaml").exists()]
                found += sorted(inside)
            else:
                found.append(p)
    seen, out = set(), []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


@dataclass(frozen=True)
class Task:
    path: str
    name: str
    out_dir: str
    cfg: OfflineConfig


@dataclass
class TaskResult:
    path: str
    name: str
    status: str  # 'done', 'skipped' or 'failed'
    summary: dict = field(default_factory=dict)
    error: str = ""
    frames: int = 0


_MODELS: dict = {}


def _model(cfg: OfflineConfig):
    key = (cfg.robot, cfg.urdf, cfg.ee_link, cfg.device, cfg.dtype)
    if key not in _MODELS:
        from ..robots import load_robot

        dtype = {"float64": torch.float64, "float32": torch.float32}[cfg.dtype]
        _MODELS[key] = load_robot(
            None if cfg.urdf else cfg.robot, urdf=cfg.urdf, ee_link=cfg.ee_link, dtype=dtype, device=cfg.device
        )
    return _MODELS[key]


def _settings(cfg: OfflineConfig) -> dict:
    from .. import __version__

    d = asdict(cfg)
    for k in ("jobs", "threads_per_job", "ray_address", "force", "device"):
        d.pop(k)
    d["version"] = __version__
    return d


def run_task(task: Task, progress=lambda n: None) -> TaskResult:
    """Read, retarget and write one input. Never raises: failures come back as results."""
    cfg = task.cfg
    out_dir = Path(task.out_dir)
    try:
        fp = fingerprint(task.path)
        digest = settings_digest(_settings(cfg))
        if not cfg.force and is_complete(out_dir, task.name, fp, digest):
            return TaskResult(task.path, task.name, "skipped")
        model, rcfg = _model(cfg)
        loss = rcfg.loss if cfg.loss_kind is None else replace(rcfg.loss, kind=cfg.loss_kind)
        clip = load_clip(task.path, cfg.input)
        result = retarget_clip(model, clip.t_s, clip.frames, loss, cfg.retarget, progress)
        summary = clip_summary(result, clip, model.name, cfg.retarget.mode)
        summary.update(input_fingerprint=fp, settings_digest=digest, settings=_settings(cfg))
        summary = write_outputs(out_dir, task.name, model, clip, result, cfg.outputs, summary)
        return TaskResult(task.path, task.name, "done", summary, frames=summary["frames"])
    except Exception as exc:  # a corrupt input must not stop the run
        msg = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, (ValueError, FileNotFoundError, OSError)):
            msg += "\n" + traceback.format_exc(limit=4)
        return TaskResult(task.path, task.name, "failed", error=msg)


def _init_worker(threads: int) -> None:
    torch.set_num_threads(threads)


def _run_local(tasks: list[Task], cfg: OfflineConfig, bar) -> list[TaskResult]:
    if cfg.jobs <= 1:
        results = []
        for t in tasks:
            bar.set_postfix_str(Path(t.path).name)
            r = run_task(t, progress=bar.update)
            if r.status != "done":
                bar.update(0)
            results.append(r)
        return results
    threads = cfg.threads_per_job or max(1, (os.cpu_count() or 1) // cfg.jobs)
    results = []
    with ProcessPoolExecutor(cfg.jobs, mp_context=get_context("spawn"), initializer=_init_worker, initargs=(threads,)) as ex:
        futures = [ex.submit(run_task, t) for t in tasks]
        for f in as_completed(futures):
            r = f.result()
            bar.update(r.frames)
            bar.set_postfix_str(f"{len(results) + 1}/{len(tasks)} files")
            results.append(r)
    return results


def _run_ray(tasks: list[Task], cfg: OfflineConfig, bar) -> list[TaskResult]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError("--ray needs Ray: pip install 'ocra-torch[cluster]'") from exc
    started = False
    if not ray.is_initialized():
        if cfg.ray_address == "local":
            # A private single-machine instance, bound to the loopback interface only.
            ray.init(num_cpus=max(cfg.jobs, 1), include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=cfg.ray_address, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(t) for t in tasks]
        results = []
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            r = ray.get(done[0])
            bar.update(r.frames)
            results.append(r)
        return results
    finally:
        if started:
            ray.shutdown()


def format_table(results: list[TaskResult]) -> str:
    """One line per input: status, frames, valid, loss, EE error, velocity violations, frames/s."""
    head = f"{'input':32s} {'status':7s} {'frames':>7s} {'valid':>7s} {'loss mean':>10s} {'EE med mm':>9s} {'v.viol':>6s} {'frames/s':>9s}"
    lines = [head, "-" * len(head)]
    for r in results:
        s = r.summary
        name = Path(r.path).name[-32:]
        if r.status == "done":
            f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
            ee = None if s.get("ee_error_median_m") is None else s["ee_error_median_m"] * 1e3
            lines.append(
                f"{name:32s} {'done':7s} {s['frames']:7d} {s['valid_frames']:7d} {f(s['loss_mean'], '10.4g')} "
                f"{f(ee, '9.2f')} {s['velocity_violations']:6d} {f(s['frames_per_s'], '9.1f')}"
            )
        else:
            lines.append(f"{name:32s} {r.status:7s} {r.error.splitlines()[0][:80] if r.error else ''}")
    return "\n".join(lines)


def run_batch(specs: list[str], out_dir: str | Path, cfg: OfflineConfig = OfflineConfig(), echo=print,
              show_progress: bool = True) -> list[TaskResult]:
    """Retarget every input; writes ``OUT/run_summary.json`` and ``.md``. Returns all results."""
    from tqdm import tqdm

    out = Path(out_dir)
    paths = expand_inputs(specs)
    if not paths:
        raise FileNotFoundError(f"no supported inputs in {' '.join(specs)} (looked for {', '.join(SUFFIXES)} and bag folders)")
    for p in paths:
        input_kind(p)  # unknown kinds fail here, before any work
    taken: set[str] = set()
    tasks = [Task(str(p), output_name(p, taken), str(out), cfg) for p in paths]
    t0 = time.perf_counter()
    with tqdm(unit="frame", desc="ocra retarget", disable=not show_progress, dynamic_ncols=True) as bar:
        results = _run_ray(tasks, cfg, bar) if cfg.ray_address else _run_local(tasks, cfg, bar)
    wall = time.perf_counter() - t0
    order = {t.path: k for k, t in enumerate(tasks)}
    results.sort(key=lambda r: order[r.path])
    table = format_table(results)
    n = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    frames = sum(r.frames for r in results)
    footer = f"{n['done']} done, {n['skipped']} skipped (complete), {n['failed']} failed; {frames} frames in {wall:.1f} s"
    if frames:
        footer += f" ({frames / wall:.1f} frames/s)"
    out.mkdir(parents=True, exist_ok=True)
    run = {"wall_time_s": wall, "frames": frames, "counts": n, "results": [asdict(r) for r in results]}
    atomic_write_text(out / f"{RUN_SUMMARY}.json", json.dumps(run, indent=2, default=str))
    atomic_write_text(out / f"{RUN_SUMMARY}.md", f"```\n{table}\n```\n\n{footer}\n")
    echo(table)
    echo(footer)
    for r in results:
        if r.status == "failed":
            echo(f"FAILED {r.path}: {r.error}")
    return results
