"""Geodesic legs (``Scenario.legs = "geodesic"``, the default): aircraft as they fly over WGS-84.

A leg starts at time ``t0`` (seconds since the scenario start) at the geodetic point P0 = (φ0, λ0) with
course α0 (geographic azimuth, clockwise from north) and ground speed v0. With τ = t − t0:

- ``straight`` and ``speed_change``: along the WGS-84 geodesic leaving P0 on α0, the distance flown is
  ``s(τ) = v0 τ + a τ² / 2`` (a = ``acceleration_mps2``, zero on ``straight`` legs) and the position is the
  direct geodesic problem ``P(τ) = Geod.fwd(P0, α0, s(τ))``; the course at P(τ) is the geodesic's forward
  azimuth there, the ground speed ``v0 + a τ``.
- ``turn`` at rate ω (rad/s, > 0 = left = counter-clockwise seen from above): a geodesic circle (the locus at
  geodesic distance ρ from a centre C, i.e. a circle of the azimuthal-equidistant frame about C) flown at
  constant ground speed v0. The centre lies ρ to the side of the turn, ``C = Geod.fwd(P0, α0 − 90° sgn ω, ρ)``,
  and the bearing of the aircraft from C turns at the constant rate ω::

      β(τ) = β0 − ω τ,      P(τ) = Geod.fwd(C, β(τ), ρ),      course(τ) = γ(τ) + 90° sgn ω

  with β0 the azimuth at C towards P0 and γ(τ) the azimuth at P(τ) towards C (the radius from C meets the
  circle at a right angle, Gauss's lemma, so the course at τ = 0 is α0 exactly). On a sphere of radius R the
  speed along such a circle is ω R sin(ρ/R); the radius is therefore ``ρ = R_G asin(v0 / (ω R_G))`` with
  R_G = √(M N), the Gaussian radius of curvature at P0 (M, N: meridian and prime-vertical radii). The
  ellipsoid's departure from that sphere over ρ ≈ 5–15 km makes the speed oscillate with the bearing by
  < 1e-7 relative (measured on the ``paper`` turns: < 0.1 mm of path length over any turn). The inertial
  turn rate, v κ_g ≈ ω cos(ρ/R), differs from ω by ρ²/(2R²) ≈ 1e-6 relative.

Every leg starts at the end state (position, course, speed) of the previous one, evaluated by the same
formulas, so position, course and speed are continuous. Everything is vectorised over legs: one
``Geod.fwd`` call per evaluation, whatever the number of aircraft and times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import Geod

from simulator import geometry as geo
from simulator.plane_legs import _straight_length, _wrap_pi, draw_flight
from simulator.scenario import FleetConfig, ScriptedAircraft
from simulator.segments import segment_index

_GEOD = Geod(ellps="WGS84")
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
SPEED_CHANGE_MARGIN_S = 30.0
"""Least cruise at constant speed before and after a speed change inside a straight leg."""

LEG_KINDS = ("straight", "turn", "speed_change")


def gaussian_radius_m(lat_deg) -> np.ndarray:
    """√(M N) of WGS-84 at geodetic latitude: M = a(1 − e²)/W³, N = a/W, W = √(1 − e² sin² φ)."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=np.float64)))
    w2 = 1.0 - WGS84_E2 * s * s
    return WGS84_A * np.sqrt(1.0 - WGS84_E2) / w2


def turn_radius_m(speed_mps, rate_rad_s, lat_deg) -> np.ndarray:
    """Geodesic radius ρ = R_G asin(v / (|ω| R_G)) of a turn at ground speed v and bearing rate ω."""
    rg = gaussian_radius_m(lat_deg)
    return rg * np.arcsin(np.asarray(speed_mps, dtype=np.float64) / (np.abs(rate_rad_s) * rg))


@dataclass(frozen=True)
class GeodesicLeg:
    """One geodesic leg (module docstring). ``kind``: ``"straight"``, ``"turn"`` or ``"speed_change"``;
    ``course_deg``/``speed_mps``: course and ground speed at ``t_start``."""

    t_start: float
    t_end: float
    kind: str
    lat_deg: float
    lon_deg: float
    course_deg: float
    speed_mps: float
    acceleration_mps2: float = 0.0
    turn_rate_deg_s: float = 0.0  # 0 unless kind == "turn"; > 0 left (counter-clockwise), < 0 right

    def __post_init__(self) -> None:
        if self.kind not in LEG_KINDS:
            raise ValueError(f"leg kind must be one of {LEG_KINDS}, got {self.kind!r}")
        if (self.kind == "turn") != (self.turn_rate_deg_s != 0.0):
            raise ValueError("a turn leg needs a non-zero turn rate, other legs a zero one")
        if self.kind != "speed_change" and self.acceleration_mps2 != 0.0:
            raise ValueError("only speed_change legs accelerate")

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg, course_deg, speed_mps) of this leg's motion law at times ``t`` (shape (n,)),
        also outside the leg."""
        t = np.asarray(t, dtype=np.float64)
        return GeodesicLegs.from_legs([(self,)]).motion(np.zeros(t.shape, dtype=np.int64), t)

    def end_state(self) -> tuple[float, float, float, float]:
        lat, lon, course, speed = self.state(np.array([self.t_end]))
        return float(lat[0]), float(lon[0]), float(course[0]), float(speed[0])


@dataclass(frozen=True)
class GeodesicLegs:
    """All geodesic trajectories as flat leg arrays (legs of aircraft j: rows ``leg_offset[j] : leg_offset[j + 1]``,
    sorted by time); turn centres, radii and start bearings precomputed. Shapes (n_aircraft,) and (n_legs,)."""

    t_start: np.ndarray
    t_end: np.ndarray
    leg_offset: np.ndarray
    leg_t0: np.ndarray
    leg_t1: np.ndarray
    leg_lat0: np.ndarray
    leg_lon0: np.ndarray
    leg_az0: np.ndarray  # course at the start, deg
    leg_v0: np.ndarray
    leg_acc: np.ndarray
    leg_omega: np.ndarray  # rad/s, > 0 left
    leg_clat: np.ndarray  # turn centre (= start point on other legs)
    leg_clon: np.ndarray
    leg_rho: np.ndarray  # turn radius (0 on other legs)
    leg_beta0: np.ndarray  # bearing of the start point from the centre, deg
    kinds: tuple[str, ...]

    model = "geodesic"

    @property
    def n_aircraft(self) -> int:
        return int(self.t_start.shape[0])

    @classmethod
    def from_legs(cls, legs_per_aircraft: list[tuple[GeodesicLeg, ...]]) -> "GeodesicLegs":
        counts = np.array([len(legs) for legs in legs_per_aircraft], dtype=np.int64)
        if np.any(counts == 0):
            raise ValueError("every aircraft needs at least one leg")
        flat = [leg for legs in legs_per_aircraft for leg in legs]
        col = lambda name: np.array([getattr(leg, name) for leg in flat], dtype=np.float64)  # noqa: E731
        lat0, lon0, az0, v0 = col("lat_deg"), col("lon_deg"), col("course_deg"), col("speed_mps")
        omega = np.radians(col("turn_rate_deg_s"))
        turn = omega != 0.0
        rho = np.zeros(lat0.shape)
        rho[turn] = turn_radius_m(v0[turn], omega[turn], lat0[turn])
        clat, clon, beta0 = lat0.copy(), lon0.copy(), np.zeros(lat0.shape)
        if turn.any():
            lo, la, baz = _GEOD.fwd(lon0[turn], lat0[turn], az0[turn] - 90.0 * np.sign(omega[turn]), rho[turn])
            clat[turn], clon[turn], beta0[turn] = la, lo, baz
        return cls(
            t_start=np.array([legs[0].t_start for legs in legs_per_aircraft], dtype=np.float64),
            t_end=np.array([legs[-1].t_end for legs in legs_per_aircraft], dtype=np.float64),
            leg_offset=np.concatenate([[0], np.cumsum(counts)]),
            leg_t0=col("t_start"),
            leg_t1=col("t_end"),
            leg_lat0=lat0,
            leg_lon0=lon0,
            leg_az0=az0,
            leg_v0=v0,
            leg_acc=col("acceleration_mps2"),
            leg_omega=omega,
            leg_clat=clat,
            leg_clon=clon,
            leg_rho=rho,
            leg_beta0=beta0,
            kinds=tuple(leg.kind for leg in flat),
        )

    def legs(self, j: int) -> tuple[GeodesicLeg, ...]:
        return tuple(
            GeodesicLeg(
                float(self.leg_t0[k]),
                float(self.leg_t1[k]),
                self.kinds[k],
                float(self.leg_lat0[k]),
                float(self.leg_lon0[k]),
                float(self.leg_az0[k]),
                float(self.leg_v0[k]),
                float(self.leg_acc[k]),
                float(np.degrees(self.leg_omega[k])),
            )
            for k in range(int(self.leg_offset[j]), int(self.leg_offset[j + 1]))
        )

    def leg_index(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        return segment_index(self.leg_offset, self.leg_t0, self.leg_t1, aircraft, t)

    def motion(self, aircraft: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg, course_deg, ground speed) of ``aircraft[i]`` at ``t[i]``; shapes (n,)."""
        t = np.asarray(t, dtype=np.float64)
        if t.size == 0:
            e = np.zeros(0)
            return e, e.copy(), e.copy(), e.copy()
        k = self.leg_index(aircraft, t)
        tau = t - self.leg_t0[k]
        omega = self.leg_omega[k]
        turn = omega != 0.0
        v0, acc = self.leg_v0[k], self.leg_acc[k]
        s = v0 * tau + 0.5 * acc * tau * tau
        az = np.where(turn, np.mod(self.leg_beta0[k] - np.degrees(omega) * tau, 360.0), self.leg_az0[k])
        dist = np.where(turn, self.leg_rho[k], s)
        lon, lat, baz = _GEOD.fwd(self.leg_clon[k], self.leg_clat[k], az, dist)
        course = geo.wrap360(np.asarray(baz) + np.where(turn, 90.0 * np.sign(omega), 180.0))
        speed = np.where(turn, v0, v0 + acc * tau)
        return np.asarray(lat), np.asarray(lon), course, speed


def _straight_pieces(
    t: float, length: float, lat: float, lon: float, course: float, speed: float, fleet: FleetConfig, u: np.ndarray
) -> list[GeodesicLeg]:
    """A straight leg of ``length`` s, with a speed change inside when ``u[0] < speed_change_fraction``.

    Speed change: Δv ~ U(speed_change_mps), duration T ~ U(max(T_lo, Δv / a_hi), min(T_hi, Δv / a_lo)) (so that
    a = Δv / T lies in ``acceleration_mps2``), sign at random but kept inside ``speed_mps`` (else flipped, else
    no change), start uniform with at least :data:`SPEED_CHANGE_MARGIN_S` of cruise on either side (else no
    change). ``u``: five U(0, 1) numbers.
    """
    dv = fleet.speed_change_mps[0] + u[1] * (fleet.speed_change_mps[1] - fleet.speed_change_mps[0])
    a_lo, a_hi = fleet.acceleration_mps2
    t_lo = max(fleet.acceleration_duration_s[0], dv / a_hi)
    t_hi = min(fleet.acceleration_duration_s[1], dv / a_lo)
    dur = t_lo + u[2] * (t_hi - t_lo)
    sign = 1.0 if u[3] < 0.5 else -1.0
    v_lo, v_hi = fleet.speed_mps
    if not v_lo <= speed + sign * dv <= v_hi:
        sign = -sign
    room = length - dur - 2.0 * SPEED_CHANGE_MARGIN_S
    if u[0] >= fleet.speed_change_fraction or t_lo > t_hi or room < 0.0 or not v_lo <= speed + sign * dv <= v_hi:
        return [GeodesicLeg(t, t + length, "straight", lat, lon, course, speed)]
    t_a = t + SPEED_CHANGE_MARGIN_S + u[4] * room
    first = GeodesicLeg(t, t_a, "straight", lat, lon, course, speed)
    lat, lon, course, _ = first.end_state()
    change = GeodesicLeg(t_a, t_a + dur, "speed_change", lat, lon, course, speed, sign * dv / dur)
    lat, lon, course, speed = change.end_state()
    return [first, change, GeodesicLeg(t_a + dur, t + length, "straight", lat, lon, course, speed)]


def generate_legs(
    fleet: FleetConfig,
    duration_s: float,
    center: tuple[float, float],
    rng: np.random.Generator,
    rng_speed: np.random.Generator,
) -> tuple[list[tuple[GeodesicLeg, ...]], np.ndarray]:
    """Draw every aircraft's geodesic legs and its (initial) flight level.

    The same flight plan as :func:`simulator.plane_legs.generate_legs`, drawn from ``rng`` in the same order
    (flight time, start, speed, level, start point and candidate waypoints in the plane's area disc, turn
    rates), flown on the ellipsoid: start point and waypoints are the images of the plane points, the
    waypoint is the candidate whose geodesic distance is closest to ``speed · L``, and legs aim along the
    geodesic azimuth towards it. A straight leg may hold a speed change (:func:`_straight_pieces`; its draws
    come from ``rng_speed``, five per straight leg). The speed after a change carries on to the next legs.
    """
    lmin, lmax = fleet.leg_duration_s
    rmin, rmax = np.radians(fleet.turn_rate_deg_s[0]), np.radians(fleet.turn_rate_deg_s[1])
    max_turn_s = np.pi / rmin
    cx, cy = fleet.area_center_m
    rad = fleet.area_radius_m
    out: list[tuple[GeodesicLeg, ...]] = []
    fls = np.empty(fleet.n_aircraft)
    for j in range(fleet.n_aircraft):
        t, t_end, speed, fls[j], (x0, y0) = draw_flight(fleet, duration_s, rng)
        plat, plon = geo.plane_to_geodetic(center, np.array([x0]), np.array([y0]))
        lat, lon = float(plat[0]), float(plon[0])
        course = 0.0
        legs: list[GeodesicLeg] = []
        first = True
        while True:
            u = rng.uniform()
            length = _straight_length(t_end - t, u, lmin, lmax, max_turn_s)
            cand_r = rad * np.sqrt(rng.uniform(size=16))
            cand_a = rng.uniform(0.0, 2.0 * np.pi, size=16)
            wlat, wlon = geo.plane_to_geodetic(center, cx + cand_r * np.cos(cand_a), cy + cand_r * np.sin(cand_a))
            az, _, dist = _GEOD.inv(np.full(16, lon), np.full(16, lat), wlon, wlat)
            best = int(np.argmin(np.abs(np.asarray(dist) - speed * length)))
            bearing = float(np.asarray(az)[best]) % 360.0
            if first:
                course = bearing
                first = False
            else:
                delta = float(_wrap_pi(np.radians(course - bearing)))  # counter-clockwise angle to the bearing
                min_turn = np.radians(fleet.min_turn_deg)
                if abs(delta) < min_turn:
                    delta = min_turn if delta >= 0 else -min_turn
                rate = rng.uniform(rmin, rmax) * (1.0 if delta > 0 else -1.0)
                turn_s = min(delta / rate, t_end - t)
                leg = GeodesicLeg(t, t + turn_s, "turn", lat, lon, course, speed, 0.0, float(np.degrees(rate)))
                legs.append(leg)
                lat, lon, course, _ = leg.end_state()
                t = t + turn_s
                length = _straight_length(t_end - t, u, lmin, lmax, max_turn_s)
            pieces = _straight_pieces(t, length, lat, lon, course, speed, fleet, rng_speed.uniform(size=5))
            legs.extend(pieces)
            lat, lon, course, speed = pieces[-1].end_state()
            t = t + length
            if t >= t_end - 1e-9:
                break
        out.append(tuple(legs))
    return out, fls


def scripted_legs(a: ScriptedAircraft, center: tuple[float, float]) -> tuple[GeodesicLeg, ...]:
    """Geodesic legs of a scripted aircraft: it starts at the image of (x_m, y_m) on the geographic course of the
    grid course ``course_deg`` there (:func:`simulator.geometry.grid_to_true_course`), then flies each
    ``(duration_s, turn_rate_deg_s)`` segment from the end state of the previous one. With ``anchor_s`` set,
    (x_m, y_m) and the course are those at ``anchor_s`` on the first (straight) segment: the start point is
    reached by flying the geodesic back ``speed · (anchor_s − t_start_s)``."""
    plat, plon = geo.plane_to_geodetic(center, np.array([float(a.x_m)]), np.array([float(a.y_m)]))
    course = float(
        geo.grid_to_true_course(
            center, np.array([float(a.x_m)]), np.array([float(a.y_m)]), np.array([float(a.course_deg)])
        )[0]
    )
    lat, lon, speed = float(plat[0]), float(plon[0]), float(a.speed_mps)
    t = float(a.t_start_s)
    if a.anchor_s is not None:
        back = GeodesicLeg(float(a.anchor_s), float(a.anchor_s) + 1.0, "straight", lat, lon, course, speed)
        la, lo, cs, _ = back.state(np.array([t]))
        lat, lon, course = float(la[0]), float(lo[0]), float(cs[0])
    legs = []
    for duration, rate in a.segments:
        kind = "turn" if rate != 0.0 else "straight"
        leg = GeodesicLeg(t, t + float(duration), kind, lat, lon, course, speed, 0.0, float(rate))
        legs.append(leg)
        t = t + float(duration)
        lat, lon, course, speed = leg.end_state()
    return tuple(legs)
