"""Trajectory files: NPZ round trip, CSV columns, atomic writes."""

import csv

import numpy as np
import pytest

from ocra_torch.io.trajectory import TERM_COLUMNS, Trajectory, read_npz, write_csv, write_npz


def _traj(T=5):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(T, 3))
    valid = np.ones(T, dtype=bool)
    valid[2] = False
    q[2] = np.nan
    cols = {c: rng.uniform(size=T) for c in TERM_COLUMNS}
    return Trajectory("bot", ("a", "b", "c"), np.arange(T) / 30.0, q, valid, **cols)


def test_npz_round_trip(tmp_path):
    tr = _traj()
    p = write_npz(tr, tmp_path / "sub" / "t.npz")
    back = read_npz(p)
    assert back.robot == "bot" and back.joint_names == ("a", "b", "c")
    np.testing.assert_array_equal(back.q_rad, tr.q_rad)
    np.testing.assert_array_equal(back.valid, tr.valid)
    for c in TERM_COLUMNS:
        np.testing.assert_array_equal(getattr(back, c), getattr(tr, c))


def test_csv_columns_and_values(tmp_path):
    tr = _traj()
    p = write_csv(tr, tmp_path / "t.csv")
    rows = list(csv.reader(p.open()))
    assert rows[0] == ["t_s", "valid", "a", "b", "c", *TERM_COLUMNS]
    assert len(rows) == 6
    assert rows[3][1] == "0" and rows[3][2] == "nan"
    assert float(rows[2][2]) == pytest.approx(tr.q_rad[1, 0], rel=1e-8)
    assert float(rows[5][0]) == pytest.approx(4 / 30.0, abs=1e-6)


def test_writes_leave_no_temporary_files(tmp_path):
    tr = _traj()
    write_npz(tr, tmp_path / "t.npz")
    write_csv(tr, tmp_path / "t.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.npz"]


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    tr = _traj()
    p = write_npz(tr, tmp_path / "t.npz")
    before = p.read_bytes()

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        write_npz(tr, p)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["t.npz"]


def test_shape_validation():
    tr = _traj()
    with pytest.raises(ValueError, match="q_rad"):
        Trajectory("x", ("a",), tr.t_s, tr.q_rad, tr.valid, *(getattr(tr, c) for c in TERM_COLUMNS))
    with pytest.raises(ValueError, match="loss"):
        Trajectory("x", ("a", "b", "c"), tr.t_s, tr.q_rad, tr.valid, tr.loss[:2], *(getattr(tr, c) for c in TERM_COLUMNS[1:]))


def test_summary_ignores_invalid_frames():
    tr = _traj()
    s = tr.summary()
    assert s["frames"] == 5 and s["valid_frames"] == 4
    assert s["loss_mean"] == pytest.approx(tr.loss[tr.valid].mean())
