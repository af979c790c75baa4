"""Commands that judge and ship a model: ``evaluate``, ``export``, ``verify``, ``summary``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from ._app import (
    JsonOpt,
    SeedOpt,
    TableFormat,
    app,
    command,
    emit,
    out_console,
    parse_floats,
    parse_ints,
    progress_bar,
    table,
    warn,
)

CommandRobotOpt = Annotated[
    str,
    typer.Option(
        "--command-robot",
        help="Platform that commands its orientation: solve the orientation command on the "
        "nominal robot, the model's identified physics (model: a fit --physics model), or "
        "a robot config TOML from identify.",
    ),
]


@app.command("evaluate")
@command
def evaluate_cmd(
    model: Annotated[
        Path, typer.Argument(help="Model directory, or a robot config TOML (physics only).")
    ],
    data: Annotated[Path, typer.Argument(help="Dataset to evaluate on (CSV).")],
    plot: Annotated[Path | None, typer.Option("--plot", help="Write an error plot (PNG).")] = None,
    payload: Annotated[
        float | None,
        typer.Option(
            "--payload", help="Payload of the rows (kg) when the file gives none (payload-aware)."
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Report raw, linear-baseline and model errors on a dataset.

    With a robot config (e.g. from 'cablecal identify') instead of a model directory: the
    physics-only prediction ("physics") beside raw.

    A payload-aware model needs the payload: the file's payload_kg (column or sidecar) or
    --payload; outside the trained payloads it warns and reports the distance (kg).

    Example: cablecal evaluate models/m33 datasets/sim/test_33kg.csv --json
    """
    from cablecal.deploy.evaluate import evaluate_model

    result = evaluate_model(model, data, plot=plot, payload_kg=payload)
    for w in result["warnings"]:
        warn(w)
    methods = ("raw", "linear", "model", "physics")
    emit(result, as_json=as_json, render=_render_metrics("evaluate", methods))


def _render_metrics(title: str, methods: tuple[str, ...]) -> Callable[[dict[str, Any]], None]:
    keys = ["mae_mm", "euclid_mm", "p95_mm", "max_mm", "mae_x_mm", "mae_y_mm", "mae_z_mm"]

    def render(result: dict[str, Any]) -> None:
        rows = [[m] + [result[m][k] for k in keys] for m in methods if m in result]
        title_n = f"{title}: {result['n']} points (mm; mae = mean over x, y, z)"
        table(title_n, ["method", *keys], rows)
        if "spread_mm" in result.get("model", {}):
            out_console.print(f"ensemble spread: {result['model']['spread_mm']:.3f} mm")
        rot = [
            [m] + [result[m][k] for k in ROT_KEYS]
            for m in methods
            if "mae_rot_mrad" in result.get(m, {})
        ]
        if rot:  # orientation figures where the data (or the simulated robot) carry them
            table(
                f"{title}: orientation error (mrad; mae_rot = mean angle)",
                ["method", *ROT_KEYS],
                rot,
            )

    return render


ROT_KEYS = ["mae_rot_mrad", "max_rot_mrad", "mae_rot_x_mrad", "mae_rot_y_mrad", "mae_rot_z_mrad"]


@app.command("export")
@command
def export_cmd(
    model: Annotated[Path, typer.Argument(help="Model directory.")],
    out: Annotated[Path, typer.Option("--out", help="Table file to write.")],
    grid: Annotated[
        str | None,
        typer.Option(
            "--grid",
            help="Points per axis nx,ny,nz (default: 13,13,7 refined until --tolerance holds).",
        ),
    ] = None,
    lo: Annotated[str | None, typer.Option("--lo", help="Grid corner x,y,z (m).")] = None,
    hi: Annotated[str | None, typer.Option("--hi", help="Grid corner x,y,z (m).")] = None,
    fmt: Annotated[TableFormat, typer.Option("--format", help="Table format.")] = TableFormat.csv,
    config: Annotated[
        Path,
        typer.Option("--config", help="Robot config (TOML, or a built-in name): workspace, IK."),
    ] = Path("default"),
    tolerance: Annotated[
        float, typer.Option("--tolerance", help="Max interpolation error accepted (mm).")
    ] = 0.1,
    strict: Annotated[
        bool, typer.Option("--strict", help="Refuse (write nothing) if --tolerance is missed.")
    ] = False,
    max_rows: Annotated[
        int, typer.Option("--max-rows", min=8, help="Row cap of the automatic grid refinement.")
    ] = 100_000,
    payload: Annotated[
        float | None,
        typer.Option("--payload", help="Payload-aware model: a 3-D table at this payload (kg)."),
    ] = None,
    payloads: Annotated[
        str | None,
        typer.Option(
            "--payloads",
            help="Payload-aware model: a 4-D table over these increasing payloads (kg), "
            "e.g. 4,8,12,16,20,25.",
        ),
    ] = None,
    table_format: Annotated[
        int | None,
        typer.Option(
            "--table-format",
            help="Table format version: 1 positions only, 2 with the orientation columns "
            "correction_rx,ry,rz (default: what the model needs).",
        ),
    ] = None,
    command_robot: CommandRobotOpt = "nominal",
    orientation: Annotated[
        str | None,
        typer.Option(
            "--orientation-mrad",
            help="A model of the commanded orientation: the table at this commanded "
            "orientation RX,RY,RZ (rotation vector, mrad; default: the platform's own).",
        ),
    ] = None,
    interpolation: Annotated[
        str,
        typer.Option(
            "--interpolation",
            help="How the table is read between grid points: linear (trilinear) or cubic "
            "(4-point cubics per axis, error ~ spacing^4; recorded in the table, read so by "
            "verify and the C header's cablecal_command_cubic).",
        ),
    ] = "linear",
    as_json: JsonOpt = False,
) -> None:
    """Export a correction table (grid of targets -> commands and cable lengths).

    A payload-aware model needs --payload (3-D table) or --payloads (4-D table: rows x fastest,
    then y, z, payload; a payload_kg column; C header with cablecal_command4).

    Example: cablecal export models/m33 --out table.csv --grid 13,13,7 --format csv
    """
    from cablecal.deploy.export import export_table

    shape = tuple(parse_ints(grid, "--grid")) if grid else None
    if shape is not None and len(shape) != 3:
        raise typer.BadParameter("needs three numbers nx,ny,nz", param_hint="--grid")
    with progress_bar("export", enabled=not as_json) as progress:
        result = export_table(
            model,
            out=out,
            config=config,
            grid=shape,
            lo_m=parse_floats(lo, 3, "--lo") if lo else None,
            hi_m=parse_floats(hi, 3, "--hi") if hi else None,
            fmt=fmt.value,
            tolerance_mm=tolerance,
            strict=strict,
            max_rows=max_rows,
            progress=progress,
            payload_kg=payload,
            payloads_kg=parse_floats(payloads, None, "--payloads") if payloads else None,
            table_format=table_format,
            command_robot=command_robot,
            orientation_mrad=(
                parse_floats(orientation, 3, "--orientation-mrad") if orientation else None
            ),
            interpolation=interpolation,
        )
    for w in result["warnings"]:
        warn(w)

    def render(r: dict[str, Any]) -> None:
        at = ""
        if r.get("payloads_kg") and r.get("payload_kg") is None:
            at = f" (payloads {','.join(f'{v:g}' for v in r['payloads_kg'])} kg)"
        elif r.get("payload_kg") is not None:
            at = f" ({r['payload_kg']:g} kg)"
        table(
            f"export: {r['path']}{at}",
            ["format", "grid", "rows", "interp mean mm", "p99 mm", "max mm", "extrapolated"],
            [
                [
                    r["format"] + (" (cubic)" if r.get("interpolation") == "cubic" else ""),
                    "x".join(map(str, r["grid"])),
                    r["rows"],
                    r["interp_mean_mm"],
                    r["interp_p99_mm"],
                    r["interp_max_mm"],
                    r["extrapolated"],
                ]
            ],
        )
        if "interp_rot_max_mrad" in r:
            out_console.print(
                f"orientation columns: interpolation mean {r['interp_rot_mean_mrad']:.4f} mrad, "
                f"max {r['interp_rot_max_mrad']:.4f} mrad; largest correction "
                f"{r['max_correction_mrad']:.2f} mrad (table format {r['table_format_version']})"
            )

    emit(result, as_json=as_json, render=render)


@app.command("verify")
@command
def verify_cmd(
    table_file: Annotated[Path, typer.Argument(help="Table from 'cablecal export' (csv/json).")],
    config: Annotated[
        Path, typer.Option("--config", help="Robot config (TOML, or a built-in name) to simulate.")
    ] = Path("default"),
    payload: Annotated[float, typer.Option("--payload", help="Payload mass (kg).")] = 17.0,
    model: Annotated[
        Path | None, typer.Option("--model", help="Model dir: adds linear and direct rows.")
    ] = None,
    samples: Annotated[int, typer.Option("--samples", help="Random targets.")] = 500,
    seed: SeedOpt = 0,
    as_json: JsonOpt = False,
    targets: Annotated[
        str,
        typer.Option(
            "--targets",
            help="box: uniform in the table's box; reached: where the robot rests for "
            "uniform commands there (the measured points evaluate scores).",
        ),
    ] = "box",
    command_robot: CommandRobotOpt = "nominal",
) -> None:
    """Closed loop in simulation: drive the robot with the table's commands, report reach.

    A 4-D table (export --payloads) is interpolated at --payload, grid payload or not.
    --targets reached draws the targets as a simulated dataset's measured points (comparable
    with evaluate on such a dataset); box (the default) uniformly in the box.

    Example: cablecal verify table.csv --config configs/default.toml --payload 33
    --model models/m33
    """
    from cablecal.deploy.verify import verify_table

    with progress_bar("verify", enabled=not as_json) as progress:
        result = verify_table(
            table_file,
            config=config,
            payload_kg=payload,
            model_dir=model,
            samples=samples,
            seed=seed,
            progress=progress,
            targets=targets,
            command_robot=command_robot,
        )
    if result["unsettled"]:
        warn(f"{result['unsettled']} worlds unsettled")
    for w in result["warnings"]:
        warn(w)

    def render(r: dict[str, Any]) -> None:
        _render_metrics(
            f"verify (reached error, {r['payload_kg']:g} kg)",
            ("uncompensated", "linear", "model", "table"),
        )(r)
        out_console.print(f"table / uncompensated: {100 * r['table_vs_uncompensated']:.1f} %")

    emit(result, as_json=as_json, render=render)


@app.command("summary")
@command
def summary_cmd(
    results: Annotated[
        list[Path],
        typer.Argument(help="JSON files from evaluate/verify --json.", metavar="RESULT.json..."),
    ],
    as_json: JsonOpt = False,
) -> None:
    """One comparison table from the --json results of evaluate and verify.

    Example: cablecal summary out/eval_m33.json out/verify_m33.json
    """
    from cablecal.deploy.summary import summarize

    def render(r: dict[str, Any]) -> None:
        keys = ["mae_mm", "euclid_mm", "p95_mm", "max_mm"]
        table(
            "summary (mm; evaluate = prediction error on data, verify = reached error)",
            ["source", "kind", "method", "n", *keys],
            [
                [row["source"], row["kind"], row["method"], row["n"], *[row[k] for k in keys]]
                for row in r["rows"]
            ],
        )

    emit(summarize(results), as_json=as_json, render=render)
