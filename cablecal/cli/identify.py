"""The ``identify`` command: fit a robot config's physical parameters to measured datasets."""

from __future__ import annotations

import math
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from ._app import (
    JsonOpt,
    SeedOpt,
    app,
    command,
    emit,
    out_console,
    progress_bar,
    table,
    warn,
)


class Loss(str, Enum):
    l2 = "l2"
    huber = "huber"


class FrameMode(str, Enum):
    fit = "fit"
    none = "none"


def _display(row: dict[str, Any]) -> tuple[str, float, float, float, float]:
    """Unit, nominal, estimate, deviation and se in reading units (mm, ppm, mrad)."""
    unit, nom, est, se = row["unit"], row["nominal"], row["estimate"], row["se"]
    dev = est - nom
    if row["group"] == "winch_scale":
        return "ppm", nom * 1e6, est * 1e6, dev * 1e6, se * 1e6
    if row["group"] == "winch_curve":  # mm of rest length per m^2 of commanded change
        return "mm/m2", nom * 1e3, est * 1e3, dev * 1e3, se * 1e3
    if unit == "m":
        return "mm", nom * 1e3, est * 1e3, dev * 1e3, se * 1e3
    if unit == "rad":
        return "mrad", nom * 1e3, est * 1e3, dev * 1e3, se * 1e3
    return unit, nom, est, dev, se


def _render(r: dict[str, Any]) -> None:
    rows = []
    for p in r["parameters"]:
        if not p["free"]:
            continue
        unit, nom, est, dev, se = _display(p)
        sigma = p["prior_sigma"]
        prior = "flat" if sigma is None or not math.isfinite(sigma) else f"{sigma:g}"
        rows.append([p["name"], unit, nom, est, dev, se, prior])
    table(
        f"identified parameters ({r['rows']} rows, sigma {r['sigma_mm']:.4f} mm, "
        f"{r['iterations']} iterations)",
        ["parameter", "unit", "nominal", "estimate", "deviation", "se", "prior 1 sigma"],
        rows,
    )
    keys = ["mae_mm", "euclid_mm", "p95_mm", "max_mm", "mae_x_mm", "mae_y_mm", "mae_z_mm"]
    mrows = []
    for split in ("fit", "cv"):
        block = r["metrics"].get(split)
        if block:
            for method in ("raw", "linear", "physics"):
                mrows.append([f"{split} {method}", *(block[method][k] for k in keys)])
    table("residuals (mm; command space, as in 'cablecal evaluate')", ["method", *keys], mrows)
    st = r.get("stations")
    if st:
        srows = []
        for name, f in st["frames"].items():
            rel = f["relative_to_default"]
            t = [v * 1e3 for v in rel["translation_m"]]
            turn = sum(v * v for v in rel["rotvec_rad"]) ** 0.5 * 1e3
            srows.append([name, f["rows"], *t, turn, (rel["scale"] - 1.0) * 1e6])
        cv = ", ".join(
            f"{k} {v:.4f} mm" for k, v in st["cv_physics_mae_mm"].items() if v is not None
        )
        table(
            f"station frames relative to {st['default']} ({st['station_frame']}, from "
            f"{st['source']}{'; CV physics MAE ' + cv if cv else ''})",
            ["station", "rows", "tx mm", "ty mm", "tz mm", "rotation mrad", "scale - 1 (ppm)"],
            srows,
        )
    reg = r.get("regions")
    if reg:
        cv = {k: "-" if v is None else f"{v:.3f}" for k, v in reg["cv_physics_mae_mm"].items()}
        out_console.print(
            f"regions ({reg['mode']}): {'kept' if reg['kept'] else 'not kept'}; planes "
            f"{reg['plane']['equation']}; CV physics MAE {cv['one_frame']} mm with one "
            f"frame, {cv['regions']} mm with {len(reg['plane']['labels'])} regions"
        )
    auto = r.get("free_auto")
    if auto:
        cv = ", ".join(f"{k} {v:.3f} mm" for k, v in auto["cv_physics_mae_mm"].items())
        out_console.print(f"free auto: {auto['chosen']} (CV physics MAE {cv})")
    rig = r.get("groups_auto")
    if rig:
        cv = ", ".join(
            f"{'+'.join(c['groups']) or 'none'} {c['cv_mae_mm']:.3f} mm" for c in rig["candidates"]
        )
        out_console.print(f"groups auto: {'+'.join(rig['chosen']) or 'none'} (CV physics MAE {cv})")
    for p in r.get("payload_response") or []:
        out_console.print(
            f"payload response {p['from_kg']:g} -> {p['to_kg']:g} kg ({p['matched_targets']} "
            f"targets): {p['response_mae_mm']:.3f} mm measured, the physics leaves "
            f"{p['left_mae_mm']:.3f} (explains {p['explained_share']:.0%})"
        )
    fixed = ", ".join(r["options"]["fix"]) or "none"
    out_console.print(f"fixed groups: {fixed}")
    out_console.print(f"wrote {r['out']} and {r['sidecar']}")


@app.command("identify")
@command
def identify_cmd(
    data: Annotated[
        list[Path], typer.Argument(help="Datasets (CSV); several payloads fit one robot.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Identified robot config to write (.toml).")],
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", help="Nominal robot config (TOML or built-in name; default: default)."
        ),
    ] = None,
    fix: Annotated[
        list[str] | None,
        typer.Option(
            "--fix",
            help="Hold parameter groups at nominal (comma separated or repeated): anchor_m, "
            "winch_scale, winch_homing_m, winch_curve, ea_rel, attach_offset_m, "
            "pulley_radius_m, weight_n_per_m, frame (short names: anchor, ea, curve, ...); "
            "with --groups also compliance_m_per_n, frame_compliance_m_per_n, "
            "drum_changeover_m, drum_step (drum_layers: both).",
        ),
    ] = None,
    prior: Annotated[
        list[str] | None,
        typer.Option(
            "--prior",
            help="Prior 1-sigma spread NAME=SIGMA in the group's unit (e.g. anchor_m=0.01; "
            "inf = flat). Defaults: anchor_m 0.01, winch_scale 0.002, winch_homing_m 0.005, "
            "winch_curve 0.002 (1/m), ea_rel 0.3, attach_offset_m 0.01, pulley_radius_m 0.01, "
            "weight_n_per_m 0.5; compliance_m_per_n and frame_compliance_m_per_n 1e-5 (m/N), "
            "drum_changeover_m 0.1, drum_step 0.005.",
        ),
    ] = None,
    loss: Annotated[
        Loss,
        typer.Option(
            "--loss", help="huber (robust to tracker outliers; the default) or l2 (least squares)."
        ),
    ] = Loss.huber,
    frame: Annotated[
        FrameMode,
        typer.Option("--frame", help="fit a rigid tracker->robot transform, or none."),
    ] = FrameMode.fit,
    folds: Annotated[int, typer.Option("--folds", help="k-fold cross-validation (0: none).")] = 5,
    seed: SeedOpt = 0,
    samples: Annotated[
        int | None,
        typer.Option(
            "--samples",
            help="Identify on a seeded random subset of N rows (for one file: the rows "
            "'fit --samples N --seed S' trains on).",
        ),
    ] = None,
    max_iterations: Annotated[
        int | None,
        typer.Option(
            "--max-iterations",
            help="Levenberg-Marquardt iterations per round (default: 100, or 3 per free "
            "parameter where there are more).",
        ),
    ] = None,
    station_frame: Annotated[
        str,
        typer.Option(
            "--station-frame",
            help="Frame of each measurement station (rows of 2+ stations): rigid, similarity "
            "(a scale too) or auto (the lower CV error).",
        ),
    ] = "auto",
    frames: Annotated[
        str,
        typer.Option(
            "--frames",
            help="Several files without a station column: one tracker frame per file "
            "(per-file) or one for all (shared).",
        ),
    ] = "per-file",
    init: Annotated[
        Path | None,
        typer.Option(
            "--init",
            help="An identified robot (identify's TOML) to start from: only the --free groups "
            "are estimated again (e.g. a new payload's few rows: --free ea).",
        ),
    ] = None,
    free: Annotated[
        list[str] | None,
        typer.Option(
            "--free",
            help="With --init: the groups to estimate again (comma list or repeated; the rest "
            "are held at the init's values), or auto: ea, frame or both, the lowest CV (an "
            "init's compliance also with ea, and with ea and the frame).",
        ),
    ] = None,
    regions: Annotated[
        str,
        typer.Option(
            "--regions",
            help="Split the workspace by vertical planes, one tracker frame per side under one "
            "physics: auto (search one plane, kept only where CV is better), N (2-4 regions, "
            "parallel planes) or none.",
        ),
    ] = "none",
    groups: Annotated[
        list[str] | None,
        typer.Option(
            "--groups",
            help="A large rig's physics too (comma list or repeated): compliance (per mount, "
            "m/N), frame_compliance (shared), compliance_3x3 (each mount's symmetric 3 x 3, "
            "6 per mount), drum_layers (each winch's first change-over and "
            "length-per-turn step; needs the config's [drum]); or auto: each set kept only "
            "where the held-out CV says it earns its parameters. A group the data leave to its "
            "prior is held there, with a warning. With --init: estimated from the init's "
            "values (0 where it has none); with --regions: shared by the regions.",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Identify anchors, winch scale/homing/curve, EA, offsets, pulleys, sag and the tracker frame.

    Least squares through the static (catenary) oracle with priors centred on --config.
    Writes OUT (a robot config for simulate/verify/export) and OUT.json (provenance,
    parameter table, metrics).

    Example: cablecal identify datasets/real/real_33kg.csv --config default --out robot.toml
    """
    from cablecal.identify.run import identify_robot

    with progress_bar("identify", enabled=not as_json) as progress:
        result = identify_robot(
            list(data),
            config=config,
            out=out,
            fix=fix or (),
            priors=prior or None,
            loss=loss.value,
            frame=frame.value,
            folds=folds,
            seed=seed,
            max_iterations=max_iterations,
            samples=samples,
            station_frame=station_frame,
            frames=frames,
            init=init,
            free=free or (),
            regions=regions,
            progress=progress,
            groups=groups or (),
        )
    for w in result["warnings"]:
        warn(w)
    emit(result, as_json=as_json, render=_render)
