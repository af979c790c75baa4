"""Sum a profiled test run: where the suite's time goes, by file, by test and by program.

    CABLECAL_TEST_PROFILE=/tmp/prof make test
    python benchmarks/test_profile.py /tmp/prof [--top 25] [--json out.json]

Reads the JSON lines ``tests/compile_profile.py`` wrote (one per test, per xdist worker) and
prints: the run's worker-seconds and how much of them JAX's in-process tracing, lowering and
compiling took; the files by worker-seconds; the slowest tests with their compile share; and
the compiled functions by total compile seconds, with how many times each name compiled (a
name compiled in many tests is a program the tests could share, or shrink).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def load(folder: Path) -> list[dict]:
    rows = []
    for path in sorted(folder.glob("*.jsonl")):
        rows += [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return rows


def summary(rows: list[dict], top: int) -> dict:
    phases = ("trace_s", "mlir_s", "backend_s", "cache_saved_s")
    total = {k: round(sum(r.get(k, 0.0) for r in rows), 1) for k in ("wall_s", "cpu_s", *phases)}
    by_file: dict[str, dict] = defaultdict(
        lambda: {"wall_s": 0.0, "cpu_s": 0.0, "backend_s": 0.0, "tests": 0}
    )
    programs: dict[str, dict] = defaultdict(lambda: {"s": 0.0, "n": 0, "tests": set()})
    for r in rows:
        f = by_file[r["test"].split("::")[0]]
        f["wall_s"] += r["wall_s"]
        f["cpu_s"] += r.get("cpu_s", 0.0)
        f["backend_s"] += r.get("backend_s", 0.0)
        f["tests"] += 1
        for name, secs in r["programs"]:
            p = programs[name]
            p["s"] += secs
            p["n"] += 1
            p["tests"].add(r["test"])
    files = sorted(by_file.items(), key=lambda kv: -kv[1]["wall_s"])
    tests = sorted(rows, key=lambda r: -r["wall_s"])
    progs = sorted(programs.items(), key=lambda kv: -kv[1]["s"])
    return {
        "tests": len(rows),
        "total": total,
        "files": [
            {"file": k, **{a: round(b, 1) if isinstance(b, float) else b for a, b in v.items()}}
            for k, v in files
        ],
        "slowest": [
            {
                "test": r["test"],
                "wall_s": r["wall_s"],
                "cpu_s": r.get("cpu_s", 0.0),
                "backend_s": round(r.get("backend_s", 0.0), 1),
                "trace_s": round(r.get("trace_s", 0.0), 1),
            }
            for r in tests[:top]
        ],
        "programs": [
            {"name": k, "compile_s": round(v["s"], 1), "compiles": v["n"], "tests": len(v["tests"])}
            for k, v in progs[:top]
        ],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    s = summary(load(args.folder), args.top)
    t = s["total"]
    print(
        f"{s['tests']} tests, {t['wall_s']:.0f} worker-s ({t['cpu_s']:.0f} CPU-s); "
        f"in process: trace {t['trace_s']:.0f} s, "
        f"MLIR {t['mlir_s']:.0f} s, compile {t['backend_s']:.0f} s "
        f"(of which cache loads saved {t['cache_saved_s']:.0f} s)"
    )
    print(f"\n{'file':48s} {'tests':>5s} {'worker-s':>9s} {'cpu-s':>7s} {'compile-s':>9s}")
    for f in s["files"][: args.top]:
        print(
            f"{f['file']:48s} {f['tests']:5d} {f['wall_s']:9.1f} {f['cpu_s']:7.1f}"
            f" {f['backend_s']:9.1f}"
        )
    print(f"\n{'test':80s} {'wall-s':>7s} {'cpu-s':>6s} {'compile':>7s} {'trace':>6s}")
    for r in s["slowest"]:
        print(
            f"{r['test'][:80]:80s} {r['wall_s']:7.1f} {r['cpu_s']:6.1f} {r['backend_s']:7.1f}"
            f" {r['trace_s']:6.1f}"
        )
    print(f"\n{'compiled function':60s} {'s':>7s} {'times':>6s} {'tests':>6s}")
    for p in s["programs"]:
        print(f"{p['name'][:60]:60s} {p['compile_s']:7.1f} {p['compiles']:6d} {p['tests']:6d}")
    if args.json:
        args.json.write_text(json.dumps(s, indent=1) + "\n")


if __name__ == "__main__":
    main()
