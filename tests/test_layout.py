"""The package keeps the shape docs/DESIGN.md describes: module map, sizes, public names."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cablecal"
MAX_MODULE_LINES = 400
MAX_BODY_LINES = 80


def _modules() -> set[str]:
    return {
        p.relative_to(ROOT).as_posix()
        for p in PKG.rglob("*.py")
        if p.name not in ("__main__.py",)
        and not (p.name == "__init__.py" and p.parent != PKG)
        and p.parent.name != "__pycache__"
    } | {p.relative_to(ROOT).as_posix() for p in (PKG / "cli").glob("__init__.py")}


@pytest.mark.fast
def test_design_module_map_matches_the_package():
    text = (ROOT / "docs" / "DESIGN.md").read_text()
    mapped = set(re.findall(r"^\| `(cablecal/[\w/]+\.py)` \|", text, flags=re.M))
    assert mapped == _modules(), (
        f"missing from DESIGN.md: {sorted(_modules() - mapped)}; "
        f"not in the package: {sorted(mapped - _modules())}"
    )


def test_modules_and_functions_stay_small():
    too_long = []
    for path in PKG.rglob("*.py"):
        src = path.read_text()
        n = len(src.splitlines())
        if n > MAX_MODULE_LINES:
            too_long.append(f"{path.relative_to(ROOT)}: {n} lines")
        for node in ast.walk(ast.parse(src)):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            doc = ast.get_docstring(node) or ""
            body = node.body[1:] if doc else node.body
            if body and body[-1].end_lineno - body[0].lineno + 1 > MAX_BODY_LINES:
                if "Long because" not in doc:
                    too_long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert not too_long, too_long


def test_workflow_functions_are_public_and_import_lazily():
    code = (
        "import sys, cablecal\n"
        "assert 'jax' not in sys.modules\n"
        "for name in cablecal.__all__: getattr(cablecal, name)\n"
        "print(len(cablecal.__all__))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) >= 12
