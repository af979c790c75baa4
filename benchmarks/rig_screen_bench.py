"""Screen candidate physics for an identified robot before building them: a linearised score test.

At the identified robot (``identify``'s TOML and its sidecar: deviations, frames, regions) each
row's position residual ``measured (robot frame) - reached`` is regressed onto the Jacobian
columns of the parameters ``identify`` already frees (the winches, anchors, EA, pulley,
attachment offset, each region's frame) plus those of one candidate group; the step is fitted on
half of the targets (both payloads of a target in the same half; Huber weights of the residual)
and the per-axis MAE of the linearised residual scored on the other half, both ways, over three
random halvings. A candidate's *gain* is the held-out MAE without it minus with it (mm): what one
Gauss-Newton step of the candidate could remove of the residual on rows it did not see. Smooth
fields of the target (polynomials per axis, shared or per payload) bound what any smooth effect
could explain.

Candidates (the columns of ``reached`` in float64 by forward-mode differentiation, or built from
them): a per-cable EA, a cubic winch term, a piecewise-linear winch (hinges at five quantiles of
each winch's commanded length), a 3 x 3 mount compliance (symmetric, 6 per mount: the mount yields
``C f`` under the cable's pull; along the cable ``u^T C u``, the ``compliance_3x3`` group of
``identify``), the isotropic mount compliance (``compliance``), a tension-proportional homing, a
winch scale and homing per payload, a tracker scale per axis and a full affine tracker frame
(built on the targets: columns built on the measured points would carry the residual itself), a
frame per file (and per file and region), a single drum change-over (hinge or step) per winch at
the best of 19 places.

  python benchmarks/rig_screen_bench.py ROBOT.toml real_17kg.csv real_33kg.csv --json out.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
jax.config.update("jax_enable_x64", True)

from cablecal.identify.rows import load_rows  # noqa: E402
from cablecal.models.physics import load_physics, nominal_of  # noqa: E402
from cablecal.models.physics_values import paid_out_m, true_values  # noqa: E402
from cablecal.sim.catenary import cable_force  # noqa: E402
from cablecal.sim.catenary_oracle import equilibrium  # noqa: E402

BASE = ("anchor_m", "winch_scale", "winch_homing_m", "winch_curve", "ea_rel", "attach_offset_m")
BASE += ("pulley_radius_m",)
PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def jacobians(toml: Path, files: list[Path]) -> dict[str, np.ndarray]:
    """Residuals, the Jacobian of ``reached`` in the base groups and the physical candidates,
    the model's cable tensions and directions at the identified robot."""
    phys, _ = load_physics(toml)
    robot, nom = phys.robot, nominal_of(phys.robot)
    rows = load_rows(list(files), robot)
    n = robot.n_cables
    labels = (
        phys.regions.label_of(rows.measured_m)
        if phys.regions is not None
        else np.array(["one"] * len(rows))
    )
    meas = phys.robot_frame_m(rows.measured_m)
    target, lengths, mass = (
        jnp.asarray(a) for a in (rows.target_m, rows.lengths_m, rows.payload_kg)
    )
    dev0 = {k: jnp.asarray(v, jnp.float64) for k, v in phys.deviations.items()}
    ref = nom.winch_reference_m
    knots = jnp.asarray(
        np.quantile(np.asarray(rows.lengths_m), [0.2, 0.35, 0.5, 0.65, 0.8], axis=0)
    )
    tv0 = true_values(nom, dev0)
    start = target + jnp.asarray(nom.attach_offset_m)

    def solve(anchors, rest, ea, tv):
        one = lambda x0, lr, m: equilibrium(  # noqa: E731
            x0, anchors, lr, ea, tv["weight_n_per_m"], m, tv["pulley_radius_m"]
        )
        return jax.vmap(one)(start, rest, mass)

    rest0 = paid_out_m(tv0, ref, lengths)
    x0 = jax.jit(lambda: solve(tv0["anchors_m"], rest0, tv0["ea_n"], tv0))()

    def tensions(x, lr):
        f = lambda a, ll: cable_force(  # noqa: E731
            x, a, ll, tv0["ea_n"], tv0["weight_n_per_m"], tv0["pulley_radius_m"]
        )
        return jnp.linalg.norm(jax.vmap(f)(tv0["anchors_m"], lr), axis=-1)

    t0 = jax.lax.stop_gradient(jax.jit(jax.vmap(tensions))(x0, rest0))  # (N, n) N
    extra = {"ea_cable": (n,), "cubic": (n,), "knots": (5, n), "homing_t": (n,)}
    extra |= {"scale_payload": (n,), "homing_payload": (n,)}

    def predict(base, ex):
        tv = true_values(nom, dev0 | base)
        d = lengths - ref
        rest = paid_out_m(tv, ref, lengths) + ex["cubic"] * d**3
        rest = rest + jnp.sum(ex["knots"][None] * jnp.maximum(lengths[:, None] - knots[None], 0), 1)
        rest = rest + ex["homing_t"] * t0 * 1e-3
        rel = (mass[:, None] - jnp.mean(mass)) / jnp.maximum(jnp.std(mass), 1e-9)
        rest = rest + ex["scale_payload"] * lengths * rel + ex["homing_payload"] * rel
        ea = tv["ea_n"] * jnp.exp(ex["ea_cable"])
        return solve(tv["anchors_m"], rest, ea, tv) - tv["attach_offset_m"]

    keys = [("b", k) for k in BASE] + [("e", k) for k in extra]
    shapes = {("b", k): tuple(np.shape(dev0[k])) for k in BASE} | {
        ("e", k): extra[k] for k in extra
    }
    sizes = {k: int(np.prod(s, dtype=int)) for k, s in shapes.items()}

    def flat(v):
        i, b, e = 0, {}, {}
        for k in keys:
            (b if k[0] == "b" else e)[k[1]] = v[i : i + sizes[k]].reshape(shapes[k])
            i += sizes[k]
        return predict(b, e)

    v0 = jnp.concatenate(
        [jnp.ravel(dev0[k]) for k in BASE] + [jnp.zeros(sizes[("e", k)]) for k in extra]
    )
    pred = np.asarray(jax.jit(flat)(v0))
    jac = np.asarray(jax.jit(jax.jacfwd(flat))(v0))  # (N, 3, P)
    groups = np.concatenate([[k[1]] * sizes[k] for k in keys])
    u = np.asarray(tv0["anchors_m"])[None] - np.asarray(x0)[:, None]
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return {
        "residual": meas - pred, "jac": jac, "groups": groups, "labels": labels,
        "tension": np.asarray(t0), "u": u, "target": rows.target_m, "payload": rows.payload_kg,
        "lengths": rows.lengths_m,
    }  # fmt: skip


class Screen:
    """The held-out score of column sets added to the base columns."""

    def __init__(self, d: dict[str, np.ndarray], halvings: int = 3):
        self.d, self.r = d, d["residual"]
        n = len(self.r)
        sigma = 1.4826 * np.median(np.abs(self.r))
        self.w = np.minimum(1.0, 1.345 * sigma / np.maximum(np.abs(self.r), 1e-12))
        self.key = np.unique(np.round(d["target"], 4), axis=0, return_inverse=True)[1].ravel()
        self.halvings = halvings
        self.c = d["target"] - d["target"].mean(0)
        frames = []
        for i, lab in enumerate(np.unique(d["labels"])):
            frames += self._frame(d["labels"] == lab, scale=i > 0)
        self.frames = np.stack(frames, -1)
        cols = [-self.col(g) for g in BASE]
        self.base = np.concatenate([*cols, self.frames], -1)
        self.n = n
        self.none = self.score(None)

    def col(self, group: str) -> np.ndarray:
        return self.d["jac"][:, :, self.d["groups"] == group]

    def _frame(self, mask: np.ndarray, scale: bool) -> list[np.ndarray]:
        n, out = len(mask), []
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1.0
            out.append(np.cross(e, self.c))
        for k in range(3):
            t = np.zeros((n, 3))
            t[:, k] = 1.0
            out.append(t)
        if scale:
            out.append(self.c.copy())
        return [np.where(mask[:, None], x, 0.0) for x in out]

    def score(self, extra: np.ndarray | None) -> float:
        a = self.base if extra is None else np.concatenate([self.base, extra], -1)
        out = []
        for s in range(self.halvings):
            half = np.random.default_rng(s).integers(0, 2, self.key.max() + 1)[self.key]
            for f in (0, 1):
                tr, te = half != f, half == f
                aw = (a[tr] * np.sqrt(self.w[tr])[:, :, None]).reshape(-1, a.shape[-1])
                bw = (self.r[tr] * np.sqrt(self.w[tr])).reshape(-1)
                sc = np.linalg.norm(aw, axis=0) + 1e-30
                an = aw / sc
                lam = 1e-8 * np.trace(an.T @ an)
                step = np.linalg.solve(an.T @ an + lam * np.eye(an.shape[1]), an.T @ bw) / sc
                out.append(np.abs(self.r[te] - a[te] @ step).mean() * 1e3)
        return float(np.mean(out))

    def gain(self, extra: np.ndarray) -> float:
        return self.none - self.score(extra)


def candidates(s: Screen) -> dict[str, np.ndarray]:
    d, n = s.d, s.n
    ja = s.col("anchor_m").reshape(n, 3, -1, 3)  # (N, 3, cable, axis)
    force = -d["tension"][:, :, None] * d["u"] * 1e-3  # on each mount, kN
    sym = []
    for i in range(ja.shape[2]):
        for j, k in PAIRS:
            disp = np.zeros((n, 3))
            disp[:, j] += force[:, i, k]
            if j != k:
                disp[:, k] += force[:, i, j]
            sym.append(-np.einsum("nab,nb->na", ja[:, :, i], disp))
    iso = [-np.einsum("nab,nb->na", ja[:, :, i], force[:, i]) for i in range(ja.shape[2])]
    jh, along = s.col("winch_homing_m"), []  # u^T C u of tension in series: a length per newton
    for i in range(jh.shape[-1]):
        for j, k in PAIRS:
            fac = (1.0 if j == k else 2.0) * d["u"][:, i, j] * d["u"][:, i, k]
            along.append(-jh[:, :, i] * (d["tension"][:, i] * 1e-3 * fac)[:, None])

    def axes(cols):
        out = []
        for k, j in cols:
            t = np.zeros((n, 3))
            t[:, k] = s.c[:, j]
            out.append(t)
        return np.stack(out, -1)

    m33 = d["payload"] > np.mean(d["payload"])
    per_file = np.stack([np.where(m33[:, None], f, 0.0) for f in np.moveaxis(s.frames, -1, 0)], -1)
    c = {
        "EA per cable": -s.col("ea_cable"),
        "winch cubic": -s.col("cubic"),
        "winch piecewise linear (5 knots)": -s.col("knots"),
        "mount 3x3 compliance (symmetric)": np.stack(sym, -1),
        "mount 3x3, along the cable (identify's compliance_3x3)": np.stack(along, -1),
        "mount compliance along the cable": np.stack(iso, -1),
        "homing proportional to tension": -s.col("homing_t"),
        "winch scale + homing per payload": -np.concatenate(
            [s.col("scale_payload"), s.col("homing_payload")], -1
        ),
        "tracker scale per axis": axes([(k, k) for k in range(3)]),
        "tracker affine": axes(list(itertools.product(range(3), repeat=2))),
        "frame per file": per_file[:, :, :6],
        "frame per file and region": per_file,
    }  # fmt: skip
    phys = [k for k in list(c)[:8] if "identify's" not in k]
    c["all physical above"] = np.concatenate([c[k] for k in phys], -1)
    x = (d["target"] - d["target"].mean(0)) / d["target"].std(0)
    rel = ((d["payload"] - d["payload"].mean()) / max(d["payload"].std(), 1e-9))[:, None, None]
    for deg in (3, 6):
        terms = [e for e in itertools.product(range(deg + 1), repeat=3) if 0 < sum(e) <= deg]
        cols = []
        for e in terms:
            f = x[:, 0] ** e[0] * x[:, 1] ** e[1] * x[:, 2] ** e[2]
            for k in range(3):
                t = np.zeros((n, 3))
                t[:, k] = f
                cols.append(t)
        field = np.stack(cols, -1)
        c[f"smooth field, degree {deg} (bound)"] = field
        c[f"smooth field, degree {deg} per payload (bound)"] = np.concatenate(
            [field, field * rel], -1
        )
    return c


def drum_scan(s: Screen) -> list[dict]:
    """One change-over per winch (a hinge, or a step of length) at the best of 19 places."""
    out, jh = [], s.col("winch_homing_m")
    for i in range(jh.shape[-1]):
        li = s.d["lengths"][:, i]
        grid = np.quantile(li, np.linspace(0.05, 0.95, 19))
        best = {}
        shapes = (
            ("hinge", lambda c, li=li: np.maximum(li - c, 0)),
            ("step", lambda c, li=li: li > c),
        )
        for kind, f in shapes:
            g = [s.gain((-jh[:, :, i] * f(c)[:, None])[:, :, None]) for c in grid]
            k = int(np.argmax(g))
            best[kind] = {"at_m": float(grid[k]), "gain_mm": g[k]}
        out.append({"winch": i, **best})
    return out


def structure(s: Screen) -> dict:
    """Where the residual is: per axis, by grid value, by the slackest cable's tension, and the
    two payloads' residuals at shared targets."""
    d, r = s.d, s.r
    t = d["target"]
    by = {}
    for name, k in (("x", 0), ("y", 1), ("z", 2)):
        vals = np.unique(np.round(t[:, k], 3))
        by[name] = {
            f"{v:+.2f}": float(np.abs(r[np.isclose(t[:, k], v, atol=1e-3)]).mean() * 1e3)
            for v in vals
        }
    tmin = d["tension"].min(1)
    bands = ((0, 1), (1, 20), (20, 50), (50, 100), (100, np.inf))
    slack = {}
    for lo, hi in bands:
        sel = (tmin >= lo) & (tmin < hi)
        slack[f"{lo}-{hi} N"] = [int(sel.sum()), float(np.abs(r[sel]).mean() * 1e3)]
    pay = d["payload"]
    lo, hi = pay < pay.mean(), pay > pay.mean()
    ia = {k: i for i, k in zip(np.flatnonzero(lo), s.key[lo], strict=True)}
    ib = {k: i for i, k in zip(np.flatnonzero(hi), s.key[hi], strict=True)}
    common = sorted(set(ia) & set(ib))
    a, b = r[[ia[k] for k in common]], r[[ib[k] for k in common]]
    return {
        "mae_axis_mm": (np.abs(r).mean(0) * 1e3).tolist(), "by_grid_mm": by,
        "by_min_tension": slack,
        "shared_targets": len(common),
        "common_part_mm": float(np.abs((a + b) / 2).mean() * 1e3),
        "payload_difference_half_mm": float(np.abs((a - b) / 2).mean() * 1e3),
        "corr_axis": [float(np.corrcoef(a[:, k], b[:, k])[0, 1]) for k in range(3)],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("robot", type=Path, help="identify's TOML (its .json sidecar beside it)")
    ap.add_argument("data", type=Path, nargs="+", help="the rows it was identified on")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    s = Screen(jacobians(args.robot, args.data))
    mae = np.abs(s.r).mean() * 1e3
    wall = time.perf_counter() - t0
    print(f"{len(s.r)} rows, in-sample MAE {mae:.3f} mm, held out {s.none:.3f} mm ({wall:.0f} s)")
    table = {}
    for name, cols in candidates(s).items():
        table[name] = {"columns": int(cols.shape[-1]), "gain_mm": s.gain(cols)}
        print(f"{name:48s} {cols.shape[-1]:4d} columns  gain {table[name]['gain_mm']:+.3f} mm")
    drums = drum_scan(s)
    for dr in drums:
        h, st = dr["hinge"], dr["step"]
        print(f"winch {dr['winch']}: one hinge {h['gain_mm']:+.3f} mm at {h['at_m']:.2f} m, "
              f"one step {st['gain_mm']:+.3f} mm at {st['at_m']:.2f} m")  # fmt: skip
    st = structure(s)
    print(json.dumps(st, indent=1))
    if args.json:
        doc = {"robot": str(args.robot), "held_out_mm": s.none, "candidates": table, "drum": drums}
        args.json.write_text(json.dumps(doc | {"structure": st}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
