"""Fixtures of the HTML report tests: one estimation of a small simulated recording with radar, ADS-B and WAM
(``small_full``, seed 3, labelled), its report JSON and figure data, and the pages rendered from them."""

from __future__ import annotations

import json
import os
from html.parser import HTMLParser

import pytest

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="session")
def estimation():
    """(report JSON, figure data, problem, state) of ``small_full`` seed 3 (rows labelled, so no association).

    The scatter limit is lowered to 1,000 plots so that the page has both kinds of residual plot: the two
    RA channels (~1,700 plots each) as densities, the two RB channels (~600) plot by plot."""
    import simulator
    from estimator import figures as F
    from estimator import pipeline

    rec = simulator.simulate("small_full", 3).recording
    problem = pipeline.prepare(rec, {"associate": False})
    state = pipeline.initial_state(problem)
    while not state.done:
        parts = [pipeline.track_pass(problem, state, c) for c in pipeline.track_chunks(problem, 1)]
        state = pipeline.fuse(problem, state, parts)
    report = pipeline.finish(problem, state)
    limit = F.SCATTER_LIMIT
    F.SCATTER_LIMIT = 1000
    try:
        figures = F.figure_data(problem, state, report)
    finally:
        F.SCATTER_LIMIT = limit
    assert any("points" in e for e in figures["residuals"]) and any("points" not in e for e in figures["residuals"])
    # the report as a client reads it: through JSON
    return json.loads(json.dumps(report.to_json())), json.loads(json.dumps(figures)), problem, state


@pytest.fixture(scope="session")
def report(estimation):
    return estimation[0]


@pytest.fixture(scope="session")
def figures(estimation):
    return estimation[1]


@pytest.fixture(scope="session")
def page(report, figures):
    from htmlreport import render_report

    return render_report(report, figures)


@pytest.fixture(scope="session")
def page_json_only(report):
    from htmlreport import render_report

    return render_report(report)


def need_chromium() -> None:
    """Skip loudly without Chromium outside CI; fail in CI (env CI set)."""
    if os.path.exists(CHROMIUM):
        return
    msg = (
        f"{CHROMIUM} is missing: the browser tests of the HTML report did NOT run "
        "(install Debian's `chromium` package: apt-get install -y chromium)"
    )
    if os.environ.get("CI"):
        pytest.fail(msg)
    pytest.skip(msg)


class Element:
    def __init__(self, tag: str, attrs: dict, parent: Element | None):
        self.tag, self.attrs, self.parent = tag, attrs, parent
        self.children: list[Element] = []
        self.text = ""

    def find_all(self, pred) -> list[Element]:
        out = []
        stack = list(reversed(self.children))
        while stack:
            e = stack.pop()
            if pred(e):
                out.append(e)
            stack.extend(reversed(e.children))
        return out

    def by_class(self, cls: str) -> list[Element]:
        return self.find_all(lambda e: cls in (e.attrs.get("class") or "").split())

    def ancestor(self, pred) -> Element | None:
        e = self.parent
        while e is not None and not pred(e):
            e = e.parent
        return e

    def all_text(self) -> str:
        return self.text + "".join(c.all_text() for c in self.children)


VOID = {"meta", "br", "img", "input", "link", "hr", "source", "wbr", "col", "area", "base", "embed", "param", "track"}
SVG_SELF_CLOSING_OK = True


class Tree(HTMLParser):
    """A small DOM of the page (standard library): elements with attributes and text."""

    def __init__(self, html: str):
        super().__init__(convert_charrefs=True)
        self.root = Element("#root", {}, None)
        self.cur = self.root
        self.feed(html)
        self.close()

    def handle_starttag(self, tag, attrs):
        e = Element(tag, dict(attrs), self.cur)
        self.cur.children.append(e)
        if tag not in VOID:
            self.cur = e

    def handle_startendtag(self, tag, attrs):
        self.cur.children.append(Element(tag, dict(attrs), self.cur))

    def handle_endtag(self, tag):
        e = self.cur
        while e is not None and e.tag != tag:
            e = e.parent
        if e is not None and e.parent is not None:
            self.cur = e.parent

    def handle_data(self, data):
        self.cur.text += data


def plot(tree: Tree, key: str) -> Element:
    """The SVG element with ``data-plot="key"``."""
    found = tree.root.find_all(lambda e: e.attrs.get("data-plot") == key)
    assert found, f"no plot {key}"
    return found[0]


def tables(tree: Tree) -> dict[str, list[list[Element]]]:
    """Rows (lists of td elements) of every data-table, by key."""
    out = {}
    for t in tree.root.find_all(lambda e: e.tag == "table" and "data-table" in e.attrs):
        rows = [r.find_all(lambda e: e.tag == "td") for r in t.find_all(lambda e: e.tag == "tr")]
        out[t.attrs["data-table"]] = [r for r in rows if r]
    return out


def scale_of(attr: str):
    """The value → pixel map of a ``data-x-scale``/``data-y-scale`` attribute."""
    import math

    parts = attr.split()
    v0, p0, v1, p1 = (float(x) for x in parts[:4])
    if len(parts) > 4 and parts[4] == "log":
        return lambda v: p0 + (math.log10(v) - math.log10(v0)) * (p1 - p0) / (math.log10(v1) - math.log10(v0))
    return lambda v: p0 + (v - v0) * (p1 - p0) / (v1 - v0)


def synthetic_history(n: int = 6, step_at: int = 3, step: float = 0.05, seed: int = 5) -> dict:
    """The JSON of ``GET /sensors/RB/history`` built by :mod:`atcbias.history` from ``n`` synthetic reports one
    day apart (RB: ssr with two terms, modes with one unobservable term), with ``step`` added to the ssr
    azimuth bias from recording ``step_at`` on (its sigma 0.005°, so the step is ≈ 7 σ_Δ)."""
    import numpy as np

    from atcbias import history

    rng = np.random.default_rng(seed)
    points = []
    for i in range(n):
        az = 0.12 + (step if i >= step_at else 0.0) + 0.005 * rng.standard_normal()
        sensors = [
            {
                "sensor": "RB",
                "channel": "ssr",
                "azimuth_bias_deg": {"estimate": az, "sigma": 0.005, "observable": True},
                "range_bias_m": {"estimate": 60 + 3 * rng.standard_normal(), "sigma": 3.0, "observable": True},
            },
            {"sensor": "RB", "channel": "modes", "range_gain": {"estimate": 1e-5, "sigma": 1e-4, "observable": False}},
        ]
        recording = {
            "span_utc": [f"2026-12-{4 + i:02d}T08:00:00Z", f"2026-12-{4 + i:02d}T09:30:00Z"],
            "sensors": [{"id": "RB", "lat_deg": 41.1, "lon_deg": -4.6, "alt_m": 1200.0}],
        }
        points.append(
            history.sensor_points(
                job_id=f"job{i}",
                recording_id=f"rec{i}",
                finished_at=None,
                recording=recording,
                sensors=sensors,
                units={"azimuth_bias_deg": "deg", "range_bias_m": "m", "range_gain": "1"},
            )["RB"]
        )
    changes = history.series_changes("RB", points)
    alerts = [c for c in changes if c["alert"]]
    rows = history.history_rows(points, changes)
    return {"sensor": "RB", "test": history.TEST, "total": len(rows), "points": rows, "alerts": alerts}


@pytest.fixture(scope="session")
def history_json() -> dict:
    return synthetic_history()


@pytest.fixture(scope="session")
def history_page(history_json) -> str:
    from htmlreport import render_history

    return render_history(history_json)
