"""``ocra bench --quality``: the metrics against known answers, and the command at tiny sizes."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ocra_torch.app.cli import main
from ocra_torch.bench.quality import (
    MethodRun,
    QualityConfig,
    Workload,
    errors,
    evaluate,
    frame_losses,
    run_warm_stream,
    stream_workload,
    velocity_jumps,
)
from ocra_torch.robots import load_robot
from ocra_torch.solvers.lbfgs_warm import WarmLbfgs
from ocra_torch.solvers.slsqp import REFERENCE_FTOL, SlsqpConfig, SlsqpSolver

MOTION = Path(__file__).resolve().parents[2] / "shared" / "motion"


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200", dtype=torch.float64)


@pytest.fixture(scope="module")
def stream(rx200):
    from ocra_torch.bench.workloads import stream_q

    model, _ = rx200
    return stream_workload(model, 40), stream_q(model, 40).numpy()


def test_errors_are_zero_at_the_true_pose_and_measure_a_known_offset(rx200, stream):
    model, _ = rx200
    w, q_true = stream
    e = errors(model, q_true, w.targets)
    assert e["ee_m"].max() < 1e-9 and e["elbow_m"].max() < 1e-9
    assert e["orientation_deg"].max() < 1e-5  # acos near 1 keeps only the square root of the rounding
    q = q_true.copy()
    q[:, -1] += 0.1  # wrist_rotate: turns the hand about its own axis, moves neither point
    e = errors(model, q, w.targets)
    assert e["ee_m"].max() < 1e-9 and e["elbow_m"].max() < 1e-9
    np.testing.assert_allclose(e["orientation_deg"], math.degrees(0.1), rtol=1e-6)
    q = q_true.copy()
    q[:, 0] += 0.2  # waist: the whole arm turns about the vertical axis
    e = errors(model, q, w.targets)
    p = model.link_positions(torch.as_tensor(q_true), [model.ee_link])[:, 0].numpy()
    want = 2 * np.hypot(p[:, 0], p[:, 1]) * math.sin(0.1)  # chord of a 0.2 rad turn
    np.testing.assert_allclose(e["ee_m"], want, rtol=1e-9)


def test_velocity_jumps_count_steps_over_the_limit_within_segments(rx200):
    model, _ = rx200
    t = np.arange(6) / 30.0
    q = np.zeros((6, model.dof))
    q[3:, 1] = 0.5  # shoulder limit 1 rad/s: 0.5 rad in 1/30 s is 15 rad/s
    tg = stream_workload(model, 6).targets
    assert velocity_jumps(model, Workload("w", t, tg, q[0]), q) == 1
    assert velocity_jumps(model, Workload("w", t, tg, q[0], starts=(0, 3)), q) == 0  # the step starts a new clip


def test_local_minimum_fraction_and_solve_time_from_a_known_best(rx200, stream):
    model, cfg = rx200
    w, q_true = stream
    exact = replace(cfg.loss, kind="exact")
    best = np.zeros(w.frames)  # the true pose: loss 0 on every reachable frame
    good = evaluate(model, w, MethodRun("truth", exact, q_true, 0.04), best, 1e-4)
    assert good["local_minimum_fraction"] == 0.0 and good["ee_error_mm"]["p95"] < 1e-6
    assert good["solve_ms_per_frame"] == pytest.approx(1.0)
    home = np.tile(model.home_q_np(), (w.frames, 1))
    bad = evaluate(model, w, MethodRun("home", exact, home, 0.0), best, 1e-4)
    assert bad["local_minimum_fraction"] == 1.0 and bad["velocity_jumps"] == 0
    assert np.all(frame_losses(model, home, w.targets, exact) > 1e-4)


def test_exact_loss_tracks_a_reachable_stream_where_the_reference_loss_cannot(rx200, stream):
    """The defect issue 7 names: with its own settings (its loss and weights) the reference loss
    stops centimetres from targets the robot can reach; the exact loss with the product's settings
    reaches them, with SLSQP and (to a micrometre) with the warm L-BFGS."""
    from ocra_torch.bench.config import REFERENCE_LOSS

    model, cfg = rx200
    w, _ = stream
    ref, exact = REFERENCE_LOSS, replace(cfg.loss, kind="exact")
    q_ref, _ = run_warm_stream(model, w, SlsqpSolver(model, ref, SlsqpConfig(ftol=REFERENCE_FTOL)))
    e_ref = errors(model, q_ref, w.targets)
    assert np.median(e_ref["ee_m"]) > 0.02
    for predict in (False, True):  # from the last solution, and from the Retargeter's prediction
        q_exact, _ = run_warm_stream(model, w, SlsqpSolver(model, exact, SlsqpConfig()), predict=predict)
        e_exact = errors(model, q_exact, w.targets)
        assert np.median(e_exact["ee_m"]) < 1e-3 and np.median(e_exact["elbow_m"]) < 2e-3
        assert np.median(e_exact["orientation_deg"]) < 1.0
        q_warm, _ = run_warm_stream(model, w, WarmLbfgs(model, exact), predict=predict)
        e_warm = errors(model, q_warm, w.targets)
        assert np.percentile(e_warm["ee_m"], 95) < 1e-6 and np.percentile(e_warm["elbow_m"], 95) < 1e-6
        assert np.percentile(e_warm["orientation_deg"], 95) < 1e-3


def test_bench_quality_command_writes_json_and_markdown(tmp_path, capsys):
    path = tmp_path / "quality.json"
    args = ["bench", "--quality", "--robots", "rx200", "--frames", "10", "--quality-clip-frames", "4", "--best-of", "8",
            "--json", str(path)]
    if not MOTION.is_dir():
        args.append("--no-clips")
    assert main(args) == 0
    data = json.loads(path.read_text())
    names = ["rx200 stream"] + (["rx200 clips"] if MOTION.is_dir() else [])
    assert list(data["workloads"]) == names
    want = {"reference loss + SLSQP", "exact loss + SLSQP", "exact loss + warm L-BFGS", "exact loss + multi-start K=8",
            "exact loss + multi-start K=32", "exact loss + sequence"}
    for name in names:
        methods = data["workloads"][name]["methods"]
        assert set(methods) == want
        for m in methods.values():
            for key in ("ee_error_mm", "elbow_error_mm", "orientation_error_deg"):
                assert 0.0 <= m[key]["median"] <= m[key]["p95"] < math.inf
            assert 0.0 <= m["local_minimum_fraction"] <= 1.0 and m["solve_ms_per_frame"] > 0
            assert isinstance(m["velocity_jumps"], int)
        assert methods["exact loss + sequence"]["velocity_jumps"] == 0
    stream_methods = data["workloads"]["rx200 stream"]["methods"]
    assert stream_methods["exact loss + multi-start K=8"]["ee_error_mm"]["median"] < 0.1
    assert stream_methods["reference loss + SLSQP"]["ee_error_mm"]["median"] > 10.0
    targets = {t["target"] for t in data["targets"]}
    assert "rx200 stream: exact loss + warm L-BFGS EE error median (mm)" in targets
    md = path.with_suffix(".md").read_text()
    assert "### rx200 stream (10 frames, every target reachable)" in md and "### Targets" in md
    assert QualityConfig().best_of == 256
