"""The rendered page against the report and figure data it came from (no browser needed).

Every drawn number is read back from the page (marks' data attributes, their pixel geometry through the
panel's scale, table cells, density image pixels) and compared with the JSON report or figure data.
"""

from __future__ import annotations

import base64
import math
import re
from html import unescape

import pytest

from htmlreport import render_history, render_report
from htmlreport.common import ICAO_DELAY_TOLERANCE_M, TERMS, Z95
from htmlreport.png import decode_rgba
from tests.htmlreport.conftest import Tree, plot, scale_of, synthetic_history, tables

SECTIONS = ("summary", "sensors", "changes", "residuals", "map", "targets", "diagnostics")
PX = 0.011  # pixel coordinates are written to 0.01 px


def channel_rows(report):
    return {f"{s['sensor']}/{s['channel']}": s for s in report["sensors"]}


def test_page_is_self_contained(page, page_json_only):
    for html in (page, page_json_only):
        assert not re.search(r"https?://", html), "the page names a URL"
        assert not re.search(r"<(script|img|iframe|link|source|audio|video)[^>]*\s(src|href)=", html, re.I)
        assert "@import" not in html and "url(" not in html
        assert "@font-face" not in html
        for m in re.finditer(r'\shref="([^"]*)"', html):
            assert m.group(1).startswith(("#", "data:image/png;base64,")), m.group(1)[:40]


def test_every_section_is_there(page, page_json_only):
    for html in (page, page_json_only):
        tree = Tree(html)
        found = [e.attrs["data-section"] for e in tree.root.find_all(lambda e: "data-section" in e.attrs)]
        assert found == list(SECTIONS)
    assert "need the figure data" in page_json_only
    assert "need the figure data" not in page


def test_term_bars_match_report(page, report):
    tree = Tree(page)
    rows = channel_rows(report)
    marks = [
        m for m in tree.root.by_class("mark") if m.ancestor(lambda e: e.attrs.get("data-plot", "").startswith("terms:"))
    ]
    expected = {(k, n) for k, s in rows.items() for n, v in s.items() if isinstance(v, dict) and "estimate" in v}
    seen = set()
    for m in marks:
        key, name = m.attrs["data-key"].rsplit(":", 1)
        term = rows[key][name]
        seen.add((key, name))
        assert float(m.attrs["data-value"]) == term["estimate"]
        assert float(m.attrs["data-lo"]) == term["ci95"][0]
        assert float(m.attrs["data-hi"]) == term["ci95"][1]
        scale = float(m.attrs["data-scale"])
        assert scale == TERMS[name][2]
        panel = m.ancestor(lambda e: "data-y-scale" in e.attrs)
        sy = scale_of(panel.attrs["data-y-scale"])
        bar = m.by_class("bar")[0]
        top, height = float(bar.attrs["y"]), float(bar.attrs["height"])
        ends = sorted([sy(0.0), sy(term["estimate"] * scale)])
        assert top == pytest.approx(ends[0], abs=PX) and top + height == pytest.approx(ends[1], abs=2 * PX)
        # error bar: vertical from the 95 % low to the 95 % high
        d = m.by_class("err")[0].attrs["d"]
        y_a, y_b = (float(v) for v in re.match(r"M[-\d.]+ ([-\d.]+)V([-\d.]+)", d).groups())
        assert sorted([y_a, y_b]) == pytest.approx(
            sorted([sy(term["ci95"][0] * scale), sy(term["ci95"][1] * scale)]), abs=PX
        )
        if term.get("crlb_sigma") is not None:
            box = m.by_class("crlb")[0]
            lo = (term["estimate"] - Z95 * term["crlb_sigma"]) * scale
            hi = (term["estimate"] + Z95 * term["crlb_sigma"]) * scale
            assert float(box.attrs["height"]) == pytest.approx(abs(sy(lo) - sy(hi)), abs=2 * PX)
        assert ("muted" in bar.attrs["class"]) == (term.get("observable", True) is False)
    assert seen == expected


def test_channel_tables_match_report(page, report):
    tabs = tables(Tree(page))
    for key, s in channel_rows(report).items():
        rows = tabs[f"channel:{key}"]
        names = [r[0].attrs["data-value"] for r in rows]
        assert names == [n for n, v in s.items() if isinstance(v, dict) and "estimate" in v]
        for r in rows:
            term = s[r[0].attrs["data-value"]]
            est, sig, lo, hi, crlb = (float(c.attrs["data-value"]) for c in r[2:7])
            assert (est, sig, lo, hi) == (term["estimate"], term["sigma"], term["ci95"][0], term["ci95"][1])
            assert crlb == term["crlb_sigma"]
            # the displayed text is the value in display units
            shown = float(r[2].all_text().replace(",", ""))
            assert shown == pytest.approx(term["estimate"] * TERMS[r[0].attrs["data-value"]][2], abs=0.051)
        if "noise" in s:
            noise = tabs[f"noise:{key}"]
            assert float(noise[0][3].attrs["data-value"]) == s["noise"]["range_m"]
            assert float(noise[1][3].attrs["data-value"]) == s["noise"]["azimuth_deg"]


def test_targets_table_and_flags(page, report):
    tab = tables(Tree(page))["targets"]
    targets = report["targets"]
    assert len(tab) == len(targets)
    header = [
        h.all_text()
        for h in Tree(page).root.find_all(
            lambda e: e.tag == "th" and e.ancestor(lambda a: a.attrs.get("data-table") == "targets") is not None
        )
    ]
    by_id = {t["target"]: t for t in targets}
    flagged = 0
    for row in tab:
        t = by_id[row[0].attrs["data-value"]]
        assert int(row[3].attrs["data-value"]) == t["plots"]
        for name in ("ssr_transponder_delay_m", "modes_transponder_delay_m", "adsb_time_bias_s"):
            label = f"{TERMS[name][0]} ({TERMS[name][1]})"
            if label not in header:
                assert all(name not in x for x in targets)
                continue
            i = header.index(label)
            term = t.get(name)
            if term is None:
                assert "data-value" not in row[i].attrs
                continue
            assert float(row[i].attrs["data-value"]) == term["estimate"]
            assert float(row[i + 1].attrs["data-value"]) == term["ci95"][0]
            if name.endswith("delay_m") and term.get("observable", True):
                outside = abs(term["estimate"]) > ICAO_DELAY_TOLERANCE_M
                assert (int(row[i + 2].attrs["data-value"]) > 0) == outside
                flagged += outside
    assert ICAO_DELAY_TOLERANCE_M == pytest.approx(0.5e-6 * 299_792_458.0 / 2)


def test_latency_outliers_are_flagged():
    """A fleet of latencies near 0.2 s with one at 1.1 s: only that one is an outlier."""
    targets = [
        {
            "target": f"T{i}",
            "adsb_time_bias_s": {"estimate": 0.2 + 0.01 * ((i * 7) % 5 - 2), "sigma": 0.01, "ci95": [0.0, 0.4]},
        }
        for i in range(20)
    ]
    targets[5]["adsb_time_bias_s"] = {"estimate": 1.1, "sigma": 0.01, "ci95": [1.08, 1.12]}
    tab = tables(Tree(render_report({"sensors": [], "targets": targets})))["targets"]
    flags = {r[0].attrs["data-value"]: int(r[-1].attrs["data-value"]) for r in tab}
    assert flags == {f"T{i}": int(i == 5) for i in range(20)}


def test_histograms_count_the_report(page, report):
    tree = Tree(page)
    for name in ("ssr_transponder_delay_m", "modes_transponder_delay_m", "adsb_time_bias_s"):
        values = [
            t[name]["estimate"]
            for t in report["targets"]
            if name in t and t[name].get("observable", True) and t[name]["estimate"] is not None
        ]
        if not values:
            assert f'data-plot="hist:{name}"' not in page
            continue
        scale = TERMS[name][2]
        bars = plot(tree, f"hist:{name}").by_class("hbar")
        assert sum(int(b.attrs["data-count"]) for b in bars) == len(values)
        for b in bars:
            lo, hi = float(b.attrs["data-lo"]) / scale, float(b.attrs["data-hi"]) / scale
            n = sum(1 for v in values if lo - 1e-9 * abs(lo) <= v < hi + 1e-9 * abs(hi))
            assert abs(n - int(b.attrs["data-count"])) <= 1  # a value exactly on an edge may sit either side


def test_density_images_show_the_figure_counts(page, figures):
    tree = Tree(page)
    images = {}
    for img in tree.root.by_class("density"):
        plot = img.ancestor(lambda e: "data-plot" in e.attrs).attrs["data-plot"]
        images[(plot.split(":", 1)[1], img.attrs["data-key"])] = img
    checked = 0
    for entry in figures["residuals"]:
        key = f"{entry['sensor']}/{entry['channel']}"
        if "points" in entry:
            assert not any(k[0] == key for k in images)
            continue
        for dkey, dens in entry["density"].items():
            img = images[(key, dkey)]
            pixels = decode_rgba(base64.b64decode(img.attrs["href"].split(",", 1)[1]))
            counts = dens["counts"]
            assert len(pixels) == len(counts) and len(pixels[0]) == len(counts[0])
            top = max(max(r) for r in counts)
            assert int(img.attrs["data-max"]) == top
            for y, row in enumerate(reversed(counts)):  # image top row = highest residual bin
                for x, c in enumerate(row):
                    assert (pixels[y][x][3] > 0) == (c > 0)
                    if c == top:
                        assert pixels[y][x][:3] == (253, 231, 37)
            checked += 1
    assert checked >= 12


def test_scatter_points_where_few_plots(figures, report):
    """A channel with few plots is drawn plot by plot: one path vertex per residual inside the axis."""
    entry = dict(figures["residuals"][0])
    n = 50
    t0 = entry["axes"]["time_s"][0]
    entry["points"] = {
        "range_m": [1000.0 * i for i in range(n)],
        "azimuth_deg": [7.0 * i for i in range(n)],
        "time_s": [t0 + 10.0 * i for i in range(n)],
    }
    entry["points"].update(
        {k: [0.0] * n for k in ("before:range_m", "before:azimuth_deg", "after:range_m", "after:azimuth_deg")}
    )
    html = render_report(report, dict(figures, residuals=[entry]))
    paths = Tree(html).root.by_class("pts")
    assert len(paths) == 12
    for p in paths:
        assert p.attrs["d"].count("h0") == n


def test_residual_statistics_tables(page, figures):
    tabs = tables(Tree(page))
    for entry in figures["residuals"]:
        rows = tabs[f"residual-stats:{entry['sensor']}/{entry['channel']}"]
        for r in rows:
            st = entry["stats"][r[1].attrs["data-value"]][r[0].attrs["data-value"]]
            assert int(r[2].attrs["data-value"]) == st["n"]
            assert float(r[3].attrs["data-value"]) == st["mean"]
            assert float(r[5].attrs["data-value"]) == st["rms"]


def test_accuracy_tables_match_the_report(page, report):
    """Each radar channel's accuracy table: every mean and RMS against the fused reference and against ADS-B,
    before and after correction, with its plot count; a channel without ADS-B plots says so."""
    tabs = tables(Tree(page))
    html = unescape(page)
    radar = [s for s in report["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    with_adsb = 0
    for s in radar:
        key = f"{s['sensor']}/{s['channel']}"
        rows = tabs[f"accuracy:{key}"]
        acc, adsb = s["accuracy"], s["accuracy"]["adsb_reference"]
        expected = 2 * 4 + (2 * 4 if adsb["plots"] else 0)
        assert len(rows) == expected, key
        for r in rows:
            ref, phase, name = (r[i].attrs["data-value"] for i in range(3))
            block = (adsb if ref == "adsb_reference" else acc)[phase]
            assert int(r[3].attrs["data-value"]) == block["plots"]
            assert float(r[4].attrs["data-value"]) == block[name]["mean"]
            assert float(r[5].attrs["data-value"]) == block[name]["rms"]
        with_adsb += bool(adsb["plots"])
    assert with_adsb >= 3
    assert any(not s["accuracy"]["adsb_reference"]["plots"] for s in radar)
    assert "no plot of this channel has an ADS-B reference" in html


def test_map_places_sites_and_cells(page, figures, report):
    tree = Tree(page)
    maps = [m for m in tree.root.by_class("map") if m.tag == "g"]
    main = maps[0]
    lat0, lon0, k, cx, cy = (float(v) for v in main.attrs["data-proj"].split())
    sites = {s["id"]: s for s in figures["sites"]["radars"]}
    drawn = main.by_class("site")
    assert {d.attrs["data-id"] for d in drawn} == set(sites)
    for d in drawn:
        s = sites[d.attrs["data-id"]]
        x = cx + k * (s["lon_deg"] - lon0) * math.cos(math.radians(lat0))
        y = cy - k * (s["lat_deg"] - lat0)
        m = re.match(r"M([-\d.]+) ([-\d.]+)", d.find_all(lambda e: e.tag == "path")[0].attrs["d"])
        assert float(m.group(1)) == pytest.approx(x, abs=PX) and float(m.group(2)) == pytest.approx(y + -7, abs=PX)
    vertices = sum(int(p.attrs["data-vertices"]) for p in main.by_class("trk"))
    assert vertices == sum(len(t["lat"]) for t in figures["tracks"]["tracks"])
    assert len(main.by_class("coverage")) == len(figures["coverage"])
    cells = {f"{c['sensor']}:{c['cell'][0]}:{c['cell'][1]}": c for c in report["cells"]}
    for name in ("x_bias_m", "y_bias_m"):
        drawn = {
            c.attrs["data-cell"]: float(c.attrs["data-value"]) for c in plot(tree, f"cells:{name}").by_class("cell")
        }
        assert drawn == {k: c[name]["estimate"] for k, c in cells.items()}


def test_convergence_and_timings(page, report):
    tree = Tree(page)
    hist = report["diagnostics"]["history"]
    dots = [float(d.attrs["data-value"]) for d in plot(tree, "convergence:chi2_per_dof").by_class("dot")]
    assert dots == [h["chi2_per_dof"] for h in hist if "chi2_per_dof" in h]
    bars = {b.attrs["data-key"]: float(b.attrs["data-value"]) for b in tree.root.by_class("tbar")}
    for k, v in report["diagnostics"]["timings_s"].items():
        assert bars[k] == v


def test_summary_counts_plots_and_exclusions(page, report):
    rows = tables(Tree(page))["plots"]
    by = {r[0].attrs["data-value"]: r for r in rows}
    for key, s in channel_rows(report).items():
        assert int(by[key][1].attrs["data-value"]) == s["plots"]
        if "plots_used" in s:
            assert int(by[key][2].attrs["data-value"]) == s["plots_used"]


def test_blocks_added_by_others_are_rendered(report):
    """``software``, ``options``, ``recording`` and ingest warnings are shown when a report has them."""
    extended = dict(
        report,
        schema_version=2,
        software={"name": "atc-bias-estimator", "version": "9.8.7"},
        options={"iterations": 4, "mode": "staged"},
        recording={
            "span_utc": ["2026-12-04T08:00:00.5Z", "2026-12-04T09:30:00Z"],
            "tables": {"radar": 123},
            "ingest": {"warnings": ["sensor RX has no data"]},
            "sensors": [{"id": "RA", "kind": "radar", "lat_deg": 46.0, "lon_deg": 7.0}],
        },
    )
    html = render_report(extended)
    tree = Tree(html)
    assert "9.8.7" in html and "2026-12-04T08:00:00Z – 2026-12-04T09:30:00Z" in html
    assert "sensor RX has no data" in html
    assert tree.root.find_all(lambda e: e.attrs.get("data-warnings") == "1")
    opts = tables(tree)["options"]
    assert {r[0].all_text(): r[1].all_text() for r in opts} == {"iterations": "4", "mode": "staged"}
    assert [d.attrs["data-id"] for d in tree.root.by_class("site")] == ["RA"]


@pytest.mark.parametrize(
    "minimal",
    [
        {},
        {"sensors": []},
        {"sensors": [{"sensor": "R", "channel": "ssr"}]},
        {"targets": [{"target": "T1"}], "cells": [{"sensor": "W"}], "diagnostics": {"history": [{"iteration": 1}]}},
    ],
)
def test_missing_keys_are_tolerated(minimal):
    html = render_report(minimal)
    assert [e.attrs["data-section"] for e in Tree(html).root.find_all(lambda e: "data-section" in e.attrs)] == list(
        SECTIONS
    )


def test_bad_input_is_a_clear_error():
    with pytest.raises(TypeError, match="report_json"):
        render_report([])  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="figures"):
        render_report({}, "x")  # type: ignore[arg-type]


def test_command_line_writes_the_page(report, figures, tmp_path, capsys):
    import json

    from htmlreport.__main__ import main

    (tmp_path / "r.json").write_text(json.dumps(report))
    (tmp_path / "f.json").write_text(json.dumps(figures))
    assert main([str(tmp_path / "r.json"), "--figures", str(tmp_path / "f.json"), "-o", str(tmp_path / "r.html")]) == 0
    assert (tmp_path / "r.html").read_text(encoding="utf-8") == render_report(report, figures)
    (tmp_path / "bad.json").write_text("{not json")
    assert main([str(tmp_path / "bad.json"), "-o", str(tmp_path / "x.html")]) == 2
    assert "bad.json" in capsys.readouterr().err
    (tmp_path / "list.json").write_text("[]")
    assert main([str(tmp_path / "list.json"), "-o", str(tmp_path / "x.html")]) == 2
    assert "list.json: not a JSON object" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()


# --------------------------------------------------------------------------------------------------
# The bias history page of a sensor
# --------------------------------------------------------------------------------------------------


def test_history_page_draws_every_point_with_its_band(history_page, history_json):

    assert not re.search(r"https?://", history_page)
    tree = Tree(history_page)
    ids = [e.attrs["data-section"] for e in tree.root.find_all(lambda e: "data-section" in e.attrs)]
    assert ids == ["history-summary", "history-alerts", "history-terms"]
    want = {
        (p["job_id"], f"RB/{p['channel']}:{name}"): t
        for p in history_json["points"]
        for name, t in p.items()
        if isinstance(t, dict) and "estimate" in t
    }
    marks = tree.root.by_class("mark")
    assert {(m.attrs["data-job"], m.attrs["data-key"]) for m in marks} == set(want)
    for m in marks:
        t = want[(m.attrs["data-job"], m.attrs["data-key"])]
        panel = m.ancestor(lambda e: "panel" in (e.attrs.get("class") or ""))
        sy = scale_of(panel.attrs["data-y-scale"])
        scale = float(m.attrs["data-scale"])
        assert float(m.attrs["data-value"]) == t["estimate"]
        assert float(m.attrs["data-hi"]) == pytest.approx(t["estimate"] + Z95 * t["sigma"], rel=1e-12)
        dot = m.find_all(lambda e: e.tag == "circle")[0]
        assert float(dot.attrs["cy"]) == pytest.approx(sy(t["estimate"] * scale), abs=PX)
        assert ("unobs" in dot.attrs["class"]) is (not t["observable"])
    rings = tree.root.by_class("alert-ring")
    assert [r.parent.attrs["data-job"] for r in rings] == ["job3"]
    assert len(history_json["alerts"]) == 1 and history_json["alerts"][0]["p_value"] < 0.01
    rows = tables(tree)["history:RB/ssr:azimuth_bias_deg"]
    assert [r[9].all_text() for r in rows] == ["–", "no", "no", "ALERT", "no", "no"]
    # one point, and a history without alerts, still render
    one = synthetic_history(n=1)
    assert "No term moved beyond the threshold" in render_history(one) and one["alerts"] == []
    assert tables(Tree(render_history(one)))["history:RB/ssr:azimuth_bias_deg"][0][9].all_text() == "–"


def test_report_changes_section_states_what_was_compared(report):
    from atcbias import history

    none = Tree(render_report(report)).root.find_all(lambda e: e.attrs.get("data-changes") == "absent")
    assert none  # a report without the block (CLI, older versions) says so
    block = history.change_alerts_block(job_id="j", current={}, earlier={})
    first = {
        **report,
        "change_alerts": {
            **block,
            "sensors": [
                {"sensor": "RA", "previous": None, "compared": 0, "alerts": 0, "history": "/sensors/RA/history"}
            ],
        },
    }
    assert Tree(render_report(first)).root.find_all(lambda e: e.attrs.get("data-changes") == "first")
    alert = synthetic_history()["alerts"][0]
    moved = {
        **report,
        "change_alerts": {
            **block,
            "alerts": [alert],
            "sensors": [
                {
                    "sensor": "RB",
                    "previous": {
                        "job_id": "job2",
                        "recording_id": "rec2",
                        "recording_start_utc": "2026-12-06T08:00:00Z",
                        "recording_end_utc": "2026-12-06T09:30:00Z",
                    },
                    "compared": 2,
                    "alerts": 1,
                    "history": "/sensors/RB/history",
                }
            ],
        },
    }
    rows = tables(Tree(render_report(moved)))["changes:alerts"]
    assert len(rows) == 1 and float(rows[0][8].attrs["data-value"]) == alert["z"]
    assert float(rows[0][6].attrs["data-value"]) == alert["delta"]


def test_heights_table_matches_the_atmosphere_block(report):
    """The summary's heights table shows the report's ``atmosphere`` block: the convention on a standard day
    (``small_full``), and an estimated day's values, sigmas, observability and sources."""
    tabs = tables(Tree(render_report(report, None)))
    block = report["atmosphere"]
    assert block["model"] == "convention"
    rows = {r[0].attrs["data-value"]: r for r in tabs["atmosphere"]}
    assert set(rows) == {"qnh_hpa", "temperature_deviation_k", "geoid_undulation_m"}
    for key, row in rows.items():
        assert float(row[1].attrs["data-value"]) == block[key]["estimate"]
        assert row[4].all_text() == block[key]["source"]
    day = {
        **block,
        "mode": "auto",
        "used": "estimate",
        "model": "physical",
        "qnh_hpa": {"estimate": 1021.5, "sigma": 4.7, "observable": False, "source": "adsb_wam"},
        "temperature_deviation_k": {"estimate": 7.25, "sigma": 0.25, "observable": True, "source": "adsb_wam"},
        "geoid_undulation_m": {"estimate": 0.0, "sigma": 40.0, "observable": None, "source": "isa"},
    }
    page = render_report({**report, "atmosphere": day}, None)
    assert "ISA with the day's QNH, temperature and geoid (option estimate)" in unescape(page)
    rows = {r[0].attrs["data-value"]: r for r in tables(Tree(page))["atmosphere"]}
    for key, want in day.items():
        if isinstance(want, dict):
            row = rows[key]
            assert (float(row[1].attrs["data-value"]), float(row[2].attrs["data-value"])) == (
                want["estimate"],
                want["sigma"],
            )
            assert row[3].all_text() == {True: "yes", False: "no", None: "–"}[want["observable"]]
    assert "the height model is not in this report" in render_report(
        {k: v for k, v in report.items() if k != "atmosphere"}, None
    )


def test_the_association_in_windows_is_accounted_for(report):
    """A report whose association ran in time windows shows their stitching's account, key by key."""
    windows = {
        "windows": 12,
        "window_s": 7200.0,
        "overlap_s": 900.0,
        "joins": 2310,
        "joins_refused": 1,
        "overlap_rows": 801234,
        "overlap_rows_apart": 37,
    }
    association = {"channels": [], "aircraft": 2016, "new_aircraft": 2016, "gates": {}, "windows": windows}
    html = render_report(dict(report, diagnostics=dict(report["diagnostics"], association=association)))
    rows = tables(Tree(html))["association-windows"]
    assert {r[0].all_text(): float(r[1].attrs["data-value"]) for r in rows} == windows
    plain = render_report(
        dict(report, diagnostics=dict(report["diagnostics"], association={**association, "windows": None}))
    )
    assert "association-windows" not in tables(Tree(plain))
