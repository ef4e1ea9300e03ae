"""Plain data types shared by the estimator, the simulator and the recording readers.

Everything here is pure data: frozen dataclasses of numpy arrays and scalars, no I/O.
Column names and units follow ``shared/contract/recording.md``; string columns are numpy
unicode arrays (dtype ``<U…``) with ``""`` for a missing value, numeric columns are float64
with ``nan`` for a missing value.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np

RADAR_CHANNELS: tuple[str, ...] = ("psr", "ssr", "modes")
"""Radar channels; each channel of a radar is its own virtual sensor."""

SECONDARY_CHANNELS: tuple[str, ...] = ("ssr", "modes")
"""Channels whose replies carry a transponder delay (reply mode = channel name)."""

RADAR_TERMS: tuple[str, ...] = (
    "range_bias_m",
    "range_gain",
    "azimuth_bias_deg",
    "eccentricity_sin_deg",
    "eccentricity_cos_deg",
    "time_bias_s",
)
"""The six bias terms of a radar channel, in the order of the state vector (paper eq. 18)."""


class RadarTerm(IntEnum):
    """Column of each radar bias term in a channel's 6-vector θ_c (the order of :data:`RADAR_TERMS`)."""

    RANGE_BIAS = 0
    RANGE_GAIN = 1
    AZIMUTH_BIAS = 2
    ECCENTRICITY_SIN = 3
    ECCENTRICITY_COS = 4
    TIME_BIAS = 5


# --------------------------------------------------------------------------------------------
# Sensor configuration (sensors.json)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelNoise:
    """Prior 1-sigma measurement noise of one radar channel."""

    range_m: float
    azimuth_deg: float


DEFAULT_NOISE: dict[str, ChannelNoise] = {
    "psr": ChannelNoise(range_m=100.0, azimuth_deg=0.1),
    "ssr": ChannelNoise(range_m=70.0, azimuth_deg=0.08),
    "modes": ChannelNoise(range_m=50.0, azimuth_deg=0.06),
}
"""Prior noise used when ``sensors.json`` gives none for a channel."""


@dataclass(frozen=True)
class RadarSite:
    id: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    rotation_period_s: float
    channels: tuple[str, ...]
    noise: dict[str, ChannelNoise] = field(default_factory=dict)
    sac: int | None = None
    sic: int | None = None

    def channel_noise(self, channel: str) -> ChannelNoise:
        return self.noise.get(channel, DEFAULT_NOISE[channel])


@dataclass(frozen=True)
class AdsbSensor:
    id: str
    sac: int | None = None
    sic: int | None = None


@dataclass(frozen=True)
class WamSensor:
    id: str
    sac: int | None = None
    sic: int | None = None
    cell_size_m: float = 20_000.0


@dataclass(frozen=True)
class Atmosphere:
    """What is known of the day's atmosphere, for turning pressure altitude into geometric height.

    ``qnh_hpa``: sea-level pressure (hPa); ``temperature_deviation_k``: temperature offset from the ISA
    profile (K). The defaults are the ISA standard day.
    """

    qnh_hpa: float = 1013.25
    temperature_deviation_k: float = 0.0


ISA = Atmosphere()
"""The ISA standard atmosphere (QNH 1013.25 hPa, no temperature deviation)."""


@dataclass(frozen=True)
class SensorSetup:
    """The sensor configuration of a recording.

    ``projection_center`` is always resolved (the reader fills the default: mean of radar sites).
    ``geoid_undulation_m``: mean height of the geoid above the WGS-84 ellipsoid over the area (metres);
    ``atmosphere``: the day's atmosphere (ISA when ``sensors.json`` gives none).
    """

    projection_center: tuple[float, float]  # (lat_deg, lon_deg)
    radars: tuple[RadarSite, ...] = ()
    adsb: tuple[AdsbSensor, ...] = ()
    wam: tuple[WamSensor, ...] = ()
    date: str | None = None  # "YYYY-MM-DD", UTC day for time-of-day formats (the first day of the data)
    atmosphere: Atmosphere = field(default=ISA, kw_only=True)
    days: int = field(default=1, kw_only=True)  # UTC days from ``date`` the data spans (the time check's window)
    geoid_undulation_m: float = field(default=0.0, kw_only=True)

    def radar(self, sensor_id: str) -> RadarSite:
        for r in self.radars:
            if r.id == sensor_id:
                return r
        raise KeyError(sensor_id)

    @property
    def sensor_ids(self) -> tuple[str, ...]:
        return tuple(s.id for s in (*self.radars, *self.adsb, *self.wam))


# --------------------------------------------------------------------------------------------
# Measurement tables
# --------------------------------------------------------------------------------------------


class _Table:
    """Mixin for column tables: equal-length 1-D arrays, one per dataclass field.

    Optional columns (keyword-only fields defaulting to ``None``) are filled with ``nan`` of the table's
    length when not given.
    """

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):  # type: ignore[arg-type]
            a = getattr(self, f.name)
            if a is None and f.kw_only and n is not None:
                a = np.full(n, np.nan)
                object.__setattr__(self, f.name, a)
            if not isinstance(a, np.ndarray) or a.ndim != 1:
                raise TypeError(f"{type(self).__name__}.{f.name} must be a 1-D numpy array")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"{type(self).__name__}.{f.name} has {a.shape[0]} rows, expected {n}")

    def __len__(self) -> int:
        return int(getattr(self, fields(self)[0].name).shape[0])  # type: ignore[arg-type]

    def take(self, index: np.ndarray):
        """A new table with the rows ``index`` (integer indices or boolean mask)."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})  # type: ignore[arg-type]

    def replace(self, **columns: np.ndarray):
        values = {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]
        values.update(columns)
        return type(self)(**values)

    @classmethod
    def columns(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]

    @classmethod
    def concat(cls, tables: list):
        return cls(**{c: np.concatenate([getattr(t, c) for t in tables]) for c in cls.columns()})


@dataclass(frozen=True)
class RadarPlots(_Table):
    """The ``radar`` table: one row per plot. Shapes: all (n,)."""

    time: np.ndarray  # float64, UTC seconds since the epoch (sensor's own stamp)
    sensor: np.ndarray  # <U, radar id
    channel: np.ndarray  # <U, psr | ssr | modes
    range_m: np.ndarray  # float64, slant range
    azimuth_deg: np.ndarray  # float64, [0, 360)
    flight_level: np.ndarray  # float64, nan where missing (PSR)
    mode3a: np.ndarray  # <U, 4 octal digits or ""
    address: np.ndarray  # <U, 6 hex digits (upper case) or ""
    track: np.ndarray  # <U, association label or ""


@dataclass(frozen=True)
class AdsbReports(_Table):
    """The ``adsb`` table: one row per ADS-B report. Shapes: all (n,)."""

    time: np.ndarray
    sensor: np.ndarray
    address: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    flight_level: np.ndarray
    nacp: np.ndarray  # float64, nan where missing
    track: np.ndarray
    geometric_height_m: np.ndarray = field(default=None, kw_only=True)  # float64, GNSS height above the
    # WGS-84 ellipsoid (CAT021 I140), nan where missing


@dataclass(frozen=True)
class WamReports(_Table):
    """The ``wam`` table: one row per multilateration report. Shapes: all (n,)."""

    time: np.ndarray
    sensor: np.ndarray
    address: np.ndarray
    mode3a: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    flight_level: np.ndarray
    track: np.ndarray
    geometric_height_m: np.ndarray = field(default=None, kw_only=True)  # float64, height above the WGS-84
    # ellipsoid (CAT020 I105), nan where missing


@dataclass(frozen=True)
class Recording:
    """One sensor configuration plus its measurement tables (``None`` where absent)."""

    setup: SensorSetup
    radar: RadarPlots | None = None
    adsb: AdsbReports | None = None
    wam: WamReports | None = None

    def table_counts(self) -> dict[str, int]:
        out = {}
        for name in ("radar", "adsb", "wam"):
            t = getattr(self, name)
            if t is not None and len(t):
                out[name] = len(t)
        return out


def empty_radar_plots() -> RadarPlots:
    f = np.zeros(0, dtype=np.float64)
    s = np.zeros(0, dtype="<U1")
    return RadarPlots(
        time=f, sensor=s, channel=s, range_m=f, azimuth_deg=f, flight_level=f, mode3a=s, address=s, track=s
    )
