"""Pressure altitude (what Mode C, Mode S and ADS-B barometric altitude report) → true height above WGS-84.

An altimeter set to 1013.25 hPa shows the *pressure altitude* H_p: the height at which the ICAO standard
atmosphere (ISA, ICAO Doc 7488; identical to the US Standard Atmosphere 1976 below 32 km) has the pressure
the aircraft measures. Flight level FL = H_p / 100 ft, so ``H_p = FL · 30.48 m``. On a real day the aircraft
flying FL350 is not 10 668 m above anything: how high it is depends on the sea-level pressure and the
temperature of the air column below it.

Constants: g₀ = 9.80665 m/s², R = 287.05287 J/(kg K), T₀ = 288.15 K, p₀ = 1013.25 hPa, lapse rate
L = 0.0065 K/m up to the tropopause at H₁₁ = 11 000 geopotential metres, T₁₁ = T₀ − L H₁₁ = 216.65 K
(isothermal above, to 20 km), r₀ = 6 356 766 m (the ISA's earth radius for geopotential heights).

ISA pressure at pressure altitude H_p (geopotential metres)::

    p(H_p) = p₀ (1 − L H_p / T₀)^(g₀ / (R L))               H_p ≤ H₁₁
    p(H_p) = p₁₁ exp(−g₀ (H_p − H₁₁) / (R T₁₁))             H_p > H₁₁,   p₁₁ = p(H₁₁) = 226.32 hPa

The day (:class:`Atmosphere`): pressure ``qnh_hpa`` at mean sea level (the geoid), temperature
T(H) = T_ISA(H) + ΔT at every geopotential height H (ISA lapse rate, tropopause at H₁₁). The hydrostatic
equation dp/dH = −g₀ p / (R T(H)) integrated upwards from (H = 0, p = QNH) gives the hypsometric relation::

    p_day(H) = QNH (1 − L H / (T₀ + ΔT))^(g₀ / (R L))                   H ≤ H₁₁
    p_day(H) = p_day,11 exp(−g₀ (H − H₁₁) / (R (T₁₁ + ΔT)))             H > H₁₁

and the aircraft at pressure altitude H_p flies at the geopotential height H where p_day(H) = p(H_p)::

    H = (T₀ + ΔT) / L · [1 − (1 − L H_p / T₀) (p₀ / QNH)^(R L / g₀)]    p(H_p) ≥ p_day,11 (H_p ≤ H₁₁)
    H = H₁₁ + R (T₁₁ + ΔT) / g₀ · ln(p_day,11 / p(H_p))                 p(H_p) < p_day,11

(with QNH = p₀ the first line is H = H_p (T₀ + ΔT) / T₀: the altimeter's temperature error, 4 % of the
height per 11.5 K). Geopotential → geometric height above the geoid, then above the ellipsoid with the
geoid undulation N::

    z = r₀ H / (r₀ − H),        h = z + N

Default day. ``Atmosphere()`` (QNH 1013.25 hPa, ΔT = 0 K, N = 0 m) is taken as the *convention*
h = H_p (:attr:`Atmosphere.standard`): the aircraft is where the estimator assumes (the recording contract
reads flight level × 30.48 m as height above the ellipsoid), and the simulator then reproduces its former
behaviour exactly. Every other day goes through the physical chain above, in which even ISA conditions put
an aircraft z − H = H² / (r₀ − H) higher than H_p (15.7 m at FL330): comparing a non-standard day with the
default therefore includes that geopotential term. "QNH" here is the day's pressure at mean sea level
(strictly, QNH reduces the station pressure with ISA temperatures; the difference is of second order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G0 = 9.80665
"""Standard gravity, m/s²."""
R_AIR = 287.05287
"""Specific gas constant of dry air, J/(kg K)."""
T0_K = 288.15
P0_HPA = 1013.25
LAPSE_K_PER_M = 0.0065
H_TROPOPAUSE_M = 11_000.0
T_TROPOPAUSE_K = T0_K - LAPSE_K_PER_M * H_TROPOPAUSE_M
EARTH_RADIUS_GEOPOTENTIAL_M = 6_356_766.0
METRES_PER_FL = 30.48
"""One flight level (100 ft) in metres."""

_EXP = G0 / (R_AIR * LAPSE_K_PER_M)  # 5.25588


def isa_pressure_hpa(pressure_altitude_m) -> np.ndarray:
    """ISA pressure (hPa) at pressure altitudes (geopotential m; any shape), troposphere and lower stratosphere."""
    hp = np.asarray(pressure_altitude_m, dtype=np.float64)
    tropo = P0_HPA * np.power(np.maximum(1.0 - LAPSE_K_PER_M * np.minimum(hp, H_TROPOPAUSE_M) / T0_K, 0.0), _EXP)
    p11 = P0_HPA * (1.0 - LAPSE_K_PER_M * H_TROPOPAUSE_M / T0_K) ** _EXP
    strato = p11 * np.exp(-G0 * (hp - H_TROPOPAUSE_M) / (R_AIR * T_TROPOPAUSE_K))
    return np.where(hp <= H_TROPOPAUSE_M, tropo, strato)


def geopotential_height_m(
    pressure_altitude_m, qnh_hpa: float = P0_HPA, temperature_deviation_k: float = 0.0
) -> np.ndarray:
    """Geopotential height H (m above mean sea level) of the pressure level p(H_p) on a day with sea-level
    pressure ``qnh_hpa`` and temperature deviation ``temperature_deviation_k`` (module docstring); any shape."""
    hp = np.asarray(pressure_altitude_m, dtype=np.float64)
    dt = float(temperature_deviation_k)
    ratio = (P0_HPA / float(qnh_hpa)) ** (1.0 / _EXP)  # (p₀ / QNH)^(R L / g₀)
    p = isa_pressure_hpa(hp)
    p_day11 = float(qnh_hpa) * (1.0 - LAPSE_K_PER_M * H_TROPOPAUSE_M / (T0_K + dt)) ** _EXP
    below = p >= p_day11
    # troposphere of the day: the closed form through the ISA troposphere (exact for H_p ≤ H₁₁)
    x = np.where(
        hp <= H_TROPOPAUSE_M,
        1.0 - LAPSE_K_PER_M * np.minimum(hp, H_TROPOPAUSE_M) / T0_K,
        np.power(np.maximum(p, 1e-300) / P0_HPA, 1.0 / _EXP),
    )
    h_tropo = (T0_K + dt) / LAPSE_K_PER_M * (1.0 - x * ratio)
    h_strato = H_TROPOPAUSE_M + R_AIR * (T_TROPOPAUSE_K + dt) / G0 * np.log(p_day11 / np.maximum(p, 1e-300))
    return np.where(below, h_tropo, h_strato)


def geometric_height_m(geopotential_m) -> np.ndarray:
    """Geometric height above mean sea level of geopotential heights: z = r₀ H / (r₀ − H)."""
    h = np.asarray(geopotential_m, dtype=np.float64)
    return EARTH_RADIUS_GEOPOTENTIAL_M * h / (EARTH_RADIUS_GEOPOTENTIAL_M - h)


@dataclass(frozen=True)
class Atmosphere:
    """The day's atmosphere (module docstring): sea-level pressure (hPa), uniform temperature deviation from
    ISA (K), geoid undulation (m, geoid above the WGS-84 ellipsoid). The default is the convention h = H_p."""

    qnh_hpa: float = P0_HPA
    temperature_deviation_k: float = 0.0
    geoid_undulation_m: float = 0.0

    def __post_init__(self) -> None:
        if not 900.0 <= self.qnh_hpa <= 1100.0:
            raise ValueError(f"atmosphere: qnh_hpa must be in [900, 1100] hPa, got {self.qnh_hpa}")
        if not -60.0 <= self.temperature_deviation_k <= 60.0:
            raise ValueError(
                f"atmosphere: temperature_deviation_k must be in [-60, 60] K, got {self.temperature_deviation_k}"
            )
        if not -150.0 <= self.geoid_undulation_m <= 150.0:
            raise ValueError(f"atmosphere: geoid_undulation_m must be in [-150, 150] m, got {self.geoid_undulation_m}")

    @property
    def standard(self) -> bool:
        """True for the default day (1013.25 hPa, 0 K, 0 m), where heights follow the convention h = H_p."""
        return self.qnh_hpa == P0_HPA and self.temperature_deviation_k == 0.0 and self.geoid_undulation_m == 0.0

    def height_m(self, pressure_altitude_m) -> np.ndarray:
        """True height above the WGS-84 ellipsoid (m) of aircraft at pressure altitudes ``pressure_altitude_m``
        (= FL · 30.48 m; any shape): H_p itself on the standard day, else ``z(H(H_p)) + N``."""
        hp = np.asarray(pressure_altitude_m, dtype=np.float64)
        if self.standard:
            return hp
        return (
            geometric_height_m(geopotential_height_m(hp, self.qnh_hpa, self.temperature_deviation_k))
            + self.geoid_undulation_m
        )

    def height_of_flight_level(self, flight_level) -> np.ndarray:
        """:meth:`height_m` of flight levels (FL · 30.48 m)."""
        return self.height_m(np.asarray(flight_level, dtype=np.float64) * METRES_PER_FL)

    def to_dict(self) -> dict:
        return {
            "qnh_hpa": self.qnh_hpa,
            "temperature_deviation_k": self.temperature_deviation_k,
            "geoid_undulation_m": self.geoid_undulation_m,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Atmosphere":
        return cls(float(d["qnh_hpa"]), float(d["temperature_deviation_k"]), float(d["geoid_undulation_m"]))


RANDOM_DAY_QNH_HPA = (985.0, 1040.0)
RANDOM_DAY_TEMPERATURE_DEVIATION_K = (-15.0, 20.0)
RANDOM_DAY_GEOID_UNDULATION_M = (20.0, 55.0)


def random_day(seed: int | np.random.Generator | np.random.SeedSequence) -> Atmosphere:
    """A random day: QNH ~ U(985, 1040) hPa, ΔT ~ U(−15, 20) K, N ~ U(20, 55) m (drawn in that order)."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    qnh = float(rng.uniform(*RANDOM_DAY_QNH_HPA))
    dt = float(rng.uniform(*RANDOM_DAY_TEMPERATURE_DEVIATION_K))
    n = float(rng.uniform(*RANDOM_DAY_GEOID_UNDULATION_M))
    return Atmosphere(qnh_hpa=qnh, temperature_deviation_k=dt, geoid_undulation_m=n)
