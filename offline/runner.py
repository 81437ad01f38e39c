"""``ocra retarget``: many recorded inputs -> robot joint trajectories, resumable and parallel.

Inputs are files, folders (searched recursively for every supported kind; a rosbag2 folder
counts as one input) and glob patterns. Each input is one task: read, normalise, retarget,
write its outputs (:mod:`.outputs`). Tasks run one after another, in ``jobs`` local worker
processes, or on a Ray cluster (``ray_address``; every worker must see the same ``out``
folder, e.g. a shared file system). An input whose outputs are complete for the same
content and settings is skipped; a failing input is reported and the others go on.

Per-input overhead: a worker process builds the robot model once and reuses it for every
input it is given (``_model``); the complete inputs are found on the driver before any worker
starts, and only as many workers start as there are inputs to do. The rerun recording and the
PNG plot, each dearer than the solve of a short clip, are written for a single input and
skipped in a batch unless asked for (``OutputConfig.resolved``). Each input's stage times
(``TaskResult.timings_s``) sum to the run's time table (:func:`format_timings`).

Before any solve the output folder is created and probed for writing, the device is
checked, and every input gets its own folder (:func:`~.outputs.plan_folder`: a folder that
belongs to another input is never written). A clip without a single usable frame fails.
Whatever a worker raises, the input is marked failed with the exception's message (its
traceback only with ``debug``); a full disk is reported as "No space left on device".
"""

from __future__ import annotations

import glob as globlib
import json
import os
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
import multiprocessing
from pathlib import Path

import torch

from ..io.atomic import atomic_write_text, remove_stale_temps, temp_prefix
from ..config import from_dict, load_yaml
from ..device import check_device
from ..loss.terms import LossConfig
from .inputs import VIDEO_SUFFIXES, InputConfig, MotionClip, input_kind, load_clip
from .outputs import (
    OUTPUT_SWITCHES,
    OutputConfig,
    check_folder,
    claim_folder,
    clip_summary,
    fingerprint,
    folder_index,
    is_complete,
    plan_folder,
    settings_digest,
    write_outputs,
)
from .retarget import RetargetConfig, retarget_clip

SUFFIXES = (".bvh", ".csv", ".npz", ".mcap", ".db3") + VIDEO_SUFFIXES
RUN_SUMMARY = "run_summary"
WRITE_PROBE = ".ocra_write_probe"


class NoUsableFrames(ValueError):
    """A clip in which not one frame can be retargeted."""


@dataclass(frozen=True)
class OfflineConfig:
    robot: str = "rx200"  # built-in name or robot YAML
    urdf: str | None = None  # any other arm (with ee_link)
    ee_link: str | None = None
    tool_axes: tuple[str, str] | None = None  # the EE link's approach and grasp axes (None: the robot config's)
    device: str = "cpu"
    dtype: str = "float64"
    loss_kind: str | None = None  # None: the robot config's loss (exact by default)
    loss_weights: tuple[float, float, float] | None = None  # (alpha, beta, gamma); None: the robot config's
    input: InputConfig = InputConfig()
    retarget: RetargetConfig = RetargetConfig()
    outputs: OutputConfig = OutputConfig()
    jobs: int = 1  # local worker processes
    threads_per_job: int | None = None  # torch threads per worker (default: cores / jobs)
    ray_address: str | None = None  # 'local' starts a local Ray instance
    force: bool = False  # redo inputs whose outputs are complete
    debug: bool = False  # keep the traceback of each failed input

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise ValueError(f"jobs (--jobs) must be an integer >= 1, got {self.jobs}")
        if self.threads_per_job is not None and self.threads_per_job < 1:
            raise ValueError(f"threads_per_job must be an integer >= 1 or null, got {self.threads_per_job}")
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be 'float64' or 'float32', got {self.dtype!r}")
        if self.loss_weights is not None:
            LossConfig().with_weights(self.loss_weights)  # the loss's own checks of the weights, before any input is read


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
    cfg: OfflineConfig  # its outputs resolved for the run (OutputConfig.resolved)
    adopt: bool = False  # the folder is this input's by an older run's summary or a moved input (outputs.plan_folder)
    fingerprint: dict | None = None  # the input's, when the driver took it already (skip check); else taken here


@dataclass
class TaskResult:
    path: str
    name: str
    status: str  # 'done', 'skipped' or 'failed'
    summary: dict = field(default_factory=dict)
    error: str = ""
    frames: int = 0
    traceback: str = ""  # with debug only
    # seconds per stage: model (only where this input built the worker's robot model), read,
    # solve (normalise, filter, solve), evaluate (loss terms, checks), write (every file), total
    timings_s: dict = field(default_factory=dict)
    pid: int = 0  # the process that ran it


STAGES = ("model", "read", "solve", "evaluate", "write")


# One robot model (and its robot config) per process and robot settings, reused by every input
# the process retargets: a worker builds it for its first input only.
_MODELS: dict = {}


def _model(cfg: OfflineConfig) -> tuple:
    """``(model, robot config, seconds it took to build, or None when it was built before)``.
    Everything robot-level is done here once: the model's arm proportions (normalisation)."""
    # the description's hashes too: a robot YAML or URDF edited between two runs of a worker
    key = (cfg.robot, cfg.urdf, cfg.ee_link, cfg.tool_axes, cfg.device, cfg.dtype, settings_digest(robot_description(cfg)))
    if key in _MODELS:
        return (*_MODELS[key], None)
    from ..robots import load_robot

    t0 = time.perf_counter()
    dtype = {"float64": torch.float64, "float32": torch.float32}[cfg.dtype]
    model, rcfg = load_robot(
        None if cfg.urdf else cfg.robot, urdf=cfg.urdf, ee_link=cfg.ee_link, tool_axes=cfg.tool_axes, dtype=dtype,
        device=cfg.device,
    )
    model.proportions()  # measured once per model (FK at reference poses), then kept by it
    _MODELS[key] = (model, rcfg)
    return model, rcfg, time.perf_counter() - t0


# robot_description's hashes per file, by the file's identity (path, size, modification time)
_DESCRIPTIONS: dict = {}


def _file_key(path) -> tuple:
    st = os.stat(path)
    return (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


def _cached(key: tuple, make):
    if key not in _DESCRIPTIONS:
        _DESCRIPTIONS[key] = make()
    return _DESCRIPTIONS[key]


def robot_description(cfg: OfflineConfig) -> dict:
    """Content hashes of what the solutions depend on beyond the settings: the robot config as
    loaded (its YAML's values, not its comments or layout: loss, tool axes, workspace map,
    motion limits, links) and its URDF file, so that editing either redoes the outputs made
    with it (``--urdf``: that file). Each file is read and hashed once per identity (path,
    size, modification time): a run of many inputs pays it once."""
    from ..config import to_dict
    from ..robots import config_path, load_config

    if cfg.urdf:
        return {"urdf_sha256": _cached(("urdf", *_file_key(cfg.urdf)), lambda: fingerprint(cfg.urdf)["sha256"])}
    yaml_path = config_path(cfg.robot)

    def config_hash() -> tuple[str, Path]:
        rc = load_config(yaml_path)
        values = to_dict(rc)
        values.pop("base_dir")  # where the YAML lies: not what it says
        return settings_digest(values), rc.urdf_path()

    config_sha, urdf_path = _cached(("config", *_file_key(yaml_path)), config_hash)
    urdf_sha = _cached(("urdf", *_file_key(urdf_path)), lambda: fingerprint(urdf_path)["sha256"])
    return {"config_sha256": config_sha, "urdf_sha256": urdf_sha}


_SETTINGS: dict = {}  # id(cfg) -> (cfg, its settings dict): every input of a run has the one cfg


def _settings(cfg: OfflineConfig) -> dict:
    """The settings a summary records (the outputs as resolved for the run), with the robot
    description's content hashes (:func:`robot_description`). Not to be modified: the dict of
    the config itself is made once per config (``asdict`` of the whole tree costs milliseconds)."""
    from .. import __version__

    kept = _SETTINGS.get(id(cfg))
    if kept is None or kept[0] is not cfg:
        d = asdict(cfg)
        for k in ("jobs", "threads_per_job", "ray_address", "force", "device", "debug"):
            d.pop(k)
        d["version"] = __version__
        if len(_SETTINGS) > 64:  # configs of a long-lived worker: keep the latest few
            _SETTINGS.clear()
        kept = _SETTINGS[id(cfg)] = (cfg, d)
    return {**kept[1], "robot_description": robot_description(cfg)}


def _digest(cfg: OfflineConfig) -> str:
    """The settings digest: every setting of the solution, not which files are written
    (outputs.OUTPUT_SWITCHES: is_complete checks those against the files)."""
    d = _settings(cfg)
    return settings_digest({**d, "outputs": {k: v for k, v in d["outputs"].items() if k not in OUTPUT_SWITCHES}})


def check_usable(clip: MotionClip) -> None:
    """Raise NoUsableFrames when not one frame of ``clip`` can be retargeted, saying why."""
    T = clip.n_frames
    if T == 0:
        raise NoUsableFrames(f"{clip.path}: no usable frame: the clip has 0 frames; nothing to retarget")
    if bool(clip.frames.valid_mask().any()):
        return
    why = [f"{int(mask.sum())} with {what}" for what, mask in clip.frames.problems() if bool(mask.any())]
    why += list(clip.notes)
    raise NoUsableFrames(f"{clip.path}: no usable frame: all {T} frames are unusable ({'; '.join(why)}); nothing to retarget")


def _failure(task: Task, exc: BaseException, debug: bool) -> TaskResult:
    text = str(exc).strip() or "(no message)"
    tb = "".join(traceback.format_exception(exc)) if debug else ""
    return TaskResult(task.path, task.name, "failed", error=f"{type(exc).__name__}: {text}", traceback=tb)


def _skip_if_complete(task: Task) -> tuple[TaskResult | None, dict, str]:
    """``(a 'skipped' result or None, the input's fingerprint, the settings digest)``: the
    input's outputs are complete for its content and these settings (and not ``force``).
    Raises what the folder checks raise (a folder of another input)."""
    cfg = task.cfg
    out_dir = Path(task.out_dir)
    folder = out_dir / task.name
    check_folder(folder, task.path, task.adopt)  # never touch another input's folder
    remove_stale_temps(folder)  # left by a killed writer of this input
    fp = task.fingerprint or fingerprint(task.path)
    digest = _digest(cfg)
    if not cfg.force and is_complete(out_dir, task.name, fp, digest, cfg.outputs.kinds()):
        claim_folder(folder, task.path, fp, task.adopt)
        return TaskResult(task.path, task.name, "skipped", pid=os.getpid()), fp, digest
    return None, fp, digest


def run_task(task: Task, progress=lambda n: None) -> TaskResult:
    """Read, retarget and write one input. Never raises: failures come back as results."""
    cfg = task.cfg
    out_dir = Path(task.out_dir)
    folder = out_dir / task.name
    t_start = time.perf_counter()
    took: dict[str, float] = {}
    try:
        skipped, fp, digest = _skip_if_complete(task)
        if skipped is not None:
            return skipped
        model, rcfg, built_s = _model(cfg)
        if built_s is not None:
            took["model"] = built_s
        loss = (rcfg.loss if cfg.loss_kind is None else replace(rcfg.loss, kind=cfg.loss_kind)).with_weights(cfg.loss_weights)
        t0 = time.perf_counter()
        clip = load_clip(task.path, cfg.input)
        check_usable(clip)
        t1 = time.perf_counter()
        result = retarget_clip(model, clip.t_s, clip.frames, loss, cfg.retarget, progress)
        t2 = time.perf_counter()
        took.update(read=t1 - t0, solve=result.solve_time_s, evaluate=max(t2 - t1 - result.solve_time_s, 0.0))
        if not result.trajectory.valid.any():
            raise NoUsableFrames(f"{task.path}: no frame could be solved ({clip.n_frames} frames); nothing written")
        summary = clip_summary(result, clip, model.name, cfg.retarget.mode)
        summary.update(input_fingerprint=fp, settings_digest=digest, settings=_settings(cfg))
        claim_folder(folder, task.path, fp, task.adopt)
        summary = write_outputs(out_dir, task.name, model, clip, result, cfg.outputs, summary)
        took["write"] = time.perf_counter() - t2
        took["total"] = time.perf_counter() - t_start
        return TaskResult(task.path, task.name, "done", summary, frames=summary["frames"], timings_s=took, pid=os.getpid())
    except Exception as exc:  # whatever an input does, the run goes on
        r = _failure(task, exc, cfg.debug)
        r.timings_s, r.pid = dict(took, total=time.perf_counter() - t_start), os.getpid()
        return r


def _init_worker(threads: int) -> None:
    torch.set_num_threads(threads)


def _pool_context():
    """How ``jobs`` workers start: forked from a fork server that imported this module (torch,
    the solvers) once, so a worker is ready in milliseconds instead of the seconds a fresh
    Python takes to import them (``spawn``, the fallback where there is no fork server). The
    server only imports, never computes: it holds no thread pool that a fork could break."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([__name__])
    return ctx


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
    workers = min(cfg.jobs, len(tasks))  # each worker costs a Python with torch and a robot model
    threads = cfg.threads_per_job or max(1, (os.cpu_count() or 1) // workers)
    results = []
    with ProcessPoolExecutor(workers, mp_context=_pool_context(), initializer=_init_worker, initargs=(threads,)) as ex:
        futures = {ex.submit(run_task, t): t for t in tasks}
        for f in as_completed(futures):
            try:
                r = f.result()
            except Exception as exc:  # the worker process died (killed, out of memory, a crash)
                r = _failure(futures[f], exc, cfg.debug)
                r.error = f"worker process failed: {r.error}"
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
        by_ref = {remote.remote(t): t for t in tasks}
        pending = list(by_ref)
        results = []
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                r = ray.get(done[0])
            except Exception as exc:  # the worker died or the task could not run
                r = _failure(by_ref[done[0]], exc, cfg.debug)
                r.error = f"worker failed: {r.error}"
            bar.update(r.frames)
            results.append(r)
        return results
    finally:
        if started:
            ray.shutdown()


def format_timings(results: list[TaskResult], wall_s: float, workers: int | None = 1) -> str:
    """Where the run's time went: each stage's seconds summed over the inputs (over every
    worker with ``jobs`` > 1), and the solve's share of the run's wall time times its
    ``workers`` (None: not known, a Ray cluster; no share)."""
    total = {k: sum(r.timings_s.get(k, 0.0) for r in results) for k in STAGES}
    files: dict[str, float] = {}
    for r in results:
        for k, v in r.summary.get("write_time_s", {}).items():
            files[k] = files.get(k, 0.0) + v
    parts = [f"{k} {total[k]:.2f}" for k in STAGES if k != "write" and (total[k] or k == "solve")]
    write = f"write {total['write']:.2f}"
    if files:
        write += " (" + ", ".join(f"{k} {v:.2f}" for k, v in sorted(files.items(), key=lambda kv: -kv[1])) + ")"
    share = ""
    if wall_s > 0 and workers:
        of = f"{workers} workers x " if workers > 1 else ""
        share = f"; solve {100 * total['solve'] / (wall_s * workers):.0f} % of the run's {of}{wall_s:.1f} s"
    return f"time by stage, s summed over inputs: {', '.join(parts)}, {write}{share}"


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
            lines.append(f"{name:32s} {r.status:7s} {_short_error(r)}")
    return "\n".join(lines)


def _short_error(r: TaskResult, width: int = 120) -> str:
    """The first line of a failure, without the input's path (the row names the input)."""
    if not r.error:
        return ""
    line = r.error.splitlines()[0]
    for prefix in (f"{r.path}: ", f"{r.path}:"):
        line = line.replace(prefix, "", 1)
    return line if len(line) <= width else line[: width - 3] + "..."


def check_out_dir(out: Path) -> None:
    """Create the output folder and prove it writable, or raise ValueError saying why."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder; give a folder (it is created if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot create the output folder ({exc.strerror or exc})") from None
    remove_stale_temps(out, targets={WRITE_PROBE, f"{RUN_SUMMARY}.json", f"{RUN_SUMMARY}.md"})
    try:
        fd, probe = tempfile.mkstemp(prefix=temp_prefix(out / WRITE_PROBE), suffix=".tmp", dir=out)
        try:
            os.write(fd, b"ocra")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot write into the output folder ({exc.strerror or exc})") from None


def plan_tasks(paths: list[Path], out: Path, cfg: OfflineConfig) -> list[Task]:
    """One task per input, each with the output folder that is (or will be) its own."""
    taken: set[str] = set()
    index = folder_index(out)
    tasks = []
    for p in paths:
        name, adopt = plan_folder(out, p, taken, index)
        tasks.append(Task(str(p), name, str(out), cfg, adopt))
    return tasks


def _write_run_summary(out: Path, run: dict, table: str, footer: str) -> None:
    try:
        atomic_write_text(out / f"{RUN_SUMMARY}.json", json.dumps(run, indent=2, default=str))
        atomic_write_text(out / f"{RUN_SUMMARY}.md", f"```\n{table}\n```\n\n{footer}\n")
    except OSError as exc:
        raise ValueError(f"{out}: the run summary could not be written ({exc.strerror or exc}); the table above is the run's") from None


def _views_note(cfg: OutputConfig, resolved: OutputConfig, n_inputs: int) -> str:
    """A line saying which views an auto setting left out of this batch, or ''."""
    skipped = [flag for flag, auto, on in (("--rrd", cfg.rrd is None, resolved.rrd), ("--plot", cfg.plot is None, resolved.plot))
               if auto and not on]  # fmt: skip
    if not skipped:
        return ""
    what = {"--rrd": "rerun recordings", "--plot": "plots"}
    return (f"no {' or '.join(what[f] for f in skipped)} for a batch of {n_inputs} inputs (they cost more than a short "
            f"clip's solve): {' / '.join(skipped)} writes them")


def run_batch(specs: list[str], out_dir: str | Path, cfg: OfflineConfig = OfflineConfig(), echo=print,
              show_progress: bool = True) -> list[TaskResult]:
    """Retarget every input; writes ``OUT/run_summary.json`` and ``.md``. Returns all results.

    The outputs are resolved for the number of inputs (:meth:`OutputConfig.resolved`); inputs
    whose outputs are complete are skipped here, before any worker starts."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    out = Path(out_dir)
    paths = expand_inputs(specs)
    if not paths:
        raise FileNotFoundError(f"no supported inputs in {' '.join(specs)} (looked for {', '.join(SUFFIXES)} and bag folders)")
    for p in paths:
        input_kind(p)  # unknown kinds fail here, before any work
    if not cfg.ray_address:  # a cluster's workers may have devices this machine lacks
        check_device(cfg.device)
    check_out_dir(out)
    asked = cfg.outputs
    cfg = replace(cfg, outputs=asked.resolved(len(paths)))
    tasks = plan_tasks(paths, out, cfg)
    results, todo = [], []
    for t in tasks:  # complete inputs need no worker
        try:
            skipped, fp, _ = _skip_if_complete(t)
        except Exception as exc:  # a folder of another input, an unreadable input: the task reports it
            results.append(_failure(t, exc, cfg.debug))
            continue
        if skipped is not None:
            results.append(skipped)
        else:
            todo.append(replace(t, fingerprint=fp))
    with tqdm(unit="frame", desc="ocra retarget", disable=not show_progress, dynamic_ncols=True) as bar:
        if todo:
            results += _run_ray(todo, cfg, bar) if cfg.ray_address else _run_local(todo, cfg, bar)
    wall = time.perf_counter() - t0
    order = {t.path: k for k, t in enumerate(tasks)}
    results.sort(key=lambda r: order[r.path])
    table = format_table(results)
    n = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    frames = sum(r.frames for r in results)
    footer = f"{n['done']} done, {n['skipped']} skipped (complete), {n['failed']} failed; {frames} frames in {wall:.1f} s"
    if frames:
        footer += f" ({frames / wall:.1f} frames/s)"
    workers = None if cfg.ray_address else min(cfg.jobs, len(todo))  # the processes that ran the inputs
    notes = [format_timings(results, wall, workers), _views_note(asked, cfg.outputs, len(paths))] if n["done"] else []
    notes = [line for line in notes if line]
    run = {"wall_time_s": wall, "frames": frames, "counts": n, "results": [asdict(r) for r in results]}
    echo(table)
    echo(footer)
    for line in notes:
        echo(line)
    for r in results:
        if r.status == "failed":
            echo(f"FAILED {r.path}: {r.error}")
            if r.traceback:
                echo(r.traceback.rstrip())
    _write_run_summary(out, run, table, "\n".join([footer, *notes]))
    return results
