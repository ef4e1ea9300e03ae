"""The concluding step (report, ADS-B comparison, figure data, corrected columns) against references written the
straightforward way (string keys and ``np.unique`` per term, one merge sort of reports and points per radar, a
mask per coverage sector): the same numbers to 1e-12 on a seeded scenario with radars, ADS-B and WAM, and a
progress that names every part."""

from __future__ import annotations

import json

import numpy as np
import pytest

import estimator
from estimator import adsb_reference, figures, pipeline
from estimator.correction import correct
from estimator.encoding import factorize
from estimator.geodesy import StereographicPlane
from estimator.problem import N_TERMS, wam_cells
from estimator.types import RADAR_CHANNELS, RADAR_TERMS, RadarTerm

# --------------------------------------------------------------------------------------------------
# References: the direct forms
# --------------------------------------------------------------------------------------------------


def reference_lookup(keys: np.ndarray, table: dict) -> np.ndarray:
    uniq, inverse = np.unique(keys, return_inverse=True)
    return np.array([table.get(k.item(), 0.0) for k in uniq], dtype=np.float64)[inverse.reshape(-1)]


def reference_correct(rec, report) -> dict:
    """Every table's corrected columns through composite string keys, one ``np.unique`` per term."""
    plots = rec.radar
    key = np.char.add(np.char.add(plots.sensor.astype(str), "\x1f"), plots.channel.astype(str))
    theta = np.zeros((len(plots), N_TERMS))
    for k, name in enumerate(RADAR_TERMS):
        table = {
            f"{s.sensor}\x1f{s.channel}": s.terms[name].estimate
            for s in report.sensors
            if s.channel in RADAR_CHANNELS and name in s.terms
        }
        theta[:, k] = reference_lookup(key, table)
    delay = np.zeros(len(plots))
    for ch, name in (("ssr", "ssr_transponder_delay_m"), ("modes", "modes_transponder_delay_m")):
        rows = np.flatnonzero(plots.channel == ch)
        table = {t.target: t.terms[name].estimate for t in report.targets if name in t.terms}
        delay[rows] = reference_lookup(plots.track[rows], table)
    rng = (plots.range_m - theta[:, RadarTerm.RANGE_BIAS] - delay) / (1.0 + theta[:, RadarTerm.RANGE_GAIN])
    a = plots.azimuth_deg - theta[:, RadarTerm.AZIMUTH_BIAS]
    for _ in range(3):
        ar = np.radians(a)
        a = (
            plots.azimuth_deg
            - theta[:, RadarTerm.AZIMUTH_BIAS]
            - theta[:, RadarTerm.ECCENTRICITY_SIN] * np.sin(ar)
            - theta[:, RadarTerm.ECCENTRICITY_COS] * np.cos(ar)
        )
    out = {
        "radar": {
            "range_m_corrected": rng,
            "azimuth_deg_corrected": np.mod(a, 360.0),
            "time_corrected": plots.time - theta[:, RadarTerm.TIME_BIAS],
        }
    }
    table = {t.target: t.terms["adsb_time_bias_s"].estimate for t in report.targets if "adsb_time_bias_s" in t.terms}
    out["adsb"] = {"time_corrected": rec.adsb.time - reference_lookup(rec.adsb.track, table)}
    tab = rec.wam
    plane = StereographicPlane(*rec.setup.projection_center)
    xy = plane.to_plane(tab.lat_deg, tab.lon_deg)
    time_c = tab.time.copy()
    for sensor in rec.setup.wam:
        rows = tab.sensor == sensor.id
        row = next((s for s in report.sensors if s.sensor == sensor.id and s.channel == "wam"), None)
        if row is not None:
            time_c[rows] = tab.time[rows] - row.terms["time_bias_s"].estimate
        idx = np.flatnonzero(rows)
        cells = wam_cells(xy[idx], sensor.cell_size_m)
        keys = np.char.add(np.char.add(cells[:, 0].astype(str), ","), cells[:, 1].astype(str))
        mine = [c for c in report.cells if c.sensor == sensor.id and c.terms["x_bias_m"].observable]
        for axis, name in ((0, "x_bias_m"), (1, "y_bias_m")):
            xy[idx, axis] -= reference_lookup(keys, {f"{c.cell[0]},{c.cell[1]}": c.terms[name].estimate for c in mine})
    lat, lon = plane.to_geodetic(xy)
    out["wam"] = {"lat_deg_corrected": lat, "lon_deg_corrected": lon, "time_corrected": time_c}
    return out


def reference_interpolation(report_track, report_time, report_xy, track, time, max_gap_s):
    """Reports and points merged in one (aircraft, time, report-first) sort; each point between the last report
    before it and the first after it."""
    m, n = report_track.shape[0], track.shape[0]
    ok, ref = np.zeros(n, dtype=bool), np.full((n, 2), np.nan)
    order = np.lexsort(
        (
            np.r_[np.zeros(m, np.int8), np.ones(n, np.int8)],
            np.r_[report_time, time],
            np.r_[report_track, track],
        )
    )
    is_report = order < m
    pos = np.arange(order.size)
    last = np.maximum.accumulate(np.where(is_report, pos, -1))
    following = np.minimum.accumulate(np.where(is_report, pos, order.size)[::-1])[::-1]
    for at in np.flatnonzero(~is_report):
        k = order[at] - m
        if last[at] < 0 or following[at] >= order.size:
            continue
        lo, hi = order[last[at]], order[following[at]]
        gap = report_time[hi] - report_time[lo]
        if report_track[lo] != track[k] or report_track[hi] != track[k]:
            continue
        if not (np.isfinite(time[k]) and gap > 0 and gap <= max_gap_s):
            continue
        f = (time[k] - report_time[lo]) / gap
        ok[k] = True
        ref[k] = report_xy[lo] + f * (report_xy[hi] - report_xy[lo])
    return ok, ref


def reference_coverage_ranges(problem) -> list[tuple[list, list]]:
    """Per channel the 99th-percentile range and median height of each sector, one mask per sector."""
    out = []
    width = 360.0 / figures.COVERAGE_SECTORS
    for c in range(len(problem.channels)):
        m = np.flatnonzero(problem.channel == c)
        m = m[:: max(1, m.size // 200_000)]
        sec = np.minimum((problem.azimuth_deg[m] // width).astype(np.int64), figures.COVERAGE_SECTORS - 1)
        r99, h = np.zeros(figures.COVERAGE_SECTORS), np.zeros(figures.COVERAGE_SECTORS)
        for s in np.unique(sec):
            r99[s] = np.quantile(problem.range_m[m][sec == s], 0.99)
            h[s] = np.median(problem.height_m[m][sec == s])
        out.append((r99, h))
    return out


# --------------------------------------------------------------------------------------------------
# Fixtures
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished():
    """(problem, final state) of the seeded small_full scenario (radars, ADS-B, WAM)."""
    import simulator

    rec = simulator.simulate("small_full", 3).recording
    problem = estimator.prepare(rec, {"iterations": 2})
    state = pipeline.initial_state(problem)
    while not state.done:
        parts = [estimator.track_pass(problem, state, c) for c in estimator.track_chunks(problem, 2)]
        state = estimator.fuse(problem, state, parts)
    return problem, state


def assert_columns_equal(got: dict, want: dict) -> None:
    assert got.keys() == want.keys()
    for table in want:
        assert got[table].keys() == want[table].keys()
        for name, values in want[table].items():
            np.testing.assert_allclose(got[table][name], values, rtol=1e-12, atol=0, err_msg=f"{table}.{name}")


# --------------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "values",
    [
        np.array(["R2", "R1", "R2", "R3", "R1"]),
        np.array(["", "a", "", "bb"]),
        np.array([f"T{k % 37:03d}-{k % 5}" for k in range(2000)]),  # many distinct: hashed
        np.array([""] * 50 + [f"x{k}" for k in range(40)]),
        np.array([], dtype="<U3"),
        np.array([3, 1, 3, 2]),
    ],
)
def test_factorize_is_np_unique(values):
    uniq, inverse = factorize(values)
    want_uniq, want_inverse = np.unique(values, return_inverse=True)
    np.testing.assert_array_equal(uniq, want_uniq)
    np.testing.assert_array_equal(inverse, want_inverse.reshape(-1))


def test_interpolation_matches_the_merge_of_reports_and_points():
    rng = np.random.default_rng(7)
    m, n = 4000, 3000
    report_track = rng.integers(0, 30, m)
    report_time = np.round(rng.uniform(0.0, 400.0, m), 1)  # rounded: ties between reports and with points
    report_time[rng.choice(m, 40, replace=False)] = np.nan
    report_xy = rng.normal(size=(m, 2)) * 1000.0
    track = rng.integers(0, 32, n)  # tracks 30, 31 have no reports
    time = np.round(rng.uniform(-10.0, 410.0, n), 1)
    time[:20] = report_time[:20]
    time[20:30] = np.nan
    track[:20] = report_track[:20]
    for gap in (adsb_reference.ADSB_MAX_GAP_S, 0.5):
        ok, ref = adsb_reference.interpolate_reports(report_track, report_time, report_xy, track, time, gap)
        want_ok, want_ref = reference_interpolation(report_track, report_time, report_xy, track, time, gap)
        assert want_ok.sum() > (1000 if gap > 1 else 10)
        np.testing.assert_array_equal(ok, want_ok)
        np.testing.assert_array_equal(ref, want_ref)
        order = adsb_reference.report_order(report_track, report_time)
        ok2, ref2 = adsb_reference.interpolate_reports(report_track, report_time, report_xy, track, time, gap, order)
        np.testing.assert_array_equal(ok2, ok)
        np.testing.assert_array_equal(ref2, ref)


def test_corrected_columns_match_the_string_key_reference(finished):
    problem, state = finished
    report = estimator.finish(problem, state)
    assert {"adsb", "wam"} <= set(problem.recording.table_counts())
    assert_columns_equal(correct(problem.recording, report), reference_correct(problem.recording, report))


def test_coverage_matches_one_mask_per_sector(finished):
    problem, _ = finished
    got = figures.coverage(problem)
    for entry, (r99, h) in zip(got, reference_coverage_ranges(problem), strict=True):
        assert entry["range_p99_m"] == figures._round(r99, 0)
        assert sum(entry["counts"]) > 0
    assert len(got) == len(problem.channels) and h.shape == (figures.COVERAGE_SECTORS,)


def test_conclude_is_its_parts_and_names_every_part(finished):
    """conclude = the report of the ADS-B comparison made once, the figure data and the corrected columns, each
    as the public functions make them alone; its progress names each part, never goes back and stays within
    the concluding share."""
    problem, state = finished
    calls: list[tuple[str, float, str]] = []
    outcome = estimator.conclude(
        problem, state, figures=True, progress=lambda stage, fraction, step: calls.append((stage, fraction, step))
    )
    comparison = adsb_reference.adsb_comparison(problem, state)
    report = estimator.finish(problem, state)
    assert json.dumps(outcome.report.to_json(), sort_keys=True) == json.dumps(report.to_json(), sort_keys=True)
    want_figures = figures.figure_data(problem, state, report, comparison)
    assert json.dumps(outcome.figures, sort_keys=True) == json.dumps(want_figures, sort_keys=True)
    assert_columns_equal(outcome.corrected, reference_correct(problem.recording, report))
    adsb_block = [s.extra["accuracy"]["adsb_reference"] for s in report.sensors if s.channel in RADAR_CHANNELS]
    assert any(block["plots"] > 0 for block in adsb_block)

    stages = [(stage, step) for stage, _, step in calls]
    assert stages[:2] == [("report", "ADS-B comparison"), ("report", "bias tables")]
    assert stages[2][0] == "figures" and stages[2][1].startswith("residuals: chunk 1 of ")
    assert ("figures", "coverage") in stages
    assert stages[-3:] == [("correcting", "radar table"), ("correcting", "adsb table"), ("correcting", "wam table")]
    fractions = [f for _, f, _ in calls]
    assert fractions == sorted(fractions)
    assert fractions[0] == pytest.approx(1.0 - pipeline.CONCLUDING_SHARE)
    assert fractions[-1] < 1.0 - pipeline.CONCLUDING_SHARE * (1.0 - sum(pipeline.CONCLUDING_STEPS.values())) + 1e-12
