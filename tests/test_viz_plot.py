"""PNG trajectory plots: the file decodes, has the configured size, is not blank, shades invalid frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.image import imread  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402

from ocra_torch.io.trajectory import TERM_COLUMNS, Trajectory  # noqa: E402
from ocra_torch.viz.plot import PlotConfig, invalid_runs, render_figure, write_plot  # noqa: E402

INVALID = slice(40, 55)


def _traj(T=120, invalid=INVALID):
    t = np.arange(T) / 30.0
    q = np.stack([np.sin(t * (k + 1)) for k in range(4)], 1)
    valid = np.ones(T, dtype=bool)
    valid[invalid] = False
    q[~valid] = np.nan
    cols = {c: np.abs(np.cos(t * (k + 2))) * 0.2 for k, c in enumerate(TERM_COLUMNS)}
    for c in cols.values():
        c[~valid] = np.nan
    return Trajectory("bot", ("j1", "j2", "j3", "j4"), t, q, valid, **cols)


def test_png_decodes_with_the_configured_size_and_content(tmp_path):
    cfg = PlotConfig(width_in=10, height_in=6, dpi=80)
    path = write_plot(_traj(), tmp_path / "sub" / "plot.png", cfg)
    assert path.is_file()
    img = imread(path)
    assert img.shape[:2] == (6 * 80, 10 * 80)
    assert img[..., :3].std() > 0.05, "the image is blank"
    assert list(tmp_path.joinpath("sub").iterdir()) == [path], "no temporary file left"


def test_invalid_frames_are_shaded():
    traj = _traj()
    cfg = PlotConfig()
    fig = render_figure(traj, cfg)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    t_mid = traj.t_s[(INVALID.start + INVALID.stop) // 2]
    for ax in fig.axes[:2]:  # joints panel and loss panel
        x, y = blended_transform_factory(ax.transData, ax.transAxes).transform((t_mid, 0.03))
        px = rgba[int(round(rgba.shape[0] - y)), int(round(x)), :3]
        np.testing.assert_allclose(px, 217, atol=3)  # invalid_color "0.85" grey, nothing drawn over it


def test_all_invalid_and_all_nan_terms_do_not_crash(tmp_path):
    traj = _traj(T=30, invalid=slice(0, 30))
    img = imread(write_plot(traj, tmp_path / "nan.png"))
    assert img.shape[:2] == (800, 1200)
    one = dataclasses.replace(_traj(T=1, invalid=slice(0, 0)))
    assert imread(write_plot(one, tmp_path / "one.png")).shape[:2] == (800, 1200)


def test_invalid_runs():
    valid = np.array([1, 0, 0, 1, 0, 1, 1, 0], bool)
    assert invalid_runs(valid) == [(1, 3), (4, 5), (7, 8)]
    assert invalid_runs(np.ones(3, bool)) == []
