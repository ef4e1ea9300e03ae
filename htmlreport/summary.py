"""Summary section: recording span, sensors, plots used and excluded with reasons, warnings, options, software."""

from __future__ import annotations

import json
from html import escape

from htmlreport.common import Cell, cell, channel_key, fmt, kv_table, section, table


def _get(d: dict | None, *path):
    for k in path:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def recording_info(report: dict, figures: dict | None) -> dict:
    """The report's ``recording`` block, completed from the figure data's where it lacks a key."""
    rec = dict(report.get("recording") or {})
    for k, v in ((figures or {}).get("recording") or {}).items():
        rec.setdefault(k, v)
    return rec


def _second(t) -> str:
    """An ISO 8601 UTC stamp to the second (``2026-12-04T08:00:08Z``)."""
    t = str(t)
    if "." in t and t.endswith("Z"):
        return t.split(".")[0] + "Z"
    return t


def ingest_warnings(report: dict) -> list:
    """Ingest warnings wherever the report carries them (``ingest``, ``recording.ingest``, ``job.ingest``,
    ``warnings``)."""
    out = []
    for path in (
        ("ingest", "warnings"),
        ("recording", "ingest", "warnings"),
        ("job", "ingest", "warnings"),
        ("warnings",),
        ("recording", "warnings"),
    ):
        w = _get(report, *path)
        if isinstance(w, list):
            out += w
    return out


ATMOSPHERE_PARAMETERS = (
    ("qnh_hpa", "QNH", "hPa", 2),
    ("temperature_deviation_k", "temperature deviation from ISA", "K", 2),
    ("geoid_undulation_m", "geoid undulation", "m", 1),
)


def atmosphere_table(report: dict) -> str:
    """How flight levels became heights (the report's ``atmosphere`` block): the model, and each parameter of
    the day with its estimate, sigma, observability and source."""
    block = report.get("atmosphere")
    if not isinstance(block, dict):
        return '<p class="muted">Heights: the height model is not in this report.</p>'
    model = block.get("model")
    used = block.get("used") or block.get("mode")
    caption = (
        f"Heights: flight level · 30.48 m (option {used})"
        if model == "convention"
        else f"Heights: ISA with the day's QNH, temperature and geoid (option {used})"
    )
    rows = []
    for key, label, unit, digits in ATMOSPHERE_PARAMETERS:
        p = block.get(key)
        if not isinstance(p, dict):
            continue
        observable = p.get("observable")
        rows.append(
            [
                Cell(f"{label} ({unit})", key),
                cell(p.get("estimate"), digits),
                cell(p.get("sigma"), digits),
                Cell("–" if observable is None else "yes" if observable else "no"),
                Cell(str(p.get("source", ""))),
            ]
        )
    return table("atmosphere", ["parameter", "value", "σ", "observable", "source"], rows, caption=caption)


def render(report: dict, figures: dict | None) -> str:
    rec = recording_info(report, figures)
    diag = report.get("diagnostics") or {}
    span = rec.get("span_utc")
    rows = []
    if isinstance(span, (list, tuple)) and len(span) == 2:
        rows.append([Cell("Recording span (UTC)"), Cell(f"{_second(span[0])} – {_second(span[1])}", cls="mono")])
    else:
        rows.append([Cell("Recording span (UTC)"), Cell("not in this report")])
    for name, spans in (rec.get("table_spans_utc") or {}).items():
        if isinstance(spans, (list, tuple)) and len(spans) == 2:
            rows.append([Cell(f"  {name} span"), Cell(f"{_second(spans[0])} – {_second(spans[1])}", cls="mono")])
    for name, n in (rec.get("tables") or {}).items():
        rows.append([Cell(f"{name} rows"), cell(n)])
    for label, key in (
        ("Mode", "mode"),
        ("Gauss–Newton passes", "iterations"),
        ("Time reference", "time_reference"),
        ("Aircraft", "aircraft"),
        ("Segments", "segments"),
        ("Plots used", "plots_used"),
        ("Segments rejected (model misfit)", "segments_rejected_model_misfit"),
    ):
        if key in diag:
            v = diag[key]
            rows.append([Cell(label), cell(v) if isinstance(v, (int, float)) else Cell(str(v))])
    job = report.get("job") or {}
    for k in ("id", "recording_id", "status", "created_at", "finished_at"):
        if k in job:
            rows.append([Cell(f"job {k}"), Cell(str(job[k]), cls="mono")])
    software = report.get("software")
    if isinstance(software, dict):
        rows.append(
            [
                Cell("Software"),
                Cell(
                    " ".join(str(software.get(k, "")) for k in ("name", "version")).strip() or json.dumps(software),
                    cls="mono",
                ),
            ]
        )
    elif software is not None:
        rows.append([Cell("Software"), Cell(str(software), cls="mono")])
    else:
        rows.append([Cell("Software"), Cell("not in this report")])
    if "schema_version" in report:
        rows.append([Cell("Report schema"), cell(report["schema_version"])])
    overview = table("summary", ["item", "value"], rows, cls="kv")

    sensors = report.get("sensors") or []
    reasons: list[str] = []
    for s in sensors:
        for r in s.get("plots_excluded") or {}:
            if r not in reasons:
                reasons.append(r)
    srows = []
    for s in sensors:
        ex = s.get("plots_excluded") or {}
        srows.append(
            [
                Cell(channel_key(s), channel_key(s)),
                cell(s.get("plots")),
                cell(s.get("plots_used")),
                cell(s.get("targets")),
            ]
            + [cell(ex.get(r)) for r in reasons]
            + [cell(s.get("chi2_per_dof"), 3)]
        )
    stable = table(
        "plots",
        ["sensor/channel", "plots", "used", "aircraft"] + [f"excluded: {r}" for r in reasons] + ["χ²/dof"],
        srows,
        sortable=True,
        caption="Plots per sensor and channel: used and excluded, by reason",
    )

    warnings = ingest_warnings(report)
    if warnings:
        items = "".join(
            f"<li>{escape(w if isinstance(w, str) else json.dumps(w, sort_keys=True))}</li>" for w in warnings
        )
        warn = (
            f'<div class="warnings" data-warnings="{len(warnings)}"><h3>Ingest warnings ({len(warnings)})</h3>'
            f"<ul>{items}</ul></div>"
        )
    else:
        warn = '<p class="muted" data-warnings="0">No ingest warnings in this report.</p>'
    options = report.get("options")
    if options is None:
        options = (report.get("job") or {}).get("options")
    opts = (
        kv_table("options", options, caption="Estimation options")
        if isinstance(options, dict) and options
        else '<p class="muted">Estimation options: not in this report.</p>'
    )
    units = report.get("units")
    extra = ""
    if isinstance(units, dict):
        extra += kv_table("units", units, caption="Units of the report's terms")
    if report.get("sigma_definition"):
        extra += f'<p class="note">{escape(str(report["sigma_definition"]))}</p>'
    heights = atmosphere_table(report)
    body = f'<div class="cols"><div>{overview}</div><div>{opts}{heights}</div></div>{stable}{warn}{extra}'
    return section("summary", "Summary", body, fmt_intro(report))


def fmt_intro(report: dict) -> str:
    n_radar = sum(1 for s in report.get("sensors") or [] if s.get("channel") in ("psr", "ssr", "modes"))
    n_other = len(report.get("sensors") or []) - n_radar
    return (
        f"{n_radar} radar channels, {n_other} other sensors, {fmt(len(report.get('targets') or []))} aircraft, "
        f"{fmt(len(report.get('cells') or []))} WAM cells."
    )
