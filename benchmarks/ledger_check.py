"""Compare an accuracy-ledger run with the committed baseline; exit 1 where a case got worse.

A case fails when its mean test MAE exceeds the baseline's mean by more than the baseline's
noise band (the seed spread's standard error, at least 1 % of the mean: see ledger.py), or
when it ran into an error. Cases better than the baseline by more than the band are listed
as improvements (a reason to commit a new baseline with the change that made them).

  python benchmarks/ledger_check.py --quick        # run the quick subset, then compare
  python benchmarks/ledger_check.py                # run the full ledger, then compare
  python benchmarks/ledger_check.py --run benchmarks/ledger.json   # compare an existing run
  python benchmarks/ledger_check.py --run X.json --baseline benchmarks/ledger_1f01581.json
  python benchmarks/ledger_check.py --quick --ref /tmp/parent   # baseline: that tree, here
  python benchmarks/ledger_check.py --quick --ref /tmp/parent --record-cpu   # keep it for this CPU

The figures depend on the CPU as well as on the code: XLA rounds float32 differently on
AVX-512 and AVX2 machines, and the chaotic cases move with it (the same code gave real 17 -> 33
kg n=20 1.422 mm on the baseline's CPU and 1.528 on another). Each run records its CPU; on a
CPU other than the baseline's the check says so, and ``--ref DIR`` (the parent commit in a git
worktree) runs the same cases with that tree on this machine and compares against them.

A CPU can have a baseline of its own (``benchmarks/ledger_baseline_cpu/<cpu>.json``, committed):
its cases replace the default baseline's for runs on that CPU, the rest still come from the
default one (and the note names them). ``--record-cpu`` writes the compared baseline's cases
(those of ``--ref`` where given, else the run's) into this CPU's file: record it from the code
the default baseline was made with, or from the parent of a change, never from the change.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ROOT / "benchmarks" / "ledger_baseline.json"
CPU_BASELINES = ROOT / "benchmarks" / "ledger_baseline_cpu"


def cpu_slug(cpu: str) -> str:
    """A file name for a CPU fingerprint (``"AMD EPYC, avx2"`` -> ``"amd-epyc-avx2"``)."""
    return "-".join("".join(c if c.isalnum() else " " for c in cpu.lower()).split()) or "unknown"


def cpu_baseline_path(folder: Path, cpu: str) -> Path:
    """The file of ``cpu``'s own baseline in ``folder``."""
    return folder / f"{cpu_slug(cpu)}.json"


def with_cpu_baseline(base: dict, cpu: str | None, folder: Path) -> tuple[dict, list[str]]:
    """The baseline for a run on ``cpu``: ``base`` with the cases of that CPU's own baseline
    (:func:`cpu_baseline_path`) in place of its own, and the names of the cases taken from it.

    Args:
      base: the default baseline document.
      cpu: the run's CPU fingerprint (None: not recorded).
      folder: the folder of the per-CPU baselines.

    Returns:
      ``(baseline, names)``: the merged document (its other fields, ``cpu`` among them, are
      the default baseline's) and the cases that came from the CPU's file ([] where it has
      none).
    """
    path = cpu_baseline_path(folder, cpu) if cpu else None
    if path is None or not path.is_file():
        return base, []
    own = json.loads(path.read_text())["cases"]
    merged = dict(base, cases={**base["cases"], **own})
    return merged, sorted(own)


def compare(run: dict, base: dict) -> tuple[list[dict], bool]:
    """Rows (case, baseline, run, diff, band, verdict) and whether every case passed.

    Args:
      run: a ledger JSON document (``ledger.py``'s output).
      base: the baseline ledger document.

    Returns:
      One row per case of ``run`` that the baseline has, and True when none is worse.
    """
    rows, ok = [], True
    for name, r in run["cases"].items():
        b = base["cases"].get(name)
        if b is None or b.get("status") != "ok":
            rows.append({"case": name, "verdict": "new"})
            continue
        if r.get("status") != "ok":
            ok = ok and r.get("status") in ("skipped",)
            rows.append({"case": name, "verdict": r.get("status"), "why": r.get("why", "")})
            continue
        diff = r["mean_mm"] - b["mean_mm"]
        band = b["band_mm"]
        verdict = "WORSE" if diff > band else ("better" if diff < -band else "same")
        ok = ok and verdict != "WORSE"
        rows.append(
            {
                "case": name,
                "baseline_mm": b["mean_mm"],
                "run_mm": r["mean_mm"],
                "diff_mm": diff,
                "band_mm": band,
                "verdict": verdict,
            }
        )
    return rows, ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="run the quick subset first")
    ap.add_argument("--run", type=Path, default=None, help="compare this ledger JSON (no run)")
    ap.add_argument("--baseline", type=Path, default=BASELINE)
    ap.add_argument("--tool", type=Path, default=None, help="source tree to run (ledger --tool)")
    ap.add_argument(
        "--ref", type=Path, default=None, help="run this source tree too; it is the baseline"
    )
    ap.add_argument(
        "--record-cpu",
        action="store_true",
        help="write the compared baseline's cases (--ref's, else the run's) as this CPU's",
    )
    ap.add_argument("--cpu-baselines", type=Path, default=CPU_BASELINES, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    run_path, base_path = args.run, args.baseline
    kind = "quick" if args.quick else "full"
    if run_path is None:
        run_path = ROOT / "benchmarks" / "out" / f"ledger_check_{kind}.json"
        _run_ledger(args.quick, run_path, args.tool)
    if args.ref is not None:
        base_path = run_path.with_name(f"{run_path.stem}_ref.json")
        _run_ledger(args.quick, base_path, args.ref)
    run = json.loads(run_path.read_text())
    base = json.loads(base_path.read_text())
    if args.record_cpu:
        _record_cpu(base if args.ref is not None else run, args.cpu_baselines)
    own: list[str] = []
    if args.ref is None and args.baseline == BASELINE:
        base, own = with_cpu_baseline(base, run.get("cpu"), args.cpu_baselines)
    if own:
        mine = cpu_baseline_path(args.cpu_baselines, run["cpu"])
        print(f"baseline of this CPU ({run['cpu']}) for {len(own)} cases: {mine}")
    other = [n for n in run["cases"] if n not in own and n in base["cases"]]
    if other and run.get("cpu") != base.get("cpu"):
        print(
            f"note: baseline CPU {base.get('cpu', 'not recorded')}, this run's "
            f"{run.get('cpu', 'not recorded')} ({len(other)} of the run's cases); float32 "
            "rounding differs between CPUs and moves the chaotic cases: compare with --ref (the "
            "parent tree) on one machine, or record this CPU's baseline (--record-cpu)"
        )
    rows, ok = compare(run, base)
    print(f"\n{'case':44s} {'baseline':>9s} {'run':>9s} {'diff':>8s} {'band':>7s}  verdict")
    for r in rows:
        if "diff_mm" in r:
            print(
                f"{r['case']:44s} {r['baseline_mm']:9.3f} {r['run_mm']:9.3f} "
                f"{r['diff_mm']:+8.3f} {r['band_mm']:7.3f}  {r['verdict']}"
            )
        else:
            print(f"{r['case']:44s} {'':>36s}  {r['verdict']} {r.get('why', '')}")
    print(f"\n{'PASS' if ok else 'FAIL'}: {run_path} against {base_path}")
    return 0 if ok else 1


def _record_cpu(doc: dict, folder: Path) -> Path:
    """Merge ``doc``'s cases that ran (status ok) into its CPU's baseline file; returns it."""
    cpu = doc.get("cpu")
    if not cpu:
        raise SystemExit("ledger_check: the run records no CPU; run it again with ledger.py")
    path = cpu_baseline_path(folder, cpu)
    old = json.loads(path.read_text())["cases"] if path.is_file() else {}
    cases = {**old, **{k: v for k, v in doc["cases"].items() if v.get("status") == "ok"}}
    keep = {k: doc.get(k) for k in ("cpu", "machine", "commit", "date", "metric")}
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dict(keep, cases=dict(sorted(cases.items()))), indent=1) + "\n")
    print(f"recorded {len(cases)} cases as the baseline of {cpu}: {path}")
    return path


def _run_ledger(quick: bool, out: Path, tool: Path | None) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import ledger

    extra = ["--tool", str(tool)] if tool else []
    ledger.main([*(["--quick"] if quick else []), "--out", str(out), *extra])


if __name__ == "__main__":
    raise SystemExit(main())
