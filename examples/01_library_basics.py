"""01 - the library in one page: one live frame through the Retargeter, a batch through L-BFGS.

The README's "The library" snippet, runnable, plus a check you can see: a batch of targets
made from poses the robot really takes (its own FK at random joint angles), which the
multi-start L-BFGS must match to a fraction of a millimetre.

    .venv/bin/python examples/01_library_basics.py [--robot rx200] [--reachable 8] [--starts 16]
"""

from __future__ import annotations

import argparse

import torch

from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.normalize import normalize_to_robot
from ocra_torch.loss.objective import fk_targets
from ocra_torch.retargeter import Retargeter
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs import LbfgsConfig, lbfgs_multistart


def fmt_q(names, q_rad) -> str:
    return " ".join(f"{n}={float(v):+.4f}" for n, v in zip(names, q_rad))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="rx200", help="built-in robot name or robot YAML (default rx200)")
    ap.add_argument("--reachable", type=int, default=8, help="reachable targets added to the batch (default 8)")
    ap.add_argument("--starts", type=int, default=16, help="L-BFGS starts per frame (default 16)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random reachable poses")
    args = ap.parse_args(argv)

    model, cfg = load_robot(args.robot)  # or load_robot(urdf="arm.urdf", ee_link="tool0")
    arm = model.proportions()  # measured on the model: shoulder point, segment lengths, reach
    print(f"robot {model.name}: {model.dof} joints ({', '.join(model.joint_names)}), reach {arm.reach_m:.3f} m")

    # A human right arm: metres, x forward / y left / z up; hand quaternion (x, y, z, w).
    human = HumanFrames.from_arrays(
        shoulder=[0.0, -0.19, 1.42], elbow=[0.10, -0.25, 1.15], hand=[0.35, -0.22, 1.10],
        quat_xyzw=[0.0, 0.0, 0.0, 1.0])
    target = normalize_to_robot(human, arm)  # into the robot's root frame and segment lengths

    # Live use: one frame per call. The first call is a multi-start solve; later calls
    # warm-start from it and are rate-limited to the URDF joint velocities.
    rt = Retargeter(model, cfg.loss)
    result = rt.solve(target, t_s=0.0)
    print("1) live: one frame through the Retargeter (the README's arm)")
    print(f"   ok={result.ok} mode={result.mode} solve_ms={1e3 * result.solve_time_s:.1f}")
    if not result.ok:
        print(f"   no command: {result.reason}")
        return 1
    print(f"   q_rad: {fmt_q(result.joint_names, result.q_rad)}")
    print(f"   loss={result.loss:.6g} ee_error_mm={1e3 * result.ee_error_m:.3f}")

    # Offline use: B frames at once. Frame 0 is the README's arm; frames 1..N are targets
    # the robot reaches exactly (its own shoulder, elbow, EE and EE orientation at random
    # joint angles), so their best loss is 0 and their EE error should vanish.
    gen = torch.Generator().manual_seed(args.seed)
    q_true = model.random_q(args.reachable, generator=gen)
    reachable = fk_targets(model, q_true)
    fields = ("p_shoulder_m", "p_elbow_m", "p_hand_m", "quat_hand_xyzw")
    batch = HumanFrames(*(torch.cat([getattr(target.unsqueeze(0), f), getattr(reachable, f)]) for f in fields))
    best = lbfgs_multistart(model, batch, cfg.loss, LbfgsConfig(num_starts=args.starts))
    ee_mm = 1e3 * (model.fk(best.q_rad).p_root_ee - batch.p_hand_m).norm(dim=-1)  # root frame, mm
    print(f"2) offline: {len(ee_mm)} frames through lbfgs_multistart ({args.starts} starts each, {best.iterations} iterations)")
    for k in range(len(ee_mm)):
        what = "README arm" if k == 0 else "reachable "
        print(f"   frame {k:2d} {what} loss={float(best.terms.total[k]):.3e} ee_error_mm={float(ee_mm[k]):.4f}")
        if k > 0:
            print(f"      q_true: {fmt_q(model.joint_names, q_true[k - 1])}")
        print(f"      q_rad:  {fmt_q(model.joint_names, best.q_rad[k])}")
    if args.reachable:
        print(f"   reachable frames: max ee_error_mm={float(ee_mm[1:].max()):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
