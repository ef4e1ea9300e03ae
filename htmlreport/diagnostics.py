"""Diagnostics section: association summary, segment statistics, stage timings, and the convergence of the
Gauss–Newton passes (``diagnostics.history``)."""

from __future__ import annotations

import json
from html import escape

from htmlreport import svg
from htmlreport.common import Cell, cell, figure, finite, kv_table, section, table


def association(diag: dict) -> str:
    a = diag.get("association")
    if not isinstance(a, dict):
        return '<p class="muted">No association in this estimation (every row carried a track label).</p>'
    reasons: list[str] = []
    for c in a.get("channels") or []:
        for r in c.get("left_out") or {}:
            if r not in reasons:
                reasons.append(r)
    rows = [
        [
            Cell(str(c.get("table"))),
            Cell(str(c.get("sensor"))),
            Cell(str(c.get("channel"))),
            cell(c.get("rows")),
            cell(c.get("labelled")),
            cell(c.get("associated")),
        ]
        + [cell((c.get("left_out") or {}).get(r)) for r in reasons]
        for c in a.get("channels") or []
    ]
    out = table(
        "association",
        ["table", "sensor", "channel", "rows", "labelled", "associated"] + [f"left out: {r}" for r in reasons],
        rows,
        sortable=True,
        caption=f"Association: {a.get('aircraft', '–')} aircraft ({a.get('new_aircraft', '–')} new)"
        + (
            f"; re-association on corrected data changed {diag['reassociation_changed_rows']} rows"
            if diag.get("reassociation_changed_rows") is not None
            else ""
        ),
    )
    if a.get("gates"):
        out += kv_table("association-gates", a["gates"], caption="Gates")
    if isinstance(a.get("windows"), dict):
        out += kv_table(
            "association-windows",
            a["windows"],
            caption="Association in time windows: joins across the borders, overlap rows whose windows disagree",
        )
    return out


def segments(diag: dict, figures: dict | None) -> str:
    seg = (figures or {}).get("segments")
    rows = [
        [Cell("segments"), cell(diag.get("segments"))],
        [
            Cell("rejected (model misfit)"),
            cell(diag.get("segments_rejected_model_misfit", (seg or {}).get("rejected"))),
        ],
    ]
    if not seg:
        return table("segments", ["", "value"], rows, cls="kv")
    for name, label in (
        ("duration_s", "duration"),
        ("plots", "plots per segment"),
        ("per_aircraft", "segments per aircraft"),
    ):
        st = seg.get(name) or {}
        rows.append([Cell(f"{label}: mean"), cell(st.get("mean"), 1)])
        rows.append([Cell(f"{label}: std"), cell(st.get("std"), 1)])
    plots = []
    for name, label in (("duration_s", "segment duration (s)"), ("plots", "plots per segment")):
        h = (seg.get(name) or {}).get("hist")
        if not h:
            continue
        edges, counts = h["edges"], h["counts"]
        p = svg.Panel(
            0,
            0,
            330,
            190,
            (edges[0], edges[-1]),
            (0, max(counts + [1]) * 1.1),
            title=label,
            xlabel=label,
            ylabel="segments",
            key=name,
        )
        p.add(svg.histogram_bars(p, edges, counts, "#72b7b2", key=name))
        plots.append(svg.svg(330, 190, p.render(), f"Histogram of {label}", key=f"segments:{name}"))
    return figure(f'<div class="multiples">{"".join(plots)}</div>', table("segments", ["", "value"], rows, cls="kv"))


def timings(diag: dict, figures: dict | None) -> str:
    items = []
    for k, v in (diag.get("timings_s") or {}).items():
        if finite(v) is not None:
            items.append((k, float(v)))
    for k, v in ((diag.get("association") or {}).get("timings") or {}).items():
        if finite(v) is not None:
            items.append((f"association: {k}", float(v)))
    for k, v in ((figures or {}).get("timings_s") or {}).items():
        if finite(v) is not None:
            items.append((k, float(v)))
    if not items:
        return '<p class="muted">No timings in this report.</p>'
    top = max(v for _, v in items) or 1.0
    h = 18 * len(items) + 20
    s = svg.Scale(0, top, 170, 470)
    parts = []
    for i, (k, v) in enumerate(items):
        y = 10 + 18 * i
        parts.append(
            f'<text class="tick" x="165" y="{y + 11}" text-anchor="end">{escape(k)}</text>'
            f'<rect class="tbar" data-key="{escape(k, quote=True)}" data-value="{svg.num(v)}" x="170" y="{y}" '
            f'width="{svg.px(s(v) - 170)}" height="13"/>'
            f'<text class="tick" x="{svg.px(s(v) + 4)}" y="{y + 11}">{v:.2f} s</text>'
        )
    body = f'<g class="panel" data-x-scale="{s.attr()}">{"".join(parts)}</g>'
    plot = svg.svg(540, h, body, "Stage timings", key="timings")
    return figure(plot, table("timings", ["stage", "seconds"], [[Cell(k, k), cell(v, 3)] for k, v in items]))


def convergence(diag: dict) -> str:
    hist = [h for h in diag.get("history") or [] if isinstance(h, dict)]
    if not hist:
        return '<p class="muted">No pass history in this report.</p>'
    keys: list[str] = []
    for h in hist:
        for k in h:
            if k not in keys:
                keys.append(k)
    rows = []
    for h in hist:
        rows.append(
            [
                cell(h[k], 4)
                if isinstance(h.get(k), (int, float)) and not isinstance(h.get(k), bool)
                else Cell(json.dumps(h[k]) if isinstance(h.get(k), (list, dict)) else str(h.get(k, "")))
                for k in keys
            ]
        )
    tab = table("history", keys, rows)
    plots = []
    n = len(hist)
    for name, label, log in (("max_step_sigma", "largest step / σ", True), ("chi2_per_dof", "χ² / dof", False)):
        pts = [(i + 1, finite(h.get(name))) for i, h in enumerate(hist)]
        pts = [(i, v) for i, v in pts if v is not None and (v > 0 or not log)]
        if not pts:
            continue
        vs = [v for _, v in pts]
        yr = (min(vs) / 2, max(vs) * 2) if log else svg.padded(min(vs + [1.0]), max(vs + [1.0]))
        p = svg.Panel(
            0, 0, 330, 200, (0.5, n + 0.5), yr, title=label, xlabel="pass (history entry)", key=name, ylog=log
        )
        p.add(svg.polyline(p, [i for i, _ in pts], vs, key=name))
        for i, v in pts:
            p.add(
                f'<circle class="dot" data-value="{svg.num(v)}" cx="{svg.px(p.sx(i))}" cy="{svg.px(p.sy(v))}" r="3"/>'
            )
        plots.append(
            svg.svg(
                330, 200, p.render(xticks=list(range(1, n + 1))), f"Convergence: {label}", key=f"convergence:{name}"
            )
        )
    return figure(f'<div class="multiples">{"".join(plots)}</div>', tab)


def render(report: dict, figures: dict | None) -> str:
    diag = report.get("diagnostics") or {}
    body = (
        "<h3>Association</h3>"
        + association(diag)
        + "<h3>Segments</h3>"
        + segments(diag, figures)
        + "<h3>Timings</h3>"
        + timings(diag, figures)
        + "<h3>Convergence</h3>"
        + convergence(diag)
    )
    return section("diagnostics", "Diagnostics", body)
