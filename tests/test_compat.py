"""The jax / flax start-up check: supported pairs pass, others get one line with the fix."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cablecal import compat
from cablecal.cli import app
from cablecal.errors import CablecalError


@pytest.mark.fast
@pytest.mark.parametrize(
    "jax, flax",
    [("0.10.2", "0.12.8"), ("0.11.1", "0.12.9"), ("0.11.2", "0.12.10"), ("0.11.2", "0.12.12")],
)
def test_supported_pairs_pass(jax, flax):
    assert compat.version_problem(jax, flax) is None


@pytest.mark.fast
@pytest.mark.parametrize(
    "jax, flax, fix",
    [
        # the reported case: a CUDA jax 0.11 beside the last flax for jax 0.10
        ("0.11.2", "0.12.8", "pip install 'flax>=0.12.9,<=0.12.12'"),
        ("0.10.2", "0.12.12", "pip install 'flax==0.12.8'"),
        ("0.10.2", "0.13.0", "pip install 'flax==0.12.8'"),
        ("0.11.0", "0.12.8", "pip install 'jax>=0.10.2,<0.12,!=0.11.0'"),
        ("0.12.1", "0.12.12", "CABLECAL_ALLOW_UNTESTED=1"),
        ("0.10.1", "0.12.8", "pip install 'jax>=0.10.2"),
    ],
)
def test_untested_pairs_get_one_line_with_the_fix(jax, flax, fix):
    msg = compat.version_problem(jax, flax)
    assert msg is not None and "\n" not in msg
    assert f"jax {jax} with flax {flax}" in msg
    assert "jax 0.10.2 + flax 0.12.8" in msg and "jax 0.11.1-0.11.2 + flax 0.12.9-0.12.12" in msg
    assert fix in msg


@pytest.mark.fast
def test_missing_package_and_version_suffixes():
    assert "flax not installed" in compat.version_problem("0.10.2", None)
    assert compat.version_problem("0.11.2.dev20260101", "0.12.12") is None
    assert compat.version_problem("0.11.2+cuda13", "0.12.12rc1") is None


@pytest.mark.fast
def test_installed_pair_is_supported():
    """The suite only counts as run with these versions if the check accepts them."""
    found = compat.installed_versions()
    assert compat.version_problem(**found) is None, found


@pytest.mark.fast
def test_check_refuses_and_env_allows(monkeypatch):
    monkeypatch.setattr(compat, "installed_versions", lambda: {"jax": "0.11.2", "flax": "0.12.8"})
    monkeypatch.delenv(compat.ALLOW_ENV, raising=False)
    with pytest.raises(CablecalError, match="jax 0.11.2 with flax 0.12.8"):
        compat.check_versions()
    monkeypatch.setenv(compat.ALLOW_ENV, "1")
    compat.check_versions()


@pytest.mark.fast
def test_cli_refuses_before_the_command(runner, tmp_path, monkeypatch):
    monkeypatch.setattr(compat, "installed_versions", lambda: {"jax": "0.11.2", "flax": "0.12.8"})
    monkeypatch.delenv(compat.ALLOW_ENV, raising=False)
    res = runner.invoke(app, ["fit", str(tmp_path / "no.csv"), "--out", str(tmp_path / "m")])
    assert res.exit_code == 1
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: jax 0.11.2 with flax 0.12.8")
    assert "Traceback" not in res.output and list(tmp_path.iterdir()) == []


def test_console_script_refuses_a_mismatched_install(tmp_path):
    """A real process that sees jax 0.11.2 metadata beside flax 0.12.8: one stderr line."""
    fake = tmp_path / "site"
    for name, version in (("jax", "0.11.2"), ("flax", "0.12.8")):
        info = fake / f"{name}-{version}.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    env = dict(os.environ)
    env.pop(compat.ALLOW_ENV, None)
    env["PYTHONPATH"] = os.pathsep.join([str(fake), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run(
        [sys.executable, "-m", "cablecal.cli", "fit", "no.csv", "--out", "m"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("error: jax 0.11.2 with flax 0.12.8 is not a tested pair")
    assert "pip install 'flax>=0.12.9,<=0.12.12'" in proc.stderr


@pytest.mark.fast
def test_pyproject_pins_match_the_supported_pairs():
    import tomllib
    from pathlib import Path

    meta = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    deps = {d.split(">")[0].split("=")[0].split("<")[0]: d for d in meta["project"]["dependencies"]}
    assert deps["jax"] == compat.JAX_PIN
    lo, hi = compat.SUPPORTED[0].flax[0], compat.SUPPORTED[-1].flax[1]
    assert deps["flax"] == f"flax>={lo},<={hi}"
    extras = meta["project"]["optional-dependencies"]
    for cuda in ("cuda12", "cuda13"):
        assert extras[cuda] == [compat.JAX_PIN.replace("jax", f"jax[{cuda}]", 1)]
