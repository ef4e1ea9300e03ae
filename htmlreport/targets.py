"""Targets section: a sortable table per aircraft (address, Mode 3/A, plots, SSR and Mode S transponder
delays and ADS-B time bias with their 95 % bands), flags, and histograms of delays and latencies.

Flags: a transponder delay whose estimate is outside the ICAO tolerance ±0.5 µs (±74.95 m of range,
:data:`~htmlreport.common.ICAO_DELAY_TOLERANCE_M`) is flagged, “significant” when its whole 95 % band is
outside; an ADS-B time bias is an outlier when its robust z-score 0.6745 |Δt − median| / MAD over the
observable aircraft exceeds 3.5 (Iglewicz and Hoaglin).
"""

from __future__ import annotations

import statistics

from htmlreport import svg
from htmlreport.common import (
    ICAO_DELAY_TOLERANCE_M,
    LATENCY_OUTLIER_Z,
    TARGET_TERMS,
    TERMS,
    Cell,
    band,
    cell,
    figure,
    finite,
    fmt,
    is_term,
    section,
    table,
)

HIST_BINS = 30


def observable_values(targets: list[dict], name: str) -> list[float]:
    out = []
    for t in targets:
        term = t.get(name)
        if is_term(term) and term.get("observable", True) is not False:
            v = finite(term.get("estimate"))
            if v is not None:
                out.append(v)
    return out


def delay_flag(term: dict) -> int:
    """0: within tolerance; 1: estimate outside ±0.5 µs; 2: the whole 95 % band outside."""
    e = finite(term.get("estimate"))
    if e is None or term.get("observable", True) is False:
        return 0
    lo, hi = band(term)
    tol = ICAO_DELAY_TOLERANCE_M
    if lo is not None and hi is not None and (lo > tol or hi < -tol):
        return 2
    return 1 if abs(e) > tol else 0


def latency_outliers(targets: list[dict]) -> tuple[float | None, float | None]:
    """(median, MAD) of the observable ADS-B time biases."""
    v = observable_values(targets, "adsb_time_bias_s")
    if len(v) < 3:
        return None, None
    med = statistics.median(v)
    mad = statistics.median(abs(x - med) for x in v)
    return med, mad


def latency_flag(term: dict, med: float | None, mad: float | None) -> int:
    e = finite(term.get("estimate"))
    if e is None or med is None or term.get("observable", True) is False:
        return 0
    if not mad:
        return 1 if e != med else 0
    return 1 if 0.6745 * abs(e - med) / mad > LATENCY_OUTLIER_Z else 0


FLAG_TEXT = {0: "", 1: "outside ±0.5 µs", 2: "outside ±0.5 µs (significant)"}


def target_table(targets: list[dict]) -> tuple[str, dict]:
    med, mad = latency_outliers(targets)
    header = ["aircraft", "address", "Mode 3/A", "plots"]
    present = [n for n in TARGET_TERMS if any(is_term(t.get(n)) for t in targets)]
    for n in present:
        label, unit, _ = TERMS[n]
        header += [f"{label} ({unit})", "95 % band", "flag"]
    counts = {n: 0 for n in present}
    rows = []
    for t in targets:
        label = str(t.get("target", ""))
        r = [
            Cell(label, label),
            Cell(t.get("address") or "", t.get("address") or "", cls="mono"),
            Cell(t.get("mode3a") or "", t.get("mode3a") or "", cls="mono"),
            cell(t.get("plots")),
        ]
        for n in present:
            term = t.get(n)
            _, unit, scale = TERMS[n]
            if not is_term(term):
                r += [Cell("", None), Cell("", None), Cell("", 0)]
                continue
            lo, hi = band(term)
            obs = term.get("observable", True) is not False
            f = latency_flag(term, med, mad) if n == "adsb_time_bias_s" else delay_flag(term)
            counts[n] += int(f > 0)
            text = ("outlier" if f else "") if n == "adsb_time_bias_s" else FLAG_TEXT[f]
            if not obs:
                text = "not observable"
            ecell = cell(term.get("estimate"), 2, scale)
            if not obs:
                ecell.cls += " unobs"
            lo_s, hi_s = (fmt(v * scale if v is not None else None) for v in (lo, hi))
            r += [ecell, Cell(f"{lo_s} … {hi_s}", lo, cls="num"), Cell(text, f, cls="flag" if f else "")]
        rows.append(r)
    return table(
        "targets",
        header,
        rows,
        sortable=True,
        caption="Click a column heading to sort. Flags: transponder delay outside the ICAO tolerance "
        "±0.5 µs (±75 m); ADS-B time bias with a robust z-score above 3.5.",
    ), counts


def histogram(name: str, targets: list[dict]) -> tuple[str, str]:
    label, unit, scale = TERMS[name]
    v = observable_values(targets, name)
    if not v:
        return "", ""
    lo, hi = min(v), max(v)
    if name.endswith("delay_m"):
        lo, hi = min(lo, -ICAO_DELAY_TOLERANCE_M * 1.2), max(hi, ICAO_DELAY_TOLERANCE_M * 1.2)
    lo, hi = svg.padded(lo, hi, 0.02)
    edges = [lo + (hi - lo) * k / HIST_BINS for k in range(HIST_BINS + 1)]
    counts = [0] * HIST_BINS
    for x in v:
        k = min(int((x - lo) / (hi - lo) * HIST_BINS), HIST_BINS - 1)
        counts[k] += 1
    p = svg.Panel(
        0,
        0,
        380,
        200,
        (lo * scale, hi * scale),
        (0, max(counts) * 1.1),
        title=f"{label} ({unit})",
        xlabel=unit,
        ylabel="aircraft",
        key=name,
    )
    p.add(svg.histogram_bars(p, [e * scale for e in edges], counts, "#4c78a8", key=name))
    if name.endswith("delay_m"):
        for s in (-1, 1):
            x = p.sx(s * ICAO_DELAY_TOLERANCE_M)
            p.add(f'<line class="tol" x1="{svg.px(x)}" x2="{svg.px(x)}" y1="{svg.px(p.y0)}" y2="{svg.px(p.y1)}"/>')
    plot = svg.svg(380, 200, p.render(), f"Histogram of {label}", key=f"hist:{name}")
    mean = statistics.fmean(v)
    sd = statistics.pstdev(v) if len(v) > 1 else 0.0
    rows = [
        [Cell("observable aircraft"), cell(len(v))],
        [Cell(f"mean ({unit})"), cell(mean, 2, scale)],
        [Cell(f"std ({unit})"), cell(sd, 2, scale)],
        [Cell(f"min ({unit})"), cell(min(v), 2, scale)],
        [Cell(f"max ({unit})"), cell(max(v), 2, scale)],
    ]
    return plot, table(f"hist-stats:{name}", ["", "value"], rows, cls="kv")


def render(report: dict, figures: dict | None) -> str:
    targets = report.get("targets") or []
    if not targets:
        return section("targets", "Targets", '<p class="muted">The report has no aircraft rows.</p>')
    tab, flagged = target_table(targets)
    hists = []
    for n in TARGET_TERMS:
        plot, side = histogram(n, targets)
        if plot:
            hists.append(figure(plot, side))
    summary = table(
        "flag-counts",
        ["term", "flagged aircraft"],
        [[Cell(TERMS[n][0], n), cell(c)] for n, c in flagged.items()],
        cls="kv",
    )
    body = f'<div class="cols">{"".join(hists)}</div>{summary}<div class="tablebox wide">{tab}</div>'
    return section(
        "targets",
        "Targets",
        body,
        f"{len(targets):,} aircraft. A delay is the extra range of that aircraft's replies in that "
        "reply mode (fleet mean zero); an ADS-B time bias is how late its reports are stamped.",
    )
