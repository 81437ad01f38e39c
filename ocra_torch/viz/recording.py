"""Rerun recordings of a retargeting: robot (URDF meshes, animated), human chain, loss and timings.

Two front ends log the same per-frame content (``frames.py``):

- :func:`write_rrd`: a whole trajectory to an ``.rrd`` file, columnar (``send_columns``),
  written atomically (temporary file in the same folder, then ``os.replace``);
- :class:`LiveLogger`: one frame per call for a live view (native viewer, web viewer on
  localhost, or a streamed ``.rrd`` file).

Each uses its own ``rr.RecordingStream`` (never the global one), so both are safe to use
from a library or a thread. :func:`read_rrd` (``reader.py``) reads a recording back.
Entity paths and colours: ``layout.py`` and docs/visualisation.md.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid
import weakref
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np

from ..io.atomic import atomic_path, commit_file
from ..targets.human import HumanFrames
from ..model.robot import RobotModel
from . import frames as F
from . import layout
from ._rerun import rr, rrb
from .reader import RecordingContents, read_rrd  # noqa: F401  (re-exported)
from .robot_assets import RobotAsset, log_robot

APPLICATION_ID = "ocra-torch"
LIVE_MODES = ("spawn", "serve", "save")
LOOPBACK = "127.0.0.1"  # the viewers' default bind address: nothing off this machine can connect
ALL_INTERFACES = ("0.0.0.0", "::")


# ---------------------------------------------------------------------------- emitters
def _time_columns(t_s: np.ndarray, frames: np.ndarray) -> list:
    return [
        rr.TimeColumn(layout.TIMELINE_TIME, duration=np.asarray(t_s, dtype=np.float64)[frames]),
        rr.TimeColumn(layout.TIMELINE_FRAME, sequence=np.asarray(frames, dtype=np.int64)),
    ]


def emit_columns(rec, series: Sequence[F.Series], t_s: np.ndarray) -> None:
    """Send each Series as one columnar chunk (``send_columns``): the fast path for many frames."""
    for s in series:
        if len(s.frames) == 0:
            continue
        columns = getattr(rr, s.archetype).columns(**s.fields)
        if s.lengths is not None:
            columns = columns.partition(np.asarray(s.lengths, dtype=np.int64))
        rec.send_columns(s.entity, indexes=_time_columns(t_s, s.frames), columns=columns)


def _row_fields(s: F.Series) -> dict:
    if s.lengths is not None:  # one frame: all its instances
        return dict(s.fields)
    row = {k: v[0] for k, v in s.fields.items()}
    if "quaternion" in row:
        row["quaternion"] = rr.Quaternion(xyzw=row["quaternion"])
    return row


def emit_rows(rec, series: Sequence[F.Series]) -> None:
    """Log each single-frame Series with ``rec.log`` at the stream's current time (the live path)."""
    for s in series:
        if len(s.frames) == 0:
            continue
        if len(s.frames) != 1:
            raise ValueError(f"emit_rows logs one frame at a time; {s.entity} has {len(s.frames)}")
        rec.log(s.entity, getattr(rr, s.archetype)(**_row_fields(s)))


# ---------------------------------------------------------------------------- static setup
def _collision_roots(asset: RobotAsset) -> list[str]:
    roots = set()
    for entries in asset.visual_paths.values():
        for path, _ in entries:
            head, sep, _ = path.partition("/visual_geometries/")
            if sep:
                roots.add(head + "/collision_geometries")
    return sorted(roots)


def default_blueprint(assets: Sequence[RobotAsset]) -> "rrb.Blueprint":
    """3D view of robots and human (collision geometry hidden) beside the loss and timing plots."""
    hidden = [f"- {root}/**" for a in assets for root in _collision_roots(a)]
    scene = rrb.Spatial3DView(
        name="retargeting",
        origin="/",
        contents=["+ /**", f"- /{layout.SCALARS}/**", *hidden],
    )
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="loss terms", origin=f"/{layout.SCALARS}/loss"),
        rrb.TimeSeriesView(name="EE error (m)", origin=f"/{layout.SCALARS}/ee_error_m"),
        rrb.TimeSeriesView(
            name="timing, gripper, other",
            origin=f"/{layout.SCALARS}",
            contents=["$origin/**", "- $origin/loss/**", "- $origin/ee_error_m"],
        ),
    )
    return rrb.Blueprint(rrb.Horizontal(scene, plots, column_shares=[3, 2]), rrb.TimePanel(timeline=layout.TIMELINE_TIME))


_SERIES_COLORS = {
    "loss": (255, 255, 255),
    "eps_s": (80, 160, 255),
    "eps_o": (200, 120, 255),
    "eps_ee": (255, 140, 0),
    "ee_error_m": (255, 90, 90),
}


def _log_series_style(rec, key: str) -> None:
    color = _SERIES_COLORS.get(key)
    style = rr.SeriesLines(names=key, colors=[color]) if color else rr.SeriesLines(names=key)
    rec.log(layout.scalar_entity(key), style, static=True)


def _log_scene(rec, model: RobotModel, instances: Sequence[str], cfg: layout.VizConfig) -> list[RobotAsset]:
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return [log_robot(rec, model, inst, cfg) for inst in instances]


# ---------------------------------------------------------------------------- whole trajectories
def _check_times(t_s) -> np.ndarray:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ValueError(f"t_s must be a finite (T,) array of seconds; got shape {t.shape}")
    return t


def _terms_dict(terms) -> dict[str, np.ndarray]:
    """Terms as name -> array; a LossTerms tuple (total, eps_s, eps_o, eps_ee) is accepted too."""
    if terms is None:
        return {}
    if hasattr(terms, "_fields"):  # LossTerms
        terms = {("loss" if k == "total" else k): getattr(terms, k) for k in terms._fields}
    out = {}
    for k, v in terms.items():
        if hasattr(v, "detach"):
            v = v.detach().cpu().double().numpy()
        out[k] = np.asarray(v, dtype=np.float64)
    return out


def write_rrd(
    path: str | Path,
    model: RobotModel,
    t_s,
    q_rad,
    human: HumanFrames | None = None,
    terms: Mapping[str, np.ndarray] | None = None,
    q_actual_rad=None,
    extra_scalars: Mapping[str, np.ndarray] | None = None,
    *,
    cfg: layout.VizConfig = layout.VizConfig(),
    application_id: str = APPLICATION_ID,
) -> Path:
    """Write a whole retargeted trajectory to ``path`` (.rrd) atomically and return the path.

    ``t_s`` (T,) s; ``q_rad`` (T, dof) in ``model.joint_names`` order, NaN rows where there is
    no solution (no transform is logged there and the EE marker is cleared); ``human`` a
    HumanFrames of batch (T,) in the robot root frame (normalised), or None; ``terms`` (T,)
    arrays keyed ``loss``, ``eps_s``, ``eps_o``, ``eps_ee``, ``ee_error_m`` (any subset; the
    EE colour follows ``terms['loss']``); ``q_actual_rad`` (T, dof) drawn as the second robot;
    ``extra_scalars`` more (T,) series, e.g. ``gripper_open`` or ``solve_time_ms``.
    Open it with ``rerun FILE.rrd``.
    """
    path = Path(path)
    t = _check_times(t_s)
    n = len(t)
    q = F.check_q(model, q_rad)
    if q.shape[0] != n:
        raise ValueError(f"q_rad has {q.shape[0]} rows for {n} times (t_s); give one row per frame")
    q_act = None
    if q_actual_rad is not None:
        q_act = F.check_q(model, q_actual_rad, "q_actual_rad")
        if q_act.shape[0] != n:
            raise ValueError(f"q_actual_rad has {q_act.shape[0]} rows for {n} times (t_s)")
    scalars = F.merge_scalars(_terms_dict(terms), extra_scalars)
    loss = scalars.get("loss")
    frames = np.arange(n, dtype=np.int64)

    series = F.scalar_series(frames, scalars)  # validates the lengths before anything is written
    series += F.robot_series(model, "commanded", frames, q, loss, cfg)
    if q_act is not None:
        series += F.robot_series(model, "actual", frames, q_act, None, cfg)
    if human is not None:
        series += F.human_series(frames, human, cfg)

    instances = ("commanded", "actual") if q_act is not None else ("commanded",)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        try:
            rec.save(tmp)
            assets = _log_scene(rec, model, instances, cfg)
            rec.send_blueprint(default_blueprint(assets))
            for key in scalars:
                _log_series_style(rec, key)
            emit_columns(rec, series, t)
            rec.flush()
        finally:
            rec.disconnect()
    return path


# ---------------------------------------------------------------------------- live
def _terminate(proc: subprocess.Popen) -> None:
    """Stop a viewer server process that this module started."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _rerun_binary() -> str:
    """The viewer binary that rerun-sdk ships (``rerun_cli/rerun``), or ``$RERUN_CLI_PATH``."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    folder = Path(spec.origin).parent if spec and spec.origin else None
    for name in ("rerun", "rerun.exe", "Rerun.app/Contents/MacOS/Rerun"):
        if folder is not None and (folder / name).is_file():
            return str(folder / name)
    raise FileNotFoundError("the rerun viewer binary (rerun_cli/rerun from rerun-sdk) was not found; reinstall rerun-sdk")


def connect_address(bind_address: str) -> str:
    """The address to reach a server bound to ``bind_address`` from this machine."""
    return LOOPBACK if bind_address in ALL_INTERFACES else bind_address


def _url_host(address: str) -> str:
    return f"[{address}]" if ":" in address else address


def check_bind_address(bind_address: str) -> str:
    """``bind_address`` when it is an IP address; a ValueError naming it otherwise."""
    import ipaddress

    try:
        ipaddress.ip_address(bind_address)
    except ValueError:
        raise ValueError(f"viewer bind address must be an IP address such as {LOOPBACK} (loopback only, the default) "
                         f"or 0.0.0.0 (every interface), got {bind_address!r}") from None
    return bind_address


def spawn_command(port: int, bind_address: str = LOOPBACK) -> list[str]:
    """The native viewer's command line, its gRPC server on ``bind_address``:``port``."""
    return [_rerun_binary(), "--bind", bind_address, "--port", str(port), "--expect-data-soon"]


def serve_command(grpc_port: int, web_port: int, bind_address: str = LOOPBACK) -> list[str]:
    """The web viewer's command line: its gRPC and HTTP servers on ``bind_address``."""
    return [_rerun_binary(), "--serve-web", "--bind", bind_address, "--port", str(grpc_port), "--web-viewer-port", str(web_port)]


def _port_open(port: int, host: str = LOOPBACK) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _wait_for_port(proc: subprocess.Popen, port: int, log_file, timeout_s: float = 20.0, host: str = LOOPBACK) -> None:
    """Wait until host:port accepts connections; raise with the server's output if it exits."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log_file.seek(0)
            err = log_file.read().decode(errors="replace")
            raise RuntimeError(
                f"the rerun viewer exited (code {proc.returncode}); is port {port} in use, or is there no "
                f"display (use mode='serve' or 'save')? Pass another grpc_port / web_port. "
                f"Its output: {err.strip()[-500:]}"
            )
        if _port_open(port, host):
            return
        time.sleep(0.1)
    proc.terminate()
    raise RuntimeError(f"the rerun viewer did not listen on {host}:{port} within {timeout_s} s")


class LiveLogger:
    """Log one frame at a time to a live viewer or a streamed .rrd file.

    ``mode``: ``"spawn"`` connects to the native viewer on this machine (port ``grpc_port``,
    default 9876), starting it if none is running (it stays open after :meth:`close`);
    ``"serve"`` starts a ``rerun --serve-web`` process: a gRPC server (``grpc_port``, default
    9876; :attr:`url`, for ``rerun --connect URL``) and a web viewer (``web_port``, default
    9090; open :attr:`web_url` in a browser), stopped by :meth:`close`. The viewers this
    starts listen on ``bind_address``: 127.0.0.1 by default (nothing off this machine can
    connect; the bundled rerun's own default is every interface); ``"0.0.0.0"`` opens them
    to the network. A viewer already listening on the port in 'spawn' mode is used as it is. ``"save"`` streams to ``path`` through a temporary file in the same
    folder, renamed onto ``path`` by :meth:`close`.
    ``instances`` picks the robot copies drawn (commanded, and actual when given).
    """

    def __init__(
        self,
        model: RobotModel,
        mode: str = "spawn",
        path: str | Path | None = None,
        *,
        cfg: layout.VizConfig = layout.VizConfig(),
        instances: Sequence[str] = ("commanded", "actual"),
        grpc_port: int | None = None,
        web_port: int | None = None,
        open_browser: bool = False,
        application_id: str = APPLICATION_ID,
        bind_address: str = LOOPBACK,
    ) -> None:
        if mode not in LIVE_MODES:
            raise ValueError(f"LiveLogger mode must be one of {LIVE_MODES}, got {mode!r}")
        if (mode == "save") != (path is not None):
            raise ValueError("LiveLogger: mode='save' needs path=FILE.rrd, and only 'save' takes a path")
        unknown = set(instances) - set(layout.ROBOT_INSTANCES)
        if unknown or not instances:
            raise ValueError(f"instances must be a non-empty subset of {layout.ROBOT_INSTANCES}, got {tuple(instances)}")
        self.bind_address = check_bind_address(bind_address)
        self.model, self.cfg, self.mode = model, cfg, mode
        self.instances = tuple(instances)
        self.path = Path(path) if path is not None else None
        self.url: str | None = None  # gRPC URL ('spawn', 'serve'): rerun --connect URL
        self.web_url: str | None = None  # web viewer page ('serve' mode)
        self._server: subprocess.Popen | None = None
        self._finalizer: weakref.finalize | None = None
        self._tmp: Path | None = None
        self._lock = threading.Lock()
        self._frame = 0
        self._styled: set[str] = set()
        self._closed = False
        self.rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
        try:
            self._open_sink(grpc_port, web_port, open_browser)
            assets = _log_scene(self.rec, model, self.instances, cfg)
            self.rec.send_blueprint(default_blueprint(assets))
        except BaseException:
            self._abort()
            raise

    def _open_sink(self, grpc_port: int | None, web_port: int | None, open_browser: bool) -> None:
        if self.mode == "save":
            assert self.path is not None
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
            os.close(fd)
            self._tmp = Path(tmp)
            self.rec.save(self._tmp)
        elif self.mode == "spawn":
            self._spawn(grpc_port or 9876)
        else:
            self._serve(grpc_port or 9876, web_port or 9090, open_browser)

    def _spawn(self, port: int) -> None:
        """Connect to the native viewer listening on port, starting one (on ``bind_address``) if none is.

        The viewer is the binary that rerun-sdk ships, found without relying on PATH (a venv
        used without activation has its ``rerun`` off PATH, where ``rr.spawn`` looks). It is
        started detached and keeps running after :meth:`close`, like ``rr.spawn``.
        """
        host = connect_address(self.bind_address)
        if not _port_open(port, host):
            log_file = tempfile.TemporaryFile()
            proc = subprocess.Popen(
                spawn_command(port, self.bind_address),
                stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
            _wait_for_port(proc, port, log_file, host=host)
            log_file.close()
        self.url = f"rerun+http://{_url_host(host)}:{port}/proxy"
        self.rec.connect_grpc(self.url)

    def _serve(self, grpc_port: int, web_port: int, open_browser: bool) -> None:
        """Host the web viewer and its gRPC server on ``bind_address`` (a ``rerun --serve-web`` process), then connect.

        The SDK's in-process web server binds every interface; the viewer binary's
        ``--bind`` sets the address of both servers.
        """
        host = connect_address(self.bind_address)
        log_file = tempfile.TemporaryFile()  # not a pipe: an unread pipe would block a chatty server
        self._server = subprocess.Popen(serve_command(grpc_port, web_port, self.bind_address),
                                        stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT)
        self._finalizer = weakref.finalize(self, _terminate, self._server)  # also at interpreter exit
        _wait_for_port(self._server, grpc_port, log_file, host=host)
        log_file.close()
        self.url = f"rerun+http://{_url_host(host)}:{grpc_port}/proxy"
        self.web_url = f"http://{_url_host(host)}:{web_port}/?url={urllib.parse.quote(self.url, safe='')}"
        self.rec.connect_grpc(self.url)
        if open_browser:
            import webbrowser

            webbrowser.open(self.web_url)

    def log_frame(
        self,
        t_s: float,
        human: HumanFrames | None = None,
        q_cmd_rad=None,
        q_actual_rad=None,
        terms=None,
        solve_time_s: float | None = None,
        gripper_open: float | bool | None = None,
    ) -> int:
        """Log one frame at time ``t_s`` (s); returns its frame index. Missing parts are left out.

        ``human``: one frame (batch () or (1,)) in the robot root frame; ``q_cmd_rad`` /
        ``q_actual_rad``: (dof,) in ``model.joint_names`` order, NaN = no solution (the EE
        marker is cleared); ``terms``: mapping of floats (loss, eps_s, eps_o, eps_ee,
        ee_error_m) or a LossTerms; ``gripper_open``: 0..1 or bool.
        """
        scalars = F.merge_scalars(
            {k: np.reshape(v, (1,)) for k, v in _terms_dict(terms).items()},
            {"solve_time_ms": np.array([1e3 * solve_time_s])} if solve_time_s is not None else None,
            {"gripper_open": np.array([float(gripper_open)])} if gripper_open is not None else None,
        )
        with self._lock:
            if self._closed:
                raise RuntimeError("LiveLogger.log_frame after close(); create a new LiveLogger")
            k = self._frame
            self._frame += 1
            frames = np.array([k], dtype=np.int64)
            series = F.scalar_series(frames, scalars)
            loss = scalars.get("loss")
            for inst, q, what in (("commanded", q_cmd_rad, "q_cmd_rad"), ("actual", q_actual_rad, "q_actual_rad")):
                if q is None:
                    continue
                if inst not in self.instances:
                    raise ValueError(f"this LiveLogger draws {self.instances}; {what} was given")
                q = F.check_q(self.model, q, what)
                series += F.robot_series(self.model, inst, frames, q, loss if inst == "commanded" else None, self.cfg)
            if human is not None:
                series += F.human_series(frames, human.unsqueeze(0) if human.batch_shape == () else human, self.cfg)
            for key in scalars:
                if key not in self._styled:
                    _log_series_style(self.rec, key)
                    self._styled.add(key)
            self.rec.set_time(layout.TIMELINE_TIME, duration=float(t_s))
            self.rec.set_time(layout.TIMELINE_FRAME, sequence=k)
            emit_rows(self.rec, series)
        return k

    def _abort(self) -> None:
        self._closed = True
        with contextlib.suppress(Exception):
            self.rec.disconnect()
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
        self._stop_server()

    def _stop_server(self) -> None:
        if self._finalizer is not None:
            self._finalizer()  # runs _terminate once
        self._server = None

    def close(self) -> Path | None:
        """Flush and end the stream; in 'save' mode move the file into place and return its path."""
        with self._lock:
            if self._closed:
                return self.path if self.mode == "save" else None
            self._closed = True
            self.rec.flush()
            self.rec.disconnect()
            self._stop_server()
            if self._tmp is not None and self.path is not None:
                commit_file(self._tmp, self.path)
                return self.path
            return None

    def __enter__(self) -> "LiveLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
