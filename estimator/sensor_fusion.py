"""Sensor bias estimation (paper 3.3 radar, 3.6 ADS-B, 3.9 WAM) and the radar target stage (3.4) by
information fusion.

The paper's sensor stage is a Kalman filter that takes each track estimate as a measurement of the
biases of the sensors feeding it, with the range terms re-interpreted as range bias plus an unknown
transponder delay (inflated, correlated uncertainty). Done literally, each track's wide prior
``C_sensor`` would be counted once per track (estimation note 2). Here the fusion is exact: the track
stage returns information without any prior, the information of all aircraft is summed, the priors
are added once, and the transponder delays are kept as explicit parameters ``d_j^ssr, d_j^modes``
with their physical prior N(0, σ_tr²). Marginalising the delays is exactly the paper's inflated and
correlated range-term covariance; keeping them gives the target stage (3.4) from the same solve,
with the uncertainty of the sensor biases propagated into every delay.

Unobservable directions are fixed by the contract's conventions as hard linear constraints
(estimation note 3): the fleet-mean transponder delay of each reply mode is zero, and the mean of
the radar channels' time biases is zero (only differences of time biases are observable).

The joint information at the final estimate is the Fisher information of the whole batch problem
(all segments and biases; segment kinematics eliminated by Schur complement), so its constrained
inverse is the Cramér-Rao bound of this data set (note 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from estimator.problem import MODE_NONE, N_TERMS, Problem
from estimator.track_stage import TrackPart
from estimator.types import RadarTerm

PRIOR_SIGMA = np.array([1000.0, 1e-3, 2.0, 0.5, 0.5, 10.0])
"""Wide prior 1-sigma of each radar term (C_sensor of paper 3.1), RADAR_TERMS order."""

OBSERVABLE_VARIANCE_RATIO_WIDE = 0.01
"""A channel term (uninformative prior) is observable when the data cut its prior variance 100-fold."""
OBSERVABLE_VARIANCE_RATIO_DELAY = 0.5
"""A transponder delay (physical prior N(0, σ_tr²)) is observable when the data carry most of its information."""


@dataclass
class FusionResult:
    x: np.ndarray  # (P,) new joint estimate
    step: np.ndarray  # (P,) Gauss–Newton correction applied
    sigma: np.ndarray  # (P,) 1-sigma of the constrained posterior (CRLB at the estimate)
    theta_cov: np.ndarray  # (6C, 6C) covariance of the channel terms
    active: np.ndarray  # (P,) bool: parameter carried by data
    observable: np.ndarray  # (P,) bool
    prior_sigma: np.ndarray  # (P,)
    crlb: np.ndarray | None = None  # (P,) sigma of the joint problem's Cramér-Rao bound
    shift_s: float = 0.0  # time-reference shift applied to every time bias


def assemble_information(size: int, parts: list[TrackPart]) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the aircraft's information blocks: Λ (P,P), η (P,)."""
    Lam = np.zeros((size, size))
    eta = np.zeros(size)
    for part in parts:
        for blk in part.blocks:
            Lam[np.ix_(blk.index, blk.index)] += blk.info
            eta[blk.index] += blk.vector
    return Lam, eta


PRIOR_TIME_SIGMA_S = 10.0
"""Wide prior 1-sigma of an ADS-B or WAM time bias."""
PRIOR_CELL_SIGMA_M = 500.0
"""Wide prior 1-sigma of a WAM cell's X/Y bias."""
MIN_CELL_REPORTS = 20
"""Fewest WAM reports inside segments for a cell's bias to count as observable."""


def active_parameters(size: int, parts: list[TrackPart]) -> np.ndarray:
    """(P,) bool: parameters some measurement depends on (a delay only if its aircraft has plots of that
    reply mode, a cell only if reports of it lie in a segment)."""
    active = np.zeros(size, dtype=bool)
    for part in parts:
        for blk in part.blocks:
            active[blk.index] = True
    return active


def prior_sigmas(problem: Problem) -> np.ndarray:
    """(P,) prior 1-sigma of every parameter (all zero-mean)."""
    idx = problem.index
    return np.concatenate(
        [
            np.tile(PRIOR_SIGMA, idx.n_channels),
            np.full(2 * idx.n_tracks, problem.options.transponder_delay_sigma_m),
            np.full(idx.n_adsb, PRIOR_TIME_SIGMA_S),
            np.full(2 * idx.n_cells, PRIOR_CELL_SIGMA_M),
            np.full(idx.n_wam, PRIOR_TIME_SIGMA_S),
        ]
    )


def time_columns(problem: Problem) -> np.ndarray:
    """Indices of every time-bias parameter (radar channels, ADS-B aircraft, WAM sensors)."""
    idx = problem.index
    return np.concatenate(
        [
            N_TERMS * np.arange(idx.n_channels) + RadarTerm.TIME_BIAS,
            idx.adsb_time(np.arange(idx.n_adsb)),
            idx.wam_time(np.arange(idx.n_wam)),
        ]
    ).astype(np.int64)


def adsb_columns(problem: Problem, active: np.ndarray) -> np.ndarray:
    cols = np.asarray(problem.index.adsb_time(np.arange(problem.index.n_adsb)), dtype=np.int64)
    return cols[active[cols]]


def constraint_matrix(problem: Problem, active: np.ndarray) -> np.ndarray:
    """Rows of the linear conventions ``Cx = 0`` over the full parameter vector.

    - time reference: the mean ADS-B latency of the aircraft with ADS-B information is zero when any
      ADS-B time bias is estimated (GPS time), otherwise the mean time bias of the radar channels is zero;
    - for each reply mode, the sum of the active delays of that mode = 0 (fleet mean delay zero).
    """
    idx = problem.index
    rows = []
    t_cols = adsb_columns(problem, active)
    if t_cols.size == 0:
        t_cols = np.array([N_TERMS * c + RadarTerm.TIME_BIAS for c in range(idx.n_channels)])
        t_cols = t_cols[active[t_cols]]
    if t_cols.size:
        r = np.zeros(idx.size)
        r[t_cols] = 1.0 / t_cols.size
        rows.append(r)
    for mode in (0, 1):
        cols = np.asarray(idx.delay(np.arange(idx.n_tracks), mode))
        cols = cols[active[cols]]
        if cols.size:
            r = np.zeros(idx.size)
            r[cols] = 1.0 / cols.size
            rows.append(r)
    return np.array(rows).reshape(len(rows), idx.size)


def constrained_gaussian(Lam: np.ndarray, eta: np.ndarray, C: np.ndarray, c0: np.ndarray):
    """Maximiser and covariance of the Gaussian with information (Λ, η) subject to ``C δ = c0``.

    δ = P η − P Cᵀ (C P Cᵀ)⁻¹ (C P η − c0),  P_c = P − P Cᵀ (C P Cᵀ)⁻¹ C P,  P = Λ⁻¹.
    Shapes: Λ (p,p) positive definite, η (p,), C (q,p), c0 (q,).
    """
    cho = scipy.linalg.cho_factor(Lam, lower=True, check_finite=False)
    P = scipy.linalg.cho_solve(cho, np.eye(Lam.shape[0]), check_finite=False)
    delta = P @ eta
    if C.shape[0]:
        PC = P @ C.T
        S = C @ PC
        delta = delta - PC @ np.linalg.solve(S, C @ delta - c0)
        P = P - PC @ np.linalg.solve(S, PC.T)
    return delta, 0.5 * (P + P.T)


def _data_determined(P_post: np.ndarray, prior_sigma: np.ndarray, C: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """Which parameters the data determine: posterior variance < ratio × constrained prior variance.

    ``ratio`` (p,): :data:`OBSERVABLE_VARIANCE_RATIO_WIDE` for channel terms, whose priors are wide
    on purpose, :data:`OBSERVABLE_VARIANCE_RATIO_DELAY` for transponder delays.

    The constrained prior (priors and conventions, no data) is P₀ − P₀Cᵀ(CP₀Cᵀ)⁻¹CP₀ with P₀ = diag(σ²).
    A parameter that the conventions alone fix (e.g. the time bias of the only radar channel: zero by
    definition) has no prior variance left and is reported as not observable, not as exact.
    """
    P0 = prior_sigma**2
    v0 = P0.copy()
    if C.shape[0]:
        PC = P0[:, None] * C.T
        v0 = P0 - np.einsum("ij,jk,ik->i", PC, np.linalg.inv(C @ PC), PC)
    post = np.diag(P_post)
    return (v0 > 1e-12 * P0) & (post < ratio * v0)


def fuse_radar(problem: Problem, x: np.ndarray, parts: list[TrackPart]) -> FusionResult:
    """Sensor + target stage: one Gauss–Newton step of the joint radar parameters.

    The track information is about corrections δ to the current estimate ``x``; the priors N(0, σ²)
    apply to x + δ, hence ``η − Λ_prior x``. Parameters without data (delays of reply modes an
    aircraft never used) are left out of the solve and keep their prior.
    """
    idx = problem.index
    Lam_d, eta_d = assemble_information(idx.size, parts)
    psig = prior_sigmas(problem)
    active = active_parameters(idx.size, parts)
    a = np.flatnonzero(active)
    Lam = Lam_d[np.ix_(a, a)] + np.diag(psig[a] ** -2)
    eta = eta_d[a] - x[a] / psig[a] ** 2
    C_full = constraint_matrix(problem, active)
    C = C_full[:, a]
    c0 = -C_full @ x
    delta_a, P_a = constrained_gaussian(Lam, eta, C, c0)
    step = np.zeros(idx.size)
    step[a] = delta_a
    sigma = psig.copy()
    sigma[a] = np.sqrt(np.maximum(np.diag(P_a), 0.0))
    nt = N_TERMS * idx.n_channels
    theta_cov = np.diag(psig[:nt] ** 2)
    ta = a[a < nt]
    theta_cov[np.ix_(ta, ta)] = P_a[: ta.size, : ta.size]
    observable = np.zeros(idx.size, dtype=bool)
    observable[a] = _data_determined(P_a, psig[a], C, observability_ratio(problem)[a])
    observable &= _enough_cell_reports(problem)
    return FusionResult(
        x=x + step,
        step=step,
        sigma=sigma,
        theta_cov=theta_cov,
        active=active,
        observable=observable,
        prior_sigma=psig,
        crlb=sigma.copy(),
    )


def observability_ratio(problem: Problem) -> np.ndarray:
    idx = problem.index
    ratio = np.full(idx.size, OBSERVABLE_VARIANCE_RATIO_WIDE)
    ratio[N_TERMS * idx.n_channels : idx.radar_size] = OBSERVABLE_VARIANCE_RATIO_DELAY
    return ratio


def _enough_cell_reports(problem: Problem) -> np.ndarray:
    """(P,) False for the X/Y biases of WAM cells with fewer than MIN_CELL_REPORTS reports in segments."""
    idx = problem.index
    ok = np.ones(idx.size, dtype=bool)
    if idx.n_cells and problem.adsb_wam is not None:
        counts = np.bincount(problem.adsb_wam.cell[problem.adsb_wam.cell >= 0], minlength=idx.n_cells)
        few = np.flatnonzero(counts < MIN_CELL_REPORTS)
        ok[idx.cell(few, 0)] = False
        ok[idx.cell(few, 1)] = False
    return ok


def fuse_adsb_wam_staged(
    problem: Problem,
    x: np.ndarray,
    parts: list[TrackPart],
    theta_cov: np.ndarray,
    radar_sigma: np.ndarray,
    joint_bound: bool = True,
) -> FusionResult:
    """ADS-B/WAM sensor and target stages with the radar biases fixed (paper 3.5–3.9, staged mode).

    One Gauss–Newton step of the ADS-B/WAM parameters a (ADS-B time biases, WAM cells, WAM time biases) on
    the radar-corrected data: δ_a = Λ_aa⁻¹ (η_a − Λ_prior x_a). The radar estimate r is not revisited,
    but its uncertainty is carried over (consider covariance): with S = −Λ_aa⁻¹ Λ_ar,
    Cov(a) = Λ_aa⁻¹ + S P_r Sᵀ, Cov(a, r) = S P_r (P_r: θ block, delays' marginal variances).
    Then the time reference of the contract: every time bias is shifted by μ, the mean latency of the
    ADS-B aircraft, with Var(x_i − μ) = Var(x_i) − 2 Cov(x_i, μ) + Var(μ).
    ``crlb`` is the bound of the joint problem (all sensors at once), for comparison; ``joint_bound`` False
    leaves it out (None): a dense solve of every active parameter (seconds on a day of 2,000 aircraft), which
    only the report of the last pass reads.
    """
    idx = problem.index
    Lam_d, eta_d = assemble_information(idx.size, parts)
    psig = prior_sigmas(problem)
    active = active_parameters(idx.size, parts)
    nr = idx.radar_size
    aux_a = np.flatnonzero(active[nr:]) + nr
    rad_a = np.flatnonzero(active[:nr])
    L_aa = Lam_d[np.ix_(aux_a, aux_a)] + np.diag(psig[aux_a] ** -2)
    e_a = eta_d[aux_a] - x[aux_a] / psig[aux_a] ** 2
    cho = scipy.linalg.cho_factor(L_aa, lower=True)
    delta = scipy.linalg.cho_solve(cho, e_a)
    Pinv = scipy.linalg.cho_solve(cho, np.eye(aux_a.size))
    S = -Pinv @ Lam_d[np.ix_(aux_a, rad_a)]
    nt = N_TERMS * idx.n_channels
    P_r = np.diag(radar_sigma[rad_a] ** 2)
    th = rad_a < nt
    P_r[np.ix_(th, th)] = theta_cov[np.ix_(rad_a[th], rad_a[th])]
    cov_aa = Pinv + S @ P_r @ S.T
    cov_ar = S @ P_r
    x_new = x.copy()
    x_new[aux_a] += delta
    var = radar_sigma**2
    var[aux_a] = np.diag(cov_aa)
    adsb = adsb_columns(problem, active)
    shift_s = 0.0
    if adsb.size:
        ia = np.searchsorted(aux_a, adsb)
        shift_s = float(x_new[adsb].mean())
        var_mu = float(cov_aa[np.ix_(ia, ia)].mean())
        tcols = time_columns(problem)
        tcols = tcols[active[tcols]]
        for i in tcols:
            if i >= nr:
                cov_i_mu = float(cov_aa[np.searchsorted(aux_a, i), ia].mean())
            else:
                cov_i_mu = float(cov_ar[ia, np.searchsorted(rad_a, i)].mean())
            var[i] = var[i] - 2.0 * cov_i_mu + var_mu
        x_new[tcols] -= shift_s
    sigma = np.sqrt(np.maximum(var, 0.0))
    sigma[~active] = psig[~active]
    crlb = None
    if joint_bound:  # the joint bound, for comparison with what the staged estimator achieves
        a = np.flatnonzero(active)
        C = constraint_matrix(problem, active)[:, a]
        _, P_joint = constrained_gaussian(
            Lam_d[np.ix_(a, a)] + np.diag(psig[a] ** -2), np.zeros(a.size), C, np.zeros(C.shape[0])
        )
        crlb = psig.copy()
        crlb[a] = np.sqrt(np.maximum(np.diag(P_joint), 0.0))
    observable = np.zeros(idx.size, dtype=bool)
    prior_var = psig[aux_a] ** 2
    observable[aux_a] = np.diag(cov_aa) < observability_ratio(problem)[aux_a] * prior_var
    observable[:nr] = False  # filled from the radar stage by the caller
    observable &= _enough_cell_reports(problem)
    step = np.zeros(idx.size)
    step[aux_a] = delta
    return FusionResult(
        x=x_new,
        step=step,
        sigma=sigma,
        theta_cov=theta_cov,
        active=active,
        observable=observable,
        prior_sigma=psig,
        crlb=crlb,
        shift_s=shift_s,
    )


__all__ = [
    "FusionResult",
    "fuse_radar",
    "fuse_adsb_wam_staged",
    "time_columns",
    "assemble_information",
    "constrained_gaussian",
    "constraint_matrix",
    "prior_sigmas",
    "MODE_NONE",
]
