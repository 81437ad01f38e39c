"""``ocra-lerobot export CLIPS... --out DIR``: retargeted clips as one LeRobot dataset.

Each input (BVH, rosbag2, CSV / NPZ keypoints, video: whatever ``ocra retarget`` reads) is
retargeted onto the robot with the library's offline retargeting (``retarget_clip``, the
default ``sequence`` mode) and becomes one episode, written with LeRobot's own
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``. Per frame k:
``observation.state`` is the pose at frame k and ``action`` the pose at frame k + 1 (what a
teleoperated recording holds: the command sent at k, which the follower reaches a frame
later; the last frame repeats its own pose), both in the follower's motor units
(``motors.MotorMap``: degrees by default, the gripper 0..100). The rate is the clip's own
(``--fps`` resamples it; ``--timing retime`` always does, its clock being irregular).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .motors import MotorMap

FPS_TOL = 1e-3  # relative: a clip whose frame rate is this close to a whole number is kept as it is


@dataclass(frozen=True)
class Episode:
    path: str
    task: str
    fps: int
    state: np.ndarray  # (T, J + 1) float64, follower units
    action: np.ndarray  # (T, J + 1)
    q_rad: np.ndarray  # (T, J): the retargeted joints on the episode's clock
    resampled: bool
    held_frames: int  # frames without a solution, holding the pose before (or after, at the start)


def task_from_name(path: str | Path) -> str:
    """The task string of a clip from its file name: ``dataset-1_wave_active_001.bvh`` ->
    ``dataset-1 wave active 001``."""
    return Path(path).stem.replace("_", " ").strip()


def fill_gaps(q_rad: np.ndarray) -> tuple[np.ndarray, int]:
    """Rows without a solution (NaN) take the pose before them (the first valid one at the
    start). Raises for a clip with no solved frame."""
    ok = np.isfinite(q_rad).all(axis=1)
    if not ok.any():
        raise ValueError("no frame of the clip has a solution")
    idx = np.where(ok, np.arange(len(q_rad)), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[: int(np.argmax(ok))] = int(np.argmax(ok))
    return q_rad[idx], int((~ok).sum())


def uniform_clock(t_s: np.ndarray, q_rad: np.ndarray, fps: float | None) -> tuple[int, np.ndarray, bool]:
    """``(fps, q on the uniform clock, resampled)``: the clip's own frames where their rate is a
    whole number and ``fps`` is that rate (or not given); else ``q`` linearly interpolated at
    ``t_0 + k / fps`` over the clip's span."""
    dt = np.diff(t_s)
    rate = 1.0 / float(np.median(dt)) if len(dt) else float(fps or 30)
    uniform = len(dt) == 0 or bool(np.all(np.abs(dt * rate - 1.0) < FPS_TOL))
    whole = round(rate)
    if uniform and abs(rate - whole) < FPS_TOL * rate and (fps is None or fps == whole):
        return int(whole), q_rad, False
    out_fps = int(fps) if fps is not None else int(whole)
    n = int(math.floor((t_s[-1] - t_s[0]) * out_fps + 1e-9)) + 1
    t_new = t_s[0] + np.arange(n) / out_fps
    q_new = np.stack([np.interp(t_new, t_s, q_rad[:, j]) for j in range(q_rad.shape[1])], axis=1)
    return out_fps, q_new, True


def episode_from_clip(path: str | Path, model, loss, motors: MotorMap, task: str | None = None, fps: int | None = None,
                      retarget_cfg=None, gripper_open: bool = True, side: str = "right") -> Episode:  # fmt: skip
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.offline.retarget import RetargetConfig, retarget_clip

    clip = load_clip(path, side=side)
    res = retarget_clip(model, clip.t_s, clip.frames, loss, retarget_cfg or RetargetConfig())
    q, held = fill_gaps(np.asarray(res.trajectory.q_rad, dtype=np.float64))
    t_s = np.asarray(res.trajectory.t_s, dtype=np.float64)
    out_fps, q_u, resampled = uniform_clock(t_s, q, fps)
    if clip.gripper_open is None:
        grip = np.full(len(q_u), motors.gripper_value(gripper_open))
    else:  # the gripper signal at each output frame: the clip's state at the frame at or before it
        g = np.where(clip.gripper_open, motors.gripper_open, motors.gripper_closed)
        t_out = t_s[0] + np.arange(len(q_u)) / out_fps if resampled else t_s
        k = np.clip(np.searchsorted(np.asarray(clip.t_s) - clip.t_s[0], t_out - t_s[0] + 1e-9, side="right") - 1, 0, len(g) - 1)
        grip = g[k]
    state = motors.values(q_u, grip)
    action = np.concatenate([state[1:], state[-1:]], axis=0)
    return Episode(str(path), task or task_from_name(path), out_fps, state, action, q_u, resampled, held)


def features(motors: MotorMap) -> dict:
    """The dataset features of the follower's joints, as ``lerobot-record`` builds them."""
    from lerobot.utils.feature_utils import hw_to_dataset_features

    hw = {k: float for k in motors.keys}
    return {**hw_to_dataset_features(hw, "observation"), **hw_to_dataset_features(hw, "action")}


def write_dataset(episodes: list[Episode], out: str | Path, repo_id: str, motors: MotorMap, robot_type: str):
    """One LeRobot dataset at ``out`` (which must not exist), one episode per entry."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rates = sorted({e.fps for e in episodes})
    if len(rates) != 1:
        raise ValueError(f"the clips have different frame rates {rates}; give --fps to put them all on one clock")
    ds = LeRobotDataset.create(repo_id, rates[0], features(motors), root=out, robot_type=robot_type, use_videos=False)
    try:
        for e in episodes:
            for k in range(len(e.state)):
                ds.add_frame({"observation.state": e.state[k].astype(np.float32), "action": e.action[k].astype(np.float32),
                              "task": e.task})  # fmt: skip
            ds.save_episode()
    finally:
        ds.finalize()
    return ds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ocra-lerobot", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export", help="retargeted clips -> one LeRobot dataset (one episode per input)")
    e.add_argument("inputs", nargs="+", help="clips, folders or globs (BVH, rosbag2, CSV/NPZ, video)")
    e.add_argument("--out", required=True, help="the dataset folder (must not exist)")
    e.add_argument("--repo-id", default="local/ocra_retargeted", help="the dataset's repo id (stored in its metadata; nothing is uploaded)")
    e.add_argument("--task", default=None, help="the task string of every episode (default: each file's name)")
    e.add_argument("--robot", default="so101", help="the ocra-torch robot (default so101)")
    e.add_argument("--robot-type", default="so101_follower", help="robot_type in the dataset's metadata")
    e.add_argument("--fps", type=int, default=None, help="resample every clip to this rate (default: the clip's own)")
    e.add_argument("--timing", choices=("source", "retime"), default="source", help="ocra retarget's timing (default source)")
    e.add_argument("--side", choices=("right", "left"), default="right", help="the arm of the recording")
    e.add_argument("--gripper", choices=("open", "closed"), default="open", help="the gripper of clips without a gripper signal")
    e.add_argument("--gripper-open-pos", type=float, default=100.0)
    e.add_argument("--gripper-closed-pos", type=float, default=0.0)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from ocra_torch.offline.retarget import RetargetConfig
    from ocra_torch.offline.runner import expand_inputs
    from ocra_torch.robots import load_robot

    out = Path(args.out)
    if out.exists():
        print(f"ocra-lerobot: {out} exists; give a new folder for the dataset", file=sys.stderr)
        return 2
    paths = expand_inputs(args.inputs)
    if not paths:
        print("ocra-lerobot: no inputs found", file=sys.stderr)
        return 2
    model, rcfg = load_robot(args.robot)
    motors = MotorMap(model.joint_names, gripper_open=args.gripper_open_pos, gripper_closed=args.gripper_closed_pos)
    base = RetargetConfig()
    cfg = replace(base, sequence=replace(base.sequence, timing=args.timing))
    episodes = []
    for p in paths:
        ep = episode_from_clip(p, model, rcfg.loss, motors, args.task, args.fps, cfg, args.gripper == "open", args.side)
        note = f", resampled to {ep.fps} fps" if ep.resampled else ""
        held = f", {ep.held_frames} frames without a solution hold the pose before" if ep.held_frames else ""
        print(f"{p}: {len(ep.state)} frames at {ep.fps} fps{note}{held}; task {ep.task!r}")
        episodes.append(ep)
    write_dataset(episodes, out, args.repo_id, motors, args.robot_type)
    print(f"wrote {len(episodes)} episodes ({sum(len(e.state) for e in episodes)} frames) to {out} (repo id {args.repo_id})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
