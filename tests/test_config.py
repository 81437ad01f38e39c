"""Tests for ocra_torch.config (dataclasses from dicts / YAML) and LossConfig validation."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

import pytest

from ocra_torch.config import ConfigError, from_dict, load_yaml, to_dict
from ocra_torch.loss.terms import LOSS_KINDS, LossConfig
from ocra_torch.robots import RobotConfig


@dataclass(frozen=True)
class Inner:
    a: int = 1
    b: tuple[str, ...] = ()


@dataclass(frozen=True)
class Outer:
    inner: Inner = Inner()
    maybe: Inner | None = None
    values: tuple[float, ...] = ()
    name: str = "x"


def valid_keys(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


# ------------------------------------------------------------------ from_dict


def test_from_dict_builds_nested_loss_config():
    cfg = from_dict(
        RobotConfig,
        {"urdf": "arm.urdf", "ee_link": "tip", "loss": {"alpha": 1.5, "kind": "reference"}, "fixed_joints": {"j": 0.1}},
    )
    assert isinstance(cfg, RobotConfig)
    assert isinstance(cfg.loss, LossConfig)
    assert cfg.loss.alpha == 1.5 and cfg.loss.kind == "reference"
    assert cfg.loss.beta == LossConfig().beta and cfg.loss.gamma == LossConfig().gamma  # untouched defaults
    assert cfg.urdf == "arm.urdf" and cfg.ee_link == "tip"
    assert dict(cfg.fixed_joints) == {"j": 0.1}
    assert cfg.root_link is None and cfg.chain_links is None


def test_from_dict_lists_become_tuples():
    cfg = from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "chain_links": ["l1", "l2", "b"]})
    assert cfg.chain_links == ("l1", "l2", "b")
    assert isinstance(cfg.chain_links, tuple)
    out = from_dict(Outer, {"values": [1.0, 2.5], "inner": {"b": ["p", "q"]}})
    assert out.values == (1.0, 2.5) and isinstance(out.values, tuple)
    assert out.inner == Inner(a=1, b=("p", "q")) and isinstance(out.inner.b, tuple)


def test_from_dict_optional_dataclass_field():
    out = from_dict(Outer, {"maybe": {"a": 7}})
    assert out.maybe == Inner(a=7)
    assert from_dict(Outer, {"maybe": None}).maybe is None
    assert from_dict(Outer, {}).maybe is None


def test_from_dict_rejects_unknown_key():
    with pytest.raises(ValueError) as info:
        from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "ee_lnik": "c"})
    msg = str(info.value)
    assert "ee_lnik" in msg and "RobotConfig" in msg
    for key in valid_keys(RobotConfig):
        assert repr(key) in msg


def test_from_dict_rejects_unknown_nested_key():
    with pytest.raises(ValueError) as info:
        from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "loss": {"alpah": 1.0}}, where="robots/my.yaml")
    msg = str(info.value)
    assert "robots/my.yaml.loss" in msg and "'alpah'" in msg
    for key in valid_keys(LossConfig):
        assert repr(key) in msg
    assert "'urdf'" not in msg  # the nested class's keys, not the outer's


def test_from_dict_where_names_source_and_non_mapping():
    with pytest.raises(ValueError, match=r"^file\.yaml: unknown key\(s\) \['zzz'\]"):
        from_dict(Outer, {"zzz": 1}, where="file.yaml")
    with pytest.raises(TypeError, match="expected a mapping, got list"):
        from_dict(Outer, [1, 2])
    with pytest.raises(TypeError, match=r"Outer\.inner: expected a mapping"):
        from_dict(Inner, [("a", 1)], where="Outer.inner")


def test_from_dict_none_and_instances():
    assert from_dict(LossConfig, None) == LossConfig()
    loss = LossConfig(alpha=3.0)
    assert from_dict(LossConfig, loss) is loss
    cfg = from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "loss": loss})
    assert cfg.loss is loss


def test_from_dict_invalid_nested_value_raises():
    with pytest.raises(ValueError, match="kind 'bogus'"):
        from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "loss": {"kind": "bogus"}})


def test_from_dict_null_nested_dataclass_gives_defaults_or_error():
    try:
        cfg = from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "loss": None})
    except (TypeError, ValueError):
        return
    assert isinstance(cfg.loss, LossConfig)


def test_from_dict_scalar_for_nested_dataclass_raises():
    with pytest.raises((TypeError, ValueError)):
        from_dict(RobotConfig, {"urdf": "a", "ee_link": "b", "loss": 5})


def test_to_dict_round_trip():
    cfg = RobotConfig(urdf="a.urdf", ee_link="tip", chain_links=("l1", "tip"), loss=LossConfig(alpha=2.0))
    d = to_dict(cfg)
    assert d["chain_links"] == ["l1", "tip"] and d["loss"]["alpha"] == 2.0
    assert from_dict(RobotConfig, d) == cfg


def test_to_dict_round_trip_with_chain_presets():
    cfg = RobotConfig(urdf="a.urdf", ee_link="tip", chain_presets={"short": ("l1", "tip")})
    assert from_dict(RobotConfig, to_dict(cfg)) == cfg


# ------------------------------------------------------------------ load_yaml


def test_load_yaml_reads_mapping(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("a: 1\nb: [x, y]\nc: {d: 2.5}\n")
    assert load_yaml(path) == {"a": 1, "b": ["x", "y"], "c": {"d": 2.5}}
    assert load_yaml(str(path)) == {"a": 1, "b": ["x", "y"], "c": {"d": 2.5}}
    empty = tmp_path / "empty.yaml"
    empty.write_text("# only a comment\n")
    assert load_yaml(empty) == {}


def test_load_yaml_invalid_yaml_names_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("a: [1, 2\nb: 3\n")
    with pytest.raises(ValueError) as info:
        load_yaml(path)
    assert str(path) in str(info.value) and "not valid YAML" in str(info.value)


@pytest.mark.parametrize("text", ["- 1\n- 2\n", "just a string\n", "42\n"])
def test_load_yaml_non_mapping_names_file(text, tmp_path):
    path = tmp_path / "notmap.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_yaml(path)
    assert str(path) in str(info.value) and "mapping" in str(info.value)


def test_load_yaml_missing_file_names_file(tmp_path):
    path = tmp_path / "nowhere.yaml"
    with pytest.raises(FileNotFoundError) as info:
        load_yaml(path)
    assert str(path) in str(info.value) and "not found" in str(info.value)


# ------------------------------------------------------------------ LossConfig validation


def test_loss_config_defaults_valid():
    loss = LossConfig()
    assert loss.kind in LOSS_KINDS
    for kind in LOSS_KINDS:
        assert LossConfig(kind=kind).kind == kind
    # Edges that are allowed.
    LossConfig(alpha=0.0, beta=0.0, gamma=0.0, softmin_power=1.0)


def test_loss_config_bad_kind():
    with pytest.raises(ValueError) as info:
        LossConfig(kind="exactly")
    msg = str(info.value)
    assert "'exactly'" in msg
    for kind in LOSS_KINDS:
        assert kind in msg


@pytest.mark.parametrize("weight", ["alpha", "beta", "gamma"])
@pytest.mark.parametrize("value", [-0.1, math.inf, math.nan])
def test_loss_config_bad_weight(weight, value):
    with pytest.raises(ValueError) as info:
        LossConfig(**{weight: value})
    assert weight in str(info.value)


@pytest.mark.parametrize("field, value", [("softmin_k_per_m", 0.0), ("softmin_k_per_m", -1.0), ("softmin_power", 0.5)])
def test_loss_config_bad_softmin(field, value):
    with pytest.raises(ValueError, match=field):
        LossConfig(**{field: value})


# ------------------------------------------------------------------ value types (issue 14)


@dataclass(frozen=True)
class Typed:
    n: int = 1
    x: float = 1.0
    flag: bool = False
    name: str = "a"
    mode: typing.Literal["fast", "slow"] = "fast"
    maybe_n: int | None = None
    pair: tuple[int, str] = (1, "a")
    many: tuple[float, ...] = ()
    table: typing.Mapping[str, float] = dataclasses.field(default_factory=dict)


@pytest.mark.parametrize(
    "key, value, expected",
    [
        ("n", "lots", "expected int, got str 'lots'"),
        ("n", True, "expected int, got bool True"),
        ("n", 1.5, "expected int, got float 1.5"),
        ("x", "fast", "expected float, got str 'fast'"),
        ("x", False, "expected float, got bool False"),
        ("flag", "yes", "expected bool, got str 'yes'"),
        ("flag", 1, "expected bool, got int 1"),
        ("name", 5, "expected str, got int 5"),
        ("mode", "medium", "expected one of 'fast', 'slow', got str 'medium'"),
        ("maybe_n", "x", "expected int or None, got str 'x'"),
        ("pair", [1, 2], r"\[1\]: expected str, got int 2"),
        ("pair", [1], "expected a list of 2 values"),
        ("many", 3.0, "expected a list of float, got float 3.0"),
        ("many", [1.0, "b"], r"\[1\]: expected float, got str 'b'"),
        ("table", {"j": "up"}, r"\.j: expected float, got str 'up'"),
        ("table", [1], "expected a mapping of str to float"),
    ],
)
def test_from_dict_checks_every_value_against_its_type(key, value, expected):
    with pytest.raises(ConfigError, match=rf"^cfg\.yaml\.{key}.*{expected}") as info:
        from_dict(Typed, {key: value}, where="cfg.yaml")
    assert isinstance(info.value, ValueError)  # the CLI reports ValueErrors as one line
    assert "\n" not in str(info.value)


def test_from_dict_accepts_values_of_the_right_type():
    t = from_dict(Typed, {"n": 3, "x": 2, "flag": True, "mode": "slow", "maybe_n": None, "pair": [2, "b"],
                          "many": [1, 2.5], "table": {"j": 0}})
    assert (t.n, t.x, t.flag, t.mode, t.maybe_n, t.pair, t.many, dict(t.table)) == (
        3, 2, True, "slow", None, (2, "b"), (1, 2.5), {"j": 0})
    # YAML 1.1 reads 1e-10 (no dot) as a string; for a float field it is the number it looks like.
    assert from_dict(Typed, {"x": "1e-10"}).x == 1e-10


def test_offline_config_yaml_value_errors_name_the_key(tmp_path):
    from ocra_torch.offline.runner import load_offline_config

    p = tmp_path / "cfg.yaml"
    p.write_text("retarget:\n  chunk_frames: lots\n")
    with pytest.raises(ConfigError, match=r"cfg\.yaml\.retarget\.chunk_frames: expected int, got str 'lots'"):
        load_offline_config(p)
    p.write_text("retarget:\n  chunk_frames: 0\n")
    with pytest.raises(ValueError, match=r"cfg\.yaml\.retarget: chunk_frames \(--chunk\) must be an integer >= 1, got 0"):
        load_offline_config(p)
    p.write_text("jobs: 0\n")
    with pytest.raises(ValueError, match=r"jobs \(--jobs\) must be an integer >= 1, got 0"):
        load_offline_config(p)
    p.write_text("retarget: {sweeps: -2}\n")
    with pytest.raises(ValueError, match=r"sweeps \(--sweeps\) must be an integer >= 0, got -2"):
        load_offline_config(p)
    p.write_text("retarget: {multistart: {num_starts: 0}}\n")
    with pytest.raises(ValueError, match=r"retarget\.multistart: num_starts"):
        load_offline_config(p)
    p.write_text("outputs: {rrd: maybe}\n")
    with pytest.raises(ConfigError, match=r"outputs\.rrd: expected bool or None, got str 'maybe'"):
        load_offline_config(p)


def test_every_shipped_robot_yaml_still_loads():
    from ocra_torch.robots import builtin_robots, load_config

    for name, path in builtin_robots().items():
        cfg = load_config(name)
        assert isinstance(cfg, RobotConfig) and cfg.ee_link, path
