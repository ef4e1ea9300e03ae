"""The height model (estimator.heights) against the ICAO standard atmosphere, closed forms, an independent
numerical integration of the hydrostatic equation, and the simulator's own atmosphere."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from estimator import heights as hm

# ICAO Doc 7488 / US Standard Atmosphere 1976: geometric altitude (m) -> pressure (hPa)
ICAO_TABLE = [
    (0.0, 1013.25),
    (1000.0, 898.76),
    (2000.0, 795.01),
    (3000.0, 701.21),
    (5000.0, 540.48),
    (8000.0, 356.51),
    (10000.0, 265.00),
    (11000.0, 227.00),
    (15000.0, 121.11),
    (20000.0, 55.29),
]


def test_isa_pressure_matches_icao_table():
    z = np.array([a for a, _ in ICAO_TABLE])
    hp = hm.R0_GEOPOTENTIAL_M * z / (hm.R0_GEOPOTENTIAL_M + z)  # geopotential altitude of the table's z
    np.testing.assert_allclose(hm.geometric_from_geopotential_m(hp), z, atol=1e-6)
    ref = np.array([p for _, p in ICAO_TABLE])
    np.testing.assert_allclose(hm.isa_pressure_hpa(hp), ref, atol=0.02)
    # and the tropopause values in geopotential metres: 226.32 hPa at 11 000 m, 54.75 hPa at 20 000 m
    np.testing.assert_allclose(hm.isa_pressure_hpa([11_000.0, 20_000.0]), [226.32, 54.75], atol=0.01)


def test_standard_day_is_identity_in_geopotential():
    hp = np.linspace(-300.0, 19_000.0, 60)
    np.testing.assert_allclose(hm.geopotential_height_m(hp), hp, atol=1e-6)
    # geometric: z = r0 H / (r0 - H), 19.1 m at 11 km geopotential (ICAO table: 11 019.1 m)
    assert float(hm.geometric_from_geopotential_m(11_000.0)) == pytest.approx(11_019.1, abs=0.05)


def test_temperature_deviation_scales_troposphere_closed_form():
    # with Q = p0 the troposphere line is H = H_p (T0 + dT) / T0 (altimeter temperature error)
    hp = np.linspace(0.0, 9_500.0, 30)  # below the day's tropopause for every dT here
    for dt in (-15.0, 10.0, 20.0):
        np.testing.assert_allclose(
            hm.geopotential_height_m(hp, hm.P0_HPA, dt), hp * (hm.T0_K + dt) / hm.T0_K, rtol=0, atol=1e-6
        )


def test_isothermal_layer_closed_form():
    # above the tropopause of the day: H2 - H1 = R (T11 + dT) / g0 ln(p1 / p2)
    for q, dt in ((1000.0, 5.0), (1030.0, -10.0)):
        hp = np.array([12_000.0, 16_000.0])
        H = hm.geopotential_height_m(hp, q, dt)
        p = hm.isa_pressure_hpa(hp)
        assert H[0] > hm.H11_M
        assert H[1] - H[0] == pytest.approx(hm.R_AIR * (hm.T11_K + dt) / hm.G0 * np.log(p[0] / p[1]), abs=1e-6)


def _integrated_height(p_target: float, q: float, dt: float) -> float:
    """Independent reference: integrate dH/dp = -R T(H) / (g0 p) from (p = Q, H = 0) to p_target."""

    def rhs(p, H):
        T = hm.T0_K + dt - hm.LAPSE_K_PER_M * min(H[0], hm.H11_M)
        return [-hm.R_AIR * T / (hm.G0 * p)]

    sol = solve_ivp(rhs, (q, p_target), [0.0], rtol=1e-10, atol=1e-6, max_step=5.0)
    return float(sol.y[0, -1])


@pytest.mark.parametrize("q,dt", [(985.0, -15.0), (1013.25, 0.0), (1040.0, 20.0), (1005.0, 7.5)])
def test_hypsometric_inversion_matches_numerical_integration(q, dt):
    for hp in (500.0, 4000.0, 9000.0, 11_500.0, 13_000.0):
        ref = _integrated_height(float(hm.isa_pressure_hpa(hp)), q, dt)
        assert float(hm.geopotential_height_m(hp, q, dt)) == pytest.approx(ref, abs=0.05), (hp, q, dt)


def test_sizes_quoted_in_the_issue():
    # +10 K: FL350 about 400 m higher (geopotential); QNH 1030: low levels ~140 m higher
    fl350 = 350 * hm.METRES_PER_FL
    d_t = float(hm.geopotential_height_m(fl350, hm.P0_HPA, 10.0) - hm.geopotential_height_m(fl350))
    assert 350.0 < d_t < 420.0
    d_q = float(hm.geopotential_height_m(0.0, 1030.0, 0.0))
    assert 135.0 < d_q < 145.0


def test_gradient_matches_finite_differences():
    hp = np.array([300.0, 5000.0, 10_900.0, 11_200.0, 12_500.0])
    for q, dt in ((1000.0, 12.0), (1035.0, -8.0)):
        _, g = hm.ellipsoidal_height_and_gradient(hp, q, dt, 40.0)
        e = (1e-3, 1e-3)
        fd_t = (hm.ellipsoidal_height_m(hp, q, dt + e[0], 40.0) - hm.ellipsoidal_height_m(hp, q, dt - e[0], 40.0)) / (
            2 * e[0]
        )
        fd_q = (hm.ellipsoidal_height_m(hp, q + e[1], dt, 40.0) - hm.ellipsoidal_height_m(hp, q - e[1], dt, 40.0)) / (
            2 * e[1]
        )
        np.testing.assert_allclose(g[:, 0], fd_t, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(g[:, 1], fd_q, rtol=1e-6, atol=1e-6)


def test_height_model_convention_and_physical():
    hp = np.array([1000.0, 9000.0])
    h, g = hm.CONVENTION.heights(hp)
    np.testing.assert_array_equal(h, hp)
    assert not g.any()
    m = hm.HeightModel(
        physical=True, estimated=True, qnh_hpa=1020.0, temperature_deviation_k=5.0, geoid_undulation_m=50.0
    )
    h1, _ = m.heights(hp, (1.0, -2.0))
    np.testing.assert_allclose(h1, hm.ellipsoidal_height_m(hp, 1018.0, 6.0, 50.0), atol=1e-9)
    assert m.n_parameters == 2 and hm.CONVENTION.n_parameters == 0


def test_agrees_with_simulator_atmosphere_on_a_grid():
    from simulator import atmosphere as sim

    hp = np.linspace(0.0, 13_500.0, 28)
    worst = 0.0
    for q in (985.0, 1000.0, 1013.25, 1025.0, 1040.0):
        for dt in (-15.0, -5.0, 0.0, 8.0, 20.0):
            for n in (20.0, 55.0):
                day = sim.Atmosphere(qnh_hpa=q, temperature_deviation_k=dt, geoid_undulation_m=n)
                ours = hm.ellipsoidal_height_m(hp, q, dt, n)
                worst = max(worst, float(np.max(np.abs(ours - day.height_m(hp)))))
    assert worst < 0.5


# ------------------------------------------------------------------ d(x, y)/dh of the radar projection


def test_projection_height_jacobian_matches_finite_differences():
    from estimator.geodesy import RadarGeometry, StereographicPlane

    plane = StereographicPlane(40.4, -3.7)
    radar = RadarGeometry(41.0, -3.2, 900.0, plane)
    rng = np.random.default_rng(7)
    n = 400
    r, az, h = rng.uniform(20e3, 300e3, n), rng.uniform(0.0, 360.0, n), rng.uniform(1000.0, 12_500.0, n)
    xy, J, Jh = radar.project_with_height(r, az, h)
    xy0, J0 = radar.project(r, az, h)
    np.testing.assert_array_equal(xy, xy0)
    np.testing.assert_array_equal(J, J0)
    dh = 1.0
    fd = (radar.to_plane(r, az, h + dh) - radar.to_plane(r, az, h - dh)) / (2 * dh)
    err = np.linalg.norm(Jh - fd, axis=1) / np.linalg.norm(fd, axis=1)
    assert err.max() < 1e-4
    # size: about (h - h_site + rho^2 / 2R) / rho per metre of height (spherical earth, small elevation)
    rho = np.hypot(*(xy - plane.to_plane(41.0, -3.2)[0]).T)
    mag = np.linalg.norm(Jh, axis=1)
    np.testing.assert_allclose(mag, (h - 900.0 + rho**2 / (2 * 6.371e6)) / rho, rtol=0.05, atol=0.002)
