"""The HTML report of a day of traffic: its weight and how fast Chromium opens it (the target for a day of
2,000 flights: under 15 MB, open in under 3 s).

``python -m bench.bench_report_day [--flights 2000] [--hours 24] [--seed 1] [--keep DIR]`` builds a day from
the ``full`` scenario (radars, ADS-B, WAM) repeated until it holds ``--flights`` flights, the copies' starts
spread evenly over ``--hours`` (copies overlap in time; each copy's track labels made distinct), runs the one composition of the stages with the HTML
report's figure data (:func:`estimator.run`, as ``atcbias estimate --html`` does), renders the page
(:func:`htmlreport.render_report`) and opens it in headless Chromium as the browser tests do (tests/htmlreport/cdp.py; a fresh
browser per load, any request beyond the file itself reported), printing the median of ``--loads`` loads.

The copies repeat the same noise, so the day's numbers say nothing of accuracy; only of size and speed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def day_recording(flights: int, hours: float, seed: int):
    """Copies of the ``full`` scenario's recording (seed ``seed``), tracks relabelled, enough for ``flights``
    flights, their starts spread evenly so that the last copy ends ``hours`` after the first begins.
    Returns ``(recording, copies, span_s)``."""
    import simulator

    rec = simulator.simulate("full", seed).recording
    tables = {name: getattr(rec, name) for name in ("radar", "adsb", "wam") if getattr(rec, name) is not None}
    per_copy = len(np.unique(rec.radar.track[rec.radar.track != ""]))
    copies = max(1, -(-flights // per_copy))
    t0 = min(float(t.time.min()) for t in tables.values())
    t1 = max(float(t.time.max()) for t in tables.values())
    shift = max(0.0, hours * 3600.0 - (t1 - t0)) / max(copies - 1, 1)
    out = {}
    for name, table in tables.items():
        parts = []
        for k in range(copies):
            labels = np.where(table.track != "", np.char.add(table.track, f"-{k:02d}"), "")
            parts.append(table.replace(time=table.time + k * shift, track=labels))
        out[name] = type(table).concat(parts)
    return replace(rec, **out), copies, (copies - 1) * shift + t1 - t0


def write_day(directory: Path, flights: int, hours: float, seed: int, *, unlabelled: bool = False):
    """Write the day of :func:`day_recording` to ``directory`` as the recording contract's Parquet files (each
    table in time order, as a recorder writes it; ``unlabelled``: every ``track`` emptied, so that a job
    associates the rows first). Returns ``(the recording as written, a one-line summary of the day)``."""
    from recording import write_recording

    rec, copies, span = day_recording(flights, hours, seed)
    tables = {name: getattr(rec, name) for name in rec.table_counts()}
    n_flights = len(np.unique(rec.radar.track[rec.radar.track != ""]))
    ordered = {}
    for name, table in tables.items():
        table = table.take(np.argsort(table.time, kind="stable"))
        ordered[name] = table.replace(track=np.full(len(table), "", dtype=table.track.dtype)) if unlabelled else table
    rec = replace(rec, **ordered)
    write_recording(rec, directory, "parquet")
    counts = rec.table_counts()
    return rec, (
        f"day: {copies} copies of full seed {seed}, {span / 3600:.1f} h, {n_flights} flights, "
        f"{sum(counts.values()):,} rows ({', '.join(f'{k} {v:,}' for k, v in counts.items())})"
        + (", unlabelled" if unlabelled else "")
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=2000)
    parser.add_argument("--hours", type=float, default=24.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--loads", type=int, default=3)
    parser.add_argument("--keep", type=Path, default=None, help="keep report.html and report.json here")
    args = parser.parse_args(argv)

    import estimator
    from htmlreport import render_report

    rec, copies, span = day_recording(args.flights, args.hours, args.seed)
    flights = len(np.unique(rec.radar.track[rec.radar.track != ""]))
    rows = sum(rec.table_counts().values())
    print(f"day: {copies} copies of full seed {args.seed}, {span / 3600:.1f} h, {flights} flights, {rows} rows")
    t = time.perf_counter()
    outcome = estimator.run(rec, None, corrected=False, figures=True)
    t_est = time.perf_counter() - t
    report = outcome.report.to_json()
    t = time.perf_counter()
    page = render_report(report, outcome.figures)
    t_render = time.perf_counter() - t
    size_mb = len(page.encode("utf-8")) / 1e6
    print(f"estimate with figure data: {t_est:.1f} s; render: {t_render:.2f} s; page: {size_mb:.2f} MB")

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.htmlreport.cdp import CHROMIUM, Browser

    with tempfile.TemporaryDirectory() as tmp:
        where = args.keep or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        html = where / "report.html"
        html.write_text(page, encoding="utf-8")
        (where / "report.json").write_text(json.dumps(report, allow_nan=True), encoding="utf-8")
        if not Path(CHROMIUM).exists():
            print(f"{CHROMIUM} not found: load time not measured")
            return
        loads = []
        for _ in range(args.loads):  # a fresh browser each time: no cache
            with Browser() as browser:
                loads.append(browser.open(html.as_uri()))
                browser.drain()
                urls = [
                    e["params"]["request"]["url"] for e in browser.events if e["method"] == "Network.requestWillBeSent"
                ]
                foreign = [u for u in urls if u != html.as_uri() and not u.startswith("data:")]
                if foreign:
                    print(f"the page asked for {len(foreign)} resources beyond itself, e.g. {foreign[0][:80]}")
        print(
            f"chromium load: median {statistics.median(loads):.2f} s "
            f"(min {min(loads):.2f}, max {max(loads):.2f}, {len(loads)} loads)"
        )


if __name__ == "__main__":
    main()
