"""SLSQP parity on the real motion clips: ocra-torch and the JAX/PyRoki reference, frame by frame.

Each clip in ../shared/motion is read (offline/bvh.py), put in the torso frame, normalised
onto the robot as the reference does (direction scaling, proportions measured on the model,
no workspace map), and solved by warm-started SLSQP with identical settings from identical starts on
both sides. The chains used start away from the robot's shoulder point: the normalised
human shoulder sits exactly on that point, where a distance is 0 and the reference's
gradient is NaN by construction (docs/parity.md), so the two would part there by design.

On the rx200 (5 joints, no redundancy) the two SLSQP paths agree to ~1e-11 rad on every
clip. On the 7-joint panda, the loss has flat directions (arm redundancy) and SLSQP, which
stops at ftol 1e-4, amplifies rounding-level (1e-16) gradient differences: on some clips
the paths part (measured: call 17/45 frames, final losses 3e-7 apart; guide 45/45, 9e-4
apart, from the first cold solve on). There the test checks that the two implementations
still compute the same loss and gradient at both paths' solutions (so the divergence is
the solver's sensitivity, not a model difference) and prints the divergence.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

for _mod in ("jax", "pyroki", "yourdfpy"):
    pytest.importorskip(_mod, reason="parity tests need the 'parity' extra: pip install -e '.[parity]'")

from ocra_torch.targets.normalize import IDENTITY, NormalizeConfig, normalize_to_robot  # noqa: E402
from ocra_torch.offline.bvh import arm_frames, read_bvh  # noqa: E402
from ocra_torch.parity.compare import reference_for  # noqa: E402
from ocra_torch.parity.inputs import reference_args  # noqa: E402
from ocra_torch.model.robot import RobotModel  # noqa: E402
from ocra_torch.robots import load_robot  # noqa: E402
from ocra_torch.solvers.slsqp import SlsqpSolver  # noqa: E402

MOTION = Path(__file__).resolve().parents[2] / "shared" / "motion"
CLIPS = sorted(MOTION.glob("*.bvh")) if MOTION.is_dir() else []
FRAMES = 45  # per clip, to keep the suite's time bounded


def _robot(name):
    if name == "rx200":
        return load_robot("rx200", chain="reference")
    model, cfg = load_robot("panda")
    chain = ("panda_link0", "panda_link4", "panda_link6", "panda_hand_tcp")
    model = RobotModel(cfg.urdf_path(), cfg.ee_link, root_link=cfg.root_link, chain_links=chain,
                       shoulder_link=cfg.shoulder_link, elbow_link=cfg.elbow_link, name="panda")
    return model, replace(cfg, chain_links=chain)


@pytest.fixture(scope="module", params=["rx200", "panda"])
def pair(request):
    model, cfg = _robot(request.param)
    return model, cfg, reference_for(model, cfg), SlsqpSolver(model, replace(cfg.loss, kind="reference"))


@pytest.mark.skipif(not CLIPS, reason=f"motion clips not found in {MOTION} (shared data sits beside the repository)")
@pytest.mark.parametrize("clip", [c.name for c in CLIPS])
def test_slsqp_sequences_agree_on_real_clips(pair, clip):
    model, cfg, ref, ours = pair
    _, human = arm_frames(read_bvh(MOTION / clip))
    # the reference's normalisation has no workspace map: the identity, whatever the robot's default
    targets = normalize_to_robot(human[:FRAMES], model.proportions(), NormalizeConfig(workspace=IDENTITY))
    q_o = q_r = model.home_q_np()
    diverged, loss_gap, dq_max, model_gap = 0, 0.0, 0.0, 0.0
    for k in range(FRAMES):
        ro = ours.solve(targets[k], q_o, warm=k > 0)
        rr = ref.solve(reference_args(targets[k]), q_r, warm=k > 0)
        assert ro.accepted and rr.accepted
        q_o, q_r = ro.q_rad, rr.q_rad
        dq = float(np.abs(q_o - q_r).max())
        dq_max = max(dq_max, dq)
        if dq > 1e-6:
            diverged += 1
            loss_gap = max(loss_gap, abs(ro.loss - rr.loss))
            ours.set_target(targets[k])
            for q in (q_o, q_r):  # same model at both solutions
                fo, go = ours.loss_and_grad(q)
                fr, gr = ref.value_and_grad(q, *reference_args(targets[k]))
                model_gap = max(model_gap, abs(fo - float(fr)), float(np.abs(go - gr).max()))
    print(f"{model.name} {clip}: max |dq| {dq_max:.2e} rad, {diverged}/{FRAMES} frames diverged, "
          f"final-loss gap {loss_gap:.1e}, loss/gradient gap at those solutions {model_gap:.1e}")
    if model.name == "rx200":
        assert dq_max < 1e-6
    else:
        assert diverged == 0 or loss_gap <= 1e-8 or model_gap <= 1e-10, (diverged, loss_gap, model_gap)
