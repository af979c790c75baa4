"""The CLI shell: help for every command, version, exit codes, one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cablecal import __version__
from cablecal.cli import app

COMMANDS = ["simulate", "fit", "evaluate", "export", "verify", "curve", "import"]


@pytest.mark.fast
def test_version(runner):
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0
    assert __version__ in res.stdout


@pytest.mark.fast
def test_no_args_shows_help(runner):
    res = runner.invoke(app, [])
    assert "simulate" in res.output and "fit" in res.output


@pytest.mark.fast
@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_command_has_help_with_an_example(runner, cmd):
    res = runner.invoke(app, [cmd, "--help"])
    assert res.exit_code == 0, res.output
    assert "Example" in res.stdout
    assert f"cablecal {cmd}" in res.stdout


@pytest.mark.fast
def test_unknown_command_is_usage_error(runner):
    res = runner.invoke(app, ["frobnicate"])
    assert res.exit_code == 2


@pytest.mark.fast
def test_unknown_option_is_usage_error(runner):
    res = runner.invoke(app, ["evaluate", "--no-such-flag"])
    assert res.exit_code == 2


@pytest.mark.parametrize(
    "args, needle",
    [
        (["evaluate", "no_model_dir", "no.csv"], "no_model_dir"),
        (["export", "no_model_dir", "--out", "t.csv"], "no_model_dir"),
        (["verify", "no_table.csv"], "no_table.csv"),
        (["fit", "no_data.csv", "--out", "m"], "no_data.csv"),
    ],
)
def test_missing_inputs_give_one_line_exit_1(runner, tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, args)
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error:") and needle in lines[0]
    assert "Traceback" not in res.output
    assert list(tmp_path.iterdir()) == []


def test_console_script_exit_code_and_stderr(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "cablecal.cli", "evaluate", str(tmp_path / "nope"), "x.csv"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "nope" in proc.stderr


@pytest.mark.fast
def test_warnings_and_errors_print_brackets_verbatim(capsys):
    """A config section named in a message (``[errors]``) is printed, not read as markup."""
    from cablecal.cli._app import _fail, warn

    warn("config: its [errors] are ignored")
    _fail("[sim] max_steps: must be > 0")
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "warning: config: its [errors] are ignored",
        "error: [sim] max_steps: must be > 0",
    ]
