"""The ``ocra`` command: ``ocra demo``, ``ocra retarget``, ``ocra robots``, ``ocra bench``, ``ocra parity``, ``ocra live``."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace

# Before torch loads OpenMP: its worker threads sleep when a parallel region ends instead of
# spinning. A spinning worker takes a core from the native kernels' own threads (the offline
# branch tracks run two chains in two threads; a torch op of a few thousand elements, e.g. the
# sine reparametrisation of the restart draws, is enough to wake torch's workers): the
# keyframe multi-start took 6.1 ms instead of 4.0-4.5 ms, and the sequence solve of the shared
# clips 16-20 % longer. A value set by the user wins (OMP_WAIT_POLICY=ACTIVE: spinning).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# torch and the library load in the command that runs, not to build the parser: `ocra --help`
# and a usage error answer at once instead of after the library's 3-4 s of imports


def int_at_least(low: int):
    """An argparse type: an integer >= ``low``; anything else is a usage error naming the range."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def _warm_solver(text: str) -> str:
    from ..retargeter import WARM_SOLVERS

    if text not in WARM_SOLVERS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(WARM_SOLVERS)}, got {text!r}")
    return text


def _add_warm_solver_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--warm-solver", type=_warm_solver, default=None, metavar="lbfgs|slsqp",
                   help="warm-start solver: lbfgs (warm L-BFGS, the default) or slsqp (the reference's)")


def _retargeter_config(args: argparse.Namespace):
    """The live Retargeter's settings: its defaults, with ``--warm-solver`` where given."""
    from ..retargeter import RetargeterConfig

    return RetargeterConfig() if args.warm_solver is None else RetargeterConfig(warm_solver=args.warm_solver)


def _add_robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=None, help="built-in robot name or robot YAML file (default: rx200)")
    p.add_argument("--urdf", default=None, help="any other arm: its URDF file (needs --ee)")
    p.add_argument("--ee", default=None, help="end-effector link name (with --urdf, or to override)")
    p.add_argument("--chain", default=None, help="chain-point preset of the robot config (e.g. 'reference')")
    _add_tool_axes_arg(p)


def _add_loss_weights_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loss-weights", type=_loss_weights, default=None, metavar="ALPHA,BETA,GAMMA",
                   help="the loss weights: chain shape, orientation, EE position (default: the robot config's; docs/robots.md)")


def _loss_weights(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(x) for x in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v < float("inf") for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers >= 0, ALPHA,BETA,GAMMA (e.g. 0.1,2,13.4), got {text!r}")
    return values


def _tool_axes(text: str) -> tuple[str, str]:
    from ..model.rotations import tool_rotation

    parts = tuple(a.strip() for a in text.split(","))
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected APPROACH,GRASP (e.g. +z,+y), got {text!r}")
    try:
        tool_rotation(*parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return parts


def _units_arg(text: str) -> str:
    from ..offline.bvh import units_scale
    from ..offline.inputs import parse_units

    value = parse_units(text)
    if value != "auto":
        try:
            units_scale(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (or auto)") from None
    return text


def _add_tool_axes_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tool-axes", type=_tool_axes, default=None, metavar="APPROACH,GRASP",
                   help="the EE link axes the gripper points and closes along, e.g. +z,+y (default: the robot's; +x,+y)")


def _three_floats(what: str):
    """An argparse type: three comma-separated finite numbers (``what`` names them in errors)."""

    def parse(text: str) -> tuple[float, float, float]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != 3 or not all(v == v and abs(v) != float("inf") for v in values):
            raise argparse.ArgumentTypeError(f"expected {what}: three comma-separated finite numbers, got {text!r}")
        return values

    parse.__name__ = what
    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _add_workspace_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("workspace map: where the human arm lands about the robot shoulder (docs/robots.md)")
    g.add_argument("--workspace", choices=("default", "identity"), default=None,
                   help="default: the robot's own map (its YAML's workspace:); identity: none, the reference's normalisation")
    g.add_argument("--workspace-rpy", type=_three_floats("R,P,Y degrees"), default=None, metavar="R,P,Y",
                   help="instead: turn the arm by roll, pitch, yaw degrees about the robot shoulder (e.g. 0,-75,0: raised 75 deg forward)")
    g.add_argument("--workspace-offset", type=_three_floats("X,Y,Z metres"), default=None, metavar="X,Y,Z",
                   help="instead: move the target elbow and hand by X,Y,Z m (robot root frame)")
    g.add_argument("--workspace-scale", type=_positive_float, default=None, metavar="S",
                   help="instead: scale the arm by S (uniform and metric normalisation only)")


def _workspace(args: argparse.Namespace):
    """``(given, map)`` from the workspace flags: ``given`` False when none is set; ``map`` None
    for the robot's default, else the WorkspaceMap (``--workspace-*`` build one, unset parts the identity's)."""
    from ..model.robot import WorkspaceMap

    choice = getattr(args, "workspace", None)
    parts = [getattr(args, f"workspace_{k}", None) for k in ("rpy", "offset", "scale")]
    if any(v is not None for v in parts):
        if choice is not None:
            raise ValueError(f"--workspace {choice} and --workspace-rpy / -offset / -scale exclude each other: give one")
        rpy, offset, scale = parts
        return True, WorkspaceMap(rpy or (0.0, 0.0, 0.0), offset or (0.0, 0.0, 0.0), 1.0 if scale is None else scale)
    if choice is None:
        return False, None
    return True, (WorkspaceMap() if choice == "identity" else None)


def _load(args: argparse.Namespace, dtype=None):
    """The robot of the ``--robot`` / ``--urdf`` / workspace flags (``dtype`` default float64)."""
    import torch

    from ..robots import load_robot

    dtype = torch.float64 if dtype is None else dtype

    _, workspace = _workspace(args)  # None: the robot's default
    if workspace is not None and workspace.scale != 1.0:  # demo and live normalise in direction mode
        raise ValueError(f"--workspace-scale {workspace.scale:g}: ocra {args.command} normalises in direction mode, where the "
                         "lengths are the robot's; leave it out (scale applies to uniform / metric, ocra retarget --config)")
    return load_robot(args.robot, urdf=args.urdf, ee_link=args.ee, chain=args.chain, tool_axes=args.tool_axes, dtype=dtype,
                      device=args.device, workspace=workspace)


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import format_summary, run_demo

    model, cfg = _load(args)
    loss = replace(cfg.loss, kind=args.loss).with_weights(args.loss_weights)
    out = run_demo(model, args.out, loss, _retargeter_config(args), args.fps, args.duration)
    print(format_summary(out))
    return 0 if out.trajectory.valid.any() else 1


def cmd_robots(args: argparse.Namespace) -> int:
    from ..robots import builtin_robots, load_config

    print(f"{'name':8s} {'dof':>3s}  {'end effector':24s} joints / description")
    for name in builtin_robots():
        cfg = load_config(name)
        try:
            model = cfg.build()
            dof, joints = str(model.dof), ", ".join(model.joint_names)
        except (FileNotFoundError, ValueError) as exc:
            dof, joints = "?", f"(cannot load: {exc})"
        print(f"{name:8s} {dof:>3s}  {cfg.ee_link:24s} {joints}")
        print(f"{'':8s} {'':3s}  {'':24s} {cfg.description}")
    print("Any other arm: --urdf PATH --ee LINK")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from ..bench.cli import cmd_bench as run  # the bench package only when asked for

    return run(args)


def cmd_parity(args: argparse.Namespace) -> int:
    try:
        from ..parity.compare import run_parity
    except ImportError as exc:
        print(f"ocra parity: {exc}", file=sys.stderr)
        return 2
    args.device = "cpu"
    model, cfg = _load(args)
    run_parity(model, cfg, frames=args.frames, json_path=args.json)
    return 0


def _filter_args(r, args: argparse.Namespace):
    """``ocra retarget``'s input-filter flags applied to RetargetConfig ``r``."""
    from ..targets.filter import FilterConfig

    flags = {"min_cutoff_hz": ("--filter-min-cutoff", args.filter_min_cutoff), "beta": ("--filter-beta", args.filter_beta),
             "deadband": ("--deadband", args.deadband)}
    tuned = {k: v for k, (_, v) in flags.items() if v is not None}
    if args.no_filter:
        if tuned:
            given = ", ".join(flags[k][0] for k in tuned)
            raise ValueError(f"--no-filter turns the input filter off; it cannot take {given} as well")
        return replace(r, filter=None)
    return replace(r, filter=replace(r.filter or FilterConfig(), **tuned)) if tuned else r


def cmd_retarget(args: argparse.Namespace) -> int:
    from ..offline.runner import load_offline_config, run_batch

    cfg = load_offline_config(
        args.config, robot=args.robot, urdf=args.urdf, ee_link=args.ee, tool_axes=args.tool_axes, device=args.device, jobs=args.jobs,
        ray_address=args.ray, loss_kind=args.loss, loss_weights=args.loss_weights,
    )
    if args.force:
        cfg = replace(cfg, force=True)
    if args.debug:
        cfg = replace(cfg, debug=True)
    r = cfg.retarget
    if args.mode:
        r = replace(r, mode=args.mode)
    if args.timing:
        r = replace(r, sequence=replace(r.sequence, timing=args.timing))
    if args.retime_pace or args.retime_jerk:
        r = replace(r, sequence=replace(r.sequence, retime_pace=r.sequence.retime_pace or args.retime_pace,
                                        retime_jerk=r.sequence.retime_jerk or args.retime_jerk))  # fmt: skip
    scales = {f"{k}_scale": getattr(args, f"{k}_scale") for k in ("velocity", "acceleration", "jerk")}
    scales = {k: v for k, v in scales.items() if v is not None}
    if scales:
        r = replace(r, sequence=replace(r.sequence, command=replace(r.sequence.command, **scales)))
    if args.chunk is not None:
        r = replace(r, chunk_frames=args.chunk)
    if args.starts is not None:
        r = replace(r, multistart=replace(r.multistart, num_starts=args.starts))
    if args.sweeps is not None:
        r = replace(r, sweeps=args.sweeps)
    r = _filter_args(r, args)
    given, workspace = _workspace(args)
    if given:
        r = replace(r, normalize=replace(r.normalize, workspace=workspace))
    inp = cfg.input if args.side is None else replace(cfg.input, side=args.side)
    if args.units is not None:
        inp = replace(inp, units=args.units)
    outs = cfg.outputs
    if args.rrd is not None:  # else the config's (default: a single input only)
        outs = replace(outs, rrd=args.rrd)
    if args.plot is not None:
        outs = replace(outs, plot=args.plot)
    if args.bag:
        outs = replace(outs, bag=True)
    cfg = replace(cfg, retarget=r, input=inp, outputs=outs)
    results = run_batch(args.inputs, args.out, cfg, show_progress=not args.quiet)
    return 1 if any(x.status == "failed" for x in results) else 0


def cmd_live(args: argparse.Namespace) -> int:
    import torch

    from .live import LiveConfig, run_live

    torch.set_num_threads(args.threads)
    args.device = "cpu"
    model, cfg = _load(args)
    live = LiveConfig(
        source=args.source,
        viewer=args.viewer,
        viewer_bind=args.viewer_bind,
        rrd_path=args.rrd,
        side=args.side,
        realtime=not args.fast,
        calibrate=args.calibrate,
        max_frames=args.max_frames,
        duration_s=args.duration,
        preview=args.preview,
    )
    summary = run_live(model, cfg.loss.with_weights(args.loss_weights), live, _retargeter_config(args))
    print(f"ocra live: {summary}")
    return 0 if summary.commanded > 0 else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ocra", description="OCRA human-to-robot arm motion retargeting (PyTorch)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("demo", help="retarget the built-in demo motion onto a robot and write the trajectory")
    _add_robot_args(p)
    _add_loss_weights_arg(p)
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--duration", type=float, default=8.0, help="motion length in seconds (default 8)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--loss", choices=("exact", "reference"), default="exact", help="loss variant (default exact)")
    _add_warm_solver_arg(p)
    p.add_argument("--device", default="cpu", help="torch device for the multi-start solve (cpu, cuda)")
    _add_workspace_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "retarget", help="retarget recorded motion (BVH, rosbag2, CSV/NPZ keypoints, video) into joint trajectories"
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="files, folders (searched recursively) or glob patterns")
    p.add_argument("--robot", default=None, help="built-in robot name or robot YAML file (default: rx200)")
    p.add_argument("--urdf", default=None, help="any other arm: its URDF file (needs --ee)")
    p.add_argument("--ee", default=None, help="end-effector link name (with --urdf)")
    _add_tool_axes_arg(p)
    _add_loss_weights_arg(p)
    p.add_argument("--out", required=True, help="output folder (one sub-folder per input)")
    p.add_argument("--mode", choices=("sequence", "multistart", "per-frame"), default=None, help="default: sequence")
    p.add_argument(
        "--timing", choices=("source", "retime"), default=None,
        help="sequence mode: the clip's clock, jerk-limited (source, default), or the time-optimal clock of the chosen poses (retime)",
    )
    p.add_argument("--retime-pace", action="store_true", help="retime: no step faster than in the clip (the clip only stretches)")
    p.add_argument("--retime-jerk", action="store_true",
                   help="retime: track the retimed path jerk-limited too (within the jerk limits; lags the poses)")
    for name, what in (("velocity", "the URDF velocity"), ("acceleration", "the robot's acceleration"), ("jerk", "the robot's jerk")):
        p.add_argument(f"--{name}-scale", type=_positive_float, default=None, metavar="S",
                       help=f"sequence mode: the output's {name} limit as a multiple of {what} limit (default 1)")
    p.add_argument("--device", default=None, help="torch device (cpu, cuda)")
    p.add_argument("--jobs", type=int_at_least(1), default=None, help="parallel worker processes, >= 1 (default 1)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="fan the inputs out over a Ray cluster ('local' starts one)")
    p.add_argument("--config", default=None, help="YAML file of OfflineConfig settings (command-line options win)")
    p.add_argument("--side", choices=("right", "left"), default=None, help="which arm of the recording (default right)")
    p.add_argument("--units", type=_units_arg, default=None, metavar="auto|cm|m|mm|inch|M",
                   help="BVH units: auto (from the arm's lengths, the default), a name, or metres per file unit")
    p.add_argument("--loss", choices=("exact", "reference"), default=None, help="loss variant (default: the robot's, exact)")
    p.add_argument("--chunk", type=int_at_least(1), default=None, help="frames solved at once, >= 1 (default 1024)")
    p.add_argument("--starts", type=int_at_least(1), default=None, help="multi-start K, >= 1 (default 8)")
    p.add_argument("--sweeps", type=int_at_least(0), default=None,
                   help="multistart mode: up to N >= 0 propagation sweeps along each chunk after the multi-start (default 0; CPU)")
    p.add_argument("--no-filter", action="store_true",
                   help="retarget the targets as read: no One Euro filter and deadband (docs/offline.md, Input filtering)")
    p.add_argument("--filter-min-cutoff", type=float, default=None, metavar="HZ",
                   help="input filter: the One Euro filter's cutoff at rest (default 0.6 Hz)")
    p.add_argument("--filter-beta", type=float, default=None, metavar="B",
                   help="input filter: the cutoff's rise with speed, Hz per arm length/s (default 6.8; higher: less lag, more jitter)")
    p.add_argument("--deadband", type=float, default=None, metavar="FRACTION",
                   help="input filter: each keypoint's deadband, a fraction of the robot's arm length (default 0.09; 0: none)")
    p.add_argument("--rrd", action=argparse.BooleanOptionalAction, default=None,
                   help="write a rerun recording per input, or not (default: for a single input only)")
    p.add_argument("--plot", action=argparse.BooleanOptionalAction, default=None,
                   help="write a PNG plot per input, or not (default: for a single input only)")
    p.add_argument("--bag", action="store_true", help="also write a rosbag2 of sensor_msgs/JointState")
    p.add_argument("--force", action="store_true", help="redo inputs whose outputs are already complete (their own folders only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--debug", action="store_true", help="print the traceback of each failed input")
    _add_workspace_args(p)
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser("live", help="camera/video/synthetic arm -> tracker -> retargeter -> rerun viewer, no ROS")
    _add_robot_args(p)
    _add_loss_weights_arg(p)
    p.add_argument("--source", default="webcam", help="synthetic | webcam | webcam:N | oakd | oakd:rgb | VIDEO | images")
    p.add_argument("--viewer", choices=("spawn", "serve", "save"), default="spawn", help="native viewer, web viewer, or --rrd file")
    p.add_argument("--rrd", default=None, help="with --viewer save: the .rrd file to write")
    p.add_argument("--viewer-bind", default="127.0.0.1", metavar="IP",
                   help="spawn/serve: the address the viewer listens on (default 127.0.0.1, this machine only; 0.0.0.0 = every interface)")
    p.add_argument("--side", choices=("right", "left"), default="right", help="the operator's arm (default right)")
    p.add_argument("--fast", action="store_true", help="video/synthetic: as fast as possible, not at the source's pace")
    p.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=None, help="T-pose first (default: cameras only)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--duration", type=float, default=8.0, help="synthetic: motion length in seconds")
    p.add_argument("--preview", action="store_true", help="show the camera image with the skeleton (c: calibrate, q: quit)")
    _add_warm_solver_arg(p)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: fastest for one-frame solves)")
    _add_workspace_args(p)
    p.set_defaults(func=cmd_live)

    p = sub.add_parser("robots", help="list the built-in robots")
    p.set_defaults(func=cmd_robots)

    p = sub.add_parser("bench", help="benchmark solve latency, batch throughput and FK + gradient cost")
    p.add_argument("--robots", default="rx200,panda", help="comma-separated robots (default rx200,panda)")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    p.add_argument("--batch-sizes", default="1,64,1024,8192", help="batch sizes for throughput and FK timing")
    p.add_argument("--frames", type=int, default=300, help="frames of the warm-started stream (default 300)")
    p.add_argument("--cold-frames", type=int, default=100, help="random targets for the cold SLSQP run (default 100)")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    p.add_argument(
        "--compare-reference", action="store_true",
        help="run the performance suite (live, offline, floor, quality) against the JAX/PyRoki reference (parity extra)",
    )
    p.add_argument("--sections", default=None, help="comma-separated sections (stream,batch,fk_grad,cold_slsqp,live,offline,floor,quality)")
    p.add_argument("--markdown", default=None, help="write the suite's markdown table here (default: beside --json)")
    p.add_argument("--repeats", type=int, default=3, help="live section: passes over the stream (default 3)")
    p.add_argument("--live-pause-ms", type=float, default=0.0,
                   help="live section: idle before each timed frame, as a node's timer waits (default 0: back to back)")
    p.add_argument("--offline-frames", type=int, default=10000, help="offline section: sequence length (default 10000)")
    p.add_argument("--offline-chunk", type=int, default=2048, help="offline section: frames per batched solve (default 2048)")
    p.add_argument("--quality-random", type=int, default=400, help="quality section: random reachable targets (default 400)")
    p.add_argument("--quality-clip-frames", type=int, default=None, help="quality section: frames per motion clip (default all)")
    p.add_argument("--best-of", type=int, default=256, help="quality section: starts of the best-known solve (default 256)")
    p.add_argument("--motion-dir", dest="motion_dir", default=None, metavar="DIR",
                   help="BVH clips: quality sections (default ../shared/motion); --offline (default the demo motion)")
    p.add_argument("--motion", default=None, metavar="DIR",
                   help="instead: fidelity on the BVH clips of DIR per clip and robot (per-frame best, live, offline, reference; "
                        "docs/benchmarks.md); with --offline: that bench's clips")
    p.add_argument("--motion-robots", default="rx200,panda,ur5,so101", help="with --motion: robots (default rx200,panda,ur5,so101)")
    p.add_argument("--motion-frames", type=int_at_least(4), default=None, metavar="N",
                   help="with --motion: the first N >= 4 frames of each clip (default all)")
    p.add_argument("--motion-best-of", type=int_at_least(1), default=64, metavar="K",
                   help="with --motion: starts of the per-frame best's multi-start (default 64)")
    p.add_argument("--backend", default="auto", choices=("auto", "torch", "native"), help="multi-start backend (default auto)")
    p.add_argument(
        "--offline", action="store_true",
        help="instead: frames/s of each `ocra retarget` mode beside the reference's per-frame SLSQP (parity extra)",
    )
    p.add_argument(
        "--quality", action="store_true",
        help="instead: retargeting quality (errors, local minima, velocity jumps, solve time) of each loss and solver",
    )
    p.add_argument("--no-clips", action="store_true", help="with --quality: only the reachable streams, not the motion clips")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("parity", help="compare ocra-torch with the JAX/PyRoki reference (needs the 'parity' extra)")
    _add_robot_args(p)
    p.add_argument("--frames", type=int, default=100, help="frames of the SLSQP sequence (default 100)")
    p.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    p.set_defaults(func=cmd_parity)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        if args.command in ("demo", "bench"):  # retarget checks its device (maybe from --config) in run_batch
            from ..device import check_device

            args.device = check_device(args.device)
        return args.func(args)
    except (ValueError, OSError) as exc:  # FileNotFoundError, PermissionError, ...: the OS's message
        print(f"ocra {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
