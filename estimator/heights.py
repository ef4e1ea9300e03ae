"""Heights as they are: pressure altitude → geometric height above the WGS-84 ellipsoid (estimation note 5).

Mode C, Mode S and ADS-B barometric altitude are *pressure altitude* H_p = FL · 30.48 m: the height at
which the ICAO standard atmosphere (ISA, ICAO Doc 7488) has the static pressure the aircraft measures.
Where the aircraft really is depends on the day: the pressure at mean sea level (QNH) and the temperature
of the air column. This module maps one into the other.

Constants (ISA): g₀ = 9.80665 m/s², R = 287.05287 J/(kg K), T₀ = 288.15 K, p₀ = 1013.25 hPa,
lapse rate L = 0.0065 K/m up to the tropopause at H₁₁ = 11 000 geopotential metres (T₁₁ = 216.65 K),
isothermal above; r₀ = 6 356 766 m (ISA earth radius for geopotential heights); n = g₀ / (R L) ≈ 5.2559.

ISA pressure of a pressure altitude (geopotential metres)::

    p(H_p) = p₀ (1 − L H_p / T₀)ⁿ                              H_p ≤ H₁₁
    p(H_p) = p₁₁ exp(−g₀ (H_p − H₁₁) / (R T₁₁))                H_p > H₁₁,   p₁₁ = p(H₁₁)

The day: sea-level pressure Q (QNH, hPa) and a uniform temperature deviation ΔT, T(H) = T_ISA(H) + ΔT at
every geopotential height H, tropopause at H₁₁. The hydrostatic equation dp/dH = −g₀ p / (R T(H)) with
p(0) = Q integrates (hypsometric relation) to::

    p_day(H) = Q (1 − L H / (T₀ + ΔT))ⁿ                        H ≤ H₁₁
    p_day(H) = p_day(H₁₁) exp(−g₀ (H − H₁₁) / (R (T₁₁ + ΔT)))  H > H₁₁

and the aircraft at pressure altitude H_p is at the geopotential height H with p_day(H) = p(H_p)::

    H = (T₀ + ΔT) / L · (1 − (p / Q)^(1/n))                    p ≥ p_day(H₁₁)
    H = H₁₁ + R (T₁₁ + ΔT) / g₀ · ln(p_day(H₁₁) / p)           p < p_day(H₁₁)

Geopotential → geometric height above mean sea level (the geoid), then above the ellipsoid with the
geoid undulation N::

    z = r₀ H / (r₀ − H),        h = z + N.

Derivatives (what the estimator needs to estimate ΔT and Q; x = (p / Q)^(1/n))::

    ∂H/∂ΔT = H / (T₀ + ΔT),              ∂H/∂Q = (T₀ + ΔT) x / (n L Q)               (troposphere of the day)
    ∂H/∂ΔT = H₁₁ / (T₀ + ΔT) + (H − H₁₁) / (T₁₁ + ΔT),   ∂H/∂Q = R (T₁₁ + ΔT) / (g₀ Q)  (above it)
    ∂h/∂· = (r₀ / (r₀ − H))² ∂H/∂·

Sizes: +10 K puts FL350 about 400 m higher; +1 hPa lifts low levels by ~8.4 m (×x aloft); N is a constant.

Degeneracy (why N is not estimated): in the troposphere ∂H/∂Q ∝ x = 1 − L H_p / T₀ and ∂H/∂ΔT ∝ H are both
affine in H_p, so a constant offset of N is reproduced exactly by a change of Q together with a change of
ΔT (δQ ≈ δN / 8.4 m/hPa, δΔT ≈ 0.0065 K/m · δN); only the kink at the tropopause separates them. The
geoid undulation is geography, not weather (a geoid model such as EGM2008 gives it): it is taken from
``sensors.json``; when absent, :mod:`estimator.atmosphere` keeps it at its prior (0 ± 40 m) and reports Q
with the sigma that leaves it (the heights, which are what the radar geometry needs, stay right).

Conventions. :data:`CONVENTION` (no atmosphere known, not estimated): h = H_p, the recording contract's
reading of flight level × 30.48 m as height above the ellipsoid (the estimator's historical model).
Any known or estimated day goes through the physical chain above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G0 = 9.80665
R_AIR = 287.05287
T0_K = 288.15
P0_HPA = 1013.25
LAPSE_K_PER_M = 0.0065
H11_M = 11_000.0
T11_K = T0_K - LAPSE_K_PER_M * H11_M
R0_GEOPOTENTIAL_M = 6_356_766.0
METRES_PER_FL = 30.48
N_EXP = G0 / (R_AIR * LAPSE_K_PER_M)
"""Exponent n = g₀ / (R L) of the troposphere's pressure law."""
P11_HPA = P0_HPA * (T11_K / T0_K) ** N_EXP
"""ISA pressure at the tropopause, ≈ 226.32 hPa."""

ATMOSPHERE_PARAMETERS = ("temperature_deviation_k", "qnh_hpa")
"""The estimated atmosphere parameters, in the order of their slots in the joint parameter vector."""


def isa_pressure_hpa(pressure_altitude_m) -> np.ndarray:
    """ISA static pressure (hPa) at pressure altitudes H_p (geopotential m, up to 20 km), any shape."""
    hp = np.asarray(pressure_altitude_m, dtype=np.float64)
    tropo = P0_HPA * np.power(np.maximum(1.0 - LAPSE_K_PER_M * np.minimum(hp, H11_M) / T0_K, 1e-12), N_EXP)
    strato = P11_HPA * np.exp(-G0 * (hp - H11_M) / (R_AIR * T11_K))
    return np.where(hp <= H11_M, tropo, strato)


def _day(pressure_altitude_m, qnh_hpa, temperature_deviation_k):
    """(H, ∂H/∂ΔT, ∂H/∂Q) of the day's geopotential height of the pressure level p(H_p)."""
    p = isa_pressure_hpa(pressure_altitude_m)
    q = np.asarray(qnh_hpa, dtype=np.float64)
    t0 = T0_K + np.asarray(temperature_deviation_k, dtype=np.float64)
    t11 = T11_K + np.asarray(temperature_deviation_k, dtype=np.float64)
    p_day11 = q * (t11 / t0) ** N_EXP
    x = np.power(p / q, 1.0 / N_EXP)
    h_lo = t0 / LAPSE_K_PER_M * (1.0 - x)
    h_hi = H11_M + R_AIR * t11 / G0 * np.log(p_day11 / p)
    low = p >= p_day11
    H = np.where(low, h_lo, h_hi)
    dH_dT = np.where(low, h_lo / t0, H11_M / t0 + (h_hi - H11_M) / t11)
    dH_dQ = np.where(low, t0 * x / (N_EXP * LAPSE_K_PER_M * q), R_AIR * t11 / (G0 * q))
    return H, dH_dT, dH_dQ


def geopotential_height_m(
    pressure_altitude_m, qnh_hpa: float = P0_HPA, temperature_deviation_k: float = 0.0
) -> np.ndarray:
    """Geopotential height H (m above mean sea level) of pressure altitudes on the day (module docstring)."""
    return _day(pressure_altitude_m, qnh_hpa, temperature_deviation_k)[0]


def geometric_from_geopotential_m(geopotential_m) -> np.ndarray:
    """z = r₀ H / (r₀ − H): geometric height above mean sea level of geopotential heights."""
    h = np.asarray(geopotential_m, dtype=np.float64)
    return R0_GEOPOTENTIAL_M * h / (R0_GEOPOTENTIAL_M - h)


def ellipsoidal_height_m(
    pressure_altitude_m, qnh_hpa: float = P0_HPA, temperature_deviation_k: float = 0.0, geoid_undulation_m: float = 0.0
) -> np.ndarray:
    """h = z(H(H_p; ΔT, Q)) + N: height above the WGS-84 ellipsoid of pressure altitudes (any shape)."""
    return (
        geometric_from_geopotential_m(geopotential_height_m(pressure_altitude_m, qnh_hpa, temperature_deviation_k))
        + geoid_undulation_m
    )


def ellipsoidal_height_and_gradient(
    pressure_altitude_m, qnh_hpa: float = P0_HPA, temperature_deviation_k: float = 0.0, geoid_undulation_m: float = 0.0
):
    """(h (n,), ∂h/∂(ΔT [K], Q [hPa]) (n, 2)) for pressure altitudes (n,) (module docstring)."""
    H, dT, dQ = _day(np.atleast_1d(np.asarray(pressure_altitude_m, dtype=np.float64)), qnh_hpa, temperature_deviation_k)
    s = (R0_GEOPOTENTIAL_M / (R0_GEOPOTENTIAL_M - H)) ** 2
    return geometric_from_geopotential_m(H) + geoid_undulation_m, np.column_stack([s * dT, s * dQ])


@dataclass(frozen=True)
class HeightModel:
    """How the estimator turns pressure altitude into height above the ellipsoid.

    ``physical`` False: the convention h = H_p (nothing known of the day, nothing estimated). Otherwise
    h = ellipsoidal_height_m(H_p, Q, ΔT, N) with Q = ``qnh_hpa`` + δQ and ΔT = ``temperature_deviation_k`` + δT,
    where (δT, δQ) are the joint parameters when ``estimated`` (zero-mean priors ``prior_sigma`` = (K, hPa)
    about the reference values), zero otherwise. ``source``: ``"sensors.json"`` (the reference comes from
    there), ``"isa"`` (ISA reference, none given) or ``"ignored"`` (the convention on request).
    """

    physical: bool = False
    estimated: bool = False
    qnh_hpa: float = P0_HPA
    temperature_deviation_k: float = 0.0
    geoid_undulation_m: float = 0.0
    prior_sigma: tuple[float, float] = (15.0, 25.0)
    source: str = "isa"

    @property
    def n_parameters(self) -> int:
        return 2 if self.estimated else 0

    def day(self, delta=None) -> tuple[float, float]:
        """(ΔT, Q) of the day at the parameter correction ``delta`` = (δT, δQ) (None: the reference)."""
        d = (0.0, 0.0) if delta is None else delta
        return self.temperature_deviation_k + float(d[0]), self.qnh_hpa + float(d[1])

    def heights(self, pressure_altitude_m, delta=None):
        """(h (n,), ∂h/∂(δT, δQ) (n,2)) of pressure altitudes (n,); the gradient is zero for the convention."""
        hp = np.atleast_1d(np.asarray(pressure_altitude_m, dtype=np.float64))
        if not self.physical:
            return hp.copy(), np.zeros((hp.shape[0], 2))
        dt, q = self.day(delta)
        return ellipsoidal_height_and_gradient(hp, q, dt, self.geoid_undulation_m)


def physical_model(values, source: str) -> HeightModel:
    """The physical height model of the day ``values`` = (ΔT [K], Q [hPa], N [m]) (any sequence of three)."""
    return HeightModel(
        physical=True,
        qnh_hpa=float(values[1]),
        temperature_deviation_k=float(values[0]),
        geoid_undulation_m=float(values[2]),
        source=source,
    )


CONVENTION = HeightModel()
"""h = H_p: flight level × 30.48 m taken as height above the ellipsoid."""
