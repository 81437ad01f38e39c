"""`ocra retarget` under faults (issue 14): unusable clips, output folders that belong to other
inputs, a bad --out, a full disk, temporaries of killed writers, exceptions from a worker."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ocra_torch.app.cli import main
from ocra_torch.offline import table
from ocra_torch.offline.outputs import MANIFEST
from ocra_torch.targets.motion import demo_arm_motion

QUICK = textwrap.dedent(
    """\
    retarget:
      chunk_frames: 32
      multistart: {num_starts: 4, max_iter: 40}
    """
)
MOTION_CLIP = Path(__file__).resolve().parents[2] / "shared" / "motion" / "dataset-1_byebye_active_001.bvh"


def keypoints(duration_s=1.0, **replace_arrays):
    m = demo_arm_motion(fps=30.0, duration_s=duration_s)
    arrays = dict(t_s=m.t_s, p_shoulder_m=m.p_shoulder_m, p_elbow_m=m.p_elbow_m, p_hand_m=m.p_hand_m,
                  quat_hand_xyzw=m.quat_hand_xyzw)
    arrays.update({k: (v(arrays) if callable(v) else v) for k, v in replace_arrays.items()})
    return table.KeypointTable(**arrays)


def clip(path: Path, **kw) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return table.write_csv(keypoints(**kw), path)


@pytest.fixture
def quick(tmp_path):
    p = tmp_path / "quick.yaml"
    p.write_text(QUICK)
    return p


def retarget(*args, quick, capsys=None):
    rc = main(["retarget", *map(str, args), "--config", str(quick), "--quiet", "--no-rrd", "--no-plot"])
    out = capsys.readouterr() if capsys is not None else None
    return rc, out


def rows(out_dir: Path) -> dict[str, dict]:
    run = json.loads((out_dir / "run_summary.json").read_text())
    return {Path(r["path"]).name: r for r in run["results"]}


# ------------------------------------------------------------------ no usable frame


def test_clip_without_a_usable_frame_fails_visibly(tmp_path, quick, capsys):
    from ocra_torch.offline.bag import write_skeleton_bag

    d = tmp_path / "data"
    clip(d / "good.csv")
    clip(d / "all_nan.csv", p_hand_m=lambda a: np.full_like(a["p_hand_m"], np.nan))
    clip(d / "zero_arm.csv", p_elbow_m=lambda a: a["p_shoulder_m"].copy())
    kp = keypoints()
    write_skeleton_bag(d / "wrong_frame", kp.t_s, kp.p_shoulder_m, kp.p_elbow_m, kp.p_hand_m, kp.quat_hand_xyzw,
                       frame_id="camera_link")
    inputs = [d / "good.csv", d / "all_nan.csv", d / "zero_arm.csv", d / "wrong_frame"]
    if MOTION_CLIP.exists():
        text = MOTION_CLIP.read_text()
        (d / "empty.bvh").write_text(text[: text.index("MOTION")] + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n")
        inputs.append(d / "empty.bvh")
    out = tmp_path / "out"
    rc, cap = retarget(*inputs, "--out", out, quick=quick, capsys=capsys)
    assert rc == 1, cap.out
    r = rows(out)
    assert r["good.csv"]["status"] == "done"
    why = {
        "all_nan.csv": "all 30 frames are unusable (30 with a non-finite (NaN or inf) value)",
        "zero_arm.csv": "all 30 frames are unusable (30 with a zero-length upper arm",
        "wrong_frame": "frame_id 'camera_link' instead of 'mocap_world'",
        "empty.bvh": "the clip has 0 frames",
    }
    for name, reason in why.items():
        if name not in r:
            continue
        assert r[name]["status"] == "failed" and "no usable frame" in r[name]["error"] and reason in r[name]["error"], r[name]
        line = next(ln for ln in cap.out.splitlines() if ln.startswith(name))
        assert "failed" in line and "no usable frame" in line
        stem = Path(name).stem
        assert not (out / stem / f"{stem}.summary.json").exists()  # nothing that looks like a result
    assert "0 skipped (complete), " in cap.out and f"{len(r) - 1} failed" in cap.out


# ------------------------------------------------------------------ output folders


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_named_inputs_never_overwrite_each_others_results(tmp_path, quick, capsys):
    a, b = clip(tmp_path / "A" / "clip.csv"), clip(tmp_path / "B" / "clip.csv", duration_s=0.5)
    out = tmp_path / "out"
    assert retarget(a, b, "--out", out, quick=quick, capsys=capsys)[0] == 0
    assert json.loads((out / "clip" / MANIFEST).read_text())["input"] == str(a.resolve())
    assert json.loads((out / "clip_2" / MANIFEST).read_text())["input"] == str(b.resolve())
    a_files = _snapshot(out / "clip")
    # B alone (also with --force): into B's folder, never into A's
    for extra in ([], ["--force"]):
        assert retarget(b, "--out", out, *extra, quick=quick, capsys=capsys)[0] == 0
        assert _snapshot(out / "clip") == a_files
        assert json.loads((out / "clip_2" / "clip_2.summary.json").read_text())["frames"] == 15
    assert rows(out)["clip.csv"]["status"] == "done" and rows(out)["clip.csv"]["name"] == "clip_2"
    # B alone again: complete, skipped
    assert retarget(b, "--out", out, quick=quick, capsys=capsys)[0] == 0
    assert rows(out)["clip.csv"]["status"] == "skipped"
    # A folder that is nobody's (no manifest): never written; the input gets the next name
    c = clip(tmp_path / "C" / "mine.csv")
    (out / "mine").mkdir()
    (out / "mine" / "notes.txt").write_text("the user's own")
    assert retarget(c, "--out", out, quick=quick, capsys=capsys)[0] == 0
    assert sorted(p.name for p in (out / "mine").iterdir()) == ["notes.txt"]
    assert (out / "mine_2" / "mine_2.npz").exists()


def test_folders_of_an_older_run_and_of_a_moved_input_are_reused(tmp_path, quick, capsys):
    a = clip(tmp_path / "data" / "a.csv")
    out = tmp_path / "out"
    assert retarget(a, "--out", out, quick=quick, capsys=capsys)[0] == 0
    # an older version wrote no manifest: the summary naming this input is enough
    (out / "a" / MANIFEST).unlink()
    assert retarget(a, "--out", out, quick=quick, capsys=capsys)[0] == 0
    assert rows(out)["a.csv"]["status"] == "skipped" and (out / "a" / MANIFEST).exists()
    # the dataset moved: the folder whose input is gone and had the same content is this input's
    shutil.move(tmp_path / "data", tmp_path / "moved")
    moved = tmp_path / "moved" / "a.csv"
    assert retarget(moved, "--out", out, quick=quick, capsys=capsys)[0] == 0
    assert rows(out)["a.csv"]["status"] == "skipped" and not (out / "a_2").exists()
    assert json.loads((out / "a" / MANIFEST).read_text())["input"] == str(moved.resolve())


# ------------------------------------------------------------------ --out


def test_out_that_is_a_file_or_below_a_file_is_an_error_before_solving(tmp_path, quick, capsys):
    a = clip(tmp_path / "a.csv")
    for out in (tmp_path / "a.csv", tmp_path / "a.csv" / "sub"):
        rc, cap = retarget(a, "--out", out, quick=quick, capsys=capsys)
        assert rc == 2
        assert cap.err.strip().startswith(f"ocra retarget: error: --out {out}: ") and len(cap.err.strip().splitlines()) == 1
        assert cap.out == ""  # no solve, no table
    assert "exists and is not a folder" in retarget(a, "--out", tmp_path / "a.csv", quick=quick, capsys=capsys)[1].err
    assert "Not a directory" in retarget(a, "--out", tmp_path / "a.csv" / "sub", quick=quick, capsys=capsys)[1].err


def _root_namespace():
    if os.geteuid() != 0 or not Path("/usr/bin/unshare").exists():
        pytest.skip("needs root and unshare for a private mount namespace")


def _cli(args: str) -> str:
    return f"{sys.executable} -m ocra_torch.app.cli retarget {args}"


def test_read_only_out_is_an_error_before_solving(tmp_path, quick):
    _root_namespace()
    a = clip(tmp_path / "a.csv")
    ro = tmp_path / "ro"
    ro.mkdir()
    cmd = f"mount -t tmpfs -o ro,size=64k ocra-test-ro {ro} && exec {_cli(f'{a} --out {ro}/out --config {quick} --quiet')}"
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr[-3000:]
    assert p.stderr.strip() == f"ocra retarget: error: --out {ro}/out: cannot create the output folder (Read-only file system)"
    assert p.stdout == ""
    cmd = f"mount --bind -o ro {tmp_path} {tmp_path} && exec {_cli(f'{a} --out {tmp_path} --config {quick} --quiet')}"
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr[-3000:]
    assert p.stderr.strip() == f"ocra retarget: error: --out {tmp_path}: cannot write into the output folder (Read-only file system)"


def test_full_disk_fails_the_input_with_no_space_left_and_the_batch_goes_on(tmp_path, quick):
    """A real full file system: --out on a 360 KiB tmpfs; the recording (~280 KB) does not fit."""
    _root_namespace()
    a, b = clip(tmp_path / "a.csv"), clip(tmp_path / "b.csv")
    mnt = tmp_path / "small"
    mnt.mkdir()
    cmd = f"mount -t tmpfs -o size=360k ocra-test-full {mnt} && {_cli(f'{a} {b} --out {mnt}/out --config {quick} --quiet --rrd --plot')}; " \
          f"echo rc=$?; ls -a {mnt}/out {mnt}/out/*"
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=600)
    text = p.stdout + p.stderr
    assert "rc=1" in p.stdout, text[-3000:]
    assert "Traceback" not in text
    # rerun's own "File-writer thread shut down prematurely" shows only in its log lines (where the
    # disk filled during the write, not after it) and inside our "No space left on device" reports
    odd = [ln for ln in text.splitlines() if "prematurely" in ln and "No space left on device" not in ln and "re_sdk" not in ln]
    assert not odd, text[-3000:]
    table_rows = [ln for ln in p.stdout.split("rc=")[0].splitlines() if ln.startswith(("a.csv ", "b.csv "))]
    assert len(table_rows) == 2, p.stdout
    assert all("failed" in ln and "No space left on device" in ln for ln in table_rows), p.stdout
    listing = p.stdout.split("rc=1", 1)[1]
    assert "run_summary.json" in listing  # the run summary made it once the failed files were removed
    assert ".tmp" not in listing and "a.rrd" not in listing  # no temporary, no truncated recording


# ------------------------------------------------------------------ temporaries of killed writes

KILLED_WRITE = textwrap.dedent(
    """\
    import os, signal, sys
    from ocra_torch.io.atomic import atomic_path
    with atomic_path(sys.argv[1]) as tmp:
        tmp.write_bytes(b"half a recording")
        if sys.argv[2] == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        print("writing", flush=True)
        sys.stdin.read()
    """
)


def test_resumed_and_forced_runs_remove_their_stale_temporaries(tmp_path, quick, capsys):
    a = clip(tmp_path / "a.csv")
    out = tmp_path / "out"
    assert retarget(a, "--out", out, quick=quick, capsys=capsys)[0] == 0
    folder = out / "a"
    temps = lambda: sorted(f.name for f in folder.iterdir() if f.name.endswith(".tmp"))  # noqa: E731
    for extra in ([], ["--force"]):
        p = subprocess.run([sys.executable, "-c", KILLED_WRITE, str(folder / "a.rrd"), "kill"])
        assert p.returncode == -signal.SIGKILL and len(temps()) == 1
        live = subprocess.Popen([sys.executable, "-c", KILLED_WRITE, str(folder / "a.png"), "wait"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert live.stdout.readline().strip() == "writing"
            (folder / ".keep.tmp").write_text("not ours")
            assert retarget(a, "--out", out, *extra, quick=quick, capsys=capsys)[0] == 0
            left = temps()
            assert len(left) == 2 and ".keep.tmp" in left and any(n.startswith(".a.png.") for n in left), left
        finally:
            live.stdin.close()
            live.wait(timeout=60)
        (folder / ".keep.tmp").unlink()
        assert temps() == []
    assert rows(out)["a.csv"]["status"] == "done"


# ------------------------------------------------------------------ whatever a worker raises


def test_unreadable_npz_and_other_exceptions_are_failed_rows_not_tracebacks(tmp_path, quick, capsys, monkeypatch):
    good = clip(tmp_path / "good.csv")
    np.save(tmp_path / "arr.npy", np.zeros(3))
    (tmp_path / "arr.npy").rename(tmp_path / "npy_as.npz")
    kp = keypoints()
    np.savez(tmp_path / "scalar_t.npz", t_s=np.float64(1.0), p_shoulder_m=kp.p_shoulder_m[:1], p_elbow_m=kp.p_elbow_m[:1],
             p_hand_m=kp.p_hand_m[:1], quat_hand_xyzw=kp.quat_hand_xyzw[:1])
    out = tmp_path / "out"
    rc, cap = retarget(good, tmp_path / "npy_as.npz", tmp_path / "scalar_t.npz", "--out", out, quick=quick, capsys=capsys)
    assert rc == 1 and "Traceback" not in cap.out + cap.err
    r = rows(out)
    assert r["good.csv"]["status"] == "done"
    for name in ("npy_as.npz", "scalar_t.npz"):
        assert r[name]["status"] == "failed" and r[name]["error"] and "\n" not in r[name]["error"], r[name]
        assert f"FAILED {tmp_path / name}: " in cap.out

    def broken_solver(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr("ocra_torch.offline.runner.retarget_clip", broken_solver)
    rc, cap = retarget(good, "--out", out, "--force", quick=quick, capsys=capsys)
    assert rc == 1 and "Traceback" not in cap.out + cap.err
    assert "RuntimeError: solver exploded" in next(ln for ln in cap.out.splitlines() if ln.startswith("good.csv"))
    rc, cap = retarget(good, "--out", out, "--force", "--debug", quick=quick, capsys=capsys)
    assert rc == 1 and "Traceback (most recent call last)" in cap.out and "broken_solver" in cap.out
