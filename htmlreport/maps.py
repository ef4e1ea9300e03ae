"""Map section: sensor sites, coverage outline of each radar channel, aircraft tracks coloured by the segments
used, and the WAM cell grid coloured by ΔX, ΔY and their sigma.

Projection: equirectangular about the centre of what is drawn, x = (λ − λ₀) cos φ₀, y = φ − φ₀ (degrees),
scaled uniformly; within a few hundred kilometres this is what an operator expects from a map, and the map
carries it as ``data-proj="φ₀ λ₀ k cx cy"`` (pixel = (cx + k (λ − λ₀) cos φ₀, cy − k (φ − φ₀))).
"""

from __future__ import annotations

import math
from html import escape

from htmlreport import svg
from htmlreport.common import (
    DIVERGING,
    VIRIDIS,
    Cell,
    cell,
    channel_key,
    figure,
    finite,
    hex_colour,
    ramp,
    section,
    table,
)

STATUS_CLASS = ("used", "rejected", "outside")
STATUS_COLOUR = {"used": "#1f77b4", "rejected": "#d62728", "outside": "#b0b0b0"}


class Projection:
    def __init__(self, lats: list[float], lons: list[float], width: float, height: float, pad: float = 24.0):
        lat0 = (min(lats) + max(lats)) / 2
        lon0 = (min(lons) + max(lons)) / 2
        self.c = math.cos(math.radians(lat0))
        w_deg = max((max(lons) - min(lons)) * self.c, 1e-3)
        h_deg = max(max(lats) - min(lats), 1e-3)
        self.k = min((width - 2 * pad) / w_deg, (height - 2 * pad) / h_deg)
        self.lat0, self.lon0, self.cx, self.cy = lat0, lon0, width / 2, height / 2

    def __call__(self, lat: float, lon: float) -> tuple[float, float]:
        return self.cx + self.k * (lon - self.lon0) * self.c, self.cy - self.k * (lat - self.lat0)

    def attr(self) -> str:
        return " ".join(svg.num(v) for v in (self.lat0, self.lon0, self.k, self.cx, self.cy))

    def scalebar(self, height: float) -> str:
        km_per_px = 111.32 / self.k
        target = km_per_px * 120
        step = 10 ** math.floor(math.log10(target))
        length = max(m * step for m in (1, 2, 5) if m * step <= target)
        w = length / km_per_px
        y = height - 12
        return (
            f'<path class="scalebar" d="M12 {svg.px(y)}h{svg.px(w)}"/>'
            f'<text class="tick" x="12" y="{svg.px(y - 4)}">'
            f"{length:g} km</text>"
        )


def sites_of(report: dict, figures: dict | None) -> list[dict]:
    """Radar sites from the figure data, else from the report's ``recording.sensors``."""
    radars = ((figures or {}).get("sites") or {}).get("radars")
    if radars:
        return [dict(r, kind="radar") for r in radars]
    sensors = ((report.get("recording") or {}).get("sensors")) or []
    return [s for s in sensors if finite(s.get("lat_deg")) is not None and finite(s.get("lon_deg")) is not None]


def cell_geometry(report: dict, figures: dict | None) -> list[dict]:
    """Cells with corners: from the figure data, else squares about the report's cell centres (size from the
    report's WAM sensors, else the closest spacing of the centres)."""
    cells = report.get("cells") or []
    outlines = {(c["sensor"], tuple(c["cell"])): c for c in (figures or {}).get("cells") or []}
    sizes = {
        s.get("id"): s.get("cell_size_m")
        for s in ((report.get("recording") or {}).get("sensors") or [])
        if s.get("kind") == "wam"
    }
    out = []
    for c in cells:
        o = outlines.get((c.get("sensor"), tuple(c.get("cell") or ())))
        lat, lon = finite(c.get("center_lat_deg")), finite(c.get("center_lon_deg"))
        if o is not None:
            corners = list(zip(o["lat"], o["lon"], strict=True))
        elif lat is not None and lon is not None:
            size = finite(sizes.get(c.get("sensor"))) or _spacing_m(cells)
            dlat = size / 2 / 111_320.0
            dlon = dlat / max(math.cos(math.radians(lat)), 1e-6)
            corners = [
                (lat - dlat, lon - dlon),
                (lat - dlat, lon + dlon),
                (lat + dlat, lon + dlon),
                (lat + dlat, lon - dlon),
            ]
        else:
            continue
        out.append({"row": c, "corners": corners})
    return out


def _spacing_m(cells: list[dict]) -> float:
    lats = sorted({round(float(c.get("center_lat_deg") or 0), 6) for c in cells})
    d = [b - a for a, b in zip(lats, lats[1:], strict=False) if b - a > 1e-6]
    return min(d) * 111_320.0 if d else 20_000.0


def main_map(report: dict, figures: dict | None, sites: list[dict], colour: dict[str, str]) -> str:
    W, H = 760.0, 620.0
    cov = (figures or {}).get("coverage") or []
    tracks = ((figures or {}).get("tracks") or {}).get("tracks") or []
    lats = [s["lat_deg"] for s in sites]
    lons = [s["lon_deg"] for s in sites]
    for c in cov:
        lats += [v for v in c["lat"] if v is not None]
        lons += [v for v in c["lon"] if v is not None]
    for t in tracks:
        lats += [v for v in t["lat"][::10] if v is not None]
        lons += [v for v in t["lon"][::10] if v is not None]
    cells = cell_geometry(report, figures)
    for c in cells:
        lats += [a for a, _ in c["corners"]]
        lons += [b for _, b in c["corners"]]
    if not lats:
        return ""
    pr = Projection(lats, lons, W, H)
    parts = [f'<g class="map" data-proj="{pr.attr()}">', f'<rect class="sea" x="0" y="0" width="{W}" height="{H}"/>']
    for c in cells:
        d = "M" + "L".join(f"{svg.px(x)} {svg.px(y)}" for x, y in (pr(a, b) for a, b in c["corners"])) + "Z"
        parts.append(f'<path class="cellgrid" d="{d}"/>')
    for c in cov:
        key = channel_key(c)
        pts = [pr(a, b) for a, b in zip(c["lat"], c["lon"], strict=True) if a is not None and b is not None]
        d = "M" + "L".join(f"{svg.px(x)} {svg.px(y)}" for x, y in pts) + "Z"
        parts.append(
            f'<path class="coverage" data-key="{escape(key, quote=True)}" '
            f'stroke="{colour.get(key, "#555")}" d="{d}">'
            f"<title>coverage of {escape(key)} (99th percentile range per 5° sector)</title></path>"
        )
    by_status: dict[int, list[str]] = {0: [], 1: [], 2: []}
    vertices = {0: 0, 1: 0, 2: 0}
    for t in tracks:
        runs = []
        prev = None
        for a, b, s in zip(t["lat"], t["lon"], t["status"], strict=True):
            if a is None or b is None:
                continue
            x, y = pr(a, b)
            if s != prev:
                if runs and prev is not None:
                    runs[-1][1].append((x, y))  # join the runs
                runs.append((s, [(x, y)]))
                prev = s
            else:
                runs[-1][1].append((x, y))
            vertices[s] += 1
        for s, pts in runs:
            if len(pts) > 1:
                by_status[s].append("M" + "L".join(f"{svg.px(x)} {svg.px(y)}" for x, y in pts))
    for s, paths in by_status.items():
        if paths:
            parts.append(f'<path class="trk {STATUS_CLASS[s]}" data-vertices="{vertices[s]}" d="{"".join(paths)}"/>')
    for s in sites:
        x, y = pr(s["lat_deg"], s["lon_deg"])
        parts.append(
            f'<g class="site" data-id="{escape(str(s.get("id")), quote=True)}" '
            f'data-lat="{svg.num(s["lat_deg"])}" '
            f'data-lon="{svg.num(s["lon_deg"])}"><path d="M{svg.px(x)} {svg.px(y - 7)}l6 11h-12z"/>'
            f'<text x="{svg.px(x + 8)}" y="{svg.px(y + 4)}">{escape(str(s.get("id")))}</text></g>'
        )
    parts.append(pr.scalebar(H))
    legend = (
        [
            ("segment used", STATUS_COLOUR["used"]),
            ("segment rejected (misfit)", STATUS_COLOUR["rejected"]),
            ("outside segments", STATUS_COLOUR["outside"]),
        ]
        if tracks
        else []
    )
    legend += [(f"coverage {channel_key(c)}", colour.get(channel_key(c), "#555")) for c in cov]
    parts.append(svg.legend(W - 190, 20, legend))
    parts.append("</g>")
    return svg.svg(W, H, "".join(parts), "Map of sites, coverage and tracks", key="map", cls="chart map")


def cell_maps(report: dict, figures: dict | None) -> str:
    cells = cell_geometry(report, figures)
    if not cells:
        return ""
    lats = [a for c in cells for a, _ in c["corners"]]
    lons = [b for c in cells for _, b in c["corners"]]
    W, H = 330.0, 300.0
    out = []
    for name, label in (("x_bias_m", "ΔX (m)"), ("y_bias_m", "ΔY (m)"), ("sigma", "σ of ΔX, ΔY (max, m)")):
        pr = Projection(lats, lons, W, H - 30, pad=12)
        vals = []
        for c in cells:
            r = c["row"]
            if name == "sigma":
                v = max([finite((r.get(k) or {}).get("sigma")) or 0.0 for k in ("x_bias_m", "y_bias_m")])
            else:
                v = finite((r.get(name) or {}).get("estimate"))
            vals.append(v)
        top = max([abs(v) for v in vals if v is not None] or [1.0]) or 1.0
        parts = [f'<g class="map" data-proj="{pr.attr()}">']
        for c, v in zip(cells, vals, strict=True):
            r = c["row"]
            if v is None:
                fill = "#dddddd"
            elif name == "sigma":
                fill = hex_colour(ramp(VIRIDIS, v / top))
            else:
                fill = hex_colour(ramp(DIVERGING, 0.5 + 0.5 * v / top))
            d = "M" + "L".join(f"{svg.px(x)} {svg.px(y)}" for x, y in (pr(a, b) for a, b in c["corners"])) + "Z"
            tx, ty = r.get("x_bias_m") or {}, r.get("y_bias_m") or {}
            tip = (
                f"{r.get('sensor')} cell {r.get('cell')}: ΔX {svg.tick_label(tx.get('estimate') or 0)} ± "
                f"{svg.tick_label(tx.get('sigma') or 0)} m, ΔY {svg.tick_label(ty.get('estimate') or 0)} ± "
                f"{svg.tick_label(ty.get('sigma') or 0)} m, {r.get('plots')} reports"
            )
            ij = r.get("cell") or [0, 0]
            parts.append(
                f'<path class="cell" data-cell="{escape(str(r.get("sensor")), quote=True)}:{ij[0]}:{ij[1]}" '
                f'data-value="{svg.num(v) if v is not None else ""}" fill="{fill}" '
                f'd="{d}"><title>{escape(tip)}</title></path>'
            )
        parts.append("</g>")
        lo_lab = "0" if name == "sigma" else f"−{top:.3g}"
        stops = VIRIDIS if name == "sigma" else DIVERGING
        grad = "".join(
            f'<rect x="{svg.px(12 + 20 * i)}" y="{H - 22}" width="20" height="8" '
            f'fill="{hex_colour(ramp(stops, i / 9))}"/>'
            for i in range(10)
        )
        parts.append(
            f'<text class="ptitle" x="12" y="14">{escape(label)}</text>{grad}'
            f'<text class="tick" x="12" y="{H - 4}">{lo_lab}</text>'
            f'<text class="tick" x="212" y="{H - 4}" text-anchor="end">{top:.3g}</text>'
        )
        out.append(svg.svg(W, H, "".join(parts), f"WAM cells: {label}", key=f"cells:{name}", cls="chart cellmap"))
    return "".join(out)


def sites_table(sites: list[dict]) -> str:
    rows = [
        [
            Cell(str(s.get("id")), str(s.get("id"))),
            Cell(str(s.get("kind", "radar"))),
            cell(s.get("lat_deg"), 4),
            cell(s.get("lon_deg"), 4),
            cell(s.get("alt_m"), 0),
            Cell(", ".join(s.get("channels") or [])),
            cell(s.get("rotation_period_s"), 2),
        ]
        for s in sites
    ]
    return table("sites", ["site", "kind", "lat (°)", "lon (°)", "alt (m)", "channels", "period (s)"], rows)


def coverage_table(figures: dict | None) -> str:
    cov = (figures or {}).get("coverage") or []
    if not cov:
        return ""
    rows = []
    for c in cov:
        r = [v for v, n in zip(c["range_p99_m"], c["counts"], strict=True) if n and v is not None]
        rows.append(
            [
                Cell(channel_key(c), channel_key(c)),
                cell(sum(c["counts"])),
                cell(sum(1 for n in c["counts"] if n)),
                cell(max(r) if r else None, 1, 1e-3),
                cell(sorted(r)[len(r) // 2] if r else None, 1, 1e-3),
            ]
        )
    return table(
        "coverage",
        ["channel", "plots", "5° sectors with plots", "max p99 range (km)", "median p99 range (km)"],
        rows,
        caption="Coverage",
    )


def tracks_table(figures: dict | None) -> str:
    tr = (figures or {}).get("tracks") or {}
    tracks = tr.get("tracks") or []
    if not tracks:
        return ""
    counts = [0, 0, 0]
    for t in tracks:
        for s in t["status"]:
            counts[s] += 1
    labels = ("in used segments", "in rejected segments", "outside segments")
    rows = [[Cell(lab), cell(n)] for lab, n in zip(labels, counts, strict=True)]
    return table(
        "tracks",
        ["track vertices", "count"],
        rows,
        caption=f"{len(tracks):,} tracks, mean position per {tr.get('bin_s', 0):.0f} s",
    )


def cells_table(report: dict) -> str:
    cells = report.get("cells") or []
    if not cells:
        return ""
    rows = []
    for c in cells:
        ij = c.get("cell") or [None, None]
        tx, ty = c.get("x_bias_m") or {}, c.get("y_bias_m") or {}
        rows.append(
            [
                Cell(str(c.get("sensor"))),
                cell(ij[0]),
                cell(ij[1]),
                cell(c.get("center_lat_deg"), 4),
                cell(c.get("center_lon_deg"), 4),
                cell(c.get("plots")),
                cell(tx.get("estimate"), 1),
                cell(tx.get("sigma"), 1),
                cell(ty.get("estimate"), 1),
                cell(ty.get("sigma"), 1),
            ]
        )
    return (
        '<details class="tablebox"><summary>WAM cells table</summary>'
        + table(
            "cells",
            ["sensor", "i", "j", "lat", "lon", "reports", "ΔX (m)", "σ ΔX", "ΔY (m)", "σ ΔY"],
            rows,
            sortable=True,
        )
        + "</details>"
    )


def render(report: dict, figures: dict | None) -> str:
    from htmlreport.sensors import colours

    sites = sites_of(report, figures)
    colour = colours(report.get("sensors") or [])
    m = main_map(report, figures, sites, colour)
    cm = cell_maps(report, figures)
    if not m and not cm:
        return section(
            "map",
            "Map",
            '<p class="muted">No site positions or cells in this report (the figure data '
            "of the estimation adds sites, coverage and tracks).</p>",
        )
    note = "" if figures else ('<p class="muted">Coverage and tracks need the figure data of the estimation.</p>')
    body = figure(m, sites_table(sites) + coverage_table(figures) + tracks_table(figures)) if m else ""
    if cm:
        body += figure(f'<div class="multiples">{cm}</div>', cells_table(report), cls="wide")
    return section("map", "Map", note + body)
