"""`ocra bench --offline`: every mode and the reference's per-frame SLSQP, measured in one run."""

import pytest

from ocra_torch.bench.offline_modes import bench_modes, format_modes

pytest.importorskip("jax")


def test_offline_bench_reports_every_mode_beside_the_reference():
    lines = []
    r = bench_modes(("rx200",), [], max_frames=40, echo=lines.append)
    row = r["robots"]["rx200"]
    assert set(row) == {"per-frame", "multistart", "multistart (sweeps 4)", "sequence", "sequence (retime)", "reference per-frame SLSQP"}
    for mode, v in row.items():
        assert v["frames_per_s"] > 0
    assert row["sequence"]["velocity_violations"] == 0 and row["sequence (retime)"]["velocity_violations"] == 0
    # the sweeps start from the same multi-start and never make a frame worse
    assert row["multistart (sweeps 4)"]["loss_mean"] <= row["multistart"]["loss_mean"] + 1e-12
    text = lines[0]
    assert "x ref" in text and "reference per-frame SLSQP" in text
    assert text == format_modes("rx200", row)
