"""Issue acceptance on real mocap: every ../shared/motion clip onto rx200 and panda.

- every clip retargets in every mode, all frames valid;
- ``sequence`` mode never exceeds a URDF joint-velocity limit, on either clock;
- with ``timing='retime'`` its mean loss is within 5 % of the best per-frame multi-start loss
  (or 5e-4 of it where that loss is near zero).
At the clip's own clock (``timing='source'``) that last bound is physically out of reach on
these clips: the actors' hands move faster than the robots can follow (up to 3 m/s median in
the 'active' wave); docs/offline.md gives the measured numbers.
"""

import numpy as np
import pytest

from ocra_torch.offline.inputs import load_clip
from ocra_torch.offline.retarget import RetargetConfig, retarget_clip
from ocra_torch.offline.sequence import SequenceConfig


@pytest.fixture(scope="module")
def clips(shared_dir):
    paths = sorted((shared_dir / "motion").glob("*.bvh"))
    if not paths:
        pytest.skip(f"no BVH clips in {shared_dir / 'motion'}")
    return [load_clip(p) for p in paths]


@pytest.mark.parametrize("robot", ["rx200", "panda"])
def test_shared_clips_in_sequence_mode(request, clips, robot):
    model = request.getfixturevalue(robot)
    from ocra_torch.robots import load_robot

    loss = load_robot(robot)[1].loss
    rows = []
    for clip in clips:
        ms = retarget_clip(model, clip.t_s, clip.frames, loss, RetargetConfig(mode="multistart"))
        seq = retarget_clip(model, clip.t_s, clip.frames, loss, RetargetConfig())
        rt = retarget_clip(model, clip.t_s, clip.frames, loss, RetargetConfig(sequence=SequenceConfig(timing="retime")))
        for r in (ms, seq, rt):
            assert r.trajectory.valid.all(), clip.path
            q = r.trajectory.q_rad
            assert (q >= model.lower_np).all() and (q <= model.upper_np).all()
        assert seq.velocity_violations == 0 and rt.velocity_violations == 0, clip.path
        assert np.array_equal(seq.trajectory.t_s, clip.t_s)
        best = ms.trajectory.loss.mean()
        rows.append((clip.path, best, seq.trajectory.loss.mean() / best, rt.trajectory.loss.mean() / best, rt.extra["time_stretch"]))
    print(f"\n{robot}: clip, multistart loss, sequence/multistart (source clock), (retimed), time stretch")
    for r in rows:
        print(f"  {r[0].split('/')[-1]:36s} {r[1]:.4f} {r[2]:6.2f}x {r[3]:6.3f}x {r[4]:5.2f}")
    # within 5 % of the best per-frame loss, or, where that loss is near zero (the panda with its
    # tool frame matches the hand almost exactly: mean 5e-5 on the 'byebye' clip), within 5e-4
    # of it in absolute terms (a mean eps_ee of 2 % of the arm length, were it all position)
    assert all(r[3] <= 1.05 or (r[3] - 1.0) * r[1] <= 5e-4 for r in rows), rows
