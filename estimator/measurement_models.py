"""Measurement models of the stages: corrected, re-projected measurements and their bias Jacobians.

- radar plots (paper 2.1, eqs. 1–3): the error model of recording.md inverted with the current bias
  estimates, then f_Radar (eq. 2) onto the system plane, the covariance G_R diag(σ²) G_Rᵀ and the bias
  projection H_b of eq. (18);
- ADS-B reports (2.2, eq. 19) and WAM reports (2.3, eq. 20): position on the plane, corrected time, and
  H_b = [−V] (ADS-B time bias) or [I | −V] (WAM cell X/Y bias and WAM time bias).

All functions are pure: arrays of the :class:`~estimator.problem.Problem` and an estimate in, arrays out.
"""

from __future__ import annotations

import numpy as np

from estimator import geodesy
from estimator.kinematics import geodesic_offsets
from estimator.problem import MODE_NONE, N_TERMS, REPORT_ADSB, Problem
from estimator.types import RadarTerm


def corrected_measurements(problem: Problem, x: np.ndarray, sel: np.ndarray):
    """Plots ``sel`` corrected with the current estimate ``x`` of the joint parameters.

    Inverts the error model of recording.md: range = (1+K)·R + ΔR + ΔR_j, azimuth = θ + Δθ +
    Δθ₁ sin θ + Δθ₂ cos θ, time = t + Δt. Returns (range_m, azimuth_deg, time), each (n,).
    """
    idx = problem.index
    c = problem.channel[sel]
    theta = x[: N_TERMS * idx.n_channels].reshape(idx.n_channels, N_TERMS)[c]
    mode = problem.channel_mode[c]
    delay = np.where(mode != MODE_NONE, x[idx.delay(problem.track[sel], np.maximum(mode, 0))], 0.0)
    rng = (problem.range_m[sel] - theta[:, RadarTerm.RANGE_BIAS] - delay) / (1.0 + theta[:, RadarTerm.RANGE_GAIN])
    az = problem.azimuth_deg[sel]
    a = az - theta[:, RadarTerm.AZIMUTH_BIAS]
    for _ in range(2):  # fixed point for the eccentricity terms, which depend on the ideal azimuth
        ar = np.radians(a)
        a = (
            az
            - theta[:, RadarTerm.AZIMUTH_BIAS]
            - theta[:, RadarTerm.ECCENTRICITY_SIN] * np.sin(ar)
            - theta[:, RadarTerm.ECCENTRICITY_COS] * np.cos(ar)
        )
    t = problem.time[sel] - theta[:, RadarTerm.TIME_BIAS]
    return rng, np.mod(a, 360.0), t


def project_plots(
    problem: Problem, sel: np.ndarray, rng: np.ndarray, az: np.ndarray, predicted: np.ndarray | None = None
):
    """Plane positions (n,2) of plots ``sel`` (corrected ``rng``, ``az`` (n,)), and the range, azimuth and
    Jacobian d(x,y)/d(range, azimuth) (n,) (n,) (n,2,2) where they are linearised: at the plots, or at the
    aircraft's ``predicted`` positions (n,2) seen from the plots' radars when given."""
    n = sel.shape[0]
    xy, rng_l, az_l, J = np.empty((n, 2)), rng.copy(), az.copy(), np.empty((n, 2, 2))
    radar = problem.channel_radar[problem.channel[sel]]
    h = problem.height_m[sel]
    for r, geom in enumerate(problem.geometries):
        m = radar == r
        if not m.any():
            continue
        if predicted is None:
            xy[m], J[m] = geom.project(rng[m], az[m], h[m])
        else:
            xy[m], rng_l[m], az_l[m], J[m] = geom.project_and_linearise_at(rng[m], az[m], h[m], predicted[m])
    return xy, rng_l, az_l, J


def geodesic_offset(
    problem: Problem,
    segment_position: np.ndarray | None,
    segment_velocity: np.ndarray,
    segment: np.ndarray,
    time: np.ndarray,
) -> np.ndarray:
    """(n,2) geodesic offset δ of rows (``segment``, corrected ``time`` (n,)) at the segments' current CV
    estimate (:mod:`estimator.kinematics`); zero for ``kinematics="plane"`` or without a position estimate."""
    if segment_position is None or problem.options.kinematics == "plane" or segment.size == 0:
        return np.zeros((segment.shape[0], 2))
    segs, local = np.unique(segment, return_inverse=True)
    return geodesic_offsets(
        problem.plane,
        segment_position[segs],
        segment_velocity[segs],
        problem.segment_tref[segs],
        problem.segment_start[segs],
        problem.segment_end[segs],
        local.reshape(-1),
        time,
    )


def plot_model(
    problem: Problem,
    x: np.ndarray,
    noise: np.ndarray,
    segment_velocity: np.ndarray,
    sel: np.ndarray,
    segment_position: np.ndarray | None = None,
    bias_jacobian: bool = True,
):
    """The linearised measurement model of plots ``sel`` at the estimate ``x``.

    Returns z (n,2) corrected plots on the plane (eq. 2; unbiased for the azimuth noise,
    :func:`estimator.geodesy.unbiased_conversion`) less the geodesic offset of their segment when
    ``segment_position`` (S,2) is given (so that z follows the CV line of the plane), R (n,2,2) their
    covariance (G_R diag(σ²) G_Rᵀ),
    H (n,2,6) the bias projection of eq. (18) with the segment velocities, t (n,) corrected times, and
    J (n,2,2) = ∂(x,y)/∂(range, azimuth). H is None when not ``bias_jacobian`` (residuals only: the figures).

    Linearisation point. With ``segment_position`` (every pass after the first) J, R and H are evaluated
    where the aircraft is predicted to be — its segment's CV estimate at the corrected time plus the
    geodesic offset, p̂ = p_s + v_s (t − t_ref) + δ, seen from the radar as (R̂, θ̂) — and not at the plot.
    At the plot they would depend on the plot's own noise n (cross-range sigma ∝ measured range, ellipse
    orientation and the regressors R, sin θ, cos θ of eq. 18 at the measured azimuth), so the weights
    correlate with the residuals and Σ Hᵀ W r picks up a term of order σ² per plot: an estimation bias
    whose ratio to the sigma grows as √N (the converted-measurement bias of radar tracking; measured:
    mean normalised error of the paper scenario's range gains +0.63 at the plot, +0.11 at the
    prediction, seeds 10–19). The first pass, without a track estimate yet,
    linearises at the plot.
    """
    rng, az, t = corrected_measurements(problem, x, sel)
    ch = problem.channel[sel]
    seg = problem.segment[sel]
    velocity = segment_velocity[seg]
    delta = geodesic_offset(problem, segment_position, segment_velocity, seg, t)
    predicted = None
    if segment_position is not None:
        predicted = segment_position[seg] + velocity * (t - problem.segment_tref[seg])[:, None] + delta
    z, rng, az, J = project_plots(problem, sel, rng, az, predicted)
    sites = np.array([geom.site_xy for geom in problem.geometries]).reshape(-1, 2)
    z = geodesy.unbiased_conversion(z, sites[problem.channel_radar[ch]], noise[ch, 1])
    H = geodesy.track_bias_jacobian(J, rng, az, velocity) if bias_jacobian else None
    R = geodesy.measurement_covariance(J, noise[ch, 0], noise[ch, 1])
    return z - delta, R, H, t, J


def report_model(
    problem: Problem,
    x: np.ndarray,
    adsb_wam_noise: np.ndarray,
    segment_velocity: np.ndarray,
    rows: np.ndarray,
    segment_position: np.ndarray | None = None,
):
    """Linearised model of ADS-B/WAM reports ``rows`` of ``problem.adsb_wam`` (paper eqs. 19, 20) at the estimate ``x``.

    ADS-B (eq. 19): t_c = t − Δt_j, H time column −V. WAM (eq. 20): z_c = z − (ΔX, ΔY)(cell),
    t_c = t − Δt_wam, H = [I | −V] on (ΔX, ΔY, Δt). Bias columns are laid out in the 6-column radar
    layout (0, 1: X/Y; 5: time). ``adsb_wam_noise`` = (ADS-B noise scale, WAM sigma in m).
    Returns z (m,2), W (m,2,2), H (m,2,6), t_c (m,), slot key (m,): C for ADS-B, C+1+k for WAM cell k.
    """
    reports, idx = problem.adsb_wam, problem.index
    kind = reports.kind[rows]
    t = reports.time[rows].copy()
    z = reports.xy[rows].copy()
    is_a = kind == REPORT_ADSB
    is_w = ~is_a
    if is_a.any():
        t[is_a] -= x[idx.adsb_time(reports.track[rows][is_a])]
    if is_w.any():
        cell = reports.cell[rows][is_w]
        z[is_w, 0] -= x[idx.cell(cell, 0)]
        z[is_w, 1] -= x[idx.cell(cell, 1)]
        t[is_w] -= x[idx.wam_time(reports.wam[rows][is_w])]
    sigma = reports.sigma[rows] * np.where(is_a, adsb_wam_noise[0], 1.0)
    sigma = np.where(is_w, adsb_wam_noise[1], sigma)
    W = np.zeros((rows.size, 2, 2))
    W[:, 0, 0] = W[:, 1, 1] = sigma**-2
    H = np.zeros((rows.size, 2, N_TERMS))
    H[:, :, RadarTerm.TIME_BIAS] = -segment_velocity[reports.segment[rows]]
    H[is_w, 0, 0] = H[is_w, 1, 1] = 1.0
    C = idx.n_channels
    key = np.where(is_a, C, C + 1 + np.maximum(reports.cell[rows], 0))
    z = z - geodesic_offset(problem, segment_position, segment_velocity, reports.segment[rows], t)
    return z, W, H, t, key
