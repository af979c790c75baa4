"""The library never spells a CLI flag; every argument it names in an error has a flag.

The rule, checked here on ``cablecal/**/*.py`` outside ``cablecal/cli/``:

* No string literal (f-string parts included) matches ``--[a-z]``. Docstrings are exempt, and
  only they: the string that is the first statement of a module, class or function may say how
  the CLI spells a thing (``cablecal fit DATA --physics ROBOT.toml``), as usage documentation.
  Every other string is checked, messages, warnings and attribute docstrings (a string after
  an assignment) included.
* An argument at fault is named in ``param=`` by its library name (``tolerance_mm``), as a
  literal, or by forwarding the enclosing function's own ``param`` argument; the CLI spells it
  (``cablecal/cli/flags.py``): every such name must be a flag or argument of some command, and
  every entry of the table one of its command's.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import typer

from cablecal.cli import app
from cablecal.cli._app import error_line
from cablecal.cli.flags import FLAGS, spelling, spellings
from cablecal.errors import ConfigError, InputError

PKG = Path(__file__).resolve().parents[1] / "cablecal"
FLAG = re.compile(r"--[a-z]")


def _library() -> list[tuple[str, ast.Module]]:
    files = sorted(p for p in PKG.rglob("*.py") if "cli" not in p.relative_to(PKG).parts[:1])
    return [(p.relative_to(PKG.parent).as_posix(), ast.parse(p.read_text())) for p in files]


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring nodes of the module and of every class and function in it."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            first = node.body[0] if node.body else None
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                if isinstance(first.value.value, str):
                    out.add(id(first.value))
    return out


def _param_keywords(tree: ast.Module):
    """(keyword value, names of the enclosing function's arguments) of every ``param=``."""
    found = []

    def visit(node: ast.AST, args: set[str]) -> None:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            a = node.args
            args = {x.arg for x in a.posonlyargs + a.args + a.kwonlyargs}
        if isinstance(node, ast.Call):
            found.extend((kw.value, args) for kw in node.keywords if kw.arg == "param")
        for child in ast.iter_child_nodes(node):
            visit(child, args)

    visit(tree, set())
    return found


def _library_params() -> dict[str, list[str]]:
    """Every literal ``param=`` name of the library, with where it is raised."""
    names: dict[str, list[str]] = {}
    for path, tree in _library():
        for value, _ in _param_keywords(tree):
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                names.setdefault(value.value, []).append(f"{path}:{value.lineno}")
    return names


def _commands() -> list:
    group = typer.main.get_command(app)
    return [group, *group.commands.values()]


def test_library_spells_no_flag():
    hits = []
    for path, tree in _library():
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                if id(node) not in docs and FLAG.search(node.value):
                    hits.append(f"{path}:{node.lineno}: {node.value.strip()[:70]!r}")
    assert not hits, "the library spells CLI flags:\n" + "\n".join(hits)


def test_param_is_a_literal_or_a_forwarded_param():
    bad = []
    for path, tree in _library():
        for value, args in _param_keywords(tree):
            literal = isinstance(value, ast.Constant) and isinstance(value.value, str)
            forwarded = isinstance(value, ast.Name) and value.id == "param" and "param" in args
            if not (literal or forwarded):
                bad.append(f"{path}:{value.lineno}: param={ast.unparse(value)}")
    assert not bad, bad


def test_every_library_param_is_a_flag_of_the_cli():
    names = _library_params()
    assert {"tolerance_mm", "payload_kg", "payloads_kg", "samples", "priors", "data"} <= set(names)
    commands = _commands()
    missing = {
        name: where
        for name, where in names.items()
        if not any(spelling(name, c) is not None for c in commands)
    }
    assert not missing, f"no command spells these library arguments: {missing}"


def test_every_table_entry_is_an_option_or_argument_of_its_command():
    group = typer.main.get_command(app)
    known = _library_params()
    for cmd, table in FLAGS.items():
        assert cmd in group.commands, cmd
        have = spellings(group.commands[cmd])
        for name, flag in table.items():
            assert flag in have, f"{cmd}: {name} -> {flag}, not one of {sorted(have)}"
            assert name in known, f"{cmd}: {name} is raised nowhere in the library"
            assert flag != "--" + name.replace("_", "-"), f"{cmd}: {name} needs no entry"


@pytest.mark.fast
@pytest.mark.parametrize(
    "cmd, param, line",
    [
        ("export", "tolerance_mm", "--tolerance: bad"),  # the table
        ("export", "payload_kg", "--payload: bad"),
        ("export", "payloads_kg", "--payloads: bad"),
        ("simulate", "payloads_kg", "--payload: bad"),
        ("import", "payload_kg", "--payload-kg: bad"),  # the names agree
        ("curve", "test_fraction", "--test-fraction: bad"),
        ("fit", "payload_aware", "--payload-aware: bad"),
        ("identify", "priors", "--prior: bad"),
        ("identify", "data", "DATA: bad"),  # an argument
        ("fit", "payload_kg", "bad"),  # fit has no such option: the message alone
        ("identify", "no_such_argument", "bad"),
    ],
)
def test_error_line_spells_the_flag_of_the_command(cmd, param, line):
    command = typer.main.get_command(app).commands[cmd]
    assert error_line(InputError("bad", param=param), command) == line


@pytest.mark.fast
def test_error_line_of_the_app_options_and_without_param():
    assert error_line(InputError("bad", param="threads")) == "--threads: bad"
    assert error_line(ConfigError("bad")) == "bad"


@pytest.mark.fast
@pytest.mark.parametrize(
    "args, line",
    [  # each refused before any data is read or anything computed
        (
            ["export", "{tmp}/m", "--out", "{tmp}/t.csv", "--tolerance", "0"],
            "--tolerance: must be > 0 mm, got 0.0",
        ),
        (
            ["simulate", "--payload", "0", "--out", "{tmp}/sim"],
            "--payload: must be > 0 kg, got 0",
        ),
        (
            ["identify", "d.csv", "--out", "{tmp}/r.toml", "--folds", "1"],
            "--folds: must be 0 (no cross-validation) or >= 2, got 1",
        ),
        (
            ["identify", "d.csv", "--out", "{tmp}/r.txt"],
            "--out: {tmp}/r.txt must end in .toml (the sidecar is r.txt.json)",
        ),
    ],
)
def test_cli_prefixes_the_flag_of_a_library_argument(runner, tmp_path, args, line):
    """The library names ``tolerance_mm``, ``payloads_kg``, ``folds``, ``out``; the command's
    own flag leads the one stderr line, exit 1, nothing written."""
    res = runner.invoke(app, [a.format(tmp=tmp_path) for a in args])
    assert res.exit_code == 1, res.output
    assert res.stderr.splitlines() == ["error: " + line.format(tmp=tmp_path)]
    assert list(tmp_path.iterdir()) == []
