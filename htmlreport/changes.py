"""Section "Changes since the previous recording": the report's ``change_alerts`` block (written by the service
when the job finished: every term compared with the latest earlier recording of the same sensor and API key,
alert when ``|Δ| > 3·sqrt(σ₁² + σ₂²)``), per sensor what it was compared with and a table of the alerts."""

from __future__ import annotations

from html import escape

from htmlreport.common import TERMS, Cell, cell, digits_for, section, table
from htmlreport.summary import _second


def alert_rows(alerts: list[dict]) -> list[list[Cell]]:
    """One table row per alert: sensor/channel, term, previous and current estimate ± sigma (display units),
    Δ, combined sigma, z, p-value and the earlier recording's start."""
    rows = []
    for a in alerts:
        name = str(a.get("term", ""))
        label, unit, scale = TERMS.get(name, (name, a.get("unit") or "", 1.0))
        d = digits_for(unit)
        prev, cur = a.get("previous") or {}, a.get("current") or {}
        rows.append(
            [
                Cell(f"{a.get('sensor', '?')}/{a.get('channel', '?')}", f"{a.get('sensor')}/{a.get('channel')}"),
                Cell(f"{label} ({unit})" if unit else label, name),
                cell(prev.get("estimate"), d, scale),
                cell(prev.get("sigma"), d, scale),
                cell(cur.get("estimate"), d, scale),
                cell(cur.get("sigma"), d, scale),
                cell(a.get("delta"), d, scale),
                cell(a.get("combined_sigma"), d, scale),
                cell(a.get("z"), 2),
                Cell(f"{a['p_value']:.2e}" if isinstance(a.get("p_value"), float) else "–", a.get("p_value"), "num"),
                Cell(_second(prev.get("recording_start_utc", "")), prev.get("recording_start_utc"), "mono"),
            ]
        )
    return rows


ALERT_HEADER = [
    "sensor/channel",
    "term",
    "previous",
    "σ previous",
    "current",
    "σ current",
    "Δ",
    "σ_Δ",
    "z",
    "p-value",
    "previous recording start (UTC)",
]


def render(report: dict, figures: dict | None) -> str:
    block = report.get("change_alerts")
    title = "Changes since the previous recording"
    if not isinstance(block, dict):
        return section(
            "changes",
            title,
            '<p class="muted" data-changes="absent">Not computed for this report: change alerts are formed by the '
            "service when a job finishes (compared with the key's earlier recordings of the same sensors).</p>",
        )
    test = block.get("test") or {}
    zt = test.get("threshold_z", 3.0)
    intro = (
        f"Each term compared with the same sensor's latest earlier recording of this API key: an alert when "
        f"|Δ| &gt; {escape(str(zt))}·√(σ₁² + σ₂²), two-sided p-value 2·Φ̄(|z|). When nothing changed, a "
        f"comparison alerts with probability {escape(str(round(float(test.get('false_alarm_rate', 0.0027)), 4)))}."
    )
    rows = []
    for s in block.get("sensors") or []:
        prev = s.get("previous")
        what = (
            Cell(
                f"job {prev.get('job_id')}, recording from {_second(prev.get('recording_start_utc', ''))}",
                prev.get("job_id"),
                "mono",
            )
            if isinstance(prev, dict)
            else Cell("no earlier recording", "", "muted")
        )
        rows.append([Cell(str(s.get("sensor", "?"))), what, cell(s.get("compared")), cell(s.get("alerts"))])
    parts = [table("changes:sensors", ["sensor", "compared with", "terms compared", "alerts"], rows)]
    alerts = block.get("alerts") or []
    if alerts:
        parts.append(
            table(
                "changes:alerts",
                ALERT_HEADER,
                alert_rows(alerts),
                sortable=True,
                caption=f"{len(alerts)} term(s) changed beyond the test's threshold (display units)",
            )
        )
    elif any(isinstance(s.get("previous"), dict) for s in block.get("sensors") or []):
        parts.append('<p data-changes="none">No term changed beyond the threshold.</p>')
    else:
        parts.append('<p data-changes="first">No earlier recording of these sensors: nothing to compare with.</p>')
    return section("changes", title, "".join(parts), intro=intro)
