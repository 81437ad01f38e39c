"""`ocra bench --offline`: every mode and the reference's per-frame SLSQP, measured in one run."""

import pytest

from ocra_torch.bench.offline_modes import bench_modes, format_modes

pytest.importorskip("jax")


def test_offline_bench_reports_every_mode_beside_the_reference():
    lines = []
    r = bench_modes(("rx200",), [], max_frames=40, echo=lines.append)
    row = r["robots"]["rx200"]
    assert set(row) == {"per-frame", "multistart", "multistart (sweeps 4)", "sequence", "sequence (retime)", "sequence (retime, jerk)",
                        "reference per-frame SLSQP"}  # fmt: skip
    for mode, v in row.items():
        assert v["frames_per_s"] > 0
    for mode in ("sequence", "sequence (retime)", "sequence (retime, jerk)"):  # feasible on the output clock
        assert row[mode]["velocity_violations"] == 0 and row[mode]["acceleration_violations"] == 0, mode
    assert row["sequence (retime, jerk)"]["jerk_rms_mean"] < row["sequence (retime)"]["jerk_rms_mean"]
    # the sweeps start from the same multi-start and never make a frame worse
    assert row["multistart (sweeps 4)"]["loss_mean"] <= row["multistart"]["loss_mean"] + 1e-12
    text = lines[0]
    assert "x ref" in text and "reference per-frame SLSQP" in text
    assert text == format_modes("rx200", row)
