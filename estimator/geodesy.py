"""Projection chain of the radar bias estimator (paper section 2.1, eq. 2).

Radar local spherical coordinates (slant range ``R``, azimuth ``theta``, target ellipsoidal height ``h``)
-> ECEF -> WGS-84 geodetic -> system stereographic plane, its inverse, and the Jacobians used by the
track filters:

* ``f_Radar`` of eq. (2) is :meth:`RadarGeometry.to_plane`;
* ``G_R`` of eq. (2) is :meth:`RadarGeometry.jacobian` (``d(x, y) / d(R, theta)`` at fixed height);
* ``H_R`` of eq. (2) is :func:`radar_bias_jacobian`, ``H_b`` of eq. (18) is :func:`track_bias_jacobian`
  (time column from eq. 3).

Conventions (``shared/contract/recording.md`` and the team brief):

* WGS-84 ellipsoid; every height (site ``alt_m``, target ``h_m``) is a height above the ellipsoid;
  flight level -> height is ``FL * 30.48`` (ISA).
* azimuth in degrees clockwise from geographic north at the radar, in ``[0, 360)``; elevation in degrees
  above the plane tangent to the ellipsoid at the site (local ENU frame, ellipsoid normal as "up").
* system plane: ``+proj=sterea +lat_0={lat} +lon_0={lon} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m``,
  x east, y north, metres.

Shapes: every function takes array-likes that broadcast to one common 1-D shape ``(n,)`` (scalars give
``n = 1``); outputs are float64. Rows with a non-finite input give ``nan`` outputs on that row (missing
values, e.g. a primary plot without height, propagate rather than raise); geometrically impossible finite
inputs raise :class:`ValueError`.

Everything is vectorised over rows; pyproj ``Transformer`` objects are built once and cached.
"""

from __future__ import annotations

from functools import cached_property, lru_cache

import numpy as np
import pyproj

__all__ = [
    "WGS84_A",
    "WGS84_F",
    "WGS84_E2",
    "METRES_PER_FL",
    "wrap_deg",
    "flight_level_to_height_m",
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "StereographicPlane",
    "RadarGeometry",
    "radar_bias_jacobian",
    "track_bias_jacobian",
    "measurement_covariance",
]

WGS84_A = 6378137.0
"""WGS-84 semi-major axis, metres."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""WGS-84 first eccentricity squared."""
METRES_PER_FL = 30.48
"""Metres per flight level (100 ft)."""

NEWTON_TOL_M = 1e-6
"""Convergence threshold of the elevation solve in :meth:`RadarGeometry.polar_to_geodetic` (height residual)."""
NEWTON_MAX_ITER = 12
"""Iteration cap of that solve (1 step is used within 300 km, see the method's docstring)."""

_DEG = np.pi / 180.0

_GEODETIC_CRS = "+proj=longlat +ellps=WGS84 +no_defs"
_CART_PIPELINE = "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84"


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _rows(*arrays) -> list[np.ndarray]:
    """Broadcast array-likes to one 1-D float64 shape ``(n,)`` (contiguous copies)."""
    arrs = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in arrays]
    try:
        out = np.broadcast_arrays(*arrs)
    except ValueError as exc:
        shapes = ", ".join(str(a.shape) for a in arrs)
        raise ValueError(f"inputs do not broadcast to one shape (n,): shapes {shapes}") from exc
    if out[0].ndim != 1:
        raise ValueError(f"inputs must be scalars or 1-D arrays, got broadcast shape {out[0].shape}")
    return [np.ascontiguousarray(a) for a in out]


def _points(xy, width: int, name: str) -> np.ndarray:
    """``xy`` as a contiguous float64 array of shape ``(n, width)`` (a single point may be given 1-D)."""
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == width:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (n, {width}), got {a.shape}")
    return a


@lru_cache(maxsize=None)
def _cart_transformer() -> pyproj.Transformer:
    """Geodetic (lon, lat deg, h m) <-> ECEF (m) on WGS-84; forward = to ECEF."""
    return pyproj.Transformer.from_pipeline(_CART_PIPELINE)


@lru_cache(maxsize=256)
def _plane_transformer(proj_string: str) -> pyproj.Transformer:
    """Geodetic (lon, lat deg) <-> system plane (x, y m); forward = to plane."""
    return pyproj.Transformer.from_crs(pyproj.CRS(_GEODETIC_CRS), pyproj.CRS(proj_string), always_xy=True)


def _radii(sin_lat: np.ndarray):
    """Prime-vertical ``N`` and meridional ``M`` radii of curvature of WGS-84 at latitude with sine ``sin_lat``."""
    w2 = 1.0 - WGS84_E2 * sin_lat * sin_lat
    n = WGS84_A / np.sqrt(w2)
    m = n * (1.0 - WGS84_E2) / w2
    return n, m


def _ecef_closed_form(lat_rad, lon_rad, h):
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    n, _ = _radii(sl)
    return ((n + h) * cl * np.cos(lon_rad), (n + h) * cl * np.sin(lon_rad), (n * (1.0 - WGS84_E2) + h) * sl)


def _ecef_to_geodetic_rad(x, y, z):
    """ECEF -> (lat rad, lon rad, h m): pyproj's inverse, then one exact Newton correction.

    PROJ's ``cart`` inverse is a closed-form approximation whose height error reaches ~1e-6 m at
    aircraft heights. One Gauss-Newton step on ``p(lat, lon, h) = xyz`` with the closed-form forward
    (``dp/dlat = (M + h) n_N``, ``dp/dlon = (N + h) cos(lat) n_E``, ``dp/dh = n_U``, orthogonal unit
    vectors) removes it: the error after the step is quadratic in the error before it (~1e-12 m).
    """
    lon_d, lat_d, h = _cart_transformer().transform(x, y, z, direction="INVERSE")
    lat = np.asarray(lat_d) * _DEG
    lon = np.asarray(lon_d) * _DEG
    h = np.asarray(h, dtype=np.float64)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    n, m = _radii(sl)
    dx = x - (n + h) * cl * co
    dy = y - (n + h) * cl * so
    dz = z - (n * (1.0 - WGS84_E2) + h) * sl
    d_north = -sl * co * dx - sl * so * dy + cl * dz
    d_east = -so * dx + co * dy
    d_up = cl * co * dx + cl * so * dy + sl * dz
    lat = lat + d_north / (m + h)
    lon = lon + d_east / ((n + h) * cl)
    h = h + d_up
    return lat, lon, h


# --------------------------------------------------------------------------------------------
# public scalar-free helpers
# --------------------------------------------------------------------------------------------


def wrap_deg(a) -> np.ndarray:
    """Angle(s) in degrees wrapped to ``(-180, 180]``. Shape: that of ``a`` (at least 1-D)."""
    a = np.atleast_1d(np.asarray(a, dtype=np.float64))
    r = np.mod(a + 180.0, 360.0) - 180.0
    return np.where(r <= -180.0, r + 360.0, r)


def flight_level_to_height_m(fl) -> np.ndarray:
    """Flight level (100 ft) -> height in metres, ``fl * 30.48`` (ISA; taken as height above the ellipsoid).

    The convention only: the estimator turns flight levels into heights through the height model of the
    ``atmosphere`` option (:func:`estimator.atmosphere.flight_level_heights`)."""
    return np.atleast_1d(np.asarray(fl, dtype=np.float64)) * METRES_PER_FL


def geodetic_to_ecef(lat_deg, lon_deg, h_m) -> np.ndarray:
    """WGS-84 geodetic -> ECEF (pyproj ``cart``).

    ``X = (N + h) cos(lat) cos(lon)``, ``Y = (N + h) cos(lat) sin(lon)``, ``Z = (N (1 - e^2) + h) sin(lat)``,
    ``N = a / sqrt(1 - e^2 sin^2 lat)``. Inputs broadcast to ``(n,)``; returns ``(n, 3)`` metres.
    """
    lat, lon, h = _rows(lat_deg, lon_deg, h_m)
    x, y, z = _cart_transformer().transform(lon, lat, h)
    return np.column_stack([x, y, z])


def ecef_to_geodetic(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF ``(n, 3)`` metres -> WGS-84 ``(lat_deg, lon_deg, h_m)``, each ``(n,)``.

    pyproj ``cart`` inverse refined by one exact Newton step (see ``_ecef_to_geodetic_rad``); the result
    reproduces ``xyz`` through :func:`geodetic_to_ecef` to ~1e-9 m. Longitude in ``[-180, 180]``.
    """
    p = _points(xyz, 3, "xyz")
    x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
    lat, lon, h = _ecef_to_geodetic_rad(x, y, z)
    return lat / _DEG, wrap_deg(lon / _DEG), h


# --------------------------------------------------------------------------------------------
# system plane
# --------------------------------------------------------------------------------------------


class StereographicPlane:
    """The system stereographic plane (x east, y north, metres), tangent at ``(lat0_deg, lon0_deg)``.

    Definition (pyproj): ``+proj=sterea +lat_0={lat} +lon_0={lon} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m``,
    i.e. PROJ's oblique (double) stereographic: Gauss conformal sphere, then a stereographic projection
    of that sphere. Conformal, so its derivative is a scaled rotation.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float) -> None:
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        if not (np.isfinite(self.lat0_deg) and np.isfinite(self.lon0_deg) and abs(self.lat0_deg) < 90.0):
            raise ValueError(f"projection centre must be finite with |lat| < 90, got ({lat0_deg}, {lon0_deg})")
        self.proj_string = (
            f"+proj=sterea +lat_0={self.lat0_deg} +lon_0={self.lon0_deg} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
        )
        self._transformer = _plane_transformer(self.proj_string)
        # constants of PROJ's sterea (gauss.cpp pj_gauss_ini, PJ_sterea.cpp setup), for the derivative
        e2 = WGS84_E2
        e = np.sqrt(e2)
        phi0 = self.lat0_deg * _DEG
        sphi, cphi = np.sin(phi0), np.cos(phi0)
        self._e = e
        self._c = np.sqrt(1.0 + e2 * cphi**4 / (1.0 - e2))
        chi0 = np.arcsin(sphi / self._c)
        self._sinc0, self._cosc0 = np.sin(chi0), np.cos(chi0)
        self._r2a = 2.0 * WGS84_A * np.sqrt(1.0 - e2) / (1.0 - e2 * sphi * sphi)  # 2 R a, k_0 = 1
        ratexp = 0.5 * self._c * e
        srat0 = ((1.0 - e * sphi) / (1.0 + e * sphi)) ** ratexp
        self._k = np.tan(0.5 * chi0 + np.pi / 4) / (np.tan(0.5 * phi0 + np.pi / 4) ** self._c * srat0)

    def __reduce__(self):
        return (type(self), self.artifact_args())

    def artifact_args(self) -> tuple[float, float]:
        """The constructor's arguments: what rebuilds this plane (used by the workers' artifacts)."""
        return (self.lat0_deg, self.lon0_deg)

    def __repr__(self) -> str:
        return f"StereographicPlane({self.lat0_deg!r}, {self.lon0_deg!r})"

    def to_plane(self, lat_deg, lon_deg) -> np.ndarray:
        """Geodetic ``(n,)`` degrees -> plane ``(n, 2)`` metres ``[x, y]``."""
        lat, lon = _rows(lat_deg, lon_deg)
        x, y = self._transformer.transform(lon, lat)
        return np.column_stack([x, y])

    def to_geodetic(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Plane ``(n, 2)`` metres -> ``(lat_deg, lon_deg)``, each ``(n,)``."""
        p = _points(xy, 2, "xy")
        lon, lat = self._transformer.transform(
            np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), direction="INVERSE"
        )
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def _derivative(self, lat_rad: np.ndarray, dlon_rad: np.ndarray):
        """Analytic ``d(x, y) / d(lat, lon)`` (metres per radian) of the sterea forward.

        With ``lon`` relative to ``lon_0``: Gauss sphere ``chi = 2 atan(K w) - pi/2``,
        ``w = tan(pi/4 + lat/2)^C ((1 - e sin lat)/(1 + e sin lat))^(C e / 2)``, ``Lambda = C lon``; so
        ``dchi/dlat = C cos(chi) (1 - e^2) / (cos(lat) (1 - e^2 sin^2 lat))``, ``dLambda/dlon = C``.
        Stereographic: ``D = 1 + sin chi0 sin chi + cos chi0 cos chi cos Lambda``, ``k = 2 R a / D``,
        ``x = k cos chi sin Lambda``, ``y = k (cos chi0 sin chi - sin chi0 cos chi cos Lambda)``.
        Returns ``(dx_dlat, dx_dlon, dy_dlat, dy_dlon)``, each ``(n,)``.
        """
        e, c = self._e, self._c
        s = np.sin(lat_rad)
        esin = e * s
        # w = K exp(C psi), psi = isometric latitude; cos chi = 2w/(1+w^2), sin chi = (w^2-1)/(w^2+1)
        w = self._k * np.exp(0.5 * c * (np.log((1.0 + s) / (1.0 - s)) - e * np.log((1.0 + esin) / (1.0 - esin))))
        w2 = w * w
        sc, cc = (w2 - 1.0) / (w2 + 1.0), 2.0 * w / (w2 + 1.0)
        lam = c * dlon_rad
        sl, cl = np.sin(lam), np.cos(lam)
        s0, c0 = self._sinc0, self._cosc0
        d = 1.0 + s0 * sc + c0 * cc * cl
        k = self._r2a / d
        dd_dchi = s0 * cc - c0 * sc * cl
        dd_dlam = -c0 * cc * sl
        yk = c0 * sc - s0 * cc * cl
        dx_dchi = k * (-sc * sl) - k / d * dd_dchi * cc * sl
        dx_dlam = k * (cc * cl) - k / d * dd_dlam * cc * sl
        dy_dchi = k * (c0 * cc + s0 * sc * cl) - k / d * dd_dchi * yk
        dy_dlam = k * (s0 * cc * sl) - k / d * dd_dlam * yk
        dchi_dlat = c * cc * (1.0 - WGS84_E2) / (np.cos(lat_rad) * (1.0 - WGS84_E2 * s * s))
        return dx_dchi * dchi_dlat, dx_dlam * c, dy_dchi * dchi_dlat, dy_dlam * c


# --------------------------------------------------------------------------------------------
# one radar site
# --------------------------------------------------------------------------------------------


class RadarGeometry:
    """Geometry of one radar site on the system plane: ``f_Radar`` of eq. (2), its inverse and Jacobian.

    ``lat_deg, lon_deg`` WGS-84, ``alt_m`` antenna height above the ellipsoid. The local frame is ENU at
    the site (up = ellipsoid normal); a target at slant range ``R``, azimuth ``theta`` (clockwise from
    north) and elevation ``el`` is ``p = p_site + R u``, ``u = cos(el) sin(theta) E + cos(el) cos(theta) N
    + sin(el) U``.
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float, plane: StereographicPlane) -> None:
        self.lat_deg = float(lat_deg)
        self.lon_deg = float(lon_deg)
        self.alt_m = float(alt_m)
        if not (
            np.isfinite(self.lat_deg)
            and np.isfinite(self.lon_deg)
            and np.isfinite(self.alt_m)
            and abs(self.lat_deg) < 90.0
        ):
            raise ValueError(f"radar site must be finite with |lat| < 90, got ({lat_deg}, {lon_deg}, {alt_m})")
        if not isinstance(plane, StereographicPlane):
            raise TypeError("plane must be a StereographicPlane")
        self.plane = plane
        phi, lam = self.lat_deg * _DEG, self.lon_deg * _DEG
        sp, cp, sl, cl = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
        # rows: east, north, up unit vectors in ECEF
        self._enu = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
        self._site = np.array(_ecef_closed_form(phi, lam, self.alt_m), dtype=np.float64)
        n, m = _radii(np.array(sp))
        self._n_site, self._m_site = float(n), float(m)
        self.last_iterations = 0
        """Newton iterations used by the last elevation solve (diagnostic)."""

    def __reduce__(self):
        return (type(self), self.artifact_args())

    def artifact_args(self) -> tuple[float, float, float, StereographicPlane]:
        """The constructor's arguments: what rebuilds this geometry (used by the workers' artifacts)."""
        return (self.lat_deg, self.lon_deg, self.alt_m, self.plane)

    def __repr__(self) -> str:
        return f"RadarGeometry({self.lat_deg!r}, {self.lon_deg!r}, {self.alt_m!r}, {self.plane!r})"

    # ---- geodetic -> polar ------------------------------------------------------------------

    def geodetic_to_polar(self, lat_deg, lon_deg, h_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geodetic target ``(n,)`` -> ``(range_m, azimuth_deg, elevation_deg)``, each ``(n,)``.

        ``d = ENU(p_target - p_site)``; ``R = |d|``, ``theta = atan2(d_E, d_N)`` in ``[0, 360)``,
        ``el = atan2(d_U, hypot(d_E, d_N))``.
        """
        return self._polar_of_ecef(geodetic_to_ecef(lat_deg, lon_deg, h_m))

    def _polar_of_ecef(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ECEF targets ``(n, 3)`` -> ``(range_m, azimuth_deg in [0, 360), elevation_deg)`` from this site."""
        e, nn, u = ((p - self._site) @ self._enu.T).T
        rng = np.sqrt(e * e + nn * nn + u * u)
        az = np.mod(np.arctan2(e, nn) / _DEG, 360.0)
        az = np.where(az >= 360.0, 0.0, az)
        el = np.arctan2(u, np.hypot(e, nn)) / _DEG
        return rng, az, el

    # ---- polar -> geodetic (elevation solve) ---------------------------------------------------

    def _solve(self, range_m, azimuth_deg, h_m):
        """Elevation solve shared by :meth:`polar_to_geodetic`, :meth:`to_plane` and :meth:`jacobian`.

        Returns ``(r, th, h, el, lat, lon)`` (radians for angles), each ``(n,)``.
        """
        r, az, h = _rows(range_m, azimuth_deg, h_m)
        n = r.shape[0]
        th = az * _DEG
        hs = self.alt_m
        finite = np.isfinite(r) & np.isfinite(th) & np.isfinite(h)
        with np.errstate(invalid="ignore"):
            bad = finite & ((r <= 0.0) | (r < np.abs(h - hs)))
        if bad.any():
            idx = np.flatnonzero(bad)
            i = idx[0]
            raise ValueError(
                f"{idx.size} of {n} rows are geometrically impossible: slant range must be > 0 and >= "
                f"|height - site height ({hs} m)| (first: row {i}, range_m={r[i]}, azimuth_deg={az[i]}, h_m={h[i]})"
            )

        st, ct = np.sin(th), np.cos(th)
        # spherical start, radius of curvature along the azimuth at the site (Euler)
        rc = 1.0 / (ct * ct / self._m_site + st * st / self._n_site)
        with np.errstate(invalid="ignore", divide="ignore"):
            sin_el = ((rc + h) ** 2 - (rc + hs) ** 2 - r * r) / (2.0 * (rc + hs) * r)
        el = np.arcsin(np.clip(sin_el, -1.0, 1.0))
        el = np.where(finite, el, np.nan)

        lat = np.full(n, np.nan)
        lon = np.full(n, np.nan)
        active = np.flatnonzero(finite)
        E, N, U = self._enu
        ps = self._site
        it = 0
        while active.size:
            ra, ea, ha = r[active], el[active], h[active]
            sa, ca, se, ce = st[active], ct[active], np.sin(ea), np.cos(ea)
            ue, un, uu = ce * sa, ce * ca, se
            x = ps[0] + ra * (ue * E[0] + un * N[0] + uu * U[0])
            y = ps[1] + ra * (ue * E[1] + un * N[1] + uu * U[1])
            z = ps[2] + ra * (ue * E[2] + un * N[2] + uu * U[2])
            la, lo, hc = _ecef_to_geodetic_rad(x, y, z)
            dh = hc - ha
            done = np.abs(dh) < NEWTON_TOL_M
            if it >= NEWTON_MAX_ITER and not done.all():
                k = int((~done).sum())
                raise RuntimeError(
                    f"elevation solve did not converge for {k} of {n} rows "
                    f"after {it} iterations (max |dh| = {np.abs(dh).max():.3g} m)"
                )
            # dh/del = R n . du/del, n = ellipsoid normal at the current point
            ge, gn, gu = -se * sa, -se * ca, ce
            gx = ge * E[0] + gn * N[0] + gu * U[0]
            gy = ge * E[1] + gn * N[1] + gu * U[1]
            gz = ge * E[2] + gn * N[2] + gu * U[2]
            sla, cla, slo, clo = np.sin(la), np.cos(la), np.sin(lo), np.cos(lo)
            dh_del = ra * (cla * clo * gx + cla * slo * gy + sla * gz)
            # straight up/down (dh_del = 0) only happens with dh = 0 there; take no step
            step = np.divide(dh, dh_del, out=np.zeros_like(dh), where=dh_del != 0.0)
            # converged rows: apply the last Newton step linearly, dp = -R u_el step (no new height
            # evaluation; its error is second order in the residual, < 1e-12 m)
            if done.any():
                dn = np.flatnonzero(done)
                sd = ra[dn] * step[dn]
                px, py, pz = -gx[dn] * sd, -gy[dn] * sd, -gz[dn] * sd
                nn, mm = _radii(sla[dn])
                hd = ha[dn]
                d_north = -sla[dn] * clo[dn] * px - sla[dn] * slo[dn] * py + cla[dn] * pz
                d_east = -slo[dn] * px + clo[dn] * py
                idx = active[dn]
                lat[idx] = la[dn] + d_north / (mm + hd)
                lon[idx] = lo[dn] + d_east / ((nn + hd) * cla[dn])
                el[idx] = np.clip(ea[dn] - step[dn], -np.pi / 2, np.pi / 2)
            keep = ~done
            if not keep.any():
                break
            active = active[keep]
            el[active] = np.clip(ea[keep] - step[keep], -np.pi / 2, np.pi / 2)
            it += 1
        self.last_iterations = it
        return r, th, h, el, lat, lon

    def polar_to_geodetic(self, range_m, azimuth_deg, h_m) -> tuple[np.ndarray, np.ndarray]:
        """Slant range, azimuth and target ellipsoidal height ``(n,)`` -> ``(lat_deg, lon_deg)``, each ``(n,)``.

        Exact inverse of :meth:`geodetic_to_polar` given ``h``: solve ``h(p_site + R u(theta, el)) = h`` for
        the elevation. Start: spherical earth of radius ``rho = 1 / (cos^2 theta / M + sin^2 theta / N)``
        (radius of curvature along the azimuth at the site), ``sin el = ((rho + h)^2 - (rho + h_s)^2 - R^2)
        / (2 (rho + h_s) R)``; then vectorised Newton ``el -= (h(el) - h) / (R n . du/del)`` (``n`` the
        ellipsoid normal at the current point) on the rows not yet converged, until ``|dh| < 1e-6 m``;
        that last Newton step is then applied linearly to (lat, lon) without a new height evaluation,
        so the returned point has height ``h`` to ~1e-9 m. Iteration count: within 300 km of the site and
        0-13 km height the spherical start is off by up to ~1.1 m in height and a single Newton step
        brings every row below 1e-6 m (``last_iterations == 1``: two height evaluations, i.e. two pyproj
        ECEF->geodetic calls); more than 12 steps raise :class:`RuntimeError`.

        Raises :class:`ValueError` (with the number of rows and the first one) where ``R <= 0`` or
        ``R < |h - h_site|``. Non-finite inputs give ``nan`` on that row.
        """
        _, _, _, _, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        return lat / _DEG, wrap_deg(lon / _DEG)

    # ---- plane -------------------------------------------------------------------------------

    def to_plane(self, range_m, azimuth_deg, h_m) -> np.ndarray:
        """``f_Radar`` of eq. (2): ``(R, theta, h)`` ``(n,)`` -> system plane ``(n, 2)`` metres."""
        _, _, _, _, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        return self.plane.to_plane(lat / _DEG, lon / _DEG)

    def plane_to_polar(self, xy, h_m) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`to_plane`: plane ``(n, 2)`` and target height ``(n,)`` -> ``(range_m, azimuth_deg)``."""
        lat, lon = self.plane.to_geodetic(xy)
        rng, az, _ = self.geodetic_to_polar(lat, lon, h_m)
        return rng, az

    @cached_property
    def site_xy(self) -> np.ndarray:
        """The site's position on the system plane, ``(2,)`` metres."""
        return self.plane.to_plane(np.array([self.lat_deg]), np.array([self.lon_deg]))[0]

    def project_and_linearise_at(self, range_m, azimuth_deg, h_m, predicted_xy):
        """:meth:`to_plane` of the plots, and range, azimuth and :meth:`jacobian` at ``predicted_xy`` ``(n, 2)``.

        What the stages need to linearise a plot at the aircraft's *predicted* position rather than at the
        noisy measurement (:func:`estimator.measurement_models.plot_model`). Returns ``(xy (n, 2), range_m
        (n,), azimuth_deg (n,), J (n, 2, 2))``: the plots on the plane, and range, azimuth and ``G_R`` of
        the predicted positions (same heights), as :meth:`plane_to_polar` and :meth:`jacobian` would give
        them to the second order of the offset. The predicted geodetic point
        is the plot's plus the inverse of the plane's derivative applied to the plane offset
        (``predicted_xy − xy``, a residual of metres to a kilometre): no second map inversion, and a
        position error of |d|²/R (0.2 m for 1 km), a 1e-6 relative change of ``J``.
        """
        r, th, h, el, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        xy = self.plane.to_plane(lat / _DEG, lon / _DEG)
        d = _points(predicted_xy, 2, "predicted_xy") - xy
        dlon0 = wrap_deg(lon / _DEG - self.plane.lon0_deg) * _DEG
        x_lat, x_lon, y_lat, y_lon = self.plane._derivative(lat, dlon0)
        det = x_lat * y_lon - x_lon * y_lat
        lat_p = lat + (y_lon * d[:, 0] - x_lon * d[:, 1]) / det
        lon_p = lon + (x_lat * d[:, 1] - y_lat * d[:, 0]) / det
        rng, az, el_p = self._polar_of_ecef(np.column_stack(_ecef_closed_form(lat_p, lon_p, h)))
        J = self._jacobian_from(rng, az * _DEG, h, el_p * _DEG, lat_p, lon_p)
        return xy, rng, az, J

    def jacobian(self, range_m, azimuth_deg, h_m) -> np.ndarray:
        """``G_R`` of eq. (2): ``d(x, y) / d(R [m], theta [deg])`` at fixed height, shape ``(n, 2, 2)``.

        Analytic chain rule on the quantities of the single elevation solve (numeric differentiation of
        the full chain would cost four extra solves and inherit the 1e-6 m solve tolerance as noise):

        * ``dp/dR = u + R u_el el_R``, ``dp/dtheta = R (u_theta + u_el el_theta)`` with the elevation
          moving to keep the height: ``n . dp = 0`` gives ``el_R = -(n . u) / (R n . u_el)``,
          ``el_theta = -(n . u_theta) / (n . u_el)`` (``n`` = ellipsoid normal at the target);
        * ``dlat = n_N . dp / (M + h)``, ``dlon = n_E . dp / ((N + h) cos lat)`` (radii at the target);
        * ``d(x, y)/d(lat, lon)`` from the sterea formulas (:meth:`StereographicPlane._derivative`);
        * the azimuth column is per degree (times pi/180).

        ``J[:, i, j]``: ``i`` = x, y; ``j`` = range, azimuth. Agrees with central differences of
        :meth:`to_plane` to ~1e-8 relative (the finite differences are the limit).
        """
        r, th, h, el, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        return self._jacobian_from(r, th, h, el, lat, lon)

    def project(self, range_m, azimuth_deg, h_m) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`to_plane` and :meth:`jacobian` from one elevation solve: ``(xy (n, 2), J (n, 2, 2))``."""
        r, th, h, el, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        xy = self.plane.to_plane(lat / _DEG, lon / _DEG)
        return xy, self._jacobian_from(r, th, h, el, lat, lon)

    def project_with_height(self, range_m, azimuth_deg, h_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`project` plus ``d(x, y) / dh`` at fixed range and azimuth, shape ``(n, 2)`` (per metre).

        A change of the target height at fixed slant range and azimuth moves the elevation only:
        ``dp = R u_el d(el)`` with ``n . dp = dh``, so ``dp/dh = u_el / (n . u_el)``; then the same chain to
        (lat, lon) and the plane as :meth:`jacobian`. Height errors move the plot along the line of sight
        on the ground by about ``-dh h / rho``.
        """
        r, th, h, el, lat, lon = self._solve(range_m, azimuth_deg, h_m)
        xy = self.plane.to_plane(lat / _DEG, lon / _DEG)
        J, Jh = self._jacobian_from(r, th, h, el, lat, lon, with_height=True)
        return xy, J, Jh

    def _jacobian_from(self, r, th, h, el, lat, lon, with_height: bool = False):
        E, N, U = self._enu
        st, ct, se, ce = np.sin(th), np.cos(th), np.sin(el), np.cos(el)

        def ecef(a, b, c):  # ENU components -> ECEF components
            return (a * E[0] + b * N[0] + c * U[0], a * E[1] + b * N[1] + c * U[1], a * E[2] + b * N[2] + c * U[2])

        u = ecef(ce * st, ce * ct, se)
        u_th = ecef(ce * ct, -ce * st, 0.0)
        u_el = ecef(-se * st, -se * ct, ce)
        sla, cla, slo, clo = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        nrm = (cla * clo, cla * slo, sla)
        east = (-slo, clo, 0.0)
        north = (-sla * clo, -sla * slo, cla)

        def dot(a, b):
            return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

        n_u, n_uth, n_uel = dot(nrm, u), dot(nrm, u_th), dot(nrm, u_el)
        el_r = -n_u / (r * n_uel)
        el_th = -n_uth / n_uel
        p_r = tuple(u[i] + r * u_el[i] * el_r for i in range(3))
        p_th = tuple(r * (u_th[i] + u_el[i] * el_th) * _DEG for i in range(3))  # per degree
        nn, mm = _radii(sla)
        inv_m = 1.0 / (mm + h)
        inv_n = 1.0 / ((nn + h) * cla)
        lat_r, lat_th = dot(north, p_r) * inv_m, dot(north, p_th) * inv_m
        lon_r, lon_th = dot(east, p_r) * inv_n, dot(east, p_th) * inv_n
        dlon0 = wrap_deg(lon / _DEG - self.plane.lon0_deg) * _DEG
        x_lat, x_lon, y_lat, y_lon = self.plane._derivative(lat, dlon0)
        J = np.empty((r.shape[0], 2, 2))
        J[:, 0, 0] = x_lat * lat_r + x_lon * lon_r
        J[:, 0, 1] = x_lat * lat_th + x_lon * lon_th
        J[:, 1, 0] = y_lat * lat_r + y_lon * lon_r
        J[:, 1, 1] = y_lat * lat_th + y_lon * lon_th
        if not with_height:
            return J
        p_h = tuple(u_el[i] / n_uel for i in range(3))
        lat_h, lon_h = dot(north, p_h) * inv_m, dot(east, p_h) * inv_n
        Jh = np.column_stack([x_lat * lat_h + x_lon * lon_h, y_lat * lat_h + y_lon * lon_h])
        return J, Jh


# --------------------------------------------------------------------------------------------
# bias and noise projections
# --------------------------------------------------------------------------------------------


def _jac(J) -> np.ndarray:
    J = np.asarray(J, dtype=np.float64)
    if J.ndim == 2 and J.shape == (2, 2):
        J = J[None]
    if J.ndim != 3 or J.shape[1:] != (2, 2):
        raise ValueError(f"J must have shape (n, 2, 2), got {J.shape}")
    return J


def radar_bias_jacobian(J, range_m, azimuth_deg) -> np.ndarray:
    """``H_R`` of eq. (2), shape ``(n, 2, 6)``: ``d(x, y) / d[dR, dR_j, K, dtheta, dtheta1, dtheta2]``.

    Error model (recording.md): ``R = (1 + K) R_id + dR + dR_j + n_R``,
    ``theta = theta_id + dtheta + dtheta1 sin(theta_id) + dtheta2 cos(theta_id) + n_theta``, so
    ``H_R = J @ [[1, 1, R, 0, 0, 0], [0, 0, 0, 1, sin theta, cos theta]]`` with ``J`` = :meth:`RadarGeometry.jacobian`
    (per metre, per degree) and ``R, theta`` evaluated at the measured values (as the paper does). Units of
    the columns: m, m, dimensionless gain, deg, deg, deg. The first two columns are equal (eq. 2 remark).
    """
    J = _jac(J)
    r, az = _rows(range_m, azimuth_deg)
    r, az = np.broadcast_to(r, J.shape[:1]), np.broadcast_to(az, J.shape[:1])
    th = az * _DEG
    jr, ja = J[:, :, 0], J[:, :, 1]
    H = np.empty((J.shape[0], 2, 6))
    H[:, :, 0] = jr
    H[:, :, 1] = jr
    H[:, :, 2] = jr * r[:, None]
    H[:, :, 3] = ja
    H[:, :, 4] = ja * np.sin(th)[:, None]
    H[:, :, 5] = ja * np.cos(th)[:, None]
    return H


def track_bias_jacobian(J, range_m, azimuth_deg, velocity) -> np.ndarray:
    """``H_b`` of eq. (18), shape ``(n, 2, 6)``, columns in the order of :data:`estimator.types.RADAR_TERMS`.

    ``[range bias (+ transponder delay) (m), range gain, azimuth bias (deg), eccentricity sin (deg),
    eccentricity cos (deg), time bias (s)]`` = ``[H_R1, H_R3, H_R4, H_R5, H_R6, -v]`` with ``v`` = ``velocity``
    ``(n, 2)`` m/s on the plane. Time column (eq. 3): the stamp is late by ``time_bias_s``, so the plotted
    position lags, ``x_m = x_id - v dt``.

    Sign: a plot whose range is larger by ``dR`` (or azimuth by ``dtheta``, ...) projects to
    ``x_m ~= x_id + H_b[:, :, 0] dR`` (generally ``x_m ~= x_id + H_b @ b``); correcting subtracts ``H_b @ b``.
    """
    H = radar_bias_jacobian(J, range_m, azimuth_deg)
    v = _points(velocity, 2, "velocity")
    v = np.broadcast_to(v, (H.shape[0], 2))
    Hb = np.empty((H.shape[0], 2, 6))
    Hb[:, :, 0] = H[:, :, 0]
    Hb[:, :, 1:5] = H[:, :, 2:6]
    Hb[:, :, 5] = -v
    return Hb


def unbiased_conversion(xy, site_xy, sigma_azimuth_deg) -> np.ndarray:
    """Plots ``xy`` ``(n, 2)`` converted from polar, less the mean offset their azimuth noise gives them.

    A plot at ground distance g and azimuth θ + n, n ~ N(0, σ²) (radians), lies on the circle of radius g
    about the site: E[sin(θ + n)] = e^{−σ²/2} sin θ, and the same for the cosine, so on average the
    converted plot sits e^{−σ²/2} of the way from the site to the aircraft — radially short by
    g (1 − e^{−σ²/2}) ≈ g σ²/2 (0.1 m at 100 km for 0.08°). The estimator would read that as a range gain
    of −σ²/2, a bias whose ratio to the gain's sigma grows as √N. The unbiased converted plot
    (Lerro & Bar-Shalom's multiplicative correction) is::

        x_u = s + e^{σ²/2} (x − s)          (s = ``site_xy`` (2,) or (n, 2), the site on the plane)

    (the plane is conformal, so its circles about the site are the range circles to a relative 1e-3 of the
    correction's size over 300 km). ``sigma_azimuth_deg`` scalar or ``(n,)``.
    """
    xy = _points(xy, 2, "xy")
    sa = np.radians(np.broadcast_to(np.asarray(sigma_azimuth_deg, dtype=np.float64), xy.shape[:1]))
    return xy + np.expm1(0.5 * sa * sa)[:, None] * (xy - np.asarray(site_xy, dtype=np.float64))


def measurement_covariance(J, sigma_range_m, sigma_azimuth_deg) -> np.ndarray:
    """Plane covariance of the radar noise, ``G_R diag(sR^2, stheta^2) G_R^T`` (eq. 2, ``G_R = J``), ``(n, 2, 2)``.

    ``sigma_range_m`` in metres and ``sigma_azimuth_deg`` in degrees, scalars or ``(n,)``.
    """
    J = _jac(J)
    sr, sa = _rows(sigma_range_m, sigma_azimuth_deg)
    sr, sa = np.broadcast_to(sr, J.shape[:1]), np.broadcast_to(sa, J.shape[:1])
    jr, ja = J[:, :, 0], J[:, :, 1]
    vr, va = (sr * sr)[:, None, None], (sa * sa)[:, None, None]
    return vr * jr[:, :, None] * jr[:, None, :] + va * ja[:, :, None] * ja[:, None, :]
