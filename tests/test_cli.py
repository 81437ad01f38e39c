"""The ``ocra`` command: demo files, robots list, bench JSON, help and errors."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from ocra_torch.app.cli import main
from ocra_torch.robots import load_robot
from ocra_torch.io.trajectory import read_npz


def test_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "ocra_torch.app.cli", "--help"], capture_output=True, text=True, check=True)
    for cmd in ("demo", "robots", "bench"):
        assert cmd in out.stdout


def test_help_and_usage_errors_load_no_library():
    """`ocra --help`, a subcommand's help and a usage error answer without importing torch or the
    library (3-4 s of imports): the parser is built from argparse alone."""
    code = (
        "import sys\n"
        "from ocra_torch.app.cli import main\n"
        "for argv in (['--help'], ['retarget', '--help'], ['demo', '--loss', 'nope']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as exc:\n"
        "        assert exc.code == (2 if 'nope' in argv else 0), (argv, exc.code)\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'numpy', 'scipy', 'ruckig'))\n"
        "print('LOADED', loaded)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "LOADED []" in out.stdout
    assert "--loss: invalid choice: 'nope'" in out.stderr


def test_warm_solver_flag_reaches_the_retargeter(tmp_path, capsys, monkeypatch):
    """`--warm-solver slsqp` runs the demo's live loop on SLSQP; without it, the Retargeter's default."""
    import ocra_torch.app.demo as demo

    seen = []
    real = demo.run_demo

    def spy(model, out, loss, rcfg, *a, **k):
        seen.append(rcfg.warm_solver)
        return real(model, out, loss, rcfg, *a, **k)

    monkeypatch.setattr(demo, "run_demo", spy)
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--warm-solver", "nope"])
    assert exc.value.code == 2 and "--warm-solver: expected one of lbfgs, slsqp, got 'nope'" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "a"), "--duration", "0.5", "--warm-solver", "slsqp"]) == 0
    assert main(["demo", "--out", str(tmp_path / "b"), "--duration", "0.5"]) == 0
    assert seen == ["slsqp", "lbfgs"]


def test_robots_lists_builtins(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    for name in ("rx200", "panda", "ur5", "so101"):
        assert name in out
    assert "waist, shoulder, elbow, wrist_angle, wrist_rotate" in out


def test_demo_writes_a_real_trajectory(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--duration", "3"]) == 0
    out = capsys.readouterr().out
    npz, csv_path = tmp_path / "demo_rx200.npz", tmp_path / "demo_rx200.csv"
    assert str(npz) in out and str(csv_path) in out
    tr = read_npz(npz)
    assert tr.joint_names == ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
    assert len(tr.t_s) == 90 and tr.valid.all()
    np.testing.assert_allclose(np.diff(tr.t_s), 1 / 30, atol=1e-9)
    # Joint limits hold and the motion is a motion (not a constant pose).
    model, _ = load_robot("rx200")
    assert np.all(tr.q_rad >= model.lower_np) and np.all(tr.q_rad <= model.upper_np)
    assert np.ptp(tr.q_rad, axis=0).max() > 0.3
    # The printed EE median is the file's.
    assert f"{np.median(tr.ee_error_m) * 1e3:.2f} mm" in out
    rows = list(csv.reader(csv_path.open()))
    assert rows[0][:2] == ["t_s", "valid"] and rows[0][-1] == "ee_error_m" and len(rows) == 91
    # The rerun recording and the plot come with it (the test command installs the viz extra).
    from ocra_torch.viz import read_rrd

    rec = read_rrd(tmp_path / "demo_rx200.rrd")
    assert rec.human_points_m.shape == (90, 3, 3) and np.isfinite(rec.human_points_m).all()
    assert set(rec.joint_tracks["commanded"]) >= set(tr.joint_names)
    assert np.allclose(rec.scalars["loss"], tr.loss)
    import matplotlib.image

    png = matplotlib.image.imread(tmp_path / "demo_rx200.png")
    assert png.ndim == 3 and png.std() > 0.01


def test_demo_other_robot_and_reference_loss(tmp_path, capsys):
    assert main(["demo", "--robot", "panda", "--out", str(tmp_path), "--duration", "1", "--loss", "reference"]) == 0
    assert read_npz(tmp_path / "demo_panda.npz").q_rad.shape == (30, 7)


def test_unknown_robot_is_a_clear_error(tmp_path, capsys):
    assert main(["demo", "--robot", "nosuchbot", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown robot 'nosuchbot'" in err and "rx200" in err


def test_bench_json_has_every_section(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "--robots", "rx200", "--batch-sizes", "1,8", "--frames", "5", "--cold-frames", "5", "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    r = data["robots"]["rx200"]
    assert set(r["stream"]) == {"slsqp", "lbfgs_k1", "lbfgs_k8", "lbfgs_k32"}
    assert set(r["batch"]) == {"1", "8"} and set(r["fk_grad"]) == {"1", "8"}
    for v in r["stream"].values():
        assert v["median_ms"] > 0 and v["p99_ms"] >= v["median_ms"]
    assert all(v["frames_per_s"] > 0 for v in r["batch"].values())
    assert 0 <= r["cold_slsqp"]["accepted"] <= 1
    assert "frames/s" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


def test_bad_option_value_exits_nonzero():
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--loss", "nope"])
    assert exc.value.code == 2


def test_parity_command_json(tmp_path, capsys):
    pytest.importorskip("pyroki", reason="ocra parity needs the 'parity' extra: pip install -e '.[parity]'")
    path = tmp_path / "parity.json"
    assert main(["parity", "--robot", "rx200", "--frames", "5", "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    v = data["values"]
    for key in ("fk_chain_m", "ee_quaternion", "loss", "eps_s", "eps_o", "eps_ee", "gradient"):
        assert v[key]["max"] < 1e-10, key
    assert data["slsqp_sequence"]["frames_diverged_1e-6"] == 0
    assert set(data["timing"]) == {"loss_grad_ms_b1", "loss_grad_ms_b1024"}
    assert "ocra parity: rx200" in capsys.readouterr().out


# ------------------------------------------------------------------ option ranges and devices (issue 14)


@pytest.mark.parametrize(
    "option, value, valid",
    [("--chunk", "0", ">= 1"), ("--starts", "0", ">= 1"), ("--jobs", "0", ">= 1"), ("--jobs", "-3", ">= 1"),
     ("--sweeps", "-1", ">= 0"), ("--chunk", "many", ">= 1")],
)
def test_retarget_option_out_of_range_is_a_usage_error(option, value, valid, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["retarget", str(tmp_path), "--out", str(tmp_path / "out"), option, value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}:" in err and valid in err and value in err
    assert not (tmp_path / "out").exists()  # nothing ran


def test_retarget_config_value_errors_are_one_line(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("retarget: {chunk_frames: lots}\n")
    (tmp_path / "a.csv").write_text("t_s\n")
    assert main(["retarget", str(tmp_path / "a.csv"), "--out", str(tmp_path / "out"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"ocra retarget: error: {cfg}.retarget.chunk_frames: expected int, got str 'lots'"
    cfg.write_text("jobs: -1\n")
    assert main(["retarget", str(tmp_path / "a.csv"), "--out", str(tmp_path / "out"), "--config", str(cfg)]) == 2
    assert "jobs (--jobs) must be an integer >= 1, got -1" in capsys.readouterr().err


def _device_argv(cmd, device, tmp_path):
    if cmd == "demo":
        return ["demo", "--out", str(tmp_path / "demo"), "--duration", "1", "--device", device]
    if cmd == "bench":
        return ["bench", "--robots", "rx200", "--sections", "batch", "--batch-sizes", "1", "--device", device]
    clip = tmp_path / "clip.csv"
    clip.write_text("t_s\n")
    return ["retarget", str(clip), "--out", str(tmp_path / "out"), "--device", device]


@pytest.mark.parametrize("cmd", ["demo", "retarget", "bench"])
@pytest.mark.parametrize("device", ["tpu", "cuda", "cuda:7", "cpu:x"])
def test_unusable_device_is_a_one_line_error_before_any_work(cmd, device, tmp_path, capsys):
    import torch

    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU: --device cuda is usable here")
    assert main(_device_argv(cmd, device, tmp_path)) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ocra {cmd}: error: --device {device!r}"), err
    assert out == ""
    assert not (tmp_path / "demo").exists() and not (tmp_path / "out").exists()


def test_device_error_through_the_real_command(tmp_path):
    p = subprocess.run([sys.executable, "-m", "ocra_torch.app.cli", *_device_argv("retarget", "tpu", tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip() == "ocra retarget: error: --device 'tpu' is not a device; use one of cpu, cuda (or cuda:N)"


def test_check_device_accepts_cpu():
    from ocra_torch.device import check_device

    assert check_device("cpu") == "cpu" and check_device(" cpu ") == "cpu"


def test_the_cli_sets_a_passive_openmp_wait_policy_before_torch_loads():
    """The ``ocra`` process puts OMP_WAIT_POLICY=PASSIVE in its environment before torch (and
    with it OpenMP) is imported, unless the user set a value (which stays)."""
    import os

    code = (
        "import os, sys; import ocra_torch.app; assert 'torch' not in sys.modules; "
        "import ocra_torch.app.cli; print(os.environ['OMP_WAIT_POLICY'])"
    )
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "PASSIVE"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_WAIT_POLICY": "ACTIVE"}, capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert out.stdout.strip() == "ACTIVE"


def test_loss_weights_flag_sets_the_three_weights_and_rejects_anything_else(tmp_path, capsys):
    from ocra_torch.app import cli
    from ocra_torch.loss.terms import LossConfig

    parse = cli.build_parser().parse_args
    for command in (["demo"], ["live"], ["retarget", "x.bvh", "--out", "o"]):
        assert parse([*command, "--loss-weights", "0.67, 0.33,1.34"]).loss_weights == (0.67, 0.33, 1.34)
        assert parse(command).loss_weights is None  # the robot config's
    for bad in ("1,2", "1,2,3,4", "1,x,3", "1,-2,3", "1,inf,3", "1,nan,3"):
        with pytest.raises(SystemExit) as exc:
            parse(["demo", "--loss-weights", bad])
        assert exc.value.code == 2
    assert "--loss-weights: expected three finite numbers >= 0" in capsys.readouterr().err
    own = LossConfig(alpha=0.1, beta=2.0, gamma=13.4, kind="reference")
    assert own.with_weights(None) is own
    assert own.with_weights((0.67, 0.33, 1.34)) == LossConfig(kind="reference")  # the weights only: the kind stays
    with pytest.raises(ValueError, match="three numbers"):
        own.with_weights((1.0, 2.0))
    with pytest.raises(ValueError, match="alpha"):
        own.with_weights((-1.0, 2.0, 3.0))
    # the demo with the paper's weights on the rx200 solves another loss than its own
    runs = {}
    for flag in ([], ["--loss-weights", "0.67,0.33,1.34"]):
        out = tmp_path / ("paper" if flag else "own")
        assert main(["demo", "--out", str(out), "--duration", "1", *flag]) == 0
        runs[bool(flag)] = np.load(next(out.glob("*.npz")))["loss"]
    assert not np.allclose(runs[True], runs[False])
