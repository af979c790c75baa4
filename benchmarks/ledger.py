"""Accuracy ledger: a fixed, broad set of fits run through the CLI, several seeds each.

Every case fits models with ``cablecal fit`` (default flags beyond the data, ``--init``,
``--physics``, ``--samples`` and ``--seed``) and scores them with ``cablecal evaluate --json``
on held-out rows: the per-axis MAE (mm, ``model.mae_mm``). Per case the ledger records the
per-seed values, their mean and a noise band from the seed spread (the standard error of the
mean, at least 1 % of the mean); ``ledger_check.py`` compares a run against
``benchmarks/ledger_baseline.json`` with that band.

Data (made once with *this* repository's tool, cached under ``benchmarks/out/ledger_data`` and
keyed by the robot files and the sources of ``cablecal/sim``, so that two tools are compared on
the same rows):
  - simulated robots: the built-in ``default`` (5 / 17 / 33 kg) and the ledger's own
    ``ledger_robots/wide.toml`` (other anchors, stiffer sagging cables, larger errors; 4 / 12 /
    25 kg) and ``ledger_robots/soft.toml`` (soft straight cables, pulley-aware controller; 8 /
    20 kg), and two platform robots, the built-in ``cogiro`` (8 cables; 17 / 33 kg) and
    ``platform4`` (4 cables, tilted by its statics; 17 kg), scored on the tool point's position;
    per payload a 1,200-row Sobol pool (seed 0) and a 500-row uniform test set (seed 1);
  - the paper's real 17 and 33 kg files (``../shared/seed-data``, read in place, never copied
    into the repository), imported with ``--layout paper-real``; 60/40 random splits (711 / 474
    rows) by split seed. Cases on real data are skipped when the seed data is absent.

The tool under test is any cablecal source tree (``--tool DIR``, default this repository), run as
``python -m cablecal.cli`` with ``PYTHONPATH=DIR``; cases that need a feature the tool lacks
(``--physics``, several files in one fit) are recorded as ``n/a``.

  python benchmarks/ledger.py                  # full ledger -> benchmarks/ledger.json
  python benchmarks/ledger.py --quick          # the quick subset (benchmarks/out/ledger_quick.json)
  python benchmarks/ledger.py --tool /tmp/old  # another release's tree, same data
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from ledger_cases import CASES, REAL_KG, ROBOTS, Case  # noqa: E402

SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
DATA_CACHE = ROOT / "benchmarks" / "out" / "ledger_data"
POOL_ROWS, TEST_ROWS, REAL_TRAIN_FRACTION = 1200, 500, 0.6
BAND_MIN_REL = 0.01
"""The noise band of a case is at least this fraction of its mean."""


class CliError(RuntimeError):
    """A CLI call of the tool under test exited non-zero."""


def _cli(tool: Path, args: list[str], cwd: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(tool), PYTHONUNBUFFERED="1")
    r = subprocess.run(
        [sys.executable, "-m", "cablecal.cli", *map(str, args)],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise CliError(f"{args[0]} exited {r.returncode}: {last}")
    return r.stdout


def _data_key() -> str:
    h = hashlib.sha256()
    for p in sorted((ROOT / "cablecal" / "sim").glob("*.py")) + sorted(
        (ROOT / "benchmarks" / "ledger_robots").glob("*.toml")
    ):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:12]


class Runner:
    """Runs one tool's CLI over the ledger's data; fits and scores are memoised by name."""

    def __init__(self, tool: Path, work: Path, log, resume: bool = False) -> None:
        self.tool, self.work, self.log, self.resume = tool, work, log, resume
        self.data_dir = DATA_CACHE / _data_key()
        self._scores: dict[tuple[str, str], float] = {}
        self._made: set[str] = set()
        helps = {c: _cli(tool, [c, "--help"], work) for c in ("fit",)}
        self.features = {"physics": "--physics" in helps["fit"], "files": "..." in helps["fit"]}
        self.features["identify"] = "identify" in _cli(tool, ["--help"], work)

    # --- data (always made with this repository's tool) ---
    def sim(self, robot: str, kg: float, kind: str) -> Path:
        """The ``pool`` (1,200 Sobol rows) or ``test`` (500 uniform rows) file of a robot."""
        path = self.data_dir / robot / f"{kind}_{kg:g}kg.csv"
        if not path.exists():
            config, payloads = ROBOTS[robot]
            n, sampling, seed = (
                (POOL_ROWS, "sobol", 0) if kind == "pool" else (TEST_ROWS, "uniform", 1)
            )
            self.log(f"  simulating {robot} {kind} ({n} rows per payload)")
            args = ["simulate", "--config", config, "--samples", n, "--sampling", sampling]
            for p in payloads:
                args += ["--payload", p]
            tmp = path.parent.with_name(path.parent.name + ".part")
            _cli(ROOT, [*args, "--seed", seed, "--out", tmp, "--prefix", kind], ROOT)
            tmp.mkdir(parents=True, exist_ok=True)
            path.parent.mkdir(parents=True, exist_ok=True)
            for f in tmp.iterdir():
                f.replace(path.parent / f.name)
            tmp.rmdir()
        return path

    def real(self, kg: int, split: int | None) -> tuple[Path, Path] | Path:
        """The imported real file (``split`` None) or its (train, test) files of one split."""
        whole = self.data_dir / "real" / f"real_{kg}kg.csv"
        if not whole.exists():
            whole.parent.mkdir(parents=True, exist_ok=True)
            src = SEED_DATA / f"real_{kg}kg.csv"
            args = ["import", src, "--layout", "paper-real", "--payload-kg", kg, "--out", whole]
            _cli(ROOT, args, ROOT)
        if split is None:
            return whole
        train = whole.with_name(f"real_{kg}kg_split{split}_train.csv")
        test = whole.with_name(f"real_{kg}kg_split{split}_test.csv")
        if not test.exists():
            sys.path.insert(0, str(ROOT))
            from cablecal.data.dataset import read_dataset, write_dataset

            ds = read_dataset(whole)
            perm = np.random.default_rng(split).permutation(len(ds))
            k = int(round(REAL_TRAIN_FRACTION * len(ds)))
            meta = json.loads(whole.with_suffix(".json").read_text())
            write_dataset(train, ds.subset(np.sort(perm[:k])), meta)
            write_dataset(test, ds.subset(np.sort(perm[k:])), meta)
        return train, test

    def prepare(self) -> None:
        """Make every cached data file the cases read."""
        for robot, (_, payloads) in ROBOTS.items():
            for kind in ("pool", "test"):
                self.sim(robot, payloads[0], kind)
        if SEED_DATA.is_dir():
            for kg in REAL_KG:
                for split in range(5):
                    self.real(kg, split)

    # --- the tool under test ---
    def fit(self, name: str, files: list[Path], *flags) -> Path:
        out, key = self.work / "models" / name, f"fit {name}"
        if self.resume and (out / "model.json").is_file():
            self._made.add(key)
        if key not in self._made:
            _cli(self.tool, ["fit", *files, "--out", out, *flags], self.work)
            self._made.add(key)
        return out

    def identify(self, name: str, data: Path, config: str, *flags) -> Path:
        out, key = self.work / "robots" / f"{name}.toml", f"identify {name}"
        if self.resume and out.is_file():
            self._made.add(key)
        if key not in self._made:
            out.parent.mkdir(parents=True, exist_ok=True)
            args = ["identify", data, "--config", config, "--out", out, *flags]
            _cli(self.tool, args, self.work)
            self._made.add(key)
        return out

    def mae(self, model: Path, test: Path) -> float:
        """Per-axis MAE (mm) of a model directory on a test file (``evaluate --json``)."""
        key = (str(model), str(test))
        if key not in self._scores:
            doc = json.loads(_cli(self.tool, ["evaluate", model, test, "--json"], self.work))
            self._scores[key] = float(doc["model"]["mae_mm"])
        return self._scores[key]


def summarise(values: list[float]) -> dict:
    """Mean, per-seed values and the noise band (SEM over seeds, >= 1 % of the mean), mm."""
    v = np.asarray(values, dtype=float)
    sem = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
    mean = float(v.mean())
    return {"mean_mm": mean, "values_mm": v.tolist(), "band_mm": max(sem, BAND_MIN_REL * mean)}


def run_case(case: Case, runner: Runner, log) -> dict:
    missing = [f for f in case.needs if not runner.features.get(f, True)]
    if case.real and not SEED_DATA.is_dir():
        return {"status": "skipped", "why": "the paper's seed data is absent"}
    if missing:
        return {"status": "n/a", "why": f"the tool has no {', '.join(missing)}"}
    t0, values = time.perf_counter(), []
    try:
        for seed in case.seeds:
            values.append(case.run(runner, seed))
    except CliError as exc:
        return {"status": "error", "why": str(exc), "values_mm": values}
    res = {"status": "ok", "seeds": list(case.seeds), **summarise(values)}
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    log(f"{case.name:44s} {res['mean_mm']:8.3f} ± {res['band_mm']:.3f} mm  ({res['wall_s']:.0f} s)")
    return res


def _git_head(tool: Path) -> str | None:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tool, capture_output=True)
    return r.stdout.decode().strip() or None


def cpu_fingerprint() -> str:
    """The CPU model and its widest vector extension (``/proc/cpuinfo``): XLA's float32
    kernels round differently on AVX-512 and AVX2 machines, and the ledger's chaotic cases
    move with that rounding (RESULTS: the same code, real 17 -> 33 kg n=20, 1.422 and 1.528
    mm on two CPUs)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    fields = dict(
        (k.strip(), v.strip()) for k, _, v in (ln.partition(":") for ln in info.splitlines()) if v
    )
    flags = set(fields.get("flags", "").split())
    isa = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), "base")
    return f"{fields.get('model name', platform.machine())}, {isa}"


def _document(args, results: dict, t0: float) -> dict:
    return {
        "tool": str(args.tool),
        "commit": _git_head(args.tool),
        "quick": args.quick,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.python_version()}",
        "cpu": cpu_fingerprint(),
        "wall_s": round(time.perf_counter() - t0, 1),
        "metric": "per-axis MAE on held-out rows, mm (evaluate --json: model.mae_mm)",
        "cases": results,
    }


def _write(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the quick subset (<= 4 min on 2 cores)")
    ap.add_argument("--tool", type=Path, default=ROOT, help="cablecal source tree to run")
    ap.add_argument("--out", type=Path, default=None, help="ledger JSON to write")
    ap.add_argument(
        "--only", default=None, help="run only cases whose name contains one of these (a,b,...)"
    )
    ap.add_argument("--work", type=Path, default=None, help="keep models here (default: temp)")
    ap.add_argument("--prepare", action="store_true", help="only make the cached data")
    ap.add_argument(
        "--resume", action="store_true", help="reuse the models a stopped run left in --work"
    )
    args = ap.parse_args(argv)
    out = args.out or (
        ROOT / "benchmarks" / ("out/ledger_quick.json" if args.quick else "ledger.json")
    )
    cases = [c for c in CASES if (c.quick or not args.quick)]
    if args.only:
        cases = [c for c in cases if any(part in c.name for part in args.only.split(","))]
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ledger-") as tmp:
        work = (args.work or Path(tmp)).resolve()
        work.mkdir(parents=True, exist_ok=True)
        runner = Runner(args.tool.resolve(), work, log, resume=args.resume)
        log(f"tool {args.tool} ({_git_head(args.tool)}), data {runner.data_dir.name}")
        if args.prepare:
            runner.prepare()
            return 0
        results = {}
        for c in cases:  # the JSON is rewritten after every case: a stopped run keeps its cases
            results[c.name] = run_case(c, runner, log)
            _write(out, _document(args, results, t0))
    for name, r in results.items():
        if r["status"] != "ok":
            log(f"{name:44s} {r['status']}: {r['why']}")
    doc = _document(args, results, t0)
    _write(out, doc)
    log(f"wrote {out} ({doc['wall_s']:.0f} s)")
    return 0 if all(r["status"] in ("ok", "n/a", "skipped") for r in results.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
