"""Residuals section: range and azimuth residuals before and after correction against range, azimuth and
time (a 2-D density where a channel has many plots, the plots themselves otherwise), and along/across-track
differences to ADS-B where the recording has ADS-B. Needs the figure data; without it, only the report's
accuracy numbers (when present) are shown."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from html import escape

from htmlreport import png, svg
from htmlreport.common import VIRIDIS, Cell, cell, channel_key, figure, ramp, section, table

RESIDUALS = (("range_m", "range residual", "m", 1.0), ("azimuth_deg", "azimuth residual", "mdeg", 1e3))
AXES = (("range_m", "range (km)", 1e-3), ("azimuth_deg", "azimuth (deg)", 1.0), ("time_s", "time (UTC)", 1.0))
PHASES = (("before", "before correction"), ("after", "after correction"))
PANEL_W, PANEL_H = 250.0, 150.0


def density_png(counts: list[list[int]]) -> tuple[str, int]:
    """A data URI of the density image (top row = highest residual bin; log colour scale; empty bins
    transparent) and the highest count."""
    top = max((max(r) for r in counts if r), default=0)
    rows = []
    for r in reversed(counts):
        row = []
        for c in r:
            if c <= 0:
                row.append((255, 255, 255, 0))
            else:
                f = math.log1p(c) / math.log1p(top) if top > 0 else 1.0
                row.append((*ramp(VIRIDIS, f), 255))
        rows.append(row)
    return png.data_uri(png.encode_rgba(rows)), top


def _utc_hm(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%H:%M")


def _time_ticks(lo: float, hi: float) -> list[float]:
    span = hi - lo
    for step in (60, 300, 600, 900, 1800, 3600, 7200, 10800, 21600):
        if span / step <= 6:
            break
    first = math.ceil(lo / step) * step
    return [first + k * step for k in range(int((hi - first) // step) + 1)]


def channel_plot(entry: dict) -> str:
    axes = entry.get("axes") or {}
    limits = entry.get("limits") or {}
    dens = entry.get("density") or {}
    pts = entry.get("points")
    parts = []
    row = 0
    for res, rlabel, unit, rscale in RESIDUALS:
        lim = float(limits.get(res, 1.0))
        for phase, plabel in PHASES:
            for col, (ax, alabel, xscale) in enumerate(AXES):
                lo, hi = axes.get(ax, [0.0, 1.0])
                key = f"{phase}:{res}:{ax}"
                p = svg.Panel(
                    col * PANEL_W,
                    row * PANEL_H,
                    PANEL_W,
                    PANEL_H,
                    (lo * xscale, hi * xscale),
                    (-lim * rscale, lim * rscale),
                    title=f"{rlabel} ({unit}) {plabel}" if col == 0 else "",
                    xlabel=alabel if row == 3 else "",
                    key=key,
                    margin=(20, 8, 30, 50),
                )
                if pts is not None:
                    xs = [None if v is None else v * xscale for v in pts.get(ax, [])]
                    ys = [None if v is None else v * rscale for v in pts.get(f"{phase}:{res}", [])]
                    p.add(svg.points(p, xs, ys, "#1f4e79", key=key))
                elif key in dens:
                    uri, top = density_png(dens[key]["counts"])
                    p.add(svg.image(p, uri, key=key, counts_max=top))
                p.add(
                    f'<line class="zero" x1="{svg.px(p.x0)}" x2="{svg.px(p.x1)}" y1="{svg.px(p.sy(0))}" '
                    f'y2="{svg.px(p.sy(0))}"/>'
                )
                if ax == "time_s":
                    ticks = _time_ticks(lo, hi)
                    parts.append(p.render(xticks=ticks, xtick_labels=[_utc_hm(t) for t in ticks]))
                else:
                    parts.append(p.render())
            row += 1
    label = f"Residuals of {channel_key(entry)} before and after correction"
    return svg.svg(
        3 * PANEL_W, 4 * PANEL_H, "".join(parts), label, key=f"residuals:{channel_key(entry)}", cls="chart residuals"
    )


def stats_table(entry: dict, sensor_row: dict | None) -> str:
    rows = []
    stats = entry.get("stats") or {}
    for res, rlabel, unit, scale in RESIDUALS:
        for phase, plabel in PHASES:
            st = (stats.get(phase) or {}).get(res) or {}
            dens = entry.get("density") or {}
            outside = [dens[k].get("outside", 0) for k in (f"{phase}:{res}:{ax}" for ax, _, _ in AXES) if k in dens]
            rows.append(
                [
                    Cell(f"{rlabel} ({unit})", f"{res}"),
                    Cell(plabel, phase),
                    cell(st.get("n")),
                    cell(st.get("mean"), 2, scale),
                    cell(st.get("std"), 2, scale),
                    cell(st.get("rms"), 2, scale),
                    cell(max(outside)) if outside else Cell("–"),
                ]
            )
    out = table(
        f"residual-stats:{channel_key(entry)}",
        ["residual", "", "plots", "mean", "std", "RMS", "off the plot"],
        rows,
        caption=f"{entry.get('plots', 0):,} plots in used segments"
        + (f", {entry['plots_rejected']:,} in rejected segments (not drawn)" if entry.get("plots_rejected") else ""),
    )
    if sensor_row is not None:
        from htmlreport.sensors import accuracy_table

        out += accuracy_table(sensor_row)
    return out


def adsb_plot(entry: dict) -> str:
    lim = float(entry.get("limit_m") or 1.0)
    hist = entry.get("hist") or {}
    parts = []
    for col, (comp, label) in enumerate((("along_m", "along-track (m)"), ("across_m", "across-track (m)"))):
        counts = {ph: (hist.get(f"{ph}:{comp}") or {}).get("counts") or [] for ph, _ in PHASES}
        n = max((len(c) for c in counts.values()), default=0)
        if not n:
            continue
        edges = [-lim + 2 * lim * k / n for k in range(n + 1)]
        top = max((max(c) for c in counts.values() if c), default=1)
        p = svg.Panel(
            col * 330.0,
            0,
            330.0,
            190.0,
            (-lim, lim),
            (0, top * 1.08),
            title=f"radar − ADS-B {label}",
            xlabel=label,
            ylabel="plots",
            key=comp,
        )
        for ph, _ in PHASES:
            if counts[ph]:
                p.add(
                    svg.step_line(
                        p,
                        edges,
                        counts[ph],
                        "#999999" if ph == "before" else "#1f77b4",
                        key=f"{ph}:{comp}",
                        dashed=ph == "before",
                    )
                )
        p.add(
            f'<line class="zero" x1="{svg.px(p.sx(0))}" x2="{svg.px(p.sx(0))}" y1="{svg.px(p.y0)}" '
            f'y2="{svg.px(p.y1)}"/>'
        )
        parts.append(p.render())
    parts.append(svg.legend(560, 50, [("before", "#999999"), ("after", "#1f77b4")]))
    return svg.svg(
        660.0, 190.0, "".join(parts), f"{channel_key(entry)} against ADS-B", key=f"adsb-ref:{channel_key(entry)}"
    )


def adsb_table(entry: dict) -> str:
    rows = []
    for comp, label in (("along_m", "along-track"), ("across_m", "across-track")):
        for phase, plabel in PHASES:
            st = ((entry.get("stats") or {}).get(phase) or {}).get(comp) or {}
            rows.append(
                [
                    Cell(label, comp),
                    Cell(plabel, phase),
                    cell(st.get("n")),
                    cell(st.get("mean"), 2),
                    cell(st.get("std"), 2),
                    cell(st.get("rms"), 2),
                ]
            )
    return table(f"adsb-ref-stats:{channel_key(entry)}", ["radar − ADS-B (m)", "", "plots", "mean", "std", "RMS"], rows)


def render(report: dict, figures: dict | None) -> str:
    entries = (figures or {}).get("residuals") or []
    by_key = {channel_key(s): s for s in report.get("sensors") or []}
    if not entries:
        from htmlreport.sensors import accuracy_table

        acc = "".join(
            f"<h3>{escape(channel_key(s))}</h3>{accuracy_table(s)}"
            for s in report.get("sensors") or []
            if s.get("accuracy")
        )
        return section(
            "residuals",
            "Residuals",
            acc or "",
            "Per-plot residual plots need the figure data of the estimation (not part of this report"
            + ("); the report's accuracy numbers follow." if acc else ")."),
        )
    blocks = []
    for e in entries:
        key = channel_key(e)
        blocks.append(
            f'<details open class="channel" data-channel="{escape(key, quote=True)}"><summary>{escape(key)}'
            f"</summary>{figure(channel_plot(e), stats_table(e, by_key.get(key)))}</details>"
        )
    adsb = (figures or {}).get("adsb_reference") or []
    if adsb:
        blocks.append("<h3>Along- and across-track against ADS-B</h3>")
        for e in adsb:
            blocks.append(
                f'<div class="channel" data-channel="{escape(channel_key(e), quote=True)}">'
                f"<h4>{escape(channel_key(e))}</h4>{figure(adsb_plot(e), adsb_table(e))}</div>"
            )
    return section(
        "residuals",
        "Residuals",
        "".join(blocks),
        "Residual of a plot = the plot corrected (before: not corrected) less its segment’s fitted "
        "constant-velocity track, in range and azimuth. Colour: number of plots per bin, log scale. "
        "Along/across-track: radar plot less the aircraft’s ADS-B position interpolated to the plot’s time "
        "between reports at most 5 s apart, the same plots before and after (across positive to the left).",
    )
