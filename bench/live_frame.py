"""The live frame end to end, alone in its process: ``Retargeter.solve`` with its defaults along
a robot's reachable stream, target in, command with its loss terms and EE error out
(``python bench/live_frame.py [--robots rx200,panda] [--frames 600] [--hypotheses] [--no-command] [--pause-ms MS] [--still]``).

The same loop as ``bench/live.py``'s ``retargeter_end_to_end`` row, without the other solvers
timed in between; one torch thread, as a live node runs it. ``--hypotheses``: with the
multi-hypothesis search (``RetargeterConfig(hypotheses=HypothesisConfig())``, off by default).
``--no-command``: without the jerk-limited command generator (``command=None``: the command is
the solution), so that its cost shows against the default in the same run. ``--pause-ms``:
each frame after that long idle (a live node's timer waits about 33 ms between frames at 30 Hz;
the caches are then cold); the back-to-back figure is printed beside it, from the same process.

``--still``: instead, ``ocra bench --motion``'s still-arm rows (a still arm with 1 cm keypoint
noise, a steady and a noisy hand frame, the worst of 10 noise draws and their mean) with this
command generator (``--synchronization``, ``--target-velocity``).

``--motion DIR``: the commanded motion instead of the time, on every BVH clip of ``DIR`` (read
and normalised as ``ocra bench --motion`` does; the Retargeter filters its input itself) and on
a slow stream the robots can follow (``slow sine``: the FK of each joint swinging 0.4 rad at
0.15 Hz about the middle of its range, 10 s), streamed live at 30 Hz through the
``Retargeter``: per clip and robot, the velocity / acceleration / jerk violations by divided
differences (``command.metrics``), the jerk RMS, the lag of the command behind the solution
(``command.metrics.lag_s``, joints and EE), the EE distance between them, and the
generator's time per step (``command.track_path`` of the same solutions); and the same for the per-step velocity clip of the same solutions
(each command at most URDF velocity x dt from the one before: the rule the Retargeter applied
before the jerk-limited generator). ``--target-velocity`` and ``--synchronization`` set the
generator's ``JerkLimitConfig`` (default: the ``Retargeter``'s), for the latency too.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def frame_latency(name: str, frames: int, fps: float = 30.0, hypotheses: bool = False, command=True, pause_s: float = 0.0) -> dict:
    """Median, p99 and max (ms) of ``Retargeter.solve`` over the stream (the first frame
    excluded); ``pause_s``: idle (``time.sleep``) before each frame."""
    from ocra_torch.bench.workloads import stream_targets
    from ocra_torch.retargeter import Retargeter, RetargeterConfig
    from ocra_torch.solvers.hypotheses import HypothesisConfig
    from ocra_torch.robots import load_robot

    model, cfg = load_robot(name)
    _, targets = stream_targets(model, frames)
    stream = [targets[k] for k in range(frames)]
    rcfg = RetargeterConfig(hypotheses=HypothesisConfig() if hypotheses else None)
    if command is not True:  # False: no generator; a JerkLimitConfig: that one
        rcfg = RetargeterConfig(hypotheses=rcfg.hypotheses, command=command or None)
    rt = Retargeter(model, cfg.loss, rcfg)
    rt.warm_up()
    times = []
    for k, target in enumerate(stream):
        if pause_s > 0:
            time.sleep(pause_s)
        t0 = time.perf_counter()
        res = rt.solve(target, t_s=k / fps)
        times.append(time.perf_counter() - t0)
        if not res.ok:
            raise RuntimeError(f"{name} frame {k}: {res.reason}")
    ms = np.asarray(times[1:]) * 1e3
    return {"robot": name, "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def per_step_clip(q_sol: np.ndarray, t_s: np.ndarray, model) -> np.ndarray:
    """The per-step velocity clip of a solution stream: each command at most URDF velocity x dt
    from the one before, toward the solution, within the joint limits."""
    out = q_sol.copy()
    for k in range(1, len(out)):
        step = model.velocity_np * (t_s[k] - t_s[k - 1])
        out[k] = np.clip(out[k - 1] + np.clip(q_sol[k] - out[k - 1], -step, step), model.lower_np, model.upper_np)
    return out


def slow_sine(model, seconds: float = 10.0, fps: float = 30.0):
    """``(t_s, targets)``: the FK of each joint swinging 0.4 rad at 0.15 Hz about the middle of its range."""
    from ocra_torch.loss.objective import fk_targets

    t_s = np.arange(int(seconds * fps)) / fps
    lo = np.where(np.isfinite(model.lower_np), model.lower_np, -np.pi)
    hi = np.where(np.isfinite(model.upper_np), model.upper_np, np.pi)
    q = (lo + hi) / 2 + 0.4 * np.sin(2 * np.pi * 0.15 * t_s[:, None] + np.arange(model.dof))
    return t_s, fk_targets(model, torch.as_tensor(q, dtype=model.dtype))


def motion_rows(name: str, motion_dir: str, command=None) -> list[dict]:
    """Per clip (and the slow sine): the live commands' limits, jerk, lag and EE distance to the
    solution, for the Retargeter (``command``: its JerkLimitConfig, default the default) and for
    the per-step clip of its solutions."""
    from dataclasses import replace

    from ocra_torch.bench.motion import read_clips
    from ocra_torch.command import JerkLimiter, lag_s, motion_report, track_path
    from ocra_torch.offline.retarget import RetargetConfig, prepare_targets
    from ocra_torch.retargeter import LIVE_COMMAND, Retargeter, RetargeterConfig
    from ocra_torch.robots import load_robot

    model, cfg = load_robot(name, dtype=torch.float64)
    cont = ~model.bounded.numpy()
    rcfg = RetargeterConfig(command=command or LIVE_COMMAND)
    streams = [(clip, t_s, prepare_targets(model, frames, replace(RetargetConfig(), filter=None), t_s)[0])  # the Retargeter filters
               for clip, t_s, frames in read_clips(motion_dir)] + [("slow sine", *slow_sine(model))]  # fmt: skip
    rows = []
    for clip, t_s, targets in streams:
        rt = Retargeter(model, cfg.loss, rcfg)
        rt.warm_up()
        res = [rt.solve(targets[k], float(t)) for k, t in enumerate(t_s)]
        q_cmd = np.array([r.q_rad if r.ok else np.full(model.dof, np.nan) for r in res])
        q_sol = np.array([r.q_solution_rad if r.ok else np.full(model.dof, np.nan) for r in res])
        p_sol = model.fk(torch.as_tensor(q_sol)).p_root_ee.numpy()
        t0 = time.perf_counter()  # the generator alone, on the same solutions
        track_path(q_sol, t_s, JerkLimiter.for_model(model, rcfg.command))
        us = 1e6 * (time.perf_counter() - t0) / len(t_s)
        for method, q in (("jerk-limited", q_cmd), ("per-step clip", per_step_clip(q_sol, t_s, model))):
            rep = motion_report(q, t_s, model.velocity_np, model.acceleration_np, model.jerk_np, cont)
            p = model.fk(torch.as_tensor(q)).p_root_ee.numpy()
            d_mm = 1e3 * np.linalg.norm(p - p_sol, axis=1)
            rows.append({"robot": name, "clip": clip, "method": method, "frames": len(t_s),
                         "v_viol": rep.velocity_violations, "a_viol": rep.acceleration_violations,
                         "j_viol": rep.jerk_violations, "jerk_rms": rep.jerk_rms,
                         "lag_q_s": lag_s(q, q_sol, t_s, max_lag_s=2.0, continuous=cont),
                         "lag_ee_s": lag_s(p, p_sol, t_s, max_lag_s=2.0),
                         "ee_to_solution_mm": float(np.nanmedian(d_mm)), "generator_us": us if method == "jerk-limited" else 0.0})  # fmt: skip
    return rows


def still_rows(name: str, command) -> str:
    """The still-arm rows (steady and noisy hand frame) of ``ocra bench --motion`` for one robot
    with the live command generator ``command``: gripper travel per 10 s, worst draw (mean), cm."""
    from ocra_torch.bench.motion import MotionBenchConfig, still_arm_row
    from ocra_torch.retargeter import RetargeterConfig
    from ocra_torch.robots import load_robot

    model, cfg = load_robot(name, dtype=torch.float64)
    rows = [still_arm_row(model, cfg.loss, MotionBenchConfig(), noisy, RetargeterConfig(command=command)) for noisy in (False, True)]
    return ", ".join(f"{what} {r['gripper_travel_cm']:.2f} ({r['gripper_travel_cm_mean']:.2f}) cm"
                     for what, r in zip(("steady hand frame", "noisy hand frame"), rows))  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="rx200,panda")
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--hypotheses", action="store_true", help="with the multi-hypothesis search")
    p.add_argument("--no-command", action="store_true", help="without the jerk-limited command generator (command=None)")
    p.add_argument("--pause-ms", type=float, default=0.0, help="idle before each frame, as a node's timer waits (default 0)")
    p.add_argument("--still", action="store_true", help="the still-arm rows of ocra bench --motion with this command generator")
    p.add_argument("--motion", metavar="DIR", help="the commanded motion on every BVH clip of DIR, not the time")
    p.add_argument("--target-velocity", choices=("zero", "estimate"), help="JerkLimitConfig.target_velocity (default: the Retargeter's)")
    p.add_argument("--synchronization", choices=("joint", "time"), help="JerkLimitConfig.synchronization (default: the Retargeter's)")
    args = p.parse_args(argv)
    from dataclasses import replace

    from ocra_torch.retargeter import LIVE_COMMAND

    jc = replace(LIVE_COMMAND,
                 **{k: v for k, v in (("target_velocity", args.target_velocity), ("synchronization", args.synchronization)) if v})
    torch.set_num_threads(1)
    for name in args.robots.split(","):
        if args.still:
            print(f"{name}, command {jc}: " + still_rows(name, jc))
            continue
        if args.motion:
            print(f"{name}, command {jc}")
            print(f"{'clip':30s} {'method':14s} v/a/j violations  jerk RMS  lag q / EE s  EE to solution mm  generator us")
            rows = motion_rows(name, args.motion, jc)
            for r in rows:
                print(f"{r['clip']:30s} {r['method']:14s} {r['v_viol']:4d} {r['a_viol']:4d} {r['j_viol']:4d}    {r['jerk_rms']:8.1f}"
                      f"  {r['lag_q_s']:.3f} / {r['lag_ee_s']:.3f}  {r['ee_to_solution_mm']:7.1f}  {r['generator_us']:6.0f}")
            for method in ("jerk-limited", "per-step clip"):
                m = [r for r in rows if r["method"] == method and r["clip"] != "slow sine"]
                print(f"{'clips, mean':30s} {method:14s} {sum(r['v_viol'] for r in m):4d} {sum(r['a_viol'] for r in m):4d} "
                      f"{sum(r['j_viol'] for r in m):4d}    {np.mean([r['jerk_rms'] for r in m]):8.1f}  "
                      f"{np.mean([r['lag_q_s'] for r in m]):.3f} / {np.mean([r['lag_ee_s'] for r in m]):.3f}  "
                      f"{np.mean([r['ee_to_solution_mm'] for r in m]):7.1f}")
            continue
        what = (" (with the search)" if args.hypotheses else "") + (" (no command generator)" if args.no_command else "")
        for pause_ms in sorted({0.0, args.pause_ms}):
            r = frame_latency(name, args.frames, hypotheses=args.hypotheses, command=False if args.no_command else jc, pause_s=pause_ms / 1e3)
            when = f", {pause_ms:g} ms idle before each frame" if pause_ms else ", back to back"
            print(f"{r['robot']}{what}{when}: Retargeter.solve median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms")


if __name__ == "__main__":
    main()
