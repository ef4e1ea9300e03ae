"""Aircraft trajectories: horizontal legs, vertical profile, and the day's atmosphere, evaluated at any times.

Two horizontal models (``Scenario.legs``):

- ``"geodesic"`` (default, :mod:`simulator.geodesic_legs`): WGS-84 geodesic legs at constant ground speed,
  geodesic legs with a constant along-track acceleration (speed changes), and constant-rate coordinated
  turns (geodesic circles at constant ground speed), evaluated with pyproj ``Geod.fwd``;
- ``"plane"`` (:mod:`simulator.plane_legs`): the former model, lines and circles of the system stereographic
  plane at constant speed and constant flight level, kept for regression tests (bit-for-bit the former
  output; the vertical-profile and speed-change options are not used).

Vertically (:mod:`simulator.vertical`) an aircraft flies a pressure flight level FL(t): level segments and
constant-rate climbs and descents. Its true height above the WGS-84 ellipsoid is
``h(t) = atmosphere.height_m(FL(t) · 30.48 m)`` (:mod:`simulator.atmosphere`); Mode C, Mode S and ADS-B
report FL(t) (quantised), and every sensor measures the true position (lat, lon, h).

What the simulator models and the estimator does not (so that the Monte Carlo can see it):

- straight legs are geodesics, not lines of the estimator's stereographic plane: a geodesic whose chord
  passes at distance d from the plane's centre is bent in the plane with curvature ≈ d / (2R²), so a leg of
  length L bows ≈ d L² / (16 R²) away from the centre (9.2 m for L = 200 km at d = 150 km, a range-bias
  sigma), and the plane's scale factor k = 1 + r² / (4R²) makes a constant ground speed non-uniform along
  the plane line (``paper`` seed 1: 2.4 m RMS, 10 m at most, between the straight legs and the plane
  lines with the same ends flown at constant speed);
- aircraft climb and descend (500–3000 ft/min) with level-offs, and change speed on straight legs
  (0.3–1 m/s² for 20–60 s): pieces a segmentation must cut, which a constant-velocity level model cannot fit;
- Mode C is pressure altitude: on a non-standard day (QNH, temperature deviation, geoid undulation) the
  true height above the ellipsoid differs from FL · 30.48 m by up to hundreds of metres, and the radars
  measure the true geometry;
- turns are flown at constant ground speed and constant bearing rate about a centre on the ellipsoid.

The geometry comes from pyproj (``Geod``, ``proj=cart``, ``proj=sterea``), never from ``estimator.geodesy``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator import geometry as geo
from simulator.atmosphere import METRES_PER_FL, Atmosphere
from simulator.geodesic_legs import GeodesicLeg, GeodesicLegs
from simulator.plane_legs import Leg, PlaneLegs
from simulator.vertical import VerticalProfiles, VerticalSegment

TRAJECTORY_MODELS = ("geodesic", "plane")

__all__ = ["Fleet", "Leg", "GeodesicLeg", "VerticalSegment", "Sample", "TRAJECTORY_MODELS"]


@dataclass(frozen=True)
class Sample:
    """Everything about ``aircraft[i]`` at ``t[i]``; shapes (n,) (``ecef`` (n, 3)). (x, y, vx, vy): system-plane
    position and velocity; (lat, lon): sub-aircraft point; h: true height above the ellipsoid; fl: true
    pressure flight level; (course, speed): geographic course and ground speed (geodesic legs; None on plane
    legs). ``vx``/``vy``/``ecef`` are None when not asked for (:meth:`Fleet.sample`)."""

    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    fl: np.ndarray
    ecef: np.ndarray | None
    course: np.ndarray | None = None
    speed: np.ndarray | None = None


@dataclass(frozen=True)
class Fleet:
    """All aircraft: horizontal legs (one model), vertical profiles, the atmosphere and the plane's centre."""

    center: tuple[float, float]
    horizontal: PlaneLegs | GeodesicLegs
    vertical: VerticalProfiles
    atmosphere: Atmosphere

    @classmethod
    def build(
        cls,
        center: tuple[float, float],
        legs: list[tuple],
        vertical: list[tuple[VerticalSegment, ...]],
        atmosphere: Atmosphere | None = None,
    ) -> "Fleet":
        """From per-aircraft legs (all :class:`Leg` or all :class:`GeodesicLeg`) and vertical profiles; the
        standard day when ``atmosphere`` is None."""
        kinds = {type(g) for legs_j in legs for g in legs_j}
        if kinds == {Leg}:
            horizontal = PlaneLegs.from_legs(legs)
        elif kinds == {GeodesicLeg}:
            horizontal = GeodesicLegs.from_legs(legs)
        else:
            raise ValueError("legs must be all plane legs or all geodesic legs")
        if len(vertical) != horizontal.n_aircraft:
            raise ValueError("one vertical profile per aircraft")
        return cls(
            center=(float(center[0]), float(center[1])),
            horizontal=horizontal,
            vertical=VerticalProfiles.from_segments(vertical),
            atmosphere=Atmosphere() if atmosphere is None else atmosphere,
        )

    @property
    def model(self) -> str:
        return self.horizontal.model

    @property
    def n_aircraft(self) -> int:
        return self.horizontal.n_aircraft

    @property
    def t_start(self) -> np.ndarray:
        return self.horizontal.t_start

    @property
    def t_end(self) -> np.ndarray:
        return self.horizontal.t_end

    def flight_level(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        """True pressure flight level (unquantised); shapes (n,)."""
        return self.vertical.flight_level(aircraft, t)

    def height(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        """True height above the WGS-84 ellipsoid, m; shapes (n,)."""
        return self.atmosphere.height_m(self.flight_level(aircraft, t) * METRES_PER_FL)

    def state(self, aircraft: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """System-plane (x, y, vx, vy); shapes (n,)."""
        s = self.sample(aircraft, t, need_ecef=False)
        return s.x, s.y, s.vx, s.vy

    def geodetic(self, aircraft: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg) of the sub-aircraft point; shapes (n,)."""
        if self.model == "plane":
            x, y, _, _ = self.horizontal.state(aircraft, t)
            return geo.plane_to_geodetic(self.center, x, y)
        lat, lon, _, _ = self.horizontal.motion(aircraft, t)
        return lat, lon

    def ground_velocity(self, aircraft: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) ground velocity, m/s, of the geodesic model; shapes (n,)."""
        if self.model == "plane":
            raise ValueError("ground_velocity is defined for geodesic legs (plane legs have plane velocities)")
        _, _, course, speed = self.horizontal.motion(aircraft, t)
        c = np.radians(course)
        return speed * np.sin(c), speed * np.cos(c)

    def ecef(self, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
        """ECEF (n, 3) of the true positions (the radars' geometry)."""
        h = self.height(aircraft, t)
        if self.model == "plane":
            x, y, _, _ = self.horizontal.state(aircraft, t)
            return geo.plane_to_ecef(self.center, x, y, h)
        lat, lon, _, _ = self.horizontal.motion(aircraft, t)
        return geo.geodetic_to_ecef_many(lat, lon, h)

    def sample(self, aircraft: np.ndarray, t: np.ndarray, need_ecef: bool = True, need_velocity: bool = True) -> Sample:
        """:class:`Sample` of ``aircraft[i]`` at ``t[i]`` (plane velocity of geodesic legs:
        :func:`simulator.geometry.plane_velocity`; :meth:`plane_velocity` adds it to a subset later)."""
        aircraft = np.asarray(aircraft, dtype=np.int64)
        t = np.asarray(t, dtype=np.float64)
        fl = self.flight_level(aircraft, t)
        h = self.atmosphere.height_m(fl * METRES_PER_FL)
        if self.model == "plane":
            x, y, vx, vy = self.horizontal.state(aircraft, t)
            ecef = geo.plane_to_ecef(self.center, x, y, h) if need_ecef else None
            lat, lon = geo.plane_to_geodetic(self.center, x, y)
        else:
            lat, lon, course, speed = self.horizontal.motion(aircraft, t)
            x, y = geo.geodetic_to_plane(self.center, lat, lon)
            vx, vy = geo.plane_velocity(self.center, lat, lon, course, speed) if need_velocity else (None, None)
            ecef = geo.geodetic_to_ecef_many(lat, lon, h) if need_ecef else None
            return Sample(x=x, y=y, vx=vx, vy=vy, lat=lat, lon=lon, h=h, fl=fl, ecef=ecef, course=course, speed=speed)
        return Sample(x=x, y=y, vx=vx, vy=vy, lat=lat, lon=lon, h=h, fl=fl, ecef=ecef)

    def plane_velocity(self, s: Sample, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plane velocity (vx, vy) of the rows ``index`` of a sample (taken with or without velocities)."""
        if s.vx is not None:
            return s.vx[index], s.vy[index]
        return geo.plane_velocity(self.center, s.lat[index], s.lon[index], s.course[index], s.speed[index])

    def legs(self, j: int) -> tuple:
        return self.horizontal.legs(j)
