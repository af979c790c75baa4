"""Commands that learn: ``fit`` (compensator + linear baseline) and ``curve`` (learning curves)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from cablecal.learn.options import LOSSES, OPTIMIZERS

from ._app import (
    JsonOpt,
    SeedOpt,
    Transfer,
    app,
    choices,
    command,
    emit,
    err_console,
    out_console,
    parse_ints,
    progress_bar,
    table,
    warn,
)

LossKind = choices("LossKind", LOSSES)
OptimizerKind = choices("OptimizerKind", OPTIMIZERS)


@app.command("fit")
@command
def fit_cmd(
    data: Annotated[
        list[Path],
        typer.Argument(
            help="Training dataset(s) (CSV); several files of different payloads give one "
            "payload-aware model.",
            metavar="DATA.csv...",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Model directory to write.")],
    init: Annotated[
        Path | None, typer.Option("--init", help="Warm-start from this model directory.")
    ] = None,
    payload_aware: Annotated[
        bool | None,
        typer.Option(
            "--payload-aware/--no-payload-aware",
            help="Take the payload (kg) as a 4th input (default: yes for several files of "
            "different payloads or a payload-aware --init, no for one file).",
        ),
    ] = None,
    physics: Annotated[
        Path | None,
        typer.Option(
            "--physics",
            help="Robot config (TOML, e.g. from 'cablecal identify') whose physics' correction "
            "the network's stands on; auto also scores 'physics only' and the plain network.",
        ),
    ] = None,
    transfer: Annotated[
        Transfer,
        typer.Option("--transfer", help="Warm-start strategy (with --init); auto = best by CV."),
    ] = Transfer.auto,
    samples: Annotated[
        int | None, typer.Option("--samples", help="Train on a random subset of N rows.")
    ] = None,
    seed: SeedOpt = 0,
    epochs: Annotated[
        int | None,
        typer.Option("--epochs", help="Iterations (L-BFGS) / epochs (Adam); default by size."),
    ] = None,
    hidden: Annotated[
        str | None, typer.Option("--hidden", help="Hidden widths, e.g. 64,64 (default).")
    ] = None,
    activation: Annotated[
        str | None, typer.Option("--activation", help="tanh (default), relu, gelu, silu.")
    ] = None,
    ensemble: Annotated[
        int | None,
        typer.Option(
            "--ensemble",
            min=1,
            help="Train K members at once; mean + spread (default: the --init model's count, "
            "else 5 up to 4,000 rows, fewer above).",
        ),
    ] = None,
    loss: Annotated[LossKind, typer.Option("--loss", help="Training loss.")] = LossKind.l2,
    optimizer: Annotated[
        OptimizerKind, typer.Option("--optimizer", help="lbfgs (full batch) or adam.")
    ] = OptimizerKind.lbfgs,
    l2: Annotated[
        float | None, typer.Option("--l2", help="Fixed L2 prior strength (default: by CV).")
    ] = None,
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate.")] = 1e-3,
    batch: Annotated[
        int | None,
        typer.Option("--batch", min=1, help="Adam minibatch rows (default: full batch)."),
    ] = None,
    folds: Annotated[
        int | None, typer.Option("--folds", min=2, help="CV folds (default: by data size).")
    ] = None,
    allow_other_robot: Annotated[
        bool,
        typer.Option("--allow-other-robot", help="Accept an --init trained on another robot."),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Fit the error compensator (and the linear baseline) and write a model directory.

    The model learns the inverse map: input = reached position, output = target - reached.
    Regularisation and iterations are chosen by k-fold cross-validation on the training rows;
    'val' in the table is that cross-validated MAE.

    Several files (each with its payload: a payload_kg column or sidecar key) give one
    payload-aware model of (x, y, z, payload); its CV also holds out interior payloads.

    With --physics ROBOT.toml the correction is the robot's physics plus a network on what
    it leaves (candidates 'physics+NAME'), scored beside 'physics' only and the plain network.

    Example: cablecal fit datasets/sim/sim_33kg.csv --out models/m33 --init models/m17
    --samples 20
    """
    from cablecal.learn.fit import fit_files
    from cablecal.learn.options import FitOptions

    options = FitOptions(
        transfer=transfer.value,
        samples=samples,
        seed=seed,
        epochs=epochs,
        hidden=parse_ints(hidden, "--hidden") if hidden is not None else None,
        activation=activation,
        ensemble=ensemble,
        loss=loss.value,
        optimizer=optimizer.value,
        l2=l2,
        folds=folds,
        lr=lr,
        batch=batch,
        allow_other_robot=allow_other_robot,
        payload_aware=payload_aware,
        physics=None if physics is None else str(physics),
    )
    with progress_bar("fit", enabled=not as_json) as prog:
        result = fit_files(data, out_dir=out, init=init, options=options, progress=prog)
    for w in result["warnings"]:
        warn(w)

    def render(r: dict[str, Any]) -> None:
        tr, va = r["metrics"]["train"], r["metrics"]["val"]
        rows = [
            ["train", tr["raw"]["mae_mm"], tr["linear"]["mae_mm"], tr["model"]["mae_mm"]],
        ]
        if va.get("model_mae_mm") is not None:
            rows.append(
                [
                    f"val ({va['method']} CV)",
                    va["raw_mae_mm"],
                    va["linear_mae_mm"],
                    va["model_mae_mm"],
                ]
            )
        kinds = ""
        if r.get("kernel_weight"):
            kinds += f" blended with a kernel field (share {r['kernel_weight']:g})"
        if r["payload_aware"]:
            kinds += f", payload-aware ({', '.join(f'{v:g}' for v in r['payloads_kg'])} kg)"
        table(
            f"fit {r['out']}: {r['rows_train']} of {r['rows']} rows, strategy "
            f"{r['strategy']}{kinds}, ensemble of {r['ensemble']} (per-axis MAE, mm; val: CV of "
            "one member)",
            ["set", "raw", "linear", "model"],
            rows,
        )
        cands = r["cv"].get("candidates_mm") or {}
        if len(cands) > 1:
            text = ", ".join(f"{k} {v:.3f}" for k, v in sorted(cands.items(), key=lambda kv: kv[1]))
            out_console.print(f"CV scores (mm): {text}")
        if r.get("orientation"):
            _render_orientation(r["orientation"])

    emit(result, as_json=as_json, render=render)


def _render_orientation(o: dict[str, Any]) -> None:
    """The orientation fit's figures (mrad) under the position table."""
    tr, va = o["metrics"]["train"], o["metrics"]["val"]
    rows = [["train", *(tr[k]["mae_rot_mrad"] for k in ("raw", "linear", "model"))]]
    if va.get("model_mae_mrad") is not None:
        cv = [va["raw_mae_mrad"], va["linear_mae_mrad"], va["model_mae_mrad"]]
        rows.append([f"val ({va['method']} CV, mean |component|)", *cv])
    table(
        f"orientation error: strategy {o['strategy']} (mrad; train: mean angle)",
        ["set", "raw", "linear", "model"],
        rows,
    )


@app.command("curve")
@command
def curve_cmd(
    data: Annotated[Path, typer.Argument(help="Target dataset (CSV): training pool.")],
    out: Annotated[Path, typer.Option("--out", help="Curve JSON to write.")],
    init: Annotated[
        Path | None, typer.Option("--init", help="Source model: adds the transfer methods.")
    ] = None,
    test: Annotated[
        Path | None, typer.Option("--test", help="Fixed test set (CSV); else --test-fraction.")
    ] = None,
    test_fraction: Annotated[
        float, typer.Option("--test-fraction", help="Held-out fraction of DATA without --test.")
    ] = 0.4,
    sizes: Annotated[
        str, typer.Option("--sizes", help="Training sizes, comma-separated.")
    ] = "10,20,50,100,200,500",
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Random subsets per size.")] = 5,
    seed: SeedOpt = 0,
    hidden: Annotated[
        str | None, typer.Option("--hidden", help="Hidden widths for scratch, e.g. 64,64.")
    ] = None,
    epochs: Annotated[
        int | None, typer.Option("--epochs", help="Fixed iteration budget (default: by size).")
    ] = None,
    ensemble: Annotated[
        int | None, typer.Option("--ensemble", min=1, help="Members per fit (default: as fit).")
    ] = None,
    physics: Annotated[
        Path | None,
        typer.Option(
            "--physics",
            help="Robot config (e.g. from identify): every fit stands on its physics where the "
            "CV says so (as fit --physics); adds a physics-only column.",
        ),
    ] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Write the curve (PNG).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Learning curves: test MAE vs training rows for linear, scratch and transfer methods.

    Every model is fitted as 'cablecal fit --samples N --seed S' fits it. With a payload-aware
    --init (the rows need their payload), a zero-shot column gives the source itself on the test
    set, with no rows of the target payload.

    Example: cablecal curve datasets/sim/sim_33kg.csv --init models/m17 --test-fraction 0.4
    --sizes 10,20,50,100 --seeds 5 --out curve.json --plot curve.png
    """
    from cablecal.learn.curve import curve_files

    size_list = parse_ints(sizes, "--sizes")
    widths = tuple(parse_ints(hidden, "--hidden")) if hidden is not None else None
    with progress_bar("curve", enabled=not as_json) as prog:
        result = curve_files(
            data,
            out=out,
            test_path=test,
            plot=plot,
            progress=prog,
            test_fraction=test_fraction,
            init=init,
            sizes=size_list,
            seeds=seeds,
            seed=seed,
            hidden=widths,
            epochs=epochs,
            ensemble=ensemble,
            physics=physics,
        )

    def render(r: dict[str, Any]) -> None:
        methods = list(r["methods"])
        rows = [
            [
                n,
                *[
                    f"{r['methods'][m][str(n)]['mean']:.2f}±{r['methods'][m][str(n)]['std']:.2f}"
                    for m in methods
                ],
            ]
            for n in r["sizes"]
        ]
        table(
            f"learning curve: test MAE (mm), {r['seeds']} seeds, {r['test_rows']} test rows",
            ["rows", *methods],
            rows,
        )
        if r.get("zero_shot"):
            z = r["zero_shot"]
            out_console.print(
                f"zero-shot (the payload-aware source, no rows of the target payload): "
                f"{z['mae_mm']:.3f} mm at {z['payload_kg']} kg "
                f"({z['payload_extrapolation_kg']:g} kg outside its payloads)"
            )
        if r.get("orientation"):
            o = r["orientation"]
            table(
                f"orientation: test {o['metric']}; raw {o['raw_test_mae_rot_mrad']:.3f}",
                ["rows", *o["methods"]],
                [
                    [
                        n,
                        *(
                            f"{v[str(n)]['mean']:.3f}±{v[str(n)]['std']:.3f}"
                            for v in o["methods"].values()
                        ),
                    ]
                    for n in r["sizes"]
                ],
            )
        if r["skipped"]:
            err_console.print(f"skipped sizes larger than the pool: {r['skipped']}")

    emit(result, as_json=as_json, render=render)
