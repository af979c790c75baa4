"""The C consumer of a correction table's header, compiled and run: the tests that check the
header's interpolation functions against the Python ones (``test_table``, ``test_cubic_table``,
``test_orientation_model``) share this harness and keep their own calls and tolerances."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from cablecal.deploy.table import Table, table_to_text


def run_c_consumer(
    tmp_path: Path, table: Table, pts: np.ndarray, kg: np.ndarray, call: str, out: str, fmt: str
) -> np.ndarray:
    """(N, 3) what a C program including ``table``'s header prints for each point.

    Args:
      tmp_path: a scratch folder (``table.h``, ``main.c`` and the program go there).
      table: the table whose C header is written.
      pts: (N, 3) query points (m), written as float literals ``pts[i]``.
      kg: (N,) payloads (kg), written as ``kg[i]`` (read or not by ``call``).
      call: the C statements run for point i; ``float c[3], w[3]`` are declared for them.
      out: the array printed after ``call`` (``c`` or ``w``).
      fmt: its printf conversion, e.g. ``%.7f``.
    """
    n = len(pts)
    (tmp_path / "table.h").write_text(table_to_text(table, "c"))
    rows = ",\n".join("{" + ", ".join(f"{v:.9f}f" for v in p) + "}" for p in pts)
    line = " ".join([fmt] * 3)
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "table.h"\n'
        f"static const float pts[{n}][3] = {{{rows}}};\n"
        f"static const float kg[{n}] = {{{', '.join(f'{v:.9f}f' for v in kg)}}};\n"
        f"int main(void) {{ float c[3], w[3]; for (int i = 0; i < {n}; ++i) {{"
        f' {call} printf("{line}\\n", {out}[0], {out}[1], {out}[2]); }}'
        " (void)kg; (void)c; (void)w; return 0; }\n"
    )
    exe = tmp_path / "main"
    cmd = ["cc", "-std=c99", "-Wall", "-Werror", "-O1", "-o", str(exe), str(tmp_path / "main.c")]
    subprocess.run(cmd, check=True, capture_output=True)
    text = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    return np.array([[float(v) for v in row.split()] for row in text.splitlines()])
