"""The accuracy ledger's bookkeeping (benchmarks/ledger.py, ledger_check.py): noise bands and the
verdicts that make a regression fail."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import ledger  # noqa: E402
import ledger_check  # noqa: E402
from ledger_cases import CASES  # noqa: E402


def _doc(**cases) -> dict:
    return {"cases": {k: dict(v, status=v.get("status", "ok")) for k, v in cases.items()}}


@pytest.mark.fast
def test_band_is_the_standard_error_with_a_one_percent_floor():
    s = ledger.summarise([1.0, 1.2, 1.4])
    assert s["mean_mm"] == pytest.approx(1.2)
    assert s["band_mm"] == pytest.approx(0.2 / 3**0.5)  # sd 0.2 over 3 seeds
    assert ledger.summarise([2.0, 2.0])["band_mm"] == pytest.approx(0.02)  # 1 % of the mean
    assert ledger.summarise([5.0])["band_mm"] == pytest.approx(0.05)


@pytest.mark.fast
def test_a_case_worse_than_its_band_fails_and_one_within_passes():
    base = _doc(a={"mean_mm": 1.0, "band_mm": 0.05}, b={"mean_mm": 2.0, "band_mm": 0.1})
    rows, ok = ledger_check.compare(
        _doc(a={"mean_mm": 1.04, "band_mm": 0.05}, b={"mean_mm": 1.7, "band_mm": 0.1}), base
    )
    assert ok and [r["verdict"] for r in rows] == ["same", "better"]
    rows, ok = ledger_check.compare(_doc(a={"mean_mm": 1.06, "band_mm": 0.01}), base)
    assert not ok and rows[0]["verdict"] == "WORSE"


@pytest.mark.fast
def test_an_error_fails_and_a_case_new_to_the_baseline_does_not():
    base = _doc(a={"mean_mm": 1.0, "band_mm": 0.05})
    run = _doc(a={"status": "error", "why": "fit exited 1"}, c={"mean_mm": 9.0, "band_mm": 1.0})
    rows, ok = ledger_check.compare(run, base)
    assert not ok
    assert {r["case"]: r["verdict"] for r in rows} == {"a": "error", "c": "new"}


@pytest.mark.fast
def test_check_exits_nonzero_on_a_regression(tmp_path, capsys):
    base, run = tmp_path / "base.json", tmp_path / "run.json"
    base.write_text(json.dumps(_doc(a={"mean_mm": 1.0, "band_mm": 0.05})))
    run.write_text(json.dumps(_doc(a={"mean_mm": 1.2, "band_mm": 0.05})))
    assert ledger_check.main(["--run", str(run), "--baseline", str(base)]) == 1
    assert "FAIL" in capsys.readouterr().out
    run.write_text(json.dumps(_doc(a={"mean_mm": 0.99, "band_mm": 0.05})))
    assert ledger_check.main(["--run", str(run), "--baseline", str(base)]) == 0


@pytest.mark.fast
def test_committed_baseline_covers_every_case():
    doc = json.loads((BENCH / "ledger_baseline.json").read_text())
    names = [c.name for c in CASES]
    assert len(set(names)) == len(names)
    assert set(doc["cases"]) == set(names)
    assert any(c.quick for c in CASES) and all(len(c.seeds) >= 2 for c in CASES)


@pytest.mark.fast
def test_another_cpu_is_named_and_ref_runs_the_baseline_here(tmp_path, capsys, monkeypatch):
    """A run on a CPU other than the baseline's says so; ``--ref DIR`` runs that tree on this
    machine and compares against it (the committed baseline is not read)."""
    base, run = tmp_path / "base.json", tmp_path / "run.json"
    base.write_text(json.dumps(dict(_doc(a={"mean_mm": 1.0, "band_mm": 0.05}), cpu="X, avx512f")))
    run.write_text(json.dumps(dict(_doc(a={"mean_mm": 1.2, "band_mm": 0.05}), cpu="Y, avx2")))
    assert ledger_check.main(["--run", str(run), "--baseline", str(base)]) == 1
    assert "baseline CPU X, avx512f, this run's Y, avx2" in capsys.readouterr().out
    calls = []

    def fake_ledger(argv):  # the reference tree, run here: same CPU, same figure
        out = Path(argv[argv.index("--out") + 1])
        calls.append(argv)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(dict(_doc(a={"mean_mm": 1.2, "band_mm": 0.05}), cpu="Y, avx2")))
        return 0

    monkeypatch.setattr(ledger, "main", fake_ledger)
    assert ledger_check.main(["--run", str(run), "--ref", str(tmp_path / "parent")]) == 0
    out = capsys.readouterr().out
    assert "note:" not in out and "PASS" in out
    assert calls == [["--out", calls[0][1], "--tool", str(tmp_path / "parent")]]
    assert calls[0][1] == str(tmp_path / "run_ref.json")  # beside the run, not in the repo
    assert ledger.cpu_fingerprint()  # this machine's, as every run records it


@pytest.mark.fast
def test_a_cpu_baseline_replaces_the_default_for_its_cases(tmp_path, capsys, monkeypatch):
    """A CPU's own baseline (recorded with ``--record-cpu``) is what runs on that CPU are
    compared with; cases it lacks still come from the default baseline, and the note names
    only those. ``--record-cpu`` with ``--ref`` records the reference tree's run."""
    base, run, cpus = tmp_path / "base.json", tmp_path / "run.json", tmp_path / "cpus"
    cases = {"a": {"mean_mm": 1.0, "band_mm": 0.05}, "b": {"mean_mm": 2.0, "band_mm": 0.1}}
    base.write_text(json.dumps(dict(_doc(**cases), cpu="X, avx512f")))
    monkeypatch.setattr(ledger_check, "BASELINE", base)
    here = {"a": {"mean_mm": 1.2, "band_mm": 0.05}, "b": {"mean_mm": 2.0, "band_mm": 0.1}}
    run.write_text(json.dumps(dict(_doc(**here), cpu="Y, avx2")))
    args = ["--run", str(run), "--cpu-baselines", str(cpus)]
    assert ledger_check.main(args) == 1  # a: 1.2 against X's 1.0
    assert "this run's Y, avx2 (2 of the run's cases)" in capsys.readouterr().out
    assert ledger_check.main([*args, "--record-cpu"]) == 0
    assert json.loads((cpus / "y-avx2.json").read_text())["cases"]["a"]["mean_mm"] == 1.2
    capsys.readouterr()
    later = {"a": {"mean_mm": 1.24, "band_mm": 0.05}, "c": {"mean_mm": 3.0, "band_mm": 0.1}}
    base.write_text(json.dumps(dict(_doc(**cases, c={"mean_mm": 3.0, "band_mm": 0.1}), cpu="X")))
    run.write_text(json.dumps(dict(_doc(**later), cpu="Y, avx2")))
    assert ledger_check.main(args) == 0  # a within Y's band; c from the default baseline
    out = capsys.readouterr().out
    assert "baseline of this CPU (Y, avx2) for 2 cases" in out and "(1 of the run's cases)" in out
    assert ledger_check.cpu_slug("AMD EPYC 7B13, avx2") == "amd-epyc-7b13-avx2"

    def parent_here(argv):  # the reference tree's run on this CPU: a at 1.1
        out = Path(argv[argv.index("--out") + 1])
        out.write_text(json.dumps(dict(_doc(a={"mean_mm": 1.1, "band_mm": 0.05}), cpu="Y, avx2")))
        return 0

    monkeypatch.setattr(ledger, "main", parent_here)
    ref = [*args, "--ref", str(tmp_path / "parent"), "--record-cpu"]
    assert ledger_check.main(ref) == 1  # the run's a (1.24) against the parent's 1.1
    mine = json.loads((cpus / "y-avx2.json").read_text())["cases"]
    assert mine["a"]["mean_mm"] == 1.1 and mine["b"]["mean_mm"] == 2.0  # merged, not replaced
