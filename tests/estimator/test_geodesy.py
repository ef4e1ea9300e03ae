"""Tests of the projection chain (estimator/geodesy.py, paper section 2.1, eq. 2).

References used here are independent of the module: closed-form WGS-84 formulas written out below,
exact chord geometry for targets due north / due east of a site, central finite differences of the
full projection chain, and a seeded Monte Carlo for the noise covariance.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from estimator.geodesy import (
    RadarGeometry,
    StereographicPlane,
    ecef_to_geodetic,
    flight_level_to_height_m,
    geodetic_to_ecef,
    measurement_covariance,
    radar_bias_jacobian,
    track_bias_jacobian,
    unbiased_conversion,
    wrap_deg,
)
from estimator.types import RADAR_TERMS

A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
D2R = np.pi / 180.0

CENTER = (46.6, 7.9)
SITE = (46.9, 6.5, 420.0)


@pytest.fixture(scope="module")
def plane() -> StereographicPlane:
    return StereographicPlane(*CENTER)


@pytest.fixture(scope="module")
def radar(plane) -> RadarGeometry:
    return RadarGeometry(*SITE, plane)


def closed_form_ecef(lat_deg, lon_deg, h):
    """WGS-84 geodetic -> ECEF, written out (independent of the module)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    return np.column_stack(
        [(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon), (n * (1.0 - E2) + h) * np.sin(lat)]
    )


def enu_reference(site, lat_deg, lon_deg, h):
    """Range, azimuth [0, 360), elevation of targets from ``site`` via closed-form ECEF and ENU axes."""
    lat0, lon0, h0 = site
    d = closed_form_ecef(lat_deg, lon_deg, h) - closed_form_ecef(lat0, lon0, h0)
    p, l = np.radians(lat0), np.radians(lon0)
    east = np.array([-np.sin(l), np.cos(l), 0.0])
    north = np.array([-np.sin(p) * np.cos(l), -np.sin(p) * np.sin(l), np.cos(p)])
    up = np.array([np.cos(p) * np.cos(l), np.cos(p) * np.sin(l), np.sin(p)])
    de, dn, du = d @ east, d @ north, d @ up
    return (
        np.sqrt(de**2 + dn**2 + du**2),
        np.degrees(np.arctan2(de, dn)) % 360.0,
        np.degrees(np.arctan2(du, np.hypot(de, dn))),
    )


def random_targets(seed: int, n: int, max_range_m: float = 300e3, min_range_m: float = 5e3):
    """Random geodetic points within ``max_range_m`` (ground distance, approx.) of the site, 0-13 km high."""
    rng = np.random.default_rng(seed)
    lat0, lon0, _ = SITE
    dist = np.sqrt(rng.uniform((min_range_m / max_range_m) ** 2, 1.0, n)) * max_range_m * 0.99
    bearing = rng.uniform(0.0, 2 * np.pi, n)
    lat = lat0 + np.degrees(dist * np.cos(bearing) / 6.37e6)
    lon = lon0 + np.degrees(dist * np.sin(bearing) / (6.37e6 * np.cos(np.radians(lat0))))
    h = rng.uniform(0.0, 13000.0, n)
    return lat, lon, h


def random_polar(seed: int, n: int):
    """Random (range, azimuth, height): range 15-300 km, any azimuth, height 0-13 km (elevation < 60 deg)."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(15e3, 300e3, n)
    az = rng.uniform(0.0, 360.0, n)
    h = rng.uniform(0.0, 13000.0, n)
    return r, az, h


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------


def test_wrap_deg_edge_cases():
    a = np.array(
        [
            180.0,
            -180.0,
            540.0,
            -540.0,
            360.0,
            -360.0,
            0.0,
            179.999,
            -179.999,
            359.9,
            -359.9,
            1e-12,
            -1e-12,
            720.25,
            181.0,
        ]
    )
    want = np.array(
        [180.0, 180.0, 180.0, 180.0, 0.0, 0.0, 0.0, 179.999, -179.999, -0.1, 0.1, 1e-12, -1e-12, 0.25, -179.0]
    )
    got = wrap_deg(a)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert np.all(got > -180.0) and np.all(got <= 180.0)
    assert wrap_deg(-180.0)[0] == 180.0
    # a difference across north is small, not ~360
    assert abs(wrap_deg(0.3 - 359.8)[0] - 0.5) < 1e-12


def test_flight_level_to_height():
    np.testing.assert_array_equal(flight_level_to_height_m([0, 100, 350.5]), [0.0, 3048.0, 350.5 * 30.48])


# ---------------------------------------------------------------------------------------------
# ECEF
# ---------------------------------------------------------------------------------------------


def test_geodetic_to_ecef_matches_closed_form():
    rng = np.random.default_rng(11)
    lat = rng.uniform(-89.9, 89.9, 2000)
    lon = rng.uniform(-180.0, 180.0, 2000)
    h = rng.uniform(-100.0, 15000.0, 2000)
    got = geodetic_to_ecef(lat, lon, h)
    assert got.shape == (2000, 3)
    np.testing.assert_allclose(got, closed_form_ecef(lat, lon, h), rtol=0, atol=1e-7)
    # known values: equator / prime meridian, north pole
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [[A, 0.0, 0.0]], atol=1e-8)
    b = A * (1.0 - F)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 100.0), [[0.0, 0.0, b + 100.0]], atol=1e-7)


def test_ecef_round_trip():
    lat, lon, h = random_targets(12, 5000)
    lat2, lon2, h2 = ecef_to_geodetic(closed_form_ecef(lat, lon, h))
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(lon2, lon, rtol=0, atol=1e-11)
    np.testing.assert_allclose(h2, h, rtol=0, atol=1e-8)  # pyproj alone is off by ~1e-6 m here


# ---------------------------------------------------------------------------------------------
# plane
# ---------------------------------------------------------------------------------------------


def test_plane_definition_and_centre(plane):
    assert plane.proj_string == ("+proj=sterea +lat_0=46.6 +lon_0=7.9 +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m")
    np.testing.assert_allclose(plane.to_plane(*CENTER), [[0.0, 0.0]], atol=1e-6)
    # due north of the centre lies on the y axis, at the meridian arc length (k_0 = 1 at the centre)
    xy = plane.to_plane(CENTER[0] + 0.01, CENTER[1])
    phi = np.radians(CENTER[0])
    m = A * (1 - E2) / (1 - E2 * np.sin(phi) ** 2) ** 1.5
    assert abs(xy[0, 0]) < 1e-6
    assert abs(xy[0, 1] - m * np.radians(0.01)) < 1e-3
    # east is +x
    assert plane.to_plane(CENTER[0], CENTER[1] + 0.1)[0, 0] > 0


def test_plane_round_trips(plane):
    lat, lon, _ = random_targets(21, 20000)
    xy = plane.to_plane(lat, lon)
    lat2, lon2 = plane.to_geodetic(xy)
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lon2, lon, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plane.to_plane(lat2, lon2), xy, rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# polar <-> geodetic
# ---------------------------------------------------------------------------------------------


def test_geodetic_to_polar_against_enu_reference(radar):
    lat, lon, h = random_targets(31, 5000)
    r, az, el = radar.geodetic_to_polar(lat, lon, h)
    r0, az0, el0 = enu_reference(SITE, lat, lon, h)
    np.testing.assert_allclose(r, r0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(wrap_deg(az - az0), 0.0, atol=1e-9)
    np.testing.assert_allclose(el, el0, rtol=0, atol=1e-9)
    assert np.all((az >= 0.0) & (az < 360.0))


def test_due_north_and_due_east(radar):
    lat0, lon0, h0 = SITE
    # due north on the meridian: azimuth exactly 0, range = chord length in the meridian plane
    dlat = np.array([0.05, 0.5, 2.0])
    r, az, _ = radar.geodetic_to_polar(lat0 + dlat, lon0, h0)
    assert np.all((az >= 0.0) & (az < 360.0))
    np.testing.assert_allclose(wrap_deg(az), 0.0, atol=1e-9)
    phi1, phi2 = np.radians(lat0), np.radians(lat0 + dlat)
    n1, n2 = A / np.sqrt(1 - E2 * np.sin(phi1) ** 2), A / np.sqrt(1 - E2 * np.sin(phi2) ** 2)
    rho1, z1 = (n1 + h0) * np.cos(phi1), (n1 * (1 - E2) + h0) * np.sin(phi1)
    rho2, z2 = (n2 + h0) * np.cos(phi2), (n2 * (1 - E2) + h0) * np.sin(phi2)
    np.testing.assert_allclose(r, np.hypot(rho2 - rho1, z2 - z1), rtol=0, atol=1e-6)
    # same latitude and height, further east: horizontal chord of the parallel circle of radius rho1,
    # azimuth = atan2(sin dl, sin(lat) (1 - cos dl)) (slightly less than 90), range = 2 rho1 sin(dl / 2)
    dl = np.radians(np.array([0.05, 0.5, 2.0]))
    r, az, el = radar.geodetic_to_polar(lat0, lon0 + np.degrees(dl), h0)
    np.testing.assert_allclose(
        az, np.degrees(np.arctan2(np.sin(dl), np.sin(phi1) * (1 - np.cos(dl)))), rtol=0, atol=1e-9
    )
    assert np.all(az < 90.0)
    np.testing.assert_allclose(r, 2 * rho1 * np.sin(dl / 2), rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        el, np.degrees(np.arcsin(-np.cos(phi1) * rho1 * (1 - np.cos(dl)) / r)), rtol=0, atol=1e-9
    )
    # due south / due west
    assert abs(radar.geodetic_to_polar(lat0 - 1.0, lon0, 5000.0)[1][0] - 180.0) < 1e-9
    assert 270.0 < radar.geodetic_to_polar(lat0, lon0 - 1.0, 5000.0)[1][0] < 271.0


def test_north_crossing_track(radar):
    lat0, lon0, _ = SITE
    # a west -> east track 100 km north of the radar, crossing the site meridian
    lon = lon0 + np.linspace(-0.2, 0.2, 41)
    lat = np.full_like(lon, lat0 + 0.9)
    h = np.full_like(lon, 9000.0)
    r, az, _ = radar.geodetic_to_polar(lat, lon, h)
    r0, az0, _ = enu_reference(SITE, lat, lon, h)
    assert np.all((az >= 0.0) & (az < 360.0))
    np.testing.assert_allclose(wrap_deg(az - az0), 0.0, atol=1e-9)
    assert np.all(az[:20] > 350.0) and wrap_deg(az[20])[0] < 1e-9 and np.all(az[21:] < 10.0)
    # azimuth steps stay small across north once wrapped; the inverse goes back to the same points
    steps = wrap_deg(np.diff(az))
    assert np.all((steps > 0) & (steps < 1.0))
    lat2, lon2 = radar.polar_to_geodetic(r, az, h)
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lon2, lon, rtol=0, atol=1e-9)
    # the plane track is a smooth west -> east line
    xy = radar.to_plane(r, az, h)
    assert np.all(np.diff(xy[:, 0]) > 0)
    assert np.abs(np.diff(xy[:, 0], 2)).max() < 1.0


def test_polar_round_trips(radar):
    r, az, h = random_polar(41, 20000)
    lat, lon = radar.polar_to_geodetic(r, az, h)
    assert radar.last_iterations <= 3
    r2, az2, _ = radar.geodetic_to_polar(lat, lon, h)
    np.testing.assert_allclose(r2, r, rtol=0, atol=1e-6)
    np.testing.assert_allclose(wrap_deg(az2 - az), 0.0, atol=1e-9)
    lat3, lon3, h3 = random_targets(42, 20000)
    r3, az3, _ = radar.geodetic_to_polar(lat3, lon3, h3)
    lat4, lon4 = radar.polar_to_geodetic(r3, az3, h3)
    np.testing.assert_allclose(lat4, lat3, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lon4, lon3, rtol=0, atol=1e-9)


def test_plane_polar_round_trip(radar):
    r, az, h = random_polar(51, 20000)
    xy = radar.to_plane(r, az, h)
    assert xy.shape == (20000, 2)
    r2, az2 = radar.plane_to_polar(xy, h)
    np.testing.assert_allclose(r2, r, rtol=0, atol=1e-6)
    np.testing.assert_allclose(wrap_deg(az2 - az), 0.0, atol=1e-9)
    # and through the independent chain: plane -> geodetic -> closed-form ENU
    lat, lon = radar.plane.to_geodetic(xy)
    r3, az3, _ = enu_reference(SITE, lat, lon, h)
    np.testing.assert_allclose(r3, r, rtol=0, atol=1e-6)


def test_site_on_the_plane(radar):
    lat, lon = radar.plane.to_geodetic(radar.site_xy[None])
    np.testing.assert_allclose([lat[0], lon[0]], [radar.lat_deg, radar.lon_deg], atol=1e-9)


def test_linearising_at_a_predicted_position_matches_the_exact_inverse(radar):
    """project_and_linearise_at: the plots' plane positions as project gives them, and range, azimuth and
    G_R at predicted positions up to 300 m (σ) away as the exact inverse gives them, to the second-order
    size of the offset (|d|²/R)."""
    r, az, h = random_polar(58, 5000)
    xy, _ = radar.project(r, az, h)
    predicted = xy + np.random.default_rng(59).normal(0.0, 300.0, xy.shape)
    xy2, r2, az2, J2 = radar.project_and_linearise_at(r, az, h, predicted)
    r3, az3 = radar.plane_to_polar(predicted, h)  # the exact inverse through pyproj, and G_R there
    J3 = radar.jacobian(r3, az3, h)
    np.testing.assert_array_equal(xy2, xy)
    assert np.max(np.abs(r2 - r3)) < 0.2
    assert np.max(np.abs(wrap_deg(az2 - az3))) < 3e-4
    assert np.max(np.abs(J2 - J3).max(axis=(1, 2)) / np.abs(J3).max(axis=(1, 2))) < 1e-5


@pytest.mark.parametrize("r0, az0", [(1.0e5, 40.0), (2.5e5, 200.0)])
def test_unbiased_conversion_removes_the_mean_offset_of_azimuth_noise(radar, r0, az0):
    """Monte Carlo against the noise-free projection: plots with azimuth noise sit radially short by
    g (1 − e^{−σ²/2}) on average (15 m at 100 km for σ = 1°); the unbiased conversion leaves < 2 % of it."""
    h, sigma, n = 9000.0, 1.0, 200_000
    truth = radar.to_plane(np.array([r0]), np.array([az0]), np.array([h]))[0]
    az = az0 + np.random.default_rng(5).normal(0.0, sigma, n)
    xy = radar.to_plane(np.full(n, r0), az, np.full(n, h))
    radial = (truth - radar.site_xy) / np.linalg.norm(truth - radar.site_xy)
    expected = np.linalg.norm(truth - radar.site_xy) * np.expm1(-0.5 * np.radians(sigma) ** 2)
    raw = (xy.mean(axis=0) - truth) @ radial
    fixed = (unbiased_conversion(xy, radar.site_xy, sigma).mean(axis=0) - truth) @ radial
    assert raw == pytest.approx(expected, rel=0.02)  # the offset is there, and of the closed-form size
    assert abs(fixed) < 0.02 * abs(expected)
    # σ = 0 changes nothing; per-row sigmas and sites broadcast
    np.testing.assert_array_equal(unbiased_conversion(xy[:5], radar.site_xy, 0.0), xy[:5])
    per_row = unbiased_conversion(xy[:5], np.tile(radar.site_xy, (5, 1)), np.full(5, sigma))
    np.testing.assert_allclose(per_row, unbiased_conversion(xy[:5], radar.site_xy, sigma), rtol=1e-15)


def test_vertical_and_short_ranges(radar):
    lat0, lon0, h0 = SITE
    # straight up: range = h - h_site
    lat, lon = radar.polar_to_geodetic(5000.0, 10.0, h0 + 5000.0)
    assert abs(lat[0] - lat0) < 1e-6 and abs(lon[0] - lon0) < 1e-6
    # steep but not vertical: still an exact inverse
    r, az, h = np.array([5001.0, 6000.0, 14000.0]), np.array([10.0, 200.0, 359.5]), np.array([5420.0, 5000.0, 13000.0])
    lat, lon = radar.polar_to_geodetic(r, az, h)
    r2, az2, el2 = radar.geodetic_to_polar(lat, lon, h)
    np.testing.assert_allclose(r2, r, rtol=0, atol=1e-6)
    np.testing.assert_allclose(wrap_deg(az2 - az), 0.0, atol=1e-6)
    assert el2[0] > 85.0


def test_impossible_geometry_raises(radar):
    with pytest.raises(ValueError, match=r"2 of 4 rows"):
        radar.polar_to_geodetic([100.0, 5e4, 3e3, 1e5], [1.0, 2.0, 3.0, 4.0], [5000.0, 5000.0, 9000.0, 9000.0])
    with pytest.raises(ValueError, match=r"1 of 1 rows"):
        radar.to_plane(0.0, 10.0, 420.0)
    with pytest.raises(ValueError, match="shape"):
        radar.to_plane(np.ones((2, 2)), 1.0, 1.0)
    with pytest.raises(ValueError, match="broadcast"):
        radar.to_plane(np.ones(3), np.ones(2), 1.0)


def test_missing_values_propagate(radar):
    xy = radar.to_plane([1e5, np.nan, 1e5], [10.0, 10.0, 10.0], [5000.0, 5000.0, np.nan])
    assert np.all(np.isfinite(xy[0])) and np.all(np.isnan(xy[1:]))
    assert np.all(np.isnan(radar.jacobian([np.nan], [10.0], [1000.0])))


def test_broadcasting_and_pickle(radar):
    r = np.array([5e4, 1e5, 2e5])
    np.testing.assert_array_equal(radar.to_plane(r, 45.0, 3000.0), radar.to_plane(r, [45.0] * 3, [3000.0] * 3))
    clone = pickle.loads(pickle.dumps(radar))
    np.testing.assert_array_equal(clone.to_plane(r, 45.0, 3000.0), radar.to_plane(r, 45.0, 3000.0))
    assert clone.plane.proj_string == radar.plane.proj_string


# ---------------------------------------------------------------------------------------------
# Jacobians
# ---------------------------------------------------------------------------------------------


def _fd_polar(radar, r, az, h):
    """Central differences of to_plane in range (1 m) and azimuth (about 1 m of arc), (n, 2, 2)."""
    dr = 1.0
    da = np.degrees(1.0 / r)
    fr = (radar.to_plane(r + dr, az, h) - radar.to_plane(r - dr, az, h)) / (2 * dr)
    fa = (radar.to_plane(r, az + da, h) - radar.to_plane(r, az - da, h)) / (2 * da)[:, None]
    return np.stack([fr, fa], axis=2)


def _rel_err(got, ref):
    """Per row and column: |got - ref| / |ref| (2-norms over the x, y components)."""
    return np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)


def test_jacobian_matches_finite_differences(radar):
    r, az, h = random_polar(61, 5000)
    J = radar.jacobian(r, az, h)
    assert J.shape == (5000, 2, 2)
    assert _rel_err(J, _fd_polar(radar, r, az, h)).max() < 1e-6
    xy, J2 = radar.project(r, az, h)
    np.testing.assert_array_equal(J2, J)
    np.testing.assert_array_equal(xy, radar.to_plane(r, az, h))


def test_jacobian_flat_earth_limit():
    """Radar at the projection centre, target at the site height and short range: the chain is
    nearly a flat polar map, J ~ [[sin t, R cos t pi/180], [cos t, -R sin t pi/180]] (earth curvature,
    plane scale and meridian convergence contribute < ~1e-3 at 10 km)."""
    plane = StereographicPlane(*CENTER)
    radar = RadarGeometry(CENTER[0], CENTER[1], 500.0, plane)
    th = np.linspace(0.0, 350.0, 36)
    r = np.full_like(th, 1e4)
    J = radar.jacobian(r, th, 500.0)
    t = np.radians(th)
    flat = np.stack(
        [np.stack([np.sin(t), r * np.cos(t) * D2R], axis=1), np.stack([np.cos(t), -r * np.sin(t) * D2R], axis=1)],
        axis=1,
    )
    assert _rel_err(J, flat).max() < 2e-3
    assert _rel_err(J, _fd_polar(radar, r, th, np.full_like(th, 500.0))).max() < 1e-6


def test_jacobian_north_crossing(radar):
    r = np.full(7, 1.5e5)
    az = np.array([359.7, 359.9, 359.999, 0.0, 0.001, 0.1, 0.3])
    h = np.full(7, 10000.0)
    J = radar.jacobian(r, az, h)
    assert _rel_err(J, _fd_polar(radar, r, az, h)).max() < 1e-6


def _project_with_biases(radar, r_id, th_id, h, b):
    """Full chain with the contract's error model; b = [dR, dR_j, K, dth, dth1, dth2] (m, m, -, deg, deg, deg)."""
    dR, dRj, K, dth, dth1, dth2 = b
    r = (1.0 + K) * r_id + dR + dRj
    th = th_id + dth + dth1 * np.sin(np.radians(th_id)) + dth2 * np.cos(np.radians(th_id))
    return radar.to_plane(r, th, h)


def test_radar_bias_jacobian_matches_finite_differences(radar):
    r, az, h = random_polar(71, 2000)
    J = radar.jacobian(r, az, h)
    H = radar_bias_jacobian(J, r, az)
    assert H.shape == (2000, 2, 6)
    np.testing.assert_array_equal(H[:, :, 0], H[:, :, 1])
    ang = np.degrees(1.0 / r)  # ~1 m of arc
    steps = [np.ones_like(r), np.ones_like(r), 1.0 / r, ang, ang, ang]
    for k, step in enumerate(steps):
        bp = [np.zeros_like(r) for _ in range(6)]
        bm = [np.zeros_like(r) for _ in range(6)]
        bp[k] = step
        bm[k] = -step
        fd = (_project_with_biases(radar, r, az, h, bp) - _project_with_biases(radar, r, az, h, bm)) / (2 * step)[
            :, None
        ]
        # relative to the scale of the column before the sin/cos factor (the eccentricity columns vanish
        # where sin or cos theta does)
        scale = np.linalg.norm(J[:, :, 0 if k < 3 else 1], axis=1) * (r if k == 2 else 1.0)
        err = np.linalg.norm(H[:, :, k] - fd, axis=1) / scale
        assert err.max() < 1e-6, (k, err.max())


def test_measurement_covariance_monte_carlo(radar):
    r0, az0, h0 = 1.2e5, 37.0, 8000.0
    J = radar.jacobian(r0, az0, h0)
    sr, sa = 60.0, 0.07
    C = measurement_covariance(J, sr, sa)
    assert C.shape == (1, 2, 2)
    rng = np.random.default_rng(81)
    m = 40000
    xy = radar.to_plane(r0 + sr * rng.standard_normal(m), az0 + sa * rng.standard_normal(m), h0)
    S = np.cov(xy.T)
    # sampling error of a covariance ~ sqrt(2 / m) ~ 0.7 %; curvature effects are far smaller here
    np.testing.assert_allclose(S, C[0], rtol=0.03, atol=0.03 * np.sqrt(C[0, 0, 0] * C[0, 1, 1]))
    # per-row sigmas, scalar and (n,) forms agree
    r, az, h = random_polar(82, 10)
    Jn = radar.jacobian(r, az, h)
    C1 = measurement_covariance(Jn, np.full(10, sr), np.full(10, sa))
    np.testing.assert_allclose(measurement_covariance(Jn, sr, sa), C1, rtol=1e-12)
    np.testing.assert_allclose(C1, np.transpose(C1, (0, 2, 1)), rtol=1e-12)
    want = np.einsum("nij,j,nkj->nik", Jn, np.array([sr**2, sa**2]), Jn)
    np.testing.assert_allclose(C1, want, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(C1) > 0)


def test_track_bias_jacobian_columns_and_signs(radar):
    assert RADAR_TERMS == (
        "range_bias_m",
        "range_gain",
        "azimuth_bias_deg",
        "eccentricity_sin_deg",
        "eccentricity_cos_deg",
        "time_bias_s",
    )
    r, az, h = random_polar(91, 500)
    J = radar.jacobian(r, az, h)
    v = np.random.default_rng(92).uniform(-250.0, 250.0, (500, 2))
    Hb = track_bias_jacobian(J, r, az, v)
    HR = radar_bias_jacobian(J, r, az)
    assert Hb.shape == (500, 2, 6)
    np.testing.assert_array_equal(Hb[:, :, :5], HR[:, :, [0, 2, 3, 4, 5]])
    np.testing.assert_array_equal(Hb[:, :, 5], -v)
    # sign check: a range larger by dR projects to x_id + H_b[:, :, 0] dR (to first order; the second-order
    # remainder is below 1 % of dR for these geometries, a wrong sign would be off by 2 dR)
    dR = 50.0
    x_id = radar.to_plane(r, az, h)
    x_m = radar.to_plane(r + dR, az, h)
    assert np.linalg.norm(x_m - (x_id + Hb[:, :, 0] * dR), axis=1).max() < 0.01 * dR
    assert np.all(np.einsum("ni,ni->n", x_m - x_id, Hb[:, :, 0]) > 0)
    # the same for an azimuth larger by 0.05 deg (arc of 13-260 m)
    dth = 0.05
    x_m = radar.to_plane(r, az + dth, h)
    arc = r * np.radians(dth)
    assert np.all(np.linalg.norm(x_m - (x_id + Hb[:, :, 2] * dth), axis=1) < 0.01 * arc)
    # time: stamp late by dt on a constant-velocity track -> plotted position = x_id(stamp) - v dt
    dt = 0.8
    t = 100.0
    x0 = np.array([1e4, -2e4])
    plotted = x0 + v * t  # true position at the true time t
    x_id_at_stamp = x0 + v * (t + dt)  # where the aircraft was at the reported stamp t + dt
    np.testing.assert_allclose(plotted, x_id_at_stamp + Hb[:, :, 5] * dt, rtol=0, atol=1e-9)
