"""Shared pieces of the report sections: term names and display units, number formatting, tables, colours."""

from __future__ import annotations

import math
from collections.abc import Sequence
from html import escape
from typing import Any

from htmlreport.svg import num

Z95 = 1.959963984540054

TERMS: dict[str, tuple[str, str, float]] = {
    "range_bias_m": ("Range bias", "m", 1.0),
    "range_gain": ("Range gain", "ppm", 1e6),
    "azimuth_bias_deg": ("Azimuth bias", "mdeg", 1e3),
    "eccentricity_sin_deg": ("Eccentricity (sin)", "mdeg", 1e3),
    "eccentricity_cos_deg": ("Eccentricity (cos)", "mdeg", 1e3),
    "time_bias_s": ("Time bias", "ms", 1e3),
    "ssr_transponder_delay_m": ("SSR transponder delay", "m", 1.0),
    "modes_transponder_delay_m": ("Mode S transponder delay", "m", 1.0),
    "adsb_time_bias_s": ("ADS-B time bias", "ms", 1e3),
    "x_bias_m": ("ΔX (east)", "m", 1.0),
    "y_bias_m": ("ΔY (north)", "m", 1.0),
}
"""Report term name → (label, display unit, display value per report unit)."""

SENSOR_TERMS = (
    "range_bias_m",
    "range_gain",
    "azimuth_bias_deg",
    "eccentricity_sin_deg",
    "eccentricity_cos_deg",
    "time_bias_s",
)
TARGET_TERMS = ("ssr_transponder_delay_m", "modes_transponder_delay_m", "adsb_time_bias_s")

ICAO_DELAY_TOLERANCE_M = 74.9481145
"""ICAO Annex 10 transponder reply delay tolerance ±0.5 µs as a range error: 0.5 µs · c / 2."""
LATENCY_OUTLIER_Z = 3.5
"""Robust z-score (0.6745 |x − median| / MAD, Iglewicz–Hoaglin) above which an ADS-B latency is an outlier."""


def is_term(v: Any) -> bool:
    return isinstance(v, dict) and "estimate" in v


def band(t: dict) -> tuple[float | None, float | None]:
    """95 % band of a term: its ``ci95``, else estimate ± 1.96 sigma."""
    ci = t.get("ci95")
    if isinstance(ci, (list, tuple)) and len(ci) == 2 and all(isinstance(v, (int, float)) for v in ci):
        return float(ci[0]), float(ci[1])
    e, s = t.get("estimate"), t.get("sigma")
    if isinstance(e, (int, float)) and isinstance(s, (int, float)):
        return e - Z95 * s, e + Z95 * s
    return None, None


def finite(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def fmt(v: Any, digits: int = 2) -> str:
    """A number for display (fixed decimals; thousands separators for large integers)."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        if abs(v) >= 1e9:
            return f"{v:.{max(digits, 2)}e}"
        if abs(v) < 0.5 * 10**-digits:
            v = 0.0
        return f"{v:,.{digits}f}"
    return escape(str(v))


def digits_for(unit: str) -> int:
    return {"m": 2, "ppm": 1, "mdeg": 2, "ms": 2, "s": 3, "deg": 4}.get(unit, 3)


class Cell:
    """One table cell: display text (HTML-escaped here), the raw number behind it, a CSS class."""

    def __init__(self, text: Any, value: Any = None, cls: str = "", raw_html: bool = False, title: str = ""):
        self.html = text if raw_html else fmt(text) if not isinstance(text, str) else escape(text)
        self.value, self.cls, self.title = value, cls, title

    def render(self, tag: str = "td") -> str:
        a = ""
        v = self.value
        if v is not None:
            text = str(int(v)) if isinstance(v, (bool, int)) else num(v) if isinstance(v, float) else str(v)
            a += f' data-value="{escape(text, quote=True)}"'
        if self.cls:
            a += f' class="{self.cls}"'
        if self.title:
            a += f' title="{escape(self.title, quote=True)}"'
        return f"<{tag}{a}>{self.html}</{tag}>"


def cell(v: Any, digits: int = 2, scale: float = 1.0, cls: str = "num") -> Cell:
    """A numeric cell: ``v`` (report units) shown times ``scale``; data-value keeps ``v`` itself."""
    f = finite(v)
    if f is None:
        return Cell("–", None, cls)
    if isinstance(v, int) and scale == 1.0:
        return Cell(v, v, cls)
    return Cell(fmt(f * scale, digits), f, cls)


def table(
    key: str,
    header: Sequence[str],
    rows: Sequence[Sequence[Cell | Any]],
    sortable: bool = False,
    caption: str = "",
    cls: str = "numbers",
) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = []
    for r in rows:
        cells = [c if isinstance(c, Cell) else Cell(c) for c in r]
        body.append("<tr>" + "".join(c.render() for c in cells) + "</tr>")
    cap = f"<caption>{escape(caption)}</caption>" if caption else ""
    return (
        f'<table class="{cls}{" sortable" if sortable else ""}" data-table="{escape(key, quote=True)}">{cap}'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    )


def kv_table(key: str, items: dict, caption: str = "") -> str:
    """A two-column table of a JSON object (nested objects as compact JSON text)."""
    import json

    rows = []
    for k, v in items.items():
        if isinstance(v, (dict, list)):
            rows.append([Cell(str(k)), Cell(json.dumps(v, sort_keys=True), cls="mono")])
        else:
            shown = fmt(v) if not isinstance(v, str) else v
            rows.append([Cell(str(k)), Cell(shown, v if isinstance(v, (int, float)) else None)])
    return table(key, ["key", "value"], rows, caption=caption, cls="kv")


def channel_key(s: dict) -> str:
    return f"{s.get('sensor', '?')}/{s.get('channel', '?')}"


def radar_channels(report: dict) -> list[dict]:
    return [s for s in report.get("sensors") or [] if s.get("channel") in ("psr", "ssr", "modes")]


VIRIDIS = ((68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37))
DIVERGING = ((33, 102, 172), (146, 197, 222), (247, 247, 247), (244, 165, 130), (178, 24, 43))


def ramp(stops: Sequence[tuple[int, int, int]], f: float) -> tuple[int, int, int]:
    """Colour at fraction ``f`` in [0, 1] of a piecewise-linear ramp through ``stops``."""
    f = min(max(f, 0.0), 1.0) * (len(stops) - 1)
    i = min(int(f), len(stops) - 2)
    t = f - i
    a, b = stops[i], stops[i + 1]
    return tuple(int(round(a[k] + (b[k] - a[k]) * t)) for k in range(3))


def hex_colour(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def section(sid: str, title: str, body: str, intro: str = "") -> str:
    p = f'<p class="intro">{intro}</p>' if intro else ""
    return f'<section id="{sid}" data-section="{sid}"><h2>{escape(title)}</h2>{p}{body}</section>'


def figure(plot: str, tables: str, caption: str = "", cls: str = "") -> str:
    """A plot with the table of the numbers behind it beside it."""
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f'<figure class="pair {cls}"><div class="plot">{plot}</div><div class="side">{tables}</div>{cap}</figure>'
