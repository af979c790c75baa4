"""Robot config loading and validation: every bad key named, built-in robots."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from cablecal.errors import ConfigError
from cablecal.sim.config import load_robot, robot_from_dict


def _cfg(default_config):
    return tomllib.loads(default_config.read_text())


@pytest.mark.fast
def test_default_config_loads(robot):
    assert robot.n_cables == 4
    assert robot.anchors_m.shape == (4, 3)
    np.testing.assert_allclose(robot.workspace_lo_m, [-3.5, -1.5, 0.0])
    np.testing.assert_allclose(robot.workspace_hi_m, [3.5, 1.5, 1.2])
    assert robot.payloads_kg == (5.0, 17.0, 33.0)
    assert len(robot.config_hash) == 64


@pytest.mark.fast
@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda c: c["cable"].pop("ea_n"), "missing key 'cable.ea_n'"),
        (lambda c: c["cable"].update(ea_n="stiff"), "'cable.ea_n' must be a finite number"),
        (lambda c: c["cable"].update(ea_n=-1.0), "'cable.ea_n' must be > 0"),
        (lambda c: c["payload"].update(masses_kg=[5.0, -3.0]), "'payload.masses_kg'"),
        (lambda c: c["cable"].update(eaa_n=1.0), "unknown key 'cable.eaa_n'"),
        (lambda c: c.update(cables={}), "unknown section 'cables'"),
        (lambda c: c["workspace"].update(lo_m=[0.0, 0.0, 2.0], hi_m=[1.0, 1.0, 1.0]), "empty"),
        (lambda c: c["workspace"].update(hi_m=[4.5, 1.5, 1.2]), "does not enclose"),
        (lambda c: c["workspace"].update(hi_m=[3.5, 1.5, 2.9]), "above the workspace"),
        (lambda c: c["frame"].update(anchors_m=[[0, 0, 3], [1, 0, 3]]), "at least 3"),
        (lambda c: c["frame"].update(anchors_m=[[0, 0], [1, 0], [2, 2]]), "[x, y, z] points"),
        (lambda c: c["errors"].update(winch_scale=[0.0, 0.0]), "'errors.winch_scale'"),
        (lambda c: c["controller"].update(pulley_model="yes"), "true or false"),
        (lambda c: c["sim"].update(max_steps=2.5), "whole number"),
    ],
)
def test_config_validation_names_the_key(default_config, mutate, message):
    cfg = _cfg(default_config)
    mutate(cfg)
    with pytest.raises(ConfigError) as exc:
        robot_from_dict(cfg, source="robot.toml")
    assert message in str(exc.value)
    assert str(exc.value).startswith("robot.toml")


@pytest.mark.fast
def test_load_robot_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_robot(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_robot(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[frame\nanchors = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot(bad)


@pytest.mark.fast
def test_builtin_default_robot_matches_configs_folder(default_config):
    from cablecal.sim.config import BUILTIN_DIR, builtin_robots

    assert "default" in builtin_robots()
    for shipped in BUILTIN_DIR.glob("*.toml"):
        assert shipped.read_text() == (default_config.parent / shipped.name).read_text()
    assert load_robot("default").config_hash == load_robot(default_config).config_hash


@pytest.mark.fast
def test_unknown_builtin_name_lists_the_builtins():
    with pytest.raises(ConfigError, match="built-in robots: .*default"):
        load_robot("no-such-robot")


@pytest.mark.fast
def test_anchor_inside_the_hull_of_the_others_still_encloses(default_config):
    """Four corner anchors plus one inside their hull: the corners decide (a real hull test;
    sorting anchors by angle assumed every anchor is a hull vertex and refused this)."""
    c = _cfg(default_config)
    anchors = [[-4.0, -2.0, 3.0], [4.0, -2.0, 3.0], [4.0, 2.0, 3.0], [-4.0, 2.0, 3.0]]
    c["frame"]["anchors_m"] = anchors + [[0.5, 0.2, 3.0]]
    c["workspace"].update(lo_m=[-3.5, -1.5, 0.0], hi_m=[3.5, 1.5, 1.2])
    for key in ("anchor_offset_m",):
        c["errors"][key] = [[0.0, 0.0, 0.0]] * 5
    for key in ("winch_scale", "winch_homing_m"):
        c["errors"][key] = [0.0] * 5
    robot = robot_from_dict(c)
    assert robot.n_cables == 5
    c["frame"]["anchors_m"] = [[-4.0, 0.0, 3.0], [0.0, 0.0, 3.0], [4.0, 0.0, 3.0]] + anchors[:0]
    for key in ("winch_scale", "winch_homing_m"):
        c["errors"][key] = [0.0] * 3
    c["errors"]["anchor_offset_m"] = [[0.0, 0.0, 0.0]] * 3
    with pytest.raises(ConfigError, match="does not enclose"):
        robot_from_dict(c)  # collinear anchors enclose no area


@pytest.mark.fast
def test_omitted_sections_take_the_dataclass_defaults(default_config):
    from cablecal.sim.robot import Randomization, SimSettings

    c = _cfg(default_config)
    for section in ("sim", "randomize"):
        c.pop(section)
    robot = robot_from_dict(c)
    assert robot.sim == SimSettings() and robot.randomization == Randomization()
