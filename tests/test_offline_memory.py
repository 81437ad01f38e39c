"""Memory stays bounded by the chunk, not the clip: peak RSS against clip length.

Two full ``ocra retarget`` runs (sequence mode, every output including the .rrd) on
procedural clips of 2,000 and 12,000 frames, with few solver iterations (iterations change
the time, not the memory: the working set is the chunk's). The growth per frame, projected to
a one-hour clip (108,000 frames at 30 fps), must stay under 2 GiB. docs/offline.md records a
measured one-hour run.
"""

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("rerun")

DRIVER = textwrap.dedent(
    """\
    import resource, sys
    from ocra_torch.targets.motion import demo_arm_motion
    from ocra_torch.offline import table
    from ocra_torch.app.cli import main
    n, out, cfg = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    m = demo_arm_motion(fps=30.0, duration_s=n / 30.0)
    table.write_npz(table.KeypointTable(m.t_s, m.p_shoulder_m, m.p_elbow_m, m.p_hand_m, m.quat_hand_xyzw), out + "/clip.npz")
    rc = main(["retarget", out + "/clip.npz", "--out", out + "/res", "--config", cfg, "--quiet"])
    print("RSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, rc)
    """
)


def peak_rss_kb(tmp_path, frames: int) -> int:
    d = tmp_path / str(frames)
    d.mkdir()
    cfg = d / "tiny.yaml"
    cfg.write_text(
        "retarget:\n  multistart: {num_starts: 8, max_iter: 2, restart_every: 0}\n"
    )
    drv = d / "driver.py"
    drv.write_text(DRIVER)
    p = subprocess.run([sys.executable, str(drv), str(frames), str(d), str(cfg)], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RSS_KB")][0].split()
    assert line[2] == "0", p.stdout
    return int(line[1])


def test_peak_memory_of_a_one_hour_clip_stays_under_2_gib(tmp_path):
    small, large = peak_rss_kb(tmp_path, 2000), peak_rss_kb(tmp_path, 12000)
    per_frame_kb = max(large - small, 0) / 10000
    projected_gib = (large + per_frame_kb * (108000 - 12000)) / 2**20
    print(f"\npeak RSS {small / 1024:.0f} MB at 2k frames, {large / 1024:.0f} MB at 12k; "
          f"{per_frame_kb:.2f} kB/frame; projected one hour (108k frames): {projected_gib:.2f} GiB")
    assert projected_gib < 2.0
