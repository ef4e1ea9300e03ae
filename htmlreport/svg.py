"""Inline SVG primitives of the report: scales, axes, bars with error bars, lines, points, histograms, images.

Every panel is a ``<g class="panel">`` that carries its value-to-pixel maps as
``data-x-scale="v0 p0 v1 p1"`` and ``data-y-scale="v0 p0 v1 p1"`` (linear maps; ``log`` suffix for a log
axis), and every mark that stands for a number carries that number (``data-value``, ``data-lo``,
``data-hi``, ``data-count``) in the units of the JSON it came from, so a reader (or a test) can check each
drawn shape against its number. No ``xmlns``: inline SVG in HTML needs none, and the page then holds no
URL at all.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from html import escape

FONT = 11
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
"""Categorical colours (one per channel, cycling)."""


def num(v: float) -> str:
    """Shortest exact text of a float for attributes (round-trips)."""
    return repr(float(v))


def px(v: float) -> str:
    """Pixel coordinate text (0.01 px)."""
    return f"{v:.2f}".rstrip("0").rstrip(".") if math.isfinite(v) else "0"


def attr(**kw) -> str:
    out = []
    for k, v in kw.items():
        if v is None:
            continue
        out.append(f'{k.rstrip("_").replace("_", "-")}="{escape(str(v), quote=True)}"')
    return " ".join(out)


class Scale:
    """Linear (or log10) map of values [v0, v1] to pixels [p0, p1]."""

    def __init__(self, v0: float, v1: float, p0: float, p1: float, log: bool = False):
        if log:
            v0, v1 = max(v0, 1e-300), max(v1, 1e-300)
        if not (math.isfinite(v0) and math.isfinite(v1)) or v0 == v1:
            v0, v1 = (v0 - 1.0, v0 + 1.0) if math.isfinite(v0) else (0.0, 1.0)
        self.v0, self.v1, self.p0, self.p1, self.log = v0, v1, p0, p1, log

    def _t(self, v: float) -> float:
        return math.log10(max(v, 1e-300)) if self.log else v

    def __call__(self, v: float) -> float:
        a, b = self._t(self.v0), self._t(self.v1)
        return self.p0 + (self._t(v) - a) * (self.p1 - self.p0) / (b - a)

    def clamp(self, v: float) -> float:
        lo, hi = sorted((self.p0, self.p1))
        return min(max(self(v), lo), hi)

    def attr(self) -> str:
        s = f"{num(self.v0)} {num(self.p0)} {num(self.v1)} {num(self.p1)}"
        return s + " log" if self.log else s

    def ticks(self, n: int = 5) -> list[float]:
        if self.log:
            a, b = math.floor(math.log10(self.v0)), math.ceil(math.log10(self.v1))
            return [10.0**k for k in range(a, b + 1) if self.v0 <= 10.0**k <= self.v1]
        return nice_ticks(self.v0, self.v1, n)


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values within [lo, hi]."""
    if hi < lo:
        lo, hi = hi, lo
    span = hi - lo
    if span <= 0 or not math.isfinite(span):
        return [lo]
    raw = span / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step - 1e-9) * step
    out = []
    k = 0
    while first + k * step <= hi + 1e-9 * span:
        out.append(round(first + k * step, 12))
        k += 1
    return out


def padded(lo: float, hi: float, frac: float = 0.08, zero: bool = False) -> tuple[float, float]:
    """[lo, hi] widened by ``frac`` of its span on both ends (to include 0 when ``zero``)."""
    if zero:
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return (-1.0, 1.0)
    if hi <= lo:
        d = abs(lo) * 0.1 or 1.0
        return lo - d, hi + d
    d = (hi - lo) * frac
    return lo - d, hi + d


def tick_label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.3g}"
    return f"{v:.6g}"


class Panel:
    """One plot area of ``width`` × ``height`` px at (x, y) in its SVG, with margins for the axes."""

    def __init__(
        self,
        x: float,
        y: float,
        width: float,
        height: float,
        xscale: tuple,
        yscale: tuple,
        title: str = "",
        xlabel: str = "",
        ylabel: str = "",
        key: str = "",
        xlog=False,
        ylog=False,
        margin=(34, 8, 30, 52),
    ):
        top, right, bottom, left = margin
        self.x0, self.x1 = x + left, x + width - right
        self.y0, self.y1 = y + top, y + height - bottom
        self.sx = Scale(xscale[0], xscale[1], self.x0, self.x1, log=xlog)
        self.sy = Scale(yscale[0], yscale[1], self.y1, self.y0, log=ylog)
        self.title, self.xlabel, self.ylabel, self.key = title, xlabel, ylabel, key
        self.x, self.y, self.width, self.height = x, y, width, height
        self.parts: list[str] = []

    def add(self, s: str) -> None:
        self.parts.append(s)

    def axes(
        self,
        xticks: Sequence[float] | None = None,
        yticks: Sequence[float] | None = None,
        xtick_labels: Sequence[str] | None = None,
        xfmt=tick_label,
        yfmt=tick_label,
        grid=True,
        rotate: bool = False,
    ) -> str:
        out = [
            f'<rect class="frame" x="{px(self.x0)}" y="{px(self.y0)}" width="{px(self.x1 - self.x0)}" '
            f'height="{px(self.y1 - self.y0)}"/>'
        ]
        yt = self.sy.ticks() if yticks is None else yticks
        for v in yt:
            p = self.sy(v)
            if grid:
                out.append(f'<line class="grid" x1="{px(self.x0)}" x2="{px(self.x1)}" y1="{px(p)}" y2="{px(p)}"/>')
            out.append(
                f'<text class="tick" x="{px(self.x0 - 4)}" y="{px(p + 3.5)}" text-anchor="end">{escape(yfmt(v))}</text>'
            )
        xt = self.sx.ticks() if xticks is None else xticks
        for i, v in enumerate(xt):
            p = self.sx(v)
            label = xtick_labels[i] if xtick_labels is not None else xfmt(v)
            out.append(f'<line class="tickmark" x1="{px(p)}" x2="{px(p)}" y1="{px(self.y1)}" y2="{px(self.y1 + 4)}"/>')
            if rotate:
                out.append(
                    f'<text class="tick" x="{px(p + 3)}" y="{px(self.y1 + 10)}" text-anchor="end" '
                    f'transform="rotate(-40 {px(p + 3)} {px(self.y1 + 10)})">{escape(label)}</text>'
                )
            else:
                out.append(
                    f'<text class="tick" x="{px(p)}" y="{px(self.y1 + 14)}" text-anchor="middle">{escape(label)}</text>'
                )
        if self.title:
            out.append(f'<text class="ptitle" x="{px(self.x0)}" y="{px(self.y + 14)}">{escape(self.title)}</text>')
        if self.xlabel:
            out.append(
                f'<text class="alabel" x="{px((self.x0 + self.x1) / 2)}" y="{px(self.y1 + 27)}" '
                f'text-anchor="middle">{escape(self.xlabel)}</text>'
            )
        if self.ylabel:
            out.append(f'<text class="alabel" x="{px(self.x0)}" y="{px(self.y0 - 5)}">{escape(self.ylabel)}</text>')
        return "".join(out)

    def render(self, **axes_kw) -> str:
        head = (
            f'<g class="panel" {attr(data_key=self.key)} data-x-scale="{self.sx.attr()}" '
            f'data-y-scale="{self.sy.attr()}">'
        )
        return head + self.axes(**axes_kw) + "".join(self.parts) + "</g>"


def svg(width: float, height: float, body: str, label: str, key: str = "", cls: str = "chart") -> str:
    return (
        f'<svg class="{cls}" {attr(data_plot=key)} viewBox="0 0 {px(width)} {px(height)}" width="{px(width)}" '
        f'height="{px(height)}" role="img" aria-label="{escape(label, quote=True)}"><title>{escape(label)}</title>'
        f"{body}</svg>"
    )


def bar_with_band(
    p: Panel,
    xc: float,
    w: float,
    value: float | None,
    lo: float | None,
    hi: float | None,
    scale: float,
    colour: str,
    key: str,
    extra_lo: float | None = None,
    extra_hi: float | None = None,
    muted: bool = False,
    tip: str = "",
) -> str:
    """A bar from 0 to ``value`` with its 95 % band (error bar lo..hi) and an optional second band
    (``extra_lo``..``extra_hi``, e.g. ±1.96 CRLB) drawn as a light box; values in report units, drawn
    times ``scale`` (display units)."""
    out = [
        f'<g class="mark" {attr(data_key=key)} data-value="{num(value) if value is not None else ""}" '
        f'data-lo="{num(lo) if lo is not None else ""}" data-hi="{num(hi) if hi is not None else ""}" '
        f'data-scale="{num(scale)}">'
    ]
    if tip:
        out.append(f"<title>{escape(tip)}</title>")
    if value is not None:
        y0, yv = p.sy.clamp(0.0), p.sy.clamp(value * scale)
        out.append(
            f'<rect class="bar{" muted" if muted else ""}" x="{px(xc - w / 2)}" y="{px(min(y0, yv))}" '
            f'width="{px(w)}" height="{px(abs(y0 - yv))}" fill="{colour}"/>'
        )
    if extra_lo is not None and extra_hi is not None:
        a, b = p.sy.clamp(extra_lo * scale), p.sy.clamp(extra_hi * scale)
        out.append(
            f'<rect class="crlb" x="{px(xc - w * 0.35)}" y="{px(min(a, b))}" width="{px(w * 0.7)}" '
            f'height="{px(abs(a - b))}"/>'
        )
    if lo is not None and hi is not None:
        a, b = p.sy.clamp(lo * scale), p.sy.clamp(hi * scale)
        out.append(
            f'<path class="err" d="M{px(xc)} {px(a)}V{px(b)}M{px(xc - w / 4)} {px(a)}h{px(w / 2)}'
            f'M{px(xc - w / 4)} {px(b)}h{px(w / 2)}"/>'
        )
    out.append("</g>")
    return "".join(out)


def polyline(
    p: Panel,
    xs: Iterable[float],
    ys: Iterable[float],
    cls: str = "line",
    colour: str | None = None,
    key: str = "",
    values: bool = True,
) -> str:
    pts = [(x, y) for x, y in zip(xs, ys, strict=False) if x is not None and y is not None]
    d = " ".join(f"{px(p.sx(x))},{px(p.sy(y))}" for x, y in pts)
    data = f' data-values="{" ".join(num(y) for _, y in pts)}"' if values else ""
    style = f' stroke="{colour}"' if colour else ""
    return f'<polyline class="{cls}" {attr(data_key=key)}{data}{style} points="{d}"/>'


def points(p: Panel, xs: Sequence[float], ys: Sequence[float], colour: str, key: str = "") -> str:
    """Many points as one path of zero-length round-capped segments (one element whatever their number)."""
    d = "".join(
        f"M{px(p.sx(x))} {px(p.sy(y))}h0"
        for x, y in zip(xs, ys, strict=False)
        if x is not None and y is not None and p.sy.v0 <= y <= p.sy.v1
    )
    return f'<path class="pts" {attr(data_key=key)} data-n="{len(xs)}" stroke="{colour}" d="{d}"/>'


def histogram_bars(
    p: Panel, edges: Sequence[float], counts: Sequence[int], colour: str, key: str = "", cls: str = "hbar"
) -> str:
    out = [f'<g class="hist" {attr(data_key=key)}>']
    for a, b, c in zip(edges[:-1], edges[1:], counts, strict=False):
        if c <= 0:
            continue
        x0, x1 = p.sx(a), p.sx(b)
        y0, y1 = p.sy(0.0), p.sy(c)
        out.append(
            f'<rect class="{cls}" data-lo="{num(a)}" data-hi="{num(b)}" data-count="{int(c)}" '
            f'x="{px(x0)}" y="{px(y1)}" width="{px(max(x1 - x0 - 0.5, 0.5))}" height="{px(y0 - y1)}" '
            f'fill="{colour}"/>'
        )
    out.append("</g>")
    return "".join(out)


def step_line(
    p: Panel, edges: Sequence[float], counts: Sequence[float], colour: str, key: str = "", dashed: bool = False
) -> str:
    """A histogram as a step outline (for overlaying before/after)."""
    d = [f"M{px(p.sx(edges[0]))} {px(p.sy(0.0))}"]
    for b, c in zip(edges[1:], counts, strict=False):
        d.append(f"V{px(p.sy(c))}H{px(p.sx(b))}")
    d.append(f"V{px(p.sy(0.0))}")
    return (
        f'<path class="step{" dashed" if dashed else ""}" {attr(data_key=key)} '
        f'data-counts="{" ".join(str(int(c)) for c in counts)}" stroke="{colour}" d="{"".join(d)}"/>'
    )


def image(p: Panel, uri: str, key: str = "", counts_max: int | None = None) -> str:
    return (
        f'<image class="density" {attr(data_key=key, data_max=counts_max)} x="{px(p.x0)}" y="{px(p.y0)}" '
        f'width="{px(p.x1 - p.x0)}" height="{px(p.y1 - p.y0)}" preserveAspectRatio="none" href="{uri}"/>'
    )


def legend(x: float, y: float, items: Sequence[tuple[str, str]], cls: str = "swatch") -> str:
    out = []
    for i, (label, colour) in enumerate(items):
        yy = y + 14 * i
        out.append(
            f'<rect class="{cls}" x="{px(x)}" y="{px(yy - 8)}" width="10" height="10" fill="{colour}"/>'
            f'<text class="tick" x="{px(x + 14)}" y="{px(yy + 1)}">{escape(label)}</text>'
        )
    return "".join(out)
