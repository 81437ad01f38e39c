"""``ocra-lerobot export``: retargeted clips as a LeRobot dataset that LeRobot's own
``LeRobotDataset`` loads from a local root, its values the offline retargeting's joints."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_teleoperator_ocra.export import fill_gaps, main, task_from_name, uniform_clock


@pytest.fixture(scope="module")
def two_clips(motion_clips):
    by_size = sorted(motion_clips, key=lambda p: p.stat().st_size)
    return by_size[:2]


@pytest.fixture(scope="module")
def exported(two_clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "ds"
    assert main(["export", *map(str, two_clips), "--out", str(out), "--repo-id", "local/ocra_test"]) == 0
    return out


def test_the_dataset_loads_with_lerobots_class_and_holds_the_retargeted_joints(exported, two_clips, so101):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from ocra_torch.offline.inputs import load_clip
    from ocra_torch.offline.retarget import retarget_clip

    model, cfg = so101
    ds = LeRobotDataset("local/ocra_test", root=exported)
    assert ds.meta.total_episodes == 2 and ds.fps == 30 and ds.meta.robot_type == "so101_follower"
    names = [f"{m}.pos" for m in (*model.joint_names, "gripper")]
    assert ds.features["observation.state"]["names"] == names and ds.features["action"]["names"] == names
    start = 0
    for ep, path in enumerate(two_clips):
        clip = load_clip(path)
        truth = retarget_clip(model, clip.t_s, clip.frames, cfg.loss).trajectory  # the offline result, independently
        assert np.isfinite(truth.q_rad).all()
        T = len(truth.t_s)
        items = [ds[start + k] for k in range(T)]
        assert {int(it["episode_index"]) for it in items} == {ep}
        assert items[0]["task"] == task_from_name(path)
        state = np.stack([it["observation.state"].numpy() for it in items])
        action = np.stack([it["action"].numpy() for it in items])
        assert state.shape == (T, 6) and action.shape == (T, 6)
        np.testing.assert_allclose(state[:, :5], np.degrees(truth.q_rad), atol=1e-4)
        np.testing.assert_allclose(action[:-1], state[1:], atol=0)  # the next frame's pose
        np.testing.assert_allclose(action[-1], state[-1], atol=0)
        assert np.all(state[:, 5] == 100.0)  # no gripper in a BVH clip: open
        ts = np.array([float(it["timestamp"]) for it in items])
        np.testing.assert_allclose(ts, np.arange(T) / 30.0, atol=1e-6)
        start += T
    assert len(ds) == start


def test_an_existing_folder_is_refused(exported, two_clips, capsys):
    assert main(["export", str(two_clips[0]), "--out", str(exported)]) == 2
    assert "exists" in capsys.readouterr().err


def test_uniform_clock_keeps_whole_rates_and_resamples_others():
    t = np.arange(10) / 30.0 + 0.0000001 * np.arange(10)  # a BVH's 0.0333333 s frame time
    q = np.stack([np.sin(t), t], axis=1)
    fps, q_out, resampled = uniform_clock(t, q, None)
    assert (fps, resampled) == (30, False) and q_out is q
    t2 = np.array([0.0, 0.1, 0.3, 0.35, 0.5])  # an irregular (retimed) clock
    q2 = np.stack([2.0 * t2 + 1.0, -t2], axis=1)  # linear: resampling is exact
    fps, q_out, resampled = uniform_clock(t2, q2, 20)
    t_new = np.arange(11) / 20.0
    assert (fps, resampled) == (20, True)
    np.testing.assert_allclose(q_out, np.stack([2.0 * t_new + 1.0, -t_new], axis=1), atol=1e-12)


def test_frames_without_a_solution_hold_the_pose_before():
    q = np.array([[np.nan, np.nan], [1.0, 2.0], [np.nan, np.nan], [3.0, 4.0]])
    filled, held = fill_gaps(q)
    assert held == 2
    np.testing.assert_array_equal(filled, [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ValueError, match="no frame"):
        fill_gaps(np.full((3, 2), np.nan))
