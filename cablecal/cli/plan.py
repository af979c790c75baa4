"""The ``plan`` command: choose the measurement poses that identify the robot best."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from cablecal.identify.design import CRITERIA
from cablecal.identify.workflow import FRAMES

from ._app import JsonOpt, SeedOpt, app, choices, command, emit, out_console, progress_bar, table

Criterion = choices("Criterion", CRITERIA)
PlanFrame = choices("PlanFrame", FRAMES)


def _render(r: dict[str, Any]) -> None:
    groups = ("anchor_m", "attachment_m", "tool_m", "winch_homing_m")
    pred, exp = r["predicted"], r["expected"]
    rows = [
        [
            g,
            pred["plan"][g]["max_mm"],
            pred["uniform"][g]["max_mm"],
            exp["plan"][g]["max_mm"],
            exp["uniform"][g]["max_mm"],
        ]  # fmt: skip
        for g in groups
        if g in pred["plan"] and g in pred["uniform"]
    ]
    title = (
        f"predicted standard errors, largest coordinate (mm): {r['samples']} planned rows "
        f"({r['criterion']}, from {r['reachable']} of {r['pool']} candidates) against "
        f"{pred['uniform']['rows']} uniform rows; expected: each row's own tracker noise, "
        "identify's Huber loss"
    )
    table(title, ["group", "plan", "uniform", "plan expected", "uniform expected"], rows)
    for name in ("plan", "uniform"):
        a = exp[name].get("anchor_m", {})
        if "largest_p50_mm" in a:
            out_console.print(
                f"{name}: largest anchor error expected {a['largest_p50_mm']:.3f} mm (median), "
                f"{a['largest_p90_mm']:.3f} mm (90 %), all within 0.5 mm "
                f"{100 * a['within_0.5mm']:.0f} %"
            )
    out_console.print(f"wrote {r['samples']} poses to {r['out']} (+ {r['sidecar']})")


@app.command("plan")
@command
def plan_cmd(
    config: Annotated[
        Path, typer.Option("--config", help="Nominal robot config (TOML) or built-in name.")
    ] = Path("default"),
    samples: Annotated[int, typer.Option("--samples", min=1, help="Rows to plan (N).")] = 300,
    out: Annotated[
        Path, typer.Option("--out", help="Targets CSV to write (+ its .json sidecar).")
    ] = Path("poses.csv"),
    candidates: Annotated[
        int,
        typer.Option(
            "--candidates", min=1, help="Candidate pool: K x N poses from simulate's sampler."
        ),
    ] = 10,
    rot_spread_mrad: Annotated[
        float,
        typer.Option(
            "--rot-spread-mrad",
            help="Candidate orientations uniform in a ball of this radius (mrad) about the "
            "platform's (a platform that commands its orientation). 0: the platform's own.",
        ),
    ] = 0.0,
    payload: Annotated[
        float | None,
        typer.Option("--payload", help="Payload of the rows (kg; default: the config's first)."),
    ] = None,
    seed: SeedOpt = 0,
    criterion: Annotated[
        Criterion,
        typer.Option(
            "--criterion",
            help="d: the most information (log det); a-anchors: the smallest summed anchor "
            "variance; worst-anchor: the smallest largest anchor spread.",
        ),
    ] = Criterion.d,  # type: ignore[attr-defined]
    frame: Annotated[
        PlanFrame,
        typer.Option("--frame", help="identify's --frame: fit (a tracker frame too) or none."),
    ] = PlanFrame.fit,  # type: ignore[attr-defined]
    fix: Annotated[
        list[str] | None,
        typer.Option(
            "--fix",
            help="The groups identify will hold (its --fix: comma separated or repeated); "
            "the rows are planned for the others.",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Plan measurement poses: the rows that let identify determine the robot best.

    Draws K x N candidate poses with simulate's sampler, computes each one's Jacobian of the
    predicted measurement at the nominal robot, picks N greedily (D- or A-optimal) and writes
    them as a targets CSV for 'simulate --targets' (or the controller), with the predicted
    standard errors against N uniform rows in the sidecar.

    Example: cablecal plan --config cogiro --samples 300 --rot-spread-mrad 400 --payload 17
    --frame none --out poses.csv
    """
    from cablecal.identify.plan import plan_poses

    with progress_bar("plan", enabled=not as_json) as progress:
        result = plan_poses(
            config,
            samples=samples,
            out=out,
            candidates_per_row=candidates,
            rot_spread_mrad=rot_spread_mrad,
            payload_kg=payload,
            seed=seed,
            criterion=criterion.value,
            frame=frame.value,
            fix=tuple(fix or ()),
            progress=progress,
        )
    emit(result, as_json=as_json, render=_render)
