"""Mount compliance and multi-layer drums (cablecal.sim.rig) in the config, the oracle, the
settle and the identified physics."""

from __future__ import annotations

import numpy as np
import pytest

from cablecal.errors import ConfigError

RIG = {
    "anchor_compliance_m_per_n": [2.0e-6, 3.0e-6, 1.5e-6, 2.5e-6],
    "frame_compliance_m_per_n": 1.0e-6,
}
DRUM = {"changeover_m": [3.0, 3.4, 3.2, 3.6], "layer_m": 1.5, "step": 0.002}


def rig_config(compliance: bool = True, drum: bool = True, **drum_keys: object) -> dict:
    import tomllib

    from cablecal.sim.config import resolve_config

    cfg = tomllib.loads(resolve_config("default").read_text())
    cfg["name"] = "rig"
    if compliance:
        cfg["errors"] |= RIG
    if drum:
        cfg["drum"] = DRUM | drum_keys
    return cfg


@pytest.mark.fast
def test_absent_keys_keep_the_canonical_config():
    from cablecal.sim.config import load_robot, robot_from_dict

    base = load_robot("default")
    cfg = rig_config(compliance=False, drum=False)
    cfg["name"] = "default"
    same = robot_from_dict(cfg)
    assert same.config_json == base.config_json and same.config_hash == base.config_hash
    assert same.drum is None and same.errors.compliance_m_per_n is None
    rig = robot_from_dict(rig_config())
    assert rig.errors.compliance_m_per_n == pytest.approx((3e-6, 4e-6, 2.5e-6, 3.5e-6))
    assert rig.drum == ((3.0, 3.4, 3.2, 3.6), (0.002,) * 4, 1.5, 0.0)


@pytest.mark.fast
@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("errors", "anchor_compliance_m_per_n", [1e-6, 1e-6], "must have 4 numbers"),
        ("errors", "frame_compliance_m_per_n", -1e-6, "must be >= 0"),
        ("drum", "layer_m", 0.1, "must be >= 0.5 m"),
        ("drum", "step", [0.1, 0.2], "must have 4 numbers"),
        ("drum", "colour", 1, "unknown key 'drum.colour'"),
    ],
)
def test_bad_rig_keys_are_refused(section, key, value, message):
    from cablecal.sim.config import robot_from_dict

    cfg = rig_config()
    cfg[section][key] = value
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        robot_from_dict(cfg)


def test_layer_length_is_a_staircase_of_ramps():
    import jax.numpy as jnp

    from cablecal.sim.rig import layer_length_m

    L = jnp.array([[2.0, 3.5, 5.0, 8.0]])
    got = np.asarray(layer_length_m(L, jnp.full(4, 3.0), jnp.full(4, 0.01), 1.5))
    want = 0.01 * np.array([0.0, 0.5, 2.0 + 0.5, 5.0 + 3.5 + 2.0 + 0.5])
    np.testing.assert_allclose(got[0], want, atol=1e-7)
    smooth = np.asarray(layer_length_m(L, jnp.full(4, 3.0), jnp.full(4, 0.01), 1.5, 0.05))
    assert np.all(smooth >= got - 1e-9) and np.max(smooth - got) < 0.01 * 0.05


def test_series_spring_equals_compliant_anchors_by_energy_minimisation():
    """The oracle with the series stiffness against an independent SciPy minimisation over
    the payload AND each anchor's displacement (an isotropic mount spring of compliance c):
    the same rest point, and each anchor moved by c T along its cable."""
    import jax
    from scipy.optimize import minimize

    from cablecal.sim.oracle import equilibrium
    from cablecal.sim.rig import series_stiffness

    a = np.array([[-4.0, -1.5, 3.0], [4.0, -1.5, 3.0], [4.0, 1.5, 3.0], [-4.0, 1.5, 3.0]])
    c = np.array([3e-6, 4e-6, 2.5e-6, 3.5e-6])
    ea, mass = 6.0e4, 33.0
    x_cmd = np.array([1.2, -0.4, 1.1])
    rest = np.linalg.norm(a - x_cmd, axis=1) - 2e-3
    with jax.enable_x64(True):
        k = series_stiffness(rest, ea, c)
        x = np.asarray(equilibrium(x_cmd, a, rest, k, np.float64(mass), iterations=30))

    def energy(v: np.ndarray) -> float:
        p, d = v[:3], v[3:].reshape(4, 3)
        stretch = np.maximum(np.linalg.norm(p - a - d, axis=1) - rest, 0.0)
        cable = 0.5 * np.sum(ea / rest * stretch**2)
        return cable + np.sum(d**2 / (2 * c[:, None])) + mass * 9.81 * p[2]

    sol = minimize(energy, np.concatenate([x_cmd, np.zeros(12)]), method="BFGS", tol=1e-14)
    p, d = sol.x[:3], sol.x[3:].reshape(4, 3)
    assert np.abs(p - x).max() < 2e-7
    u = (p - a) / np.linalg.norm(p - a, axis=1)[:, None]
    tension = k * (np.linalg.norm(x - a, axis=1) - rest)
    np.testing.assert_allclose(d, (c * tension)[:, None] * u, atol=2e-7)
    # and the compliance matters: the rigid frame's point is 10x further than that
    with jax.enable_x64(True):
        rigid = np.asarray(equilibrium(x_cmd, a, rest, ea / rest, np.float64(mass), iterations=30))
    assert np.abs(rigid - x).max() > 1e-4


@pytest.mark.slow
def test_settle_agrees_with_the_oracle_on_a_compliant_layered_rig():
    """simulate's MJX settle against the float64 oracle of the same worlds (10 um)."""
    from cablecal.sim import settle, statics
    from cablecal.sim.config import load_robot, robot_from_dict
    from cablecal.sim.sampling import sample_targets

    rig = robot_from_dict(rig_config())
    t = sample_targets(rig.workspace_lo_m, rig.workspace_hi_m, 32, "uniform", seed=3)
    res = settle.reach(rig, t, 33.0, seed=1, noise=False)
    assert res.settled.all()
    oracle = statics.oracle_reach(rig, t, 33.0, seed=1)
    assert np.linalg.norm(res.measured_m - oracle, axis=1).max() < 1e-5
    rigid = statics.oracle_reach(load_robot("default"), t, 33.0, seed=1)
    assert np.linalg.norm(oracle - rigid, axis=1).max() > 5e-3  # the effects are mm to cm
