"""ADS-B reports: per-aircraft latency (time bias), NACp-scaled horizontal noise, 0.25 FL altitude.

Report times. Aircraft j (equipped) broadcasts its position of the instants
``τ_k = t_start_j + φ_j + k P`` (φ_j ~ U(0, P), P = ``period_s``, k = 0, 1, ... while τ_k ≤ t_end_j); the
ground station stamps the report ``t_k = τ_k + b_j``, b_j = the aircraft's (shifted) ADS-B time bias. This is
the contract's model ``time = time_id + adsb_time_bias_s(j)``: the reported position is where the aircraft
was ``b_j`` before the stamp (paper eq. 3: ``x_k = x_id(t_k) − V_X b_j + n_x`` to first order).

Position (system plane, x east / y north; p_j = the plane image of the true sub-aircraft point)::

    (x, y)_k = p_j(τ_k) + σ_j (ε_x, ε_y),      σ_j = NACP_BOUND_95_M[nacp_j] / sqrt(2 ln 20)

(ε standard normal, zero with ``noise=False``), reported as WGS-84 (lat, lon) through the inverse system
stereographic projection (the plane's scale factor, 1 + 3e-4 at 350 km, scales the noise negligibly).
Flight level: ``floor(4 FL + 1/2) / 4`` (25 ft steps) of the true pressure flight level FL(τ_k).
Coverage: |p_j(τ_k) − coverage_center_m| ≤ coverage_radius_m; each covered report is received with
probability ``detection_probability`` (a Bernoulli draw independent of the noise draw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator.scenario import NACP_BOUND_95_M, RAYLEIGH_95, AdsbConfig
from simulator.trajectories import Fleet


@dataclass(frozen=True)
class ReportIdeal:
    """Ideal values of each ADS-B or WAM report, row-aligned with its table. Shapes (n,).

    ``t_rel``: the instant whose true position the report carries (seconds since ``Truth.epoch_s``);
    ``stamp_rel``: its time stamp (``t_rel`` + time bias); (x_m, y_m, vx_mps, vy_mps, height_m, lat_deg,
    lon_deg, flight_level): true state at ``t_rel`` (height above the ellipsoid; unquantised pressure FL);
    ``bias_x_m``/``bias_y_m``: the systematic offset added (WAM field at the true position; 0 for ADS-B);
    ``sigma_m``: per-axis noise sigma; ``cell_i``/``cell_j``: WAM cell of the reported position (0 for ADS-B).
    """

    target: np.ndarray
    t_rel: np.ndarray
    stamp_rel: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    height_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    flight_level: np.ndarray
    bias_x_m: np.ndarray
    bias_y_m: np.ndarray
    sigma_m: np.ndarray
    cell_i: np.ndarray
    cell_j: np.ndarray

    def __len__(self) -> int:
        return int(self.t_rel.shape[0])

    def take(self, index: np.ndarray) -> "ReportIdeal":
        return ReportIdeal(**{k: v[index] for k, v in self.__dict__.items()})


def report_grid(fleet: Fleet, aircraft: np.ndarray, phase_s: np.ndarray, period_s: float):
    """All broadcast instants ``τ = t_start + φ + k P ≤ t_end`` of ``aircraft`` (phases ``phase_s``, same shape).

    Returns (owner index into ``aircraft``, τ), shapes (m,), grouped by aircraft, ascending τ.
    """
    aircraft = np.asarray(aircraft, dtype=np.int64)
    t0 = fleet.t_start[aircraft] + phase_s
    counts = np.maximum(np.floor((fleet.t_end[aircraft] - t0) / period_s).astype(np.int64) + 1, 0)
    owner = np.repeat(np.arange(aircraft.size), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    k = np.arange(owner.size) - np.repeat(first, counts)
    tau = t0[owner] + k * period_s
    return owner, tau


def nacp_sigma_m(nacp: np.ndarray) -> np.ndarray:
    """Per-axis horizontal noise sigma (m) of NACp values: 95% bound / sqrt(2 ln 20)."""
    return np.array([NACP_BOUND_95_M[int(v)] for v in np.atleast_1d(nacp)], dtype=np.float64) / RAYLEIGH_95


def simulate_adsb(
    cfg: AdsbConfig,
    fleet: Fleet,
    aircraft: np.ndarray,
    time_bias_s: np.ndarray,
    nacp: np.ndarray,
    phase_s: np.ndarray,
    det_rng: np.random.Generator,
    noise_rng: np.random.Generator,
    noise: bool,
):
    """Reports of the equipped ``aircraft`` (fleet indices, shape (e,)) with their shifted time biases, NACp
    and broadcast phases (shapes (e,)). Returns (ReportIdeal, reported x (n,), reported y (n,)), rows grouped
    by aircraft (the caller sorts by time stamp)."""
    owner, tau = report_grid(fleet, aircraft, phase_s, cfg.period_s)
    ac = np.asarray(aircraft, dtype=np.int64)[owner]
    smp = fleet.sample(ac, tau, need_ecef=False, need_velocity=False)
    covered = np.hypot(smp.x - cfg.coverage_center_m[0], smp.y - cfg.coverage_center_m[1]) <= cfg.coverage_radius_m
    received = det_rng.random(tau.size) < cfg.detection_probability
    keep = np.flatnonzero(covered & received)
    owner, ac, tau = owner[keep], ac[keep], tau[keep]
    x, y, lat, lon = smp.x[keep], smp.y[keep], smp.lat[keep], smp.lon[keep]
    vx, vy = fleet.plane_velocity(smp, keep)
    sigma = nacp_sigma_m(np.asarray(nacp)[owner]) if keep.size else np.zeros(0)
    eps = noise_rng.standard_normal((2, keep.size))
    xr = x + (sigma * eps[0] if noise else 0.0)
    yr = y + (sigma * eps[1] if noise else 0.0)
    zeros = np.zeros(keep.size)
    izeros = np.zeros(keep.size, dtype=np.int64)
    ideal = ReportIdeal(
        target=ac,
        t_rel=tau,
        stamp_rel=tau + np.asarray(time_bias_s)[owner],
        x_m=x,
        y_m=y,
        vx_mps=vx,
        vy_mps=vy,
        height_m=smp.h[keep],
        lat_deg=lat,
        lon_deg=lon,
        flight_level=smp.fl[keep],
        bias_x_m=zeros,
        bias_y_m=zeros.copy(),
        sigma_m=sigma,
        cell_i=izeros,
        cell_j=izeros.copy(),
    )
    return ideal, xr, yr
