"""``ocra bench``: the performance suite runs at tiny sizes and writes well-formed JSON and markdown;
the workloads are the ones the issues define. (Speed itself is only in the benchmark output.)"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import torch

from ocra_torch.bench import SUITE, BenchConfig, reference_chain_model, run_bench
from ocra_torch.bench.fk import count_ops
from ocra_torch.bench.report import markdown_report
from ocra_torch.bench.workloads import stream_q, stream_targets
from ocra_torch.app.cli import main
from ocra_torch.robots import load_robot

TINY = ["--frames", "6", "--repeats", "1", "--offline-frames", "24", "--offline-chunk", "12", "--quality-random", "6",
        "--quality-clip-frames", "3", "--best-of", "8", "--batch-sizes", "1,16"]  # fmt: skip


def test_rx200_stream_is_the_issue_7_definition():
    model, _ = load_robot("rx200")
    q = stream_q(model, 300).numpy()
    lo, hi = model.lower_np, model.upper_np
    t = np.arange(300)[:, None] / 30.0
    amp = np.array([1.0, 0.5, 0.6, 0.6, 1.0])
    f = np.array([0.1, 0.17, 0.23, 0.29, 0.13])
    phase = np.random.default_rng(1).uniform(0, 6, 5)
    np.testing.assert_array_equal(q, np.clip((lo + hi) / 2 + amp * np.sin(2 * np.pi * f * t + phase), lo, hi))
    q_true, targets = stream_targets(model, 300)
    p = model.link_positions(q_true, ["rx200/upper_arm_link", "rx200/forearm_link", "rx200/ee_gripper_link"])
    torch.testing.assert_close(targets.p_elbow_m, p[:, 1])
    torch.testing.assert_close(targets.p_hand_m, p[:, 2])


def test_reference_chain_models():
    m, cfg = reference_chain_model("rx200", "cpu")
    assert m.chain_links[0] == "rx200/shoulder_link" and len(m.chain_links) == 5
    m, cfg = reference_chain_model("panda", "cpu")
    assert m.chain_links == ("panda_link0", "panda_link4", "panda_hand_tcp") and cfg.chain_links == m.chain_links


def test_op_count_is_a_plausible_arithmetic_count():
    model, cfg = load_robot("panda")
    ops = count_ops(model, cfg.loss, batch=16)
    assert 500 < ops < 20000
    assert 0 < count_ops(model, cfg.loss, batch=16, gradient=False) < ops  # the gradient costs more than the loss


def _check_suite(data: dict, robots, with_reference: bool):
    for name in robots:
        r = data["robots"][name]
        assert set(SUITE) <= set(r)
        live = r["live"]["reference_chain"]["solvers"]
        want = {"slsqp_reference_loss", "slsqp_exact_loss", "slsqp_exact_loss_default", "warm_lbfgs_exact_loss", "multistart_k16",
                "retargeter_end_to_end"} | ({"reference_slsqp"} if with_reference else set())
        assert set(live) == want
        e2e = r["live"]["default_chain"]["solvers"]["retargeter_end_to_end"]
        # the product's live frame tracks the reachable stream, behind it by the input filter's lag
        # on this fast stream (docs/tracking.md; exact without the filter: tests/test_retargeter.py)
        assert e2e["ee_error_median_mm"] < 60.0
        for v in live.values():
            assert v["median_ms"] > 0 and v["p99_ms"] >= v["median_ms"] and math.isfinite(v["ee_error_median_mm"])
        assert r["offline"]["multistart"]["frames_per_s"] > 0 and r["offline"]["multistart_exact"]["frames_per_s"] > 0
        fl = r["floor"]
        assert set(fl["paths"]) == {"1", "16"} and fl["floor"]["ops_per_config"] > 0
        q = r["quality"]["workloads"]
        assert "random" in q
        for w in q.values():
            for kind in ("exact", "reference"):
                fr = [v["frac_local_min"] for k, v in w[kind].items() if k != "best_loss_median"]
                assert all(0.0 <= x <= 1.0 for x in fr)
        if with_reference:
            assert r["offline"]["reference"]["frames_per_s"] > 0
            assert 0.0 <= r["offline"]["multistart"]["frac_loss_le_reference"] <= 1.0
            assert "reference_slsqp" in q["random"]["reference"]
    names = {t["target"] for t in data["targets"]}
    assert any("p99" in n for n in names) == with_reference
    assert any("Retargeter.solve end to end" in n for n in names) == with_reference
    assert all(isinstance(t["met"], bool) for t in data["targets"])


def test_suite_without_reference_runs_and_writes_json_and_markdown(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "--sections", ",".join(SUITE), "--robots", "rx200", *TINY, "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    _check_suite(data, ["rx200"], with_reference=False)
    md = (tmp_path / "bench.md").read_text()
    assert "### rx200" in md and "| solver |" in md and "Floor at B=16" in md
    assert data["load_average"]["start"] is not None


def test_compare_reference_runs_and_lists_the_targets(tmp_path, capsys):
    pytest.importorskip("jax", reason="the reference needs the 'parity' extra")
    pytest.importorskip("pyroki", reason="the reference needs the 'parity' extra")
    path = tmp_path / "b.json"
    md_path = tmp_path / "table.md"
    assert main(["bench", "--compare-reference", "--robots", "rx200", *TINY, "--json", str(path), "--markdown", str(md_path)]) == 0
    data = json.loads(path.read_text())
    _check_suite(data, ["rx200"], with_reference=True)
    md = md_path.read_text()
    assert md.splitlines()[1:] == markdown_report(data).splitlines()[1:]  # the same tables (the first line has the time)
    assert "### Targets" in md and "reference SLSQP (JAX/PyRoki)" in md


def test_live_section_idles_before_each_timed_frame_when_asked(tmp_path):
    """--live-pause-ms: every solver's frame comes after the idle (a node's timer wait); the run
    takes at least frames x solvers x pause longer, and the table says so."""

    path = tmp_path / "b.json"
    t0 = time.perf_counter()
    assert main(["bench", "--sections", "live", "--robots", "rx200", "--frames", "4", "--repeats", "1",
                 "--live-pause-ms", "25", "--json", str(path)]) == 0  # fmt: skip
    wall = time.perf_counter() - t0
    data = json.loads(path.read_text())
    live = data["robots"]["rx200"]["live"]
    n_timed = sum(len(v["solvers"]) * v["frames"] * v["repeats"] for v in live.values())
    assert n_timed >= 40 and wall >= n_timed * 0.025  # sleep waits at least as long as asked
    assert all(v["pause_ms"] == 25.0 for v in live.values())
    assert "25 ms idle before each timed frame" in markdown_report(data)
    with pytest.raises(ValueError, match="live_pause_ms"):
        BenchConfig(live_pause_ms=-1.0)


def test_unknown_section_is_an_error():
    with pytest.raises(ValueError, match="unknown bench sections"):
        run_bench(BenchConfig(sections=("nope",)), echo=lambda *_: None)


def test_a_single_quick_section_runs_and_prints_only_itself():
    lines = []
    cfg = BenchConfig(robots=("rx200",), sections=("cold_slsqp",), cold_frames=3)
    r = run_bench(cfg, echo=lines.append)["robots"]["rx200"]
    assert set(r) == {"loss", "cold_slsqp"} and 0.0 <= r["cold_slsqp"]["accepted"] <= 1.0
    text = "\n".join(lines)
    assert "cold-start single SLSQP on 3 random targets" in text and "warm-started stream" not in text


def test_pk_fk_script_times_both_fks(capsys):
    """bench/pk_fk.py (the measured reason for our own torch FK) runs and prints a row per size."""
    pytest.importorskip("pytorch_kinematics")
    from ocra_torch.bench.pk_fk import compare

    rows = compare("rx200", [1, 4], repeats=1)
    assert [r["batch"] for r in rows] == [1, 4]
    for r in rows:
        assert all(r[k] > 0 and math.isfinite(r[k]) for k in ("ours_fk_us", "pk_fk_us", "ours_fk_grad_us", "pk_fk_grad_us"))


def test_live_frame_script_tracks_the_stream():
    """bench/live_frame.py times Retargeter.solve along the reachable stream; every frame gives a command."""
    from ocra_torch.bench.live_frame import frame_latency

    r = frame_latency("rx200", 12)
    assert 0 < r["median_ms"] <= r["p99_ms"] <= r["max_ms"]
    t0 = time.perf_counter()
    r = frame_latency("rx200", 6, pause_s=0.05)  # idle before each frame, outside the timed call
    assert time.perf_counter() - t0 >= 6 * 0.05 and r["median_ms"] < 50.0


def test_live_frame_still_rows_are_the_motion_benchs_still_arm_with_that_command():
    """bench/live_frame.py --still: the still-arm rows of ocra bench --motion (worst of the noise
    draws, their mean) with the command generator given; with the live default it is that row."""
    from ocra_torch.bench.live_frame import still_rows
    from ocra_torch.bench.motion import MotionBenchConfig, still_arm_row
    from ocra_torch.retargeter import LIVE_COMMAND

    text = still_rows("so101", LIVE_COMMAND)
    model, cfg = load_robot("so101", dtype=torch.float64)
    r = still_arm_row(model, cfg.loss, MotionBenchConfig(), True)
    assert f"noisy hand frame {r['gripper_travel_cm']:.2f} ({r['gripper_travel_cm_mean']:.2f}) cm" in text
    assert text.startswith("steady hand frame ")


def test_pi_copy_seeds_script_solves_both_robots_at_each_seed(tmp_path, capsys):
    """bench/pi_copy_seeds.py on one shared clip at two seeds: each seed is a solve of its own (the
    seed reaches the multi-start and the branch tracks), both robots travel, and the ratios print."""
    from ocra_torch.bench.pi_copy_seeds import main as seeds_main, seed_config, travels
    from ocra_torch.bench.workloads import default_motion_dir

    clips = sorted(default_motion_dir().glob("*.bvh"))
    if not clips:
        pytest.skip(f"no BVH clips in {default_motion_dir()} (the shared test data)")
    cfg = seed_config(3)
    assert cfg.multistart.seed == 3 and cfg.sequence.tracks.seed_value == 3
    one = tmp_path / "clips"
    one.mkdir()
    (one / clips[3].name).symlink_to(clips[3])  # the punch clip: the seeds' solves differ there
    res = travels("ur5", one, 2)
    (row,) = res.values()
    assert len(row) == 2 and all(a > 1.0 and b > 1.0 for a, b in row) and row[0] != row[1]
    seeds_main(["--motion-dir", str(one), "--seeds", "1"])
    out = capsys.readouterr().out
    assert "all clips: seed 0:" in out and "the copy's travel" in out
    with pytest.raises(SystemExit, match="no joint with a full turn"):
        travels("rx200", one, 1)
