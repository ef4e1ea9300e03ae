"""Correction of every measurement with the estimated biases (paper 3.3, 3.4, 3.7, 3.9: "biases are
corrected and all measurements retransformed").

Correcting a measurement subtracts its bias terms (recording.md, sign conventions); rows of channels or
aircraft without an estimate keep the terms that exist (others count as 0).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from estimator import geodesy
from estimator.encoding import distinct_cells, factorize
from estimator.problem import N_TERMS, wam_cells
from estimator.results import EstimationReport
from estimator.types import RADAR_CHANNELS, RADAR_TERMS, RadarTerm, Recording


def lookup(keys: np.ndarray, table: dict, default: float = 0.0) -> np.ndarray:
    """(n,) ``table[keys[i]]`` (``default`` where absent): one dictionary look-up per distinct key
    (:func:`factorize`).

    ``keys`` (n,) of any sortable dtype; for composite keys pass a structured or string array."""
    if keys.shape[0] == 0:
        return np.zeros(0)
    uniq, inverse = factorize(keys)
    return _values(uniq, table, default)[inverse]


def _values(uniq: np.ndarray, table: dict, default: float = 0.0) -> np.ndarray:
    return np.array([table.get(k.item() if hasattr(k, "item") else k, default) for k in uniq], dtype=np.float64)


def correct(
    recording: Recording,
    report: EstimationReport,
    progress: Callable[[str, float], None] | None = None,
    tables: tuple[str, ...] = ("radar", "adsb", "wam"),
) -> dict[str, dict[str, np.ndarray]]:
    """Corrected columns of every table of ``tables`` from the report's estimates (rows in the order of
    ``recording``; a table is corrected on its own, so one table's columns are the same whichever others are
    asked for). ``progress(step, fraction)`` before each table (``radar table``, ``adsb table``, ``wam
    table``), the fraction (0–1) of the rows done.

    Per-aircraft terms follow the ``track`` labels as they are: pass the recording the estimation
    labelled (:attr:`estimator.pipeline.Outcome.recording`, or ``problem.recording``), whose labels the
    report's targets name. Rows without a label get the sensor terms only.

    Radar:

    range_corrected = (range − ΔR − ΔR_j) / (1 + K); azimuth_corrected solves
    azimuth = a + Δθ + Δθ₁ sin a + Δθ₂ cos a for a (fixed point); time_corrected = time − Δt.
    Rows of channels or aircraft without an estimate keep the terms that exist (others count as 0).
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    tell = progress or (lambda step, fraction: None)
    counts = recording.table_counts()
    total = max(sum(counts.values()), 1)
    if "radar" in tables and recording.radar is not None:
        tell("radar table", 0.0)
        out["radar"] = _corrected_radar(recording, report)
    if "adsb" in tables and recording.adsb is not None and len(recording.adsb):
        tell("adsb table", counts.get("radar", 0) / total)
        out["adsb"] = _corrected_adsb(recording, report)
    if "wam" in tables and recording.wam is not None and len(recording.wam):
        tell("wam table", (counts.get("radar", 0) + counts.get("adsb", 0)) / total)
        out["wam"] = _corrected_wam(recording, report)
    return out


def _corrected_radar(recording: Recording, report: EstimationReport) -> dict[str, np.ndarray]:
    """Range, azimuth and time of every radar plot less its channel's terms and its aircraft's delay."""
    plots = recording.radar
    assert plots is not None
    n = len(plots)
    sensors, sensor_code = factorize(plots.sensor)
    channels, channel_code = factorize(plots.channel)
    pair = sensor_code * len(channels) + channel_code  # each row's (sensor, channel), as one index
    pairs = [(str(s), str(c)) for s in sensors for c in channels]
    theta = np.zeros((n, N_TERMS))
    for k, name in enumerate(RADAR_TERMS):
        estimates = {
            (s.sensor, s.channel): s.terms[name].estimate
            for s in report.sensors
            if s.channel in RADAR_CHANNELS and name in s.terms
        }
        theta[:, k] = np.array([estimates.get(key, 0.0) for key in pairs], dtype=np.float64)[pair]
    delay = np.zeros(n)
    tracks, track_code = factorize(plots.track)
    for ch, name in (("ssr", "ssr_transponder_delay_m"), ("modes", "modes_transponder_delay_m")):
        if ch not in channels:
            continue
        rows = np.flatnonzero(channel_code == int(np.searchsorted(channels, ch)))
        values = _values(tracks, {t.target: t.terms[name].estimate for t in report.targets if name in t.terms})
        delay[rows] = values[track_code[rows]]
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
    return {
        "range_m_corrected": rng,
        "azimuth_deg_corrected": np.mod(a, 360.0),
        "time_corrected": plots.time - theta[:, RadarTerm.TIME_BIAS],
    }


def _corrected_adsb(recording: Recording, report: EstimationReport) -> dict[str, np.ndarray]:
    """time_corrected = time − Δt_j: the instant whose position the report carries."""
    tab = recording.adsb
    delay = lookup(
        tab.track,
        {t.target: t.terms["adsb_time_bias_s"].estimate for t in report.targets if "adsb_time_bias_s" in t.terms},
    )
    return {"time_corrected": tab.time - delay}


def _corrected_wam(recording: Recording, report: EstimationReport) -> dict[str, np.ndarray]:
    """Position minus the bias of its cell (observable cells), time minus the WAM time bias."""
    tab = recording.wam
    plane = geodesy.StereographicPlane(*recording.setup.projection_center)
    xy = plane.to_plane(tab.lat_deg, tab.lon_deg)
    time_c = tab.time.copy()
    for sensor in recording.setup.wam:
        rows = tab.sensor == sensor.id
        row = next((s for s in report.sensors if s.sensor == sensor.id and s.channel == "wam"), None)
        if row is not None:
            time_c[rows] = tab.time[rows] - row.terms["time_bias_s"].estimate
        idx = np.flatnonzero(rows)
        cells = wam_cells(xy[idx], sensor.cell_size_m)
        keys, inverse = distinct_cells(cells)
        mine = [c for c in report.cells if c.sensor == sensor.id and c.terms["x_bias_m"].observable]
        for axis, name in ((0, "x_bias_m"), (1, "y_bias_m")):
            table = {(int(c.cell[0]), int(c.cell[1])): c.terms[name].estimate for c in mine}
            xy[idx, axis] -= np.array([table.get(k, 0.0) for k in keys], dtype=np.float64)[inverse]
    lat, lon = plane.to_geodetic(xy)
    return {"lat_deg_corrected": lat, "lon_deg_corrected": lon, "time_corrected": time_c}
