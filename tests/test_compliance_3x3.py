"""Each mount's symmetric 3 x 3 compliance in identify (``--groups compliance_3x3``): the
layout, the physics along the cable, the refusals, and its recovery from the model's own rows."""

from __future__ import annotations

import types

import numpy as np
import pytest

K3 = "compliance_3x3_m_per_n"


def _sym(k: np.ndarray) -> np.ndarray:
    xx, yy, zz, xy, xz, yz = k
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


@pytest.mark.fast
def test_the_3x3_group_joins_the_layout_only_where_asked_for():
    import jax.numpy as jnp

    from cablecal.identify.params import deviations_of, make_layout, parse_priors
    from cablecal.identify.rigphysics import GROUP_CANDIDATES, parse_groups
    from cablecal.models.physics_values import Nominal

    assert parse_groups(["compliance_3x3"]) == (K3,)
    assert parse_groups(["compliance, compliance_3x3"]) == ("compliance_m_per_n", K3)
    assert (K3,) in GROUP_CANDIDATES  # auto tries it alone
    base = make_layout(4, (), parse_priors(None))
    assert K3 not in base.groups
    lay = make_layout(4, (), parse_priors(None), extra=(K3,))
    assert len(lay.names) == len(base.names) + 24
    assert lay.names[-6:] == tuple(f"{K3}[3].{k}" for k in ("xx", "yy", "zz", "xy", "xz", "yz"))
    assert lay.free[-24:].all() and np.all(lay.prior[-24:] == 1e-5)
    nom = Nominal(*(jnp.zeros(s) for s in ((4, 3), 3, (), (), (), 4)))
    dev = deviations_of(nom, 4, jnp.arange(len(lay.names), dtype=float))
    assert list(dev)[-1] == K3 and dev[K3].shape == (4, 6)
    np.testing.assert_array_equal(np.asarray(dev[K3])[0], np.arange(6) + len(base.names))


@pytest.mark.fast
def test_3x3_sets_that_the_sidecar_could_not_tell_apart_are_refused():
    from cablecal.errors import InputError
    from cablecal.identify.params import make_layout, parse_priors
    from cablecal.identify.rigphysics import rig_layout

    robot = types.SimpleNamespace(platform=None, n_cables=3, drum=None)
    clash = make_layout(3, (), parse_priors(None), extra=(K3,))  # 18 = 3 + 1 + 14 entries
    with pytest.raises(InputError, match="compliance_3x3 .* on 3 cables has as many entries"):
        rig_layout(robot, np.ones((2, 3)), clash)
    four = types.SimpleNamespace(platform=None, n_cables=4, drum=None)
    ok = make_layout(4, (), parse_priors(None), extra=(K3,))
    lay, notes = rig_layout(four, np.ones((2, 4)), ok)
    assert notes == [] and lay.n_free > 0
    with pytest.raises(InputError, match="point-mass robot only"):
        rig_layout(types.SimpleNamespace(platform=object(), n_cables=4, drum=None), None, lay)


@pytest.mark.fast
def test_the_compliance_along_the_cable_is_u_c_u():
    import jax
    import jax.numpy as jnp

    from cablecal.models.physics_values import mount_compliance_m_per_n

    rng = np.random.default_rng(0)
    anchors = rng.normal(size=(4, 3)) * 3.0
    point = np.array([0.2, -0.1, 0.5])
    k = rng.normal(size=(4, 6)) * 1e-6
    k[:, :3] = np.abs(k[:, :3]) + 3e-6  # positive along every direction
    with jax.enable_x64(True):
        tv = {"anchors_m": jnp.asarray(anchors), "compliance_3x3": jnp.asarray(k)}
        got = np.asarray(mount_compliance_m_per_n(tv, jnp.asarray(point)))
        tv["compliance_m_per_n"] = jnp.full(4, 1e-6)
        both = np.asarray(mount_compliance_m_per_n(tv, jnp.asarray(point)))
        neg = {"anchors_m": jnp.asarray(anchors), "compliance_3x3": -jnp.asarray(k)}
        stiffer = np.asarray(mount_compliance_m_per_n(neg, jnp.asarray(point)))
    u = anchors - point
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    want = np.array([u[i] @ _sym(k[i]) @ u[i] for i in range(4)])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    np.testing.assert_allclose(both, want + 1e-6, rtol=1e-12)
    np.testing.assert_allclose(stiffer, -want, rtol=1e-12)  # < 0: stiffer than EA that way


@pytest.mark.fast
def test_an_isotropic_3x3_is_the_compliance_along_the_cable():
    """C = c I moves every row exactly as the compliance c along each cable does; a 3 x 3 of
    zeros adds nothing to the compliance along the cable."""
    import jax
    import jax.numpy as jnp

    from cablecal.models.physics import Physics, nominal_of, reached
    from cablecal.sim.config import load_robot
    from cablecal.sim.robot import command_lengths

    robot = load_robot("default")
    phys = Physics.of_config(robot)
    t = np.random.default_rng(1).uniform([-3, -1.2, 0.1], [3, 1.2, 1.1], (6, 3))
    c = np.array([2e-6, 3e-6, 1.5e-6, 2.5e-6])
    with jax.enable_x64(True):
        r = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), robot)
        dev = {k: jnp.asarray(v, jnp.float64) for k, v in phys.deviations.items()}
        tt, m = jnp.asarray(t), jnp.full(6, 33.0)
        args = (tt, command_lengths(r, tt), m)
        run = jax.jit(lambda d: reached(nominal_of(r), d, *args))  # one program for all four
        iso = np.zeros((4, 6))
        iso[:, :3] = c[:, None]
        both = lambda cc, kk: dev | {"compliance_m_per_n": jnp.asarray(cc), K3: jnp.asarray(kk)}  # noqa: E731
        rigid = np.asarray(run(both(np.zeros(4), np.zeros((4, 6)))))
        a = np.asarray(run(both(np.zeros(4), iso)))
        b = np.asarray(run(both(c, np.zeros((4, 6)))))
        zero = np.asarray(run(both(c, iso - iso)))
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert np.abs(a - rigid).max() > 1e-4  # the compliance moves the rows (> 0.1 mm)
    np.testing.assert_allclose(zero, b, atol=1e-12)


def _rows_3x3(tmp_path, k: np.ndarray, rows: int, noise_m: float = 0.0) -> list:
    """Rows of the default robot whose mounts have the 3 x 3 compliances ``k`` (n, 6), at 17
    and 33 kg, from its float64 physics (tracker noise ``noise_m`` per axis)."""
    import jax
    import jax.numpy as jnp

    from cablecal.data.dataset import Dataset, make_meta, write_dataset
    from cablecal.models.physics import Physics, nominal_of, reached
    from cablecal.sim.config import load_robot
    from cablecal.sim.robot import command_lengths

    robot = load_robot("default")
    phys = Physics.of_config(robot)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    paths = []
    for kg in (17.0, 33.0):
        t = rng.uniform(lo + 0.1, hi - 0.1, (rows, 3))
        with jax.enable_x64(True):
            r = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), robot)
            dev = {kk: jnp.asarray(v, jnp.float64) for kk, v in phys.deviations.items()}
            if np.any(k):
                dev[K3] = jnp.asarray(k)
            tt = jnp.asarray(t)
            x = reached(nominal_of(r), dev, tt, command_lengths(r, tt), jnp.full(rows, kg))
        x = np.asarray(x) + rng.normal(0.0, noise_m, (rows, 3))
        p = tmp_path / f"k3_{kg:g}kg.csv"
        write_dataset(p, Dataset(t, x, np.full(rows, kg)), make_meta(kind="synthetic"))
        paths.append(p)
    return paths


TRUTH = np.array(
    [
        [4e-6, 2e-6, 6e-6, 1e-6, 0.0, -1e-6],
        [3e-6, 5e-6, 2e-6, 0.0, 1e-6, 0.0],
        [6e-6, 3e-6, 4e-6, -1e-6, 0.0, 1e-6],
        [2e-6, 4e-6, 5e-6, 0.0, -1e-6, 0.0],
    ]
)


@pytest.mark.slow
def test_identify_recovers_the_3x3_compliance(tmp_path):
    """Noise-free rows of the default robot with 3 x 3 mount compliances, 64 rows at each of
    two payloads: ``--groups compliance_3x3`` recovers what the rows determine of them, each
    cable's compliance along its cable at the workspace centre within 5 %, and the physics
    alone reaches the rows to 0.02 mm, against over 0.04 mm without the group."""
    from cablecal.identify.run import identify_robot

    paths = _rows_3x3(tmp_path, TRUTH, rows=64)
    kw = dict(config="default", frame="none", folds=0)
    rep = identify_robot(paths, out=tmp_path / "k.toml", groups=["compliance_3x3"], **kw)
    est = {p["name"]: p["estimate"] for p in rep["parameters"]}
    got = np.array([[est[f"{K3}[{i}].{k}"] for k in ("xx", "yy", "zz", "xy", "xz", "yz")]
                    for i in range(4)])  # fmt: skip
    from cablecal.sim.config import load_robot

    robot = load_robot("default")
    centre = 0.5 * (np.asarray(robot.workspace_lo_m) + np.asarray(robot.workspace_hi_m))
    u = np.asarray(robot.anchors_m) - centre
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    along = lambda kk: np.array([u[i] @ _sym(kk[i]) @ u[i] for i in range(4)])  # noqa: E731
    assert np.abs(along(got) / along(TRUTH) - 1).max() < 0.05
    assert rep["metrics"]["fit"]["physics"]["mae_mm"] < 0.02
    plain = identify_robot(paths, out=tmp_path / "p.toml", **kw)
    assert plain["metrics"]["fit"]["physics"]["mae_mm"] > 0.04


@pytest.mark.slow
def test_auto_keeps_the_3x3_out_of_a_robot_without_it(tmp_path):
    """The default robot with rigid mounts (rows with 20 um tracker noise): ``--groups auto``
    (2 CV folds) keeps no rig group."""
    from cablecal.identify.run import identify_robot

    paths = _rows_3x3(tmp_path, np.zeros((4, 6)), rows=40, noise_m=2e-5)
    rep = identify_robot(paths, config="default", out=tmp_path / "a.toml", frame="none",
                         folds=2, groups="auto")  # fmt: skip
    auto = rep["groups_auto"]
    assert auto["chosen"] == []
    assert [K3] in [c["groups"] for c in auto["candidates"]]
