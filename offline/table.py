"""Keypoint tables (CSV and NPZ): one arm per file, the simplest way to bring your own data.

Schema (both formats; metres, robot axes x forward, y left, z up, any origin and any arm
length within ``ArmPlausibility`` (segments up to 1.5 m): retargeting normalises onto the robot):

=================  ============  =========================================================
column / array     shape         meaning
=================  ============  =========================================================
``t_s``            (T,)          frame time in seconds, strictly increasing
``shoulder_x/y/z`` (T, 3)        glenohumeral shoulder (NPZ: ``p_shoulder_m``)
``elbow_x/y/z``    (T, 3)        elbow (NPZ: ``p_elbow_m``)
``hand_x/y/z``     (T, 3)        wrist / hand (NPZ: ``p_hand_m``)
``hand_qx/qy/qz/qw`` (T, 4)      hand orientation quaternion, x y z w (NPZ: ``quat_hand_xyzw``);
                                 the hand frame: x along the hand (wrist -> index knuckle),
                                 z out of the back of the hand
``gripper_open``   (T,)          optional, 1 / true = open
=================  ============  =========================================================

CSV: a header row with those column names (any order, extra columns ignored), ``#`` comment
lines allowed; an empty cell or ``nan`` marks a missing value (that frame is skipped by the
solver and reported). NPZ: the arrays above, optionally ``side`` ('right' / 'left').
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write

POINTS = ("shoulder", "elbow", "hand")
CSV_COLUMNS = (
    ("t_s",)
    + tuple(f"{p}_{a}" for p in POINTS for a in "xyz")
    + ("hand_qx", "hand_qy", "hand_qz", "hand_qw")
)
NPZ_ARRAYS = ("t_s", "p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")
_TRUE = {"1", "true", "yes", "open", "1.0"}
_FALSE = {"0", "false", "no", "closed", "0.0"}


class TableError(ValueError):
    """A keypoint table that does not follow the schema (names the file, line and column)."""


@dataclass(frozen=True)
class KeypointTable:
    t_s: np.ndarray
    p_shoulder_m: np.ndarray
    p_elbow_m: np.ndarray
    p_hand_m: np.ndarray
    quat_hand_xyzw: np.ndarray
    gripper_open: np.ndarray | None = None
    side: str | None = None

    def __post_init__(self) -> None:
        T = len(self.t_s)
        for name, shape in (("p_shoulder_m", (T, 3)), ("p_elbow_m", (T, 3)), ("p_hand_m", (T, 3)), ("quat_hand_xyzw", (T, 4))):
            if getattr(self, name).shape != shape:
                raise TableError(f"{name} must have shape {shape} (T = {T} frames), got {getattr(self, name).shape}")
        if self.gripper_open is not None and self.gripper_open.shape != (T,):
            raise TableError(f"gripper_open must have shape ({T},), got {self.gripper_open.shape}")


def _check_times(t: np.ndarray, path: str, line_of=lambda k: None) -> None:
    if len(t) == 0:
        raise TableError(f"{path}: no frames")
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        k = int(bad[0])
        raise TableError(f"{path}:{line_of(k) or f' frame {k}'}: t_s is not a finite number")
    inc = np.flatnonzero(~(np.diff(t) > 0))
    if len(inc):
        k = int(inc[0]) + 1
        raise TableError(f"{path}:{line_of(k) or f' frame {k}'}: t_s = {t[k]} does not increase (previous {t[k - 1]})")


def _csv_cells(line: tuple[int, str], path: Path) -> list[str]:
    try:
        return next(csv.reader([line[1]]))
    except csv.Error as exc:  # e.g. a cell over the csv module's field size limit
        raise TableError(f"{path}:{line[0]}: not a CSV row ({exc})") from None


def read_csv(path: str | Path) -> KeypointTable:
    path = Path(path)
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise TableError(f"{path}: not a text CSV file ({exc})") from exc
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise TableError(f"{path}: empty; expected a header row with {', '.join(CSV_COLUMNS)}")
    header = _csv_cells(lines[0], path)
    header = [h.strip() for h in header]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise TableError(
            f"{path}:{lines[0][0]}: header lacks column(s) {', '.join(missing)}; the schema needs "
            f"{', '.join(CSV_COLUMNS)} (and optionally gripper_open), see ocra_torch.offline.table"
        )
    col = {c: header.index(c) for c in CSV_COLUMNS}
    g_col = header.index("gripper_open") if "gripper_open" in header else None
    rows = lines[1:]
    a = np.full((len(rows), len(CSV_COLUMNS)), np.nan)
    grip = np.ones(len(rows), dtype=bool) if g_col is not None else None
    for k, (lineno, ln) in enumerate(rows):
        cells = _csv_cells((lineno, ln), path)
        if len(cells) < len(header):
            raise TableError(f"{path}:{lineno}: {len(cells)} cells, the header has {len(header)}")
        for j, c in enumerate(CSV_COLUMNS):
            s = cells[col[c]].strip()
            if s == "" or s.lower() == "nan":
                continue
            try:
                a[k, j] = float(s)
            except ValueError:
                raise TableError(f"{path}:{lineno}: column {c}: {s!r} is not a number") from None
        if g_col is not None:
            s = cells[g_col].strip().lower()
            if s in _TRUE:
                grip[k] = True
            elif s in _FALSE:
                grip[k] = False
            elif s:
                raise TableError(f"{path}:{lineno}: column gripper_open: {s!r} is not 1/0/true/false")
    _check_times(a[:, 0], str(path), lambda k: str(rows[k][0]))
    return KeypointTable(a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:10], a[:, 10:14], grip)


def _npz_array(z, name: str, path: Path, kinds: str = "biuf") -> np.ndarray:
    """Array ``name`` of an open .npz, as stored; a TableError unless its dtype kind is in ``kinds``."""
    try:
        a = z[name]
    except Exception as exc:  # object arrays (allow_pickle=False), corrupt members, bad headers
        raise TableError(f"{path}: array {name!r} cannot be read ({type(exc).__name__}: {exc})") from None
    if a.dtype.kind not in kinds:
        what = {"c": "complex", "O": "object", "U": "text", "S": "bytes"}.get(a.dtype.kind, str(a.dtype))
        raise TableError(f"{path}: array {name!r} is {what} ({a.dtype}); the schema needs real numbers")
    return a


def read_npz(path: str | Path) -> KeypointTable:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise TableError(f"{path}: not a readable .npz file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise TableError(
            f"{path}: a single .npy array, not an .npz archive of named arrays; save it with "
            f"np.savez(path, {', '.join(f'{n}=...' for n in NPZ_ARRAYS)})"
        )
    with z:
        missing = [n for n in NPZ_ARRAYS if n not in z.files]
        if missing:
            raise TableError(f"{path}: lacks array(s) {', '.join(missing)}; the schema needs {', '.join(NPZ_ARRAYS)}")
        arrays = {n: _npz_array(z, n, path).astype(np.float64) for n in NPZ_ARRAYS}
        grip = _npz_array(z, "gripper_open", path).astype(bool) if "gripper_open" in z.files else None
        side = str(_npz_array(z, "side", path, "U")) if "side" in z.files else None
    t = arrays["t_s"]
    if t.ndim != 1:
        raise TableError(f"{path}: t_s must be a 1-D array of frame times (T,), got shape {t.shape}")
    if side not in (None, "right", "left"):
        raise TableError(f"{path}: side must be 'right' or 'left', got {side!r}")
    _check_times(t, str(path))
    try:
        return KeypointTable(**arrays, gripper_open=grip, side=side)
    except TableError as exc:
        raise TableError(f"{path}: {exc}") from None


def write_csv(table: KeypointTable, path: str | Path) -> Path:
    path = Path(path)

    def write(fh) -> None:
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        cols = list(CSV_COLUMNS) + (["gripper_open"] if table.gripper_open is not None else [])
        w.writerow(cols)
        a = np.concatenate(
            [table.t_s[:, None], table.p_shoulder_m, table.p_elbow_m, table.p_hand_m, table.quat_hand_xyzw], axis=1
        )
        for k in range(len(a)):
            row = [f"{x:.9g}" for x in a[k]]
            if table.gripper_open is not None:
                row.append(int(table.gripper_open[k]))
            w.writerow(row)
        fh.write(out.getvalue().encode())

    atomic_write(path, write)
    return path


def write_npz(table: KeypointTable, path: str | Path) -> Path:
    arrays = {n: getattr(table, n) for n in NPZ_ARRAYS}
    if table.gripper_open is not None:
        arrays["gripper_open"] = table.gripper_open
    if table.side is not None:
        arrays["side"] = np.array(table.side)
    atomic_write(Path(path), lambda fh: np.savez(fh, **arrays))
    return Path(path)
