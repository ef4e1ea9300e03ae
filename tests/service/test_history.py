"""Bias history across recordings and the change alert, on SQLite and PostgreSQL.

A sequence of five simulated recordings of the ``small`` preset's two radars (16 aircraft, 20 minutes each, one
day apart) is estimated by the job steps of ``worker.jobs`` (as the workers run them) for one API key; from the
fourth recording on, the azimuth bias of RB's SSR channel is 0.25° larger (a step change, as after a maintenance).
The jobs finish out of recording order (recordings 1, 2, 3, 5, 4), so that ordering by recording start, not by
finish time, is what is tested. Then the API (in-process, same database and storage) serves the history.

Step size: the sigma of RB/ssr's azimuth bias from one such recording is about 0.028° (σ_Δ ≈ 0.036° for a
difference), so the expected z of the step is ≈ 7 and it is detected with probability
Φ(7 − 3) ≈ 0.99997; a 0.05° step (z ≈ 1.4) would be detected with probability ≈ 0.06 from recordings this
small, which is why the test's step is larger (the minimum step detected half the time is 3 σ_Δ).

No false alarm: the other comparisons of this sequence (4 consecutive pairs × every observable term of the
four channels, minus the one with the step) carry no change, and none may alert. The pure test function is
checked against its closed form and by a seeded Monte Carlo (20 comparisons without change: no alert; 100,000:
the alert rate within 4 binomial sigmas of 2·Φ̄(3) = 0.0027).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.stats import norm

from api.app import create_app
from api.schemas import ReportOut, SensorHistoryOut
from atcbias import history
from atcbias.db import access
from atcbias.settings import Settings
from atcbias.storage import open_storage
from tests.htmlreport.conftest import Tree, tables
from tests.service.test_worker_steps import store_recording
from worker import jobs
from worker.runtime import Runtime

STEP_DEG = 0.25
STEP_FROM = 3  # recordings 3 and 4 (0-based) carry the step
N_RECORDINGS = 5
FINISH_ORDER = (0, 1, 2, 4, 3)
SEED = 21
OPTIONS = {"iterations": 2}
URL = re.compile(r"https?://", re.I)


def scenario(day: int, step_deg: float):
    """The ``small`` preset with 16 aircraft over 20 minutes, ``day`` days after its start, RB/ssr's azimuth
    bias raised by ``step_deg``."""
    import simulator

    sc = simulator.presets.small()
    radars = list(sc.radars)
    rb = radars[1]
    channels = tuple(
        dataclasses.replace(c, azimuth_bias_deg=c.azimuth_bias_deg + step_deg) if c.channel == "ssr" else c
        for c in rb.channels
    )
    radars[1] = dataclasses.replace(rb, channels=channels)
    return dataclasses.replace(
        sc,
        radars=tuple(radars),
        start_time_s=sc.start_time_s + 86400.0 * day,
        date=f"2026-12-{4 + day:02d}",
        fleet=dataclasses.replace(sc.fleet, n_aircraft=16),
        duration_s=1200.0,
    )


@pytest.fixture(scope="module")
def recording_dirs(tmp_path_factory) -> list[Path]:
    import simulator
    from simulator.cli import write_simulation

    out = []
    for day in range(N_RECORDINGS):
        sim = simulator.simulate(scenario(day, STEP_DEG if day >= STEP_FROM else 0.0), SEED + day)
        d = tmp_path_factory.mktemp(f"rec{day}")
        write_simulation(sim, d, "csv")
        out.append(d)
    return out


@pytest.fixture(scope="module", params=["sqlite", pytest.param("postgresql", marks=pytest.mark.service)])
def deployment(request, recording_dirs, tmp_path_factory):
    """One key's five jobs run to the end by the job steps, and an in-process API on the same database and
    storage; also a second key with nothing."""
    url = request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "pg_url")
    settings = Settings(_env_file=None, data_dir=tmp_path_factory.mktemp("history") / "data", database_url=url)
    settings.ensure_dirs()
    rt = Runtime(settings=settings, storage=open_storage(settings), worker="test-worker")
    jobs.clear_caches()
    with rt.session() as s:
        key, token = access.create_api_key(s, name="history")
        key_id = key.id
        other_token = access.create_api_key(s, name="someone else")[1]
    recordings = [store_recording(rt, key_id, d) for d in recording_dirs]
    job_ids: list[str | None] = [None] * N_RECORDINGS
    for i in FINISH_ORDER:
        with rt.session() as s:
            job_ids[i] = access.create_job(
                s, api_key_id=key_id, recording_id=recordings[i], options=OPTIONS, chunks=2
            ).id
        jobs.run_inline(rt, job_ids[i])
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        yield {
            "client": client,
            "auth": {"Authorization": f"Bearer {token}"},
            "other": {"Authorization": f"Bearer {other_token}"},
            "jobs": job_ids,
            "recordings": recordings,
        }


def _is_term(v) -> bool:
    return isinstance(v, dict) and "estimate" in v


def _terms(rows: list[dict]) -> dict[tuple[str, str, str], dict]:
    """``(job_id, channel, term)`` → term of the history rows."""
    return {(r["job_id"], r["channel"], k): v for r in rows for k, v in r.items() if _is_term(v)}


def _jobs(rows: list[dict]) -> list[str]:
    return list(dict.fromkeys(r["job_id"] for r in rows))


# --------------------------------------------------------------------------------------------------
# The pure test function
# --------------------------------------------------------------------------------------------------


def test_compare_terms_closed_form():
    a = {"estimate": 0.10, "sigma": 0.03, "observable": True}
    b = {"estimate": 0.25, "sigma": 0.04, "observable": True}
    got = history.compare_terms(a, b)
    assert got["delta"] == pytest.approx(0.15, abs=1e-15)
    assert got["combined_sigma"] == pytest.approx(0.05, rel=1e-12)  # 3-4-5
    assert got["z"] == pytest.approx(3.0, rel=1e-12)
    assert got["p_value"] == pytest.approx(0.0026997960632601866, rel=1e-9)
    assert history.FALSE_ALARM_RATE == pytest.approx(2 * norm.sf(3.0), rel=1e-15)
    assert got["alert"] == (abs(got["z"]) > 3.0)  # on the boundary: the inequality is strict
    assert history.compare_terms(a, {**b, "estimate": 0.2501})["alert"] is True
    assert history.compare_terms(a, {**b, "estimate": 0.2499})["alert"] is False
    for z in (0.0, 0.5, 1.96, 3.0, 5.0, 8.0, 20.0):  # the p-value is scipy's two-sided normal tail
        got = history.compare_terms({"estimate": 0.0, "sigma": 0.6}, {"estimate": z, "sigma": 0.8})
        assert got["p_value"] == pytest.approx(2 * norm.sf(z), rel=1e-12, abs=1e-300)
    assert history.compare_terms(a, {**b, "observable": False}) is None
    assert history.compare_terms({**a, "reference": True}, b) is None
    assert history.compare_terms(a, {**b, "sigma": None}) is None
    assert history.compare_terms({**a, "sigma": 0.0}, {**b, "sigma": 0.0}) is None


def _point(job: str, rec: str, start: str, estimate: float, sigma: float, site=(40.0, -4.0, 700.0)) -> dict:
    return {
        "job_id": job,
        "recording_id": rec,
        "job_finished_at": None,
        "recording_start_utc": start,
        "recording_end_utc": start,
        "site": dict(zip(("lat_deg", "lon_deg", "alt_m"), site, strict=True)),
        "channels": [
            {
                "channel": "ssr",
                "terms": [{"term": "azimuth_bias_deg", "estimate": estimate, "sigma": sigma, "observable": True}],
            }
        ],
    }


def test_monte_carlo_no_change_gives_the_nominal_false_alarm_rate():
    """Two estimates of an unchanged term drawn from their sigmas: 20 comparisons (the acceptance's count) give
    no alert; 100,000 give alerts at 2·Φ̄(3) = 0.0027 within 4 binomial sigmas; and the same draws with a step
    of 5 σ_Δ alert at Φ(5 − 3) + Φ(−8) = 0.977 within 4 binomial sigmas."""
    rng = np.random.default_rng(20261216)
    truth, s1, s2 = 0.12, 0.028, 0.021
    combined = math.hypot(s1, s2)

    def alerts(n: int, step: float) -> int:
        x1 = truth + s1 * rng.standard_normal(n)
        x2 = truth + step + s2 * rng.standard_normal(n)
        return sum(
            history.compare_terms(
                {"estimate": float(a), "sigma": s1, "observable": True},
                {"estimate": float(b), "sigma": s2, "observable": True},
            )["alert"]
            for a, b in zip(x1, x2, strict=True)
        )

    assert alerts(20, 0.0) == 0
    n = 100_000
    p0 = 2 * norm.sf(3.0)
    assert abs(alerts(n, 0.0) / n - p0) < 4 * math.sqrt(p0 * (1 - p0) / n)
    n = 20_000
    p1 = norm.cdf(5.0 - 3.0) + norm.cdf(-5.0 - 3.0)
    assert abs(alerts(n, 5.0 * combined) / n - p1) < 4 * math.sqrt(p1 * (1 - p1) / n)


def test_series_skips_same_recording_and_moved_sites():
    p = [
        _point("j1", "r1", "2026-12-01T08:00:00Z", 0.10, 0.01),
        _point("j2", "r1", "2026-12-01T08:00:00Z", 0.20, 0.01),  # a second job of r1: not independent
        _point("j3", "r2", "2026-12-02T08:00:00Z", 0.30, 0.01),
        _point("j4", "r3", "2026-12-03T08:00:00Z", 0.90, 0.01, site=(40.1, -4.0, 700.0)),  # the radar moved
        _point("j5", "r4", "2026-12-04T08:00:00Z", 0.90, 0.01, site=(40.1, -4.0, 700.0)),
    ]
    p[1]["job_finished_at"] = "2026-12-10T00:00:00Z"
    changes = history.series_changes("RB", reversed(p))
    assert [(c["previous"]["job_id"], c["current"]["job_id"]) for c in changes] == [("j2", "j3"), ("j4", "j5")]
    assert changes[0]["alert"] and not changes[1]["alert"]
    block = history.change_alerts_block(job_id="j3", current={"RB": p[2]}, earlier={"RB": [p[0], p[1], p[3]]})
    assert block["sensors"][0]["previous"]["job_id"] == "j2" and len(block["alerts"]) == 1
    first = history.change_alerts_block(job_id="j1", current={"RB": p[0]}, earlier={"RB": p[2:]})
    assert first["sensors"][0]["previous"] is None and first["alerts"] == [] and first["sensors"][0]["compared"] == 0


# --------------------------------------------------------------------------------------------------
# Through the service
# --------------------------------------------------------------------------------------------------


def test_step_change_is_detected_and_nothing_else_alerts(deployment):
    c, h, job_ids = deployment["client"], deployment["auth"], deployment["jobs"]
    r = c.get("/sensors/RB/history", headers=h)
    assert r.status_code == 200, r.text
    SensorHistoryOut.model_validate(r.json())
    body = r.json()
    assert r.headers["X-Total-Count"] == "10" and body["total"] == 10  # 5 jobs × RB's ssr and modes
    assert [(p["job_id"], p["channel"]) for p in body["points"]] == [(j, c) for j in job_ids for c in ("ssr", "modes")]
    starts = [history.parse_utc(p["span"][0]) for p in body["points"][::2]]  # by recording start, not by finish
    assert all(b - a > timedelta(hours=23) for a, b in zip(starts, starts[1:], strict=False))
    assert all(p["span"] == [p["recording_start_utc"], p["recording_end_utc"]] for p in body["points"])
    assert set(body["points"][0]) >= {"job_id", "recording_id", "span", "channel", "azimuth_bias_deg", "site"}
    assert [a["current"]["job_id"] for a in body["alerts"]] == [job_ids[STEP_FROM]]
    alert = body["alerts"][0]
    assert (alert["sensor"], alert["channel"], alert["term"]) == ("RB", "ssr", "azimuth_bias_deg")
    assert alert["previous"]["job_id"] == job_ids[STEP_FROM - 1] and alert["unit"] == "deg"
    assert alert["p_value"] < 0.01 and alert["z"] > 3.0
    assert alert["job_id"] == job_ids[STEP_FROM]  # the contract's names: change = delta, sigma = combined
    assert (alert["change"], alert["sigma"]) == (alert["delta"], alert["combined_sigma"])
    # the numbers are those of the two points
    terms = _terms(body["points"])
    before, after = (terms[(job_ids[i], "ssr", "azimuth_bias_deg")] for i in (STEP_FROM - 1, STEP_FROM))
    assert alert["delta"] == pytest.approx(after["estimate"] - before["estimate"], rel=1e-12)
    assert alert["combined_sigma"] == pytest.approx(math.hypot(before["sigma"], after["sigma"]), rel=1e-12)
    assert alert["p_value"] == pytest.approx(2 * norm.sf(abs(alert["z"])), rel=1e-9)
    assert after["change"]["alert"] and after["change"]["previous_job_id"] == job_ids[STEP_FROM - 1]
    # the step, within 4 sigma of the difference
    assert abs(alert["delta"] - STEP_DEG) < 4 * alert["combined_sigma"]
    # no false alert: every other comparison of both radars (no change) stays below 3 sigma
    compared = 0
    for sensor in ("RA", "RB"):
        points = c.get(f"/sensors/{sensor}/history", headers=h).json()["points"]
        for (job, channel, name), t in _terms(points).items():
            if t["change"] is None:
                assert job == job_ids[0] or not t["observable"] or t["reference"], (sensor, channel, name)
                continue
            if (sensor, channel, name, job) == ("RB", "ssr", "azimuth_bias_deg", job_ids[STEP_FROM]):
                continue
            compared += 1
            assert not t["change"]["alert"], (sensor, channel, name, t["change"])
    assert compared >= 70, compared  # 4 pairs × 4 channels × (5–6 observable terms) − 1


def test_report_of_the_new_job_lists_the_alert(deployment):
    c, h, job_ids = deployment["client"], deployment["auth"], deployment["jobs"]
    reports = [c.get(f"/jobs/{j}/report", headers=h).json() for j in job_ids]
    for rep in reports:
        ReportOut.model_validate(rep)
    blocks = [rep["change_alerts"] for rep in reports]
    assert all(b["test"]["threshold_z"] == 3.0 for b in blocks)
    assert {s["sensor"]: s["previous"] for s in blocks[0]["sensors"]} == {"RA": None, "RB": None}
    assert blocks[0]["alerts"] == [] and all(s["compared"] == 0 for s in blocks[0]["sensors"])
    for i in (1, 2):
        assert blocks[i]["alerts"] == []
        assert {s["previous"]["job_id"] for s in blocks[i]["sensors"]} == {job_ids[i - 1]}
    # recording 4 (0-based 3) finished last: compared with recording 3, the latest earlier by recording start
    step = blocks[STEP_FROM]
    assert {s["sensor"]: s["previous"]["job_id"] for s in step["sensors"]} == {
        "RA": job_ids[STEP_FROM - 1],
        "RB": job_ids[STEP_FROM - 1],
    }
    assert [(a["sensor"], a["channel"], a["term"]) for a in step["alerts"]] == [("RB", "ssr", "azimuth_bias_deg")]
    assert step["alerts"][0]["p_value"] < 0.01
    assert {s["sensor"]: s["alerts"] for s in step["sensors"]} == {"RA": 0, "RB": 1}
    # recording 5 finished before recording 4: at that time its previous recording was recording 3
    late = blocks[STEP_FROM + 1]
    assert {s["previous"]["job_id"] for s in late["sensors"]} == {job_ids[STEP_FROM - 1]}
    assert [(a["sensor"], a["channel"], a["term"]) for a in late["alerts"]] == [("RB", "ssr", "azimuth_bias_deg")]
    assert step["sensors"][1]["history"] == "/sensors/RB/history"
    # and the HTML report shows the section
    page = c.get(f"/jobs/{job_ids[STEP_FROM]}/report.html", headers=h).text
    tree = Tree(page)
    assert tables(tree)["changes:alerts"][0][0].attrs["data-value"] == "RB/ssr"
    first = Tree(c.get(f"/jobs/{job_ids[0]}/report.html", headers=h).text)
    assert first.root.find_all(lambda e: e.attrs.get("data-changes") == "first")


def test_filters_pagination_and_csv(deployment):
    c, h, job_ids = deployment["client"], deployment["auth"], deployment["jobs"]
    q = {"channel": "ssr", "term": "azimuth_bias_deg"}
    body = c.get("/sensors/RB/history", params=q, headers=h).json()
    assert {(ch, t) for _, ch, t in _terms(body["points"])} == {("ssr", "azimuth_bias_deg")}
    assert body["total"] == 5 and _jobs(body["points"]) == job_ids and len(body["alerts"]) == 1
    assert c.get("/sensors/RB/history", params={"channel": "psr"}, headers=h).json()["total"] == 0  # RB has none
    assert c.get("/sensors/RB/history", params={"term": "nothing"}, headers=h).json()["points"] == []
    r = c.get("/sensors/RB/history", params={"channel": "ssr", "limit": 2, "offset": 2}, headers=h)
    assert _jobs(r.json()["points"]) == job_ids[2:4]
    assert r.headers["X-Total-Count"] == "5" and 'rel="next"' in r.headers["Link"] and "offset=4" in r.headers["Link"]
    assert [a["job_id"] for a in r.json()["alerts"]] == [job_ids[STEP_FROM]]  # its later point is on this page
    assert c.get("/sensors/RB/history", params={"channel": "ssr", "limit": 2}, headers=h).json()["alerts"] == []
    full = c.get("/sensors/RB/history", headers=h).json()
    t2, t3 = full["points"][4]["span"][0], full["points"][6]["span"][0]
    window = c.get("/sensors/RB/history", params={"from": t2, "to": t3}, headers=h).json()
    assert _jobs(window["points"]) == job_ids[2:4]
    naive = t2.replace("Z", "")  # a time without zone is UTC
    assert c.get("/sensors/RB/history", params={"from": naive}, headers=h).json()["total"] == 6
    assert c.get("/sensors/RB/history", params={"limit": 0}, headers=h).status_code == 422
    assert c.get("/sensors/RB/history", params={"format": "xml"}, headers=h).status_code == 422
    # CSV: by ?format=csv or Accept: text/csv; one row per point (job and channel), a term t as the columns
    # t, t_unit, t_sigma, t_ci95_low, ... and t_change_*; the JSON's numbers
    for kw in ({"params": {"format": "csv"}, "headers": h}, {"headers": {**h, "Accept": "text/csv"}}):
        r = c.get("/sensors/RB/history", **kw)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv"), r.text[:200]
        assert r.headers["X-Total-Count"] == "10" and "attachment" in r.headers["Content-Disposition"]
        assert "Accept" in [v.strip() for v in r.headers["Vary"].split(",")]
        rows = list(csv.DictReader(io.StringIO(r.text)))
        assert len(rows) == len(full["points"])
        for row, p in zip(rows, full["points"], strict=True):
            assert (row["job_id"], row["sensor"], row["channel"]) == (p["job_id"], "RB", p["channel"])
            assert history.parse_utc(row["recording_start_utc"]) == history.parse_utc(p["span"][0])
            for name, t in p.items():
                if not _is_term(t):
                    continue
                assert float(row[name]) == t["estimate"] and float(row[f"{name}_sigma"]) == t["sigma"]
                assert float(row[f"{name}_ci95_low"]) == t["ci95"][0] and row[f"{name}_unit"] == t["unit"]
                assert row[f"{name}_change_alert"] == ("" if t["change"] is None else str(t["change"]["alert"]))
                if t["change"] is not None:
                    assert float(row[f"{name}_change_z"]) == t["change"]["z"]
        alerts = [
            (row["job_id"], row["channel"], k)
            for row in rows
            for k, v in row.items()
            if k.endswith("_change_alert") and v == "True"
        ]
        assert alerts == [(job_ids[STEP_FROM], "ssr", "azimuth_bias_deg_change_alert")]


def test_csv_cells_cannot_be_formulas():
    from api.routes.history import history_csv

    point = _point('=HYPERLINK("x")', "r1", "2026-12-01T08:00:00Z", -0.1, 0.01)
    point["channels"][0]["terms"][0].update(reference=False, unit="deg")
    rows = list(csv.DictReader(io.StringIO(history_csv("@SUM(A1)", history.history_rows([point], [])))))
    assert rows[0]["sensor"] == "'@SUM(A1)" and rows[0]["job_id"].startswith("'=")
    assert rows[0]["azimuth_bias_deg"] == "-0.1"  # numbers stay numbers
    assert history_csv("RB", []).startswith("job_id,recording_id,")  # no rows: the header still


def test_tenancy_and_unknown_sensor(deployment):
    c, h, other = deployment["client"], deployment["auth"], deployment["other"]
    for path in ("/sensors/RB/history", "/sensors/RB/history.html"):
        r = c.get(path, headers=other)  # another key sees nothing of this key's jobs
        assert r.status_code == 404 and r.json()["error"]["code"] == "not_found", r.text
        assert r.json()["error"]["details"] == {"sensor": "RB"}
        r = c.get(path.replace("RB", "NOPE"), headers=h)
        assert r.status_code == 404 and set(r.json()["error"]) == {"code", "message", "details"}
        assert "NOPE" in r.json()["error"]["message"]
        assert c.get(path).status_code == 401


def test_history_page_renders_the_series(deployment):
    c, h, job_ids = deployment["client"], deployment["auth"], deployment["jobs"]
    r = c.get("/sensors/RB/history.html", headers=h)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in r.headers["Content-Security-Policy"]
    html = r.text
    assert not URL.search(html), "the page names a URL"
    full = c.get("/sensors/RB/history", headers=h).json()
    tree = Tree(html)
    marks = tree.root.by_class("mark")
    want = _terms(full["points"])
    seen = set()
    for m in marks:
        channel, name = m.attrs["data-key"].split("/", 1)[1].split(":")
        t = want[(m.attrs["data-job"], channel, name)]
        seen.add((m.attrs["data-job"], channel, name))
        assert float(m.attrs["data-value"]) == t["estimate"]
        assert float(m.attrs["data-lo"]) == t["ci95"][0] and float(m.attrs["data-hi"]) == t["ci95"][1]
        assert m.attrs["data-alert"] == ("1" if (t["change"] or {}).get("alert") else "0")
    assert seen == set(want)
    rings = tree.root.by_class("alert-ring")
    assert len(rings) == 1 and rings[0].parent.attrs["data-job"] == job_ids[STEP_FROM]
    assert rings[0].parent.attrs["data-key"] == "RB/ssr:azimuth_bias_deg"
    tab = tables(tree)["history:RB/ssr:azimuth_bias_deg"]
    assert [row[1].attrs["data-value"] for row in tab] == job_ids
    assert [row[9].all_text() for row in tab].count("ALERT") == 1
    assert tables(tree)["history:alerts"][0][1].attrs["data-value"] == "azimuth_bias_deg"
