"""The ``report`` command: one self-contained HTML page of a calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ._app import JsonOpt, app, command, emit, out_console, progress_bar, table, warn


@app.command("report")
@command
def report_cmd(
    inputs: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Model directories and robot configs (TOML; with the 'identify' sidecar: the "
            "identification section).",
            metavar="MODEL_DIR | ROBOT.toml",
            show_default=False,
        ),
    ] = None,
    data: Annotated[
        list[Path] | None,
        typer.Option("--data", help="Calibration dataset (CSV); repeat for several."),
    ] = None,
    test: Annotated[
        list[Path] | None,
        typer.Option("--test", help="Held-out test dataset (CSV); repeat for several."),
    ] = None,
    table_file: Annotated[
        Path | None,
        typer.Option("--table", help="Table from 'cablecal export' (csv/json) of a model given."),
    ] = None,
    verify: Annotated[
        Path | None, typer.Option("--verify", help="JSON written by 'cablecal verify --json'.")
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", help="HTML file to write (its folder must exist).")
    ] = ...,  # type: ignore[assignment]
    as_json: JsonOpt = False,
) -> None:
    """Write one self-contained HTML report: provenance, data coverage, accuracy,
    identification, the exported table, the closed loop and where to trust the model.

    The numbers are those of evaluate, export, verify and identify on the same inputs; the
    page embeds its figures and needs no network to open.

    Example: cablecal report models/m33 robot_33kg.toml --data sim_33kg.csv --test
    test_33kg.csv --table table.csv --verify verify.json --out report.html
    """
    from cablecal.report.build import write_report

    with progress_bar("report", enabled=not as_json) as progress:
        result = write_report(
            list(inputs or []),
            out=out,
            data=list(data or []),
            test=list(test or []),
            table=table_file,
            verify=verify,
            progress=progress,
        )
    for w in result["warnings"]:
        warn(w)

    def render(r: dict[str, Any]) -> None:
        h = r.get("headline")
        if h:
            keys = ["mae_mm", "euclid_mm", "p95_mm", "max_mm"]
            table(
                f"report headline: {h['role']} {h['path']} ({h['n']} rows, mm)",
                ["method", "by", *keys],
                [[row["method"], row["by"], *[row[k] for k in keys]] for row in h["rows"]],
            )
        out_console.print(f"sections: {', '.join(r['sections'])}")
        out_console.print(f"wrote {r['path']} ({r['bytes'] / 1e6:.2f} MB)")

    emit(result, as_json=as_json, render=render)
