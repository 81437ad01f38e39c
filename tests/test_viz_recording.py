"""Rerun recordings: what write_rrd / LiveLogger log is what read_rrd reads back, and it is right.

The robot check composes the recorded joint transforms (per-frame path joints, static URDF
origins for fixed ones) root -> EE and compares with RobotModel FK; the human chain,
scalars and EE marker are compared value by value.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("rerun")

from ocra_torch.targets.human import HumanFrames  # noqa: E402
from ocra_torch.robots import load_robot  # noqa: E402
from ocra_torch.model.urdf import ACTUATED_TYPES, parse_urdf  # noqa: E402
from ocra_torch.viz import LiveLogger, VizConfig, read_rrd, write_rrd  # noqa: E402
from ocra_torch.viz import frames as vf  # noqa: E402
from ocra_torch.viz import layout  # noqa: E402
from ocra_torch.viz import recording as vrec  # noqa: E402
from ocra_torch.viz.robot_assets import resolve_mesh_uris  # noqa: E402

T = 50
NAN_Q_FRAMES = (7, 8, 30)
BAD_HUMAN_FRAME = 20
NAN_LOSS_FRAME = 12
ROBOTS = ("rx200", "panda")


@pytest.fixture(scope="module", params=ROBOTS)
def model(request):
    return load_robot(request.param)[0]


def _q_motion(model, T=T, phase=0.0):
    """Smooth in-limit joint motion (T, dof) with NaN rows at NAN_Q_FRAMES."""
    t = np.arange(T) / 30.0
    lo = np.where(np.isfinite(model.lower_np), model.lower_np, -np.pi)
    hi = np.where(np.isfinite(model.upper_np), model.upper_np, np.pi)
    mid, amp = (lo + hi) / 2, 0.4 * (hi - lo) / 2
    q = mid + amp * np.sin(2 * np.pi * 0.3 * t[:, None] * (1 + np.arange(model.dof)[None] / 3) + phase)
    q[[k for k in NAN_Q_FRAMES if k < T]] = np.nan
    return t, q


def _fk_ee(model, q):
    out = np.full((len(q), 3), np.nan)
    ok = np.isfinite(q).all(1)
    with torch.no_grad():
        out[ok] = model.fk(torch.as_tensor(q[ok])).p_root_ee.numpy()
    return out


def _human(model, q, bad_frame=BAD_HUMAN_FRAME):
    """A human chain on the robot's own chain points (as a normalised target would be), rotating hand."""
    qf = np.where(np.isfinite(q), q, 0.0)
    with torch.no_grad():
        p = model.fk(torch.as_tensor(qf)).p_root_chain.numpy()
    n = len(q)
    angle = np.linspace(0, 2.0, n)
    axis = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    quat = np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], 1)
    shoulder, elbow, hand = p[:, 0].copy(), p[:, 1].copy(), p[:, -1].copy()
    if bad_frame < n:
        hand[bad_frame] = np.nan
    return HumanFrames.from_arrays(shoulder, elbow, hand, quat)


def _terms(n=T):
    t = np.linspace(0, 1, n)
    terms = {
        "loss": 0.3 * t,  # crosses both colour thresholds
        "eps_s": 0.2 + 0.1 * np.sin(5 * t),
        "eps_o": 0.1 * t,
        "eps_ee": 0.05 * np.cos(3 * t),
        "ee_error_m": 0.01 + 0.02 * t,
    }
    terms["loss"][NAN_LOSS_FRAME] = np.nan
    return terms


def composed_ee(model, contents, instance):
    """Compose the recorded transforms root -> EE per frame: (T, 3), NaN where a joint has no transform."""
    tracks = contents.joint_tracks[instance]
    prefix = layout.frame_prefix(instance)
    T_root = np.tile(np.eye(4), (len(contents.frame), 1, 1))
    for j in model.path.joints:
        if j.type in ACTUATED_TYPES:
            track = tracks[j.name]
            assert (track.parent_frame, track.child_frame) == (prefix + j.parent, prefix + j.child)
            M = track.matrices()
        else:
            st = contents.static_transforms[prefix + j.child]
            assert st.parent_frame == prefix + j.parent
            M = np.broadcast_to(st.matrix(), T_root.shape)
        T_root = T_root @ M
    return T_root[:, :3, 3]


@pytest.fixture(scope="module")
def written(model, tmp_path_factory):
    t, q = _q_motion(model)
    _, q_act = _q_motion(model, phase=0.3)
    human, terms = _human(model, q), _terms()
    extra = {"gripper_open": (np.arange(T) % 2).astype(float)}
    path = write_rrd(tmp_path_factory.mktemp("rrd") / "clip.rrd", model, t, q, human=human, terms=terms, q_actual_rad=q_act, extra_scalars=extra)
    return dict(path=path, t=t, q=q, q_act=q_act, human=human, terms=terms, extra=extra, contents=read_rrd(path))


def test_frames_and_times(written):
    c = written["contents"]
    np.testing.assert_array_equal(c.frame, np.arange(T))
    np.testing.assert_allclose(c.t_s, written["t"], atol=1e-9, rtol=0)


def test_human_chain_points_per_frame(written):
    c, h = written["contents"], written["human"]
    expected = torch.stack([h.p_shoulder_m, h.p_elbow_m, h.p_hand_m], 1).numpy()
    good = np.arange(T) != BAD_HUMAN_FRAME
    np.testing.assert_allclose(c.human_points_m[good], expected[good], atol=1e-6, rtol=0)
    assert np.isnan(c.human_points_m[BAD_HUMAN_FRAME]).all(), "an invalid human frame must be cleared, not logged"
    assert layout.HUMAN_CHAIN in {e.strip("/") for e in c.components}
    assert "Arrows3D:vectors" in c.components["/" + layout.HUMAN_HAND_AXES]


@pytest.mark.parametrize("instance,key", [("commanded", "q"), ("actual", "q_act")])
def test_joint_transforms_reproduce_fk(model, written, instance, key):
    c, q = written["contents"], written[key]
    p_rec = composed_ee(model, c, instance)
    p_fk = _fk_ee(model, q)
    ok = np.isfinite(q).all(1)
    assert np.isfinite(p_rec[ok]).all()
    err = np.linalg.norm(p_rec[ok] - p_fk[ok], axis=1)
    assert err.max() < 1e-6, f"composed transforms differ from FK by {err.max():.3g} m"
    # NaN frames: no transform logged for any path joint (nothing NaN in the file)
    for track in c.joint_tracks[instance].values():
        assert np.isnan(track.translation_m[list(NAN_Q_FRAMES)]).all()
        assert np.isfinite(track.translation_m[ok]).all()
    # the EE marker sits at the FK EE and is cleared on NaN frames
    np.testing.assert_allclose(c.ee_positions_m[instance][ok], p_fk[ok], atol=1e-6, rtol=0)
    assert np.isnan(c.ee_positions_m[instance][~ok]).all()


def test_every_path_joint_is_animated(model, written):
    moving = {j.name for j in model.path.joints if j.type in ACTUATED_TYPES}
    assert set(written["contents"].joint_tracks["commanded"]) == moving


def test_scalars_equal_input(written):
    c = written["contents"]
    expected = {**written["terms"], **written["extra"]}
    assert set(c.scalars) == set(expected)
    for key, values in expected.items():
        finite = np.isfinite(values)
        np.testing.assert_array_equal(c.scalars[key][finite], values[finite], err_msg=key)
        assert np.isnan(c.scalars[key][~finite]).all(), f"{key}: a NaN input must not be logged"


def test_ee_colour_follows_loss(written):
    cfg = VizConfig()
    c, loss = written["contents"], written["terms"]["loss"]
    colors = c.ee_colors["commanded"]
    ok = np.isfinite(written["q"]).all(1)
    for k in np.flatnonzero(ok):
        if not np.isfinite(loss[k]):
            want = cfg.no_loss
        elif loss[k] < cfg.loss_good_below:
            want = cfg.good
        elif loss[k] < cfg.loss_ok_below:
            want = cfg.ok
        else:
            want = cfg.bad
        assert tuple(colors[k]) == want, f"frame {k}, loss {loss[k]}"
    assert {tuple(x) for x in colors[ok]} >= {cfg.good, cfg.ok, cfg.bad, cfg.no_loss}


def _visuals(model):
    robot = parse_urdf(open(model.urdf_source).read())
    return {link.name: [type(v.geometry).__name__.lower() for v in link.visuals] for link in robot.links}, robot


GEOMETRY_COMPONENT = {"mesh": "Asset3D:blob", "box": "Boxes3D:half_sizes", "cylinder": "Cylinders3D:radii", "sphere": "Ellipsoids3D:half_sizes"}


def test_urdf_meshes_and_static_transforms_in_recording(model, written):
    c = written["contents"]
    visuals, robot = _visuals(model)
    for instance in ("commanded", "actual"):
        prefix = f"/{layout.robot_root(instance)}/"
        geometry = {e: comps for e, comps in c.components.items() if e.startswith(prefix) and "/visual_geometries/" in e}
        want = [kind for kinds in visuals.values() for kind in kinds]
        assert len(geometry) == len(want) > 0
        have = sorted(next(k for k, comp in GEOMETRY_COMPONENT.items() if comp in comps) for comps in geometry.values() if any(comp in comps for comp in GEOMETRY_COMPONENT.values()))
        assert have == sorted(want), "every URDF <visual> must be loaded (meshes resolved)"
        for j in robot.joints:  # the loader's static transform of every URDF joint
            assert layout.frame_prefix(instance) + j.child in c.static_transforms
        root = c.static_transforms[layout.frame_prefix(instance) + robot.get_root()]
        assert root.parent_frame == "tf#/"
    tinted = [comps for e, comps in c.components.items() if e.startswith(f"/{layout.robot_root('actual')}/") and "/visual_geometries/" in e]
    assert all({"Asset3D:albedo_factor", "Boxes3D:colors", "Cylinders3D:colors", "Ellipsoids3D:colors"} & comps for comps in tinted)


def test_package_uris_resolve_to_files():
    model = load_robot("panda")[0]
    text = open(model.urdf_source).read()
    assert "package://example-robot-data/" in text
    out, unresolved = resolve_mesh_uris(text, __import__("pathlib").Path(model.urdf_source).parent)
    assert unresolved == [] and "package://" not in out
    _, missing = resolve_mesh_uris('<robot><link name="a"><visual><geometry><mesh filename="package://nope/x.stl"/></geometry></visual></link></robot>', __import__("pathlib").Path("/"))
    assert missing == ["package://nope/x.stl"]


def test_live_logger_save_mode(tmp_path):
    model = load_robot("rx200")[0]
    t, q = _q_motion(model, T=20)
    _, q_act = _q_motion(model, T=20, phase=0.5)
    human = _human(model, q, bad_frame=5)
    path = tmp_path / "live.rrd"
    with LiveLogger(model, "save", path) as live:
        for k in range(20):
            live.log_frame(t[k], human=human[k], q_cmd_rad=q[k], q_actual_rad=q_act[k],
                           terms={"loss": 0.01 * k, "eps_s": 0.1}, solve_time_s=0.002, gripper_open=k % 2 == 0)  # fmt: skip
        assert not path.exists(), "the file appears only when the stream is closed"
    assert path.is_file()
    c = read_rrd(path)
    np.testing.assert_array_equal(c.frame, np.arange(20))
    np.testing.assert_allclose(c.t_s, t, atol=1e-9, rtol=0)
    for instance, qq in (("commanded", q), ("actual", q_act)):
        ok = np.isfinite(qq).all(1)
        err = np.linalg.norm(composed_ee(model, c, instance)[ok] - _fk_ee(model, qq)[ok], axis=1)
        assert err.max() < 1e-6
        assert np.isnan(c.ee_positions_m[instance][~ok]).all()
    np.testing.assert_allclose(c.scalars["solve_time_ms"], 2.0)
    np.testing.assert_array_equal(c.scalars["gripper_open"], (np.arange(20) % 2 == 0).astype(float))
    good = np.arange(20) != 5
    assert np.isnan(c.human_points_m[5]).all()
    p = torch.stack([human.p_shoulder_m, human.p_elbow_m, human.p_hand_m], 1).numpy()
    np.testing.assert_allclose(c.human_points_m[good], p[good], atol=1e-6, rtol=0)
    assert not list(tmp_path.glob(".*.tmp"))


def test_write_failure_leaves_no_file(tmp_path, monkeypatch):
    model = load_robot("rx200")[0]
    t, q = _q_motion(model, T=10)
    calls = []
    original = vrec.emit_columns

    def failing_emit(rec, series, t_s):
        calls.append(1)
        original(rec, series[:2], t_s)  # part of the data is written, then it fails
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setattr(vrec, "emit_columns", failing_emit)
    dest = tmp_path / "out.rrd"
    with pytest.raises(RuntimeError, match="disk full"):
        write_rrd(dest, model, t, q)
    assert calls and not dest.exists()
    assert list(tmp_path.iterdir()) == [], "no temporary file may be left behind"
    # an existing recording is kept whole when a rewrite fails
    monkeypatch.setattr(vrec, "emit_columns", original)
    write_rrd(dest, model, t, q)
    before = dest.read_bytes()
    monkeypatch.setattr(vrec, "emit_columns", failing_emit)
    with pytest.raises(RuntimeError):
        write_rrd(dest, model, t, q)
    assert dest.read_bytes() == before and sorted(tmp_path.iterdir()) == [dest]


def test_wrong_q_width_names_the_joints(tmp_path):
    model = load_robot("rx200")[0]
    with pytest.raises(ValueError, match="waist.*shoulder.*elbow"):
        write_rrd(tmp_path / "x.rrd", model, np.arange(3.0), np.zeros((3, model.dof + 1)))
    with pytest.raises(ValueError, match="batch shape"):
        t, q = _q_motion(model, T=5)
        write_rrd(tmp_path / "x.rrd", model, t, q, human=_human(model, _q_motion(model, T=6)[1]))
    assert not list(tmp_path.iterdir())


def test_ee_colors_thresholds_are_parameters():
    cfg = VizConfig(loss_good_below=0.1, loss_ok_below=0.2)
    colors = vf.ee_colors(np.array([0.05, 0.1, 0.19, 0.2, np.nan]), cfg)
    assert [tuple(c) for c in colors] == [cfg.good, cfg.ok, cfg.ok, cfg.bad, cfg.no_loss]
    with pytest.raises(ValueError, match="loss_good_below"):
        VizConfig(loss_good_below=0.3, loss_ok_below=0.2)


def test_live_logger_rejects_bad_input(tmp_path):
    model = load_robot("rx200")[0]
    with pytest.raises(ValueError, match="mode must be one of"):
        LiveLogger(model, "window")
    with pytest.raises(ValueError, match="needs path"):
        LiveLogger(model, "save")
    live = LiveLogger(model, "save", tmp_path / "x.rrd", instances=("commanded",))
    with pytest.raises(ValueError, match=r"q_cmd_rad must be \(frames, 5\).*waist"):
        live.log_frame(0.0, q_cmd_rad=np.zeros(6))
    with pytest.raises(ValueError, match="q_actual_rad was given"):
        live.log_frame(0.0, q_actual_rad=np.zeros(5))
    assert live.close() == tmp_path / "x.rrd"
    with pytest.raises(RuntimeError, match="after close"):
        live.log_frame(0.1, q_cmd_rad=np.zeros(5))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.rrd"]
