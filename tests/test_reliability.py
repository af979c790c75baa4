"""Bad input, faults and reproducibility, end to end through the CLI (a tool that never
lies or leaves a mess).

Every bad-input case must exit non-zero with exactly one line on stderr that names the input,
print no traceback, and create or change no output file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset

from .conftest import ROOT

HEADER = "target_x,target_y,target_z,measured_x,measured_y,measured_z"


def synthetic(n: int, seed: int = 0, sag: float = 0.02) -> Dataset:
    """A smooth, non-linear error field like a sagging cable robot's (m)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform([-3.5, -1.5, 0.0], [3.5, 1.5, 1.2], (n, 3))
    e = np.stack(
        [0.004 * np.sin(t[:, 0]), 0.003 * t[:, 1] * t[:, 2], sag * (1 + 0.1 * t[:, 0] ** 2) / 2],
        axis=1,
    )
    return Dataset(target_m=t, measured_m=t - e)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rel")
    write_dataset(root / "train.csv", synthetic(120), make_meta(payload_kg=17.0))
    write_dataset(root / "test.csv", synthetic(60, seed=1), make_meta(payload_kg=17.0))
    return root


SMALL_FIT = ["--hidden", "16,16", "--epochs", "100", "--l2", "0.01", "--ensemble", "2"]
"""A small, short fit: the tests below only need a valid model directory to refuse with, and
the reproducibility check fits the same way (the fixture's compiled programs)."""


@pytest.fixture(scope="module")
def model_dir(work) -> Path:
    from typer.testing import CliRunner

    args = ["fit", str(work / "train.csv"), "--out", str(work / "m"), *SMALL_FIT]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return work / "m"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _check_refused(runner, args, folder, needle, code=None):
    before = _snapshot(folder)
    res = runner.invoke(app, args)
    assert res.exit_code != 0, res.output
    if code is not None:
        assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    if res.exit_code == 1:
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, res.stderr
        assert lines[0].startswith("error:")
        assert needle in lines[0], lines[0]
    else:  # usage error (2): Click's message names the option
        assert needle in res.stderr
    assert _snapshot(folder) == before, "an output file was created or changed"


def _write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


BAD_CSVS = {
    "empty.csv": ("", "empty file"),
    "header_only.csv": (HEADER + "\n", "header only"),
    "missing_col.csv": (
        "target_x,target_y,target_z,measured_x,measured_y\n1,2,3,1,2\n",
        "missing required column 'measured_z'",
    ),
    "misspelled.csv": (
        HEADER.replace("measured_y", "measurd_y") + "\n1,2,0.5,1,2,0.5\n",
        "did you mean 'measurd_y'",
    ),
    "nan.csv": (HEADER + "\n1,1,0.5,1,1,0.5\n1,1,nan,1,1,0.5\n", ":3: column 'target_z'"),
    "inf.csv": (HEADER + "\n1,1,0.5,1,1,-inf\n", ":2: column 'measured_z'"),
    "text.csv": (HEADER + "\n1,1,0.5,1,x1,0.5\n", "not a number: 'x1'"),
    "mm.csv": (HEADER + "\n1500,200,300,1490,210,290\n", "too large for metres"),
}


@pytest.mark.parametrize("name", sorted(BAD_CSVS))
def test_fit_refuses_bad_csv(runner, tmp_path, name):
    text, needle = BAD_CSVS[name]
    src = _write(tmp_path, name, text)
    _check_refused(runner, ["fit", str(src), "--out", str(tmp_path / "m")], tmp_path, needle)


@pytest.mark.parametrize("name", ["nan.csv", "text.csv", "mm.csv"])
def test_evaluate_refuses_bad_csv(runner, tmp_path, model_dir, name):
    text, needle = BAD_CSVS[name]
    src = _write(tmp_path, name, text)
    _check_refused(runner, ["evaluate", str(model_dir), str(src)], tmp_path, needle)


@pytest.mark.fast
def test_missing_file_and_directory(runner, tmp_path):
    _check_refused(
        runner,
        ["fit", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "m")],
        tmp_path,
        "nope.csv: file not found",
    )
    (tmp_path / "adir").mkdir()
    _check_refused(
        runner,
        ["fit", str(tmp_path / "adir"), "--out", str(tmp_path / "m")],
        tmp_path,
        "is a directory",
    )


@pytest.mark.fast
def test_metres_given_as_mm_on_import(runner, tmp_path):
    src = _write(
        tmp_path,
        "m.csv",
        HEADER + "\n1,1,0.5,1.01,1,0.49\n2,1,0.5,2.01,1,0.49\n"
        "1,0,0.5,1.01,0,0.49\n0,1,1,0.01,1,0.99\n",
    )
    _check_refused(
        runner,
        ["import", str(src), "--units", "mm", "--out", str(tmp_path / "o.csv")],
        tmp_path,
        "m.csv",
    )


def _copy_model(model_dir: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(model_dir, dest)
    return dest


def test_model_dir_missing_or_corrupt_weights(runner, tmp_path, work, model_dir):
    m = _copy_model(model_dir, tmp_path / "m_missing")
    weights = next(p for p in m.iterdir() if p.name.startswith("weights"))
    weights.unlink()
    _check_refused(runner, ["evaluate", str(m), str(work / "test.csv")], tmp_path, "m_missing")
    m2 = _copy_model(model_dir, tmp_path / "m_corrupt")
    w2 = m2 / weights.name
    w2.write_bytes(w2.read_bytes()[: len(w2.read_bytes()) // 2] + b"garbage")
    _check_refused(runner, ["evaluate", str(m2), str(work / "test.csv")], tmp_path, "m_corrupt")
    _check_refused(
        runner, ["export", str(m2), "--out", str(tmp_path / "t.csv")], tmp_path, "m_corrupt"
    )
    m3 = _copy_model(model_dir, tmp_path / "m_json")
    (m3 / "model.json").write_text("{not json")
    _check_refused(runner, ["evaluate", str(m3), str(work / "test.csv")], tmp_path, "m_json")


def test_init_from_other_architecture_units_or_robot(runner, tmp_path, work, model_dir):
    out = str(tmp_path / "new")
    _check_refused(
        runner,
        ["fit", str(work / "train.csv"), "--out", out, "--init", str(model_dir), "--hidden", "16"],
        tmp_path,
        "hidden",
    )
    m = _copy_model(model_dir, tmp_path / "m_mm")
    meta = json.loads((m / "model.json").read_text())
    meta["units"] = "mm"
    (m / "model.json").write_text(json.dumps(meta))
    _check_refused(
        runner, ["fit", str(work / "train.csv"), "--out", out, "--init", str(m)], tmp_path, "units"
    )
    m = _copy_model(model_dir, tmp_path / "m_robot")
    meta = json.loads((m / "model.json").read_text())
    meta["robot_config_hash"] = "0" * 64
    (m / "model.json").write_text(json.dumps(meta))
    data = tmp_path / "robot_data.csv"
    write_dataset(data, synthetic(40, seed=5), make_meta(robot_config_hash="1" * 64))
    _check_refused(runner, ["fit", str(data), "--out", out, "--init", str(m)], tmp_path, "robot")


@pytest.mark.parametrize("samples, needle", [("0", "--samples"), ("100000", "--samples")])
def test_samples_out_of_range(runner, tmp_path, work, samples, needle):
    _check_refused(
        runner,
        ["fit", str(work / "train.csv"), "--out", str(tmp_path / "m"), "--samples", samples],
        tmp_path,
        needle,
    )


def test_unknown_transfer_is_usage_error(runner, tmp_path, work, model_dir):
    _check_refused(
        runner,
        [
            "fit",
            str(work / "train.csv"),
            "--out",
            str(tmp_path / "m"),
            "--init",
            str(model_dir),
            "--transfer",
            "magic",
        ],
        tmp_path,
        "--transfer",
        code=2,
    )


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--grid", "0,13,7"], "--grid"),
        (["--grid", "1,13,7"], "--grid"),
        (["--lo", "1,0,0", "--hi", "0,1,1"], "--lo"),
        (["--lo", "1,0"], "--lo"),
        (["--tolerance", "-1"], "--tolerance"),
    ],
)
def test_export_bad_grid(runner, tmp_path, model_dir, extra, needle):
    out = tmp_path / "table.csv"
    out.write_text("sentinel\n")
    _check_refused(runner, ["export", str(model_dir), "--out", str(out), *extra], tmp_path, needle)
    assert out.read_text() == "sentinel\n"


def _config(tmp_path: Path, mutate) -> Path:
    cfg = tomllib.loads((ROOT / "configs" / "default.toml").read_text())
    mutate(cfg)
    lines = []
    for section, table in cfg.items():
        if not isinstance(table, dict):
            lines.insert(0, f"{section} = {json.dumps(table)}")
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    p = tmp_path / "robot.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.fast
@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda c: c["cable"].pop("ea_n"), "missing key 'cable.ea_n'"),
        (lambda c: c["cable"].update(ea_n="x"), "'cable.ea_n'"),
        (lambda c: c["cable"].update(ea_n=-6e4), "'cable.ea_n' must be > 0"),
        (lambda c: c["payload"].update(masses_kg=[-5.0]), "'payload.masses_kg'"),
        (lambda c: c["workspace"].update(hi_m=[5.0, 1.5, 1.2]), "does not enclose"),
        (lambda c: c["workspace"].update(lo_m=[0.0, 0.0, 1.2]), "empty"),
    ],
)
def test_simulate_refuses_bad_config(runner, tmp_path, mutate, needle):
    cfg = _config(tmp_path, mutate)
    out = tmp_path / "sim"
    _check_refused(
        runner,
        ["simulate", "--config", str(cfg), "--samples", "10", "--out", str(out)],
        tmp_path,
        needle,
    )


@pytest.mark.fast
def test_simulate_refuses_negative_payload(runner, tmp_path):
    _check_refused(
        runner,
        ["simulate", "--payload", "-5", "--samples", "10", "--out", str(tmp_path / "sim")],
        tmp_path,
        "payload",
    )


def test_repeated_targets_and_outside_workspace_are_not_errors(runner, tmp_path, model_dir):
    ds = synthetic(30, seed=3)
    t = np.concatenate([ds.target_m, ds.target_m[:5], [[4.5, 0.0, 0.5]]])
    m = np.concatenate([ds.measured_m, ds.measured_m[:5] + 1e-5, [[4.49, 0.0, 0.49]]])
    p = tmp_path / "rep.csv"
    write_dataset(p, Dataset(t, m), make_meta())
    res = runner.invoke(app, ["evaluate", str(model_dir), str(p), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["n"] == 36 and out["extrapolated"] >= 1


def test_fit_is_reproducible(runner, tmp_path, work):
    outs = []
    for name in ("a", "b"):
        res = runner.invoke(
            app,
            ["fit", str(work / "train.csv"), "--out", str(tmp_path / name), *SMALL_FIT]
            + ["--seed", "3", "--json"],
        )
        assert res.exit_code == 0, res.output
        outs.append(json.loads(res.stdout))
    a, b = (tmp_path / "a", tmp_path / "b")
    wa = sorted(p for p in a.iterdir() if p.name.startswith("weights"))
    wb = sorted(p for p in b.iterdir() if p.name.startswith("weights"))
    assert [p.read_bytes() for p in wa] == [p.read_bytes() for p in wb]
    ja, jb = (json.loads((d / "model.json").read_text()) for d in (a, b))
    assert ja.get("metrics") == jb.get("metrics")


def _wait_for(pred, timeout):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.2)
    return False


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interrupted_fit_leaves_nothing(tmp_path, work, sig, code):
    """A real subprocess killed mid-fit leaves no model dir and no temporary files."""
    big = tmp_path / "big.csv"
    write_dataset(big, synthetic(3000, seed=9), make_meta())
    out = tmp_path / "m"
    env = dict(os.environ, CABLECAL_PROGRESS="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cablecal.cli",
            "fit",
            str(big),
            "--out",
            str(out),
            "--ensemble",
            "4",
            "--epochs",
            "20000",
            "--optimizer",
            "adam",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=tmp_path,
    )
    time.sleep(6.0)  # imports, data, compile: the fit is running now
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err.decode()
    assert not out.exists()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == [], leftovers
    assert b"Traceback" not in err
