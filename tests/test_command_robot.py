"""The robot the orientation command is solved on (``export`` / ``verify --command-robot``):
the nominal robot (the default), the identified physics a ``fit --physics`` model carries, or a
robot config TOML's."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import cablecal
from cablecal.cli import app
from cablecal.deploy.posecmd import (
    command_physics,
    nominal_robot,
    orientation_commands,
    physics_posed_reach,
)
from cablecal.errors import InputError
from cablecal.models.orientation import compose_rotvecs
from cablecal.models.orientprior import OrientationPrior
from cablecal.models.physics import Physics
from cablecal.models.prior import PhysicsPrior
from cablecal.sim.config import load_robot
from cablecal.sim.platform_reach import platform_oracle_reach


def _model(physics=None, *, on_orientation=True):
    """A stand-in for a loaded model: its position prior and its orientation prior."""
    prior = None if physics is None else PhysicsPrior.identified(physics)
    rot = types.SimpleNamespace(prior=OrientationPrior(prior) if prior and on_orientation else None)
    return types.SimpleNamespace(prior=prior, rotation=rot)


@pytest.mark.fast
def test_the_nominal_needs_no_model_and_the_model_gives_its_identified_physics():
    cogiro = load_robot("cogiro")
    assert command_physics(None, cogiro, "nominal") is None
    physics = Physics.of_config(cogiro)
    assert command_physics(_model(physics), cogiro, "model") is physics
    # a model whose orientation has no prior: the position prior's physics
    assert command_physics(_model(physics, on_orientation=False), cogiro, "model") is physics
    at_payload = types.SimpleNamespace(comp=_model(physics), payload_kg=20.0)
    assert command_physics(at_payload, cogiro, "model") is physics


@pytest.mark.fast
def test_a_robot_config_gives_its_physics(tmp_path):
    cogiro = load_robot("cogiro")
    path = tmp_path / "true.toml"  # a config without an identify sidecar: nominal + [errors]
    path.write_text((Path(cablecal.__file__).parent / "robots" / "cogiro.toml").read_text())
    physics = command_physics(None, cogiro, str(path))
    expect = Physics.of_config(cogiro).deviations
    assert set(physics.deviations) == set(expect)
    for k, v in expect.items():
        np.testing.assert_array_equal(physics.deviations[k], v)
    with pytest.raises(InputError, match="8 cables") as info:
        p4 = tmp_path / "p4.toml"
        p4.write_text((Path(cablecal.__file__).parent / "robots" / "platform4.toml").read_text())
        command_physics(None, cogiro, str(p4))
    assert info.value.param == "command_robot"


@pytest.mark.fast
@pytest.mark.parametrize(
    ("robot", "model", "words"),
    [
        ("cogiro", "none", "needs the model directory"),
        ("cogiro", "plain", "no identified physics"),
        ("cogiro", "platform4", "8 cables"),
        ("platform4", "platform4", "does not command its orientation"),
        ("default", "plain", "does not command its orientation"),
    ],
)
def test_the_model_robot_is_refused_where_there_is_none(robot, model, words):
    comp = {
        "none": None,
        "plain": _model(),
        "platform4": _model(Physics.of_config(load_robot("platform4"))),
    }[model]
    with pytest.raises(InputError, match=words) as info:
        command_physics(comp, load_robot(robot), "model")
    assert info.value.param == ("model" if model == "none" else "command_robot")


@pytest.mark.fast
@pytest.mark.parametrize("command", ["export", "verify"])
def test_an_unknown_command_robot_is_refused_by_its_flag(tmp_path, command):
    where = [str(tmp_path / "m")] if command == "export" else [str(tmp_path / "t.csv")]
    out = ["--out", str(tmp_path / "t.csv")] if command == "export" else []
    res = CliRunner().invoke(app, [command, *where, *out, "--command-robot", "true"])
    assert res.exit_code != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--command-robot" in lines[0] and "nominal, model or" in lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # 62 s at load 4-6 (the float64 oracle and the physics, posed, compiled)
def test_the_command_on_the_true_physics_lands_where_the_nominal_solve_does_not():
    """float64: the solve on the nominal robot's physics is the nominal solve; on the true
    robot's physics (the config's planted [errors]) the exact error is cancelled."""
    robot = load_robot("cogiro")
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    cmd = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), size=(8, 3))
    kg, kw = 20.0, {"randomize_worlds": False}
    w_cmd = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad, np.float64), cmd.shape)
    # the physics' forward map agrees with the oracle on the true robot (float32 lengths there)
    posed = compose_rotvecs(rng.normal(0.0, 0.005, cmd.shape), w_cmd)
    tool, rot = physics_posed_reach(Physics.of_config(robot), cmd, kg, posed)
    tool_o, rot_o = platform_oracle_reach(robot, cmd, kg, rotvec_rad=posed, **kw)
    assert np.abs(tool - tool_o).max() < 1e-5 and np.abs(rot - rot_o).max() < 1e-5
    _, rest = platform_oracle_reach(robot, cmd, kg, **kw)
    w = compose_rotvecs(rest, -w_cmd)  # the true robot's own orientation error, exactly
    c_nom, dp_nom = orientation_commands(robot, cmd, w, kg)
    nominal = Physics.of_config(nominal_robot(robot))
    c_same, dp_same = orientation_commands(robot, cmd, w, kg, physics=nominal)
    assert np.abs(c_same - c_nom).max() < 1e-5 and np.abs(dp_same - dp_nom).max() < 1e-5

    def reached_error_rad(c, dp):
        _, r = platform_oracle_reach(
            robot, cmd - dp, kg, rotvec_rad=compose_rotvecs(-c, w_cmd), **kw
        )
        return np.linalg.norm(compose_rotvecs(r, -w_cmd), axis=1).mean()

    c_true, dp_true = orientation_commands(robot, cmd, w, kg, physics=Physics.of_config(robot))
    left_nominal, left_true = reached_error_rad(c_nom, dp_nom), reached_error_rad(c_true, dp_true)
    assert left_nominal > 5e-6  # the nominal robot turns differently (0.3 % of ~6 mrad)
    assert left_true < 0.2 * left_nominal
