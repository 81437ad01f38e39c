"""BVH units: detected from the arm's segment lengths, or a clear error; --units; a warning
when the read arm is not a human's."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from ocra_torch.offline.bvh import BvhError, detect_units, read_bvh
from ocra_torch.offline.inputs import InputConfig, load_clip

JOINTS = {"right_shoulder": "RShoulder", "right_elbow": "RElbow", "right_wrist": "RWrist",
          "left_shoulder": "LShoulder", "left_elbow": "LElbow", "left_wrist": "LWrist"}  # fmt: skip


def arm_bvh(tmp_path: Path, per_metre: float, name: str = "arm.bvh") -> Path:
    """A T-posed two-arm skeleton, upper arm 0.30 m, forearm 0.25 m, written in a unit of which
    a metre is ``per_metre`` (100: cm)."""

    def arm(side: str, sign: int) -> str:
        u, f, w = (f"{sign * v * per_metre:.6g}" for v in (0.30, 0.25, 0.08))
        return f"""  JOINT {side}Shoulder
  {{
    OFFSET {sign * 0.18 * per_metre:.6g} {1.4 * per_metre:.6g} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT {side}Elbow
    {{
      OFFSET {u} 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT {side}Wrist
      {{
        OFFSET {f} 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {{
          OFFSET {w} 0 0
        }}
      }}
    }}
  }}
"""

    text = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    text += arm("R", -1) + arm("L", 1) + "}\nMOTION\nFrames: 3\nFrame Time: 0.033333\n"
    text += "\n".join(" ".join(["0"] * 24) for _ in range(3)) + "\n"
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("per_metre, unit", [(1.0, "m"), (100.0, "cm"), (1000.0, "mm"), (1 / 0.0254, "inch")])
def test_units_are_detected_from_the_arm(tmp_path, per_metre, unit):
    m = read_bvh(arm_bvh(tmp_path, per_metre))
    assert detect_units(m, "right", JOINTS)[0] == unit
    clip = load_clip(arm_bvh(tmp_path, per_metre, "b.bvh"), InputConfig(), joint_map=JOINTS)
    assert any(f"units: {unit}" in n for n in clip.notes)
    upper = float((clip.frames.p_elbow_m - clip.frames.p_shoulder_m).norm(dim=-1)[0])
    assert upper == pytest.approx(0.30, rel=1e-4)


def test_a_file_whose_units_no_name_fits_is_an_error_that_names_the_lengths(tmp_path):
    """CMU's ASF-derived BVH files use 1/0.45 inch: a 0.30 m upper arm is 5.3 units, a human arm in
    none of m, cm, mm, inch. Auto fails loudly; the metres-per-unit number works."""
    p = arm_bvh(tmp_path, 0.45 / 0.0254)
    with pytest.raises(BvhError, match=r"cannot tell the file's units: the right upper arm is 5\.31.*--units"):
        load_clip(p, InputConfig(), joint_map=JOINTS)
    clip = load_clip(p, InputConfig(units=str(0.0254 / 0.45)), joint_map=JOINTS)
    upper = float((clip.frames.p_elbow_m - clip.frames.p_shoulder_m).norm(dim=-1)[0])
    assert upper == pytest.approx(0.30, rel=1e-4)


def test_wrong_explicit_units_warn_of_an_implausible_arm(tmp_path, caplog):
    p = arm_bvh(tmp_path, 100.0)  # centimetres read as inches: a 0.76 m upper arm
    with caplog.at_level(logging.WARNING, logger="ocra_torch.offline.inputs"):
        clip = load_clip(p, InputConfig(units="inch"), joint_map=JOINTS)
    assert any("implausible human arm" in n and "--units" in n for n in clip.notes)
    assert any("implausible human arm" in r.getMessage() for r in caplog.records)
    ok = load_clip(p, InputConfig(units="cm"), joint_map=JOINTS)
    assert not any("implausible" in n for n in ok.notes)


def test_the_shared_clips_are_centimetres(shared_dir):
    paths = sorted((shared_dir / "motion").glob("*.bvh"))
    if not paths:
        pytest.skip(f"no BVH clips in {shared_dir / 'motion'}")
    for p in paths:
        assert detect_units(read_bvh(p))[0] == "cm", p


def test_the_cli_takes_units(capsys):
    from ocra_torch.app import cli

    assert cli.build_parser().parse_args(["retarget", "a.bvh", "--out", "o", "--units", "0.0564"]).units == "0.0564"
    for bad in ("furlong", "-1", "0", "nan"):
        with pytest.raises(SystemExit):
            cli.build_parser().parse_args(["retarget", "a.bvh", "--out", "o", "--units", bad])
    assert "--units" in capsys.readouterr().err
