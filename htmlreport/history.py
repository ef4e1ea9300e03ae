"""The bias history page of one sensor (``GET /sensors/{sensor}/history.html``): one self-contained HTML file.

Input: the JSON of ``GET /sensors/{sensor}/history`` (``sensor``, ``test``, ``total``, ``points``: one per job
and channel with every term and its ``change``, ``alerts``). Per channel and term one small multiple: the
estimate of each recording (x = recording start, UTC) with its 95 % band (``ci95``: ``estimate ∓ 1.96 σ``) as
an error bar, unobservable estimates greyed, and the points whose comparison with the previous recording
alerted (``|z| > 3``) ringed in red; beside it the table of the numbers drawn. Every mark carries its numbers
(``data-value``, ``data-lo``, ``data-hi``, ``data-time``, ``data-job``, ``data-alert``) in report units, like
the report page. Pure: no I/O, no URL in the page.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from html import escape

from htmlreport import svg
from htmlreport.changes import ALERT_HEADER, alert_rows
from htmlreport.common import (
    SENSOR_TERMS,
    TERMS,
    Cell,
    band,
    cell,
    digits_for,
    figure,
    finite,
    is_term,
    section,
    table,
)
from htmlreport.page import CSS, JS
from htmlreport.summary import _second

HISTORY_CSS = """
svg .hist-pt{fill:#0b5cad;stroke:#fff;stroke-width:.8}
svg .hist-pt.unobs{fill:#c8ccd1}
svg .alert-ring{fill:none;stroke:#b31d28;stroke-width:2}
svg .series{fill:none;stroke:#0b5cad;stroke-width:1;opacity:.5}
"""


def _time(text: str) -> float:
    return datetime.fromisoformat(str(text).replace("Z", "+00:00")).timestamp()


def _series(points: list[dict]) -> dict[tuple[str, str], list[tuple[dict, dict]]]:
    """``(channel, term)`` → ``[(point, term), ...]`` in the points' order (recording start; a point is one job
    and channel); channels in order of first appearance, the radar terms in their paper order."""
    found: dict[tuple[str, str], list[tuple[dict, dict]]] = {}
    for p in points:
        for name, t in p.items():
            if is_term(t):
                found.setdefault((str(p.get("channel")), name), []).append((p, t))
    channels = list(dict.fromkeys(c for c, _ in found))
    rank = {n: i for i, n in enumerate(SENSOR_TERMS)}
    keys = sorted(found, key=lambda k: (channels.index(k[0]), rank.get(k[1], len(rank)), k[1]))
    return {k: found[k] for k in keys}


def _band(t: dict) -> tuple[float | None, float | None]:
    """The term's 95 % band: its ``ci95``, else estimate ∓ 1.96 sigma (None, None without a sigma)."""
    if finite(t.get("estimate")) is None:
        return None, None
    lo, hi = band(t)
    return finite(lo), finite(hi)


def _xticks(times: list[float]) -> tuple[list[float], list[str]]:
    """At most 5 ticks at recording starts, labelled by day (with the time when the span is short)."""
    uniq = sorted(set(times))
    if len(uniq) > 5:
        step = (len(uniq) - 1) / 4
        uniq = [uniq[round(i * step)] for i in range(5)]
    long = (max(times) - min(times)) > 3 * 86400 if times else False
    form = "%Y-%m-%d" if long else "%m-%d %H:%M"
    return uniq, [datetime.fromtimestamp(t, UTC).strftime(form) for t in uniq]


def term_chart(sensor: str, channel: str, name: str, seq: list[tuple[dict, dict]]) -> str:
    """The small multiple of one ``(channel, term)``: estimates with 95 % error bars against recording start."""
    label, unit, scale = TERMS.get(name, (name, (seq[0][1].get("unit") or "") if seq else "", 1.0))
    times = [_time(p["recording_start_utc"]) for p, _ in seq]
    vals: list[float] = []
    for _, t in seq:
        lo, hi = _band(t)
        vals += [v * scale for v in (finite(t.get("estimate")), lo, hi) if v is not None]
    ylo, yhi = svg.padded(min(vals), max(vals)) if vals else (-1.0, 1.0)
    t0, t1 = (min(times), max(times)) if times else (0.0, 1.0)
    pad = (t1 - t0) * 0.06 if t1 > t0 else 43200.0
    width, height = 360.0, 250.0
    p = svg.Panel(
        0,
        0,
        width,
        height,
        (t0 - pad, t1 + pad),
        (ylo, yhi),
        title=f"{channel} · {label} ({unit})",
        key=f"{sensor}/{channel}:{name}",
        margin=(22, 14, 62, 58),
    )
    if ylo < 0.0 < yhi:
        y0 = svg.px(p.sy(0.0))
        p.add(f'<line class="zero" x1="{svg.px(p.x0)}" x2="{svg.px(p.x1)}" y1="{y0}" y2="{y0}"/>')
    line = [(x, finite(t.get("estimate"))) for x, (_, t) in zip(times, seq, strict=True) if t.get("observable")]
    line = [(x, e * scale) for x, e in line if e is not None]
    if len(line) > 1:
        p.add(svg.polyline(p, [x for x, _ in line], [y for _, y in line], cls="series", values=False))
    for x, (pt, t) in zip(times, seq, strict=True):
        e = finite(t.get("estimate"))
        lo, hi = _band(t)
        change = t.get("change") or {}
        alert = bool(change.get("alert"))
        obs = t.get("observable", True) is not False
        tip = (
            f"{_second(pt['recording_start_utc'])} job {pt['job_id']}: "
            f"{svg.tick_label((e or 0.0) * scale)} {unit}"
            + (f", 95 % band [{svg.tick_label(lo * scale)}, {svg.tick_label(hi * scale)}]" if lo is not None else "")
            + (f", z = {change['z']:.2f}, p = {change['p_value']:.2g}" if "z" in change else "")
            + (" — ALERT" if alert else "")
            + ("" if obs else " (not observable)")
        )
        out = [
            f'<g class="mark" {svg.attr(data_key=f"{sensor}/{channel}:{name}", data_job=pt["job_id"])} '
            f'data-time="{escape(str(pt["recording_start_utc"]), quote=True)}" '
            f'data-value="{svg.num(e) if e is not None else ""}" data-lo="{svg.num(lo) if lo is not None else ""}" '
            f'data-hi="{svg.num(hi) if hi is not None else ""}" data-scale="{svg.num(scale)}" '
            f'data-alert="{1 if alert else 0}"><title>{escape(tip)}</title>'
        ]
        xp = svg.px(p.sx(x))
        if lo is not None and hi is not None:
            a, b = p.sy.clamp(lo * scale), p.sy.clamp(hi * scale)
            out.append(
                f'<path class="err" d="M{xp} {svg.px(a)}V{svg.px(b)}M{svg.px(p.sx(x) - 4)} {svg.px(a)}h8'
                f'M{svg.px(p.sx(x) - 4)} {svg.px(b)}h8"/>'
            )
        if e is not None:
            yp = svg.px(p.sy.clamp(e * scale))
            out.append(f'<circle class="hist-pt{"" if obs else " unobs"}" cx="{xp}" cy="{yp}" r="3.5"/>')
            if alert:
                out.append(f'<circle class="alert-ring" cx="{xp}" cy="{yp}" r="8"/>')
        out.append("</g>")
        p.add("".join(out))
    ticks, labels = _xticks(times)
    body = p.render(xticks=ticks, xtick_labels=labels, rotate=True)
    return svg.svg(
        width, height, body, f"{sensor} {channel} {label} across recordings", key=f"history:{channel}:{name}"
    )


def term_table(sensor: str, channel: str, name: str, seq: list[tuple[dict, dict]]) -> str:
    """The numbers of :func:`term_chart`: per recording the estimate, σ, 95 % band and the comparison."""
    label, unit, scale = TERMS.get(name, (name, (seq[0][1].get("unit") or "") if seq else "", 1.0))
    d = digits_for(unit)
    rows = []
    for pt, t in seq:
        lo, hi = _band(t)
        c = t.get("change") or {}
        alert = bool(c.get("alert"))
        obs = t.get("observable", True) is not False
        rows.append(
            [
                Cell(_second(pt["recording_start_utc"]), pt["recording_start_utc"], "mono"),
                Cell(str(pt["job_id"]), pt["job_id"], "mono"),
                cell(t.get("estimate"), d, scale, cls="num" if obs else "num unobs"),
                cell(t.get("sigma"), d, scale),
                cell(lo, d, scale),
                cell(hi, d, scale),
                cell(c.get("delta"), d, scale),
                cell(c.get("z"), 2),
                Cell(f"{c['p_value']:.2e}", c["p_value"], "num") if "p_value" in c else Cell("–"),
                Cell(
                    "ALERT" if alert else ("–" if not c else "no"), int(alert) if c else None, "flag" if alert else ""
                ),
            ]
        )
    return table(
        f"history:{sensor}/{channel}:{name}",
        ["recording start (UTC)", "job", "estimate", "σ", "95 % low", "95 % high", "Δ", "z", "p-value", "alert"],
        rows,
        sortable=True,
        caption=f"{label} ({unit}); Δ, z, p: against the previous recording",
    )


def render_history(history_json: dict) -> str:
    """The whole history page of ``history_json`` (the response of ``GET /sensors/{sensor}/history``). Pure:
    deterministic for the same input, no network access needed to open the page."""
    if not isinstance(history_json, dict):
        raise TypeError("history_json must be the history response's JSON object (a dict)")
    sensor = str(history_json.get("sensor", "?"))
    points = list(history_json.get("points") or [])
    alerts = list(history_json.get("alerts") or [])
    test = history_json.get("test") or {}
    total = history_json.get("total", len(points))
    recordings = len({p.get("job_id") for p in points})
    title = f"Bias history of sensor {sensor}"
    span = (
        f"{_second(points[0]['recording_start_utc'])} – {_second(points[-1]['recording_end_utc'])}" if points else "–"
    )
    summary_rows = [
        [Cell("Sensor"), Cell(sensor)],
        [Cell("Recordings shown"), cell(recordings)],
        [Cell("Points shown (job × channel)"), cell(len(points))],
        [Cell("Points in the history"), cell(total)],
        [Cell("Span (UTC)"), Cell(span, cls="mono")],
        [Cell("Alerts"), cell(len(alerts))],
        [Cell("Test"), Cell(str(test.get("statistic", "")))],
        [Cell("Alert when"), Cell(f"|z| > {test.get('threshold_z', 3.0)}")],
        [Cell("False alarms per comparison (no change)"), cell(test.get("false_alarm_rate"), 4)],
    ]
    intro = (
        "Every term of this sensor estimated in this API key's succeeded jobs, one point per recording (x: "
        "recording start, UTC), with its 95 % band (estimate ∓ 1.96 σ). Each point is compared with the previous "
        "recording: z = Δ / √(σ₁² + σ₂²); a red ring marks |z| &gt; 3 (two-sided p &lt; 0.0027). Grey points: "
        "not observable in that recording (not compared)."
    )
    parts = [
        section("history-summary", "Summary", table("history:summary", ["", "value"], summary_rows, cls="kv"), intro)
    ]
    if alerts:
        body = table("history:alerts", ALERT_HEADER, alert_rows(alerts), sortable=True)
    else:
        body = '<p data-changes="none">No term moved beyond the threshold between consecutive recordings.</p>'
    parts.append(section("history-alerts", "Change alerts", body))
    charts = []
    for (channel, name), seq in _series(points).items():
        charts.append(figure(term_chart(sensor, channel, name, seq), term_table(sensor, channel, name, seq)))
    parts.append(
        section("history-terms", "Terms across recordings", "".join(charts) or '<p class="muted">No points.</p>')
    )
    meta = json.dumps({"sensor": sensor, "points": len(points), "recordings": recordings, "alerts": len(alerts)})
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, '
        f'initial-scale=1"><title>{escape(title)}</title><style>{CSS}{HISTORY_CSS}</style></head>'
        f'<body data-history="{escape(meta, quote=True)}"><header class="top"><h1>{escape(title)}</h1>'
        f'<div class="muted">atc-bias-estimator · {recordings} recording(s)</div></header>'
        f"<main>{''.join(parts)}</main>"
        f"<footer>Self-contained page: no network access needed.</footer><script>{JS}</script></body></html>\n"
    )
