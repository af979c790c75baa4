"""Commands that make datasets: ``simulate`` (MJX) and ``import`` (tracker files)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from cablecal.data.decimalmark import DECIMALS
from cablecal.data.orientation import QUATERNION_ORDERS
from cablecal.data.registration import MODES
from cablecal.data.textread import LAYOUTS, UNITS

from ._app import (
    JsonOpt,
    Sampling,
    SeedOpt,
    app,
    choices,
    command,
    emit,
    out_console,
    parse_ints,
    progress_bar,
    table,
    warn,
)


@app.command("simulate")
@command
def simulate_cmd(
    ctx: typer.Context,
    config: Annotated[
        Path, typer.Option("--config", help="Robot config (TOML) or built-in robot name.")
    ] = Path("default"),
    payload: Annotated[
        list[float] | None,
        typer.Option("--payload", help="Payload mass (kg); repeat for several. Default: config."),
    ] = None,
    samples: Annotated[int, typer.Option("--samples", min=1, help="Targets per payload.")] = 2000,
    sampling: Annotated[Sampling, typer.Option("--sampling", help="Target sampler.")] = (
        Sampling.uniform
    ),
    grid: Annotated[
        str | None,
        typer.Option(
            "--grid",
            help="Grid shape NX,NY,NZ for --sampling grid (default: about --samples points, "
            "equally spaced on every axis).",
        ),
    ] = None,
    seed: SeedOpt = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("datasets/sim"),
    prefix: Annotated[
        str, typer.Option("--prefix", help="File-name prefix: PREFIX_5kg.csv (+ .json).")
    ] = "sim",
    rot_spread_mrad: Annotated[
        float,
        typer.Option(
            "--rot-spread-mrad",
            help="Command each row at its own orientation, uniform in a ball of this radius "
            "(mrad) about the platform's (seeded by --seed; written in the target_rx,_ry,_rz "
            "columns). Only a platform that commands its orientation (6+ cables). 0: the "
            "platform's own.",
        ),
    ] = 0.0,
    targets: Annotated[
        Path | None,
        typer.Option(
            "--targets",
            help="Command the targets (and orientations: target_rx,_ry,_rz) of this CSV "
            "instead of sampling (e.g. from 'cablecal plan'); not with --samples, --sampling, "
            "--grid or --rot-spread-mrad.",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Simulate (target, measured) datasets per payload with MuJoCo MJX.

    Writes OUT/PREFIX_<kg>.csv and its .json sidecar per payload (same seed, same CSV bytes).
    Worlds that do not settle are reported and left out.

    Example: cablecal simulate --config configs/default.toml --payload 5 --payload 33
    --samples 2000 --sampling uniform --seed 0 --out datasets/sim/
    """
    from cablecal.sim.simulate import simulate_datasets

    given = None if targets is None else _given_targets(ctx, targets)
    shape = None
    if grid is not None:
        shape = parse_ints(grid, "--grid")
        if len(shape) != 3:
            raise typer.BadParameter(f"expected NX,NY,NZ, got {grid!r}", param_hint="--grid")
    with progress_bar("simulate", enabled=not as_json) as progress:
        result = simulate_datasets(
            config,
            out_dir=out,
            payloads_kg=payload,
            samples=samples,
            sampling=sampling.value,
            seed=seed,
            prefix=prefix,
            grid=None if shape is None else (shape[0], shape[1], shape[2]),
            config_source=str(config),
            progress=progress,
            rot_spread_mrad=rot_spread_mrad,
            targets=given,
        )
    for w in result["warnings"]:
        warn(w)

    def render(r: dict[str, Any]) -> None:
        rows = [
            [
                f"{d['payload_kg']:g} kg",
                d["samples"],
                d["mean_error_mm"],
                d["max_error_mm"],
                d["settle_failures"],
                d["path"] or "(not written)",
            ]
            for d in r["datasets"]
        ]
        cols = ["payload", "samples", "mean err mm", "max err mm", "unsettled", "path"]
        table(f"simulated datasets ({r['sampling']}, seed {r['seed']})", cols, rows)

    emit(result, as_json=as_json, render=render)


def _given_targets(ctx: typer.Context, path: Path) -> Any:
    """The targets file of ``--targets``, refused beside a sampler flag given explicitly."""
    from cablecal.data.targets import read_targets
    from cablecal.sim.sampling import GivenTargets

    for name, flag in (
        ("samples", "--samples"),
        ("sampling", "--sampling"),
        ("grid", "--grid"),
        ("rot_spread_mrad", "--rot-spread-mrad"),
    ):
        source = ctx.get_parameter_source(name)
        if source is not None and source.name != "DEFAULT":
            raise typer.BadParameter(
                "not with --targets (the file gives the rows and their orientations)",
                param_hint=flag,
            )
    target_m, rot_rad, sha = read_targets(path)
    return GivenTargets(target_m, rot_rad, str(path), sha)


ImportLayout = choices("ImportLayout", list(LAYOUTS))
ImportUnits = choices("ImportUnits", UNITS)
RegisterMode = choices("RegisterMode", MODES)
DecimalMark = choices("DecimalMark", DECIMALS)
QuaternionOrder = choices("QuaternionOrder", QUATERNION_ORDERS)


def _render_import(r: dict[str, Any]) -> None:
    t = r["transform"]
    if t is not None:
        a = t["rotation_deg"]
        tx, ty, tz = t["translation_mm"]
        out_console.print(
            f"transform ({r['register']}, tracker -> robot): rotation roll {a['roll_x']:.4f}, "
            f"pitch {a['pitch_y']:.4f}, yaw {a['yaw_z']:.4f} deg (angle {a['angle']:.4f} deg); "
            f"translation ({tx:.2f}, {ty:.2f}, {tz:.2f}) mm; scale {t['scale_ppm']:+.0f} ppm",
            soft_wrap=True,
        )
    rows = [["raw (as read)", *(r["raw_error_mm"][k] for k in ("mean", "max", "mae_axis"))]]
    if t is not None:
        rows.append(["registered", *(r["residual_mm"][k] for k in ("mean", "max", "mae_axis"))])
    table("|target - measured| (mm)", ["method", "mean", "max", "MAE/axis"], rows)
    if r["repeated_targets"]:
        out_console.print(f"repeated targets (lines): {r['repeated_targets']}", soft_wrap=True)
    if r["outliers"]:
        out_console.print(
            f"outliers (lines): {r['outliers']}; dropped: {r['dropped']}", soft_wrap=True
        )
    pose = r.get("orientation")
    if pose:
        out_console.print(
            f"orientation: measured {pose['measured'] or 'none'} ({pose['measured_frame']}); "
            f"target {pose['target'] or 'none (as the robot commands)'}",
            soft_wrap=True,
        )
    out_console.print(f"wrote {r['rows_out']} of {r['rows_in']} rows to {r['out']}")
    if r["transform_out"]:
        out_console.print(f"wrote transform to {r['transform_out']}")


@app.command("import")
@command
def import_cmd(
    src: Annotated[Path, typer.Argument(help="External file (CSV / text / .xlsx) to convert.")],
    out: Annotated[Path, typer.Option("--out", help="Dataset CSV to write (+ sidecar).")],
    columns: Annotated[
        str | None,
        typer.Option(
            "--columns",
            help="Dataset name per source column, comma separated, e.g. "
            "measured_x,measured_y,measured_z,target_x,target_y,target_z; skip (or empty) "
            "ignores a column. Default: the layout's, or the header's names.",
        ),
    ] = None,
    units: Annotated[
        ImportUnits | None, typer.Option("--units", help="Source units (default: layout's, m).")
    ] = None,
    header: Annotated[
        bool | None,
        typer.Option("--header/--no-header", help="First row is a header (default: detect)."),
    ] = None,
    delimiter: Annotated[
        str | None,
        typer.Option("--delimiter", help="',', ';', tab or space (default: detect)."),
    ] = None,
    decimal: Annotated[
        DecimalMark | None,
        typer.Option(
            "--decimal",
            help="Decimal mark of a text file: '.' or ',' (default: detect; a ',' only where "
            "the delimiter is not ','). Thousands separators are refused.",
        ),
    ] = None,
    sheet: Annotated[
        str | None,
        typer.Option(
            "--sheet",
            help="Sheet of an .xlsx file: its name or 1-based position (default: the first).",
        ),
    ] = None,
    layout: Annotated[
        ImportLayout | None,
        typer.Option("--layout", help="Preset: paper-real (tracker, mm) or paper-sim (Unity, m)."),
    ] = None,
    register: Annotated[
        RegisterMode | None,
        typer.Option(
            "--register",
            help="Fit tracker -> robot on this file's pairs (default: rigid for paper-real, "
            "else none). similarity also fits a scale, which absorbs robot error.",
        ),
    ] = None,
    transform: Annotated[
        Path | None, typer.Option("--transform", help="Apply a saved transform (JSON).")
    ] = None,
    save_transform: Annotated[
        Path | None, typer.Option("--save-transform", help="Write the transform used (JSON).")
    ] = None,
    payload_kg: Annotated[
        float | None, typer.Option("--payload-kg", help="Payload of every row (kg).")
    ] = None,
    station: Annotated[
        str | None,
        typer.Option(
            "--station",
            help="Measurement station of every row (an integer or a name), written as the "
            "'station' column: identify fits one tracker frame per station.",
        ),
    ] = None,
    paired: Annotated[
        Path | None,
        typer.Option(
            "--paired",
            help="Second file, row by row, with the coordinates SRC lacks (SRC targets, "
            "this file measured by default).",
        ),
    ] = None,
    drop_outliers: Annotated[
        bool, typer.Option("--drop-outliers", help="Drop rows flagged by the MAD rule.")
    ] = False,
    quaternion_order: Annotated[
        QuaternionOrder | None,
        typer.Option(
            "--quaternion-order",
            help="Order of the quaternion columns (measured_q1..q4): wxyz (scalar first) or "
            "xyzw (scalar last); required with them, never guessed.",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="Robot config (TOML) or built-in robot name whose [platform] gives the "
            "reflectors and tool point of reflector columns (reflector1_x..): the pose is "
            "their rigid fit.",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Convert an external file (laser tracker export, spreadsheet, the paper's data) into a
    dataset.

    Example: cablecal import real_33kg.csv --layout paper-real --register rigid
    --save-transform T33.json --payload-kg 33 --out datasets/real/real_33kg.csv
    """
    from cablecal.data.importing import ImportOptions, import_file

    options = ImportOptions(
        layout=None if layout is None else layout.value,
        columns=None if columns is None else tuple(columns.split(",")),
        units=None if units is None else units.value,
        header=header,
        delimiter=delimiter,
        decimal=None if decimal is None else decimal.value,
        sheet=sheet,
        paired=paired,
        payload_kg=payload_kg,
        station=station,
        register=None if register is None else register.value,
        transform=transform,
        drop_outliers=drop_outliers,
        save_transform=save_transform,
        quaternion_order=None if quaternion_order is None else quaternion_order.value,
        config=config,
    )
    result = import_file(src, out, options)
    for w in result["warnings"]:
        warn(w)
    emit(result, as_json=as_json, render=_render_import)
