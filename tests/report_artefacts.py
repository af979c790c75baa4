"""Small real artefacts for the report tests: datasets, models, tables and results.

The 60 rows of ``datasets/example_17kg.csv`` (a simulated 17 kg set with its sidecar) are split
into 40 calibration and 20 test rows; two small models are fitted on 20 of the calibration rows
(few iterations; the second, only where a test needs it, with another seed, so its table
differs); then the CLI's own ``evaluate --json`` and ``export --json`` are run, as a
user would before ``cablecal report``. Everything is built once per test process.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cablecal.cli import app
from cablecal.data.dataset import read_dataset, write_dataset
from cablecal.metrics import error_metrics

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "datasets" / "example_17kg.csv"
# 20 of the calibration rows, 16-16, the default 10 folds and 5 networks for 20 rows: the
# programs of test_train's 20-row fits (also test_regions' and test_stations'), not their own
FIT = ["--hidden", "16,16", "--epochs", "30", "--samples", "20"]
GRID = ["--grid", "5,4,3"]


def cli(*args: str) -> dict | None:
    """Run a cablecal command in-process; its ``--json`` output parsed (None without)."""
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout) if "--json" in args else None


def _verify_doc(table_path: Path, n: int = 50) -> dict:
    """A result with the shape and keys of ``verify_table`` (the report shows it as it is);
    made from fixed residuals here, since the closed loop needs an MJX settle (slow to
    compile) that the report does not run."""
    rng = np.random.default_rng(0)
    unc = rng.normal(0, 0.01, (n, 3))
    out = {"uncompensated": error_metrics(unc), "table": error_metrics(unc * 0.05)}
    out["linear"], out["model"] = error_metrics(unc * 0.4), error_metrics(unc * 0.048)
    return {
        **out,
        "n": n,
        "payload_kg": 17.0,
        "table_path": str(table_path),
        "unsettled": 0,
        "table_payloads_kg": None,
        "warnings": [],
        "table_vs_uncompensated": out["table"]["mae_mm"] / out["uncompensated"]["mae_mm"],
    }


@functools.cache
def artefacts(root: Path) -> dict[str, Path | dict]:
    """Build (once) the inputs of a report of one model under ``root``.

    Returns:
      Paths (``calib``, ``test``, ``model``, ``table_csv``, ``table_json``, ``verify``) and
      the CLI's JSON results (``evaluate``, ``export``, ``export_json``).
    """
    root.mkdir(parents=True, exist_ok=True)
    ds = read_dataset(EXAMPLE)
    calib, test = root / "calib_17kg.csv", root / "test_17kg.csv"
    write_dataset(calib, ds.subset(np.arange(40)), ds.meta)
    write_dataset(test, ds.subset(np.arange(40, 60)), ds.meta)
    model = root / "models" / "m17"
    cli("fit", calib, "--out", model, *FIT, "--seed", "0")
    out: dict[str, Path | dict] = {"calib": calib, "test": test, "model": model}
    out["evaluate"] = cli("evaluate", model, test, "--json")
    out["table_csv"], out["table_json"] = root / "table.csv", root / "table.json"
    out["export"] = cli("export", model, "--out", out["table_csv"], *GRID, "--json")
    out["export_json"] = cli(
        "export", model, "--out", out["table_json"], "--format", "json", *GRID, "--json"
    )
    out["verify"] = root / "closed_loop.json"
    out["verify"].write_text(json.dumps(_verify_doc(out["table_csv"])))
    return out


@functools.cache
def other_artefacts(root: Path) -> dict[str, Path | dict]:
    """:func:`artefacts` plus a second model (another seed) and its tables, CSV and JSON.

    Returns:
      The paths of :func:`artefacts` and ``other_model``, ``other_table_csv``,
      ``other_table_json``.
    """
    out = dict(artefacts(root))
    other = out["other_model"] = root / "models" / "m17_seed1"
    cli("fit", out["calib"], "--out", other, *FIT, "--seed", "1")
    out["other_table_csv"] = root / "other_table.csv"
    out["other_table_json"] = root / "other_table.json"
    cli("export", other, "--out", out["other_table_csv"], *GRID)
    cli("export", other, "--out", out["other_table_json"], "--format", "json", *GRID)
    return out
