"""A PNG summary of a retargeted trajectory: joint positions and loss terms over time.

matplotlib's Agg canvas through its object API (no pyplot, no display, no global state),
written atomically. Frames without a solution (``valid`` false) are shaded grey in both
panels; their NaN values leave gaps in the lines.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write
from ..io.trajectory import Trajectory

TERM_STYLES = (  # (column, label); the EE error has its own axis in mm
    ("loss", "loss (total)"),
    ("eps_s", "eps_s (chain shape)"),
    ("eps_o", "eps_o (orientation)"),
    ("eps_ee", "eps_ee (EE position)"),
)


@dataclass(frozen=True)
class PlotConfig:
    """Figure size in inches and resolution: the PNG is ``width_in * dpi`` x ``height_in * dpi`` pixels."""

    width_in: float = 12.0
    height_in: float = 8.0
    dpi: int = 100
    invalid_color: str = "0.85"

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return round(self.width_in * self.dpi), round(self.height_in * self.dpi)


def invalid_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of consecutive invalid frames."""
    bad = ~np.asarray(valid, dtype=bool)
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _shade_invalid(ax, t_s: np.ndarray, valid: np.ndarray, color: str) -> None:
    """Shade each run of invalid frames, half a frame period either side of its samples."""
    if len(t_s) == 0:
        return
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0
    for i, j in invalid_runs(valid):
        ax.axvspan(t_s[i] - dt / 2, t_s[j - 1] + dt / 2, color=color, zorder=0, lw=0)


def _finite_any(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).any())


def render_figure(traj: Trajectory, cfg: PlotConfig = PlotConfig()):
    """The matplotlib Figure (Agg canvas attached) for ``traj``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    fig = Figure(figsize=(cfg.width_in, cfg.height_in), dpi=cfg.dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax_q, ax_loss = fig.subplots(2, 1, sharex=True)
    t = np.asarray(traj.t_s, dtype=np.float64)
    n_valid = int(np.sum(traj.valid))
    fig.suptitle(f"{traj.robot}: {len(t)} frames, {n_valid} with a solution")

    _shade_invalid(ax_q, t, traj.valid, cfg.invalid_color)
    for k, name in enumerate(traj.joint_names):
        ax_q.plot(t, traj.q_rad[:, k], lw=1.2, label=name)
    ax_q.set_ylabel("joint position (rad; m if prismatic)")
    ax_q.set_title("joint positions")
    ax_q.grid(True, alpha=0.3)
    handles, labels = ax_q.get_legend_handles_labels()
    if not traj.valid.all():
        handles.append(Patch(color=cfg.invalid_color, label="no solution"))
        labels.append("no solution")
    ax_q.legend(handles, labels, loc="upper right", fontsize="small", ncol=2)

    _shade_invalid(ax_loss, t, traj.valid, cfg.invalid_color)
    for column, label in TERM_STYLES:
        values = getattr(traj, column)
        if _finite_any(values):
            ax_loss.plot(t, values, lw=1.2, label=label)
    ax_loss.set_ylabel("loss and terms (unitless)")
    ax_loss.set_xlabel("time (s)")
    ax_loss.set_title("loss terms and EE error")
    ax_loss.grid(True, alpha=0.3)
    ax_err = ax_loss.twinx()
    if _finite_any(traj.ee_error_m):
        ax_err.plot(t, 1e3 * traj.ee_error_m, color="black", lw=1.0, ls="--", label="EE error (mm)")
    ax_err.set_ylabel("EE error (mm)")
    h1, l1 = ax_loss.get_legend_handles_labels()
    h2, l2 = ax_err.get_legend_handles_labels()
    if h1 or h2:
        ax_loss.legend(h1 + h2, l1 + l2, loc="upper right", fontsize="small")
    if len(t):
        ax_loss.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)
    return fig


def write_plot(traj: Trajectory, path: str | Path, cfg: PlotConfig = PlotConfig()) -> Path:
    """Render ``traj`` to a PNG at ``path`` (atomic write) and return the path."""
    path = Path(path)
    fig = render_figure(traj, cfg)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=cfg.dpi)
    atomic_write(path, lambda fh: fh.write(buf.getvalue()))
    return path
