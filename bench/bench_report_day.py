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
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np


def copy_addresses(tables) -> Callable[[Any, int], np.ndarray]:
    """``address_of(table, k)``: the ICAO address of every row of ``table`` in copy ``k`` of ``tables`` (the
    tables of one recording, copied), each copy its own 24-bit addresses (``0x100000 + k·A + j`` for the
    recording's ``j``-th of ``A`` addresses; no address stays none), so that copies flying at the same time
    are as many aircraft to an association as they are flights."""
    addresses = sorted({a for t in tables if t is not None for a in np.unique(t.address).tolist() if a})
    index = {a: j for j, a in enumerate(addresses)}

    def address_of(table, k: int) -> np.ndarray:
        if (k + 1) * len(addresses) > 0xEFFFFF:
            raise ValueError("too many copies for distinct 24-bit addresses")
        names = np.array([f"{0x100000 + k * len(addresses) + j:06X}" for j in range(len(addresses))] or [""])
        ua, inv = np.unique(table.address, return_inverse=True)
        j = np.array([index.get(a, -1) for a in ua.tolist()], dtype=np.int64)[inv]
        return np.where(j >= 0, names[np.maximum(j, 0)], "").astype("<U6")

    return address_of


def day_recording(flights: int, hours: float, seed: int):
    """Copies of the ``full`` scenario's recording (seed ``seed``), tracks relabelled and each copy its own
    addresses (:func:`copy_addresses`), enough for ``flights`` flights, their starts spread evenly so that the
    last copy ends ``hours`` after the first begins. Returns ``(recording, copies, span_s)``."""
    import simulator

    rec = simulator.simulate("full", seed).recording
    tables = {name: getattr(rec, name) for name in ("radar", "adsb", "wam") if getattr(rec, name) is not None}
    address_of = copy_addresses(tables.values())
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
            parts.append(table.replace(time=table.time + k * shift, track=labels, address=address_of(table, k)))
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
