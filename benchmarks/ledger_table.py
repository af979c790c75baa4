"""Several accuracy-ledger runs side by side, as a Markdown table (for benchmarks/RESULTS.md).

  python benchmarks/ledger_table.py benchmarks/ledger_1f01581.json benchmarks/ledger.json
  python benchmarks/ledger_table.py A.json B.json --seeds     # per-seed values too

Each column is one run (its commit as the header); a cell is the mean per-axis MAE (mm) and the
noise band, or the case's status (``n/a``: the tool lacks the feature). The last column is the
change of the last run against the first, in per cent.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def cell(r: dict | None, seeds: bool) -> str:
    if r is None:
        return "-"
    if r.get("status") != "ok":
        return str(r.get("status"))
    text = f"{r['mean_mm']:.3f} ± {r['band_mm']:.3f}"
    if seeds:
        text += " (" + ", ".join(f"{v:.3f}" for v in r["values_mm"]) + ")"
    return text


def table(runs: list[dict], seeds: bool = False) -> str:
    """The Markdown table of ``runs`` (ledger documents), cases in the first run's order."""
    names: list[str] = []
    for run in runs:
        names += [n for n in run["cases"] if n not in names]
    head = ["case (per-axis MAE on held-out rows, mm)", *(r.get("commit") or "?" for r in runs)]
    lines = ["| " + " | ".join(head) + " | change |", "|" + "---|" * (len(head) + 1)]
    for n in names:
        rs = [run["cases"].get(n) for run in runs]
        first, last = rs[0], rs[-1]
        ok = all(r is not None and r.get("status") == "ok" for r in (first, last))
        change = f"{100 * (last['mean_mm'] / first['mean_mm'] - 1):+.0f} %" if ok else ""
        lines.append("| " + " | ".join([n, *(cell(r, seeds) for r in rs), change]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--seeds", action="store_true", help="per-seed values in every cell")
    args = ap.parse_args(argv)
    print(table([json.loads(p.read_text()) for p in args.runs], args.seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
