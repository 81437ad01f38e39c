"""02 - the camera tracker on a video file, frame by frame into the Retargeter: joint commands.

What a live teleoperation loop does, with a video file standing in for the camera:
MediaPipe pose + hands (``ocra_torch.tracking.ArmTracker``) -> the arm in robot axes ->
mirrored / normalised to the robot (``TargetMaker``) -> one ``Retargeter.solve`` per frame
(warm-started, within the joint limits and the URDF joint velocities) -> a command.
Frames without a person or without a visible arm give no command. Exit status 1 when no
frame of the video gave a command (e.g. no person in it).

    .venv/bin/python examples/02_live_from_video.py VIDEO [--robot rx200] [--side right]
        [--max-frames N] [--csv commands.csv] [--quiet]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys

from ocra_torch.retargeter import Retargeter
from ocra_torch.robots import load_robot
from ocra_torch.tracking import ArmTracker, TrackerConfig, open_source
from ocra_torch.tracking.target import TargetMaker


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("video", help="a video file (anything OpenCV reads: .mp4, .avi, ...)")
    ap.add_argument("--robot", default="rx200", help="built-in robot name or robot YAML (default rx200)")
    ap.add_argument("--side", default="right", choices=("right", "left"), help="the person's arm that drives the robot")
    ap.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    ap.add_argument("--csv", default=None, help="also write one row per frame: frame, t_s, status, gripper_open, joints, loss, ee_error_m")
    ap.add_argument("--quiet", action="store_true", help="print only the summary, not one line per frame")
    args = ap.parse_args(argv)

    model, cfg = load_robot(args.robot)
    make_target = TargetMaker(model.proportions())  # left arm -> mirrored; then normalised to the robot
    rt = Retargeter(model, cfg.loss)
    rt.warm_up()  # pay the one-time costs of a first solve here, not on the first video frame
    # A recording need not start with the T-pose calibration a live camera asks for.
    tracker = ArmTracker(TrackerConfig(side=args.side, require_calibration=False))

    try:
        source = open_source(args.video)  # also takes "webcam", "oakd", a folder of images
    except (ValueError, FileNotFoundError) as exc:
        print(f"cannot open {args.video}: {exc}", file=sys.stderr)
        return 2
    rows, persons, arms, commanded = [], 0, 0, 0
    try:
        with source:
            for frame in source:
                if args.max_frames is not None and frame.index >= args.max_frames:
                    break
                out = tracker.process(frame)
                person = out.detection is not None and out.detection.pose is not None
                persons += person
                q_rad, loss, ee_m = [math.nan] * model.dof, math.nan, math.nan
                if not person:
                    status = "no person"
                elif out.arm is None:
                    status = f"no {args.side} arm"  # a person, but the arm is hidden or out of view
                else:
                    arms += 1
                    r = rt.solve(make_target(out.arm), t_s=frame.t_s)
                    status = "ok" if r.ok else f"no command: {r.reason}"
                    if r.ok:  # r.q_rad is what a robot would be sent
                        commanded += 1
                        q_rad, loss, ee_m = list(r.q_rad), r.loss, r.ee_error_m
                rows.append([frame.index, frame.t_s, status, int(out.gripper_open), *q_rad, loss, ee_m])
                if not args.quiet:
                    grip = "open" if out.gripper_open else "closed"
                    cmd = " ".join(f"{n}={v:+.3f}" for n, v in zip(model.joint_names, q_rad)) if status == "ok" else ""
                    ee = f" ee_error_mm={1e3 * ee_m:.1f}" if status == "ok" else ""
                    print(f"frame {frame.index:4d} t={frame.t_s:6.3f}s {status:10s} gripper={grip:6s} {cmd}{ee}")
    finally:
        tracker.close()

    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["frame", "t_s", "status", "gripper_open", *model.joint_names, "loss", "ee_error_m"])
            w.writerows(rows)
    print(f"{len(rows)} frames: {persons} with a person, {arms} with the {args.side} arm, {commanded} commanded"
          + (f"; wrote {args.csv}" if args.csv else ""))
    if not rows:
        print(f"{args.video}: the video has no frames", file=sys.stderr)
        return 1
    if persons == 0:
        print(f"no person found in any of the {len(rows)} frames of {args.video}", file=sys.stderr)
        return 1
    if commanded == 0:
        print(f"no command: the {args.side} arm was not seen in {args.video} (try --side)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
