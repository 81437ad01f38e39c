"""Readers of recorded inputs: keypoint tables, rosbag2 (sqlite3 and mcap), dispatch by kind."""

from pathlib import Path

import numpy as np
import pytest

from ocra_torch.targets.motion import demo_arm_motion
from ocra_torch.offline import table
from ocra_torch.offline.inputs import InputConfig, input_kind, load_clip

pytest.importorskip("rosbags")
from ocra_torch.offline.bag import BagError, read_joint_state_bag, read_skeleton_bag, write_joint_state_bag, write_skeleton_bag  # noqa: E402


@pytest.fixture(scope="module")
def motion():
    return demo_arm_motion(fps=30.0, duration_s=2.0)


def keypoints(motion, gripper=True):
    T = len(motion.t_s)
    g = (np.arange(T) // 15) % 2 == 0 if gripper else None
    return table.KeypointTable(
        motion.t_s, motion.p_shoulder_m, motion.p_elbow_m, motion.p_hand_m, motion.quat_hand_xyzw, g
    )


def assert_clip_matches(clip, motion, atol=1e-8):
    assert np.allclose(clip.t_s, motion.t_s - motion.t_s[0], atol=1e-6) or np.allclose(clip.t_s, motion.t_s, atol=1e-6)
    f = clip.frames
    for got, want in ((f.p_shoulder_m, motion.p_shoulder_m), (f.p_elbow_m, motion.p_elbow_m), (f.p_hand_m, motion.p_hand_m)):
        assert np.allclose(got.numpy(), want, atol=atol)
    assert np.allclose(f.quat_hand_xyzw.numpy(), motion.quat_hand_xyzw, atol=atol)


@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_table_round_trip(tmp_path, motion, fmt):
    kp = keypoints(motion)
    path = getattr(table, f"write_{fmt}")(kp, tmp_path / f"arm.{fmt}")
    assert input_kind(path) == fmt
    clip = load_clip(path)
    assert clip.source == fmt and clip.n_frames == len(motion.t_s)
    assert_clip_matches(clip, motion, atol=1e-7)
    assert np.array_equal(clip.gripper_open, kp.gripper_open)


def test_csv_missing_values_are_nan_frames(tmp_path, motion):
    path = table.write_csv(keypoints(motion, gripper=False), tmp_path / "arm.csv")
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[4] = ""  # elbow_x of frame 4
    lines[5] = ",".join(cells)
    path.write_text("# recorded by hand\n" + "\n".join(lines) + "\n")
    clip = load_clip(path)
    valid = clip.frames.valid_mask().numpy()
    assert not valid[4] and valid.sum() == len(valid) - 1
    assert clip.gripper_open is None


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda ls: [ls[0].replace("elbow_y,", "")] + ls[1:], r"header lacks column\(s\) elbow_y"),
        (lambda ls: ls[:3] + [ls[3].replace(ls[3].split(",")[2], "abc", 1)] + ls[4:], r"arm.csv:4: column shoulder_y: 'abc'"),
        (lambda ls: ls[:3] + [ls[2]] + ls[3:], r"arm.csv:4: t_s = .* does not increase"),
        (lambda ls: ls[:2] + [",".join(ls[2].split(",")[:5])] + ls[3:], r"arm.csv:3: 5 cells, the header has"),
        (lambda ls: [], "empty"),
    ],
)
def test_csv_errors_name_file_and_line(tmp_path, motion, edit, match):
    path = table.write_csv(keypoints(motion, gripper=False), tmp_path / "arm.csv")
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    with pytest.raises(ValueError, match=match):
        load_clip(path)


def test_npz_errors(tmp_path, motion):
    bad = tmp_path / "bad.npz"
    np.savez(bad, t_s=motion.t_s, p_shoulder_m=motion.p_shoulder_m)
    with pytest.raises(ValueError, match=r"lacks array\(s\) p_elbow_m, p_hand_m, quat_hand_xyzw"):
        load_clip(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_clip(junk)


def _npz_arrays(motion) -> dict:
    return dict(t_s=motion.t_s, p_shoulder_m=motion.p_shoulder_m, p_elbow_m=motion.p_elbow_m,
                p_hand_m=motion.p_hand_m, quat_hand_xyzw=motion.quat_hand_xyzw)


def test_npy_given_as_npz_is_a_clear_error(tmp_path, motion):
    path = tmp_path / "arm.npz"
    with open(path, "wb") as fh:
        np.save(fh, motion.p_hand_m)  # a plain .npy array under an .npz name
    with pytest.raises(table.TableError, match=r"arm.npz: a single .npy array, not an .npz archive.*np.savez"):
        load_clip(path)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda a: a.update(t_s=np.float64(0.5)), r"t_s must be a 1-D array .* got shape \(\)"),
        (lambda a: a.update(t_s=a["t_s"][:-3]), r"bad.npz: p_shoulder_m must have shape \(57, 3\)"),
        (lambda a: a.update(t_s=a["t_s"][::-1].copy()), r"bad.npz: frame 1: t_s = .* does not increase"),
        (lambda a: a["t_s"].__setitem__(7, np.inf), r"bad.npz: frame 7: t_s is not a finite number"),
        (lambda a: a.update(p_hand_m=a["p_hand_m"] + 1j), r"array 'p_hand_m' is complex"),
        (lambda a: a.update(t_s=a["t_s"].astype(np.complex128)), r"array 't_s' is complex"),
        (lambda a: a.update(quat_hand_xyzw=np.array([None] * 60, dtype=object)), r"array 'quat_hand_xyzw' cannot be read"),
        (lambda a: a.update(p_elbow_m=a["p_elbow_m"].astype(str)), r"array 'p_elbow_m' is text"),
        (lambda a: a.update(side=np.array("up")), r"side must be 'right' or 'left', got 'up'"),
        (lambda a: a.update(gripper_open=np.array([{}] * 60, dtype=object)), r"array 'gripper_open' cannot be read"),
    ],
)
def test_npz_content_errors_name_file_and_array(tmp_path, motion, edit, match):
    arrays = {k: np.array(v, copy=True) for k, v in _npz_arrays(motion).items()}
    edit(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(table.TableError, match=match):
        load_clip(path)


def test_huge_and_far_table_values_are_invalid_frames(tmp_path, motion):
    kp = keypoints(motion, gripper=False)
    hand = kp.p_hand_m.copy()
    hand[3] = [1e300, 0.0, 0.0]  # huge
    hand[9] = kp.p_elbow_m[9] + [10.0, 0.0, 0.0]  # a hand 10 m from the elbow
    elbow = kp.p_elbow_m.copy()
    elbow[12] = [9e205, 0.0, 0.0]
    bad = table.KeypointTable(kp.t_s, kp.p_shoulder_m, elbow, hand, kp.quat_hand_xyzw)
    for fmt in ("csv", "npz"):
        clip = load_clip(getattr(table, f"write_{fmt}")(bad, tmp_path / f"far.{fmt}"))
        valid = clip.frames.valid_mask().numpy()
        assert np.flatnonzero(~valid).tolist() == [3, 9, 12], fmt


def test_csv_cell_over_the_csv_field_limit_is_a_table_error(tmp_path, motion):
    path = table.write_csv(keypoints(motion, gripper=False), tmp_path / "arm.csv")
    lines = path.read_text().splitlines()
    lines[2] = '"' + "1" * 200_000 + '"' + lines[2][lines[2].index(","):]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(table.TableError, match=r"arm.csv:3: not a CSV row"):
        load_clip(path)


def test_unknown_and_missing_inputs(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match="unknown input type '.txt'"):
        load_clip(tmp_path / "notes.txt")
    with pytest.raises(FileNotFoundError, match="no such input"):
        load_clip(tmp_path / "absent.bvh")


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_skeleton_bag_round_trip(tmp_path, motion, storage):
    kp = keypoints(motion)
    bag = write_skeleton_bag(
        tmp_path / "session", kp.t_s, kp.p_shoulder_m, kp.p_elbow_m, kp.p_hand_m, kp.quat_hand_xyzw, kp.gripper_open, storage
    )
    assert (bag / "metadata.yaml").exists() and input_kind(bag) == "bag"
    clip = load_clip(bag)
    assert clip.source == "bag"
    assert_clip_matches(clip, motion)
    assert np.array_equal(clip.gripper_open, kp.gripper_open)


def test_bag_bad_messages_become_invalid_frames(tmp_path, motion):
    """Messages in the wrong frame are kept as NaN rows (times stay aligned) and reported."""
    kp = keypoints(motion, gripper=False)
    a = write_skeleton_bag(tmp_path / "a", kp.t_s[:20], kp.p_shoulder_m[:20], kp.p_elbow_m[:20], kp.p_hand_m[:20], kp.quat_hand_xyzw[:20])
    rec = read_skeleton_bag(a, frame_id="camera_link")
    assert not rec.valid.any() and "frame_id 'mocap_world' instead of 'camera_link'" in rec.problems[0]
    assert np.isnan(rec.p_hand_m).all()
    rec = read_skeleton_bag(a, frame_id=None)
    assert rec.valid.all()
    clip = load_clip(a, InputConfig(frame_id="camera_link"))
    assert not clip.frames.valid_mask().any() and clip.notes
    assert clip.notes == ("20 message(s) with frame_id 'mocap_world' instead of 'camera_link' "
                          "(set input.frame_id in the --config file to the bag's frame, or to null to accept any)",)


def test_bag_message_with_absurd_arm_is_an_invalid_frame(tmp_path, motion):
    kp = keypoints(motion, gripper=False)
    elbow, hand = kp.p_elbow_m[:20].copy(), kp.p_hand_m[:20].copy()
    elbow[5] = [9e205, 0.0, 0.0]  # the corrupt MCAP frame of the issue
    hand[8] = elbow[8] + [0.0, 10.0, 0.0]  # a hand 10 m away
    hand[11] = [np.nan, 0.0, 0.0]
    bag = write_skeleton_bag(tmp_path / "corrupt", kp.t_s[:20], kp.p_shoulder_m[:20], elbow, hand, kp.quat_hand_xyzw[:20])
    rec = read_skeleton_bag(bag)
    assert np.flatnonzero(~rec.valid).tolist() == [5, 8, 11]
    assert rec.p_elbow_m[5, 0] == 9e205  # kept as read; only marked
    clip = load_clip(bag)
    assert np.flatnonzero(~clip.frames.valid_mask().numpy()).tolist() == [5, 8, 11]


def test_bag_errors(tmp_path, motion):
    kp = keypoints(motion, gripper=False)
    bag = write_skeleton_bag(tmp_path / "s", kp.t_s, kp.p_shoulder_m, kp.p_elbow_m, kp.p_hand_m, kp.quat_hand_xyzw)
    with pytest.raises(BagError, match=r"no topic '/other'.*'/human/skeletal_data'"):
        read_skeleton_bag(bag, skeleton_topic="/other")
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [this is: not valid")
    with pytest.raises(BagError, match="cannot open the rosbag2 recording"):
        load_clip(bag)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError):
        read_skeleton_bag(empty)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_joint_state_bag_round_trip(tmp_path, storage):
    t = np.arange(10) / 30.0
    q = np.random.default_rng(0).normal(size=(10, 3))
    valid = np.ones(10, bool)
    valid[4] = False
    path = write_joint_state_bag(tmp_path / "js", t, ("a", "b", "c"), q, valid, storage=storage)
    t2, names, q2 = read_joint_state_bag(path)
    assert names == ("a", "b", "c")
    assert np.allclose(t2, t[valid], atol=1e-9) and np.allclose(q2, q[valid])


def test_bvh_clip_from_shared_motion(shared_dir):
    clips = sorted((shared_dir / "motion").glob("*.bvh"))
    if not clips:
        pytest.skip(f"no BVH clips in {shared_dir / 'motion'}")
    clip = load_clip(clips[0])
    assert clip.source == "bvh" and clip.frames.valid_mask().all()
    left = load_clip(clips[0], side="left")
    assert left.frames.side == "left"
    assert not np.allclose(left.frames.p_hand_m.numpy(), clip.frames.p_hand_m.numpy())
