"""The workspace map (ocra_torch.model.robot.WorkspaceMap, applied by targets.normalize): the
identity is the normalisation as it was, a known rotation / offset / scale moves a known arm
to hand-computed points, the robot YAMLs carry their defaults (with clear errors for bad
values), the raised arm (the panda's default) puts a comfortable and a relaxed arm above the
table and lowers the joint-limit share on the shared clips, and the CLI flags parse."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocra_torch.config import ConfigError
from ocra_torch.model.robot import ArmProportions, WorkspaceMap
from ocra_torch.model.rotations import matrix_to_quat_xyzw_np, quat_xyzw_to_matrix_np
from ocra_torch.robots import load_config, load_robot
from ocra_torch.targets.human import HumanFrames
from ocra_torch.targets.normalize import IDENTITY, MODES, NormalizeConfig, normalize_to_robot

F64 = torch.float64
DESK_ARMS = ("rx200", "panda", "so101")
RAISED = WorkspaceMap((0, -75, 0))  # the panda's default; for the rx200 and the SO-101 an option (docs/robots.md)


def human_arms(n: int = 12, seed: int = 0) -> HumanFrames:
    rng = np.random.default_rng(seed)
    s = rng.normal(scale=0.3, size=(n, 3)) + [0.0, -0.2, 1.4]
    d1, d2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    e = s + rng.uniform(0.25, 0.35, size=(n, 1)) * d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    h = e + rng.uniform(0.2, 0.3, size=(n, 1)) * d2 / np.linalg.norm(d2, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4))
    return HumanFrames.from_arrays(s, e, h, q / np.linalg.norm(q, axis=1, keepdims=True))


def arm_of(workspace: WorkspaceMap = IDENTITY, s0=(0.1, -0.2, 0.3), upper=0.2, fore=0.35) -> ArmProportions:
    return ArmProportions(torch.tensor(s0, dtype=F64), upper, fore, upper + fore, workspace)


def before_the_map(f: HumanFrames, arm: ArmProportions, mode: str):
    """The normalisation as it was before the workspace map (written out again here)."""
    s0 = arm.p_root_shoulder
    s, e, h = f.p_shoulder_m, f.p_elbow_m, f.p_hand_m

    def unit(v):
        n = v.norm(dim=-1, keepdim=True)
        return v / torch.where(n > 0, n, torch.ones_like(n))

    if mode == "direction":
        elbow = s0 + arm.upper_arm_m * unit(e - s)
        return elbow, elbow + arm.forearm_m * unit(h - e)
    if mode == "uniform":
        n = (e - s).norm(dim=-1, keepdim=True) + (h - e).norm(dim=-1, keepdim=True)
        k = (arm.upper_arm_m + arm.forearm_m) / torch.where(n > 0, n, torch.ones_like(n))
        return s0 + k * (e - s), s0 + k * (h - s)
    return s0 + (e - s), s0 + (h - s)


# ------------------------------------------------------------------------------ the maths
@pytest.mark.parametrize("mode", MODES)
def test_the_identity_is_the_normalisation_as_it_was_bit_for_bit(mode):
    f = human_arms()
    for arm, cfg in ((arm_of(), NormalizeConfig(mode)),  # the robot's default is the identity
                     (arm_of(WorkspaceMap((0, -75, 0))), NormalizeConfig(mode, workspace=WorkspaceMap()))):  # fmt: skip
        out = normalize_to_robot(f, arm, cfg)
        elbow, hand = before_the_map(f, arm, mode)
        assert torch.equal(out.p_elbow_m, elbow) and torch.equal(out.p_hand_m, hand)
        assert torch.equal(out.quat_hand_xyzw, f.quat_hand_xyzw)
        assert torch.equal(out.p_shoulder_m, arm.p_root_shoulder.expand(len(f), 3))


def test_a_pitch_raises_a_hanging_arm_forward_and_turns_the_hand_with_it():
    # Ry(-90 deg) takes down (0, 0, -1) to forward (1, 0, 0) and forward to up (0, 0, 1).
    down_then_forward = HumanFrames.from_arrays([[0, -0.2, 1.4]], [[0, -0.2, 1.1]], [[0.26, -0.2, 1.1]], [[0, 0, 0, 1.0]])
    arm = arm_of(WorkspaceMap((0, -90, 0)))
    out = normalize_to_robot(down_then_forward, arm)  # the default of this arm
    s0 = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(out.p_elbow_m[0].numpy(), s0 + [0.2, 0, 0], atol=1e-15)
    np.testing.assert_allclose(out.p_hand_m[0].numpy(), s0 + [0.2, 0, 0.35], atol=1e-15)
    # the identity hand frame turned by the same rotation: quaternion of Ry(-90 deg)
    r = math.sqrt(0.5)
    np.testing.assert_allclose(np.abs(out.quat_hand_xyzw[0].numpy()), [0, r, 0, r], atol=1e-15)
    np.testing.assert_allclose(quat_xyzw_to_matrix_np(out.quat_hand_xyzw[0].numpy()) @ [1, 0, 0], [0, 0, 1], atol=1e-15)


def test_roll_pitch_yaw_compose_as_in_urdf():
    # rpy (90, 0, 90): Rz(90) Rx(90); the forearm along z: Rx(90) z = -y, then Rz(90) (-y) = +x.
    # The upper arm along x: Rx(90) x = x, Rz(90) x = +y.
    f = HumanFrames.from_arrays([[0, 0, 0]], [[0.3, 0, 0]], [[0.3, 0, 0.25]], [[0, 0, 0, 1.0]])
    out = normalize_to_robot(f, arm_of(), NormalizeConfig(workspace=WorkspaceMap((90, 0, 90))))
    s0 = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(out.p_elbow_m[0].numpy(), s0 + [0, 0.2, 0], atol=1e-15)
    np.testing.assert_allclose(out.p_hand_m[0].numpy(), s0 + [0.35, 0.2, 0], atol=1e-15)
    R = quat_xyzw_to_matrix_np(out.quat_hand_xyzw[0].numpy())
    np.testing.assert_allclose(R, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-15)


def test_offset_moves_elbow_and_hand_and_scale_scales_the_metric_arm():
    f = HumanFrames.from_arrays([[1, 1, 1]], [[1, 1, 0.7]], [[1.2, 1, 0.7]], [[0, 0, 0, 1.0]])
    ws = WorkspaceMap((0, -90, 0), offset_m=(0.01, 0.02, 0.03), scale=2.0)
    out = normalize_to_robot(f, arm_of(), NormalizeConfig("metric", workspace=ws))
    s0 = np.array([0.1, -0.2, 0.3])
    # metric: 2 x the human arm (0.3 down, 0.2 forward), turned (forward, up), then moved
    np.testing.assert_allclose(out.p_elbow_m[0].numpy(), s0 + [0.6, 0, 0] + [0.01, 0.02, 0.03], atol=1e-14)
    np.testing.assert_allclose(out.p_hand_m[0].numpy(), s0 + [0.6, 0, 0.4] + [0.01, 0.02, 0.03], atol=1e-14)
    np.testing.assert_allclose(out.p_shoulder_m[0].numpy(), s0, atol=0)  # the shoulder stays on the robot's point
    # uniform: the robot's total length (0.55) times the scale, the arm's proportions kept
    out = normalize_to_robot(f, arm_of(), NormalizeConfig("uniform", workspace=WorkspaceMap(scale=0.5)))
    up = float((out.p_elbow_m - out.p_shoulder_m).norm())
    fo = float((out.p_hand_m - out.p_elbow_m).norm())
    assert up + fo == pytest.approx(0.5 * 0.55, rel=1e-14) and up / fo == pytest.approx(0.3 / 0.2, rel=1e-12)


def test_the_hand_frame_keeps_its_place_on_the_arm():
    """The hand's x runs along the forearm before the map and after it, for any rotation."""
    f = human_arms(8, seed=3)
    d = (f.p_hand_m - f.p_elbow_m).numpy()
    rng = np.random.default_rng(4)
    x = d / np.linalg.norm(d, axis=1, keepdims=True)
    y = np.cross(x, rng.normal(size=(8, 3)))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R = np.stack([x, y, np.cross(x, y)], axis=2)
    f = replace(f, quat_hand_xyzw=torch.as_tensor(matrix_to_quat_xyzw_np(R)))
    out = normalize_to_robot(f, arm_of(), NormalizeConfig(workspace=WorkspaceMap((20, -75, 35))))
    fore = (out.p_hand_m - out.p_elbow_m).numpy()
    x_after = quat_xyzw_to_matrix_np(out.quat_hand_xyzw.numpy())[:, :, 0]
    np.testing.assert_allclose(x_after, fore / np.linalg.norm(fore, axis=1, keepdims=True), atol=1e-12)


def test_scale_has_no_meaning_in_direction_mode():
    with pytest.raises(ValueError, match="scale 2 has no meaning in direction mode"):
        NormalizeConfig("direction", workspace=WorkspaceMap(scale=2.0))
    # a robot whose own default scales: refused when it is applied in direction mode
    with pytest.raises(ValueError, match="direction mode"):
        normalize_to_robot(human_arms(2), arm_of(WorkspaceMap(scale=0.8)))
    normalize_to_robot(human_arms(2), arm_of(WorkspaceMap(scale=0.8)), NormalizeConfig("uniform"))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rpy_deg": (0, 90)}, "rpy_deg must be 3 finite numbers"),
        ({"rpy_deg": "0,0,0"}, "rpy_deg must be 3 finite numbers"),
        ({"rpy_deg": (0, math.nan, 0)}, "rpy_deg"),
        ({"offset_m": (0, 0, math.inf)}, "offset_m must be 3 finite numbers in metres"),
        ({"offset_m": (0, True, 0)}, "offset_m"),
        ({"scale": 0.0}, "scale must be a finite number > 0"),
        ({"scale": -1.0}, "scale"),
        ({"scale": math.nan}, "scale"),
    ],
)
def test_bad_maps_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WorkspaceMap(**kwargs)


# ------------------------------------------------------------------------------ robots
def test_yaml_workspace_is_loaded_carried_by_the_model_and_overridden(tmp_path):
    base = load_config("rx200")
    head = f"urdf: {base.urdf_path()}\nee_link: {base.ee_link}\n"
    path = tmp_path / "arm.yaml"
    path.write_text(head + "workspace: {rpy_deg: [5, -40, 10], offset_m: [0.01, 0, 0.02]}\n")
    model, cfg = load_robot(path)
    assert cfg.workspace == WorkspaceMap((5, -40, 10), (0.01, 0, 0.02), 1.0)
    assert model.proportions().workspace == cfg.workspace
    assert model.to(torch.float32).proportions().workspace == cfg.workspace  # dtype copies keep it
    model2, _ = load_robot(path, workspace=IDENTITY)
    assert model2.proportions().workspace.is_identity
    # a robot from a bare URDF, or a YAML without the section: the identity
    bare, _ = load_robot(urdf=base.urdf_path(), ee_link=base.ee_link)
    assert bare.proportions().workspace.is_identity
    path.write_text(head)
    assert load_config(path).workspace.is_identity


@pytest.mark.parametrize(
    "section, match",
    [
        ("workspace: {rpy_deg: [0, -75]}", r"workspace.rpy_deg: expected"),
        ("workspace: {rpy_deg: [0, up, 0]}", r"workspace.rpy_deg\[1\]"),
        ("workspace: {scale: 0}", "scale must be a finite number > 0"),
        ("workspace: {pitch: -75}", r"unknown key\(s\) \['pitch'\]"),
        ("workspace: -75", "expected a mapping"),
    ],
)
def test_bad_yaml_workspace_is_a_clear_error(tmp_path, section, match):
    base = load_config("rx200")
    path = tmp_path / "arm.yaml"
    path.write_text(f"urdf: {base.urdf_path()}\nee_link: {base.ee_link}\n{section}\n")
    with pytest.raises(ConfigError, match=match):
        load_config(path)


def test_every_builtin_declares_its_map():
    for name in ("rx200", "panda", "ur5", "so101"):
        assert isinstance(load_config(name).workspace, WorkspaceMap)
    assert load_config("panda").workspace == RAISED
    for name in ("rx200", "ur5", "so101"):  # where the raised arm costs EE error (docs/robots.md)
        assert load_config(name).workspace.is_identity


@pytest.mark.parametrize("name", DESK_ARMS)
def test_the_raised_map_puts_a_comfortable_and_a_relaxed_arm_above_the_table(name):
    from ocra_torch.bench.workspace_figure import POSES, RAISED_RPY_DEG, measure_pose

    assert WorkspaceMap(RAISED_RPY_DEG) == RAISED
    model, cfg = load_robot(name)
    shoulder = model.joint_names[1]
    for pose_name, pose in POSES.items():
        before = measure_pose(model, cfg.loss, pose, IDENTITY, starts=32)
        after = measure_pose(model, cfg.loss, pose, RAISED, starts=32)
        # the targets above the robot's base plane (a desk arm: the table)
        assert after["elbow_z_m"] > 0.03 and after["hand_z_m"] > 0.03, (pose_name, after)
        # the robot reaches them, its shoulder joint well inside its limits for the comfortable arm,
        # off them for the relaxed one (which reaches forward 15 deg below horizontal)
        assert after["ee_mm"] < 20.0, (pose_name, after["ee_mm"])
        least = math.radians(15 if pose_name == "comfortable" else 5)
        assert after["margins_rad"][1] > least, (pose_name, shoulder, after["margins_rad"])
        if pose_name == "relaxed":  # the finding: with the identity the hanging hand is under the table
            assert before["hand_z_m"] < 0 and before["margins_rad"][1] < 1e-3, before


def test_on_the_shared_clips_the_raised_map_takes_the_shoulder_off_its_limit():
    """bench/workspace_figure.py on every sixth frame of the shared clips: on the desk arms the
    raised arm lowers the share of frames at a joint limit and at the shoulder limit. The median
    per-frame best loss is lower too on the panda (its default map), higher on the five-joint arms
    (why theirs stays the identity: docs/robots.md)."""
    from ocra_torch.bench.workloads import default_motion_dir
    from ocra_torch.bench.workspace_figure import clip_frames, measure_clips

    human = clip_frames(default_motion_dir(), step=6)
    if human is None:
        pytest.skip(f"no BVH clips in {default_motion_dir()} (the shared test data)")
    for name in DESK_ARMS:
        model, cfg = load_robot(name)
        before = measure_clips(model, cfg.loss, human, IDENTITY, starts=16)
        after = measure_clips(model, cfg.loss, human, RAISED, starts=16)
        assert after["frames"] == before["frames"] > 150
        assert after["shoulder_limit"] < before["shoulder_limit"] - 0.25, (name, before, after)
        assert after["at_limit"] < before["at_limit"] - 0.1, (name, before, after)
        if name == "panda":
            assert after["loss"][0] < before["loss"][0], (name, before, after)
        else:
            assert after["loss"][0] > before["loss"][0], (name, before, after)
        assert after["below_base"] < before["below_base"] - 0.2, (name, before, after)


# ------------------------------------------------------------------------------ the CLI
def test_cli_workspace_flags():
    from ocra_torch.app import cli
    from ocra_torch.offline.retarget import RetargetConfig

    parse = cli.build_parser().parse_args
    assert cli._workspace(parse(["retarget", "x.bvh", "--out", "o"])) == (False, None)
    assert cli._workspace(parse(["retarget", "x.bvh", "--out", "o", "--workspace", "default"])) == (True, None)
    assert cli._workspace(parse(["live", "--workspace", "identity"])) == (True, IDENTITY)
    given, ws = cli._workspace(parse(["retarget", "x.bvh", "--out", "o", "--workspace-rpy", "0,-45.5,10",
                                      "--workspace-offset=0,0,-0.05", "--workspace-scale", "0.8"]))  # fmt: skip
    assert given and ws == WorkspaceMap((0, -45.5, 10), (0, 0, -0.05), 0.8)
    assert cli._workspace(parse(["demo", "--workspace-rpy=0,-30,0"]))[1] == WorkspaceMap((0, -30, 0))
    with pytest.raises(ValueError, match="exclude each other"):
        cli._workspace(parse(["live", "--workspace", "identity", "--workspace-rpy", "0,1,0"]))
    # scale is refused at once where normalisation is direction
    with pytest.raises(ValueError, match="direction mode"):
        RetargetConfig(normalize=NormalizeConfig(workspace=ws))
    with pytest.raises(ValueError, match="--workspace-scale 0.8"):
        cli._load(parse(["live", "--workspace-scale", "0.8"]))
    # live and demo: the map travels with the model
    args = parse(["live", "--robot", "panda", "--workspace", "identity"])
    args.device = "cpu"  # as cmd_live sets it
    model, _ = cli._load(args)
    assert model.proportions().workspace.is_identity
    model, cfg = cli._load(parse(["demo", "--robot", "panda"]))
    assert model.proportions().workspace == cfg.workspace and not cfg.workspace.is_identity


@pytest.mark.parametrize("bad", [["--workspace-rpy", "0,-45"], ["--workspace-rpy", "a,b,c"], ["--workspace-rpy", "0,nan,0"],
                                 ["--workspace-offset", "1,2,3,4"], ["--workspace-scale", "0"], ["--workspace", "none"]])  # fmt: skip
def test_cli_bad_workspace_flags_are_usage_errors(bad, capsys):
    from ocra_torch.app import cli

    with pytest.raises(SystemExit) as exc:
        cli.build_parser().parse_args(["retarget", "x.bvh", "--out", "o", *bad])
    assert exc.value.code == 2
    assert bad[0] in capsys.readouterr().err


def test_cli_retarget_passes_the_map_to_the_normalisation(monkeypatch, tmp_path):
    from ocra_torch.app import cli
    from ocra_torch.offline import runner

    seen = {}
    monkeypatch.setattr(runner, "run_batch", lambda inputs, out, cfg, show_progress: seen.setdefault("cfg", cfg) and [])
    assert cli.main(["retarget", "x.bvh", "--out", str(tmp_path), "--workspace-rpy", "0,-60,0", "--quiet"]) == 0
    assert seen["cfg"].retarget.normalize.workspace == WorkspaceMap((0, -60, 0))
    seen.clear()
    assert cli.main(["retarget", "x.bvh", "--out", str(tmp_path), "--quiet"]) == 0
    assert seen["cfg"].retarget.normalize.workspace is None  # the robot's default
