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
here are shifted by the simulator so that their mean over all radar channels is zero (the contract's
convention without ADS-B); the truth records the shifted values.

The optional ``adsb`` and ``wam`` sections of :class:`Scenario` are reserved for ADS-B and WAM sensors
(``None``: absent).
"""

from __future__ import annotations

from dataclasses import dataclass

from estimator.types import DEFAULT_NOISE, RADAR_CHANNELS, ChannelNoise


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
    Mode A/C only; constant speed and constant height ``flight_level * 30.48`` m above the ellipsoid;
    lives ``flight_duration_s`` inside the scenario window; flies straight legs of ``leg_duration_s``
    joined by coordinated turns at ``turn_rate_deg_s``. Leg end points aim at random waypoints in
    the disc of radius ``area_radius_m`` around ``area_center_m`` (stereographic plane).
    Transponder delays are N(0, transponder_sigma_m²), then shifted to zero fleet mean per reply mode.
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

    def __post_init__(self) -> None:
        if self.n_aircraft < 1:
            raise ValueError("n_aircraft must be >= 1")
        if not 0.0 <= self.modes_fraction <= 1.0:
            raise ValueError("modes_fraction must be in [0, 1]")
        for name in ("speed_mps", "turn_rate_deg_s", "leg_duration_s", "flight_duration_s", "flight_level"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must satisfy 0 < low <= high, got {(lo, hi)}")
        if self.flight_duration_s[0] < self.leg_duration_s[0]:
            raise ValueError("flight_duration_s low must be >= leg_duration_s low")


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
    adsb: object | None = None  # reserved: ADS-B section
    wam: object | None = None  # reserved: WAM section

    def __post_init__(self) -> None:
        ids = [r.id for r in self.radars]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate radar ids {ids}")
        if self.duration_s < self.fleet.flight_duration_s[0]:
            raise ValueError("duration_s shorter than the shortest flight")
        if self.adsb is not None or self.wam is not None:
            raise NotImplementedError("ADS-B and WAM simulation are not available yet")

    @property
    def channels(self) -> list[tuple[str, str]]:
        """(sensor, channel) of every radar channel, in configuration order."""
        return [(r.id, c.channel) for r in self.radars for c in r.channels]
