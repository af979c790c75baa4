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


@pytest.mark.fast
def test_rig_groups_join_the_layout_only_where_asked_for():
    import jax.numpy as jnp

    from cablecal.identify.params import deviations_of, make_layout, parse_fix, parse_priors
    from cablecal.models.physics_values import Nominal

    base = make_layout(4, (), parse_priors(None))
    assert not any(g.startswith(("compliance", "drum")) for g in base.groups)
    extra = ("compliance_m_per_n", "drum_changeover_m", "drum_step")
    lay = make_layout(4, (), parse_priors(None), extra=extra)
    assert len(lay.names) == len(base.names) + 4 + 4 + 4 + 10
    assert not lay.free[[g == "drum_geometry" for g in lay.groups]].any()
    nom = Nominal(*(jnp.zeros(s) for s in ((4, 3), 3, (), (), (), 4)))
    dev = deviations_of(nom, 4, jnp.arange(len(lay.names), dtype=float))
    assert list(dev)[-4:] == [*extra, "drum_geometry"] and dev["drum_geometry"].shape == (10,)
    assert parse_fix(["drum_layers,compliance"]) == ("drum_changeover_m", "drum_step", extra[0])
    assert parse_fix(["frame_compliance"]) == ("frame_compliance_m_per_n",)


@pytest.mark.fast
def test_groups_are_checked():
    from cablecal.errors import InputError
    from cablecal.identify.rigphysics import parse_groups

    assert parse_groups("auto") == "auto"
    assert parse_groups(["drum, compliance"]) == (
        "compliance_m_per_n",
        "drum_changeover_m",
        "drum_step",
    )
    with pytest.raises(InputError, match="anchor_m: not a rig group"):
        parse_groups(["anchor"])


def _rig_rows(tmp_path, rows: int = 48) -> tuple[list, object]:
    """Noise-free rows of the compliant layered rig at 17 and 33 kg (its float64 physics)
    and the rig's nominal config (default + its [drum] 5 cm off, step 0)."""
    import jax
    import jax.numpy as jnp

    from cablecal.data.dataset import Dataset, make_meta, write_dataset
    from cablecal.models.physics import Physics, nominal_of, reached
    from cablecal.sim.config import resolve_config, robot_from_dict
    from cablecal.sim.robot import command_lengths

    rig = robot_from_dict(rig_config())
    phys = Physics.of_config(rig)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(rig.workspace_lo_m), np.asarray(rig.workspace_hi_m)
    paths = []
    for kg in (17.0, 33.0):
        t = rng.uniform(lo + 0.1, hi - 0.1, (rows, 3))
        with jax.enable_x64(True):
            r = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), rig)
            dev = {k: jnp.asarray(v, jnp.float64) for k, v in phys.deviations.items()}
            tt = jnp.asarray(t)
            x = reached(nominal_of(r), dev, tt, command_lengths(r, tt), jnp.full(rows, kg))
        p = tmp_path / f"rig_{kg:g}kg.csv"
        write_dataset(p, Dataset(t, np.asarray(x), np.full(rows, kg)), make_meta(kind="synthetic"))
        paths.append(p)
    change = [c + 0.05 for c in DRUM["changeover_m"]]
    cfg = tmp_path / "nominal.toml"
    text = resolve_config("default").read_text()
    cfg.write_text(f"{text}\n[drum]\nchangeover_m = {change}\nlayer_m = 1.5\n")
    return paths, cfg


def test_rig_groups_are_refused_where_they_cannot_be_identified(tmp_path):
    from cablecal.data.dataset import Dataset, make_meta, write_dataset
    from cablecal.errors import InputError
    from cablecal.identify.run import identify_robot
    from cablecal.sim.config import resolve_config

    t = np.random.default_rng(0).uniform([-3, -1, 0.1], [3, 1, 1.1], (12, 3))
    paths = [tmp_path / "d.csv"]
    write_dataset(paths[0], Dataset(t, t + 1e-3, np.full(12, 17.0)), make_meta(kind="synthetic"))
    cfg = tmp_path / "nominal.toml"
    cfg.write_text(
        resolve_config("default").read_text()
        + "\n[drum]\nchangeover_m = [3, 3, 3, 3]\nlayer_m = 1.5\n"
    )
    with pytest.raises(InputError, match=r"needs the config's \[drum\]"):
        identify_robot(paths, config="default", out=tmp_path / "o.toml", groups=["drum_layers"])
    assert not (tmp_path / "o.toml").exists()


@pytest.mark.fast
def test_a_winch_that_crosses_no_change_over_is_held_with_a_warning():
    from cablecal.identify.params import make_layout, parse_priors
    from cablecal.identify.rigphysics import rig_layout, undetermined
    from cablecal.sim.config import robot_from_dict

    rig = robot_from_dict(rig_config())
    lay = make_layout(4, (), parse_priors(None), extra=("drum_changeover_m", "drum_step"))
    lengths = np.array([[2.0, 4.0, 2.5, 4.0], [2.9, 5.0, 3.1, 6.0]])  # winches 0, 2: below
    out, notes = rig_layout(rig, lengths, lay)
    held = [n for n, f in zip(out.names, out.free, strict=True) if n.startswith("drum") and not f]
    assert [h for h in held if not h.startswith("drum_geometry")] == [
        "drum_changeover_m[0]", "drum_changeover_m[2]", "drum_step[0]", "drum_step[2]"
    ]  # fmt: skip
    assert len(notes) == 2 and "winch 0" in notes[0] and "drum_layers" in notes[0]
    geo = out.start[[g == "drum_geometry" for g in out.groups]]
    np.testing.assert_allclose(geo, [3.0, 3.4, 3.2, 3.6, 0.002, 0.002, 0.002, 0.002, 1.5, 0.0])
    table = [{"group": "compliance_m_per_n", "free": True, "se": 0.9e-5, "prior_sigma": 1e-5}]
    assert undetermined(table, ("compliance_m_per_n",)) == ["compliance_m_per_n"]
    table[0]["se"] = 1e-7
    assert undetermined(table, ("compliance_m_per_n",)) == []


@pytest.mark.slow
def test_identify_recovers_compliance_and_change_overs(tmp_path):
    """Noise-free rows of the rig at two payloads: identify with the rig groups recovers
    each mount's compliance within 2 % and each change-over within 2 mm."""
    from cablecal.identify.run import identify_robot

    paths, cfg = _rig_rows(tmp_path, rows=64)
    rep = identify_robot(paths, config=cfg, out=tmp_path / "r.toml", frame="none", folds=0,
                         groups=["compliance,drum_layers"])  # fmt: skip
    est = {p["name"]: p["estimate"] for p in rep["parameters"]}
    truth = np.array(RIG["anchor_compliance_m_per_n"]) + RIG["frame_compliance_m_per_n"]
    got = np.array([est[f"compliance_m_per_n[{i}]"] for i in range(4)])
    assert np.abs(got / truth - 1).max() < 0.02
    change = np.array([est[f"drum_changeover_m[{i}]"] for i in range(4)])
    assert np.abs(change - DRUM["changeover_m"]).max() < 2e-3


@pytest.mark.fast
def test_a_compliance_whose_solve_fails_is_held_at_its_prior(tmp_path):
    import json

    from cablecal.errors import NumericalError
    from cablecal.identify.rigphysics import identify_groups

    calls = []

    def each(*, extra, out, fix):
        calls.append(fix)
        if "compliance_m_per_n" not in fix:
            raise NumericalError("the solve did not converge in 126 iterations")
        out.with_name(out.name + ".json").write_text(json.dumps({"warnings": []}))
        return {"parameters": [], "warnings": []}

    rep = identify_groups(
        each, ["compliance,drum_layers"], out=tmp_path / "r.toml", folds=5, fix=()
    )
    assert calls == [(), ("compliance_m_per_n",)]
    assert rep["warnings"][0].startswith("compliance_m_per_n: the data do not determine it")
    side = json.loads((tmp_path / "r.toml.json").read_text())
    assert side["warnings"] == rep["warnings"]


@pytest.mark.fast
def test_payload_response_at_matching_targets():
    """The measured response between payloads at the same targets against what the physics'
    residual leaves of it: a physics that predicts half of a 2 mm shift explains half."""
    from cablecal.identify.response import matched_pairs, payload_response

    t = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]])
    target = np.concatenate([t, t[[3, 1, 0, 2]], t[[0]]])  # 33 kg: other order, a repeat
    kg = np.array([17.0] * 5 + [33.0] * 5)
    ij = matched_pairs(target, kg, 17.0, 33.0)
    assert sorted(map(tuple, ij)) == [(0, 7), (1, 6), (2, 8), (3, 5)]
    meas = target.copy()
    meas[kg == 33.0, 2] -= 2e-3  # 2 mm down at 33 kg
    resid = np.zeros_like(target)
    resid[kg == 33.0, 2] = -1e-3  # the physics predicts 1 mm of it
    (row,) = payload_response(target, meas, resid, kg, held_out_m=2 * resid)
    assert row["matched_targets"] == 4 and (row["from_kg"], row["to_kg"]) == (17.0, 33.0)
    assert row["response_mae_mm"] == pytest.approx(2.0 / 3)  # per axis
    assert row["mean_shift_mm"] == pytest.approx(2.0)
    assert row["mean_shift_left_mm"] == pytest.approx(1.0)
    assert row["explained_share"] == pytest.approx(0.5)
    assert row["cv_explained_share"] == pytest.approx(0.0)
    assert payload_response(target, meas, resid, np.full(10, 17.0)) is None


@pytest.mark.fast
def test_regions_split_keeps_the_rig_groups():
    """The layout of a region split carries the one-frame layout's rig groups, with the
    drum's nominal start and the winches that cross no change-over held."""
    from types import SimpleNamespace

    from cablecal.identify.params import make_layout, parse_priors
    from cablecal.identify.regions import split_layout
    from cablecal.sim.config import robot_from_dict

    rig = robot_from_dict(rig_config())
    extra = ("compliance_m_per_n", "drum_changeover_m", "drum_step")
    one = make_layout(4, (), parse_priors(None), extra=extra)
    rows = SimpleNamespace(lengths_m=np.array([[2.0, 4.0, 2.5, 4.0], [2.9, 5.0, 3.1, 6.0]]))
    start = SimpleNamespace(labels=["region0", "region1"], default="region0")
    lay = split_layout(rig, rows, one, start, False, (), parse_priors(None))
    assert lay.shapes["station_frame"] == (2, 7) and all(g in lay.shapes for g in extra)
    free = dict(zip(lay.names, lay.free, strict=True))
    assert not free["frame.tx"] and free["station_frame[region1].tx"]
    assert free["compliance_m_per_n[0]"] and free["drum_step[1]"] and not free["drum_step[0]"]
    geo = lay.start[[g == "drum_geometry" for g in lay.groups]]
    np.testing.assert_allclose(geo[:4], DRUM["changeover_m"])


@pytest.mark.fast
def test_groups_with_an_init_are_freed_from_it(tmp_path):
    """``--init ROBOT --groups compliance``: the rig group joins the init's layout free, from
    0 where the init has none; ``--free auto`` tries EA with an init's compliance."""
    from cablecal.data.dataset import Dataset, make_meta, write_dataset
    from cablecal.identify.refit import FREE_CANDIDATES, free_candidates
    from cablecal.identify.run import _init_options
    from cablecal.identify.workflow import setup

    phys, held, frame = _init_options("default", ["ea"], None, (), "fit", None,
                                      ("compliance_m_per_n",))  # fmt: skip
    assert "compliance_m_per_n" not in held and "ea_rel" not in held and "anchor_m" in held
    t = np.random.default_rng(0).uniform([-3, -1, 0.1], [3, 1, 1.1], (12, 3))
    path = tmp_path / "d.csv"
    write_dataset(path, Dataset(t, t + 1e-3, np.full(12, 33.0)), make_meta(kind="synthetic"))
    _, _, layouts, _, _ = setup("default", [path], fix=held, priors=None, frame=frame,
                                init=phys, extra=("compliance_m_per_n",))  # fmt: skip
    lay = layouts[""]
    at = [i for i, g in enumerate(lay.groups) if g == "compliance_m_per_n"]
    assert len(at) == 4 and lay.free[at].all() and not lay.start[at].any()
    assert free_candidates(phys.deviations) == FREE_CANDIDATES
    with_c = free_candidates({"ea_rel": 0.0, "compliance_m_per_n": np.zeros(4)})
    assert with_c[3:] == (("ea_rel", "compliance_m_per_n"),
                          ("ea_rel", "frame", "compliance_m_per_n"))  # fmt: skip


@pytest.mark.slow
def test_compliance_of_one_payload_and_little_tension_variation_is_held(tmp_path):
    """One payload at targets 2 cm apart (the tensions barely vary): each mount's compliance
    keeps its prior, so it is held there with a warning naming it, and the robot identified
    again without it (58 s of CPU: two solves' programs with the rig groups)."""
    from cablecal.data.dataset import Dataset, make_meta, write_dataset
    from cablecal.identify.run import identify_robot

    rng = np.random.default_rng(1)
    t = np.array([0.2, -0.1, 0.6]) + rng.uniform(-0.01, 0.01, (12, 3))
    meas = t + np.array([0.0, 0.0, -3e-3]) + rng.normal(0.0, 2e-5, t.shape)
    path = tmp_path / "one.csv"
    write_dataset(path, Dataset(t, meas, np.full(12, 17.0)), make_meta(kind="synthetic"))
    fix = ["anchor", "winch_scale", "curve", "attach", "pulley", "weight"]
    rep = identify_robot([path], config="default", out=tmp_path / "r.toml", frame="none",
                         folds=0, groups=["compliance"], fix=fix)  # fmt: skip
    assert rep["warnings"][0].startswith("compliance_m_per_n: the data do not determine it")
    rows = [p for p in rep["parameters"] if p["group"] == "compliance_m_per_n"]
    assert len(rows) == 4 and not any(p["free"] for p in rows)
    assert all(p["estimate"] == 0.0 for p in rows)
