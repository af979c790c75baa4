"""The suite's compile profile (tests/compile_profile.py, benchmarks/test_profile.py)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

from tests.conftest import ROOT


def test_profile_records_each_tests_compilations(tmp_path):
    """A profiled pytest run writes one line per test with the programs JAX compiled in it;
    the summary sums them by file, test and compiled function."""
    (tmp_path / "test_jits.py").write_text(
        "import jax\n\ndef test_two_programs():\n"
        "    jax.jit(lambda x: x + 1.0)(1.0)\n    jax.jit(lambda x: x * 3.0)(1.0)\n"
    )
    env = {**os.environ, "CABLECAL_TEST_PROFILE": str(tmp_path / "prof"), "PYTHONPATH": str(ROOT)}
    env.pop("PYTEST_XDIST_WORKER", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
    cmd += ["-p", "tests.compile_profile", "--rootdir", str(tmp_path), str(tmp_path)]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    spec = importlib.util.spec_from_file_location("tp", ROOT / "benchmarks" / "test_profile.py")
    tp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tp)
    rows = tp.load(tmp_path / "prof")
    assert [r["test"] for r in rows] == ["test_jits.py::test_two_programs"]
    assert rows[0]["wall_s"] > 0 and rows[0]["cpu_s"] > 0 and rows[0]["backend_s"] > 0
    assert [name for name, _ in rows[0]["programs"]] == ["jit(<lambda>)"] * 2
    s = tp.summary(rows, top=5)
    assert s["files"][0]["file"] == "test_jits.py" and s["files"][0]["tests"] == 1
    assert s["programs"][0] == {
        "name": "jit(<lambda>)",
        "compile_s": s["programs"][0]["compile_s"],
        "compiles": 2,
        "tests": 1,
    }
