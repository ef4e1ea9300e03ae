"""Tests of the traffic simulator (radar, ADS-B, WAM, association cases, trajectories, atmosphere) against
closed forms and an independent coordinate chain.

The independent chain used here: plane legs evaluated with complex arithmetic
(``p = p0 + v0 (e^{iωτ} − 1) / (iω)``); geodesic legs evaluated from their definition with a separately
built ``Geod(a, f)`` (straight legs: the direct problem at ``s = v0 τ + a τ²/2``; turns: a rotation about the
centre in a pyproj azimuthal-equidistant CRS); plane velocities of geodesic legs by central differences of
positions; the vertical profile written out from the truth segments; the stereographic plane through pyproj
CRS-to-CRS transformers; WGS-84 geodetic → ECEF and ENU written out in numpy (no ``proj=cart``, nothing from
``simulator.geometry``).
"""

from __future__ import annotations

import dataclasses
import json
from functools import lru_cache

import numpy as np
import pytest
from pyproj import CRS, Geod, Transformer

from estimator.types import DEFAULT_NOISE, RADAR_TERMS
from simulator import (
    Atmosphere,
    FleetConfig,
    GeodesicLeg,
    RadarConfig,
    Scenario,
    ChannelConfig,
    Truth,
    ideal_plots,
    preset,
    random_day,
    simulate,
)
from simulator import atmosphere as sim_atm
from simulator import geometry as sim_geo
from simulator import radar as sim_radar

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
GEOD = Geod(a=WGS84_A, f=WGS84_F)


# ------------------------------------------------------------------------------------ independent chain


def traj_state(truth: Truth, aircraft: np.ndarray, t: np.ndarray):
    """(x, y, vx, vy) from plane truth legs with complex arithmetic (independent of simulator code)."""
    assert truth.trajectories == "plane"
    x = np.full(t.shape, np.nan)
    y, vx, vy = x.copy(), x.copy(), x.copy()
    for j in np.unique(aircraft):
        m = np.flatnonzero(aircraft == j)
        legs = truth.targets[j].legs
        starts = np.array([g.t_start for g in legs])
        k = np.clip(np.searchsorted(starts, t[m], side="right") - 1, 0, len(legs) - 1)
        for kk in np.unique(k):
            g = legs[kk]
            mm = m[k == kk]
            tau = t[mm] - g.t_start
            p0, v0 = complex(g.x_m, g.y_m), complex(g.vx_mps, g.vy_mps)
            w = np.radians(g.turn_rate_deg_s)
            if w == 0.0:
                p, v = p0 + v0 * tau, np.full(tau.shape, v0)
            else:
                rot = np.exp(1j * w * tau)
                p, v = p0 + v0 * (rot - 1.0) / (1j * w), v0 * rot
            x[mm], y[mm], vx[mm], vy[mm] = p.real, p.imag, v.real, v.imag
    return x, y, vx, vy


def turn_radius(speed, rate_deg_s, lat_deg):
    """ρ with R_G sin(ρ / R_G) |ω| = v, R_G = √(M N) = a √(1 − e²) / (1 − e² sin² φ) (geodesic-circle speed)."""
    rg = WGS84_A * np.sqrt(1.0 - WGS84_E2) / (1.0 - WGS84_E2 * np.sin(np.radians(lat_deg)) ** 2)
    return rg * np.arcsin(speed / (np.radians(abs(rate_deg_s)) * rg))


@lru_cache(maxsize=4096)
def _aeqd(lat_deg: float, lon_deg: float):
    crs = CRS.from_proj4(f"+proj=aeqd +lat_0={lat_deg!r} +lon_0={lon_deg!r} +ellps=WGS84 +units=m")
    return (
        Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True),
        Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True),
    )


def geodesic_leg_position(g: GeodesicLeg, t: np.ndarray):
    """(lat, lon) of a geodesic leg's motion law at times t, from its definition (module docstring)."""
    tau = np.asarray(t, dtype=float) - g.t_start
    if g.kind != "turn":
        s = g.speed_mps * tau + 0.5 * g.acceleration_mps2 * tau * tau
        lon, lat, _ = GEOD.fwd(
            np.full(tau.shape, g.lon_deg), np.full(tau.shape, g.lat_deg), np.full(tau.shape, g.course_deg), s
        )
        return np.asarray(lat), np.asarray(lon)
    rho = turn_radius(g.speed_mps, g.turn_rate_deg_s, g.lat_deg)
    clon, clat, _ = GEOD.fwd(g.lon_deg, g.lat_deg, g.course_deg - 90.0 * np.sign(g.turn_rate_deg_s), rho)
    fwd, inv = _aeqd(float(clat), float(clon))
    x0, y0 = fwd.transform(g.lon_deg, g.lat_deg)
    p = complex(x0, y0) * np.exp(1j * np.radians(g.turn_rate_deg_s) * tau)  # left = counter-clockwise
    lon, lat = inv.transform(p.real, p.imag)
    return np.asarray(lat), np.asarray(lon)


def leg_of(legs, t):
    starts = np.array([g.t_start for g in legs])
    return np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(legs) - 1)


def geodesic_position(truth: Truth, aircraft: np.ndarray, t: np.ndarray, dt: float = 0.0):
    """(lat, lon) of aircraft[i] at t[i] + dt on the leg in force at t[i] (independent evaluation)."""
    lat, lon = np.full(t.shape, np.nan), np.full(t.shape, np.nan)
    for j in np.unique(aircraft):
        m = np.flatnonzero(aircraft == j)
        legs = truth.targets[j].legs
        k = leg_of(legs, t[m])
        for kk in np.unique(k):
            mm = m[k == kk]
            lat[mm], lon[mm] = geodesic_leg_position(legs[kk], t[mm] + dt)
    return lat, lon


def flight_level_at(truth: Truth, aircraft: np.ndarray, t: np.ndarray):
    """True pressure FL from the truth's vertical segments, FL = FL0 + rate_fpm / 6000 (t − t0)."""
    fl = np.full(t.shape, np.nan)
    for j in np.unique(aircraft):
        m = np.flatnonzero(aircraft == j)
        tg = truth.targets[j]
        segs = tg.vertical
        if not segs:
            fl[m] = tg.flight_level
            continue
        k = leg_of(segs, t[m])
        fl[m] = np.array([segs[i].flight_level for i in k]) + np.array([segs[i].rate_fpm for i in k]) / 6000.0 * (
            t[m] - np.array([segs[i].t_start for i in k])
        )
    return fl


def true_state(truth: Truth, aircraft: np.ndarray, t: np.ndarray):
    """Independent true state: plane (x, y, vx, vy), (lat, lon), height above the ellipsoid h, pressure FL."""
    aircraft = np.asarray(aircraft)
    t = np.asarray(t, dtype=float)
    center = truth.projection_center
    if truth.trajectories == "plane":
        x, y, vx, vy = traj_state(truth, aircraft, t)
        lon, lat = plane_to_lonlat(center, x, y)
    else:
        lat, lon = geodesic_position(truth, aircraft, t)
        x, y = lonlat_to_plane(center, lon, lat)
        # five-point central difference, h = 0.05 s: truncation ~ v ω⁴ h⁴ / 30 < 1e-9 m/s, rounding of the
        # positions (~1e-9 m) / h ~ 1e-7 m/s
        h = 0.05
        pts = []
        for dt in (2 * h, h, -h, -2 * h):
            la, lo = geodesic_position(truth, aircraft, t, dt)
            pts.append(lonlat_to_plane(center, lo, la))
        (x2, y2), (x1, y1), (xm1, ym1), (xm2, ym2) = pts
        vx = (8.0 * (x1 - xm1) - (x2 - xm2)) / (12.0 * h)
        vy = (8.0 * (y1 - ym1) - (y2 - ym2)) / (12.0 * h)
    fl = flight_level_at(truth, aircraft, t)
    height = truth.atmosphere.height_m(fl * 30.48)  # the height model is tested against the ICAO table below
    return dict(x=x, y=y, vx=vx, vy=vy, lat=lat, lon=lon, h=height, fl=fl)


def geodetic_to_ecef(lat_deg, lon_deg, h):
    e2 = WGS84_F * (2.0 - WGS84_F)
    p, l = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(p) ** 2)
    return np.stack(
        [(n + h) * np.cos(p) * np.cos(l), (n + h) * np.cos(p) * np.sin(l), (n * (1.0 - e2) + h) * np.sin(p)], axis=-1
    )


def plane_to_lonlat(center, x, y):
    sterea = CRS.from_proj4(
        f"+proj=sterea +lat_0={center[0]} +lon_0={center[1]} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
    )
    tr = Transformer.from_crs(sterea, sterea.geodetic_crs, always_xy=True)
    lon, lat = tr.transform(x, y)
    return np.asarray(lon), np.asarray(lat)


def lonlat_to_plane(center, lon, lat):
    """Inverse of :func:`plane_to_lonlat` through a pyproj CRS-to-CRS transformer (independent chain)."""
    sterea = CRS.from_proj4(
        f"+proj=sterea +lat_0={center[0]} +lon_0={center[1]} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
    )
    tr = Transformer.from_crs(sterea.geodetic_crs, sterea, always_xy=True)
    x, y = tr.transform(lon, lat)
    return np.asarray(x), np.asarray(y)


def true_xy(truth: Truth, aircraft: np.ndarray, t: np.ndarray):
    """Independent true system-plane position (x, y) of aircraft[i] at t[i]."""
    aircraft, t = np.asarray(aircraft), np.asarray(t, dtype=float)
    if truth.trajectories == "plane":
        x, y, _, _ = traj_state(truth, aircraft, t)
        return x, y
    lat, lon = geodesic_position(truth, aircraft, t)
    return lonlat_to_plane(truth.projection_center, lon, lat)


def independent_polar(result, rows=None):
    """Ideal (range, azimuth, elevation, ground distance) of every radar row, recomputed from the truth."""
    truth, rec, ideal = result.truth, result.recording, result.ideal
    rows = np.arange(len(rec.radar)) if rows is None else rows
    t = ideal.t_rel[rows]
    aircraft = np.array([int(s[1:]) for s in rec.radar.track[rows]])
    assert all(truth.targets[j].target == rec.radar.track[r] for j, r in zip(aircraft, rows))
    state = true_state(truth, aircraft, t)
    lat, lon = state["lat"], state["lon"]
    p = geodetic_to_ecef(lat, lon, state["h"])
    out = {k: np.full(rows.size, np.nan) for k in ("range", "azimuth", "elevation", "ground")}
    for site in rec.setup.radars:
        m = rec.radar.sensor[rows] == site.id
        s = geodetic_to_ecef(np.array(site.lat_deg), np.array(site.lon_deg), np.array(site.alt_m))
        phi, lam = np.radians(site.lat_deg), np.radians(site.lon_deg)
        east = np.array([-np.sin(lam), np.cos(lam), 0.0])
        north = np.array([-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)])
        up = np.array([np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)])
        d = p[m] - s
        e, n, u = d @ east, d @ north, d @ up
        out["range"][m] = np.linalg.norm(d, axis=1)
        out["azimuth"][m] = np.mod(np.degrees(np.arctan2(e, n)), 360.0)
        out["elevation"][m] = np.degrees(np.arctan2(u, np.hypot(e, n)))
        _, _, dist = GEOD.inv(np.full(m.sum(), site.lon_deg), np.full(m.sum(), site.lat_deg), lon[m], lat[m])
        out["ground"][m] = dist
    return out, state


def wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


# ------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def small_clean():
    return simulate("small", seed=11, noise=False)


@pytest.fixture(scope="module")
def small_noisy():
    return simulate("small", seed=11, noise=True)


@pytest.fixture(scope="module")
def paper_clean():
    return simulate("paper", seed=5, noise=False)


@pytest.fixture(scope="module")
def paper_noisy():
    return simulate("paper", seed=5, noise=True)


@pytest.fixture(scope="module")
def paper_plane_clean():
    return simulate(dataclasses.replace(preset("paper"), legs="plane"), seed=5, noise=False)


DAY = Atmosphere(qnh_hpa=1031.0, temperature_deviation_k=14.0, geoid_undulation_m=51.0)


@pytest.fixture(scope="module")
def small_day_clean():
    return simulate(dataclasses.replace(preset("small"), atmosphere=DAY), seed=11, noise=False)


# ------------------------------------------------------------------------------------ error model


@pytest.mark.parametrize("name", ["small_clean", "paper_clean", "paper_plane_clean", "small_day_clean"])
def test_noise_free_plots_follow_the_error_model_exactly(name, request):
    res = request.getfixturevalue(name)
    rec, truth, ideal = res.recording.radar, res.truth, res.ideal
    geom, state = independent_polar(res)
    # the ideal bundle agrees with the independent chain (geodesic plane velocities by differences, see true_state)
    assert np.max(np.abs(geom["range"] - ideal.range_m)) < 1e-6
    assert np.max(np.abs(wrap180(geom["azimuth"] - ideal.azimuth_deg))) < 1e-9
    v_tol = 1e-9 if truth.trajectories == "plane" else 1e-6
    assert np.max(np.abs(state["x"] - ideal.x_m)) < 1e-6 and np.max(np.abs(state["vy"] - ideal.vy_mps)) < v_tol
    assert np.max(np.abs(state["vx"] - ideal.vx_mps)) < v_tol
    assert np.max(np.abs(state["h"] - ideal.height_m)) < 1e-9
    assert np.max(np.abs(state["fl"] - ideal.flight_level)) < 1e-9

    for ch in truth.sensors:
        m = (rec.sensor == ch.sensor) & (rec.channel == ch.channel)
        assert m.sum() > 100, (ch.sensor, ch.channel)
        r_id, th_id = geom["range"][m], geom["azimuth"][m]
        if ch.channel == "psr":
            delay = np.zeros(m.sum())
        else:
            delay = np.array([truth.target(t).delay_m(ch.channel) for t in rec.track[m]], dtype=float)
        expected_dr = ch.range_gain * r_id + ch.range_bias_m + delay
        assert np.max(np.abs((rec.range_m[m] - r_id) - expected_dr)) < 1e-6
        th = np.radians(th_id)
        expected_da = ch.azimuth_bias_deg + ch.eccentricity_sin_deg * np.sin(th) + ch.eccentricity_cos_deg * np.cos(th)
        assert np.max(np.abs(wrap180(rec.azimuth_deg[m] - th_id) - expected_da)) < 1e-9
        assert np.all((rec.azimuth_deg[m] >= 0.0) & (rec.azimuth_deg[m] < 360.0))
        # time = time_id + time_bias (absolute stamps carry float64 rounding of ~1e-7 s)
        assert np.max(np.abs((rec.time[m] - truth.epoch_s - ch.time_bias_s) - ideal.t_rel[m])) < 1e-6
        assert np.max(np.abs(ideal.transponder_delay_m[m] - delay)) == 0.0
        # flight level: quantised true (pressure) FL at the detection time on secondary channels, missing on PSR
        fl = state["fl"][m]
        if ch.channel == "psr":
            assert np.all(np.isnan(rec.flight_level[m]))
        elif ch.channel == "ssr":
            assert np.array_equal(rec.flight_level[m], np.floor(fl + 0.5))
        else:
            assert np.array_equal(rec.flight_level[m], np.floor(4.0 * fl + 0.5) / 4.0)


def test_plot_is_stamped_when_the_beam_crosses_the_true_azimuth(paper_clean):
    rec, ideal, sc = paper_clean.recording.radar, paper_clean.ideal, paper_clean.scenario
    for r in sc.radars:
        m = rec.sensor == r.id
        beam = r.phase_deg + 360.0 * ideal.t_rel[m] / r.rotation_period_s  # clockwise antenna
        assert np.max(np.abs(wrap180(beam - ideal.azimuth_deg[m]))) < 1e-8
        for c in r.channel_names:
            mc = m & (rec.channel == c)
            for label in np.unique(rec.track[mc])[:10]:
                t = np.sort(ideal.t_rel[mc & (rec.track == label)])
                assert np.all(np.diff(t) > 0.5 * r.rotation_period_s)


def test_no_scan_is_missed_including_across_north(paper_clean):
    """Consecutive beam crossings of an aircraft are one scan apart (T / (1 − θ̇/ω), |θ̇| ≪ ω away from
    the cone of silence), also where the target azimuth wraps through north."""
    truth, sc = paper_clean.truth, paper_clean.scenario
    fleet = truth.fleet()
    for r in sc.radars:
        cross = sim_radar.beam_crossings(r, sim_radar.SiteFrame.of(r), fleet)
        T = r.rotation_period_s
        same = cross.aircraft[1:] == cross.aircraft[:-1]
        low = (cross.elevation_deg[1:] < 30.0) & (cross.elevation_deg[:-1] < 30.0)
        gap = np.diff(cross.t)[same & low] / T
        assert gap.size > 1000 and np.all((gap > 0.75) & (gap < 1.35)), (r.id, gap.min(), gap.max())
        north = same & low & (np.abs(cross.azimuth_deg[1:] - cross.azimuth_deg[:-1]) > 180.0)
        assert north.sum() > 0, r.id  # the sequence does cross north for some aircraft
        # first/last crossing within one scan of the aircraft's life limits
        for j in np.unique(cross.aircraft)[:20]:
            t = cross.t[cross.aircraft == j]
            assert t[0] - fleet.t_start[j] < 1.35 * T and fleet.t_end[j] - t[-1] < 1.35 * T


def test_noise_has_the_configured_sigma(paper_noisy, paper_clean):
    a, b = paper_noisy.recording.radar, paper_clean.recording.radar
    # same seed: same detections, the noise is the only difference
    for col in ("time", "sensor", "channel", "track", "flight_level", "mode3a", "address"):
        assert np.array_equal(getattr(a, col), getattr(b, col), equal_nan=col == "flight_level")
    for ch in paper_noisy.truth.sensors:
        m = (a.sensor == ch.sensor) & (a.channel == ch.channel)
        n = m.sum()
        dr = a.range_m[m] - b.range_m[m]
        da = wrap180(a.azimuth_deg[m] - b.azimuth_deg[m])
        # sample std within 5 standard errors (se ≈ σ / sqrt(2n)), mean within 5 se
        assert abs(dr.std() / ch.noise.range_m - 1.0) < 5.0 / np.sqrt(2 * n)
        assert abs(da.std() / ch.noise.azimuth_deg - 1.0) < 5.0 / np.sqrt(2 * n)
        assert abs(dr.mean()) < 5.0 * ch.noise.range_m / np.sqrt(n)
        assert abs(da.mean()) < 5.0 * ch.noise.azimuth_deg / np.sqrt(n)


# ------------------------------------------------------------------------------------ conventions


def test_transponder_delays_have_zero_fleet_mean(paper_clean):
    targets = paper_clean.truth.targets
    ssr = np.array([t.ssr_transponder_delay_m for t in targets])
    modes = np.array([t.modes_transponder_delay_m for t in targets if t.transponder == "modes"])
    assert all(t.ssr_transponder_delay_m is not None for t in targets)
    assert all(t.modes_transponder_delay_m is None for t in targets if t.transponder == "ssr")
    assert abs(ssr.mean()) < 1e-12 and abs(modes.mean()) < 1e-12
    # drawn with sigma_tr = 30 m: sample std of 61 / ~30 values within generous bounds
    assert 15.0 < ssr.std() < 45.0 and 12.0 < modes.std() < 50.0
    assert not np.allclose(ssr[[t.transponder == "modes" for t in targets]], modes)


def test_time_biases_are_shifted_to_zero_mean(paper_clean):
    truth, sc = paper_clean.truth, paper_clean.scenario
    given = np.array([sc.radars[[r.id for r in sc.radars].index(s)].channel(c).time_bias_s for s, c in sc.channels])
    recorded = np.array([truth.channel(s, c).time_bias_s for s, c in sc.channels])
    assert abs(recorded.mean()) < 1e-15
    assert np.allclose(recorded, given - given.mean(), rtol=0, atol=1e-15)
    assert abs(given.mean()) > 1e-3  # the shift is real in this preset


# ------------------------------------------------------------------------------------ trajectories: plane legs


def test_plane_turns_have_constant_rate_and_straight_legs_constant_velocity(paper_plane_clean):
    truth = paper_plane_clean.truth
    assert truth.trajectories == "plane"
    for tgt in truth.targets:
        speed = tgt.speed_mps
        assert 120.0 <= speed <= 250.0
        for g in tgt.legs:
            t = np.linspace(g.t_start, g.t_end, 7)
            x, y, vx, vy = g.state(t)
            assert np.max(np.abs(np.hypot(vx, vy) - speed)) < 1e-9
            heading = np.unwrap(np.arctan2(vy, vx))
            if g.kind == "straight":
                assert g.turn_rate_deg_s == 0.0
                assert np.max(np.abs(vx - vx[0])) < 1e-12 and np.max(np.abs(vy - vy[0])) < 1e-12
                assert np.allclose(np.diff(x), vx[0] * np.diff(t), rtol=0, atol=1e-6)
                assert 180.0 - 1e-6 <= g.t_end - g.t_start <= 900.0 + 1e-6
            else:
                assert g.kind == "turn" and 1.0 <= abs(g.turn_rate_deg_s) <= 3.0
                rate = np.degrees(np.diff(heading) / np.diff(t))
                assert np.max(np.abs(rate - g.turn_rate_deg_s)) < 1e-9
                # position derivative equals velocity (central difference, h = 1e-3 s)
                h = 1e-3
                xp, yp, _, _ = g.state(t[1:-1] + h)
                xm, ym, _, _ = g.state(t[1:-1] - h)
                assert np.max(np.abs((xp - xm) / (2 * h) - vx[1:-1])) < 1e-5
                assert np.max(np.abs((yp - ym) / (2 * h) - vy[1:-1])) < 1e-5
        # whole flight: 20–60 min, several legs, kinds alternate starting and ending straight
        assert 1200.0 - 1e-6 <= tgt.t_end - tgt.t_start <= 3600.0 + 1e-6
        kinds = [g.kind for g in tgt.legs]
        assert kinds[0] == kinds[-1] == "straight" and len(kinds) >= 3
        assert all(a != b for a, b in zip(kinds[:-1], kinds[1:]))
        assert 0.0 <= tgt.t_start and tgt.t_end <= 5400.0 + 1e-6
        # plane legs fly level, at FL · 30.48 m on the standard day
        assert tgt.height_m == pytest.approx(tgt.flight_level * 30.48, abs=1e-9)
        assert [v.rate_fpm for v in tgt.vertical] == [0.0]


def test_plane_trajectories_are_continuous_at_leg_joins(paper_plane_clean):
    for tgt in paper_plane_clean.truth.targets:
        for a, b in zip(tgt.legs[:-1], tgt.legs[1:]):
            assert a.t_end == b.t_start
            sa = np.array(a.state(np.array([a.t_end]))).ravel()
            sb = np.array(b.state(np.array([b.t_start]))).ravel()
            assert np.max(np.abs(sa[:2] - sb[:2])) < 1e-6
            assert np.max(np.abs(sa[2:] - sb[2:])) < 1e-9


def test_vectorised_fleet_matches_legs(small_clean):
    plane = simulate(dataclasses.replace(preset("small"), legs="plane"), seed=11, noise=False).truth
    rng = np.random.default_rng(0)
    for truth in (plane, small_clean.truth):
        fleet = truth.fleet()
        aircraft = rng.integers(0, fleet.n_aircraft, 500)
        t = rng.uniform(fleet.t_start[aircraft], fleet.t_end[aircraft])
        if truth.trajectories == "plane":
            got = np.array(fleet.state(aircraft, t))
            ref = np.array(traj_state(truth, aircraft, t))
            assert np.max(np.abs(got - ref)) < 1e-6
        else:
            lat, lon = fleet.geodetic(aircraft, t)
            lat_r, lon_r = geodesic_position(truth, aircraft, t)
            _, _, d = GEOD.inv(lon, lat, lon_r, lat_r)
            assert np.max(d) < 1e-6
        assert np.max(np.abs(fleet.flight_level(aircraft, t) - flight_level_at(truth, aircraft, t))) < 1e-9


# the former output (plane legs) of small seed 3, recorded with the code before geodesic legs existed
FORMER_SMALL_3_COUNTS = {("RA", "psr"): 1366, ("RA", "ssr"): 1454, ("RB", "modes"): 526, ("RB", "ssr"): 466}
FORMER_SMALL_3_ROWS = {  # row: (time − epoch, range_m, azimuth_deg, track, flight_level)
    0: (5.466595, 108193.74825056951, 159.81389014165094, "T006", 180.0),
    1000: (234.4023552, 31735.143219247948, 269.66071521927864, "T003", 270.0),
    3811: (898.6902735, 86551.94827526693, 268.9027529972058, "T006", np.nan),
}
FORMER_SMALL_3_T000_LEGS = (  # (t_start, t_end, kind, x_m, y_m, vx_mps, vy_mps, turn_rate_deg_s)
    (
        72.94282198164824,
        285.5428241717881,
        "straight",
        -12742.2810712197,
        41286.171212779074,
        -98.41595372504739,
        -215.53981576209586,
        0.0,
    ),
    (
        285.5428241717881,
        301.58854068499016,
        "turn",
        -33665.51304870947,
        -4537.5940903048395,
        -98.41595372504739,
        -215.53981576209586,
        2.5875631867172584,
    ),
    (
        301.58854068499016,
        490.51807635757723,
        "straight",
        -33910.833674927555,
        -8248.811320992017,
        69.18817289032158,
        -226.6188625389949,
        0.0,
    ),
    (
        490.51807635757723,
        540.3742142714264,
        "turn",
        -20839.144296724422,
        -51063.80779513416,
        69.18817289032158,
        -226.6188625389949,
        2.284673841012457,
    ),
    (
        540.3742142714264,
        780.3180746722738,
        "straight",
        -11266.679026909827,
        -53821.2803537164,
        179.14261413261357,
        155.08396412299507,
        0.0,
    ),
)
FORMER_SMALL_3_RANGE_SUM_M = 244977488.3519529
FORMER_SMALL_FULL_4 = {
    "radar": 6055,
    "adsb": 2705,
    "wam": 7104,
    "adsb_lat_sum": 110178.33247825158,
    "wam_lon_sum": -28433.290566253316,
}


def test_plane_legs_reproduce_the_former_output():
    """``legs="plane"`` is the former simulator: same rows, trajectories and values. (Checked bit-for-bit against
    the former code's saved output when the geodesic model was introduced; pinned here by counts, the legs of one
    aircraft, sample rows and sums, to 1e-9 relative so that another platform's last-bit rounding passes.)"""
    res = simulate(dataclasses.replace(preset("small"), legs="plane"), seed=3)
    rec, truth = res.recording.radar, res.truth
    assert res.plot_counts() == FORMER_SMALL_3_COUNTS
    legs = truth.targets[0].legs
    assert [g.kind for g in legs] == [r[2] for r in FORMER_SMALL_3_T000_LEGS]
    got = np.array([[g.t_start, g.t_end, g.x_m, g.y_m, g.vx_mps, g.vy_mps, g.turn_rate_deg_s] for g in legs])
    want = np.array([[r[0], r[1], *r[3:]] for r in FORMER_SMALL_3_T000_LEGS])
    assert np.allclose(got, want, rtol=1e-12, atol=1e-9)
    for k, (t, r, a, track, fl) in FORMER_SMALL_3_ROWS.items():
        assert abs(rec.time[k] - truth.epoch_s - t) < 1e-6 and abs(rec.range_m[k] - r) < 1e-6
        assert abs(rec.azimuth_deg[k] - a) < 1e-9 and rec.track[k] == track
        assert rec.flight_level[k] == fl or (np.isnan(fl) and np.isnan(rec.flight_level[k]))
    assert rec.range_m.sum() == pytest.approx(FORMER_SMALL_3_RANGE_SUM_M, rel=1e-12)
    full = simulate(dataclasses.replace(preset("small_full"), legs="plane"), seed=4).recording
    assert full.table_counts() == {k: FORMER_SMALL_FULL_4[k] for k in ("radar", "adsb", "wam")}
    assert full.adsb.lat_deg.sum() == pytest.approx(FORMER_SMALL_FULL_4["adsb_lat_sum"], rel=1e-13)
    assert full.wam.lon_deg.sum() == pytest.approx(FORMER_SMALL_FULL_4["wam_lon_sum"], rel=1e-13)


# ------------------------------------------------------------------------------------ trajectories: geodesic legs


def _legs(res, kinds):
    return [(tgt, g) for tgt in res.truth.targets for g in tgt.legs if g.kind in kinds]


def test_geodesic_straight_legs_lie_on_the_geodesic_between_their_ends(paper_clean):
    """Positions of straight and speed-change legs lie on the WGS-84 geodesic between the leg's ends (inverse
    distances add up, no cross-track offset), at the distance s = v0 τ + a τ²/2 from the start; straight legs
    fly at constant ground speed (successive inverse distances / Δt)."""
    legs = _legs(paper_clean, ("straight", "speed_change"))
    assert paper_clean.truth.trajectories == "geodesic" and len(legs) > 200
    for _, g in legs:
        t = np.linspace(g.t_start, g.t_end, 9)
        lat, lon, course, speed = g.state(t)
        n = t.size
        lon0, lat0 = np.full(n, lon[0]), np.full(n, lat[0])
        lon1, lat1 = np.full(n, lon[-1]), np.full(n, lat[-1])
        az_0p, _, d_0p = GEOD.inv(lon0, lat0, lon, lat)
        az_p1, _, d_p1 = GEOD.inv(lon, lat, lon1, lat1)
        az_01, _, d_01 = GEOD.inv(lon0, lat0, lon1, lat1)
        assert np.max(d_0p + d_p1 - d_01) < 1e-6
        cross = d_0p[1:] * np.sin(np.radians(az_0p[1:] - az_01[1:]))
        assert np.max(np.abs(cross)) < 1e-6
        tau = t - g.t_start
        assert np.max(np.abs(d_0p - (g.speed_mps * tau + 0.5 * g.acceleration_mps2 * tau**2))) < 1e-6
        assert np.max(np.abs(speed - (g.speed_mps + g.acceleration_mps2 * tau))) < 1e-9
        # the course is the geodesic's azimuth at the point
        assert np.max(np.abs(wrap180(course[:-1] - az_p1[:-1]))) < 1e-7
        if g.kind == "straight":
            _, _, step = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
            assert np.max(np.abs(step / np.diff(t) - g.speed_mps)) < 1e-8


def test_geodesic_leg_bows_away_from_the_plane_line_by_the_closed_form():
    """A geodesic whose chord lies at distance d from the centre of the stereographic plane bows away from the
    chord by d L² / (16 R²). Derivation: the plane is conformal with scale k = 1 + r² / (4R²) (stereographic
    projection of the conformal sphere of radius R = √(M N) at the centre, k₀ = 1); the image of a geodesic has
    plane curvature κ = ∂(ln k)/∂n = (p · n) / (2R²), which along a line at distance d from the centre is the
    constant d / (2R²) (to first order); an arc of length L and curvature κ lies κ L² / 8 from its chord:
    d L² / (16 R²) = 9.23 m for L = 200 km, d = 150 km at 40.4° N."""
    center = (40.4, -3.7)
    p = np.radians(center[0])
    R = WGS84_A * np.sqrt(1.0 - WGS84_E2) / (1.0 - WGS84_E2 * np.sin(p) ** 2)
    d, L, v = 150e3, 200e3, 200.0
    closed = d * L**2 / (16.0 * R**2)
    assert 9.2 < closed < 9.25
    for bearing in (0.0, 60.0, 135.0, 250.0):
        b = np.radians(bearing)
        mx, my = d * np.sin(b), d * np.cos(b)  # chord midpoint, bearing clockwise from +y
        # a leg of length L through the image of the midpoint, perpendicular to the radius there
        lat_m, lon_m = plane_to_lonlat(center, np.array([mx]), np.array([my]))[::-1]
        course = sim_geo.grid_to_true_course(center, np.array([mx]), np.array([my]), np.array([bearing + 90.0]))[0]
        lon_s, lat_s, back = GEOD.fwd(lon_m[0], lat_m[0], course, -L / 2)
        leg = GeodesicLeg(0.0, L / v, "straight", float(lat_s), float(lon_s), float(back + 180.0) % 360.0, v)
        t = np.linspace(0.0, L / v, 401)
        lat, lon, _, _ = leg.state(t)
        x, y = lonlat_to_plane(center, lon, lat)
        p0, p1 = np.array([x[0], y[0]]), np.array([x[-1], y[-1]])
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        off = (x - p0[0]) * u[1] - (y - p0[1]) * u[0]  # signed distance from the chord
        away = np.sign(p0[0] * u[1] - p0[1] * u[0])  # the chord's side of the centre
        assert abs(np.max(np.abs(off)) - closed) < 0.01 * closed
        assert np.sign(off[200]) == away  # bows away from the centre
        # and the same leg, sampled by the fleet, differs from the plane line with the same ends by that bow
        line = p0 + np.outer(t / t[-1], p1 - p0)
        assert abs(np.max(np.hypot(x - line[:, 0], y - line[:, 1])) - closed) < 0.05 * closed + 0.1


def test_geodesic_turns_keep_ground_speed_and_turn_rate(paper_clean):
    """Turns: constant ground speed (successive inverse distances, and the path length v T to 1 cm), bearing rate
    ω: the azimuth of the velocity changes as dα/dt = −ω + v sin α tan φ / N (a constant turn against the
    parallel-transported frame plus the meridians' convergence; turn_rate_deg_s > 0 turns left)."""
    turns = _legs(paper_clean, ("turn",))
    assert len(turns) > 100
    for _, g in turns:
        assert 1.0 <= abs(g.turn_rate_deg_s) <= 3.0 and g.acceleration_mps2 == 0.0
        dt = 0.05
        t = np.append(np.arange(g.t_start, g.t_end, dt), g.t_end)
        lat, lon, course, speed = g.state(t)
        assert np.all(speed == g.speed_mps)
        _, _, step = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
        full = np.diff(t) > 0.5 * dt
        # a chord of an arc of angle ω Δt is shorter by (ω Δt)² / 24 relative: < 1e-7
        assert np.max(np.abs(step[full] / np.diff(t)[full] - g.speed_mps)) < 1e-4
        assert abs(step.sum() - g.speed_mps * (g.t_end - g.t_start)) < 0.01
        phi = np.radians(lat)
        n_radius = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(phi) ** 2)
        transport = np.degrees(g.speed_mps * np.sin(np.radians(course)) * np.tan(phi) / n_radius)
        rate = np.diff(np.unwrap(course, period=360.0)) / np.diff(t)
        mid = 0.5 * (transport[1:] + transport[:-1])
        assert np.max(np.abs(rate[full] - (-g.turn_rate_deg_s + mid[full]))) < 1e-4


def test_geodesic_trajectories_are_continuous_at_leg_joins(paper_clean):
    for tgt in paper_clean.truth.targets:
        kinds = [g.kind for g in tgt.legs]
        assert kinds[0] == kinds[-1] == "straight" and "turn" in kinds
        assert all(not (a == b == "turn") for a, b in zip(kinds[:-1], kinds[1:]))
        for a, b in zip(tgt.legs[:-1], tgt.legs[1:]):
            assert a.t_end == b.t_start
            la, lo, ca, va = (v[0] for v in a.state(np.array([a.t_end])))
            lb, lob, cb, vb = (v[0] for v in b.state(np.array([b.t_start])))
            _, _, gap = GEOD.inv(lo, la, lob, lb)
            assert gap < 1e-6 and abs(wrap180(ca - cb)) < 1e-9 and abs(va - vb) < 1e-9


def test_vertical_profiles_climb_and_descend_within_the_rates_with_level_offs(paper_clean):
    truth, fc = paper_clean.truth, paper_clean.scenario.fleet
    profiles = [t.vertical for t in truth.targets]
    climbing = [p for p in profiles if len(p) > 1]
    assert len(climbing) == round(fc.climb_fraction * fc.n_aircraft) == 24
    n_changes = 0
    for tgt, prof in zip(truth.targets, profiles):
        assert prof[0].t_start == tgt.t_start and prof[-1].t_end == tgt.t_end
        assert prof[0].rate_fpm == 0.0 and prof[-1].rate_fpm == 0.0
        assert prof[0].flight_level == tgt.flight_level
        offset = tgt.flight_level - 10.0 * round(tgt.flight_level / 10.0)
        for a, b in zip(prof[:-1], prof[1:]):
            assert a.t_end == b.t_start and abs(a.flight_level_end - b.flight_level) < 1e-9
        for k, s in enumerate(prof):
            assert 99.5 <= s.flight_level <= 390.5 and s.t_end > s.t_start
            if s.rate_fpm == 0.0:
                # level flight at a cruising level plus the aircraft's height-keeping offset
                assert abs(s.flight_level - offset - 10.0 * round((s.flight_level - offset) / 10.0)) < 1e-9
                continue
            n_changes += 1
            assert 500.0 <= abs(s.rate_fpm) <= 3000.0
            assert abs(s.flight_level_end - s.flight_level) >= 20.0 - 1e-9
            # a level-off follows every climb or descent, and level flight precedes it, for at least 60 s
            before, after = prof[k - 1], prof[k + 1]
            assert before.rate_fpm == 0.0 and after.rate_fpm == 0.0
            assert before.t_end - before.t_start >= 60.0 - 1e-9 and after.t_end - after.t_start >= 60.0 - 1e-9
    assert n_changes >= 24
    # the radars see the climb: ideal flight levels of one climbing aircraft change at its rate
    j = next(i for i, p in enumerate(profiles) if len(p) > 1)
    seg = next(s for s in profiles[j] if s.rate_fpm != 0.0)
    ideal = paper_clean.ideal
    m = (ideal.target == j) & (ideal.t_rel > seg.t_start) & (ideal.t_rel < seg.t_end)
    assert m.sum() > 5
    slope = np.polyfit(ideal.t_rel[m], ideal.flight_level[m], 1)[0]
    assert slope * 6000.0 == pytest.approx(seg.rate_fpm, rel=1e-9)


def test_speed_changes_accelerate_along_track_within_the_stated_ranges(paper_clean):
    fc = paper_clean.scenario.fleet
    n_runs = n_changes = 0
    for tgt in paper_clean.truth.targets:
        legs = tgt.legs
        for k, g in enumerate(legs):
            assert fc.speed_mps[0] - 1e-9 <= g.speed_mps <= fc.speed_mps[1] + 1e-9
            if g.kind == "straight" and (k == 0 or legs[k - 1].kind == "turn"):
                n_runs += 1
            if g.kind != "speed_change":
                assert g.acceleration_mps2 == 0.0
                continue
            n_changes += 1
            dur = g.t_end - g.t_start
            assert 0.3 - 1e-12 <= abs(g.acceleration_mps2) <= 1.0 + 1e-12
            assert 20.0 - 1e-9 <= dur <= 60.0 + 1e-9
            assert 10.0 - 1e-9 <= abs(g.acceleration_mps2) * dur <= 40.0 + 1e-9
            # inside a straight run: constant-speed cruise of at least 30 s on either side, the new speed after
            before, after = legs[k - 1], legs[k + 1]
            assert before.kind == after.kind == "straight"
            assert before.t_end - before.t_start >= 30.0 - 1e-9 and after.t_end - after.t_start >= 30.0 - 1e-9
            assert after.speed_mps == pytest.approx(g.speed_mps + g.acceleration_mps2 * dur, abs=1e-9)
            assert after.speed_mps == pytest.approx(before.speed_mps + g.acceleration_mps2 * dur, abs=1e-9)
    # about speed_change_fraction of the straight runs (fewer where the leg is too short or the speed range
    # leaves no room); binomial bound of 5 sigma above
    p = fc.speed_change_fraction
    assert 0.3 * p * n_runs < n_changes <= p * n_runs + 5.0 * np.sqrt(n_runs * p * (1 - p))


# ------------------------------------------------------------------------------------ coverage and visibility


def test_no_plot_beyond_max_range_below_horizon_or_in_the_cone(paper_clean):
    rec, truth = paper_clean.recording.radar, paper_clean.truth
    geom, state = independent_polar(paper_clean)
    ae = 4.0 / 3.0 * 6_371_008.8
    for ch in truth.sensors:
        m = (rec.sensor == ch.sensor) & (rec.channel == ch.channel)
        assert np.all(geom["range"][m] <= ch.max_range_m)
        site = paper_clean.recording.setup.radar(ch.sensor)
        horizon = ae * (np.arccos(ae / (ae + site.alt_m)) + np.arccos(ae / (ae + state["h"][m])))
        assert np.all(geom["ground"][m] <= horizon)
        assert np.all(geom["elevation"][m] <= 45.0)


def _horizon_scenario() -> Scenario:
    """Low aircraft over a wide area seen by one low radar with unlimited range: the horizon decides."""
    radar = RadarConfig(
        "H",
        40.4,
        -3.7,
        10.0,
        rotation_period_s=5.0,
        phase_deg=0.0,
        channels=(
            ChannelConfig("psr", range_noise_m=50.0, azimuth_noise_deg=0.05, max_range_m=2.0e6),
            ChannelConfig("ssr", range_noise_m=50.0, azimuth_noise_deg=0.05, max_range_m=150_000.0),
        ),
    )
    fleet = FleetConfig(
        n_aircraft=12,
        flight_level=(50.0, 80.0),
        area_radius_m=450_000.0,
        leg_duration_s=(300.0, 900.0),
        flight_duration_s=(1200.0, 1800.0),
    )
    return Scenario("horizon", (40.4, -3.7), 1.8e9, 1800.0, (radar,), fleet)


def test_horizon_and_max_range_cut_plots():
    res = simulate(_horizon_scenario(), seed=2, noise=False)
    rec, truth = res.recording.radar, res.truth
    sc = res.scenario
    r = sc.radars[0]
    site = sim_radar.SiteFrame.of(r)
    cross = sim_radar.beam_crossings(r, site, truth.fleet())
    ae = 4.0 / 3.0 * 6_371_008.8
    horizon = ae * (np.arccos(ae / (ae + 10.0)) + np.arccos(ae / (ae + cross.height_m)))
    _, _, ground = _geod_inv(r, cross)
    beyond = ground > horizon
    assert beyond.sum() > 50 and (~beyond).sum() > 50  # both cases occur
    geom, state = independent_polar(res)
    psr = rec.channel == "psr"
    h_plot = ae * (np.arccos(ae / (ae + 10.0)) + np.arccos(ae / (ae + state["h"][psr])))
    assert np.all(geom["ground"][psr] <= h_plot)
    assert np.max(geom["ground"][psr] / h_plot) > 0.97  # coverage reaches the horizon
    ssr = rec.channel == "ssr"
    assert np.all(geom["range"][ssr] <= 150_000.0) and np.max(geom["range"][ssr]) > 140_000.0
    # every in-coverage crossing is a plot (detection probability 1)
    inside = (~beyond) & (cross.elevation_deg <= 45.0)
    assert psr.sum() == inside.sum()


def _geod_inv(r, cross):
    n = cross.t.size
    return Geod(ellps="WGS84").inv(np.full(n, r.lon_deg), np.full(n, r.lat_deg), cross.lon_deg, cross.lat_deg)


def test_channel_visibility_rules(small_clean, paper_clean):
    for res in (small_clean, paper_clean):
        rec, truth, sc = res.recording.radar, res.truth, res.scenario
        kind = {t.target: t.transponder for t in truth.targets}
        for r in sc.radars:
            for c in r.channel_names:
                m = (rec.sensor == r.id) & (rec.channel == c)
                kinds = {kind[t] for t in rec.track[m]}
                if c == "modes":
                    assert kinds == {"modes"}
                elif c == "ssr" and "modes" in r.channel_names:
                    assert kinds == {"ssr"}
                else:  # psr, or ssr on a radar without Mode S: everyone
                    assert kinds == {"ssr", "modes"}
        # identities: psr plots carry no codes, ssr Mode 3/A only, modes both
        psr, ssr, modes = (rec.channel == c for c in ("psr", "ssr", "modes"))
        assert np.all(rec.mode3a[psr] == "") and np.all(rec.address[psr] == "")
        assert np.all(rec.address[ssr] == "")
        assert all(len(a) == 6 and a == a.upper() for a in rec.address[modes])
        by_label = {t.target: t for t in truth.targets}
        assert all(by_label[t].mode3a == c for t, c in zip(rec.track[ssr | modes], rec.mode3a[ssr | modes]))
        assert all(by_label[t].address == a for t, a in zip(rec.track[modes], rec.address[modes]))
        assert np.all(rec.track != "")


def test_fleet_identities(paper_clean):
    targets = paper_clean.truth.targets
    labels = [t.target for t in targets]
    assert labels == [f"T{j:03d}" for j in range(61)]
    modes = [t for t in targets if t.transponder == "modes"]
    assert 25 <= len(modes) <= 36
    addresses = [t.address for t in modes]
    assert len(set(addresses)) == len(addresses)
    assert all(len(a) == 6 and int(a, 16) >= 0 and a == a.upper() for a in addresses)
    assert all(t.address == "" for t in targets if t.transponder == "ssr")
    codes = [t.mode3a for t in targets]
    assert len(set(codes)) == len(codes) and all(len(c) == 4 and set(c) <= set("01234567") for c in codes)


# ------------------------------------------------------------------------------------ presets


def test_paper_preset_matches_table_1(paper_clean):
    truth, setup, sc = paper_clean.truth, paper_clean.recording.setup, paper_clean.scenario
    table1 = {
        ("R1", "psr"): (110, 50),
        ("R2", "modes"): (74, 0),
        ("R2", "ssr"): (74, 0),
        ("R3", "ssr"): (74, 25),
        ("R4", "ssr"): (74, 25),
        ("R5", "modes"): (74, 150),
        ("R5", "ssr"): (74, 150),
    }
    assert {(c.sensor, c.channel) for c in truth.sensors} == set(table1)
    az_noise = {"psr": 0.1, "ssr": 0.08, "modes": 0.06}
    for (s, c), (noise, bias) in table1.items():
        ch = truth.channel(s, c)
        assert ch.noise.range_m == noise and ch.range_bias_m == bias and ch.noise.azimuth_deg == az_noise[c]
        assert 0.05 <= abs(ch.azimuth_bias_deg) <= 0.2 and 1e-5 <= abs(ch.range_gain) <= 5e-5
        assert 0.01 <= abs(ch.eccentricity_sin_deg) <= 0.05 and 0.01 <= abs(ch.eccentricity_cos_deg) <= 0.05
        assert setup.radar(s).channel_noise(c) == DEFAULT_NOISE[c]  # priors are nominal, not the truth
    assert [r.id for r in setup.radars] == ["R1", "R2", "R3", "R4", "R5"]
    assert [(r.sac, r.sic) for r in setup.radars] == [(20, i) for i in range(1, 6)]
    assert all(4.0 <= r.rotation_period_s <= 12.0 for r in setup.radars)
    assert setup.date == "2026-12-04" and setup.projection_center == (40.4, -3.7)
    assert truth.epoch_s == 1796371200.0  # 2026-12-04T08:00:00Z
    assert len(truth.targets) == 61
    # sites 100–250 km apart
    sites = geodetic_to_ecef(
        np.array([r.lat_deg for r in setup.radars]), np.array([r.lon_deg for r in setup.radars]), np.zeros(5)
    )
    d = np.linalg.norm(sites[:, None] - sites[None], axis=-1)[np.triu_indices(5, 1)]
    assert np.all((d > 85e3) & (d < 260e3))
    # every channel sees most of the aircraft it may see, over a wide azimuth spread
    rec = paper_clean.recording.radar
    kind = {t.target: t.transponder for t in truth.targets}
    for r in sc.radars:
        for c in r.channel_names:
            m = (rec.sensor == r.id) & (rec.channel == c)
            eligible = sim_radar.channel_sees(r, c, np.array([kind[t.target] == "modes" for t in truth.targets]))
            assert len(set(rec.track[m])) >= 0.8 * eligible.sum()
            hist = np.histogram(paper_clean.ideal.azimuth_deg[m], bins=12, range=(0, 360))[0]
            assert np.count_nonzero(hist >= 0.01 * m.sum()) >= 8, (r.id, c, hist)
    assert np.all(np.diff(rec.time) >= 0)


def test_small_preset_layout(small_clean):
    setup = small_clean.recording.setup
    assert [r.channels for r in setup.radars] == [("psr", "ssr"), ("ssr", "modes")]
    assert len(small_clean.truth.targets) == 8
    assert max(t.t_end for t in small_clean.truth.targets) <= 900.0 + 1e-6
    assert small_clean.recording.table_counts()["radar"] > 500


# ------------------------------------------------------------------------------------ determinism, JSON


def test_same_seed_same_output_different_seed_different():
    a, b, c = simulate("small", 3), simulate("small", 3), simulate("small", 4)
    for col in a.recording.radar.columns():
        x, y = getattr(a.recording.radar, col), getattr(b.recording.radar, col)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
    assert a.truth == b.truth
    assert a.truth != c.truth
    assert len(a.recording.radar) != len(c.recording.radar) or not np.array_equal(
        a.recording.radar.range_m, c.recording.radar.range_m
    )


def test_truth_json_round_trip(small_clean, paper_clean, paper_plane_clean):
    for res in (small_clean, paper_clean, paper_plane_clean):
        text = res.truth.to_json()
        back = Truth.from_json(text)
        assert back == res.truth
        d = json.loads(text)
        assert d["format"] == "atcbias-truth/2" and d["trajectories"] == res.scenario.legs
        assert set(d["sensors"][0]) >= set(RADAR_TERMS) | {"sensor", "channel", "noise"}
        assert set(d["targets"][0]) >= {
            "target",
            "address",
            "mode3a",
            "ssr_transponder_delay_m",
            "modes_transponder_delay_m",
            "legs",
            "vertical",
        }
        leg_keys = {"x_m", "vx_mps"} if res.scenario.legs == "plane" else {"lat_deg", "course_deg", "acceleration_mps2"}
        assert set(d["targets"][0]["legs"][0]) >= leg_keys
    bad = json.loads(small_clean.truth.to_json())
    del bad["targets"][2]["legs"][0]["kind"]
    with pytest.raises(ValueError, match=r"targets\[2\]"):
        Truth.from_dict(bad)
    bad = json.loads(small_clean.truth.to_json())
    bad["targets"][1]["legs"][0]["kind"] = "loop"
    with pytest.raises(ValueError, match=r"targets\[1\]"):
        Truth.from_dict(bad)
    bad = json.loads(small_clean.truth.to_json())
    del bad["atmosphere"]["qnh_hpa"]
    with pytest.raises(ValueError, match="atmosphere"):
        Truth.from_dict(bad)


def test_former_truth_files_still_read(paper_plane_clean):
    """A format-1 truth (plane legs, no profile, standard day) reads as plane legs flying level."""
    truth = paper_plane_clean.truth
    d = json.loads(truth.to_json())
    d["format"] = "atcbias-truth/1"
    del d["trajectories"], d["atmosphere"]
    for t in d["targets"]:
        del t["vertical"]
    old = Truth.from_dict(d)
    assert old.trajectories == "plane" and old.atmosphere == Atmosphere()
    assert [t.legs for t in old.targets] == [t.legs for t in truth.targets]
    fa, fb = old.fleet(), truth.fleet()
    rng = np.random.default_rng(1)
    ac = rng.integers(0, fa.n_aircraft, 300)
    t = rng.uniform(fa.t_start[ac], fa.t_end[ac])
    sa, sb = fa.sample(ac, t), fb.sample(ac, t)
    assert np.array_equal(sa.ecef, sb.ecef) and np.array_equal(sa.fl, sb.fl)


def test_ideal_plots_recomputed_from_truth(small_noisy):
    rec, ideal = small_noisy.recording.radar, small_noisy.ideal
    again = ideal_plots(
        Truth.from_json(small_noisy.truth.to_json()), small_noisy.recording.setup, rec.sensor, rec.track, ideal.t_rel
    )
    for f in ("range_m", "x_m", "y_m", "vx_mps", "height_m"):
        assert np.max(np.abs(getattr(again, f) - getattr(ideal, f))) < 1e-6
    assert np.max(np.abs(wrap180(again.azimuth_deg - ideal.azimuth_deg))) < 1e-9
    assert np.array_equal(again.target, ideal.target)


def test_scenario_validation():
    with pytest.raises(ValueError, match="channel"):
        ChannelConfig("adsb", range_noise_m=1.0, azimuth_noise_deg=0.1, max_range_m=1e5)
    with pytest.raises(ValueError, match="duplicate"):
        dataclasses.replace(preset("small").radars[0], channels=preset("small").radars[0].channels * 2)
    with pytest.raises(ValueError, match="unknown preset"):
        simulate("nope", 1)
    with pytest.raises(ValueError, match="legs"):
        dataclasses.replace(preset("small"), legs="great_circle")
    with pytest.raises(TypeError, match="atmosphere"):
        dataclasses.replace(preset("small"), atmosphere=(1013.25, 0.0, 0.0))
    with pytest.raises(ValueError, match="climb_fraction"):
        dataclasses.replace(preset("small").fleet, climb_fraction=1.5)
    with pytest.raises(ValueError, match="speed change"):
        dataclasses.replace(preset("small").fleet, acceleration_mps2=(0.3, 0.4), acceleration_duration_s=(20.0, 30.0))
    a = preset("full").scripted[0]
    with pytest.raises(ValueError, match="anchor_s"):
        dataclasses.replace(a, anchor_s=a.t_start_s + 2.0 * a.segments[0][0])
    with pytest.raises(ValueError, match="anchor_s"):
        dataclasses.replace(a, segments=((100.0, 2.0),), anchor_s=a.t_start_s)


# ------------------------------------------------------------------------------------ CLI


def test_cli_writes_recording_and_truth(tmp_path):
    recording = pytest.importorskip("recording")
    if not hasattr(recording, "write_recording"):
        pytest.skip("recording.write_recording is not available yet")
    from typer.testing import CliRunner

    from cli.main import app
    from recording.sensors import load_sensors

    out = tmp_path / "sim"
    result = CliRunner().invoke(app, ["simulate", str(out), "--preset", "small", "--seed", "7", "--no-noise"])
    assert result.exit_code == 0, result.output
    assert "RA/psr" in result.output and "8 aircraft" in result.output
    ref = simulate("small", 7, noise=False)
    assert load_sensors(out / "sensors.json") == ref.recording.setup
    assert Truth.from_json((out / "truth.json").read_text()) == ref.truth
    from recording import read_table

    table = read_table(out / "radar.csv", ref.recording.setup)
    for col in ref.recording.radar.columns():
        x, y = getattr(table, col), getattr(ref.recording.radar, col)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), col
    bad = CliRunner().invoke(app, ["simulate", str(out), "--preset", "nope"])
    assert bad.exit_code != 0 and "unknown preset" in bad.output


# ==================================================================================== ADS-B, WAM, association


def field_from_json(w: dict, x, y):
    """The WAM bias field written out from the truth JSON parameters (module docstring of simulator.wam)."""
    cx, cy = w["center_m"]
    u, v = (x - cx) / w["radius_m"], (y - cy) / w["radius_m"]
    mono = [np.ones_like(u), u, v, u * u, u * v, v * v]
    bx = sum(c * m for c, m in zip(w["field"]["x_poly"], mono))
    by = sum(c * m for c, m in zip(w["field"]["y_poly"], mono))
    for b in w["field"]["bumps"]:
        g = np.exp(-((x - b["x_m"]) ** 2 + (y - b["y_m"]) ** 2) / (2.0 * b["sigma_m"] ** 2))
        bx, by = bx + b["x_amp_m"] * g, by + b["y_amp_m"] * g
    return bx, by


def sensor_entry(truth_dict, channel):
    (entry,) = [s for s in truth_dict["sensors"] if s["channel"] == channel]
    return entry


def rows_aircraft(truth, labels):
    index = truth.target_index()
    return np.array([index[str(t)] for t in labels], dtype=np.int64)


@pytest.fixture(scope="module")
def sf_clean():
    return simulate("small_full", seed=11, noise=False)


@pytest.fixture(scope="module")
def sf_noisy():
    return simulate("small_full", seed=11, noise=True)


@pytest.fixture(scope="module")
def full_noisy():
    return simulate("full", seed=5)


def test_noise_free_adsb_reports_follow_the_error_model_exactly(sf_clean):
    truth, rec = sf_clean.truth, sf_clean.recording
    a = rec.adsb
    assert len(a) > 1000 and np.all(a.sensor == "ADSB") and np.all(np.diff(a.time) >= 0)
    ac = rows_aircraft(truth, a.track)
    bias = np.array([truth.targets[j].adsb_time_bias_s for j in ac], dtype=float)
    t_pos = (a.time - truth.epoch_s) - bias  # the reported position is where the aircraft was b before the stamp
    x, y = true_xy(truth, ac, t_pos)
    xr, yr = lonlat_to_plane(truth.projection_center, a.lon_deg, a.lat_deg)
    # absolute stamps carry ~1e-7 s of float64 rounding: at 250 m/s that is < 1e-4 m
    assert np.max(np.hypot(xr - x, yr - y)) < 1e-3
    assert np.max(np.abs(sf_clean.adsb_ideal.t_rel - t_pos)) < 1e-6
    # barometric altitude: the true pressure FL at the position's instant, in 25 ft steps
    fl = flight_level_at(truth, ac, sf_clean.adsb_ideal.t_rel)
    assert np.array_equal(a.flight_level, np.floor(4.0 * fl + 0.5) / 4.0)
    assert np.max(np.abs(sf_clean.adsb_ideal.height_m - truth.atmosphere.height_m(fl * 30.48))) < 1e-9
    assert np.array_equal(a.nacp, np.array([truth.targets[j].nacp for j in ac], dtype=float))
    assert all(truth.targets[j].address == s for j, s in zip(ac, a.address))
    # broadcasts every second: consecutive reports of one aircraft are whole seconds apart
    for j in np.unique(ac):
        dt = np.diff(t_pos[ac == j])
        assert np.all(dt > 0.5) and np.max(np.abs(dt - np.round(dt))) < 1e-6
    # equipage: an exact 90% share (rounded) of the Mode S fleet, Mode S only
    modes = [t for t in truth.targets if t.transponder == "modes"]
    equipped = [t for t in truth.targets if t.adsb_time_bias_s is not None]
    assert len(equipped) == round(0.9 * len(modes)) and all(t.transponder == "modes" for t in equipped)
    assert all(t.nacp in (8, 9, 10) for t in equipped)
    assert all(t.nacp is None for t in truth.targets if t.adsb_time_bias_s is None)
    assert set(a.track) == {t.target for t in equipped}
    # coverage disc of 350 km around the plane origin
    assert np.max(np.hypot(x, y)) <= 350_000.0


def test_adsb_noise_has_the_nacp_sigma(sf_noisy, sf_clean):
    a, b, truth = sf_noisy.recording.adsb, sf_clean.recording.adsb, sf_noisy.truth
    for col in ("time", "sensor", "address", "flight_level", "nacp", "track"):
        assert np.array_equal(getattr(a, col), getattr(b, col))
    xa, ya = lonlat_to_plane(truth.projection_center, a.lon_deg, a.lat_deg)
    xb, yb = lonlat_to_plane(truth.projection_center, b.lon_deg, b.lat_deg)
    bound = {8: 92.6, 9: 30.0, 10: 10.0}
    sigma = np.array([bound[int(v)] for v in a.nacp]) / np.sqrt(-2.0 * np.log(0.05))  # 95% radius = 2.4477 σ
    z = np.concatenate([(xa - xb) / sigma, (ya - yb) / sigma])
    n = z.size
    assert abs(z.std() - 1.0) < 5.0 / np.sqrt(2 * n) and abs(z.mean()) < 5.0 / np.sqrt(n)


def test_noise_free_wam_reports_follow_the_error_model_exactly(sf_clean):
    truth, rec = sf_clean.truth, sf_clean.recording
    w = rec.wam
    wt = sensor_entry(truth.to_dict(), "wam")
    assert len(w) > 2000 and np.all(w.sensor == "WAM") and np.all(np.diff(w.time) >= 0)
    ac = rows_aircraft(truth, w.track)
    t_pos = (w.time - truth.epoch_s) - wt["time_bias_s"]  # position = position_id(time − time_bias)
    x, y = true_xy(truth, ac, t_pos)
    xr, yr = lonlat_to_plane(truth.projection_center, w.lon_deg, w.lat_deg)
    bx, by = field_from_json(wt, x, y)
    assert np.max(np.abs(xr - x - bx)) < 1e-3 and np.max(np.abs(yr - y - by)) < 1e-3
    amp = np.hypot(bx, by)
    assert 5.0 < np.median(amp) and np.max(amp) < 60.0 and np.ptp(bx) > 10.0 and np.ptp(by) > 10.0
    # coverage: true positions inside the 80 km disc around the centre, and reaching as far out as the traffic
    # inside the disc does (all aircraft sampled every second; Pd 0.9 at 1 s: within 1 km)
    d = np.hypot(x - wt["center_m"][0], y - wt["center_m"][1])
    fleet = truth.fleet()
    ts = np.arange(0.0, sf_clean.scenario.duration_s, 1.0)
    every = np.repeat(np.arange(fleet.n_aircraft), ts.size)
    tt = np.tile(ts, fleet.n_aircraft)
    alive = (tt >= fleet.t_start[every]) & (tt <= fleet.t_end[every])
    xs, ys = true_xy(truth, every[alive], tt[alive])
    ds = np.hypot(xs - wt["center_m"][0], ys - wt["center_m"][1])
    reach = np.max(ds[ds <= wt["radius_m"]])
    assert np.max(d) <= wt["radius_m"] and np.max(d) > reach - 1000.0 and reach > 0.9 * wt["radius_m"]
    # identities: address for Mode S, the Mode 3/A code in force at the true time for all
    fl_true = flight_level_at(truth, ac, sf_clean.wam_ideal.t_rel)
    assert np.max(np.abs(sf_clean.wam_ideal.t_rel - t_pos)) < 1e-6
    for j, addr, code, t, fl, ft in zip(ac, w.address, w.mode3a, t_pos, w.flight_level, fl_true):
        tg = truth.targets[j]
        assert addr == tg.address and code == tg.mode3a_at(t)
        q = np.floor(4.0 * ft + 0.5) / 4.0 if tg.transponder == "modes" else np.floor(ft + 0.5)
        assert fl == q
    # every aircraft of the fleet that enters the disc is reported, Mode A/C ones included
    assert {truth.targets[j].transponder for j in np.unique(ac)} == {"modes", "ssr"}


def test_wam_noise_grows_from_centre_to_edge(sf_noisy, sf_clean):
    a, b, truth = sf_noisy.recording.wam, sf_clean.recording.wam, sf_noisy.truth
    wt = sensor_entry(truth.to_dict(), "wam")
    assert np.array_equal(a.track, b.track) and np.array_equal(a.time, b.time)
    xa, ya = lonlat_to_plane(truth.projection_center, a.lon_deg, a.lat_deg)
    xb, yb = lonlat_to_plane(truth.projection_center, b.lon_deg, b.lat_deg)
    ac = rows_aircraft(truth, b.track)
    x, y = true_xy(truth, ac, (b.time - truth.epoch_s) - wt["time_bias_s"])
    q = np.minimum(np.hypot(x - wt["center_m"][0], y - wt["center_m"][1]) / wt["radius_m"], 1.0)
    sigma = 15.0 + (40.0 - 15.0) * q * q
    z = np.concatenate([(xa - xb) / sigma, (ya - yb) / sigma])
    n = z.size
    assert abs(z.std() - 1.0) < 5.0 / np.sqrt(2 * n) and abs(z.mean()) < 5.0 / np.sqrt(n)


def test_wam_cell_truth_is_the_mean_field_over_its_reports(sf_noisy):
    truth, w = sf_noisy.truth, sf_noisy.recording.wam
    d = truth.to_dict()
    wt = sensor_entry(d, "wam")
    L = wt["cell_size_m"]
    assert L == 20_000.0 and sf_noisy.recording.setup.wam[0].cell_size_m == L
    xr, yr = lonlat_to_plane(truth.projection_center, w.lon_deg, w.lat_deg)
    ci, cj = np.floor(xr / L).astype(int), np.floor(yr / L).astype(int)  # cell of the reported position
    ac = rows_aircraft(truth, w.track)
    x, y = true_xy(truth, ac, (w.time - truth.epoch_s) - wt["time_bias_s"])
    bx, by = field_from_json(wt, x, y)
    cells = d["cells"]
    assert len(cells) >= 20 and sum(c["plots"] for c in cells) == len(w)
    assert len({tuple(c["cell"]) for c in cells}) == len(cells)
    for c in cells:
        i, j = c["cell"]
        m = (ci == i) & (cj == j)
        assert c["sensor"] == "WAM" and c["plots"] == m.sum() > 0
        # true positions recomputed from the float64 stamps (~1e-7 s rounding) move the field by < 1e-8 m
        assert abs(c["x_bias_m"] - bx[m].mean()) < 1e-6 and abs(c["y_bias_m"] - by[m].mean()) < 1e-6
        fx, fy = field_from_json(wt, np.array([(i + 0.5) * L]), np.array([(j + 0.5) * L]))
        assert abs(c["x_bias_centre_m"] - fx[0]) < 1e-9 and abs(c["y_bias_centre_m"] - fy[0]) < 1e-9
        lon, lat = plane_to_lonlat(truth.projection_center, np.array([(i + 0.5) * L]), np.array([(j + 0.5) * L]))
        assert abs(c["center_lat_deg"] - lat[0]) < 1e-9 and abs(c["center_lon_deg"] - lon[0]) < 1e-9
    # a smooth field: inside a 20 km cell the mean over reports and the centre value differ by a few metres
    diff = [
        np.hypot(c["x_bias_m"] - c["x_bias_centre_m"], c["y_bias_m"] - c["y_bias_centre_m"])
        for c in cells
        if c["plots"] >= 50
    ]
    assert np.median(diff) < 5.0


def test_time_biases_take_the_mean_adsb_latency_as_zero(sf_clean, full_noisy):
    for res, given_wam in ((sf_clean, 0.15), (full_noisy, 0.15)):
        truth, sc = res.truth, res.scenario
        d = truth.to_dict()
        lat = np.array([t.adsb_time_bias_s for t in truth.targets if t.adsb_time_bias_s is not None])
        assert abs(lat.mean()) < 1e-12
        assert sensor_entry(d, "adsb")["time_bias_s"] == 0.0 and sensor_entry(d, "adsb")["sensor"] == "ADSB"
        assert d["time_reference"]["convention"] == "adsb"
        shift = d["time_reference"]["shift_s"]
        given = np.array([sc.radars[[r.id for r in sc.radars].index(s)].channel(c).time_bias_s for s, c in sc.channels])
        recorded = np.array([truth.channel(s, c).time_bias_s for s, c in sc.channels])
        assert np.allclose(recorded, given - shift, rtol=0, atol=1e-15)
        assert abs(sensor_entry(d, "wam")["time_bias_s"] - (given_wam - shift)) < 1e-15
        # the raw latencies (recorded + shift) are mostly ~N(0.2, 0.1) with a few outliers at 0.8–1.3 s
        raw = lat + shift
        out = (raw >= 0.8) & (raw <= 1.3)
        assert 1 <= out.sum() <= max(2, int(np.ceil(0.05 * raw.size)) + 1)
        assert np.all(np.abs(raw[~out] - 0.2) < 0.5)
        # the shift is the mean raw latency, and the radar stamps use the shifted biases (checked exactly in
        # the radar error-model test); radar channel biases no longer average to zero
        assert abs(shift - raw.mean()) < 1e-12 and abs(recorded.mean()) > 1e-3
    raw_full = (
        np.array([t.adsb_time_bias_s for t in full_noisy.truth.targets if t.adsb_time_bias_s is not None])
        + full_noisy.truth.time_shift_s
    )
    core = raw_full[raw_full < 0.8]
    assert abs(np.median(core) - 0.2) < 0.08 and 0.05 < core.std() < 0.16


def test_without_adsb_the_radar_mean_is_the_time_reference():
    sc = dataclasses.replace(preset("small_full"), adsb=None)
    res = simulate(sc, seed=3, noise=False)
    truth = res.truth
    recorded = np.array([c.time_bias_s for c in truth.sensors])
    given = np.array([r.channel(c).time_bias_s for r in sc.radars for c in r.channel_names])
    assert abs(recorded.mean()) < 1e-15 and truth.time_reference == "radar"
    assert abs(truth.wam.time_bias_s - (0.15 - given.mean())) < 1e-15
    assert res.recording.adsb is None and all(t.adsb_time_bias_s is None for t in truth.targets)
    assert "adsb" not in {s["channel"] for s in truth.to_dict()["sensors"]}


def test_radar_error_model_holds_in_the_full_scenario(sf_clean):
    """Target plots of small_full (shifted time biases, squawk changes, scripted aircraft) still follow the
    radar error model exactly; clutter rows are left out."""
    res, truth = sf_clean, sf_clean.truth
    rec = res.recording.radar
    rows = np.flatnonzero(res.truth_labels["radar"] != "")
    geom, _ = independent_polar(res, rows)
    for ch in truth.sensors:
        m = (rec.sensor[rows] == ch.sensor) & (rec.channel[rows] == ch.channel)
        r = rows[m]
        delay = (
            np.zeros(r.size)
            if ch.channel == "psr"
            else np.array([truth.target(t).delay_m(ch.channel) for t in rec.track[r]], dtype=float)
        )
        assert (
            np.max(
                np.abs(rec.range_m[r] - geom["range"][m] - (ch.range_gain * geom["range"][m] + ch.range_bias_m + delay))
            )
            < 1e-6
        )
        assert np.max(np.abs((rec.time[r] - truth.epoch_s - ch.time_bias_s) - res.ideal.t_rel[r])) < 1e-6
        if ch.channel != "psr":
            t = res.ideal.t_rel[r]
            assert all(truth.target(lab).mode3a_at(tt) == code for lab, tt, code in zip(rec.track[r], t, rec.mode3a[r]))


def test_unlabelled_recording_keeps_the_truth_labels(sf_noisy):
    bare = simulate("small_full", seed=11, noise=True, labels=False)
    assert bare.truth == sf_noisy.truth and not bare.labelled and sf_noisy.labelled
    for table in ("radar", "adsb", "wam"):
        a, b = getattr(bare.recording, table), getattr(sf_noisy.recording, table)
        assert np.all(a.track == "") and len(a) == len(b) > 0
        for col in a.columns():
            if col != "track":
                x, y = getattr(a, col), getattr(b, col)
                assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (table, col)
        # the truth labels are what the labelled run writes, in both runs
        assert np.array_equal(bare.truth_labels[table], b.track)
        assert np.array_equal(sf_noisy.truth_labels[table], b.track)
    assert np.count_nonzero(bare.truth_labels["radar"] == "") > 0  # clutter has no aircraft


def test_clutter_lies_inside_psr_coverage_and_carries_nothing(sf_noisy):
    res = sf_noisy
    rec, ideal, sc = res.recording.radar, res.ideal, res.scenario
    cl = res.truth_labels["radar"] == ""
    assert np.array_equal(cl, ideal.target == -1)
    assert np.all(rec.channel[cl] == "psr") and set(rec.sensor[cl]) == {"RA"}
    assert np.all(rec.mode3a[cl] == "") and np.all(rec.address[cl] == "") and np.all(np.isnan(rec.flight_level[cl]))
    ra = sc.radars[0]
    psr = ra.channel("psr")
    assert np.all((rec.range_m[cl] >= 500.0) & (rec.range_m[cl] <= psr.max_range_m))
    assert np.all((rec.azimuth_deg[cl] >= 0.0) & (rec.azimuth_deg[cl] < 360.0))
    # each false plot lies where the antenna points at its time, stamped like the channel's plots
    beam = ra.phase_deg + 360.0 * ideal.t_rel[cl] / ra.rotation_period_s
    assert np.max(np.abs(wrap180(beam - rec.azimuth_deg[cl]))) < 1e-8
    tb = res.truth.channel("RA", "psr").time_bias_s
    assert np.max(np.abs(rec.time[cl] - res.truth.epoch_s - tb - ideal.t_rel[cl])) < 1e-6
    # Poisson(5) per scan: the count within 5 standard deviations; uniform per unit area (r² uniform)
    scans = sc.duration_s / ra.rotation_period_s
    assert abs(cl.sum() - 5.0 * scans) < 5.0 * np.sqrt(5.0 * scans)
    # ideal values recomputed from the truth: the target rows agree, the clutter rows have no aircraft
    again = ideal_plots(res.truth, res.recording.setup, rec.sensor, res.truth_labels["radar"], ideal.t_rel)
    assert np.array_equal(again.target, ideal.target) and np.all(np.isnan(again.range_m[cl]))
    assert np.max(np.abs(again.range_m[~cl] - ideal.range_m[~cl])) < 1e-6
    r2 = (rec.range_m[cl] ** 2 - 500.0**2) / (psr.max_range_m**2 - 500.0**2)
    assert abs(r2.mean() - 0.5) < 5.0 * np.sqrt(1.0 / 12.0 / cl.sum())
    assert abs(np.mean(np.cos(np.radians(rec.azimuth_deg[cl])))) < 5.0 * np.sqrt(0.5 / cl.sum())


def test_clutter_override_leaves_target_plots_unchanged():
    base = simulate("small", seed=3)
    more = simulate("small", seed=3, clutter=2.0)
    none = simulate("small_full", seed=3, clutter=0)
    assert np.all(none.truth_labels["radar"] != "")
    keep = more.truth_labels["radar"] != ""
    for col in base.recording.radar.columns():
        x, y = getattr(more.recording.radar, col)[keep], getattr(base.recording.radar, col)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), col
    assert more.truth == base.truth
    scans = 900.0 / 4.0
    assert abs((~keep).sum() - 2.0 * scans) < 5.0 * np.sqrt(2.0 * scans)
    with pytest.raises(ValueError, match="clutter"):
        simulate("small", seed=3, clutter=-1.0)


def test_reused_codes_and_squawk_changes(full_noisy, sf_noisy):
    for res, n_reused, n_changes in ((full_noisy, 7, 3), (sf_noisy, 3, 1)):
        truth, rec = res.truth, res.recording.radar
        reused = [t for t in truth.targets if "reused_code" in t.tags]
        pair = [t for t in truth.targets if "close_pair" in t.tags]
        assert len(reused) == n_reused and len(pair) == 2
        assert all(t.transponder == "ssr" and t.mode3a in ("7000", "2000") for t in reused + pair)
        # several aircraft squawk 7000 at once: count those airborne at the busiest instant
        sq = [t for t in truth.targets if t.mode3a == "7000"]
        starts = np.array([t.t_start for t in sq])
        at_once = max(sum(s.t_start <= t0 <= s.t_end for s in sq) for t0 in starts)
        assert at_once >= 3
        # the radar table shows the code on several true aircraft, and 2000 too
        for code, least in (("7000", 3), ("2000", 1)):
            m = rec.mode3a == code
            assert len(set(res.truth_labels["radar"][m])) >= least
        # the close pair flies side by side 2.5 km apart, 1000 ft apart in height, at the same time: on the plane
        # exactly with plane legs; with geodesic legs (same start points and grid course) the two geodesics
        # converge by ~0.3 m over their 100+ km, and ground distances differ from plane ones by the scale factor
        a, b = pair
        t = np.linspace(max(a.t_start, b.t_start), min(a.t_end, b.t_end), 50)
        ia, ib = np.full(t.size, truth.target_index()[a.target]), np.full(t.size, truth.target_index()[b.target])
        lat_a, lon_a = geodesic_position(truth, ia, t)
        lat_b, lon_b = geodesic_position(truth, ib, t)
        assert np.allclose(GEOD.inv(lon_a, lat_a, lon_b, lat_b)[2], 2500.0, atol=1.0)
        assert abs(a.flight_level - b.flight_level) == 10.0
        if res is sf_noisy:
            plane = simulate(dataclasses.replace(sf_noisy.scenario, legs="plane"), seed=11, noise=False).truth
            xa, ya, _, _ = traj_state(plane, ia, t)
            xb, yb, _, _ = traj_state(plane, ib, t)
            assert np.allclose(np.hypot(xa - xb, ya - yb), 2500.0, atol=1e-6)
        # squawk changes: one label, the old code before and the new code after, both in the radar table
        changed = [t for t in truth.targets if t.mode3a_changes]
        assert len(changed) == n_changes and all("squawk_change" in t.tags for t in changed)
        others = {t.mode3a for t in truth.targets}
        for tg in changed:
            ((tc, new),) = tg.mode3a_changes
            assert tg.t_start < tc < tg.t_end and new != tg.mode3a and new not in others
            m = (res.truth_labels["radar"] == tg.target) & (rec.channel != "psr")
            before = res.ideal.t_rel[m] < tc
            assert before.any() and (~before).any()
            assert set(rec.mode3a[m][before]) == {tg.mode3a} and set(rec.mode3a[m][~before]) == {new}
            assert set(rec.track[m]) == {tg.target}


def test_crossing_pair_crosses_at_the_same_height(full_noisy, sf_noisy):
    from simulator.presets import CROSSING_DT_S

    plane_sf = simulate(dataclasses.replace(sf_noisy.scenario, legs="plane"), seed=11, noise=False)
    for res in (full_noisy, sf_noisy, plane_sf):
        truth = res.truth
        a, b = [t for t in truth.targets if "crossing" in t.tags]
        assert a.flight_level == b.flight_level and {a.transponder, b.transponder} == {"modes", "ssr"}
        idx = truth.target_index()
        t = np.arange(max(a.t_start, b.t_start), min(a.t_end, b.t_end), 0.05)
        sa = true_state(truth, np.full(t.size, idx[a.target]), t)
        sb = true_state(truth, np.full(t.size, idx[b.target]), t)
        d = np.hypot(sa["x"] - sb["x"], sa["y"] - sb["y"])
        k = int(np.argmin(d))
        # closest approach under 600 m, near the middle of both flights, on courses 100° apart
        assert d[k] < 600.0 and abs(t[k] - 0.5 * (a.t_start + a.t_end)) < 10.0
        cross = abs(wrap180(np.degrees(np.arctan2(sa["vy"][k], sa["vx"][k]) - np.arctan2(sb["vy"][k], sb["vx"][k]))))
        assert 90.0 <= cross <= 110.0
        # both pass the crossing point, CROSSING_DT_S apart
        sc_a, sc_b = [s for s in res.scenario.scripted if s.tag == "crossing"]
        assert (sc_a.x_m, sc_a.y_m) == (sc_b.x_m, sc_b.y_m) and sc_b.anchor_s - sc_a.anchor_s == CROSSING_DT_S
        for tg, s in ((a, sc_a), (b, sc_b)):
            x, y = true_xy(truth, np.array([idx[tg.target]]), np.array([s.anchor_s]))
            assert np.hypot(x[0] - s.x_m, y[0] - s.y_m) < 1e-6
        if truth.trajectories == "plane":
            # the straight tracks intersect at one point, passed CROSSING_DT_S apart
            pa, va = np.array([sa["x"][0], sa["y"][0]]), np.array([sa["vx"][0], sa["vy"][0]])
            pb, vb = np.array([sb["x"][0], sb["y"][0]]), np.array([sb["vx"][0], sb["vy"][0]])
            s = np.linalg.solve(np.stack([va, -vb], axis=1), pb - pa)
            assert abs((t[0] + s[1]) - (t[0] + s[0]) - CROSSING_DT_S) < 1e-6
        # the radars do see both around the crossing, with the same reported flight level
        rec = res.recording.radar
        for tg in (a, b):
            m = (res.truth_labels["radar"] == tg.target) & (np.abs(res.ideal.t_rel - t[k]) < 30.0)
            assert m.sum() >= 3
            assert set(rec.flight_level[m & (rec.channel == "ssr")]) <= {np.floor(tg.flight_level + 0.5)}


def test_full_presets_layout(full_noisy, sf_noisy):
    setup = full_noisy.recording.setup
    paper_setup = preset("paper")
    assert [r.id for r in setup.radars] == [r.id for r in paper_setup.radars]
    assert [(s.id, s.sac, s.sic) for s in setup.adsb] == [("ADSB", 20, 200)]
    assert [(s.id, s.sac, s.sic, s.cell_size_m) for s in setup.wam] == [("WAM", 20, 100, 20_000.0)]
    counts = full_noisy.recording.table_counts()
    assert counts["radar"] > 50_000 and counts["adsb"] > 20_000 and counts["wam"] > 20_000
    assert len(full_noisy.truth.targets) == 65
    wam = full_noisy.scenario.wam
    assert wam.radius_m == 100_000.0 and np.hypot(*wam.center_m) == 0.0
    # the random fleet is the paper one: same trajectories for the first 61 aircraft
    paper_clean = simulate("paper", seed=5, noise=False)
    assert [t.legs for t in full_noisy.truth.targets[:61]] == [t.legs for t in paper_clean.truth.targets]
    assert [t.vertical for t in full_noisy.truth.targets[:61]] == [t.vertical for t in paper_clean.truth.targets]
    assert [t.legs for t in sf_noisy.truth.targets[:8]] == [t.legs for t in simulate("small", 11).truth.targets]
    assert [r.channels for r in sf_noisy.recording.setup.radars] == [("psr", "ssr"), ("ssr", "modes")]


def test_truth_json_round_trip_with_adsb_wam_and_cells(sf_noisy):
    text = sf_noisy.truth.to_json()
    back = Truth.from_json(text)
    assert back == sf_noisy.truth and len(back.cells) > 0 and back.wam is not None and back.adsb is not None
    d = json.loads(text)
    assert sensor_entry(d, "adsb") | {} == {**sensor_entry(d, "adsb"), "sensor": "ADSB", "time_bias_s": 0.0}
    assert set(d["cells"][0]) >= {
        "sensor",
        "cell",
        "x_bias_m",
        "y_bias_m",
        "x_bias_centre_m",
        "y_bias_centre_m",
        "plots",
    }
    for t in d["targets"]:
        assert ("adsb_time_bias_s" in t) and (t["adsb_time_bias_s"] is None or t["transponder"] == "modes")
    # a radar-only truth reads back and has no ADS-B/WAM entries
    small = simulate("small", 2).truth
    assert Truth.from_json(small.to_json()) == small and small.cells == () and small.adsb is None
    bad = json.loads(text)
    del bad["cells"][1]["plots"]
    with pytest.raises(ValueError, match=r"cells\[1\]"):
        Truth.from_dict(bad)


def test_cli_writes_full_unlabelled_recording(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app
    from recording import load_recording_dir, read_table
    from recording.sensors import load_sensors

    out = tmp_path / "sim"
    result = CliRunner().invoke(app, ["simulate", str(out), "--preset", "small_full", "--seed", "4", "--no-labels"])
    assert result.exit_code == 0, result.output
    assert "unlabelled" in result.output and "ADS-B" in result.output and "WAM" in result.output
    ref = simulate("small_full", 4, labels=False)
    setup = load_sensors(out / "sensors.json")
    assert setup == ref.recording.setup
    assert Truth.from_json((out / "truth.json").read_text()) == ref.truth
    for table in ("radar", "adsb", "wam"):
        got, want = read_table(out / f"{table}.csv", setup), getattr(ref.recording, table)
        for col in want.columns():
            x, y = getattr(got, col), getattr(want, col)
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (table, col)
    lines = (out / "truth" / "truth_labels.csv").read_text().splitlines()
    assert lines[0] == "table,row,target"
    rows = [line.split(",") for line in lines[1:]]
    for table in ("radar", "adsb", "wam"):
        mine = [r for r in rows if r[0] == table]
        assert [int(r[1]) for r in mine] == list(range(len(ref.truth_labels[table])))
        assert [r[2] for r in mine] == list(ref.truth_labels[table])
    # the labels file is not taken for a measurement table
    loaded = load_recording_dir(out)
    assert loaded.table_counts() == ref.recording.table_counts()
    res = CliRunner().invoke(app, ["simulate", str(tmp_path / "c"), "--preset", "small", "--clutter", "1"])
    assert res.exit_code == 0 and "clutter plots" in res.output


# ==================================================================================== heights: the atmosphere

ICAO_PRESSURE_HPA = {
    0: 1013.25,
    5_000: 843.1,
    10_000: 696.8,
    18_000: 506.0,
    30_000: 300.9,
    35_000: 238.4,
    39_000: 196.8,
}
"""ICAO standard atmosphere (Doc 7488; US Standard Atmosphere 1976): pressure at pressure altitudes in feet."""


def test_isa_pressure_matches_the_icao_table():
    ft = np.array(sorted(ICAO_PRESSURE_HPA), dtype=float)
    p = sim_atm.isa_pressure_hpa(ft * 0.3048)
    assert np.max(np.abs(p - np.array([ICAO_PRESSURE_HPA[int(f)] for f in ft]))) < 0.05  # the table's rounding
    assert sim_atm.isa_pressure_hpa(0.0) == 1013.25


def _hydrostatic_height(qnh, dt, p_target):
    """Independent reference: dH/d(ln p) = −R T(H) / g₀ with T(H) = T_ISA(H) + ΔT, integrated from (QNH, H = 0)."""
    from scipy.integrate import solve_ivp

    def rhs(_, h):
        temp = (288.15 - 0.0065 * min(h[0], 11_000.0)) + dt
        return [-287.05287 * temp / 9.80665]

    sol = solve_ivp(rhs, (np.log(qnh), np.log(p_target)), [0.0], method="DOP853", rtol=1e-12, atol=1e-9, max_step=0.01)
    return sol.y[0, -1]


@pytest.mark.parametrize("qnh,dt", [(1013.25, 0.0), (985.0, -15.0), (1040.0, 20.0), (1031.0, 14.0), (1000.0, -5.0)])
def test_height_of_a_pressure_level_follows_the_hydrostatic_equation(qnh, dt):
    for fl in (0.0, 50.0, 100.0, 180.0, 250.0, 330.0, 350.0, 370.0, 390.0, 430.0):
        hp = fl * 30.48
        ref = _hydrostatic_height(qnh, dt, float(sim_atm.isa_pressure_hpa(hp)))
        assert abs(float(sim_atm.geopotential_height_m(hp, qnh, dt)) - ref) < 1e-3, (qnh, dt, fl)


def test_height_closed_forms():
    """QNH 1013.25: H = H_p (T₀ + ΔT) / T₀ in the troposphere; above both tropopauses (isothermal layers) the
    thickness between two pressure levels is R T / g₀ ln(p₁ / p₂), i.e. (T₁₁ + ΔT) / T₁₁ times the ISA one;
    the surface level moves by (T₀ + ΔT) / L (1 − (p₀ / QNH)^(R L / g₀)) (≈ 8.4 m per hPa); ISA geopotential →
    geometric heights of the US Standard Atmosphere 1976 table."""
    hp = np.array([0.0, 3048.0, 7000.0, 10_000.0])
    for dt in (-15.0, 0.0, 20.0):
        assert np.allclose(
            sim_atm.geopotential_height_m(hp, 1013.25, dt), hp * (288.15 + dt) / 288.15, rtol=0, atol=1e-9
        )
        h1, h2 = sim_atm.geopotential_height_m(np.array([12_500.0, 15_000.0]), 1013.25, dt)
        assert abs((h2 - h1) - (216.65 + dt) / 216.65 * 2500.0) < 1e-9
        dp = np.log(sim_atm.isa_pressure_hpa(12_500.0) / sim_atm.isa_pressure_hpa(15_000.0))
        assert abs((h2 - h1) - 287.05287 * (216.65 + dt) / 9.80665 * dp) < 1e-6
    for qnh in (985.0, 1040.0):
        h0 = float(sim_atm.geopotential_height_m(0.0, qnh, 0.0))
        assert h0 == pytest.approx(
            288.15 / 0.0065 * (1.0 - (1013.25 / qnh) ** (287.05287 * 0.0065 / 9.80665)), abs=1e-9
        )
        assert 8.0 < h0 / (qnh - 1013.25) < 8.9
    # US Standard Atmosphere 1976: geopotential 11 000 m at geometric 11 019.1 m, 20 000 m at 20 063.1 m
    assert sim_atm.geometric_height_m(np.array([11_000.0, 20_000.0])) == pytest.approx([11_019.1, 20_063.1], abs=0.05)


def test_standard_day_is_the_convention_and_a_real_day_moves_the_aircraft():
    hp = np.array([3048.0, 10_668.0, 11_887.2])
    assert Atmosphere().standard and np.array_equal(Atmosphere().height_m(hp), hp)
    # any other day: physical chain h = z(H) + N; ISA with a geoid undulation is z(H_p) + N
    isa_n = Atmosphere(geoid_undulation_m=50.0)
    assert not isa_n.standard
    assert np.allclose(isa_n.height_m(hp), 6_356_766.0 * hp / (6_356_766.0 - hp) + 50.0, rtol=0, atol=1e-9)
    # a warm, high-pressure day lifts FL350 by hundreds of metres, a cold low one lowers it
    warm, cold = Atmosphere(1035.0, 20.0, 50.0), Atmosphere(985.0, -15.0, 20.0)
    assert 800.0 < warm.height_of_flight_level(350.0) - 350.0 * 30.48 < 1100.0
    assert -700.0 < cold.height_of_flight_level(350.0) - 350.0 * 30.48 < -400.0
    # heights increase with the flight level on any day
    fl = np.linspace(0.0, 450.0, 200)
    for day in (warm, cold, DAY):
        assert np.all(np.diff(day.height_of_flight_level(fl)) > 0)
    with pytest.raises(ValueError, match="qnh_hpa"):
        Atmosphere(qnh_hpa=2000.0)


def test_random_day_draws_in_the_stated_ranges():
    days = [random_day(s) for s in range(200)]
    q = np.array([d.qnh_hpa for d in days])
    dt = np.array([d.temperature_deviation_k for d in days])
    n = np.array([d.geoid_undulation_m for d in days])
    assert q.min() >= 985.0 and q.max() <= 1040.0 and dt.min() >= -15.0 and dt.max() <= 20.0
    assert n.min() >= 20.0 and n.max() <= 55.0
    assert q.max() - q.min() > 45.0 and dt.max() - dt.min() > 30.0 and n.max() - n.min() > 30.0
    assert random_day(7) == random_day(7) != random_day(8)


def test_non_standard_day_reports_pressure_altitude_and_measures_true_heights(small_day_clean):
    """Mode C and ADS-B report the pressure FL; the radars measure the true geometry (error model test above
    with the same scenario); the truth records the day."""
    res = small_day_clean
    truth, ideal = res.truth, res.ideal
    assert truth.atmosphere == DAY and Truth.from_json(truth.to_json()).atmosphere == DAY
    assert json.loads(truth.to_json())["atmosphere"] == {
        "qnh_hpa": 1031.0,
        "temperature_deviation_k": 14.0,
        "geoid_undulation_m": 51.0,
    }
    rows = ideal.target >= 0
    lift = ideal.height_m[rows] - ideal.flight_level[rows] * 30.48
    assert np.all(lift > 51.0 + 100.0)  # 18 hPa above standard and 14 K warmer: well above FL · 30.48 + N
    assert np.allclose(ideal.height_m[rows], DAY.height_of_flight_level(ideal.flight_level[rows]), rtol=0, atol=1e-9)
    for tgt in truth.targets:
        assert tgt.height_m == pytest.approx(float(DAY.height_of_flight_level(tgt.flight_level)), abs=1e-9)
    # same traffic as on the standard day, same reported flight levels for the same aircraft and scans
    std = simulate("small", seed=11, noise=False)
    assert [t.legs for t in std.truth.targets] == [t.legs for t in truth.targets]

    def key(r):
        rec = r.recording.radar
        m = rec.channel != "psr"
        return set(zip(rec.sensor[m], rec.channel[m], rec.track[m], np.round(r.ideal.t_rel[m], 3), rec.flight_level[m]))

    assert len(key(std) & key(res)) > 0.9 * len(key(std))


def test_random_day_is_drawn_from_the_seed_and_recorded():
    sc = dataclasses.replace(preset("small"), random_day=True)
    a, b, c = simulate(sc, 2, noise=False), simulate(sc, 2, noise=False), simulate(sc, 3, noise=False)
    day = a.truth.atmosphere
    assert day == b.truth.atmosphere != c.truth.atmosphere and not day.standard
    assert 985.0 <= day.qnh_hpa <= 1040.0 and -15.0 <= day.temperature_deviation_k <= 20.0
    assert 20.0 <= day.geoid_undulation_m <= 55.0
    # the day does not change the traffic drawn from the same seed
    assert [t.legs for t in a.truth.targets] == [t.legs for t in simulate("small", 2, noise=False).truth.targets]
    assert preset("paper_day") == dataclasses.replace(
        preset("paper"), name="paper_day", random_day=True, geometric_heights=True
    )
    assert preset("full_day") == dataclasses.replace(
        preset("full"), name="full_day", random_day=True, geometric_heights=True
    )


def test_geometric_heights_leave_every_other_draw_alone():
    """ADS-B/WAM geometric heights come from their own random stream: the tables are otherwise the same."""
    base = simulate("small_full", 4)
    with_h = simulate(dataclasses.replace(preset("small_full"), geometric_heights=True), 4)
    assert np.isnan(base.recording.adsb.geometric_height_m).all()
    for name in ("radar", "adsb", "wam"):
        a, b = getattr(base.recording, name), getattr(with_h.recording, name)
        for col in a.columns():
            if col != "geometric_height_m":
                np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=f"{name}.{col}")
    # the standard day: GNSS height = FL · 30.48 m of the true level + noise
    adsb, ideal = with_h.recording.adsb, with_h.adsb_ideal
    ok = np.isfinite(adsb.geometric_height_m)
    assert ok.any()
    np.testing.assert_allclose(ideal.height_m[ok], ideal.flight_level[ok] * 30.48, atol=1e-9)
    assert np.std(adsb.geometric_height_m[ok] - ideal.height_m[ok]) < 15.0
