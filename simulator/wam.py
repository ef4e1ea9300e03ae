"""Wide-area multilateration reports: smooth spatial bias field, one time bias, range-dependent noise, cells.

Report times as for ADS-B (:func:`simulator.adsb.report_grid`): aircraft j is located at
``τ_k = t_start_j + φ_j + k P`` and the report is stamped ``t_k = τ_k + b_WAM`` (b_WAM = the sensor's
shifted time bias). Position on the system plane (x east, y north; paper eq. 4, contract WAM model)::

    (x, y)_k = p_j(τ_k) + b(p_j(τ_k)) + σ(d_k) (ε_x, ε_y)        (p_j: plane image of the true position)

with the bias field b of :func:`bias_field` (a quadratic polynomial in the normalised offsets from the
centre plus Gaussian bumps, see :class:`simulator.scenario.WamConfig`), d_k = |p_j(τ_k) − centre| and
``σ(d) = σ_c + (σ_e − σ_c) min(d / R, 1)²``. Reported as WGS-84 (lat, lon) through the inverse system
stereographic projection. Coverage: d_k ≤ R (``radius_m``); received with ``detection_probability``.

Cells. Cell (i, j) is ``[i L, (i + 1) L) × [j L, (j + 1) L)`` of the plane (L = ``cell_size_m``); a report
belongs to the cell of its *reported* position (what any user of the recording computes), i.e.
``i = floor(x_k / L)``, ``j = floor(y_k / L)``. Truth per cell (:func:`cell_truths`): the mean of b over the
true positions of the cell's reports (``x_bias_m``, ``y_bias_m``: what a cell-constant model fitted to those
reports estimates) and b at the cell centre ``((i + ½) L, (j + ½) L)`` (``x_bias_centre_m``, ...).
Flight level (true pressure FL at τ_k): Mode S aircraft in 0.25 FL steps, Mode A/C in 1 FL steps (as the radar
channels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulator import geometry as geo
from simulator.adsb import ReportIdeal, report_grid
from simulator.scenario import WamBump, WamConfig
from simulator.trajectories import Fleet


def bias_field(
    x: np.ndarray,
    y: np.ndarray,
    center_m: tuple[float, float],
    radius_m: float,
    x_poly: tuple[float, ...],
    y_poly: tuple[float, ...],
    bumps: tuple[WamBump, ...],
):
    """WAM bias field (bx, by) in metres at plane points (x, y), shapes (n,)::

    u = (x − cx) / R, v = (y − cy) / R, m = (1, u, v, u², u v, v²)
    bx = Σ x_poly[k] m_k + Σ_bumps x_amp exp(−((x − xb)² + (y − yb)²) / (2 s²)), by likewise.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    u = (x - center_m[0]) / radius_m
    v = (y - center_m[1]) / radius_m
    mono = (np.ones_like(u), u, v, u * u, u * v, v * v)
    bx = sum(c * m for c, m in zip(x_poly, mono))
    by = sum(c * m for c, m in zip(y_poly, mono))
    for b in bumps:
        g = np.exp(-((x - b.x_m) ** 2 + (y - b.y_m) ** 2) / (2.0 * b.sigma_m**2))
        bx = bx + b.x_amp_m * g
        by = by + b.y_amp_m * g
    return np.asarray(bx, dtype=np.float64), np.asarray(by, dtype=np.float64)


def config_field(cfg: WamConfig, x: np.ndarray, y: np.ndarray):
    """:func:`bias_field` with the parameters of a :class:`WamConfig`."""
    return bias_field(x, y, cfg.center_m, cfg.radius_m, cfg.x_poly, cfg.y_poly, cfg.bumps)


def noise_sigma_m(cfg: WamConfig, d_m: np.ndarray) -> np.ndarray:
    """Per-axis noise sigma at distance ``d_m`` from the centre: σ_c + (σ_e − σ_c) min(d / R, 1)²."""
    q = np.minimum(np.asarray(d_m, dtype=np.float64) / cfg.radius_m, 1.0)
    return cfg.noise_centre_m + (cfg.noise_edge_m - cfg.noise_centre_m) * q * q


def cell_of(x_m: np.ndarray, y_m: np.ndarray, cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell indices (i, j) = (floor(x / L), floor(y / L)), int64 shapes (n,)."""
    return (
        np.floor(np.asarray(x_m) / cell_size_m).astype(np.int64),
        np.floor(np.asarray(y_m) / cell_size_m).astype(np.int64),
    )


def simulate_wam(
    cfg: WamConfig,
    fleet: Fleet,
    time_bias_s: float,
    phase_s: np.ndarray,
    det_rng: np.random.Generator,
    noise_rng: np.random.Generator,
    noise: bool,
):
    """Reports of every aircraft of ``fleet`` (phases ``phase_s`` (n_aircraft,)). Returns (ReportIdeal,
    reported x (n,), reported y (n,)), rows grouped by aircraft."""
    aircraft = np.arange(fleet.n_aircraft)
    owner, tau = report_grid(fleet, aircraft, phase_s, cfg.period_s)
    ac = aircraft[owner]
    smp = fleet.sample(ac, tau, need_ecef=False, need_velocity=False)
    d = np.hypot(smp.x - cfg.center_m[0], smp.y - cfg.center_m[1])
    received = det_rng.random(tau.size) < cfg.detection_probability
    keep = np.flatnonzero((d <= cfg.radius_m) & received)
    ac, tau, d = ac[keep], tau[keep], d[keep]
    x, y, lat, lon = smp.x[keep], smp.y[keep], smp.lat[keep], smp.lon[keep]
    vx, vy = fleet.plane_velocity(smp, keep)
    bx, by = config_field(cfg, x, y)
    sigma = noise_sigma_m(cfg, d)
    eps = noise_rng.standard_normal((2, keep.size))
    xr = x + bx + (sigma * eps[0] if noise else 0.0)
    yr = y + by + (sigma * eps[1] if noise else 0.0)
    ci, cj = cell_of(xr, yr, cfg.cell_size_m)
    ideal = ReportIdeal(
        target=ac,
        t_rel=tau,
        stamp_rel=tau + float(time_bias_s),
        x_m=x,
        y_m=y,
        vx_mps=vx,
        vy_mps=vy,
        height_m=smp.h[keep],
        lat_deg=lat,
        lon_deg=lon,
        flight_level=smp.fl[keep],
        bias_x_m=bx,
        bias_y_m=by,
        sigma_m=sigma,
        cell_i=ci,
        cell_j=cj,
    )
    return ideal, xr, yr


@dataclass(frozen=True)
class CellTruth:
    """True bias of one WAM cell (module docstring): mean of the field over the cell's reports and the field
    at the cell centre, metres; ``plots``: number of reports in the cell; centre also as WGS-84."""

    sensor: str
    cell: tuple[int, int]
    x_bias_m: float
    y_bias_m: float
    x_bias_centre_m: float
    y_bias_centre_m: float
    plots: int
    center_lat_deg: float
    center_lon_deg: float


def cell_truths(cfg: WamConfig, center: tuple[float, float], ideal: ReportIdeal) -> tuple[CellTruth, ...]:
    """One :class:`CellTruth` per cell holding at least one report, ordered by (i, j)."""
    if len(ideal) == 0:
        return ()
    keys = np.stack([ideal.cell_i, ideal.cell_j], axis=1)
    cells, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    mx = np.bincount(inverse, weights=ideal.bias_x_m, minlength=cells.shape[0]) / counts
    my = np.bincount(inverse, weights=ideal.bias_y_m, minlength=cells.shape[0]) / counts
    L = cfg.cell_size_m
    cxm, cym = (cells[:, 0] + 0.5) * L, (cells[:, 1] + 0.5) * L
    fx, fy = config_field(cfg, cxm, cym)
    lat, lon = geo.plane_to_geodetic(center, cxm, cym)
    return tuple(
        CellTruth(
            sensor=cfg.id,
            cell=(int(c[0]), int(c[1])),
            x_bias_m=float(mx[k]),
            y_bias_m=float(my[k]),
            x_bias_centre_m=float(fx[k]),
            y_bias_centre_m=float(fy[k]),
            plots=int(counts[k]),
            center_lat_deg=float(lat[k]),
            center_lon_deg=float(lon[k]),
        )
        for k, c in enumerate(cells)
    )
