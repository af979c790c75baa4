"""The elastic catenary (Irvine), its payload equilibrium, and sag in the MJX settle."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize

from cablecal.sim import catenary, catenary_oracle, oracle
from cablecal.sim.config import load_robot

ANCHORS = np.array([[-4.0, -1.5, 3.0], [4.0, -1.5, 3.0], [4.0, 1.5, 3.0], [-4.0, 1.5, 3.0]])
EA = 6e4
W = 0.6  # a 4 mm steel wire rope: ~62 g/m


def _quad_span(h, v, length, w, ea):
    """Span and rise by integrating the cable's strain along its unstretched length (independent
    of Irvine's closed form): dx/ds = H/EA + H/T, dz/ds = (V+ws)/EA + (V+ws)/T."""
    t = lambda s: np.hypot(h, v + w * s)  # noqa: E731
    x = integrate.quad(lambda s: h / ea + h / t(s), 0, length, epsabs=1e-13, epsrel=1e-13)[0]
    z = integrate.quad(
        lambda s: (v + w * s) / ea + (v + w * s) / t(s), 0, length, epsabs=1e-13, epsrel=1e-13
    )[0]
    return x, z


CASES = [  # H (N), V (N), L0 (m), w (N/m), EA (N)
    (300.0, 150.0, 5.0, 0.6, 6e4),
    (40.0, 10.0, 6.0, 0.6, 6e4),
    (5.0, -1.0, 5.0, 0.6, 6e4),  # slack: the cable dips below the payload end
    (120.0, 80.0, 4.0, 2.0, 1e5),
    (1000.0, 500.0, 8.0, 0.05, 1e6),
]


@pytest.mark.parametrize("h, v, length, w, ea", CASES)
def test_irvine_closed_form_matches_integrated_shape(h, v, length, w, ea):
    with jax.enable_x64(True):
        span, rise = catenary.irvine_span(h, v, length, w, ea)
    qx, qz = _quad_span(h, v, length, w, ea)
    assert abs(float(span) - qx) < 1e-10 and abs(float(rise) - qz) < 1e-10


@pytest.mark.parametrize("h, v, length, w, ea", CASES)
def test_tensions_invert_irvine(h, v, length, w, ea):
    with jax.enable_x64(True):
        span, rise = catenary.irvine_span(h, v, length, w, ea)
        hh, vv = catenary.catenary_tensions(span, rise, length, w, ea, iterations=30)
    np.testing.assert_allclose([float(hh), float(vv)], [h, v], rtol=1e-8, atol=1e-8)


def test_weightless_cable_is_the_straight_elastic_law():
    with jax.enable_x64(True):
        span, rise = catenary.irvine_span(30.0, 40.0, 5.0, 0.0, EA)  # tension 50 N at 3:4
        stretch = 5.0 * (1 + 50.0 / EA)
        np.testing.assert_allclose([float(span), float(rise)], [0.6 * stretch, 0.8 * stretch])
        # slack and weightless: no force at all
        f = catenary.cable_force(jnp.zeros(3), jnp.array([3.0, 0, 4]), 5.1, EA, 0.0)
        assert float(jnp.abs(f).max()) == 0.0


def _problem(point, stretch):
    """(point, anchors, rest lengths) as float64 NumPy (JAX keeps them float64 under x64)."""
    p = np.asarray(point, np.float64)
    rest = np.linalg.norm(ANCHORS - p, axis=1) * (1.0 - np.asarray(stretch))
    return p, ANCHORS.copy(), rest


@pytest.mark.parametrize("radius", [0.0, 0.02])
def test_zero_weight_reproduces_straight_oracle(radius):
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for point, mass in zip(
            rng.uniform([-3, -1.2, 0.3], [3, 1.2, 1.4], (6, 3)), [5.0, 17.0, 33.0] * 2, strict=True
        ):
            p, a, rest = _problem(point, rng.uniform(-1e-3, 2e-3, 4))
            ref = oracle.equilibrium(
                p, a, rest, EA / rest, mass, radius_m=radius, pulley=radius > 0, iterations=30
            )
            x = catenary_oracle.equilibrium(p, a, rest, EA, 0.0, mass, radius)
            assert float(jnp.abs(x - ref).max()) < 1e-9


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # fsolve: slow progress on a start
def test_equilibrium_matches_independent_scipy_solve():
    """Force balance solved by scipy in float64, each cable's tensions by scipy on the
    integrated shape (no closed form, no JAX)."""
    p, a, rest = _problem([0.7, -0.4, 0.9], [5e-4, -2e-4, 1e-3, 3e-4])
    mass = 17.0
    a_np, rest_np = np.asarray(a), np.asarray(rest)

    def cable(x, i):
        d = a_np[i] - x
        rho = np.hypot(d[0], d[1])
        t0 = EA * max(np.linalg.norm(d) / rest_np[i] - 1, 1e-3)
        hv = optimize.fsolve(
            lambda q: np.subtract(_quad_span(q[0], q[1], rest_np[i], W, EA), (rho, d[2])),
            [t0 * rho / np.linalg.norm(d), t0 * d[2] / np.linalg.norm(d)],
            xtol=1e-13,
        )
        return np.array([hv[0] * d[0] / rho, hv[0] * d[1] / rho, hv[1]])

    def balance(x):
        return sum(cable(x, i) for i in range(4)) - [0, 0, mass * oracle.GRAVITY_M_PER_S2]

    ref = optimize.fsolve(balance, np.asarray(p) - [0, 0, 0.01], xtol=1e-13)
    with jax.enable_x64(True):
        x = catenary_oracle.equilibrium(p, a, rest, EA, W, mass, 0.0)
        straight = oracle.equilibrium(p, a, rest, EA / rest, mass, iterations=30)
    assert np.abs(np.asarray(x) - ref).max() < 1e-9
    assert np.abs(np.asarray(straight) - ref).max() > 1e-4  # the sag matters (0.5 mm here)


def test_equilibrium_balances_forces_and_sags_in_float32():
    rng = np.random.default_rng(1)
    pts = rng.uniform([-3.5, -1.5, 0.3], [3.5, 1.5, 1.5], (64, 3))
    probs = [_problem(q, rng.uniform(-1e-3, 2e-3, 4)) for q in pts]
    p0, a, rest = (jnp.asarray(np.stack(v), jnp.float32) for v in zip(*probs, strict=True))
    mass = jnp.asarray(rng.choice([5.0, 17.0, 33.0], 64), jnp.float32)
    x = jax.vmap(lambda q, aa, L, m: catenary_oracle.equilibrium(q, aa, L, EA, W, m, 0.02))(
        p0, a, rest, mass
    )
    f = jax.vmap(lambda q, aa, L, m: catenary_oracle.net_force(q, aa, L, EA, W, m, 0.02))(
        x, a, rest, mass
    )
    assert x.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(x)))
    assert np.all(np.linalg.norm(np.asarray(f), axis=1) < 1e-3 * np.asarray(mass) * 9.81)


def test_a_step_at_the_rounding_floor_skips_the_line_search():
    """A Newton step no longer than ``full_step_m`` is taken whole; a longer one, or any step
    with ``full_step_m`` 0, keeps the line search. The step is made to fail the line search's
    test at full length: its force (a stand-in for the rounding noise of one at equilibrium)
    points away from the rest point, so the true force at ``x + d`` pushes back along ``d``."""
    p, a, rest = _problem([0.5, 0.2, 1.0], [1e-3] * 4)
    with jax.enable_x64(True):
        x_eq = catenary_oracle.equilibrium(p, a, rest, EA, W, 17.0, 0.0)
        _, params = catenary_oracle._params(x_eq, a, rest, EA, W, 17.0, 0.0)
        _, k = catenary_oracle._stiffness(x_eq, params, 8)
        u = jnp.array([0.6, -0.48, 0.64])
        for size_m, whole in ((1e-11, True), (1e-6, False)):
            d = size_m * u
            state = (k @ d, k)  # the step is d (to ~1e-6 relative: the solver's tiny ridge)
            step = {
                full: (
                    catenary_oracle.newton_step(x_eq, params, state=state, full_step_m=full)[0]
                    - x_eq
                )
                / d
                for full in (0.0, catenary_oracle.FULL_STEP_M)
            }
            assert np.all(step[0.0] < 0.75)  # shortened by the line search (t = 1/2 or 1/4)
            np.testing.assert_allclose(
                step[catenary_oracle.FULL_STEP_M], 1.0 if whole else step[0.0], rtol=1e-3
            )


@pytest.fixture(scope="module")
def implicit_jacobian():
    """``jacfwd`` of :func:`equilibrium` in its unstretched lengths, EA (as a scale) and cable
    weight at once, pulleys on: one compiled JVP program for both checks of the implicit
    derivatives below (each compiled its own, ~11 s apiece on 2 cores)."""
    p, a, rest = _problem([0.5, 0.2, 1.0], [1e-3] * 4)
    with jax.enable_x64(True):

        def x_of(q):
            return catenary_oracle.equilibrium(p, a, q[:4], EA * q[4], q[5], 17.0, 0.02)

        q = np.concatenate([rest, [1.0, W]])
        jac = np.asarray(jax.jacfwd(x_of)(jnp.asarray(q)))
    return p, a, rest, q, jac


def test_implicit_derivatives_match_finite_differences(implicit_jacobian):
    p, a, _, q, jac = implicit_jacobian
    eps = np.concatenate([1e-6 * q[:4], [1e-6, 1e-6]])  # as a 1e-6 scale of each argument
    with jax.enable_x64(True):

        def x_at(qq):  # concrete values, typed as the other checks pass them: their program
            return np.asarray(
                catenary_oracle.equilibrium(
                    p, a, qq[:4], float(EA * qq[4]), float(qq[5]), 17.0, 0.02
                )
            )

        fd = np.stack(
            [
                (x_at(q + eps[i] * np.eye(6)[i]) - x_at(q - eps[i] * np.eye(6)[i])) / (2 * eps[i])
                for i in range(6)
            ],
            axis=1,
        )
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-9)


def test_rest_jacobian_is_the_autodiff_jacobian(implicit_jacobian):
    """The implicit derivative in the unstretched lengths, written out, equals ``jacfwd`` of
    :func:`equilibrium` (through its custom JVP), and the point is the equilibrium's."""
    p, a, rest, _, jac = implicit_jacobian
    with jax.enable_x64(True):
        args = (a, rest, EA, W, 17.0, 0.02)
        x, dx = catenary_oracle.equilibrium_rest_jacobian(p, *args)
        np.testing.assert_allclose(np.asarray(dx), jac[:, :4], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(x), catenary_oracle.equilibrium(p, *args), atol=1e-12)
    assert np.abs(jac[:, :4]).max() > 0.1  # a length change moves the point


# ----------------------------------------------------------------------------- config and MJX


@pytest.fixture(scope="module")
def sag_robot(tmp_path_factory, default_config):
    text = default_config.read_text().replace(
        "ea_n = 6.0e4", f"ea_n = 6.0e4\nweight_n_per_m = {W}", 1
    )
    path = tmp_path_factory.mktemp("sag") / "sag.toml"
    path.write_text(text)
    return load_robot(path)


@pytest.mark.fast
def test_weight_key_loads_and_default_keeps_config_hash(robot, sag_robot, tmp_path, default_config):
    assert not robot.has_sag and sag_robot.has_sag
    assert float(sag_robot.cable_weight_n_per_m) == W
    assert sag_robot.config["cable"]["weight_n_per_m"] == W
    assert "weight_n_per_m" not in robot.config["cable"]  # unchanged canonical form and hash
    zero = tmp_path / "zero.toml"
    zero.write_text(
        default_config.read_text().replace("ea_n = 6.0e4", "ea_n = 6.0e4\nweight_n_per_m = 0")
    )
    assert load_robot(zero).config_hash == robot.config_hash
    bad = tmp_path / "bad.toml"
    bad.write_text(
        default_config.read_text().replace("ea_n = 6.0e4", "ea_n = 6.0e4\nweight_n_per_m = -1")
    )
    from cablecal.errors import ConfigError

    with pytest.raises(ConfigError, match="cable.weight_n_per_m"):
        load_robot(bad)


def _oracle64(robot, targets, payload):
    """Catenary rest positions of the nominal-plus-errors robot in float64 (m): row by row
    through the one compiled float64 program of the checks above (a 64-row ``vmap`` with its
    own iteration counts compiled for ~11 s; its rows agree with these to 1e-12 m)."""
    from cablecal.sim.robot import command_lengths

    cmd = np.asarray(command_lengths(robot, jnp.asarray(targets, jnp.float32)), np.float64)
    e = robot.errors
    a = np.asarray(robot.anchors_m + e.anchor_offset_m, np.float64)
    scale = np.asarray(1 + e.winch_scale, np.float64)  # 1 + scale in float32, as before
    rest = scale * cmd + np.asarray(e.winch_homing_m, np.float64)
    off = np.asarray(robot.attach_offset_m, np.float64)
    ea, r = float(robot.cable_ea_n), float(robot.pulley_radius_m)
    with jax.enable_x64(True):
        x = [
            np.asarray(catenary_oracle.equilibrium(q, a, L, ea, W, payload, r))
            for q, L in zip(np.asarray(targets, np.float64) + off, rest, strict=True)
        ]
    return np.stack(x) - off


@pytest.fixture(scope="module")
def catenary_rest(sag_robot):
    """64 targets and their float64 catenary rest positions at 33 kg (m)."""
    from cablecal.sim.sampling import sample_targets

    rb = sag_robot
    targets = sample_targets(rb.workspace_lo_m, rb.workspace_hi_m, 64, "uniform", seed=5)
    return targets, _oracle64(rb, targets, 33.0)


# before the settle checks: its set-up computes the float64 reference they share
def test_sag_changes_the_rest_position(catenary_rest):
    from cablecal.sim.statics import oracle_reach

    targets, ref = catenary_rest
    # the straight oracle of 96 rows: the program of test_sim's oracle checks (same robot, rows
    # and worlds), which the run's compile cache then holds for whichever file comes second
    straight = oracle_reach(load_robot("default"), np.resize(targets, (96, 3)), 33.0, seed=1)
    straight = straight[: len(targets)]
    assert np.linalg.norm(straight - ref, axis=1).mean() > 1e-3  # 1 mm on average


@pytest.mark.parametrize("predictor_iterations", [pytest.param(12, marks=pytest.mark.slow), 1])
def test_mjx_settle_agrees_with_catenary_oracle(sag_robot, catenary_rest, predictor_iterations):
    from cablecal.sim import settle as sim

    rb = sag_robot.replace(
        sim=dataclasses.replace(sag_robot.sim, predictor_iterations=predictor_iterations)
    )
    targets, ref = catenary_rest
    # one chunk of the 64 worlds: the smallest default chunk pads them to 2,048 sagging worlds,
    # ~1.6 s of settling on 2 cores
    res = sim.reach(rb, targets, 33.0, seed=1, noise=False, max_chunk=64)
    gap_mm = np.linalg.norm(res.measured_m - ref, axis=1) * 1e3
    ok = res.settled
    assert ok.mean() > 0.9
    assert gap_mm[ok].max() < 0.01, f"max MJX-catenary gap {gap_mm[ok].max():.4f} mm"
    if predictor_iterations == 1:  # the settle itself moved the payload onto the catenary rest
        assert res.steps.mean() > 2 * rb.sim.check_every
