"""README.md stays a short user guide: a line budget, and no C function pasted twice."""

from __future__ import annotations

import re
from collections import Counter

import pytest

from .conftest import ROOT

MAX_README_LINES = 300
C_FUNCTION = re.compile(r"^\s*(static\s+)?(inline\s+)?(int|void|float|double)\s+\w+\s*\(")


def _readme_lines() -> list[str]:
    return (ROOT / "README.md").read_text().splitlines()


@pytest.mark.fast
def test_readme_fits_the_line_budget():
    n = len(_readme_lines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES})"


@pytest.mark.fast
def test_readme_defines_each_c_function_at_most_once():
    defs = Counter(line.strip() for line in _readme_lines() if C_FUNCTION.match(line))
    repeated = {line: k for line, k in defs.items() if k > 1}
    assert not repeated, f"C functions defined more than once in README.md: {repeated}"
