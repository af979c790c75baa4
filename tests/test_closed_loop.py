"""verify's targets: ``--targets reached`` draws them where the robot rests for uniform
commands (the distribution of a simulated dataset's measured points, where evaluate scores
the model), so the closed loop and evaluate measure the same thing; ``box`` stays as it was."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from cablecal.cli import app
from cablecal.deploy.verify import reached_targets
from cablecal.sim.config import load_robot
from cablecal.sim.settle import reach


@pytest.mark.fast
def test_unknown_targets_mode_is_refused_by_its_flag(tmp_path):
    res = CliRunner().invoke(app, ["verify", str(tmp_path / "t.csv"), "--targets", "grid"])
    assert res.exit_code != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--targets" in lines[0] and "reached" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_reached_targets_are_rests_of_commands_inside_the_box():
    robot = load_robot("default")  # noise-free, one world: the program verify compiles
    lo, hi = np.array([-2.0, -1.0, 0.2]), np.array([2.0, 1.0, 1.0])
    rng = np.random.default_rng(5)
    pts, drawn = reached_targets(robot, lo, hi, 24, 17.0, rng=rng, seed=5)
    assert drawn == 30 and 0 < len(pts) <= 24
    assert np.all((pts >= lo) & (pts <= hi))
    commands = np.random.default_rng(5).uniform(lo, hi, size=(30, 3))  # the same draw
    rest = reach(robot, commands, 17.0, seed=5, noise=False, randomize_worlds=False).measured_m
    inside = np.all((rest >= lo) & (rest <= hi), axis=1)
    np.testing.assert_array_equal(pts, np.asarray(rest)[inside][:24])
    # the rests lie tens of mm from their commands: not the uniform draw itself
    assert np.mean(np.linalg.norm(commands - np.asarray(rest), axis=1)) > 0.01
