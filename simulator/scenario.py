"""Scenario configuration of the simulator: radars, their channels' true errors, and the fleet.

A :class:`Scenario` is plain frozen data. Everything random (trajectories, transponder delays,
detections, noise) is drawn by :func:`simulator.simulate` from the seed; everything fixed (sites,
true bias terms, noise levels, coverage) is given here.

Error model of a radar channel (``shared/contract/recording.md``, paper eq. 1 and 3), for the k-th
plot of aircraft j with ideal slant range ``R_id``, ideal azimuth ``θ_id`` and detection time ``t_id``::

    range   = (1 + range_gain) R_id + range_bias_m + delay_j(reply mode) + n_R,   n_R ~ N(0, range_noise_m²)
    azimuth = θ_id + azimuth_bias_deg + eccentricity_sin_deg sin θ_id + eccentricity_cos_deg cos θ_id + n_θ
    time    = t_id + time_bias_s

The reply mode is the channel (``ssr`` or ``modes``); ``psr`` has no delay. The channel time biases given
here are shifted by the simulator to the contract's time reference (below); the truth records the shifted
values.

Trajectories (``Scenario.legs``, :mod:`simulator.trajectories`): ``"geodesic"`` (default; WGS-84 geodesic
legs, turns, speed changes and climbs as drawn by :class:`FleetConfig`) or ``"plane"`` (the former plane
lines and circles at constant speed and flight level, for regression tests). Heights: ``atmosphere``
(:class:`simulator.atmosphere.Atmosphere`, default the standard day, h = FL · 30.48 m), or with
``random_day`` a day drawn from the seed (:func:`simulator.atmosphere.random_day`).

Optional sections of :class:`Scenario`: ``adsb`` (:class:`AdsbConfig`, error model in
:mod:`simulator.adsb`), ``wam`` (:class:`WamConfig`, :mod:`simulator.wam`), ``scripted`` (aircraft with
explicit trajectories, :class:`ScriptedAircraft`), ``association`` (reused Mode 3/A codes and squawk
changes, :class:`AssociationConfig`) and ``clutter_per_scan`` (false PSR plots, :func:`simulator.radar.clutter`).

Time reference (contract): with ADS-B every configured time bias (radar channels, ADS-B per aircraft, WAM)
is shifted by the mean ADS-B latency over the equipped aircraft, so that the recorded ADS-B fleet mean is
exactly zero; without ADS-B by the mean over the radar channels (WAM included in the shift).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator.types import DEFAULT_NOISE, RADAR_CHANNELS, ChannelNoise
from simulator.atmosphere import Atmosphere


@dataclass(frozen=True)
class ChannelConfig:
    """One channel (virtual sensor) of a radar: true error terms, noise, coverage.

    ``prior_noise`` is what goes into ``sensors.json`` (the nominal noise the user would declare);
    ``None`` means the contract default :data:`estimator.types.DEFAULT_NOISE`.
    """

    channel: str  # psr | ssr | modes
    range_noise_m: float
    azimuth_noise_deg: float
    max_range_m: float
    detection_probability: float = 1.0
    range_bias_m: float = 0.0
    range_gain: float = 0.0
    azimuth_bias_deg: float = 0.0
    eccentricity_sin_deg: float = 0.0
    eccentricity_cos_deg: float = 0.0
    time_bias_s: float = 0.0
    prior_noise: ChannelNoise | None = None

    def __post_init__(self) -> None:
        if self.channel not in RADAR_CHANNELS:
            raise ValueError(f"channel must be one of {RADAR_CHANNELS}, got {self.channel!r}")
        if not 0.0 <= self.detection_probability <= 1.0:
            raise ValueError(f"detection_probability must be in [0, 1], got {self.detection_probability}")
        if self.range_noise_m < 0 or self.azimuth_noise_deg < 0:
            raise ValueError("noise sigmas must be >= 0")
        if self.max_range_m <= 0:
            raise ValueError("max_range_m must be > 0")

    @property
    def declared_noise(self) -> ChannelNoise:
        return self.prior_noise if self.prior_noise is not None else DEFAULT_NOISE[self.channel]


@dataclass(frozen=True)
class RadarConfig:
    """A rotating radar.

    The antenna turns clockwise at ``360 / rotation_period_s`` deg/s; its azimuth at scenario time
    ``t`` (seconds since the scenario start) is ``(phase_deg + 360 t / rotation_period_s) mod 360``.
    No plot is made above ``max_elevation_deg`` (cone of silence) or below the 4/3-earth radar horizon.
    """

    id: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    rotation_period_s: float
    channels: tuple[ChannelConfig, ...]
    phase_deg: float = 0.0
    max_elevation_deg: float = 45.0
    sac: int | None = None
    sic: int | None = None

    def __post_init__(self) -> None:
        names = [c.channel for c in self.channels]
        if not names:
            raise ValueError(f"radar {self.id}: no channels")
        if len(set(names)) != len(names):
            raise ValueError(f"radar {self.id}: duplicate channels {names}")
        if self.rotation_period_s <= 0:
            raise ValueError(f"radar {self.id}: rotation_period_s must be > 0")

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(c.channel for c in self.channels)

    def channel(self, name: str) -> ChannelConfig:
        for c in self.channels:
            if c.channel == name:
                return c
        raise KeyError(f"radar {self.id} has no channel {name!r}")


@dataclass(frozen=True)
class FleetConfig:
    """How the random fleet is drawn (all ranges are uniform ``(low, high)``).

    Each aircraft: Mode S with an exact share ``modes_fraction`` of the fleet (rounded), otherwise
    Mode A/C only; starts at ``speed_mps`` and a cruising ``flight_level``; lives ``flight_duration_s``
    inside the scenario window; flies straight legs of ``leg_duration_s`` joined by coordinated turns at
    ``turn_rate_deg_s``. Leg end points aim at random waypoints in the disc of radius ``area_radius_m``
    around ``area_center_m`` (stereographic plane). Transponder delays are N(0, transponder_sigma_m²),
    then shifted to zero fleet mean per reply mode.

    Geodesic legs only (``Scenario.legs = "geodesic"``; plane legs keep constant speed and level):
    an exact share ``climb_fraction`` (rounded) of the random fleet climbs or descends
    (:mod:`simulator.vertical`, rates ``vertical_rate_fpm``); each straight leg holds, with probability
    ``speed_change_fraction``, a speed change of ``speed_change_mps`` at an along-track acceleration in
    ``acceleration_mps2`` lasting ``acceleration_duration_s`` (:mod:`simulator.geodesic_legs`).
    """

    n_aircraft: int
    modes_fraction: float = 0.5
    speed_mps: tuple[float, float] = (120.0, 250.0)
    turn_rate_deg_s: tuple[float, float] = (1.0, 3.0)
    leg_duration_s: tuple[float, float] = (180.0, 900.0)
    flight_duration_s: tuple[float, float] = (1200.0, 3600.0)
    flight_level: tuple[float, float] = (100.0, 390.0)
    area_radius_m: float = 180_000.0
    area_center_m: tuple[float, float] = (0.0, 0.0)
    min_turn_deg: float = 15.0
    transponder_sigma_m: float = 30.0
    climb_fraction: float = 0.4
    vertical_rate_fpm: tuple[float, float] = (500.0, 3000.0)
    speed_change_fraction: float = 0.25
    speed_change_mps: tuple[float, float] = (10.0, 40.0)
    acceleration_mps2: tuple[float, float] = (0.3, 1.0)
    acceleration_duration_s: tuple[float, float] = (20.0, 60.0)

    def __post_init__(self) -> None:
        if self.n_aircraft < 1:
            raise ValueError("n_aircraft must be >= 1")
        for name in ("modes_fraction", "climb_fraction", "speed_change_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        for name in (
            "speed_mps",
            "turn_rate_deg_s",
            "leg_duration_s",
            "flight_duration_s",
            "flight_level",
            "vertical_rate_fpm",
            "speed_change_mps",
            "acceleration_mps2",
            "acceleration_duration_s",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must satisfy 0 < low <= high, got {(lo, hi)}")
        if self.flight_duration_s[0] < self.leg_duration_s[0]:
            raise ValueError("flight_duration_s low must be >= leg_duration_s low")
        a_lo, a_hi = self.acceleration_mps2
        d_lo, d_hi = self.speed_change_mps
        t_lo, t_hi = self.acceleration_duration_s
        if any(max(t_lo, dv / a_hi) > min(t_hi, dv / a_lo) for dv in (d_lo, d_hi)):
            raise ValueError(
                "speed_change_mps, acceleration_mps2 and acceleration_duration_s admit no speed change "
                "at both ends of speed_change_mps"
            )


@dataclass(frozen=True)
class Scenario:
    """A complete simulation set-up.

    ``start_time_s``: UTC seconds since the UNIX epoch of the scenario start (an integer number of
    seconds keeps time arithmetic exact); all truth times are seconds since this instant.
    """

    name: str
    projection_center: tuple[float, float]  # (lat_deg, lon_deg) of the system stereographic plane
    start_time_s: float
    duration_s: float
    radars: tuple[RadarConfig, ...]
    fleet: FleetConfig
    date: str | None = None
    adsb: AdsbConfig | None = None
    wam: WamConfig | None = None
    scripted: tuple[ScriptedAircraft, ...] = ()
    association: AssociationConfig | None = None
    clutter_per_scan: float = 0.0  # mean number of false plots per scan of each PSR channel (Poisson)
    legs: str = "geodesic"  # "geodesic" | "plane" (module docstring)
    atmosphere: Atmosphere = Atmosphere()
    random_day: bool = False  # draw the atmosphere from the seed (simulator.atmosphere.random_day)
    geometric_heights: bool = False  # ADS-B and WAM reports carry geometric_height_m (GeometricHeightConfig)
    geometric_height: "GeometricHeightConfig" = field(default_factory=lambda: GeometricHeightConfig())

    def __post_init__(self) -> None:
        if self.legs not in ("geodesic", "plane"):
            raise ValueError(f"legs must be 'geodesic' or 'plane', got {self.legs!r}")
        if not isinstance(self.atmosphere, Atmosphere):
            raise TypeError("atmosphere must be an Atmosphere")
        ids = [r.id for r in self.radars]
        if self.adsb is not None:
            ids.append(self.adsb.id)
        if self.wam is not None:
            ids.append(self.wam.id)
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate sensor ids {ids}")
        if not self.radars:
            raise ValueError("a scenario needs at least one radar")
        if self.duration_s < self.fleet.flight_duration_s[0]:
            raise ValueError("duration_s shorter than the shortest flight")
        if self.adsb is not None and not isinstance(self.adsb, AdsbConfig):
            raise TypeError("adsb must be an AdsbConfig")
        if self.wam is not None and not isinstance(self.wam, WamConfig):
            raise TypeError("wam must be a WamConfig")
        if self.clutter_per_scan < 0:
            raise ValueError("clutter_per_scan must be >= 0")
        for k, a in enumerate(self.scripted):
            if a.t_start_s < 0 or a.t_end_s > self.duration_s + 1e-9:
                raise ValueError(f"scripted[{k}] flies outside the scenario window [0, {self.duration_s}] s")

    @property
    def channels(self) -> list[tuple[str, str]]:
        """(sensor, channel) of every radar channel, in configuration order."""
        return [(r.id, c.channel) for r in self.radars for c in r.channels]


@dataclass(frozen=True)
class GeometricHeightConfig:
    """Geometric heights (above the WGS-84 ellipsoid) of ADS-B (CAT021 I140) and WAM (CAT020 I105) reports,
    when ``Scenario.geometric_heights``.

    ADS-B: a share ``adsb_fraction`` of the equipped aircraft (rounded, drawn per seed) reports its GNSS
    height, the true height plus a per-aircraft offset ~ N(0, ``adsb_aircraft_sigma_m``²) (slow GNSS vertical
    error over a flight) plus white noise ~ N(0, ``adsb_sigma_m``²) per report (total ≈ 10 m); the others
    report none. WAM: every report, true height plus white noise ~ N(0, ``wam_sigma_m``²).
    """

    adsb_fraction: float = 0.9
    adsb_sigma_m: float = 9.0
    adsb_aircraft_sigma_m: float = 4.0
    wam_sigma_m: float = 30.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.adsb_fraction <= 1.0:
            raise ValueError("geometric_height: adsb_fraction must be in [0, 1]")
        if min(self.adsb_sigma_m, self.adsb_aircraft_sigma_m, self.wam_sigma_m) < 0:
            raise ValueError("geometric_height: sigmas must be >= 0")


NACP_BOUND_95_M: dict[int, float] = {7: 185.2, 8: 92.6, 9: 30.0, 10: 10.0, 11: 3.0}
"""Horizontal 95% containment bound (EPU) of each ADS-B navigation accuracy category NACp, metres."""

RAYLEIGH_95 = float(np.sqrt(2.0 * np.log(20.0)))
"""95% radius of a circular Gaussian in units of its per-axis sigma: P(r ≤ kσ) = 1 − exp(−k²/2) = 0.95,
k = sqrt(2 ln 20) ≈ 2.4477. Per-axis ADS-B noise sigma = NACp bound / k."""


@dataclass(frozen=True)
class AdsbConfig:
    """The ADS-B ground network (one virtual sensor, contract id e.g. ``"ADSB"``).

    Equipped aircraft: an exact share ``equipped_fraction`` (rounded) of the Mode S fleet. Each broadcasts
    every ``period_s``; a report reaches the ground with probability ``detection_probability`` when the
    aircraft is within ``coverage_radius_m`` of ``coverage_center_m`` on the system plane (the union of the
    ground stations' coverage). Per aircraft: NACp drawn from ``nacp_values`` with ``nacp_probabilities``;
    latency (time bias) ~ N(time_bias_mean_s, time_bias_sigma_s²), except ``ceil(outlier_fraction · n)``
    aircraft (at least one when the fraction is > 0) with U(outlier_time_bias_s). Latencies are given
    here against GPS time; the simulator shifts them (and every other time bias) to zero fleet mean.
    """

    id: str = "ADSB"
    sac: int | None = None
    sic: int | None = None
    equipped_fraction: float = 0.9
    period_s: float = 1.0
    detection_probability: float = 0.95
    coverage_radius_m: float = 350_000.0
    coverage_center_m: tuple[float, float] = (0.0, 0.0)
    nacp_values: tuple[int, ...] = (8, 9, 10)
    nacp_probabilities: tuple[float, ...] = (0.2, 0.5, 0.3)
    time_bias_mean_s: float = 0.2
    time_bias_sigma_s: float = 0.1
    outlier_fraction: float = 0.05
    outlier_time_bias_s: tuple[float, float] = (0.8, 1.3)

    def __post_init__(self) -> None:
        if not 0.0 < self.equipped_fraction <= 1.0:
            raise ValueError("adsb: equipped_fraction must be in (0, 1]")
        if self.period_s <= 0 or self.coverage_radius_m <= 0:
            raise ValueError("adsb: period_s and coverage_radius_m must be > 0")
        if not 0.0 <= self.detection_probability <= 1.0:
            raise ValueError("adsb: detection_probability must be in [0, 1]")
        if len(self.nacp_values) != len(self.nacp_probabilities) or not self.nacp_values:
            raise ValueError("adsb: nacp_values and nacp_probabilities must have the same, non-zero length")
        if any(v not in NACP_BOUND_95_M for v in self.nacp_values):
            raise ValueError(f"adsb: nacp_values must be among {sorted(NACP_BOUND_95_M)}")
        if abs(sum(self.nacp_probabilities) - 1.0) > 1e-9 or min(self.nacp_probabilities) < 0:
            raise ValueError("adsb: nacp_probabilities must be >= 0 and sum to 1")
        if not 0.0 <= self.outlier_fraction <= 1.0 or self.time_bias_sigma_s < 0:
            raise ValueError("adsb: outlier_fraction must be in [0, 1] and time_bias_sigma_s >= 0")


@dataclass(frozen=True)
class WamBump:
    """A broad Gaussian bump of the WAM bias field: adds ``(x_amp_m, y_amp_m) · exp(−r² / (2 sigma_m²))``,
    r = distance of the plane point from ``(x_m, y_m)``."""

    x_m: float
    y_m: float
    sigma_m: float
    x_amp_m: float
    y_amp_m: float


@dataclass(frozen=True)
class WamConfig:
    """A wide-area multilateration system (one virtual sensor).

    Coverage: the disc of ``radius_m`` around ``center_m`` (system plane). Every aircraft inside is
    reported every ``period_s`` with probability ``detection_probability`` (address for Mode S, Mode 3/A
    for all). Error model (:mod:`simulator.wam`)::

        (x, y) = p_id(time − time_bias_s) + b(p_id) + σ(d) (ε_x, ε_y),
        b(p) = (Σ_k x_poly[k] m_k(u, v), Σ_k y_poly[k] m_k(u, v)) + Σ_bumps (x_amp, y_amp) exp(−|p − c|² / 2s²)

    with monomials ``m = (1, u, v, u², u v, v²)`` of ``u = (x − cx) / radius_m``, ``v = (y − cy) / radius_m``,
    and ``σ(d) = noise_centre_m + (noise_edge_m − noise_centre_m) · min(d / radius_m, 1)²``, d = distance of
    the true position from the centre. ``time_bias_s`` is given against GPS time (shifted by the simulator).
    """

    id: str = "WAM"
    sac: int | None = None
    sic: int | None = None
    cell_size_m: float = 20_000.0
    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 100_000.0
    period_s: float = 1.0
    detection_probability: float = 0.9
    time_bias_s: float = 0.15
    noise_centre_m: float = 15.0
    noise_edge_m: float = 40.0
    x_poly: tuple[float, ...] = (8.0, 6.0, -4.0, 3.0, -2.0, 1.5)
    y_poly: tuple[float, ...] = (-5.0, 3.0, 7.0, -2.0, 2.5, -3.0)
    bumps: tuple[WamBump, ...] = ()

    def __post_init__(self) -> None:
        if self.cell_size_m <= 0 or self.radius_m <= 0 or self.period_s <= 0:
            raise ValueError("wam: cell_size_m, radius_m and period_s must be > 0")
        if not 0.0 <= self.detection_probability <= 1.0:
            raise ValueError("wam: detection_probability must be in [0, 1]")
        if self.noise_centre_m < 0 or self.noise_edge_m < 0:
            raise ValueError("wam: noise sigmas must be >= 0")
        if len(self.x_poly) != 6 or len(self.y_poly) != 6:
            raise ValueError("wam: x_poly and y_poly take 6 coefficients (1, u, v, u², uv, v²)")


@dataclass(frozen=True)
class ScriptedAircraft:
    """An aircraft with an explicit trajectory, appended to the random fleet (labels after it).

    Starts at ``t_start_s`` at plane point (x_m, y_m) flying ``course_deg`` (clockwise from grid north,
    i.e. the plane's +y axis) at ``speed_mps``, then flies ``segments``: ``(duration_s, turn_rate_deg_s)``
    each (0 = straight, > 0 = left turn). With ``anchor_s`` set, (x_m, y_m) and ``course_deg`` are the
    position and course at the time ``anchor_s`` on the first segment, which must then be straight (the
    aircraft passes that point at that time whatever the trajectory model). On geodesic legs the course
    is converted to the geographic course of that plane direction at that point and the segments are
    flown on the ellipsoid (:func:`simulator.geodesic_legs.scripted_legs`); the flight level stays
    constant. ``transponder``: ``"modes"`` or ``"ssr"`` (Mode A/C only);
    ``mode3a``: 4 octal digits, or ``None`` for a unique code drawn by the simulator. ``tag`` names the
    case (e.g. ``"crossing"``) and is kept in the truth.
    """

    t_start_s: float
    x_m: float
    y_m: float
    speed_mps: float
    course_deg: float
    flight_level: float
    segments: tuple[tuple[float, float], ...]
    transponder: str = "ssr"
    mode3a: str | None = None
    tag: str = ""
    anchor_s: float | None = None

    def __post_init__(self) -> None:
        if self.anchor_s is not None:
            d0, r0 = self.segments[0] if self.segments else (0.0, 0.0)
            if r0 != 0.0 or not self.t_start_s <= self.anchor_s <= self.t_start_s + d0:
                raise ValueError("scripted aircraft: anchor_s must lie on a straight first segment")
        if self.transponder not in ("modes", "ssr"):
            raise ValueError(f"scripted aircraft: transponder must be 'modes' or 'ssr', got {self.transponder!r}")
        if not self.segments or any(d <= 0 for d, _ in self.segments):
            raise ValueError("scripted aircraft: segments need positive durations")
        if self.mode3a is not None and (len(self.mode3a) != 4 or set(self.mode3a) - set("01234567")):
            raise ValueError(f"scripted aircraft: mode3a must be 4 octal digits, got {self.mode3a!r}")
        if self.speed_mps <= 0:
            raise ValueError("scripted aircraft: speed_mps must be > 0")

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + sum(d for d, _ in self.segments)


@dataclass(frozen=True)
class AssociationConfig:
    """Hard identity cases drawn on the random fleet (scripted aircraft keep their own codes).

    ``reused_codes``: ``(code, count)`` pairs — ``count`` Mode A/C aircraft of the random fleet squawk
    ``code`` (e.g. 7000, 2000) instead of a unique code; they are drawn among the Mode A/C aircraft
    airborne at the instant when most of them are, so that they fly at once. ``squawk_changes``: that many
    further aircraft (Mode A/C first) change to a new unique code at a time drawn uniformly in the middle
    60% of their flight; plots whose true time is at or after the change carry the new code.
    """

    reused_codes: tuple[tuple[str, int], ...] = (("7000", 3), ("2000", 2))
    squawk_changes: int = 3

    def __post_init__(self) -> None:
        for code, count in self.reused_codes:
            if len(code) != 4 or set(code) - set("01234567") or count < 1:
                raise ValueError(f"association: bad reused code entry {(code, count)!r}")
        if self.squawk_changes < 0:
            raise ValueError("association: squawk_changes must be >= 0")
