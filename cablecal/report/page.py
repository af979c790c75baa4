"""The report's HTML page: one self-contained file (inline CSS, figures as PNG data URIs, no
script and nothing fetched), so it opens offline and can be archived or mailed as it is.

Why the standard library (:class:`string.Template` and :func:`html.escape`) and not Jinja2: the
page is a fixed sequence of sections made of tables, lists and images, which a few small
functions render; a template engine would add a dependency (and its version range to keep
tested) for no feature the page uses. Every text that comes from an input (paths, warnings,
names) goes through :func:`html.escape`; numbers are formatted here and nowhere else. The
report's numbers are also embedded as JSON (``<script type="application/json"
id="report-data">``), which the browser does not execute.
"""

from __future__ import annotations

import html
import json
from string import Template
from typing import Any

from cablecal.atomic import json_default
from cablecal.report.markup import (
    METRIC_COLUMNS,
    esc,
    fmt_mm,
    fmt_num,
    img,
    kv,
    metric_rows,
    rotation_rows,
    table,
    warning_list,
)

__all__ = ["render_page"]

_PAGE = Template("""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>$title</title>
<style>
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1d2330}
header{background:#1d2a44;color:#fff;padding:14px 28px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;opacity:.85}nav{padding:6px 28px;background:#eef1f6;position:sticky;top:0}
nav a{margin-right:14px;color:#1d4ed8;text-decoration:none}main{padding:4px 28px 40px}
section{margin:22px 0;border-top:1px solid #d8dde6}h2{font-size:18px;margin:14px 0 8px}
h3{font-size:15px;margin:14px 0 6px}table{border-collapse:collapse;margin:6px 0 12px}
th,td{border:1px solid #d8dde6;padding:3px 8px;text-align:right;font-variant-numeric:tabular-nums}
th{background:#f4f6fa}td.t,th.t{text-align:left}code{font-size:12px;word-break:break-all}
img{max-width:100%;border:1px solid #e3e6ec;margin:6px 0}.warn{color:#9a3412}
.note{color:#555}ul{margin:4px 0 10px}
</style></head><body>
<header><h1>$title</h1><p>$subtitle</p></header>
<nav>$nav</nav>
<main>
$body
</main>
<script type="application/json" id="report-data">$data</script>
</body></html>
""")

_TITLES = {
    "headline": "Headline",
    "provenance": "Provenance",
    "coverage": "Data coverage",
    "accuracy": "Accuracy",
    "identification": "Identification",
    "table": "Exported table",
    "verify": "Closed loop",
    "trust": "Where to trust it",
}


def _headline(doc: dict[str, Any]) -> str:
    h = doc["headline"]
    rows = []
    for r in h["rows"]:
        cells = [
            f'<td class="t">{html.escape(r["method"])}</td>',
            f'<td class="t">{html.escape(r["by"])}</td>',
        ]
        cells += [f'<td data-key="{k}">{fmt_mm(r.get(k))}</td>' for k in METRIC_COLUMNS]
        rows.append(
            f'<tr data-method="{html.escape(r["method"])}" data-by="{html.escape(r["by"])}">'
            + "".join(cells)
            + "</tr>"
        )
    head = '<th class="t">method</th><th class="t">by</th>'
    head += "".join(f"<th>{c}</th>" for c in METRIC_COLUMNS)
    where = f"{h['role']} file <code>{html.escape(h['path'])}</code>, {h['n']} rows"
    return (
        f"<p>Prediction error (mm) on the {where}; mae = mean over x, y, z of |error|, "
        "euclid / p95 / max of the Euclidean error.</p>"
        f'<table id="headline"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody>'
        "</table>"
    )


def _provenance(p: dict[str, Any]) -> str:
    out = [
        kv(
            [
                ("report written", p["created_at"]),
                ("cablecal", p["cablecal_version"]),
                ("robot config hashes named", p["robot_config_hashes"]),
            ]
        )
    ]
    for m in p["models"]:
        out.append(f"<h3>Model {html.escape(m['label'])}</h3>")
        skip = {"label", "cv", "options", "hyper", "architecture"}
        out.append(kv([(k, v) for k, v in m.items() if k not in skip]))
        out.append(
            kv(
                [
                    ("options", m.get("options")),
                    ("chosen hyper-parameters", m.get("hyper")),
                    ("architecture", m.get("architecture")),
                ]
            )
        )
        cv = m["cv"]
        out.append(
            f"<p>CV {html.escape(str(cv['method']))}: chose <b>{html.escape(str(cv['chosen']))}"
            f"</b> ({fmt_mm(cv['best_mm'])} mm MAE). Every candidate's score:</p>"
        )
        gate = cv.get("prior_gate")
        if gate:  # fit --physics: the prior's best candidate against the best plain one
            verdict = "kept" if gate["kept_prior"] else f"within it, so {gate['plain']} was kept"
            out.append(
                f"<p>On the physics prior, {html.escape(gate['prior'])} scored "
                f"{fmt_mm(gate['gain_mm'])} mm better than {html.escape(gate['plain'])} "
                f"(standard error {fmt_mm(gate['se_mm'])} mm): {html.escape(verdict)}.</p>"
            )
        scores = sorted(cv["scores_mm"].items(), key=lambda kv: kv[1])
        out.append(
            table(["candidate", "CV MAE (mm)"], [[html.escape(k), fmt_mm(v)] for k, v in scores])
        )
    for r in p["robots"]:
        out.append(f"<h3>Robot config {html.escape(r['label'])}</h3>")
        out.append(kv([(k, v) for k, v in r.items() if k not in ("label", "data")]))
        if r.get("data"):
            rows = [
                [
                    html.escape(str(d.get("path"))),
                    esc(d.get("rows_used")),
                    f"<code>{esc(d.get('sha256'))}</code>",
                ]
                for d in r["data"]
            ]
            out.append(table(["identified on", "rows used", "sha256"], rows, text=1))
    rows = [
        [
            html.escape(d["path"]),
            d["role"],
            esc(d["rows"]),
            f"<code>{d['sha256']}</code>",
            esc(d["trained_on_by"] or "-"),
            esc(d["sidecar"]),
        ]
        for d in p["datasets"]
    ]
    if rows:
        out.append("<h3>Datasets</h3>")
        out.append(
            table(["file", "role", "rows", "sha256", "trained on by", "sidecar"], rows, text=2)
        )
    for key, title in (("table", "Table"), ("verify", "Closed-loop result")):
        if p.get(key):
            out.append(f"<h3>{title}</h3>" + kv(list(p[key].items())))
    return "".join(out)


def _tilt(t: dict[str, float] | None) -> str:
    return "-" if t is None else " / ".join(fmt_mm(t[k]) for k in ("min", "mean", "max"))


def _coverage(c: dict[str, Any], figs: dict[str, str]) -> str:
    rows = []
    for f in c["files"]:
        reg = f["registration_residual_mm"]
        rows.append(
            [
                html.escape(f["path"]),
                f["role"],
                esc(f["rows"]),
                esc(f["rows_per_payload_kg"] or "-"),
                esc(f["outliers"] if f["imported"] else "not imported"),
                esc(f["dropped"]),
                esc(f["registration"]),
                esc(reg),
                _tilt(f.get("tilt_mrad")),
            ]
        )
    cols = [
        "file",
        "role",
        "rows",
        "rows per payload (kg: rows)",
        "outliers (lines)",
        "dropped",
        "registration",
        "registration residual (mm)",
        "platform tilt (mrad: min / mean / max)",
    ]
    box = c.get("box_m")
    note = f"<p class='note'>{html.escape(c.get('caption') or '')}"
    note += "" if box is None else f" Dashed: the box {esc(box)} m."
    return table(cols, rows, text=2) + note + "</p>" + img(figs.get("coverage"), "coverage")


def _accuracy(a: dict[str, Any], figs: dict[str, str]) -> str:
    out = []
    if a["cv"]:
        out.append("<h3>Cross-validated (calibration rows, held out fold by fold)</h3>")
        out.append(metric_rows(a["cv"], count="scheme"))
    for f in a["files"]:
        among = "; the fitted rows are among them (no test file given)"
        out.append(
            f"<h3>{f['role']}: <code>{html.escape(f['path'])}</code> ({f['n']} rows"
            f"{among if f['role'] == 'data' else ''})</h3>"
        )
        out.append(metric_rows(f["rows"]))
        rot = rotation_rows(f["rows"])
        if rot:
            out.append("<p>Orientation (mrad): the angle of R_meas R_cmd^T and its components.</p>")
            out.append(rot)
        spreads = [f"{r['by']} {fmt_mm(r['spread_mm'])} mm" for r in f["rows"] if "spread_mm" in r]
        if spreads:
            out.append(f"<p>ensemble spread (mean): {html.escape(', '.join(spreads))}</p>")
        out.append(warning_list(f["warnings"]))
    out.append(img(figs.get("error_layers"), "error maps per z layer"))
    out.append(img(figs.get("histogram"), "histogram of residuals"))
    return "".join(out)


def _identification(entries: list[dict[str, Any]], figs: dict[str, str]) -> str:
    out = []
    for e in entries:
        out.append(
            f"<h3>{html.escape(e['label'])}: {e['rows']} rows, sigma "
            f"{fmt_mm(e['sigma_mm'])} mm, {e['iterations']} iterations</h3>"
        )
        rows = [
            [
                html.escape(p["name"]),
                html.escape(p["unit"]),
                esc(p["nominal"]),
                esc(p["estimate"]),
                esc(p["deviation"]),
                esc(p["se"]),
                "free" if p["free"] else "fixed",
            ]
            for p in e["parameters"]
        ]
        out.append(
            table(["parameter", "unit", "nominal", "estimate", "deviation", "se", ""], rows, text=2)
        )
        for name in ("fit", "cv"):
            part = e["metrics"].get(name)
            if part:
                rows = [{"method": k, **v} for k, v in part.items() if isinstance(v, dict)]
                out.append(
                    f"<p>{'on the fitted rows' if name == 'fit' else 'cross-validated'}"
                    "</p>" + metric_rows(rows, with_by=False)
                )
        out.append("<p>Separability warnings:</p>" + (warning_list(e["warnings"]) or "<p>none</p>"))
        out.append(img(figs.get(f"physics_map:{e['label']}"), "physics residual map"))
    return "".join(out)


def _table_section(t: dict[str, Any], figs: dict[str, str]) -> str:
    pairs = [
        (k, t.get(k))
        for k in (
            "path",
            "format",
            "from_model",
            "match",
            "grid",
            "rows",
            "lo_m",
            "hi_m",
            "payloads_kg",
            "max_correction_mm",
            "recorded",
            "note",
        )
    ]
    i = t.get("interpolation")
    if i:
        pairs += [
            (
                "interpolation mean / p99 / max (mm)",
                f"{fmt_mm(i['mean_mm'])} / {fmt_mm(i['p99_mm'])} / {fmt_mm(i['max_mm'])}",
            ),
            ("worst near (m)", [round(v, 3) for v in i["worst_m"]]),
            ("tolerance (mm), within", f"{i['tolerance_mm']:g}, {fmt_num(t['within_tolerance'])}"),
            ("extrapolated cells", f"{t['extrapolated']} of {t['rows']}"),
        ]
    return kv(pairs) + img(figs.get("table"), "table correction per z plane")


def _verify(v: dict[str, Any]) -> str:
    head = (
        f"<p>{v['n']} simulated targets at {fmt_num(v['payload_kg'])} kg, table "
        f"<code>{html.escape(str(v['table_path']))}</code>; {v['unsettled']} unsettled. "
        f"Reached error (mm); table / uncompensated = "
        f"{100 * float(v['table_vs_uncompensated']):.2f} %.</p>"
    )
    return head + metric_rows(v["rows"], with_by=False) + warning_list(v["warnings"])


def _trust(t: dict[str, Any], figs: dict[str, str]) -> str:
    keys = ("model", "ensemble", "box_m", "payload_kg", "training_rows", "sparse_radius_m")
    pairs = [(k, t.get(k)) for k in keys]
    for part in ("inside", "beyond"):
        if t.get(f"{part}_mean_mm") is not None:
            pairs.append(
                (
                    f"spread {part} the training data: mean / max (mm)",
                    f"{fmt_mm(t[f'{part}_mean_mm'])} / {fmt_mm(t[f'{part}_max_mm'])}",
                )
            )
    if "beyond_share" in t:
        pairs.append(
            ("share of the box beyond the training data", f"{100 * t['beyond_share']:.1f} %")
        )
    notes = "".join(f"<p class='note'>{html.escape(n)}</p>" for n in t["notes"])
    return kv(pairs) + notes + img(figs.get("spread"), "ensemble spread per z layer")


def render_page(doc: dict[str, Any], figures: dict[str, str]) -> str:
    """The whole HTML page of a report.

    Args:
      doc: the report's sections (see :func:`cablecal.report.build.build_report`).
      figures: name -> PNG data URI.

    Returns:
      The HTML text.
    """
    parts = {
        "headline": lambda: _headline(doc),
        "provenance": lambda: _provenance(doc["provenance"]),
        "coverage": lambda: _coverage(doc["coverage"], figures),
        "accuracy": lambda: _accuracy(doc["accuracy"], figures),
        "identification": lambda: _identification(doc["identification"], figures),
        "table": lambda: _table_section(doc["table"], figures),
        "verify": lambda: _verify(doc["verify"]),
        "trust": lambda: _trust(doc["trust"], figures),
    }
    sections = [s for s in doc["sections"] if s in parts]
    body = "\n".join(
        f'<section id="{s}"><h2>{_TITLES[s]}</h2>{parts[s]()}</section>' for s in sections
    )
    nav = "".join(f'<a href="#{s}">{_TITLES[s]}</a>' for s in sections)
    data = json.dumps(doc, sort_keys=True, default=json_default).replace("</", "<\\/")
    return _PAGE.substitute(
        title=html.escape(doc.get("title", "cablecal report")),
        subtitle=html.escape(doc.get("subtitle", "")),
        nav=nav,
        body=body,
        data=data,
    )
