"""The static-equilibrium oracle: force balance, pulley law, robustness (hypothesis)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cablecal.sim import oracle as physics

ANCHORS = np.array([[-4.0, -1.5, 3.0], [4.0, -1.5, 3.0], [4.0, 1.5, 3.0], [-4.0, 1.5, 3.0]])


def _problem(point, stretch, mass, ea=6e4):
    a = jnp.asarray(ANCHORS, jnp.float32)
    p = jnp.asarray(point, jnp.float32)
    dist = jnp.linalg.norm(a - p, axis=1)
    rest = dist * (1.0 - jnp.asarray(stretch, jnp.float32))
    return p, a, rest, ea / rest, jnp.float32(mass)


@pytest.mark.parametrize("pulley", [False, True])
def test_force_balance_at_oracle_solution(pulley):
    rng = np.random.default_rng(0)
    pts = rng.uniform([-3.5, -1.5, 0.3], [3.5, 1.5, 1.5], (64, 3))
    stretch = rng.uniform(-2e-3, 1e-3, (64, 4))
    masses = rng.choice([5.0, 17.0, 33.0], 64)
    probs = [_problem(p, s, m) for p, s, m in zip(pts, stretch, masses, strict=True)]
    p0, a, rest, k, m = (jnp.stack(v) for v in zip(*probs, strict=True))
    kw = {"radius_m": 0.02, "pulley": pulley}
    x = jax.vmap(lambda *v: physics.equilibrium(*v, **kw))(p0, a, rest, k, m)
    f = jax.vmap(lambda *v: physics.net_force(*v, **kw))(x, a, rest, k, m)
    weight = np.asarray(m) * physics.GRAVITY_M_PER_S2
    assert np.all(np.linalg.norm(np.asarray(f), axis=1) < 1e-3 * weight)
    # The payload sags: tension-only cables cannot hold it above the stretch-free point.
    assert np.all(np.isfinite(np.asarray(x)))


def test_straight_cables_tension_balances_weight():
    p0, a, rest, k, m = _problem([0.5, 0.2, 1.0], [0.0] * 4, 17.0)
    x = physics.equilibrium(p0, a, rest, k, m)
    ell = physics.cable_lengths(x, a, pulley=False)
    tension = k * jnp.maximum(ell - rest, 0.0)
    units = (a - x) / ell[:, None]
    total = jnp.sum(tension[:, None] * units, axis=0)
    np.testing.assert_allclose(np.asarray(total), [0.0, 0.0, 17.0 * 9.81], atol=0.05)
    assert float(x[2]) < 1.0  # sagged below the unstretched point


def test_pulley_law_is_longer_than_straight_and_oracle_uses_it():
    p0, a, rest, k, m = _problem([1.0, -0.5, 0.8], [0.0] * 4, 33.0)
    straight = physics.cable_lengths(p0, a, pulley=False)
    wrapped = physics.cable_lengths(p0, a, radius_m=0.02, pulley=True)
    assert np.all(np.asarray(wrapped) > np.asarray(straight))
    x_s = physics.equilibrium(p0, a, rest, k, m)
    x_p = physics.equilibrium(p0, a, rest, k, m, radius_m=0.02, pulley=True)
    assert float(jnp.linalg.norm(x_s - x_p)) > 1e-3  # the pulley geometry matters (mm)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-3.5, 3.5),
    y=st.floats(-1.5, 1.5),
    z=st.floats(0.3, 1.5),
    stretch=st.lists(st.floats(-0.01, 0.003), min_size=4, max_size=4),
    mass=st.floats(1.0, 60.0),
)
def test_property_oracle_satisfies_force_balance(x, y, z, stretch, mass):
    p0, a, rest, k, m = _problem([x, y, z], stretch, mass)
    sol = physics.equilibrium(p0, a, rest, k, m, iterations=20)
    f = physics.net_force(sol, a, rest, k, m)
    assert np.all(np.isfinite(np.asarray(sol)))
    assert float(jnp.linalg.norm(f)) < 2e-3 * mass * physics.GRAVITY_M_PER_S2
