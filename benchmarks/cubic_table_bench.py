"""The table's closed loop against the model's, linear against cubic interpolation
(``export --interpolation``), at the same grids, through the CLI.

Each case: ``cablecal export MODEL --config R [--payload KG] --format json --grid G
--interpolation I`` (kept: an existing table is reused), then ``cablecal verify TABLE
--config R --payload KG --model MODEL --targets reached --samples N --seed 0`` (the same
targets for every table of a model). A row per table: export wall / user CPU, export's
interpolation check (mean / max mm; orientation mean mrad), verify's table and model figures
(mm / mrad). ``--table-linear PATH`` verifies an existing linear table instead of exporting one.

    python benchmarks/cubic_table_bench.py --out /tmp/ctb --name posed \\
        --model /tmp/pmb/cogiro/physics1200 --config cogiro --payload 17 \\
        --grids 25,25,13 49,49,25 --interpolations cubic linear --samples 200
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from posed_models_bench import TIMES, run  # noqa: E402


def case(a: argparse.Namespace, grid: str, how: str) -> dict:
    """Export (or reuse) the table at ``grid`` read by ``how``, verify it; the row."""
    tag = f"{a.name}_{grid.replace(',', 'x')}_{how}"
    table = a.out / f"{tag}.json"
    rep = a.out / f"{tag}.export.json"
    if rep.exists():
        ex = json.loads(rep.read_text())
    else:
        kg = ["--payload", f"{a.payload:g}"] if a.export_payload else []
        args = ["export", str(a.model), "--config", a.config, *kg, "--format", "json",
                "--grid", grid, "--interpolation", how, "--out", str(table)]  # fmt: skip
        ex = run(args, f"export {tag}")
        ex["time_s"] = TIMES[f"export {tag}"]
        rep.write_text(json.dumps(ex, indent=1))
    return {"table": tag, "export": ex, "verify": verify(a, table, tag)}


def verify(a: argparse.Namespace, table: Path, tag: str) -> dict:
    rep = a.out / f"{tag}.verify.json"
    if rep.exists():
        return json.loads(rep.read_text())
    args = ["verify", str(table), "--config", a.config, "--payload", f"{a.payload:g}",
            "--model", str(a.model), "--targets", "reached", "--samples", str(a.samples),
            "--seed", "0"]  # fmt: skip
    out = run(args, f"verify {tag}")
    out["time_s"] = TIMES[f"verify {tag}"]
    rep.write_text(json.dumps(out, indent=1))
    return out


def row(r: dict) -> str:
    ex, ve = r["export"], r["verify"]
    t, m = ve["table"], ve["model"]
    rot = lambda d, k: f"{d[k]:.4f}" if k in d else "-"  # noqa: E731
    ext = ex.get("time_s", ["-", "-"])
    return (
        f"| {r['table']} | {ext[0]} / {ext[1]} s | {ex.get('interp_mean_mm', float('nan')):.4f}"
        f" / {ex.get('interp_max_mm', float('nan')):.3f} | {rot(ex, 'interp_rot_mean_mrad')} | "
        f"**{t['mae_mm']:.4f}** / {rot(t, 'mae_rot_mrad')} | {m['mae_mm']:.4f} / "
        f"{rot(m, 'mae_rot_mrad')} | {t['mae_mm'] / m['mae_mm'] - 1:+.0%} | {ve['n']} |"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--name", required=True)
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--config", required=True)
    p.add_argument("--payload", type=float, default=17.0)
    p.add_argument("--export-payload", action="store_true", help="export at --payload too")
    p.add_argument("--grids", nargs="*", default=["25,25,13"])
    p.add_argument("--interpolations", nargs="*", default=["cubic", "linear"])
    p.add_argument("--table-linear", type=Path, help="an existing linear table to verify")
    p.add_argument("--samples", type=int, default=200)
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    if a.table_linear is not None:
        tag = f"{a.name}_given_linear"
        side = Path(str(a.table_linear) + ".json")
        meta = json.loads((side if side.is_file() else a.table_linear).read_text())
        ex = {k: meta[k] for k in meta if k.startswith("interp_")}
        rows.append({"table": tag, "export": ex, "verify": verify(a, a.table_linear, tag)})
        print(row(rows[-1]), flush=True)
    for grid in a.grids:
        for how in a.interpolations:
            rows.append(case(a, grid, how))
            print(row(rows[-1]), flush=True)
    print("| table | export wall / user | interp mean / max mm | interp rot mean mrad | "
          "verify table mm / mrad | verify model mm / mrad | table vs model | n |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(row(r))
    (a.out / f"{a.name}_rows.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
