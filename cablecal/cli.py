"""The cablecal command line: parse, call one library function, render.

The only module that imports Typer and Rich. Library errors (:class:`CablecalError`) become one
red line on stderr and exit code 1; usage errors exit 2 (Typer/Click); Ctrl-C / SIGTERM exit
130 / 143 with nothing half-written (the library writes atomically). Progress bars and tables go
to stderr, so ``--json`` output on stdout stays machine-readable.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import sys
from collections.abc import Callable, Iterator
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from . import __version__
from .errors import CablecalError, InputError

err_console = Console(stderr=True, highlight=False)
out_console = Console(highlight=False)
if not out_console.is_terminal:  # pipes and logs: wide enough for the metric tables
    out_console = Console(highlight=False, width=132)

app = typer.Typer(
    name="cablecal",
    help="Calibration of cable-driven parallel robots: simulate, fit, evaluate, export.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

ProgressFn = Callable[[int, int, dict[str, Any]], None]


# ----------------------------------------------------------------------------- plumbing


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so atomic writers clean up before exit 143."""


def _fail(message: str, code: int = 1) -> typer.Exit:
    err_console.print(f"[red]error:[/red] {message}", markup=True, soft_wrap=True)
    return typer.Exit(code)


def command(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Map library errors to one stderr line and an exit code; no tracebacks."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise
        except CablecalError as exc:
            raise _fail(str(exc), exc.exit_code) from None
        except Terminated:
            raise _fail("terminated; nothing was written", 143) from None
        except KeyboardInterrupt:
            raise _fail("interrupted; nothing was written", 130) from None
        except OSError as exc:
            name = f"{exc.filename}: " if exc.filename else ""
            raise _fail(f"{name}{exc.strerror or exc}") from None
        except Exception as exc:  # a bug: still one line, traceback on request
            if os.environ.get("CABLECAL_DEBUG"):
                raise
            raise _fail(
                f"internal error: {type(exc).__name__}: {exc} "
                "(CABLECAL_DEBUG=1 shows the traceback)"
            ) from None

    return wrapper


@contextlib.contextmanager
def progress_bar(description: str, *, enabled: bool = True) -> Iterator[ProgressFn]:
    """A Rich progress bar on stderr, as a ``progress(done, total, info)`` callback."""
    if not enabled or not err_console.is_terminal and os.environ.get("CABLECAL_PROGRESS") != "1":
        yield lambda done, total, info: None
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=err_console, transient=False) as prog:
        task = prog.add_task(description, total=None, info="")

        def update(done: int, total: int, info: dict[str, Any]) -> None:
            text = "  ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items()
            )
            prog.update(task, completed=done, total=total, info=text)

        yield update


def emit(result: dict[str, Any], *, as_json: bool, render: Callable[[dict[str, Any]], None]):
    """Print ``result`` as JSON on stdout, or render it for a person."""
    if as_json:
        sys.stdout.write(json.dumps(result, indent=2, sort_keys=True, default=_json_default) + "\n")
    else:
        render(result)


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def table(title: str, columns: list[str], rows: list[list[Any]]) -> None:
    """Render a simple table on stdout."""
    t = Table(title=title, title_justify="left")
    for c in columns:
        t.add_column(c, justify="right" if c not in ("method", "payload", "path") else "left")
    for r in rows:
        t.add_row(*[f"{v:.3f}" if isinstance(v, float) else str(v) for v in r])
    out_console.print(t)


def parse_floats(text: str, n: int | None, option: str) -> list[float]:
    """Parse ``"1,2,3"``; raise a usage error naming ``option`` when malformed."""
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(
            f"expected comma-separated numbers, got {text!r}", param_hint=option
        ) from None
    if n is not None and len(vals) != n:
        raise typer.BadParameter(
            f"expected {n} comma-separated numbers, got {text!r}", param_hint=option
        )
    return vals


def parse_ints(text: str, option: str) -> list[int]:
    """Parse ``"64,64"`` into whole numbers >= 1 (usage error otherwise)."""
    vals = parse_floats(text, None, option)
    if not vals or any(v != int(v) or v < 1 for v in vals):
        raise typer.BadParameter(
            f"expected comma-separated whole numbers >= 1, got {text!r}", param_hint=option
        )
    return [int(v) for v in vals]


def _version(value: bool) -> None:
    if value:
        out_console.print(f"cablecal {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """cablecal: learn and export the error compensation of a cable-driven parallel robot.

    Workflow: simulate (or import) -> fit -> evaluate / curve -> export -> verify.
    """


JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed (same seed, same result).")]


class Sampling(str, Enum):
    grid = "grid"
    uniform = "uniform"
    sobol = "sobol"
    halton = "halton"


class Transfer(str, Enum):
    auto = "auto"
    full = "full"
    head = "head"
    offset = "offset"
    affine = "affine"


class TableFormat(str, Enum):
    csv = "csv"
    json = "json"
    c = "c"


def not_ready(what: str) -> InputError:
    from .errors import NotReadyError

    return NotReadyError(f"'{what}' is not implemented in cablecal {__version__} yet")


# ----------------------------------------------------------------------------- commands


@app.command("simulate")
@command
def simulate_cmd(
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
    as_json: JsonOpt = False,
) -> None:
    """Simulate (target, measured) datasets per payload with MuJoCo MJX.

    Writes OUT/PREFIX_<kg>.csv and its .json sidecar per payload (same seed, same CSV bytes).
    Worlds that do not settle are reported and left out.

    Example: cablecal simulate --config configs/default.toml --payload 5 --payload 33
    --samples 2000 --sampling uniform --seed 0 --out datasets/sim/
    """
    from .config import load_robot
    from .simulate import simulate_datasets

    shape = None
    if grid is not None:
        shape = parse_ints(grid, "--grid")
        if len(shape) != 3:
            raise typer.BadParameter(f"expected NX,NY,NZ, got {grid!r}", param_hint="--grid")
    robot = load_robot(config)
    with progress_bar("simulate", enabled=not as_json) as progress:
        result = simulate_datasets(
            robot,
            out_dir=out,
            payloads_kg=payload,
            samples=samples,
            sampling=sampling.value,
            seed=seed,
            prefix=prefix,
            grid=None if shape is None else (shape[0], shape[1], shape[2]),
            config_source=str(config),
            progress=progress,
        )
    for w in result["warnings"]:
        err_console.print(f"[yellow]warning:[/yellow] {w}", markup=True, soft_wrap=True)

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


class LossKind(str, Enum):
    l2 = "l2"
    l1 = "l1"


class OptimizerKind(str, Enum):
    lbfgs = "lbfgs"
    adam = "adam"


def _enable_compile_cache() -> None:
    """Persist jitted training loops across runs (a fresh fit then starts in seconds)."""
    import jax

    cache = os.environ.get("CABLECAL_JAX_CACHE", str(Path.home() / ".cache" / "cablecal" / "jax"))
    if cache and cache != "0":
        with contextlib.suppress(Exception):
            jax.config.update("jax_compilation_cache_dir", cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@app.command("fit")
@command
def fit_cmd(
    data: Annotated[Path, typer.Argument(help="Training dataset (CSV).")],
    out: Annotated[Path, typer.Option("--out", help="Model directory to write.")],
    init: Annotated[
        Path | None, typer.Option("--init", help="Warm-start from this model directory.")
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
        int, typer.Option("--ensemble", min=1, help="Train K members at once; mean + spread.")
    ] = 1,
    loss: Annotated[LossKind, typer.Option("--loss", help="Training loss.")] = LossKind.l2,
    optimizer: Annotated[
        OptimizerKind, typer.Option("--optimizer", help="lbfgs (full batch) or adam.")
    ] = OptimizerKind.lbfgs,
    l2: Annotated[
        float | None, typer.Option("--l2", help="Fixed L2 prior strength (default: by CV).")
    ] = None,
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate.")] = 1e-3,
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

    Example: cablecal fit datasets/sim/sim_33kg.csv --out models/m33 --init models/m17
    --samples 20
    """
    from .dataset import read_dataset
    from .train import fit_model

    widths = parse_ints(hidden, "--hidden") if hidden is not None else None
    ds = read_dataset(data)
    _enable_compile_cache()
    with progress_bar("fit", enabled=not as_json) as prog:
        result = fit_model(
            ds,
            out_dir=out,
            init=init,
            transfer=transfer.value,
            samples=samples,
            seed=seed,
            epochs=epochs,
            hidden=widths,
            ensemble=ensemble,
            loss=loss.value,
            activation=activation,
            optimizer=optimizer.value,
            l2=l2,
            lr=lr,
            allow_other_robot=allow_other_robot,
            progress=prog,
        )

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
        table(
            f"fit {r['out']}: {r['rows_train']} of {r['rows']} rows, strategy "
            f"{r['strategy']} (per-axis MAE, mm)",
            ["set", "raw", "linear", "model"],
            rows,
        )
        cands = r["cv"].get("candidates_mm") or {}
        if len(cands) > 1:
            text = ", ".join(f"{k} {v:.3f}" for k, v in sorted(cands.items(), key=lambda kv: kv[1]))
            out_console.print(f"CV scores (mm): {text}")

    emit(result, as_json=as_json, render=render)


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
    plot: Annotated[Path | None, typer.Option("--plot", help="Write the curve (PNG).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Learning curves: test MAE vs training rows for linear, scratch and transfer methods.

    Example: cablecal curve datasets/sim/sim_33kg.csv --init models/m17 --test-fraction 0.4
    --sizes 10,20,50,100 --seeds 5 --out curve.json --plot curve.png
    """
    from .curve import learning_curve, plot_curve, write_curve
    from .dataset import read_dataset

    size_list = parse_ints(sizes, "--sizes")
    widths = tuple(parse_ints(hidden, "--hidden")) if hidden is not None else None
    ds = read_dataset(data)
    ts = read_dataset(test) if test is not None else None
    _enable_compile_cache()
    with progress_bar("curve", enabled=not as_json) as prog:
        result = learning_curve(
            ds,
            test=ts,
            test_fraction=test_fraction,
            init=init,
            sizes=size_list,
            seeds=seeds,
            seed=seed,
            hidden=widths,
            epochs=epochs,
            progress=prog,
        )
    result["out"] = str(out)
    write_curve(result, out)
    if plot is not None:
        plot_curve(result, plot)
        result["plot"] = str(plot)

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
        if r["skipped"]:
            err_console.print(f"skipped sizes larger than the pool: {r['skipped']}")

    emit(result, as_json=as_json, render=render)


@app.command("evaluate")
@command
def evaluate_cmd(
    model: Annotated[Path, typer.Argument(help="Model directory.")],
    data: Annotated[Path, typer.Argument(help="Dataset to evaluate on (CSV).")],
    plot: Annotated[Path | None, typer.Option("--plot", help="Write an error plot (PNG).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Report raw, linear-baseline and model errors on a dataset.

    Example: cablecal evaluate models/m33 datasets/sim/test_33kg.csv --json
    """
    from .evaluate import evaluate_model

    result = evaluate_model(model, data, plot=plot)
    for w in result["warnings"]:
        err_console.print(f"[yellow]warning:[/yellow] {w}")
    emit(result, as_json=as_json, render=_render_metrics("evaluate", ("raw", "linear", "model")))


def _render_metrics(title: str, methods: tuple[str, ...]) -> Callable[[dict[str, Any]], None]:
    keys = ["mae_mm", "euclid_mm", "p95_mm", "max_mm", "mae_x_mm", "mae_y_mm", "mae_z_mm"]

    def render(result: dict[str, Any]) -> None:
        rows = [[m] + [result[m][k] for k in keys] for m in methods if m in result]
        title_n = f"{title}: {result['n']} points (mm; mae = mean over x, y, z)"
        table(title_n, ["method", *keys], rows)
        if "spread_mm" in result.get("model", {}):
            out_console.print(f"ensemble spread: {result['model']['spread_mm']:.3f} mm")

    return render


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
    as_json: JsonOpt = False,
) -> None:
    """Export a correction table (grid of targets -> commands and cable lengths).

    Example: cablecal export models/m33 --out table.csv --grid 13,13,7 --format csv
    """
    from .export import export_table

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
        )
    for w in result["warnings"]:
        err_console.print(f"[yellow]warning:[/yellow] {w}")

    def render(r: dict[str, Any]) -> None:
        table(
            f"export: {r['path']}",
            ["format", "grid", "rows", "interp mean mm", "p99 mm", "max mm", "extrapolated"],
            [
                [
                    r["format"],
                    "x".join(map(str, r["grid"])),
                    r["rows"],
                    r["interp_mean_mm"],
                    r["interp_p99_mm"],
                    r["interp_max_mm"],
                    r["extrapolated"],
                ]
            ],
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
) -> None:
    """Closed loop in simulation: drive the robot with the table's commands, report reach.

    Example: cablecal verify table.csv --config configs/default.toml --payload 33
    --model models/m33
    """
    from .verify import verify_table

    with progress_bar("verify", enabled=not as_json) as progress:
        result = verify_table(
            table_file,
            config=config,
            payload_kg=payload,
            model_dir=model,
            samples=samples,
            seed=seed,
            progress=progress,
        )
    if result["unsettled"]:
        err_console.print(f"[yellow]warning:[/yellow] {result['unsettled']} worlds unsettled")

    def render(r: dict[str, Any]) -> None:
        _render_metrics(
            f"verify (reached error, {r['payload_kg']:g} kg)",
            ("uncompensated", "linear", "model", "table"),
        )(r)
        out_console.print(f"table / uncompensated: {100 * r['table_vs_uncompensated']:.1f} %")

    emit(result, as_json=as_json, render=render)


class ImportLayout(str, Enum):
    paper_real = "paper-real"
    paper_sim = "paper-sim"


class ImportUnits(str, Enum):
    m = "m"
    mm = "mm"


class RegisterMode(str, Enum):
    none = "none"
    rigid = "rigid"
    similarity = "similarity"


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
    out_console.print(f"wrote {r['rows_out']} of {r['rows_in']} rows to {r['out']}")
    if r["transform_out"]:
        out_console.print(f"wrote transform to {r['transform_out']}")


@app.command("import")
@command
def import_cmd(
    src: Annotated[Path, typer.Argument(help="External file (CSV / text) to convert.")],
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
    as_json: JsonOpt = False,
) -> None:
    """Convert an external file (laser tracker export, the paper's data) into a dataset.

    Example: cablecal import real_33kg.csv --layout paper-real --register rigid
    --save-transform T33.json --payload-kg 33 --out datasets/real/real_33kg.csv
    """
    from .importer import import_file

    result = import_file(
        src,
        out=out,
        save_transform_to=save_transform,
        columns=None if columns is None else columns.split(","),
        units=None if units is None else units.value,
        header=header,
        delimiter=delimiter,
        layout=None if layout is None else layout.value,
        register=None if register is None else register.value,
        transform=transform,
        payload_kg=payload_kg,
        paired=paired,
        drop_outliers=drop_outliers,
    )
    for w in result["warnings"]:
        err_console.print(f"[yellow]warning:[/yellow] {w}", markup=True, soft_wrap=True)
    emit(result, as_json=as_json, render=_render_import)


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
    from .summary import summarize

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


def main() -> None:
    """Console-script entry point (SIGTERM is turned into a clean interrupted exit)."""

    def on_term(signum: int, frame: Any) -> None:
        raise Terminated

    signal.signal(signal.SIGTERM, on_term)
    app()


if __name__ == "__main__":
    main()
