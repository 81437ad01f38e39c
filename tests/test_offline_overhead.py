"""`ocra retarget`'s per-input overhead: one robot model per worker, complete inputs found before
any worker starts, the views (rrd, png) for a single input only unless asked, the stage times."""

import json
import os
from dataclasses import replace

import pytest

from ocra_torch.app.cli import main
from ocra_torch.offline import runner
from ocra_torch.offline.outputs import OutputConfig, is_complete, summary_path
from ocra_torch.offline.runner import TaskResult, format_timings, load_offline_config, run_batch

from test_offline_runner import QUICK, write_clip

QUIET = dict(echo=lambda *a: None, show_progress=False)


@pytest.fixture
def clips(tmp_path):
    d = tmp_path / "data"
    d.mkdir()
    for k, duration in enumerate((0.5, 0.6, 0.7)):
        write_clip(d / f"c{k}.csv", duration_s=duration)
    cfg = tmp_path / "quick.yaml"
    cfg.write_text(QUICK)
    return d, load_offline_config(cfg)


def files_of(out, name):
    return set(json.loads(summary_path(out, name).read_text())["files"])


def test_output_config_resolves_views_by_the_number_of_inputs():
    auto = OutputConfig()
    assert (auto.resolved(1).rrd, auto.resolved(1).plot) == (True, True)
    assert (auto.resolved(2).rrd, auto.resolved(2).plot) == (False, False)
    given = OutputConfig(rrd=True, plot=False)
    assert (given.resolved(1).rrd, given.resolved(1).plot) == (True, False)
    assert (given.resolved(5).rrd, given.resolved(5).plot) == (True, False)
    assert auto.resolved(2).kinds() == {"npz", "csv"}
    assert OutputConfig(csv=False, plot=True, bag=True).kinds() == {"npz", "png", "bag"}


def test_views_for_one_input_by_default_not_for_a_batch(clips, tmp_path):
    d, cfg = clips
    one = tmp_path / "one"
    assert [r.status for r in run_batch([str(d / "c0.csv")], one, cfg, **QUIET)] == ["done"]
    assert files_of(one, "c0") == {"npz", "csv", "rrd", "png"}
    assert (one / "c0" / "c0.png").stat().st_size > 0 and (one / "c0" / "c0.rrd").stat().st_size > 0

    lines = []
    batch = tmp_path / "batch"
    res = run_batch([str(d)], batch, cfg, echo=lines.append, show_progress=False)
    assert [r.status for r in res] == ["done"] * 3
    for k in range(3):
        assert files_of(batch, f"c{k}") == {"npz", "csv"}
        assert sorted(p.suffix for p in (batch / f"c{k}").iterdir()) == [".csv", ".json", ".json", ".npz"]
    assert any("--rrd / --plot writes them" in line for line in lines)

    asked = tmp_path / "asked"
    run_batch([str(d)], asked, replace(cfg, outputs=OutputConfig(rrd=True, plot=True)), **QUIET)
    assert all(files_of(asked, f"c{k}") == {"npz", "csv", "rrd", "png"} for k in range(3))


def test_cli_view_flags(clips, tmp_path, capsys):
    d, _ = clips
    cfg = tmp_path / "quick.yaml"
    out = tmp_path / "out"
    assert main(["retarget", str(d), "--out", str(out), "--config", str(cfg), "--quiet", "--plot", "--no-rrd"]) == 0
    assert all(files_of(out, f"c{k}") == {"npz", "csv", "png"} for k in range(3))
    text = capsys.readouterr().out
    assert "time by stage" in text and "for a batch of" not in text  # both views were decided: no note
    single = tmp_path / "single"
    assert main(["retarget", str(d / "c1.csv"), "--out", str(single), "--config", str(cfg), "--quiet", "--no-plot"]) == 0
    assert files_of(single, "c1") == {"npz", "csv", "rrd"}


def test_fewer_files_skip_more_files_redo_other_settings_redo(clips, tmp_path):
    d, cfg = clips
    out = tmp_path / "out"
    views = replace(cfg, outputs=OutputConfig(rrd=True, plot=True))
    assert [r.status for r in run_batch([str(d)], out, views, **QUIET)] == ["done"] * 3
    # Asking for fewer files: the inputs are complete (their extra files stay listed).
    assert [r.status for r in run_batch([str(d)], out, cfg, **QUIET)] == ["skipped"] * 3
    assert files_of(out, "c0") == {"npz", "csv", "rrd", "png"}
    # A file asked for that is not there redoes that input only.
    (out / "c1" / "c1.png").unlink()
    assert [r.status for r in run_batch([str(d / "c1.csv")], out, views, **QUIET)] == ["done"]
    pytest.importorskip("rosbags")
    with_bag = replace(cfg, outputs=OutputConfig(bag=True, rrd=False, plot=False))
    assert [r.status for r in run_batch([str(d / "c2.csv")], out, with_bag, **QUIET)] == ["done"]
    assert files_of(out, "c2") == {"npz", "csv", "bag"}
    assert [r.status for r in run_batch([str(d)], out, cfg, **QUIET)] == ["skipped"] * 3
    # A setting of a file's content, or of the solution, redoes the input.
    topic = replace(with_bag, outputs=replace(with_bag.outputs, bag_topic="/arm/joint_states"))
    assert [r.status for r in run_batch([str(d / "c2.csv")], out, topic, **QUIET)] == ["done"]
    starts = replace(cfg, retarget=replace(cfg.retarget, multistart=replace(cfg.retarget.multistart, num_starts=3)))
    assert [r.status for r in run_batch([str(d)], out, starts, **QUIET)] == ["done"] * 3


def test_is_complete_checks_the_asked_kinds(clips, tmp_path):
    d, cfg = clips
    out = tmp_path / "out"
    (r,) = run_batch([str(d / "c0.csv")], out, replace(cfg, outputs=OutputConfig(rrd=False, plot=False)), **QUIET)
    fp, digest = r.summary["input_fingerprint"], r.summary["settings_digest"]
    assert is_complete(out, "c0", fp, digest, {"npz", "csv"})
    assert not is_complete(out, "c0", fp, digest, {"npz", "csv", "png"})
    assert not is_complete(out, "c0", fp, "0" * 16, {"npz"})
    (out / "c0" / "c0.csv").unlink()
    assert not is_complete(out, "c0", fp, digest, {"npz"})  # a listed file is gone


def test_one_model_for_many_inputs(clips, tmp_path, monkeypatch):
    import ocra_torch.robots as robots

    d, cfg = clips
    built = []
    real = robots.load_robot
    monkeypatch.setattr(robots, "load_robot", lambda *a, **k: built.append(a) or real(*a, **k))
    monkeypatch.setattr(runner, "_MODELS", {})
    res = run_batch([str(d)], tmp_path / "out", cfg, **QUIET)
    assert [r.status for r in res] == ["done"] * 3 and len(built) == 1
    assert ["model" in r.timings_s for r in res] == [True, False, False]
    panda = replace(cfg, robot="panda")
    run_batch([str(d)], tmp_path / "panda", panda, **QUIET)
    assert len(built) == 2  # another robot: its own model, once


def test_workers_build_the_model_once_and_complete_inputs_start_none(clips, tmp_path):
    d, cfg = clips
    write_clip(d / "c3.csv", duration_s=0.4)
    out = tmp_path / "out"
    par = replace(cfg, jobs=2)
    res = run_batch([str(d)], out, par, **QUIET)
    assert [r.status for r in res] == ["done"] * 4
    pids = {r.pid for r in res}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    for pid in pids:  # each worker built its model for its first input and reused it
        assert sum("model" in r.timings_s for r in res if r.pid == pid) == 1
    again = run_batch([str(d)], out, par, **QUIET)
    assert [r.status for r in again] == ["skipped"] * 4
    assert {r.pid for r in again} == {os.getpid()}  # found complete by the driver: no worker started


def test_format_timings_sums_the_stages():
    a = TaskResult("a", "a", "done", {"write_time_s": {"npz": 0.25, "png": 1.0}}, frames=10,
                   timings_s={"model": 0.5, "read": 0.25, "solve": 1.0, "evaluate": 0.25, "write": 1.25})
    b = TaskResult("b", "b", "done", {"write_time_s": {"npz": 0.25}}, frames=10,
                   timings_s={"read": 0.25, "solve": 2.0, "evaluate": 0.25, "write": 0.25})
    line = format_timings([a, b, TaskResult("c", "c", "skipped")], wall_s=6.0)
    assert line == ("time by stage, s summed over inputs: model 0.50, read 0.50, solve 3.00, evaluate 0.50, "
                    "write 1.50 (png 1.00, npz 0.50); solve 50 % of the run's 6.0 s")
    assert format_timings([a, b], wall_s=3.0, workers=2).endswith("; solve 50 % of the run's 2 workers x 3.0 s")
    assert format_timings([a, b], wall_s=3.0, workers=None).endswith("(png 1.00, npz 0.50)")  # Ray: workers unknown
