"""Sensor section: every bias term of every sensor and channel with its 95 % band and CRLB, observability,
noise (declared, initial, estimated), and a small-multiples bar chart of all terms with error bars."""

from __future__ import annotations

from html import escape

from htmlreport import svg
from htmlreport.common import (
    SENSOR_TERMS,
    TERMS,
    Z95,
    Cell,
    band,
    cell,
    channel_key,
    digits_for,
    figure,
    finite,
    is_term,
    section,
    table,
)


def term_names(sensors: list[dict]) -> list[str]:
    """Terms present in the sensor rows, the radar terms first in their paper order."""
    names = [t for t in SENSOR_TERMS if any(is_term(s.get(t)) for s in sensors)]
    for s in sensors:
        for k, v in s.items():
            if is_term(v) and k not in names:
                names.append(k)
    return names


def colours(sensors: list[dict]) -> dict[str, str]:
    return {channel_key(s): svg.PALETTE[i % len(svg.PALETTE)] for i, s in enumerate(sensors)}


def term_panel(name: str, sensors: list[dict], colour: dict[str, str]) -> str:
    """One small multiple: the channels carrying term ``name``, bar = estimate, error bar = 95 % band, light box
    = ±1.96 CRLB sigma around the estimate."""
    label, unit, scale = TERMS.get(name, (name, "", 1.0))
    rows = [s for s in sensors if is_term(s.get(name))]
    vals = [0.0]
    for s in rows:
        t = s[name]
        e = finite(t.get("estimate"))
        lo, hi = band(t)
        c = finite(t.get("crlb_sigma"))
        vals += [v * scale for v in (e, lo, hi) if v is not None]
        if e is not None and c is not None:
            vals += [(e - Z95 * c) * scale, (e + Z95 * c) * scale]
    n = max(len(rows), 1)
    width = max(200.0, 70.0 + 30.0 * n)
    height = 230.0
    p = svg.Panel(
        0,
        0,
        width,
        height,
        (0, n),
        svg.padded(min(vals), max(vals), zero=True),
        title=f"{label} ({unit})",
        key=name,
        margin=(22, 6, 62, 56),
    )
    bw = min(18.0, (p.x1 - p.x0) / n * 0.6)
    p.add(f'<line class="zero" x1="{svg.px(p.x0)}" x2="{svg.px(p.x1)}" y1="{svg.px(p.sy(0))}" y2="{svg.px(p.sy(0))}"/>')
    labels = []
    for i, s in enumerate(rows):
        t = s[name]
        e = finite(t.get("estimate"))
        lo, hi = band(t)
        c = finite(t.get("crlb_sigma"))
        xc = p.sx(i + 0.5)
        key = f"{channel_key(s)}:{name}"
        obs = t.get("observable", True) is not False
        tip = (
            f"{channel_key(s)} {label}: {svg.tick_label((e or 0) * scale)} {unit}, 95 % band "
            f"[{svg.tick_label((lo or 0) * scale)}, {svg.tick_label((hi or 0) * scale)}]"
            + ("" if obs else " (not observable)")
            + (" (reference)" if t.get("reference") else "")
        )
        p.add(
            svg.bar_with_band(
                p,
                xc,
                bw,
                e,
                lo,
                hi,
                scale,
                colour[channel_key(s)],
                key,
                extra_lo=None if c is None or e is None else e - Z95 * c,
                extra_hi=None if c is None or e is None else e + Z95 * c,
                muted=not obs,
                tip=tip,
            )
        )
        if not obs or t.get("reference"):
            p.add(
                f'<text class="flagtxt" x="{svg.px(xc)}" y="{svg.px(p.y0 + 10)}" text-anchor="middle">'
                f"{'ref' if t.get('reference') else 'n/o'}</text>"
            )
        labels.append(channel_key(s))
    ticks = [i + 0.5 for i in range(len(rows))]
    body = p.render(xticks=ticks, xtick_labels=labels, rotate=True)
    return svg.svg(width, height, body, f"{label} of every channel", key=f"terms:{name}", cls="chart small")


def matrix_table(sensors: list[dict], names: list[str]) -> str:
    """Channels × terms: estimate and 95 % half-width in display units (the numbers of the small multiples)."""
    header = ["sensor/channel"] + [f"{TERMS.get(n, (n, '', 1))[0]} ({TERMS.get(n, (n, '', 1))[1]})" for n in names]
    rows = []
    for s in sensors:
        r = [Cell(channel_key(s), channel_key(s))]
        for n in names:
            t = s.get(n)
            if not is_term(t):
                r.append(Cell("", None))
                continue
            _, unit, scale = TERMS.get(n, (n, "", 1.0))
            e = finite(t.get("estimate"))
            lo, hi = band(t)
            d = digits_for(unit)
            if e is None:
                r.append(Cell("–"))
                continue
            half = (hi - lo) / 2 if lo is not None and hi is not None else None
            text = f"{e * scale:.{d}f}" + (f" ± {half * scale:.{d}f}" if half is not None else "")
            cls = "num" + ("" if t.get("observable", True) is not False else " unobs")
            r.append(Cell(text, e, cls))
        rows.append(r)
    return table("terms-matrix", header, rows, sortable=True, caption="Estimate ± 95 % half-width (display units)")


def channel_table(s: dict, names: list[str]) -> str:
    rows = []
    for n in names:
        t = s.get(n)
        if not is_term(t):
            continue
        label, unit, scale = TERMS.get(n, (n, "", 1.0))
        d = digits_for(unit)
        lo, hi = band(t)
        sig, crlb = finite(t.get("sigma")), finite(t.get("crlb_sigma"))
        ratio = sig / crlb if sig is not None and crlb else None
        obs = t.get("observable", True) is not False
        rows.append(
            [
                Cell(label, n),
                Cell(unit),
                cell(t.get("estimate"), d, scale),
                cell(sig, d, scale),
                cell(lo, d, scale),
                cell(hi, d, scale),
                cell(crlb, d, scale),
                cell(ratio, 2),
                Cell("reference" if t.get("reference") else ("yes" if obs else "no"), cls="" if obs else "flag"),
            ]
        )
    return table(
        f"channel:{channel_key(s)}",
        ["term", "unit", "estimate", "σ", "95 % low", "95 % high", "CRLB σ", "σ / CRLB", "observable"],
        rows,
    )


def noise_table(s: dict, figures: dict | None) -> str:
    key = channel_key(s)
    fnoise = (((figures or {}).get("sites") or {}).get("noise") or {}).get(key) or {}
    rows = []
    est = s.get("noise") or {}
    for coord, unit, scale in (("range_m", "m", 1.0), ("azimuth_deg", "mdeg", 1e3)):
        if coord not in est and not fnoise:
            continue
        dec = (fnoise.get("declared") or {}).get(coord)
        ini = (fnoise.get("initial") or {}).get(coord)
        rows.append(
            [
                Cell(f"{coord.split('_')[0]} ({unit})"),
                cell(dec, 2, scale),
                cell(ini, 2, scale),
                cell(est.get(coord), 2, scale),
            ]
        )
    if not rows:
        extra = [(k, v) for k, v in s.items() if k in ("noise_scale", "noise_m", "fleet_spread_s")]
        if not extra:
            return ""
        return table(f"noise:{key}", ["noise", "value"], [[Cell(k), cell(v, 4)] for k, v in extra])
    return table(
        f"noise:{key}",
        ["noise 1σ", "declared", "initial (2nd differences)", "estimated"],
        rows,
        caption="Measurement noise",
    )


def other_table(s: dict) -> str:
    """Scalars of the row not shown elsewhere (χ²/dof, time reference, noise scales, cells, ...)."""
    skip = {"sensor", "channel", "plots", "plots_used", "targets", "plots_excluded", "noise", "accuracy"}
    rows = []
    for k, v in s.items():
        if k in skip or is_term(v) or isinstance(v, (dict, list)):
            continue
        rows.append([Cell(k), cell(v, 4) if isinstance(v, (int, float)) and not isinstance(v, bool) else Cell(str(v))])
    rows = [
        [Cell("plots"), cell(s.get("plots"))],
        [Cell("plots used"), cell(s.get("plots_used"))],
        [Cell("aircraft"), cell(s.get("targets"))],
    ] + rows
    return table(f"other:{channel_key(s)}", ["item", "value"], rows, cls="kv")


def _accuracy_rows(reference: str, key: str, blocks: dict) -> list[list[Cell]]:
    rows = []
    for phase in ("before_correction", "after_correction"):
        a = blocks.get(phase)
        if not isinstance(a, dict):
            continue
        for k, v in a.items():
            if isinstance(v, dict):
                rows.append(
                    [
                        Cell(reference, key),
                        Cell(phase.replace("_", " "), phase),
                        Cell(k, k),
                        cell(a.get("plots")),
                        cell(v.get("mean"), 4),
                        cell(v.get("rms"), 4),
                    ]
                )
    return rows


def accuracy_table(s: dict) -> str:
    """The row's ``accuracy``: radar plot − fused reference and − ADS-B, before and after correction."""
    acc = s.get("accuracy")
    if not isinstance(acc, dict):
        return ""
    rows = _accuracy_rows("fused reference", "fused", acc)
    caption = "Accuracy (from the report): radar plot − reference"
    adsb = acc.get("adsb_reference")
    if isinstance(adsb, dict):
        rows += _accuracy_rows("ADS-B", "adsb_reference", adsb)
        if not adsb.get("plots"):
            caption += "; no plot of this channel has an ADS-B reference"
    if not rows:
        return ""
    return table(
        f"accuracy:{channel_key(s)}", ["reference", "", "residual", "plots", "mean", "RMS"], rows, caption=caption
    )


def render(report: dict, figures: dict | None) -> str:
    sensors = report.get("sensors") or []
    if not sensors:
        return section("sensors", "Sensor biases", '<p class="muted">The report has no sensor rows.</p>')
    names = term_names(sensors)
    colour = colours(sensors)
    panels = "".join(term_panel(n, sensors, colour) for n in names)
    chart = figure(
        f'<div class="multiples">{panels}</div>',
        matrix_table(sensors, names),
        "Bars: estimate; error bars: 95 % band; light boxes: ±1.96 CRLB σ around the estimate; "
        "grey bars: not observable; “ref”: fixed by the time reference.",
        cls="wide",
    )
    cards = []
    for s in sensors:
        key = channel_key(s)
        cards.append(
            f'<div class="card" data-channel="{escape(key, quote=True)}">'
            f'<h3><span class="sw" style="background:{colour[key]}"></span>{escape(key)}</h3>'
            f'{channel_table(s, names)}<div class="cols">{noise_table(s, figures)}{other_table(s)}'
            f"{accuracy_table(s)}</div></div>"
        )
    return section(
        "sensors",
        "Sensor biases",
        chart + "".join(cards),
        "Every term of every virtual sensor (radar channel, ADS-B, WAM) with its 95 % band and its "
        "Cramér–Rao bound; σ / CRLB near 1 means the estimate is as precise as the data allow.",
    )
