"""The report page: one self-contained HTML file (inline CSS, inline SVG, a few lines of inline JS).

Plotting approach: inline SVG written by this package's own small code (:mod:`htmlreport.svg`), with the
residual densities as tiny PNG images (one pixel per bin, :mod:`htmlreport.png`) inside the SVG.
Weighed against the alternatives:

- plotly with its JavaScript embedded once: ~3.5 MB of script in every report, parsed and executed before
  anything shows, and a plot library that draws with JS does not print reliably (print preview renders
  before the charts are laid out) and shows nothing with scripts disabled. It would also be a new
  run-time dependency of the service.
- matplotlib's SVG backend: a new, heavy dependency (and fonts) for the service image; its SVGs embed
  glyph paths and one element per marker, ~100 kB–1 MB per figure at the sizes needed here.
- own SVG: no dependency, no script needed to see anything (the page's JS only sorts tables and opens
  folded boxes before printing), vector output that prints and saves as PDF exactly as shown, and every
  drawn mark can carry the number it stands for (``data-value`` …), which is what the tests check.

Size and speed do not depend on the recording: the figure data (:mod:`estimator.figures`) is bounded
(fixed-bin densities of 48 × 32 bins drawn as PNGs of a few hundred bytes, at most 3,000 individual
residuals per channel, at most 20,000 track vertices, 72 coverage vertices per channel), and what grows
with the traffic is the per-aircraft table, whose numbers are never thinned. No URL appears in the page:
no script, style, font or image is fetched, so it opens the same in an air-gapped room.

Measured (headless Chromium 156, navigation start to the end of the load event, median of fresh browsers,
on a shared 2-core machine): ``paper`` 0.68 MB, 0.56 s; ``full`` 0.87 MB, 0.65 s; ``full`` replicated to a
day of 2,015 flights / 6.65 M rows (``bench.bench_association.replicate``, labelled) 1.91 MB, 1.0 s
(1.28 MB, 0.8 s without figure data).
"""

from __future__ import annotations

import json
from html import escape

from htmlreport import changes, diagnostics, maps, residuals, sensors, summary, targets

SECTIONS = (
    ("summary", "Summary", summary.render),
    ("sensors", "Sensor biases", sensors.render),
    ("changes", "Changes", changes.render),
    ("residuals", "Residuals", residuals.render),
    ("map", "Map", maps.render),
    ("targets", "Targets", targets.render),
    ("diagnostics", "Diagnostics", diagnostics.render),
)

CSS = """
:root{--fg:#1b1f24;--muted:#6a737d;--line:#d0d7de;--bg:#fff;--head:#f3f5f7;--accent:#0b5cad}
*{box-sizing:border-box}
body{font:13px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",Arial,sans-serif;color:var(--fg);
 background:var(--bg);margin:0}
header.top{padding:14px 24px 8px;border-bottom:1px solid var(--line)}
header.top h1{font-size:20px;margin:0 0 4px}
nav.toc{position:sticky;top:0;background:#fff;border-bottom:1px solid var(--line);padding:6px 24px;z-index:2}
nav.toc a{margin-right:16px;color:var(--accent);text-decoration:none;font-weight:600}
main{padding:0 24px 40px;max-width:1880px}
section{margin-top:22px}
h2{font-size:17px;border-bottom:2px solid var(--accent);padding-bottom:3px}
h3{font-size:14px;margin:16px 0 6px}
h4{font-size:13px;margin:10px 0 4px}
.intro,.muted,.note{color:var(--muted)}
table{border-collapse:collapse;margin:4px 0 10px;font-variant-numeric:tabular-nums}
caption{caption-side:top;text-align:left;color:var(--muted);padding:2px 0}
th,td{border:1px solid var(--line);padding:2px 6px;vertical-align:top}
th{background:var(--head);text-align:left;font-weight:600}
td.num{text-align:right;white-space:nowrap}
td.mono,.mono{font-family:ui-monospace,"DejaVu Sans Mono",monospace}
td.flag{color:#b31d28;font-weight:600}
td.unobs{color:var(--muted);font-style:italic}
table.sortable th{cursor:pointer;user-select:none}
table.sortable th[aria-sort=ascending]::after{content:" ▲"}
table.sortable th[aria-sort=descending]::after{content:" ▼"}
table.kv td:first-child{color:var(--muted)}
.cols{display:flex;flex-wrap:wrap;gap:18px;align-items:flex-start}
figure.pair{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start;margin:8px 0 14px}
figure.pair figcaption{flex-basis:100%;color:var(--muted)}
figure.pair .side{flex:1 1 320px;min-width:280px;overflow-x:auto}
figure.pair.wide .plot{flex-basis:100%}
.cols>figure.pair{flex-wrap:nowrap}
.cols>figure.pair .side{flex:0 1 auto;min-width:0}
.multiples{display:flex;flex-wrap:wrap;gap:6px}
.card{border:1px solid var(--line);border-radius:4px;padding:4px 10px;margin:10px 0}
.sw{display:inline-block;width:10px;height:10px;margin-right:6px}
.tablebox{max-width:100%;overflow-x:auto}
details>summary{cursor:pointer;font-weight:600;margin:8px 0}
.warnings{border-left:4px solid #d29922;padding:2px 10px;background:#fff8e5}
svg.chart{display:block;max-width:100%;height:auto;font-size:11px;background:#fff}
svg .frame{fill:none;stroke:#8c959f}
svg .grid{stroke:#eaeef2}
svg .zero{stroke:#57606a;stroke-dasharray:3 2}
svg .tick,svg .site text{font-size:10px;fill:#444}
svg .ptitle{font-size:11px;font-weight:600;fill:#222}
svg .alabel{font-size:10px;fill:#555}
svg .tickmark{stroke:#8c959f}
svg .bar{stroke:none}
svg .bar.muted{fill:#c8ccd1 !important}
svg .crlb{fill:#000;opacity:.13}
svg .err{stroke:#111;stroke-width:1.3;fill:none}
svg .flagtxt{font-size:9px;fill:#6a737d}
svg .line,svg .step{fill:none;stroke-width:1.5}
svg .line{stroke:#0b5cad}
svg .step.dashed{stroke-dasharray:4 2}
svg .dot{fill:#0b5cad}
svg .pts{stroke-width:2.2;stroke-linecap:round;fill:none;opacity:.55}
svg image.density{image-rendering:pixelated}
svg .tol{stroke:#b31d28;stroke-dasharray:4 2}
svg .tbar{fill:#4c78a8}
svg .sea{fill:#f7f9fb}
svg .coverage{fill:none;stroke-width:1.4;opacity:.8}
svg .trk{fill:none;stroke-width:1;stroke-linejoin:round}
svg .trk.used{stroke:#1f77b4;opacity:.7}
svg .trk.rejected{stroke:#d62728}
svg .trk.outside{stroke:#b0b0b0;stroke-dasharray:2 2}
svg .cellgrid{fill:#e9e4f5;stroke:#b9b0d6;stroke-width:.5}
svg .cell{stroke:#fff;stroke-width:.4}
svg .site path{fill:#111;stroke:#fff;stroke-width:1}
svg .site text{font-weight:600;paint-order:stroke;stroke:#fff;stroke-width:3px;stroke-linejoin:round}
svg .scalebar{stroke:#111;stroke-width:2}
footer{color:var(--muted);padding:10px 24px;border-top:1px solid var(--line)}
@media print{
 @page{size:A4 landscape;margin:12mm}
 body{font-size:10px}
 nav.toc{display:none}
 main{padding:0;max-width:none}
 section{break-before:page}
 section#summary{break-before:auto}
 figure.pair,.card,svg.chart,tr{break-inside:avoid}
 svg.chart{max-width:100%}
 .tablebox{overflow:visible}
 table.sortable th::after{content:""!important}
 a{color:inherit;text-decoration:none}
}
"""

JS = """
(function(){
function sortBy(table,col,dir){var body=table.tBodies[0];var rows=Array.prototype.slice.call(body.rows);
 var keys=rows.map(function(r){var v=r.cells[col]?r.cells[col].getAttribute('data-value'):null;
  return (v===null||v==='')?null:v;});
 var numeric=keys.every(function(v){return v===null||!isNaN(Number(v));});
 var idx=rows.map(function(_,i){return i;});
 idx.sort(function(i,j){var x=keys[i],y=keys[j];
  if(x===null||y===null){return x===y?i-j:(x===null?1:-1);}
  var c=numeric?Number(x)-Number(y):(x<y?-1:(x>y?1:0));return c===0?i-j:dir*c;});
 var frag=document.createDocumentFragment();idx.forEach(function(i){frag.appendChild(rows[i]);});body.appendChild(frag);
 Array.prototype.forEach.call(table.tHead.rows[0].cells,function(th,i){
  if(i===col){th.setAttribute('aria-sort',dir>0?'ascending':'descending');}else{th.removeAttribute('aria-sort');}});}
document.querySelectorAll('table.sortable').forEach(function(t){
 Array.prototype.forEach.call(t.tHead.rows[0].cells,function(th,i){th.addEventListener('click',function(){
  sortBy(t,i,th.getAttribute('aria-sort')==='ascending'?-1:1);});});});
window.addEventListener('beforeprint',function(){document.querySelectorAll('details').forEach(function(d){d.open=true;});});
window.atcReport={sortBy:sortBy};
})();
"""


def _title(report: dict) -> str:
    job = report.get("job") or {}
    rec = report.get("recording") or {}
    span = rec.get("span_utc")
    parts = ["Sensor bias estimation report"]
    if job.get("id"):
        parts.append(f"job {job['id']}")
    if isinstance(span, (list, tuple)) and span:
        parts.append(str(span[0])[:10])
    return " · ".join(parts)


def render_report(report_json: dict, figures: dict | None = None) -> str:
    """The whole report page of ``report_json`` (the JSON report of the contract, any schema version; missing
    blocks are skipped), with the plots that need ``figures`` (:func:`estimator.figures.figure_data`) when
    given. Pure: no I/O, no network, deterministic for the same input."""
    if not isinstance(report_json, dict):
        raise TypeError("report_json must be the report's JSON object (a dict)")
    if figures is not None and not isinstance(figures, dict):
        raise TypeError("figures must be the figure data dict or None")
    body = "".join(render(report_json, figures) for _, _, render in SECTIONS)
    nav = "".join(f'<a href="#{sid}">{escape(title)}</a>' for sid, title, _ in SECTIONS)
    title = _title(report_json)
    software = report_json.get("software")
    version = (software.get("version") if isinstance(software, dict) else software) or "unknown"
    meta = json.dumps({"figures": figures is not None, "schema_version": report_json.get("schema_version")})
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, '
        f'initial-scale=1"><title>{escape(title)}</title><style>{CSS}</style></head>'
        f'<body data-report="{escape(meta, quote=True)}"><header class="top"><h1>{escape(title)}</h1>'
        f'<div class="muted">atc-bias-estimator {escape(str(version))}; '
        f"{'with' if figures is not None else 'without'} figure data</div></header>"
        f'<nav class="toc">{nav}</nav><main>{body}</main>'
        f"<footer>Self-contained page: no network access needed. Printed or saved as PDF, each section starts "
        f"a new page.</footer><script>{JS}</script></body></html>\n"
    )
