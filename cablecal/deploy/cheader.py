"""The C header format of a correction table, with its interpolation functions.

A 3-D table (one payload) gets ``cablecal_command(p, command)`` (trilinear, :data:`C_INTERP`);
a 4-D table (a payload axis, ``CABLECAL_NP`` payloads in ``cablecal_payloads_kg``) gets
``cablecal_command4(p, payload_kg, command)`` (quadrilinear, :data:`C_INTERP4`). Both clamp to
the grid and match :func:`cablecal.deploy.table.interpolate` (the README holds both, and a test
compiles them with ``cc``). ``CABLECAL_VERSION`` (the cablecal that wrote it, a string) and
``CABLECAL_FORMAT_VERSION`` (:mod:`cablecal.formats`) let a controller check what it includes.
A table with orientation columns (format 2) adds ``CABLECAL_ROT_COL`` and
``cablecal_rotation(p, w)`` / ``cablecal_rotation4(p, payload_kg, w)`` (:data:`C_ROT`, the same
interpolation over the ``correction_r*`` columns).

A table read by cubics (``"interpolation": "cubic"``, :mod:`cablecal.deploy.cubic`) adds,
beside those, ``#define CABLECAL_INTERPOLATION_CUBIC 1``, ``cablecal_lagrange`` (the weights
of one axis) and ``cablecal_command_cubic(p, command)`` / ``cablecal_command4_cubic(p,
payload_kg, command)`` (:data:`C_CUBIC`, :data:`C_CUBIC4`; with orientation columns
``cablecal_rotation_cubic`` / ``cablecal_rotation4_cubic``): the interpolation the table was
checked with. A trilinear table's header is as before, byte for byte.
"""

from __future__ import annotations

import io
import json
from typing import Any

from cablecal.formats import stamp

__all__ = [
    "C_INTERP",
    "C_INTERP4",
    "C_ROT",
    "C_ROT4",
    "C_LAGRANGE",
    "C_CUBIC",
    "C_CUBIC4",
    "C_ROT_CUBIC",
    "C_ROT4_CUBIC",
    "c_header",
]

C_INTERP = r"""/* Trilinear interpolation of the command for target p[3] (m), clamped to the grid.
   Table rows: x fastest; columns target xyz, command xyz, cables. */
static void cablecal_command(const float p[3], float command[3]) {
    const int n[3] = {CABLECAL_NX, CABLECAL_NY, CABLECAL_NZ};
    int i0[3]; float f[3];
    for (int a = 0; a < 3; ++a) {
        float u = (p[a] - cablecal_lo_m[a]) / (cablecal_hi_m[a] - cablecal_lo_m[a]) * (n[a] - 1);
        if (u < 0.0f) u = 0.0f;
        if (u > (float)(n[a] - 1)) u = (float)(n[a] - 1);
        i0[a] = (int)u;
        if (i0[a] > n[a] - 2) i0[a] = n[a] - 2;
        f[a] = u - (float)i0[a];
    }
    for (int c = 0; c < 3; ++c) command[c] = 0.0f;
    for (int corner = 0; corner < 8; ++corner) {
        int dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1;
        float w = (dx ? f[0] : 1 - f[0]) * (dy ? f[1] : 1 - f[1]) * (dz ? f[2] : 1 - f[2]);
        int row = (i0[0] + dx) + n[0] * ((i0[1] + dy) + n[1] * (i0[2] + dz));
        for (int c = 0; c < 3; ++c) command[c] += w * cablecal_table[row][3 + c];
    }
}
"""

C_INTERP4 = r"""/* Quadrilinear interpolation of the command for target p[3] (m) at payload_kg (kg):
   trilinear in x, y, z and linear between the two grid payloads around payload_kg, clamped to
   the grid. Table rows: x fastest, then y, z, payload; columns target xyz, payload_kg,
   command xyz, cables. */
static void cablecal_command4(const float p[3], float payload_kg, float command[3]) {
    const int n[3] = {CABLECAL_NX, CABLECAL_NY, CABLECAL_NZ};
    const int slice = CABLECAL_NX * CABLECAL_NY * CABLECAL_NZ;
    int i0[3], j = 0; float f[3], t;
    for (int a = 0; a < 3; ++a) {
        float u = (p[a] - cablecal_lo_m[a]) / (cablecal_hi_m[a] - cablecal_lo_m[a]) * (n[a] - 1);
        if (u < 0.0f) u = 0.0f;
        if (u > (float)(n[a] - 1)) u = (float)(n[a] - 1);
        i0[a] = (int)u;
        if (i0[a] > n[a] - 2) i0[a] = n[a] - 2;
        f[a] = u - (float)i0[a];
    }
    while (j < CABLECAL_NP - 2 && payload_kg >= cablecal_payloads_kg[j + 1]) ++j;
    t = (payload_kg - cablecal_payloads_kg[j])
        / (cablecal_payloads_kg[j + 1] - cablecal_payloads_kg[j]);
    if (t < 0.0f) t = 0.0f;
    if (t > 1.0f) t = 1.0f;
    for (int c = 0; c < 3; ++c) command[c] = 0.0f;
    for (int corner = 0; corner < 16; ++corner) {
        int dx = corner & 1, dy = (corner >> 1) & 1, dz = (corner >> 2) & 1, dp = corner >> 3;
        float w = (dx ? f[0] : 1 - f[0]) * (dy ? f[1] : 1 - f[1]) * (dz ? f[2] : 1 - f[2])
                  * (dp ? t : 1 - t);
        int row = (j + dp) * slice + (i0[0] + dx) + n[0] * ((i0[1] + dy) + n[1] * (i0[2] + dz));
        for (int c = 0; c < 3; ++c) command[c] += w * cablecal_table[row][4 + c];
    }
}
"""


C_LAGRANGE = r"""/* The Lagrange weights w[0..k-1] (k = min(4, n)) of the grid nodes
   start..start+k-1 around q on one axis, q clamped to the nodes: the 4 nodes around q's cell
   (the 4 nearest the end in the first and last cell). Nodes at x[0..n-1] (increasing), or
   at 0..n-1 where x is 0. Returns start. */
static int cablecal_lagrange(const float *x, int n, float q, float w[4]) {
    const int k = n < 4 ? n : 4;
    const float first = x ? x[0] : 0.0f, last = x ? x[n - 1] : (float)(n - 1);
    int cell = 0, start;
    if (q < first) q = first;
    if (q > last) q = last;
    if (x) {
        while (cell < n - 2 && q >= x[cell + 1]) ++cell;
    } else {
        cell = (int)q;
        if (cell > n - 2) cell = n - 2;
    }
    start = cell - (k / 2 - 1);
    if (start < 0) start = 0;
    if (start > n - k) start = n - k;
    for (int j = 0; j < k; ++j) {
        const float xj = x ? x[start + j] : (float)(start + j);
        w[j] = 1.0f;
        for (int m = 0; m < k; ++m) {
            const float xm = x ? x[start + m] : (float)(start + m);
            if (m != j) w[j] *= (q - xm) / (xj - xm);
        }
    }
    return start;
}
"""
"""``cablecal_lagrange``: the weights of one axis of the cubic interpolators (one copy per
header)."""

C_CUBIC = r"""/* Cubic interpolation of the command for target p[3] (m), clamped to the grid:
   along each axis the Lagrange cubic through the 4 grid nodes around p (cablecal_lagrange),
   64 nodes. Table rows: x fastest; columns target xyz, command xyz, cables. */
static void cablecal_command_cubic(const float p[3], float command[3]) {
    const int n[3] = {CABLECAL_NX, CABLECAL_NY, CABLECAL_NZ};
    int s[3], k[3]; float w[3][4];
    for (int a = 0; a < 3; ++a) {
        float u = (p[a] - cablecal_lo_m[a]) / (cablecal_hi_m[a] - cablecal_lo_m[a]) * (n[a] - 1);
        s[a] = cablecal_lagrange(0, n[a], u, w[a]);
        k[a] = n[a] < 4 ? n[a] : 4;
    }
    for (int c = 0; c < 3; ++c) command[c] = 0.0f;
    for (int dz = 0; dz < k[2]; ++dz)
        for (int dy = 0; dy < k[1]; ++dy)
            for (int dx = 0; dx < k[0]; ++dx) {
                float wt = w[2][dz] * w[1][dy] * w[0][dx];
                int row = (s[0] + dx) + n[0] * ((s[1] + dy) + n[1] * (s[2] + dz));
                for (int c = 0; c < 3; ++c) command[c] += wt * cablecal_table[row][3 + c];
            }
}
"""

C_CUBIC4 = r"""/* Cubic interpolation of the command for target p[3] (m) at payload_kg (kg):
   the Lagrange cubic through the 4 grid nodes around p along x, y, z and through the 4 grid
   payloads around payload_kg (cablecal_lagrange), clamped to the grid. Table rows: x
   fastest, then y, z, payload; columns target xyz, payload_kg, command xyz, cables. */
static void cablecal_command4_cubic(const float p[3], float payload_kg, float command[3]) {
    const int n[4] = {CABLECAL_NX, CABLECAL_NY, CABLECAL_NZ, CABLECAL_NP};
    const int slice = CABLECAL_NX * CABLECAL_NY * CABLECAL_NZ;
    int s[4], k[4]; float w[4][4];
    for (int a = 0; a < 3; ++a) {
        float u = (p[a] - cablecal_lo_m[a]) / (cablecal_hi_m[a] - cablecal_lo_m[a]) * (n[a] - 1);
        s[a] = cablecal_lagrange(0, n[a], u, w[a]);
    }
    s[3] = cablecal_lagrange(cablecal_payloads_kg, CABLECAL_NP, payload_kg, w[3]);
    for (int a = 0; a < 4; ++a) k[a] = n[a] < 4 ? n[a] : 4;
    for (int c = 0; c < 3; ++c) command[c] = 0.0f;
    for (int dp = 0; dp < k[3]; ++dp)
        for (int dz = 0; dz < k[2]; ++dz)
            for (int dy = 0; dy < k[1]; ++dy)
                for (int dx = 0; dx < k[0]; ++dx) {
                    float wt = w[3][dp] * w[2][dz] * w[1][dy] * w[0][dx];
                    int row = (s[3] + dp) * slice + (s[0] + dx)
                              + n[0] * ((s[1] + dy) + n[1] * (s[2] + dz));
                    for (int c = 0; c < 3; ++c) command[c] += wt * cablecal_table[row][4 + c];
                }
}
"""


def _rotation_c(source: str, name: str) -> str:
    """The orientation twin of a command interpolator: the same weights over the table's
    ``correction_rx,ry,rz`` columns (from ``CABLECAL_ROT_COL``)."""
    col = "[4 + c]" if "4" in name else "[3 + c]"
    old = name.replace("cablecal_rotation", "cablecal_command") + "("
    text = source.replace(old, name + "(").replace(col, "[CABLECAL_ROT_COL + c]")
    text = text.replace("float command[3]", "float rot[3]").replace("command[c]", "rot[c]")
    return text.replace("of the command for", "of the orientation correction rot (rad) for", 1)


C_ROT = _rotation_c(C_INTERP, "cablecal_rotation")
"""``cablecal_rotation(p, rot)``: the orientation correction (rad) at ``p`` of a table with
orientation columns; the controller commands ``exp(-rot) R_cmd``."""
C_ROT4 = _rotation_c(C_INTERP4, "cablecal_rotation4")
"""``cablecal_rotation4(p, payload_kg, rot)``: the same for a 4-D table."""
C_ROT_CUBIC = _rotation_c(C_CUBIC, "cablecal_rotation_cubic")
"""``cablecal_rotation_cubic(p, rot)``: the orientation correction of a cubic table."""
C_ROT4_CUBIC = _rotation_c(C_CUBIC4, "cablecal_rotation4_cubic")
"""``cablecal_rotation4_cubic(p, payload_kg, rot)``: the same for a 4-D cubic table."""


def _c_float(v: float) -> str:
    text = f"{float(v):.9g}"
    if not any(ch in text for ch in ".eEn"):
        text += ".0"
    return text + "f"


def c_header(t: Any) -> str:
    """The C header text of a :class:`cablecal.deploy.table.Table` (3-D or 4-D)."""
    nx, ny, nz = t.shape
    vals = t.values
    four = t.payloads_kg is not None
    order = "x fastest, then y, then z" + (", then payload" if four else "")
    buf = io.StringIO()
    buf.write("/* cablecal correction table. Units: metres (payload: kg), robot frame, z up.\n")
    for k in sorted(t.meta):
        buf.write(f" * {k}: {json.dumps(t.meta[k])}\n")
    buf.write(f" * columns: {','.join(t.columns)}\n * rows: {order} */\n")
    buf.write("#ifndef CABLECAL_TABLE_H\n#define CABLECAL_TABLE_H\n")
    version = stamp("table", t.format_version)
    buf.write(f"#define CABLECAL_VERSION {json.dumps(version['cablecal_version'])}\n")
    buf.write(f"#define CABLECAL_FORMAT_VERSION {version['format_version']}\n")
    buf.write(f"#define CABLECAL_NX {nx}\n#define CABLECAL_NY {ny}\n#define CABLECAL_NZ {nz}\n")
    if four:
        buf.write(f"#define CABLECAL_NP {len(t.payloads_kg)}\n")
    buf.write(f"#define CABLECAL_ROWS {len(vals)}\n#define CABLECAL_COLS {vals.shape[1]}\n")
    rot = t.rotation_rad is not None
    if rot:  # the orientation correction's first column (rad)
        buf.write(f"#define CABLECAL_ROT_COL {vals.shape[1] - 3}\n")
    fl = lambda a: ", ".join(_c_float(v) for v in a)  # noqa: E731
    buf.write(f"static const float cablecal_lo_m[3] = {{{fl(t.lo_m)}}};\n")
    buf.write(f"static const float cablecal_hi_m[3] = {{{fl(t.hi_m)}}};\n")
    if four:
        buf.write(
            f"static const float cablecal_payloads_kg[CABLECAL_NP] = {{{fl(t.payloads_kg)}}};\n"
        )
    buf.write("static const float cablecal_table[CABLECAL_ROWS][CABLECAL_COLS] = {\n")
    for row in vals:
        buf.write(f"    {{{fl(row)}}},\n")
    buf.write("};\n")
    buf.write(C_INTERP4 if four else C_INTERP)
    if rot:
        buf.write(C_ROT4 if four else C_ROT)
    if t.meta.get("interpolation") == "cubic":  # the interpolation the table was checked with
        buf.write("#define CABLECAL_INTERPOLATION_CUBIC 1\n" + C_LAGRANGE)
        buf.write(C_CUBIC4 if four else C_CUBIC)
        if rot:
            buf.write(C_ROT4_CUBIC if four else C_ROT_CUBIC)
    buf.write("#endif /* CABLECAL_TABLE_H */\n")
    return buf.getvalue()
