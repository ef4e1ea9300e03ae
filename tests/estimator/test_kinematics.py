"""The kinematic model on the real Earth (estimator.kinematics) and the residual serial-correlation test
(estimator.goodness_of_fit), against independent references: pyproj's Geod directly, closed forms, and
seeded white noise."""

from __future__ import annotations

import numpy as np
import pyproj
import pytest
import scipy.stats

from estimator.geodesy import StereographicPlane
from estimator.goodness_of_fit import curvature_chi2, serial_correlation_z
from estimator.kinematics import geodesic_offsets

CENTRE = (46.6, 7.9)
GEOD = pyproj.Geod(ellps="WGS84")


def _leg(plane, start_xy, course_deg, length_m, n):
    """Plane positions of n points equally spaced in ground distance along the WGS-84 geodesic that leaves
    ``start_xy`` on ``course_deg`` for ``length_m`` (constant ground speed: equal times)."""
    lat, lon = plane.to_geodetic(np.array([start_xy]))
    s = np.linspace(0.0, length_m, n)
    lon_k, lat_k, _ = GEOD.fwd(np.full(n, lon[0]), np.full(n, lat[0]), np.full(n, course_deg), s)
    return plane.to_plane(np.asarray(lat_k), np.asarray(lon_k))


@pytest.mark.parametrize(
    "start, course",
    [((-100_000.0, 150_000.0), 90.0), ((120_000.0, -80_000.0), 20.0), ((-150_000.0, -150_000.0), 135.0)],
)
def test_line_plus_offset_is_the_geodesic_flown_at_constant_ground_speed(start, course):
    plane = StereographicPlane(*CENTRE)
    length, n, duration = 200_000.0, 201, 800.0
    truth = _leg(plane, start, course, length, n)  # independent reference: Geod.fwd at every point
    t = np.linspace(0.0, duration, n)
    a, b = truth[0], truth[-1]
    velocity = (b - a) / duration  # the CV line of the plane through the ends
    t_ref = 0.5 * duration
    position = a + velocity * t_ref
    seg = np.zeros(n, dtype=np.int64)
    delta = geodesic_offsets(
        plane, position[None], velocity[None], np.array([t_ref]), np.array([0.0]), np.array([duration]), seg, t
    )
    model = position + velocity * (t - t_ref)[:, None] + delta
    assert np.max(np.linalg.norm(model - truth, axis=1)) < 1e-3  # 1 mm over a 200 km leg
    line_error = np.max(np.linalg.norm(position + velocity * (t - t_ref)[:, None] - truth, axis=1))
    assert line_error > 1.0  # the plane line alone misses by metres


def test_bow_of_a_geodesic_on_the_stereographic_plane_matches_the_closed_form():
    """A geodesic whose chord passes at distance d from the tangent point bends with curvature ≈ d/(2R²):
    a leg of length L bows by d·L²/(16 R²) (R = sqrt(M N), the Gaussian radius at the centre)."""
    plane = StereographicPlane(*CENTRE)
    d, length = 150_000.0, 200_000.0
    n = 101
    truth = _leg(plane, (-length / 2, d), 90.0, length, n)
    a, b = truth[0], truth[-1]
    chord = a + np.linspace(0, 1, n)[:, None] * (b - a)
    normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    bow = np.max(np.abs((truth - chord) @ normal))
    e2 = 6.69437999014e-3
    phi = np.radians(CENTRE[0])
    w = 1 - e2 * np.sin(phi) ** 2
    R2 = 6378137.0**2 * (1 - e2) / w**2
    expected = np.mean(np.abs(chord @ normal)) * length**2 / (16 * R2)
    assert bow == pytest.approx(expected, rel=0.02)
    assert 8.0 < bow < 10.5


def test_serial_correlation_score_is_standard_normal_on_white_residuals():
    rng = np.random.default_rng(5)
    n_seg, per = 4000, 60
    seg = np.repeat(np.arange(n_seg), per)
    sig = rng.uniform(20, 120, size=(seg.size, 2))
    r = rng.standard_normal((seg.size, 2)) * sig
    W = np.zeros((seg.size, 2, 2))
    W[:, 0, 0], W[:, 1, 1] = sig[:, 0] ** -2, sig[:, 1] ** -2
    z = serial_correlation_z(seg, r, W, n_seg)
    assert abs(np.mean(z)) < 0.06 and abs(np.std(z) - 1.0) < 0.05
    # one-sided false alarms at 1e-2 close to 1e-2 (binomial sd ≈ 0.0016 for 4000 segments)
    assert abs(np.mean(z > scipy.stats.norm.isf(1e-2)) - 1e-2) < 0.006


def _cv_residuals(t, z, sigma):
    """Residuals of the least-squares constant-velocity line through z (n,2) at times t (n,)."""
    A = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(A, z, rcond=None)
    return z - A @ coef, t - t.mean()


def test_curvature_test_is_chi_square_on_lines_and_sees_a_bow_and_an_acceleration():
    rng = np.random.default_rng(6)
    n, sigma = 300, 20.0
    t = np.sort(rng.uniform(0, 800, n))
    W = np.broadcast_to(np.eye(2) / sigma**2, (n, 2, 2)).copy()
    # calibration: T ~ chi2_2 on 3000 straight segments
    T = []
    for _ in range(3000):
        r, tau = _cv_residuals(t, rng.standard_normal((n, 2)) * sigma, sigma)
        T.append(curvature_chi2(np.zeros(n, dtype=np.int64), tau, r, W, 1)[0])
    T = np.asarray(T)
    assert abs(T.mean() - 2.0) < 0.12
    assert abs(np.mean(T > scipy.stats.chi2.isf(1e-2, 2)) - 1e-2) < 0.006
    # a 15 m bow (0.75 sigma) and a 4e-4 m/s^2 acceleration (16 m off the best line over 800 s): chi2/dof barely moves, the test rejects
    f = (t - t[0]) / (t[-1] - t[0])
    for extra in (
        np.column_stack([np.zeros(n), 60.0 * f * (1 - f)]),
        np.column_stack([0.5 * 4e-4 * (t - t[0]) ** 2, np.zeros(n)]),
    ):
        r, tau = _cv_residuals(t, rng.standard_normal((n, 2)) * sigma + extra, sigma)
        assert float(np.sum(r**2)) / sigma**2 / (2 * n - 4) < 1.3
        assert curvature_chi2(np.zeros(n, dtype=np.int64), tau, r, W, 1)[0] > scipy.stats.chi2.isf(1e-3, 2)
