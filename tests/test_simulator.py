"""Tests of the radar traffic simulator against closed forms and an independent coordinate chain.

The independent chain used here: trajectories evaluated with complex arithmetic
(``p = p0 + v0 (e^{iωτ} − 1) / (iω)``), the stereographic inverse through a pyproj CRS-to-CRS
transformer, WGS-84 geodetic → ECEF and ENU written out in numpy (no ``proj=cart``, nothing from
``simulator.geometry``).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from pyproj import CRS, Geod, Transformer

from estimator.types import DEFAULT_NOISE, RADAR_TERMS
from simulator import FleetConfig, RadarConfig, Scenario, ChannelConfig, Truth, ideal_plots, preset, simulate
from simulator import radar as sim_radar

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563


# ------------------------------------------------------------------------------------ independent chain


def traj_state(truth: Truth, aircraft: np.ndarray, t: np.ndarray):
    """(x, y, vx, vy) from the truth legs with complex arithmetic (independent of simulator code)."""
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


def geodetic_to_ecef(lat_deg, lon_deg, h):
    e2 = WGS84_F * (2.0 - WGS84_F)
    p, l = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(p) ** 2)
    return np.stack([(n + h) * np.cos(p) * np.cos(l), (n + h) * np.cos(p) * np.sin(l),
                     (n * (1.0 - e2) + h) * np.sin(p)], axis=-1)


def plane_to_lonlat(center, x, y):
    sterea = CRS.from_proj4(f"+proj=sterea +lat_0={center[0]} +lon_0={center[1]} +k_0=1 +x_0=0 +y_0=0 "
                            "+ellps=WGS84 +units=m")
    tr = Transformer.from_crs(sterea, sterea.geodetic_crs, always_xy=True)
    lon, lat = tr.transform(x, y)
    return np.asarray(lon), np.asarray(lat)


def independent_polar(result, rows=None):
    """Ideal (range, azimuth, elevation, ground distance) of every radar row, recomputed from the truth."""
    truth, rec, ideal = result.truth, result.recording, result.ideal
    rows = np.arange(len(rec.radar)) if rows is None else rows
    t = ideal.t_rel[rows]
    aircraft = np.array([int(s[1:]) for s in rec.radar.track[rows]])
    assert all(truth.targets[j].target == rec.radar.track[r] for j, r in zip(aircraft, rows))
    x, y, vx, vy = traj_state(truth, aircraft, t)
    h = np.array([truth.targets[j].height_m for j in aircraft])
    lon, lat = plane_to_lonlat(truth.projection_center, x, y)
    p = geodetic_to_ecef(lat, lon, h)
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
        _, _, dist = Geod(a=WGS84_A, f=WGS84_F).inv(np.full(m.sum(), site.lon_deg), np.full(m.sum(), site.lat_deg),
                                                    lon[m], lat[m])
        out["ground"][m] = dist
    return out, dict(x=x, y=y, vx=vx, vy=vy, h=h)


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


# ------------------------------------------------------------------------------------ error model


@pytest.mark.parametrize("name", ["small_clean", "paper_clean"])
def test_noise_free_plots_follow_the_error_model_exactly(name, request):
    res = request.getfixturevalue(name)
    rec, truth, ideal = res.recording.radar, res.truth, res.ideal
    geom, state = independent_polar(res)
    # the ideal bundle agrees with the independent chain
    assert np.max(np.abs(geom["range"] - ideal.range_m)) < 1e-6
    assert np.max(np.abs(wrap180(geom["azimuth"] - ideal.azimuth_deg))) < 1e-9
    assert np.max(np.abs(state["x"] - ideal.x_m)) < 1e-6 and np.max(np.abs(state["vy"] - ideal.vy_mps)) < 1e-9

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
        expected_da = (ch.azimuth_bias_deg + ch.eccentricity_sin_deg * np.sin(th)
                       + ch.eccentricity_cos_deg * np.cos(th))
        assert np.max(np.abs(wrap180(rec.azimuth_deg[m] - th_id) - expected_da)) < 1e-9
        assert np.all((rec.azimuth_deg[m] >= 0.0) & (rec.azimuth_deg[m] < 360.0))
        # time = time_id + time_bias (absolute stamps carry float64 rounding of ~1e-7 s)
        assert np.max(np.abs((rec.time[m] - truth.epoch_s - ch.time_bias_s) - ideal.t_rel[m])) < 1e-6
        assert np.max(np.abs(ideal.transponder_delay_m[m] - delay)) == 0.0
        # flight level: quantised true FL on secondary channels, missing on PSR
        fl = np.array([truth.target(t).flight_level for t in rec.track[m]])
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
        cross = sim_radar.beam_crossings(r, sim_radar.SiteFrame.of(r), fleet, sc.projection_center)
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


# ------------------------------------------------------------------------------------ trajectories


def test_turns_have_constant_rate_and_straight_legs_constant_velocity(paper_clean):
    truth = paper_clean.truth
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
        assert tgt.height_m == pytest.approx(tgt.flight_level * 30.48, abs=1e-9)


def test_trajectories_are_continuous_at_leg_joins(paper_clean):
    for tgt in paper_clean.truth.targets:
        for a, b in zip(tgt.legs[:-1], tgt.legs[1:]):
            assert a.t_end == b.t_start
            sa = np.array(a.state(np.array([a.t_end]))).ravel()
            sb = np.array(b.state(np.array([b.t_start]))).ravel()
            assert np.max(np.abs(sa[:2] - sb[:2])) < 1e-6
            assert np.max(np.abs(sa[2:] - sb[2:])) < 1e-9


def test_vectorised_fleet_matches_legs(small_clean):
    truth = small_clean.truth
    fleet = truth.fleet()
    rng = np.random.default_rng(0)
    aircraft = rng.integers(0, fleet.n_aircraft, 500)
    t = rng.uniform(fleet.t_start[aircraft], fleet.t_end[aircraft])
    got = np.array(fleet.state(aircraft, t))
    ref = np.array(traj_state(truth, aircraft, t))
    assert np.max(np.abs(got - ref)) < 1e-6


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
    radar = RadarConfig("H", 40.4, -3.7, 10.0, rotation_period_s=5.0, phase_deg=0.0,
                        channels=(ChannelConfig("psr", range_noise_m=50.0, azimuth_noise_deg=0.05,
                                                max_range_m=2.0e6),
                                  ChannelConfig("ssr", range_noise_m=50.0, azimuth_noise_deg=0.05,
                                                max_range_m=150_000.0)))
    fleet = FleetConfig(n_aircraft=12, flight_level=(50.0, 80.0), area_radius_m=450_000.0,
                        leg_duration_s=(300.0, 900.0), flight_duration_s=(1200.0, 1800.0))
    return Scenario("horizon", (40.4, -3.7), 1.8e9, 1800.0, (radar,), fleet)


def test_horizon_and_max_range_cut_plots():
    res = simulate(_horizon_scenario(), seed=2, noise=False)
    rec, truth = res.recording.radar, res.truth
    sc = res.scenario
    r = sc.radars[0]
    site = sim_radar.SiteFrame.of(r)
    cross = sim_radar.beam_crossings(r, site, truth.fleet(), sc.projection_center)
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
    table1 = {("R1", "psr"): (110, 50), ("R2", "modes"): (74, 0), ("R2", "ssr"): (74, 0), ("R3", "ssr"): (74, 25),
              ("R4", "ssr"): (74, 25), ("R5", "modes"): (74, 150), ("R5", "ssr"): (74, 150)}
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
    sites = geodetic_to_ecef(np.array([r.lat_deg for r in setup.radars]), np.array([r.lon_deg for r in setup.radars]),
                             np.zeros(5))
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
    assert (len(a.recording.radar) != len(c.recording.radar)
            or not np.array_equal(a.recording.radar.range_m, c.recording.radar.range_m))


def test_truth_json_round_trip(small_clean, paper_clean):
    for res in (small_clean, paper_clean):
        text = res.truth.to_json()
        back = Truth.from_json(text)
        assert back == res.truth
        d = json.loads(text)
        assert set(d["sensors"][0]) >= set(RADAR_TERMS) | {"sensor", "channel", "noise"}
        assert set(d["targets"][0]) >= {"target", "address", "mode3a", "ssr_transponder_delay_m",
                                        "modes_transponder_delay_m", "legs"}
    bad = json.loads(small_clean.truth.to_json())
    del bad["targets"][2]["legs"][0]["kind"]
    with pytest.raises(ValueError, match=r"targets\[2\]"):
        Truth.from_dict(bad)


def test_ideal_plots_recomputed_from_truth(small_noisy):
    rec, ideal = small_noisy.recording.radar, small_noisy.ideal
    again = ideal_plots(Truth.from_json(small_noisy.truth.to_json()), small_noisy.recording.setup,
                        rec.sensor, rec.track, ideal.t_rel)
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


# ------------------------------------------------------------------------------------ CLI


def test_cli_writes_recording_and_truth(tmp_path):
    recording = pytest.importorskip("recording")
    if not hasattr(recording, "write_recording"):
        pytest.skip("recording.write_recording is not available yet")
    from typer.testing import CliRunner

    from atcbias.cli import app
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
