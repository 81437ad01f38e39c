"""A retargeted joint trajectory and its files (.npz and .csv), written atomically.

Columns: time (s), validity, one position per joint (rad or m), the loss and its terms,
and the EE error (m) at each frame. A frame with no solution has NaN positions and
``valid = 0``; nothing is made up for it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_write

TERM_COLUMNS = ("loss", "eps_s", "eps_o", "eps_ee", "ee_error_m")


@dataclass(frozen=True)
class Trajectory:
    robot: str
    joint_names: tuple[str, ...]
    t_s: np.ndarray  # (T,)
    q_rad: np.ndarray  # (T, dof), NaN where no solution
    valid: np.ndarray  # (T,) bool
    loss: np.ndarray  # (T,) each
    eps_s: np.ndarray
    eps_o: np.ndarray
    eps_ee: np.ndarray
    ee_error_m: np.ndarray

    def __post_init__(self) -> None:
        T = len(self.t_s)
        if self.q_rad.shape != (T, len(self.joint_names)):
            raise ValueError(f"q_rad must be (T={T}, dof={len(self.joint_names)}), got {self.q_rad.shape}")
        for name in ("valid",) + TERM_COLUMNS:
            if getattr(self, name).shape != (T,):
                raise ValueError(f"{name} must have shape ({T},), got {getattr(self, name).shape}")

    def summary(self) -> dict[str, float]:
        v = self.valid
        stat = lambda a, p: float(np.percentile(a[v], p)) if v.any() else float("nan")  # noqa: E731
        return {
            "frames": int(len(self.t_s)),
            "valid_frames": int(v.sum()),
            "duration_s": float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0,
            "loss_mean": float(self.loss[v].mean()) if v.any() else float("nan"),
            "ee_error_median_m": stat(self.ee_error_m, 50),
            "ee_error_p95_m": stat(self.ee_error_m, 95),
            "eps_o_median": stat(self.eps_o, 50),
        }


def write_npz(traj: Trajectory, path: str | Path) -> Path:
    path = Path(path)
    arrays = {
        "robot": np.array(traj.robot),
        "joint_names": np.array(traj.joint_names),
        "t_s": traj.t_s,
        "q_rad": traj.q_rad,
        "valid": traj.valid,
    }
    arrays.update({c: getattr(traj, c) for c in TERM_COLUMNS})
    atomic_write(path, lambda fh: np.savez(fh, **arrays))
    return path


def read_npz(path: str | Path) -> Trajectory:
    with np.load(path, allow_pickle=False) as z:
        return Trajectory(
            str(z["robot"]),
            tuple(str(n) for n in z["joint_names"]),
            z["t_s"],
            z["q_rad"],
            z["valid"].astype(bool),
            *(z[c] for c in TERM_COLUMNS),
        )


def write_csv(traj: Trajectory, path: str | Path) -> Path:
    path = Path(path)

    def write(fh) -> None:
        import io

        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(["t_s", "valid", *traj.joint_names, *TERM_COLUMNS])
        for k in range(len(traj.t_s)):
            row = [f"{traj.t_s[k]:.6f}", int(traj.valid[k])]
            row += [f"{x:.9g}" for x in traj.q_rad[k]]
            row += [f"{getattr(traj, c)[k]:.9g}" for c in TERM_COLUMNS]
            w.writerow(row)
        fh.write(text.getvalue().encode())

    atomic_write(path, write)
    return path
