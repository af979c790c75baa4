"""`cablecal identify`: recovering known parameters, the CLI end to end, refusals."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cablecal import __version__
from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.formats import FORMAT_VERSIONS
from cablecal.models.physics import Nominal, reached
from cablecal.models.sidecar import sidecar_of
from cablecal.sim.config import load_robot

N = 64  # rows per payload: 2 x 64, the 128 rows of test_regions' identify program
FIX = ["attach_offset_m,pulley_radius_m", "weight"]  # one free set: one compile for all tests
TRUE = {
    "anchor_m": np.array(
        [
            [0.002, -0.0015, 0.001],
            [-0.0015, 0.001, -0.002],
            [0.001, 0.002, 0.0015],
            [-0.002, -0.001, -0.001],
        ]
    ),
    "winch_scale": np.array([4e-4, -3e-4, 2e-4, -4e-4]),
    "winch_homing_m": np.array([0.0015, -0.001, 0.002, -0.0015]),
    "winch_curve": np.array([1.5e-3, -1e-3, 5e-4, -1.5e-3]),  # 1/m: up to ~5 mm at the edges
    "ea_rel": np.log(1.05),
    "attach_offset_m": np.zeros(3),
    "pulley_radius_m": 0.0,
    "weight_n_per_m": 0.0,
    "frame": np.zeros(6),
}


@pytest.fixture(scope="module")
def nominal(tmp_path_factory, default_config):
    """The default robot with cable weight 0.6 N/m and no [errors] (the nominal description)."""
    text = default_config.read_text().replace("ea_n = 6.0e4", "ea_n = 6.0e4\nweight_n_per_m = 0.6")
    text = text.split("[errors]")[0] + "[randomize" + text.split("[randomize", 1)[1]
    path = tmp_path_factory.mktemp("nominal") / "nominal.toml"
    path.write_text(text)
    return path


@jax.jit
def _reached_rows(robot, dev, t, lengths, payload):
    return reached(Nominal.of(robot), dev, t, lengths, payload)


def _reached(robot, dev, t, payload, lengths=None):
    """(n, 3) ``reached`` in float64: the robot with deviations ``dev`` (by group) at commands
    ``t`` (m), with the nominal IK's lengths unless ``lengths`` (n, cables) is given. One
    jitted program of N rows (the rows padded) serves every call of this file: each new number
    of rows compiled the catenary equilibrium again (~10 s on 2 cores)."""
    from cablecal.sim.robot import command_lengths

    def pad(a):
        assert len(a) <= N
        return jnp.concatenate([a, jnp.repeat(a[-1:], N - len(a), axis=0)])

    tp = pad(jnp.asarray(t, jnp.float64))
    lp = command_lengths(robot, tp) if lengths is None else pad(lengths)
    dev = {k: jnp.asarray(v, jnp.float64) for k, v in dev.items()}
    m = jnp.full(N, payload, jnp.float64)
    return _reached_rows(robot, dev, tp, jnp.asarray(lp, jnp.float64), m)[: len(t)]


def _synthetic(robot, n, payload, seed, noise_m=20e-6, dev=None):
    """n rows of the robot with deviations ``dev`` (default: TRUE) at ``payload`` kg: the points
    it reaches, drawn in the workspace, and the commands that reach them from the physics' own
    inversion (``commands_for``, to < 1e-9 m). That is the program every identification of the
    rows compiles for its metrics: the data cost no program of their own (a float64 ``reached``
    of 48 rows compiled for ~13 s on 2 cores). ``test_recovers_known_parameters`` fits the
    forward map to these rows within the tracker's noise."""
    from cablecal.models.physics import Physics, commands_for

    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    x = rng.uniform(lo + [0.3, 0.2, 0.1], hi - [0.3, 0.2, 0.1], (n, 3))
    dev = {k: np.asarray(v) for k, v in (TRUE if dev is None else dev).items()}
    physics = dataclasses.replace(Physics.of_config(robot), deviations=dev)
    t = commands_for(physics, x, np.full(n, payload))
    return Dataset(t, x + rng.normal(0, noise_m, (n, 3)), np.full(n, payload))


@pytest.fixture(scope="module")
def data(tmp_path_factory, nominal):
    robot = load_robot(nominal)
    d = tmp_path_factory.mktemp("idata")
    paths = []
    for k, m in enumerate((5.0, 33.0)):
        p = d / f"sim_{m:g}kg.csv"
        write_dataset(p, _synthetic(robot, N, m, k), make_meta(kind="synthetic"))
        paths.append(p)
    return paths


# The model's own checks (test-slow) come first: they compile the float64 programs (the
# catenary equilibrium at N rows, the command inversion) that the identifications reuse.


@pytest.mark.slow
def test_weight_derivative_at_zero_weight_sees_slack_cables(default_config):
    """At cable weight 0 (the bound) the model's weight derivative is the one-sided slope into
    w > 0: a weightless slack cable carries nothing, but any weight makes it pull, and the
    clamp at the bound passes the full derivative (not half of it)."""
    from cablecal.sim.robot import command_lengths

    robot = load_robot(default_config)
    t = jnp.array([[2.5, -1.0, 0.6], [-1.0, 0.5, 0.3]])
    with jax.enable_x64(True):
        lengths = command_lengths(robot, t) + jnp.array([0.0, 0.0, 0.0, 0.01])  # cable 4 slack
        dev = {k: jnp.zeros_like(jnp.asarray(v, jnp.float64)) for k, v in TRUE.items()}

        def at(w):
            return _reached(robot, {**dev, "weight_n_per_m": w}, t, 33.0, lengths)

        def value_and_slope(w):  # one compiled program for the derivative and the values
            x, dx = jax.jvp(at, (jnp.float64(w),), (jnp.float64(1.0),))
            return np.asarray(x), np.asarray(dx)

        jac = value_and_slope(0.0)[1]
        h = 1e-3  # a slack cable pulls in proportion to a small weight: the slope from 0 on
        fd = (value_and_slope(2 * h)[0] - value_and_slope(h)[0]) / h
    assert np.abs(fd).max() > 1e-4  # the slack cable's pull moves the payload (m per N/m)
    np.testing.assert_allclose(jac, fd, rtol=0.05, atol=1e-6)


@pytest.mark.slow
def test_commands_for_inverts_reached(nominal):
    """The command that ``commands_for`` returns makes the (sagging, deviated) robot reach the
    asked point, to well below the tracker's noise."""
    from cablecal.models.physics import Nominal, Physics, _reached_with_jacobian, commands_for

    robot = load_robot(nominal)
    goal = _synthetic(robot, 12, 20.0, 7).target_m  # points inside the workspace
    physics = dataclasses.replace(
        Physics.of_config(robot), deviations={k: np.asarray(v) for k, v in TRUE.items()}
    )
    cmd = commands_for(physics, goal, np.full(len(goal), 20.0))
    with jax.enable_x64(True):
        dev = {k: jnp.asarray(v, jnp.float64) for k, v in TRUE.items()}
        c = jnp.asarray(cmd)
        got = _reached(robot, TRUE, c, 20.0)
        assert np.abs(np.asarray(got) - goal).max() < 1e-9
        # the Newton steps' Jacobian is the forward map's (IK, winches and rest point chained):
        # against central differences of the map itself
        nom, m0 = Nominal.of(robot), jnp.asarray(20.0)
        fwd = jax.jit(lambda cc: _reached_with_jacobian(robot, nom, dev, cc, m0))
        _, jac = fwd(c[0])
        h = 1e-6
        fd = [(fwd(c[0].at[i].add(h))[0] - fwd(c[0].at[i].add(-h))[0]) / (2 * h) for i in range(3)]
        np.testing.assert_allclose(np.asarray(jac), np.stack(fd, axis=1), rtol=1e-6, atol=1e-9)
    assert np.abs(cmd - goal).max() > 1e-3  # the physics needs a correction here


@pytest.fixture(scope="module")
def identified(nominal, data, tmp_path_factory):
    """``cablecal identify`` of both files with 2 CV folds: the robot TOML and the --json."""
    from typer.testing import CliRunner

    out = tmp_path_factory.mktemp("ident") / "robot.toml"
    args = ["identify", *map(str, data), "--config", str(nominal), "--out", str(out)]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--frame", "none", "--folds", "2", "--json"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)


def test_recovers_known_parameters(nominal, identified, tmp_path):
    """The fit on all rows of the CLI run (its CV folds change nothing of it)."""
    import shutil

    toml, rep = identified
    est = {p["name"]: p for p in rep["parameters"]}
    robot = load_robot(nominal)
    for i in range(4):
        for j, ax in enumerate("xyz"):
            p = est[f"anchor_m[{i}].{ax}"]
            truth = robot.anchors_m[i, j] + TRUE["anchor_m"][i, j]
            assert abs(p["estimate"] - truth) < 2e-4, p  # 0.2 mm
        assert abs(est[f"winch_homing_m[{i}]"]["estimate"] - TRUE["winch_homing_m"][i]) < 1e-4
        assert abs(est[f"winch_scale[{i}]"]["estimate"] - TRUE["winch_scale"][i]) < 2e-5
        assert abs(est[f"winch_curve[{i}]"]["estimate"] - TRUE["winch_curve"][i]) < 5e-5
        assert est[f"winch_curve[{i}]"]["unit"] == "1/m"
    assert abs(est["ea_n"]["estimate"] / (6e4 * 1.05) - 1) < 2e-3
    assert est["ea_n"]["se"] > 0 and not est["weight_n_per_m"]["free"]
    assert rep["metrics"]["fit"]["physics"]["mae_mm"] < 0.05  # noise is 0.02 mm
    assert rep["metrics"]["fit"]["linear"]["mae_mm"] > 1.0
    # the common anchor z shift and the homing offsets are what the data cannot separate
    assert any("cannot determine" in w or "correlated" in w for w in rep["warnings"])
    # a sidecar written before the winch curve existed loads as a robot without one
    from cablecal.models.physics import load_physics

    shutil.copy(toml, tmp_path / "r.toml")
    side = sidecar_of(tmp_path / "r.toml")
    meta = json.loads(sidecar_of(toml).read_text())
    del meta["physics"]["deviations"]["winch_curve"]
    side.write_text(json.dumps(meta))
    old, _ = load_physics(tmp_path / "r.toml")
    assert not np.any(old.deviations["winch_curve"]) and old.deviations["winch_curve"].shape == (4,)


def test_cli_end_to_end(identified, data, runner):
    out, rep = identified
    for key in ("parameters", "metrics", "warnings", "frame", "sigma_mm", "data", "out"):
        assert key in rep
    assert {"fit", "cv"} == set(rep["metrics"])
    assert {"raw", "linear", "physics"} <= set(rep["metrics"]["cv"])
    # each fold's iterations (its own solve from the nominal start, as the fit's)
    folds = rep["metrics"]["cv"]["fold_iterations"]
    assert len(folds) == 2 and all(0 < k <= rep["options"]["max_iterations"] * 4 for k in folds)
    assert {"name", "estimate", "nominal", "se"} <= set(rep["parameters"][0])
    # the default loss is Huber; the budget is 100 iterations (3 per free parameter beyond 33)
    assert rep["options"]["loss"] == "huber" and rep["options"]["max_iterations"] == 100
    robot = load_robot(out)  # a normal robot config
    assert not np.any(np.asarray(robot.errors.winch_homing_m))
    assert float(robot.cable_weight_n_per_m) == pytest.approx(0.6)
    side = json.loads(out.with_name("robot.toml.json").read_text())
    for key in ("data", "parameters", "metrics", "physics", "options", "config_hash"):
        assert key in side
    assert side["cablecal_version"] == __version__  # and the format it is (cablecal.formats)
    assert side["format_version"] == rep["format_version"] == FORMAT_VERSIONS["identify"]
    assert side["data"][0]["sha256"] and side["data"][0]["commands"] == "nominal_ik"
    # the sidecar keeps every row's residual from the CV fold that did not fit it
    held = np.asarray(side["cv_residuals"]["residual_m"])
    assert held.shape == (2 * N, 3) and len(side["cv_residuals"]["target_m"]) == 2 * N
    cv_mm = side["metrics"]["cv"]["physics"]["mae_mm"]
    assert np.abs(held).mean() * 1e3 == pytest.approx(cv_mm, rel=1e-9)
    # evaluate with the identified config: the physics-only prediction beside raw
    ev = runner.invoke(app, ["evaluate", str(out), str(data[1]), "--json"])
    assert ev.exit_code == 0, ev.output
    ev = json.loads(ev.stdout)
    assert {"raw", "physics"} <= set(ev) and ev["physics"]["mae_mm"] < 0.05


def test_evaluate_robot_reads_the_payload_it_is_given(identified, data, tmp_path, runner):
    """``evaluate ROBOT.toml DATA --payload KG``: the physics at KG for a file that gives none,
    the file's own payload otherwise (a different --payload is refused)."""
    from cablecal.data.dataset import read_dataset

    ds = read_dataset(data[1])  # 33 kg
    bare = write_dataset(
        tmp_path / "bare.csv", Dataset(ds.target_m, ds.measured_m, None), make_meta()
    )
    base = ["evaluate", str(identified[0])]
    none = runner.invoke(app, [*base, str(bare), "--json"])
    assert none.exit_code == 1 and "payload" in none.stderr
    own = json.loads(runner.invoke(app, [*base, str(data[1]), "--json"]).stdout)
    at33 = json.loads(runner.invoke(app, [*base, str(bare), "--payload", "33", "--json"]).stdout)
    at5 = json.loads(runner.invoke(app, [*base, str(bare), "--payload", "5", "--json"]).stdout)
    assert at33["physics"]["mae_mm"] == pytest.approx(own["physics"]["mae_mm"], rel=1e-9)
    assert at33["payload_kg"] == 33.0 and at5["payload_kg"] == 5.0
    assert at5["physics"]["mae_mm"] > 3 * at33["physics"]["mae_mm"]  # the wrong payload
    clash = runner.invoke(app, [*base, str(data[1]), "--payload", "5", "--json"])
    assert clash.exit_code == 1 and "conflicts" in clash.stderr


def test_curve_on_the_physics(identified, data, tmp_path, runner):
    """``curve --physics``: every fit goes the fit's own way, on the physics where CV says so."""
    args = ["curve", str(data[1]), "--physics", str(identified[0]), "--out", str(tmp_path / "c")]
    args += ["--sizes", "10", "--seeds", "1", "--hidden", "8,8", "--epochs", "30"]
    res = runner.invoke(app, [*args, "--ensemble", "1", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert set(rep["methods"]) == {"linear", "scratch", "physics"}
    mean = {m: v["10"]["mean"] for m, v in rep["methods"].items()}
    assert mean["physics"] < 0.05 and mean["scratch"] < 0.1 * mean["linear"]
    assert rep["physics"] == str(identified[0])


def _one_line_error(res, needle, tmp_path, before):
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    assert needle in lines[0], lines[0]
    assert sorted(tmp_path.iterdir()) == before  # nothing written


def test_refusals(nominal, data, tmp_path, runner):
    robot = load_robot(nominal)
    few = tmp_path / "few.csv"
    write_dataset(few, _synthetic(robot, 5, 17.0, 9), make_meta())
    outside = tmp_path / "outside.csv"
    ds = _synthetic(robot, 20, 17.0, 8)
    ds.target_m[3] = [0.0, 0.0, 1.5]
    write_dataset(outside, ds, make_meta())
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    (model_dir / "model.json").write_text("{}")
    tracker = tmp_path / "tracker.csv"
    write_dataset(tracker, _synthetic(robot, 20, 17.0, 7), make_meta(frame="tracker"))
    before = sorted(tmp_path.iterdir())
    out = str(tmp_path / "r.toml")
    cfg = ["--config", str(nominal)]
    cases = [
        (["identify", str(few), *cfg, "--out", out], "need at least"),
        (["identify", str(outside), *cfg, "--out", out], "leaves the nominal workspace"),
        (["identify", str(data[0]), "--config", str(model_dir), "--out", out], "model directory"),
        (["identify", str(tracker), *cfg, "--out", out, "--frame", "none"], "--frame"),
        (["identify", str(data[0]), *cfg, "--out", out, "--fix", "bogus"], "unknown parameter"),
        (["identify", str(data[0]), *cfg, "--out", out, "--prior", "anchor_m=-1"], "--prior"),
        (["identify", str(data[0]), *cfg, "--out", str(tmp_path / "r.txt")], "--out"),
        (["identify", str(data[0]), *cfg, "--out", out, "--samples", "0"], "--samples"),
        (["identify", str(data[0]), *cfg, "--out", out, "--samples", "5"], "need at least"),
    ]
    for args, needle in cases:
        _one_line_error(runner.invoke(app, args), needle, tmp_path, before)


def test_diverging_solve_is_refused(nominal, data, tmp_path, runner):
    args = [
        "identify",
        *map(str, data),
        "--config",
        str(nominal),
        "--out",
        str(tmp_path / "r.toml"),
    ]
    args += ["--fix", FIX[0], "--fix", FIX[1], "--frame", "none", "--folds", "0"]
    res = runner.invoke(app, [*args, "--max-iterations", "1"])
    _one_line_error(res, "did not converge", tmp_path, [])


# The L2 that the fits' CV picks among 1e-3..1 where a network wins (physics+scratch on the
# nominal physics, 1.37 mm against 1.84 at 0.01); where the physics alone wins (the identified
# physics: 0.017 mm against 0.024 for physics+network at 0.1) the model has no network at
# all. Giving it trains a quarter of the CV's networks (10 folds x 1 L2, not 4) for the same
# chosen models.
PHYSICS_L2 = ["--l2", "0.1"]


def _fit_on_physics(runner, data_csv, physics, out):
    """``fit --physics`` on 24 rows of ``data_csv``, then ``evaluate`` on all of its rows."""
    fit = ["fit", str(data_csv), "--out", str(out), "--physics", str(physics), *PHYSICS_L2]
    res = runner.invoke(app, [*fit, "--samples", "24", "--seed", "1", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert {"physics", "scratch", "physics+scratch"} <= set(rep["cv"]["candidates_mm"])
    ev = runner.invoke(app, ["evaluate", str(out), str(data_csv), "--json"])
    assert ev.exit_code == 0, ev.output
    return rep, json.loads(ev.stdout)


@pytest.fixture(scope="module")
def ident_model(identified, data, tmp_path_factory):
    """A model fitted on 24 rows of the 33 kg file on the identified physics."""
    from typer.testing import CliRunner

    out = tmp_path_factory.mktemp("m_ident") / "m"
    rep, ev = _fit_on_physics(CliRunner(), data[1], identified[0], out)
    return out, rep, ev


def test_fit_on_the_identified_physics(ident_model):
    """`fit --physics`: the identified physics under the network; its residual candidates
    validate on the identification's held-out residuals of these rows."""
    out, rep, ev = ident_model
    assert rep["strategy"].startswith("physics")
    assert ev["model"]["mae_mm"] < 0.06 and ev["physics"]["mae_mm"] < 0.06
    assert ev["model"]["mae_mm"] < ev["linear"]["mae_mm"] / 10
    meta = json.loads((out / "model.json").read_text())
    assert meta["metrics"]["val"]["physics_held_out_rows"] == 24
    # the prior's candidate beat the plain network by many standard errors of the CV gain
    gate = meta["cv"]["prior_gate"]
    assert gate["prior"] == rep["strategy"] and gate["kept_prior"]
    assert gate["gain_mm"] > 3 * gate["se_mm"] > 0


def test_fit_on_the_nominal_physics_needs_the_network(nominal, data, tmp_path, runner):
    """The nominal physics does not know the robot's [errors]: the residual network wins."""
    rep, ev = _fit_on_physics(runner, data[1], nominal, tmp_path / "m")
    assert rep["strategy"] != "physics" and ev["model"]["mae_mm"] < 0.7 * ev["physics"]["mae_mm"]
    val = json.loads((tmp_path / "m" / "model.json").read_text())["metrics"]["val"]
    assert val["physics_held_out_rows"] == 0  # not identified on these rows


def test_payload_aware_fit_on_the_physics(identified, nominal, data, tmp_path, runner):
    """Both payloads on the physics: a payload-aware model that predicts 17 kg, never measured."""
    unseen = write_dataset(
        tmp_path / "sim_17kg.csv", _synthetic(load_robot(nominal), 24, 17.0, 7), make_meta()
    )
    aware = tmp_path / "m_aware"
    args = ["fit", *map(str, data), "--out", str(aware), "--physics", str(identified[0])]
    args += PHYSICS_L2
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert json.loads((aware / "model.json").read_text())["payload_aware"]
    ev = runner.invoke(app, ["evaluate", str(aware), str(unseen), "--json"])
    assert ev.exit_code == 0, ev.output
    ev = json.loads(ev.stdout)
    assert ev["model"]["mae_mm"] < 0.06 and ev["model"]["mae_mm"] < ev["linear"]["mae_mm"] / 10


def test_export_of_a_physics_model_and_physics_refusal(
    ident_model, nominal, data, tmp_path, runner
):
    """Export works on a model on the physics; a model directory as --physics is refused."""
    model = ident_model[0]
    table = tmp_path / "table.csv"
    res = runner.invoke(
        app,
        ["export", str(model), "--out", str(table), "--config", str(nominal)] + ["--grid", "6,5,4"],
    )
    assert res.exit_code == 0, res.output
    assert len(table.read_text().splitlines()) > 6 * 5 * 4
    bad = ["fit", str(data[1]), "--out", str(tmp_path / "x"), "--physics", str(model)]
    res = runner.invoke(app, bad)
    assert res.exit_code == 1 and "--physics" in res.stderr and not (tmp_path / "x").exists()


@pytest.mark.fast
def test_solver_holds_a_bound_out_of_the_step():
    """An unknown at its bound that the data push further down is held, and the others reach
    the constrained minimum (not the unconstrained one with the bounded unknown clipped)."""
    from cablecal.identify.solve import solve

    rng = np.random.default_rng(0)
    n = 40
    jac = np.stack([np.ones(n), rng.uniform(-1, 1, n) + 0.8], axis=1)  # correlated columns
    b = jac @ np.array([-0.5, 1.0]) + rng.normal(0, 0.01, n)  # unconstrained z0 = -0.5

    def data_fn(z):
        r = 1e-3 * (b - jac @ z)
        return np.stack([r, np.zeros(n), np.zeros(n)], axis=1)

    def jac_fn(z):
        j = np.zeros((3 * n, 2))
        j[::3] = -1e-3 * jac
        return j

    fit = solve(
        data_fn,
        jac_fn,
        np.array([0.3, 0.0]),
        mask=np.ones(n),
        prior=np.zeros(2),
        lower=np.array([0.0, -np.inf]),
    )
    z1 = jac[:, 1] @ b / (jac[:, 1] @ jac[:, 1])  # the best z1 with z0 = 0
    assert fit.z[0] == 0.0
    assert fit.z[1] == pytest.approx(z1, rel=1e-6)


@pytest.mark.fast
def test_solver_stops_at_a_kinked_minimum():
    """A cost with a kink at its minimum (a cable going slack): no step lowers it there, however
    damped, and the solve ends converged at the kink instead of refusing."""
    from cablecal.identify.solve import solve

    def data_fn(z):
        return np.array([[abs(z[0] - 1.0) + 1.0, 0.1 * z[0], 0.0]]) * 1e-3

    def jac_fn(z):
        return np.array([[np.sign(z[0] - 1.0)], [0.1], [0.0]]) * 1e-3

    fit = solve(
        data_fn,
        jac_fn,
        np.array([0.3]),
        mask=np.ones(1),
        prior=np.zeros(1),
        lower=np.array([-np.inf]),
        sigma0_m=1e-3,
    )
    assert fit.converged
    assert fit.z[0] == pytest.approx(1.0, abs=1e-6)


def _creeping(budget):
    """A residual z^3 (a minimum of zero curvature, like a direction the data hardly
    determine): every Gauss-Newton step only shrinks z by a third, so the per-step fall of the
    cost stays far above the relative tolerance until it underflows."""
    from cablecal.identify.solve import solve

    def data_fn(z):
        return np.array([[z[0] ** 3, 0.0, 0.0], [0.0, 0.0, 0.0]])

    def jac_fn(z):
        return np.array([[3 * z[0] ** 2], [0.0], [0.0], [0.0], [0.0], [0.0]])

    kw = {"mask": np.ones(2), "prior": np.zeros(1), "lower": np.array([-np.inf])}
    return solve(data_fn, jac_fn, np.ones(1), **kw, sigma0_m=1e-3, rounds=1, max_iterations=budget)


@pytest.mark.fast
def test_solver_ends_a_creeping_solve_and_refuses_only_a_falling_one():
    """A solve whose last 10 steps moved chi^2 by < 0.01 has converged (it ran into the
    100-iteration budget and was refused before); at a budget where the cost still falls by
    less than 1 over 10 steps it returns its last iterate with a note; where it falls faster
    it is refused."""
    from cablecal.errors import NumericalError

    fit = _creeping(100)
    assert fit.converged and fit.note is None and fit.iterations < 30
    assert abs(fit.z[0]) < 2e-3  # cost (z^3 / sigma)^2 < 0.01
    at_budget = _creeping(16)
    assert not at_budget.converged and "budget of 16 iterations" in at_budget.note
    with pytest.raises(NumericalError, match="did not converge in 10 iterations"):
        _creeping(10)


@pytest.mark.fast
def test_solver_noise_level_follows_the_residuals():
    """sigma starts at the start's residual RMS (100x the noise here) and follows the residuals
    of the accepted steps: the solve ends at the data's noise level, at the same estimates, in
    fewer iterations than holding sigma for a round per re-estimation took (l2 7, Huber 18)."""
    from cablecal.identify.solve import solve

    rng = np.random.default_rng(1)
    n, p = 300, 6
    x = rng.normal(size=(n, p))
    z_true = rng.normal(size=p)

    def model(z):  # (n,) m: a smooth nonlinear map, 1 cm per unit of z
        u = x @ z
        return 1e-2 * (u + 0.3 * np.sin(u))

    b = model(z_true) + rng.normal(0, 1e-4, n)  # 0.1 mm noise on the first coordinate

    def data_fn(z):
        return np.stack([b - model(z), np.zeros(n), np.zeros(n)], axis=1)

    def jac_fn(z):
        j = np.zeros((3 * n, p))
        j[::3] = -1e-2 * (1 + 0.3 * np.cos(x @ z))[:, None] * x
        return j

    kw = {"mask": np.ones(n), "prior": np.ones(p), "lower": np.full(p, -np.inf)}
    for loss, most in (("l2", 5), ("huber", 13)):
        fit = solve(data_fn, jac_fn, np.zeros(p), loss=loss, **kw)
        assert fit.converged and fit.iterations <= most, (loss, fit.iterations)
        assert np.abs(fit.z - z_true).max() < 2e-3  # 0.02 mm of the 1 cm scale
    assert fit.sigma_m == pytest.approx(1e-4 / np.sqrt(3), rel=0.5)  # Huber: of the inliers


@pytest.mark.fast
def test_solver_ends_when_the_robust_weights_cycle():
    """A Huber solve's cost (reweighted at each iteration's start) that rose and found no new
    low over the last three accepted steps has converged; a falling cost, or a rise followed
    by a new low, goes on (least squares' cost only falls)."""
    from cablecal.identify.solve import _cycling

    assert _cycling([2348.2, 2347.8, 2347.17, 2347.29, 2347.19, 2347.26])
    assert not _cycling([2348.2, 2347.8, 2347.5, 2347.3, 2347.1, 2346.9])  # still falling
    assert not _cycling([2348.2, 2347.8, 2347.5, 2347.6, 2347.2, 2347.1])  # a new low
    assert not _cycling([2348.2, 2348.3, 2348.25])  # too few steps to tell
    assert _cycling([10.0, 9.0, 8.999, 9.5, 9.2, 8.995])  # 8.995: less than 0.01 below 8.999


@pytest.mark.fast
def test_iteration_budget_grows_with_the_unknowns():
    from cablecal.identify.solve import iteration_budget

    assert iteration_budget(20) == 100 and iteration_budget(60) == 180


@pytest.mark.fast
def test_group_names_and_short_forms():
    """``--fix``/``--prior`` take group names or short forms; an unknown one names the groups."""
    from cablecal.errors import InputError
    from cablecal.identify.params import GROUPS, parse_fix, parse_priors

    assert parse_fix(["anchor,curve", "ea", "homing", "weight"]) == (
        "anchor_m",
        "winch_curve",
        "ea_rel",
        "winch_homing_m",
        "weight_n_per_m",
    )
    assert parse_fix(["winch"]) == ("winch_scale",)  # the first winch group, as before
    assert parse_priors(["curve=0.01"])["winch_curve"] == 0.01
    with pytest.raises(InputError, match="winch_curve"):
        parse_fix(["bogus"])
    assert GROUPS.index("winch_curve") == GROUPS.index("winch_homing_m") + 1
