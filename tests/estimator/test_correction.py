"""Corrections of every table (estimator.correction) against a row-by-row reference written from the error
models of recording.md: same numbers, on a recording with radars, ADS-B and WAM."""

from __future__ import annotations

import math

import numpy as np
import pytest

import estimator
from estimator.geodesy import StereographicPlane
from estimator.types import RADAR_TERMS


@pytest.fixture(scope="module")
def corrected():
    import simulator

    sim = simulator.simulate("small_full", 4)
    report = estimator.estimate(sim.recording, {"iterations": 2})
    return sim.recording, report, estimator.correct(sim.recording, report)


def test_radar_rows_match_the_row_by_row_inversion(corrected):
    rec, report, cols = corrected
    sensors = {(s.sensor, s.channel): s for s in report.sensors}
    targets = {t.target: t for t in report.targets}
    rng = np.random.default_rng(1)
    plots = rec.radar
    for i in rng.choice(len(plots), size=400, replace=False):
        s = sensors.get((plots.sensor[i], plots.channel[i]))
        th = [s.terms[n].estimate if s and n in s.terms else 0.0 for n in RADAR_TERMS]
        t = targets.get(plots.track[i])
        d = 0.0
        if t is not None and plots.channel[i] in ("ssr", "modes"):
            term = t.terms.get(f"{plots.channel[i]}_transponder_delay_m")
            d = term.estimate if term else 0.0
        r = (plots.range_m[i] - th[0] - d) / (1 + th[1])
        a = plots.azimuth_deg[i] - th[2]
        for _ in range(3):
            a = plots.azimuth_deg[i] - th[2] - th[3] * math.sin(math.radians(a)) - th[4] * math.cos(math.radians(a))
        assert cols["radar"]["range_m_corrected"][i] == pytest.approx(r, abs=1e-9)
        assert cols["radar"]["azimuth_deg_corrected"][i] == pytest.approx(a % 360.0, abs=1e-12)
        assert cols["radar"]["time_corrected"][i] == pytest.approx(plots.time[i] - th[5], abs=1e-9)


def test_adsb_and_wam_rows_match_the_row_by_row_inversion(corrected):
    rec, report, cols = corrected
    targets = {t.target: t for t in report.targets}
    for i in range(0, len(rec.adsb), 97):
        term = targets.get(rec.adsb.track[i], None)
        dt = term.terms["adsb_time_bias_s"].estimate if term and "adsb_time_bias_s" in term.terms else 0.0
        assert cols["adsb"]["time_corrected"][i] == pytest.approx(rec.adsb.time[i] - dt, abs=1e-9)
    plane = StereographicPlane(*rec.setup.projection_center)
    cells = {(c.sensor, tuple(c.cell)): c for c in report.cells if c.terms["x_bias_m"].observable}
    wam_time = {s.sensor: s.terms["time_bias_s"].estimate for s in report.sensors if s.channel == "wam"}
    size = {w.id: w.cell_size_m for w in rec.setup.wam}
    moved = 0
    for i in range(0, len(rec.wam), 53):
        sensor = rec.wam.sensor[i]
        xy = plane.to_plane(rec.wam.lat_deg[i : i + 1], rec.wam.lon_deg[i : i + 1])[0]
        cell = cells.get((sensor, (int(np.floor(xy[0] / size[sensor])), int(np.floor(xy[1] / size[sensor])))))
        if cell is not None:
            xy = xy - [cell.terms["x_bias_m"].estimate, cell.terms["y_bias_m"].estimate]
            moved += 1
        lat, lon = plane.to_geodetic(xy[None])
        assert cols["wam"]["lat_deg_corrected"][i] == pytest.approx(lat[0], abs=1e-9)
        assert cols["wam"]["lon_deg_corrected"][i] == pytest.approx(lon[0], abs=1e-9)
        assert cols["wam"]["time_corrected"][i] == pytest.approx(rec.wam.time[i] - wam_time.get(sensor, 0.0), abs=1e-9)
    assert moved > 10
