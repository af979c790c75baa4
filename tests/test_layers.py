"""The package's import graph: layers that only point down, no cycle of files or packages.

Every import counts: module level, inside functions, and under ``TYPE_CHECKING``. The layers
(docs/DESIGN.md, "Layers"), lowest first::

    errors, atomic, progress, ... (top-level modules)
    sim/, data/                      the robot and its measurements
    models/                          what an error model is (protocol, implementations, model dir)
    learn/, identify/                produce error models
    deploy/, report/                 consume them
    cli/                             the only one that speaks Typer and flags
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cablecal"


def _name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph(pkg: Path = PKG) -> dict[str, set[str]]:
    """Module -> the cablecal modules it imports (module names as files; ``from cablecal.x
    import y`` counts ``cablecal.x.y`` when that is a module)."""
    mods = {_name(p, pkg.parent): p for p in pkg.rglob("*.py") if "__pycache__" not in p.parts}
    edges: dict[str, set[str]] = defaultdict(set)
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:  # "cablecal.sim.robot.Robot" -> cablecal.sim.robot
                    t = t.rpartition(".")[0]
                if t and t != name and t.startswith("cablecal"):
                    edges[name].add(t)
    return {m: edges.get(m, set()) for m in mods}


def _package(mod: str) -> str:
    parts = mod.split(".")
    return ".".join(parts[:2])


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v) :] + [v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state and (found := visit(u)):
            return found
    return None


def test_no_file_imports_itself_in_a_circle():
    assert _cycle(_graph()) is None, " -> ".join(_cycle(_graph()) or [])


def test_no_package_cycle():
    pk: dict[str, set[str]] = defaultdict(set)
    for a, bs in _graph().items():
        for b in bs:
            # the package's own __init__ (version, lazy public names) is not a layer
            if _package(a) != _package(b) and _package(b) != "cablecal":
                pk[_package(a)].add(_package(b))
    assert _cycle(pk) is None, " -> ".join(_cycle(pk) or [])


def _imports_of(prefix: str) -> dict[str, set[str]]:
    return {m: deps for m, deps in _graph().items() if m == prefix or m.startswith(prefix + ".")}


def test_only_the_cli_imports_the_cli():
    bad = {
        m: sorted(d for d in deps if d.startswith("cablecal.cli"))
        for m, deps in _graph().items()
        if not m.startswith("cablecal.cli")
    }
    assert not {m: d for m, d in bad.items() if d}


def test_layers_point_down():
    above = {
        "cablecal.sim": ("learn", "identify", "deploy", "report", "models", "cli"),
        "cablecal.data": ("learn", "identify", "deploy", "report", "models", "cli"),
        "cablecal.models": ("learn", "identify", "deploy", "report", "cli"),
        "cablecal.learn": ("deploy", "report", "cli"),
        "cablecal.identify": ("deploy", "report", "cli"),
        "cablecal.deploy": ("report", "cli"),
    }
    bad = []
    for layer, higher in above.items():
        for m, deps in _imports_of(layer).items():
            bad += [
                f"{m} -> {d}" for d in deps if any(d.startswith(f"cablecal.{h}") for h in higher)
            ]
    assert not bad, bad


def test_learn_and_identify_do_not_import_each_other():
    bad = [
        f"{m} -> {d}"
        for a, b in (("learn", "identify"), ("identify", "learn"))
        for m, deps in _imports_of(f"cablecal.{a}").items()
        for d in deps
        if d.startswith(f"cablecal.{b}")
    ]
    assert not bad, bad


@pytest.mark.fast
def test_the_graph_sees_local_and_type_checking_imports(tmp_path):
    """The reader is not blind to the imports a circle hides behind."""
    pkg = tmp_path / "cablecal"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from cablecal.sub.b import B\n"
    )
    (pkg / "sub" / "b.py").write_text("def f():\n    from cablecal.sub import a\n")
    graph = _graph(pkg)
    assert graph["cablecal.sub.a"] == {"cablecal.sub.b"}
    assert "cablecal.sub.a" in graph["cablecal.sub.b"]
    assert _cycle(graph) is not None
    assert "cablecal.learn.plan" in _graph()["cablecal.learn.fit"]


def _command_calls() -> dict[str, list[str]]:
    """Each CLI command -> the cablecal names its body imports and calls (options values, the
    error base class and the CLI's own helpers aside)."""
    out: dict[str, list[str]] = {}
    for path in (PKG / "cli").glob("*.py"):
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, ast.FunctionDef) or not any(
                isinstance(d, ast.Call) and getattr(d.func, "attr", "") == "command"
                for d in fn.decorator_list
            ):
                continue
            imported = {
                a.asname or a.name
                for n in ast.walk(fn)
                if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("cablecal")
                for a in n.names
            }
            called = {
                n.func.id
                for n in ast.walk(fn)
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
            }
            used = sorted(c for c in imported & called if not c.endswith(("Options", "Error")))
            out[f"{path.name}:{fn.name}"] = used
    return out


@pytest.mark.fast
def test_every_command_calls_one_public_workflow_function():
    import cablecal

    calls = _command_calls()
    assert len(calls) >= 10, calls  # simulate, import, fit, curve, identify, evaluate, ...
    bad = {k: v for k, v in calls.items() if len(v) != 1 or v[0] not in cablecal.__all__}
    assert not bad, bad


@pytest.mark.fast
def test_the_option_lists_name_what_the_code_has():
    from cablecal.learn.options import ACTIVATION_NAMES, TRANSFERS, WARM_STRATEGIES
    from cablecal.learn.strategies import AUTO_ORDER, STRATEGY_TABLE
    from cablecal.models.mlp import ACTIVATIONS

    assert set(ACTIVATION_NAMES) == set(ACTIVATIONS)
    assert set(TRANSFERS) == {"auto", *WARM_STRATEGIES}
    assert set(AUTO_ORDER) == {*WARM_STRATEGIES, "scratch"} and set(AUTO_ORDER) <= set(
        STRATEGY_TABLE
    )
    assert all(STRATEGY_TABLE[s].warm for s in WARM_STRATEGIES)


KERNELS = {
    "_objective",
    "chunk_one",
    "chunk_all",
    "station_residual",
    "station_residual_and_jacobian",
}
"""Jitted kernels whose arrays are positional because ``jax.vmap``'s ``in_axes`` and
``jax.jacfwd``'s ``argnums`` name them by position (cablecal/learn/trainloop.py,
cablecal/identify/stations.py)."""


@pytest.mark.fast
def test_no_function_takes_more_than_eight_positional_arguments():
    """Options go by name (keyword-only) or in a value (``FitOptions``, ``Problem``); the CLI's
    commands are Typer's (one parameter per flag) and not counted."""
    bad = []
    for path in PKG.rglob("*.py"):
        if "cli" in path.relative_to(PKG).parts:
            continue
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef) and fn.name not in KERNELS:
                a = fn.args
                names = [x.arg for x in (*a.posonlyargs, *a.args) if x.arg not in ("self", "cls")]
                if len(names) > 8:
                    bad.append(f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name} ({len(names)})")
    assert not bad, bad


@pytest.mark.fast
def test_one_physics_error_map_and_no_label_parsing():
    """The physics' error map is the prior's (models/prior.py): nothing else inverts the
    physics; and nothing parses a candidate's label back (a candidate is a value)."""
    users = sorted(
        m
        for m, deps in _graph().items()
        if "cablecal.models.physics" in deps
        and "commands_for" in (PKG.parent / (m.replace(".", "/") + ".py")).read_text()
    )
    assert users == ["cablecal.models.prior"], users
    for path in (PKG / "learn").glob("*.py"):
        src = path.read_text()
        assert 'split("+")' not in src and "startswith(PHYSICS_ONLY" not in src, path
