"""Coordinate chain of the simulator (its own; it does not use ``estimator.geodesy``).

- System plane: ``+proj=sterea +lat_0={lat} +lon_0={lon} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m``
  (x east, y north). A point (x, y) at height h above the WGS-84 ellipsoid goes to ECEF through the
  PROJ pipeline ``inv sterea`` → ``cart`` (h passes through the inverse projection unchanged).
- Radar site (lat φ, lon λ, alt h) → ECEF through ``cart``; local ENU unit vectors at the site
  (geodetic normal)::

      e = (−sin λ, cos λ, 0),  n = (−sin φ cos λ, −sin φ sin λ, cos φ),  u = (cos φ cos λ, cos φ sin λ, sin φ)

  For d = P_target − P_site: slant range ``R = |d|``, azimuth ``θ = atan2(d·e, d·n)`` (clockwise from
  geographic north, [0, 360)), elevation ``atan2(d·u, hypot(d·e, d·n))``.
- Geodesics: pyproj ``Geod(ellps="WGS84")`` (GeographicLib: direct and inverse problems to ~15 nm).
  Directions: a course or azimuth is clockwise from geographic north; a *grid* course is clockwise from the
  plane's +y axis. :func:`grid_to_true_course` and :func:`plane_velocity` convert between the two by
  projecting points ε = 1 m either side along the direction (central difference: exact to ~1e-12 for the
  smooth sterea map).
- Radar horizon (4/3 earth): with effective radius ``a_e = 4/3 · 6 371 008.8 m``, radar height h_r and
  target height h_t, the target is in line of sight iff its ground distance s (WGS-84 geodesic between
  the site and the sub-aircraft point) satisfies
  ``s ≤ a_e [acos(a_e / (a_e + h_r)) + acos(a_e / (a_e + h_t))]``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import Geod, Transformer

EARTH_RADIUS_M = 6_371_008.8
"""Mean earth radius (IUGG) used by the 4/3-earth horizon."""

EFFECTIVE_EARTH_FACTOR = 4.0 / 3.0

_GEOD = Geod(ellps="WGS84")


def sterea_definition(lat_deg: float, lon_deg: float) -> str:
    return f"+proj=sterea +lat_0={lat_deg!r} +lon_0={lon_deg!r} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"


@lru_cache(maxsize=16)
def _plane_to_ecef(lat_deg: float, lon_deg: float) -> Transformer:
    return Transformer.from_pipeline(
        f"+proj=pipeline +step +inv {sterea_definition(lat_deg, lon_deg)} +step +proj=cart +ellps=WGS84"
    )


@lru_cache(maxsize=16)
def _plane_to_geodetic(lat_deg: float, lon_deg: float) -> Transformer:
    return Transformer.from_pipeline(
        f"+proj=pipeline +step +inv {sterea_definition(lat_deg, lon_deg)} +step +proj=unitconvert +xy_in=rad +xy_out=deg"
    )


@lru_cache(maxsize=16)
def _geodetic_to_plane(lat_deg: float, lon_deg: float) -> Transformer:
    return Transformer.from_pipeline(
        f"+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step {sterea_definition(lat_deg, lon_deg)}"
    )


@lru_cache(maxsize=1)
def _geodetic_to_ecef() -> Transformer:
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84"
    )


def plane_to_ecef(center: tuple[float, float], x: np.ndarray, y: np.ndarray, h: np.ndarray) -> np.ndarray:
    """ECEF (n, 3) of plane points (x, y) at ellipsoidal heights h; inputs shape (n,)."""
    X, Y, Z = _plane_to_ecef(float(center[0]), float(center[1])).transform(
        np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), np.asarray(h, dtype=np.float64)
    )
    return np.stack([np.asarray(X), np.asarray(Y), np.asarray(Z)], axis=-1)


def plane_to_geodetic(center: tuple[float, float], x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg) of plane points; shapes (n,)."""
    lon, lat = _plane_to_geodetic(float(center[0]), float(center[1])).transform(
        np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    )
    return np.asarray(lat), np.asarray(lon)


def geodetic_to_plane(
    center: tuple[float, float], lat_deg: np.ndarray, lon_deg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """System-plane (x, y) of geodetic points; shapes (n,)."""
    x, y = _geodetic_to_plane(float(center[0]), float(center[1])).transform(
        np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64)
    )
    return np.asarray(x), np.asarray(y)


def geodetic_to_ecef_many(lat_deg: np.ndarray, lon_deg: np.ndarray, h_m: np.ndarray) -> np.ndarray:
    """ECEF (n, 3) of geodetic points at ellipsoidal heights h; inputs shape (n,)."""
    X, Y, Z = _geodetic_to_ecef().transform(
        np.asarray(lon_deg, dtype=np.float64), np.asarray(lat_deg, dtype=np.float64), np.asarray(h_m, dtype=np.float64)
    )
    return np.stack([np.asarray(X), np.asarray(Y), np.asarray(Z)], axis=-1)


PLANE_STEP_M = 1.0
"""Half-step ε of the central differences that map directions between the ellipsoid and the plane."""


def grid_to_true_course(
    center: tuple[float, float], x: np.ndarray, y: np.ndarray, grid_course_deg: np.ndarray
) -> np.ndarray:
    """Geographic course (deg, [0, 360)) at plane points (x, y) of the plane direction ``grid_course_deg``
    (clockwise from +y): the tangent at the image of p = (x, y) of the image of the plane line p + s u,
    u = (sin c, cos c), as the mean of the WGS-84 azimuths at p towards the image of p + ε u and away from
    that of p − ε u; shapes (n,)."""
    c = np.radians(np.asarray(grid_course_deg, dtype=np.float64))
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ux, uy = PLANE_STEP_M * np.sin(c), PLANE_STEP_M * np.cos(c)
    lat_a, lon_a = plane_to_geodetic(center, x - ux, y - uy)
    lat_b, lon_b = plane_to_geodetic(center, x + ux, y + uy)
    lat_p, lon_p = plane_to_geodetic(center, x, y)
    # tangent at p of the image curve: mean of the azimuths at p towards b and away from a (O(ε²) exact)
    az_pb, _, _ = _GEOD.inv(lon_p, lat_p, lon_b, lat_b)
    az_pa, _, _ = _GEOD.inv(lon_p, lat_p, lon_a, lat_a)
    az_pb, away = np.asarray(az_pb), np.asarray(az_pa) + 180.0
    return wrap360(az_pb + 0.5 * wrap180(away - az_pb))


def plane_velocity(
    center: tuple[float, float], lat_deg: np.ndarray, lon_deg: np.ndarray, course_deg: np.ndarray, speed_mps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plane velocity (vx, vy) of motion at ground speed ``speed_mps`` on geographic course ``course_deg`` through
    geodetic points: speed · (P(+ε) − P(−ε)) / 2ε, P(±ε) = plane image of the point ε metres along the
    geodesic of that course (forward and back); shapes (n,)."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    az = np.asarray(course_deg, dtype=np.float64)
    eps = np.full(lat.shape, PLANE_STEP_M)
    lon_f, lat_f, _ = _GEOD.fwd(lon, lat, az, eps)
    lon_b, lat_b, _ = _GEOD.fwd(lon, lat, az, -eps)
    xf, yf = geodetic_to_plane(center, lat_f, lon_f)
    xb, yb = geodetic_to_plane(center, lat_b, lon_b)
    v = np.asarray(speed_mps, dtype=np.float64) / (2.0 * PLANE_STEP_M)
    return v * (xf - xb), v * (yf - yb)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    """ECEF (3,) of one geodetic point."""
    X, Y, Z = _geodetic_to_ecef().transform(float(lon_deg), float(lat_deg), float(h_m))
    return np.array([X, Y, Z], dtype=np.float64)


def enu_basis(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Rows e, n, u (3, 3) of the local east-north-up frame at a geodetic point."""
    p, l = np.radians(lat_deg), np.radians(lon_deg)
    sp, cp, sl, cl = np.sin(p), np.cos(p), np.sin(l), np.cos(l)
    return np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])


def polar(
    site_ecef: np.ndarray, basis: np.ndarray, target_ecef: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(slant range m, azimuth deg in [0, 360), elevation deg) of targets (n, 3) seen from a site."""
    d = target_ecef - site_ecef
    enu = d @ basis.T
    e, n, u = enu[:, 0], enu[:, 1], enu[:, 2]
    rng = np.sqrt(e * e + n * n + u * u)
    az = wrap360(np.degrees(np.arctan2(e, n)))
    el = np.degrees(np.arctan2(u, np.hypot(e, n)))
    return rng, az, el


def wrap360(a: np.ndarray) -> np.ndarray:
    """Angles in degrees to [0, 360) (never 360.0 itself)."""
    a = np.mod(a, 360.0)
    return np.where(a >= 360.0, 0.0, a)


def wrap180(a: np.ndarray) -> np.ndarray:
    """Angles in degrees to [−180, 180)."""
    return np.mod(np.asarray(a) + 180.0, 360.0) - 180.0


def ground_distance(lat0: float, lon0: float, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """WGS-84 geodesic distance (m) from one point to many; shape (n,)."""
    lat = np.asarray(lat, dtype=np.float64)
    _, _, dist = _GEOD.inv(np.full(lat.shape, lon0), np.full(lat.shape, lat0), np.asarray(lon), lat)
    return np.asarray(dist)


def horizon_distance(h_radar_m: float, h_target_m: np.ndarray) -> np.ndarray:
    """4/3-earth radar horizon: largest ground distance (m) at which the target is in line of sight."""
    ae = EFFECTIVE_EARTH_FACTOR * EARTH_RADIUS_M
    hr = max(float(h_radar_m), 0.0)
    ht = np.maximum(np.asarray(h_target_m, dtype=np.float64), 0.0)
    return ae * (np.arccos(ae / (ae + hr)) + np.arccos(ae / (ae + ht)))
