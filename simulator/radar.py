"""Rotating-radar detection: beam-crossing times, coverage, and the channel error model.

Beam crossing. The antenna azimuth at scenario time t is ``α(t) = φ₀ + 360 t / T`` (unwrapped,
clockwise, φ₀ = ``phase_deg``, T = rotation period). Along a trajectory the true target azimuth θ(t)
is unwrapped to a continuous θ_u(t); ``g(t) = α(t) − θ_u(t)`` is strictly increasing wherever the
target's azimuth rate is below the antenna rate (everywhere outside the cone of silence: with
elevation ≤ 45° the horizontal distance is at least the target height, so |θ̇| ≤ v/h ≈ 6°/s at FL80,
against ≥ 30°/s for T ≤ 12 s). A plot is made at every ``t*`` with ``g(t*) = 360 n``: the levels n are
bracketed on a grid of step T/4 over the aircraft's life, the root is refined by secant iterations on
``wrap180(α(t) − θ(t))`` to |residual| < 1e-10°, and solutions that do not converge, fall outside the
aircraft's life or repeat one another (closer than T/2) are discarded. Everything is vectorised over
all aircraft of a radar.

Trajectories are evaluated by :class:`simulator.trajectories.Fleet` (geodesic or plane legs, vertical
profile, the day's atmosphere): the radar sees the true position (lat, lon, h) through ECEF.

Coverage. A crossing gives a plot on channel c when: the elevation is ≤ ``max_elevation_deg``; the
target is within the 4/3-earth radar horizon (:func:`simulator.geometry.horizon_distance`); the ideal
slant range is ≤ the channel's ``max_range_m``; the channel sees that transponder (``modes``: Mode S
aircraft only; ``ssr``: Mode A/C aircraft, plus Mode S aircraft when the radar has no ``modes``
channel; ``psr``: every aircraft); and a Bernoulli draw with the channel's detection probability succeeds.

Errors (``shared/contract/recording.md``, paper eq. 1 and 3): see :func:`measure`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator import geometry as geo
from simulator.scenario import ChannelConfig, RadarConfig
from simulator.trajectories import Fleet

AZIMUTH_TOLERANCE_DEG = 1e-10
"""Convergence of the beam-crossing solve: |α(t*) − θ(t*)| below this."""


@dataclass(frozen=True)
class SiteFrame:
    """A radar site: ECEF position (3,), ENU basis rows (3, 3), geodetic position."""

    ecef: np.ndarray
    basis: np.ndarray
    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def of(cls, radar) -> "SiteFrame":
        """From anything with ``lat_deg``, ``lon_deg``, ``alt_m`` (RadarConfig or estimator RadarSite)."""
        return cls(
            geo.geodetic_to_ecef(radar.lat_deg, radar.lon_deg, radar.alt_m),
            geo.enu_basis(radar.lat_deg, radar.lon_deg),
            radar.lat_deg,
            radar.lon_deg,
            radar.alt_m,
        )


@dataclass(frozen=True)
class Crossings:
    """Beam crossings of one radar, one row per (aircraft, scan). Shapes (n,)."""

    aircraft: np.ndarray  # int index into the fleet
    t: np.ndarray  # detection time, seconds since the scenario start
    range_m: np.ndarray  # ideal slant range
    azimuth_deg: np.ndarray  # ideal azimuth [0, 360)
    elevation_deg: np.ndarray
    x_m: np.ndarray  # plane state at t
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    height_m: np.ndarray  # true height above the ellipsoid
    lat_deg: np.ndarray  # sub-aircraft point
    lon_deg: np.ndarray
    flight_level: np.ndarray  # true pressure flight level (unquantised)

    def take(self, index: np.ndarray) -> "Crossings":
        return Crossings(**{k: v[index] for k, v in self.__dict__.items()})


def target_polar(fleet: Fleet, site: SiteFrame, aircraft: np.ndarray, t: np.ndarray):
    """Ideal (range, azimuth, elevation) of ``aircraft[i]`` at ``t[i]`` seen from ``site``, and the
    :class:`~simulator.trajectories.Sample` of the aircraft there."""
    s = fleet.sample(aircraft, t)
    r, az, el = geo.polar(site.ecef, site.basis, s.ecef)
    return r, az, el, s


def _azimuth(fleet: Fleet, site: SiteFrame, aircraft: np.ndarray, t: np.ndarray) -> np.ndarray:
    _, az, _ = geo.polar(site.ecef, site.basis, fleet.ecef(aircraft, t))
    return az


def beam_crossings(radar: RadarConfig, site: SiteFrame, fleet: Fleet) -> Crossings:
    """Every time the beam of ``radar`` sweeps over the true azimuth of each aircraft (module docstring)."""
    period = float(radar.rotation_period_s)
    rate = 360.0 / period
    phase = float(radar.phase_deg)
    step = period / 4.0

    # grid over each aircraft's life: t_start + k·step, plus t_end
    span = fleet.t_end - fleet.t_start
    n_inner = np.maximum(np.ceil(span / step).astype(np.int64), 1)
    counts = n_inner + 1
    owner = np.repeat(np.arange(fleet.n_aircraft), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = np.arange(owner.size) - np.repeat(first, counts)
    tg = np.minimum(fleet.t_start[owner] + k * step, fleet.t_end[owner])
    last = first + counts - 1
    tg[last] = fleet.t_end

    th = _azimuth(fleet, site, owner, tg)
    inc = np.zeros_like(th)
    inc[1:] = geo.wrap180(np.diff(th))
    inc[first] = 0.0
    cs = np.cumsum(inc)
    th_u = np.repeat(th[first], counts) + cs - np.repeat(cs[first], counts)
    g = phase + rate * tg - th_u

    # brackets: consecutive grid points of the same aircraft with a level 360 n in (g_i, g_{i+1}]
    i = np.arange(owner.size - 1)
    same = owner[i] == owner[i + 1]
    lev = np.floor(g[i + 1] / 360.0) * 360.0
    ok = same & (lev > g[i]) & (g[i + 1] > g[i])
    i = i[ok]
    lev = lev[ok]
    ac = owner[i]
    t_lo, t_hi = tg[i], tg[i + 1]
    slope = (g[i + 1] - g[i]) / np.where(t_hi > t_lo, t_hi - t_lo, 1.0)
    t_cur = t_lo + (lev - g[i]) / slope

    def residual(a, t):
        return geo.wrap180(phase + rate * t - _azimuth(fleet, site, a, t))

    # first step with the bracket slope, then secant steps
    t_prev = t_cur
    f_prev = residual(ac, t_prev)
    t_cur = t_prev - f_prev / slope
    active = np.arange(t_cur.size)
    f_all = np.full(t_cur.size, np.inf)
    t_all = t_cur.copy()
    for _ in range(40):
        if active.size == 0:
            break
        f_new = residual(ac[active], t_cur[active])
        f_all[active] = f_new
        t_all[active] = t_cur[active]
        done = np.abs(f_new) < AZIMUTH_TOLERANCE_DEG
        still = active[~done]
        fa, fb = f_prev[still], f_new[~done]
        ta, tb = t_prev[still], t_cur[still]
        denom = fb - fa
        sec = np.where(denom != 0.0, (tb - ta) / np.where(denom != 0.0, denom, 1.0), 1.0 / slope[still])
        # guard the secant slope against noise: it must stay near the bracket slope
        bad = ~np.isfinite(sec) | (sec <= 0.0) | (np.abs(sec * slope[still] - 1.0) > 0.5)
        sec = np.where(bad, 1.0 / slope[still], sec)
        t_prev[still] = tb
        f_prev[still] = fb
        t_cur[still] = tb - fb * sec
        active = still

    good = (np.abs(f_all) < 1e-8) & (t_all >= fleet.t_start[ac]) & (t_all <= fleet.t_end[ac])
    ac, tc = ac[good], t_all[good]
    order = np.lexsort((tc, ac))
    ac, tc = ac[order], tc[order]
    dup = np.zeros(ac.size, dtype=bool)
    dup[1:] = (ac[1:] == ac[:-1]) & (np.diff(tc) < 0.5 * period)
    ac, tc = ac[~dup], tc[~dup]

    r, az, el, s = target_polar(fleet, site, ac, tc)
    return Crossings(ac, tc, r, az, el, s.x, s.y, s.vx, s.vy, s.h, s.lat, s.lon, s.fl)


def channel_sees(radar: RadarConfig, channel: str, is_modes: np.ndarray) -> np.ndarray:
    """Which aircraft (bool (n_aircraft,)) the channel of this radar can detect (visibility rules)."""
    if channel == "psr":
        return np.ones(is_modes.shape, dtype=bool)
    if channel == "modes":
        return is_modes.copy()
    if channel == "ssr":
        return ~is_modes if "modes" in radar.channel_names else np.ones(is_modes.shape, dtype=bool)
    raise ValueError(f"unknown channel {channel!r}")


def in_coverage(radar: RadarConfig, site: SiteFrame, cross: Crossings) -> np.ndarray:
    """Channel-independent coverage of crossings: cone of silence and 4/3-earth line of sight."""
    s = geo.ground_distance(site.lat_deg, site.lon_deg, cross.lat_deg, cross.lon_deg)
    los = s <= geo.horizon_distance(site.alt_m, cross.height_m)
    return los & (cross.elevation_deg <= radar.max_elevation_deg)


def measure(
    ch: ChannelConfig,
    range_id: np.ndarray,
    azimuth_id: np.ndarray,
    delay_m: np.ndarray,
    eps_range: np.ndarray,
    eps_azimuth: np.ndarray,
    noise: bool,
):
    """Measured (range_m, azimuth_deg) and the time offset of plots, per the contract's error model::

        range   = (1 + K) R_id + ΔR + ΔR_j + σ_R ε_R
        azimuth = wrap360(θ_id + Δθ + Δθ₁ sin θ_id + Δθ₂ cos θ_id + σ_θ ε_θ)

    ``delay_m`` is ΔR_j of each plot (zeros for PSR); ``eps_*`` are standard normal draws (multiplied by
    zero when ``noise`` is False). The stamp ``t_id + time_bias_s`` is formed by the caller with the
    zero-mean-shifted time bias.
    """
    th = np.radians(azimuth_id)
    rn = ch.range_noise_m * eps_range if noise else 0.0
    an = ch.azimuth_noise_deg * eps_azimuth if noise else 0.0
    rng = (1.0 + ch.range_gain) * range_id + ch.range_bias_m + delay_m + rn
    az = (
        azimuth_id
        + ch.azimuth_bias_deg
        + ch.eccentricity_sin_deg * np.sin(th)
        + ch.eccentricity_cos_deg * np.cos(th)
        + an
    )
    return rng, geo.wrap360(az)


def quantise_flight_level(fl: np.ndarray, channel: str) -> np.ndarray:
    """Reported flight level: 1 FL (100 ft) steps for ``ssr``, 0.25 FL for ``modes``, nan for ``psr``."""
    if channel == "ssr":
        return np.floor(fl + 0.5)
    if channel == "modes":
        return np.floor(4.0 * fl + 0.5) / 4.0
    return np.full(np.shape(fl), np.nan)


CLUTTER_MIN_RANGE_M = 500.0
"""False plots are drawn at slant ranges of at least this."""


def clutter(
    radar: RadarConfig, max_range_m: float, duration_s: float, per_scan: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """False PSR plots uniform over the coverage disc of one channel.

    Scan s covers ``t ∈ [s T, (s + 1) T)``; it holds N_s ~ Poisson(``per_scan``) false plots, each at
    ``t = (s + u) T`` (u ~ U(0, 1)) on the azimuth the antenna points at then,
    ``wrap360(phase_deg + 360 t / T)`` (hence uniform in azimuth), at slant range
    ``sqrt(U(r_min², R²))`` (uniform per unit area of the disc), R = ``max_range_m``,
    r_min = :data:`CLUTTER_MIN_RANGE_M`. Plots with t ≥ ``duration_s`` are dropped.
    Returns (t (seconds since the scenario start), range_m, azimuth_deg), shapes (n,), time order.
    """
    period = float(radar.rotation_period_s)
    n_scans = int(np.ceil(duration_s / period))
    counts = rng.poisson(per_scan, size=n_scans)
    scan = np.repeat(np.arange(n_scans), counts)
    u = rng.random(scan.size)
    rng_m = np.sqrt(rng.uniform(CLUTTER_MIN_RANGE_M**2, max_range_m**2, size=scan.size))
    t = (scan + u) * period
    keep = t < duration_s
    t, rng_m = t[keep], rng_m[keep]
    order = np.argsort(t, kind="stable")
    t, rng_m = t[order], rng_m[order]
    az = geo.wrap360(radar.phase_deg + 360.0 * t / period)
    return t, rng_m, az
