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

The information is held sparse and solved through its arrowhead structure (:mod:`estimator.arrowhead`):
each aircraft's own terms (its delays, its ADS-B time bias) are eliminated aircraft by aircraft onto the
shared sensor terms, so the memory grows with the number of aircraft, not with its square.

In staged mode the ADS-B/WAM stage (:func:`fuse_adsb_wam_staged`) holds the radar channel terms and solves
every aircraft's own terms again, the delays among them: the target stage (3.4) on all of the aircraft's
data, where the paper's uses its radar plots alone. On 30 seeds of the ``full`` scenario that takes the
delays' RMS error from 1.23 to 1.00 of the joint bound (``python -m bench.montecarlo --preset full``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

from estimator.arrowhead import (
    ArrowheadInformation,
    ConstrainedInverse,
    constrained_solution,
    owners,
    sparse_information,
)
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


def _data_determined(post: np.ndarray, prior_sigma: np.ndarray, C: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """Which parameters the data determine: posterior variance ``post`` (p,) < ratio × constrained prior
    variance.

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
    return (v0 > 1e-12 * P0) & (post < ratio * v0)


def fuse_radar(problem: Problem, x: np.ndarray, parts: list[TrackPart]) -> FusionResult:
    """Sensor + target stage: one Gauss–Newton step of the joint radar parameters.

    The track information is about corrections δ to the current estimate ``x``; the priors N(0, σ²)
    apply to x + δ, hence ``η − Λ_prior x``. Parameters without data (delays of reply modes an
    aircraft never used) are left out of the solve and keep their prior. The solve and the marginal
    variances go through the arrowhead form of the information (:mod:`estimator.arrowhead`): the aircraft's
    own terms are eliminated aircraft by aircraft, so nothing of size P × P is formed.
    """
    idx = problem.index
    psig = prior_sigmas(problem)
    active = active_parameters(idx.size, parts)
    a = np.flatnonzero(active)
    Lam_d, eta_d = sparse_information(idx.size, parts, a)
    arrow = ArrowheadInformation.factor(_with_prior(Lam_d, psig[a]), *owners(idx, a))
    eta = eta_d - x[a] / psig[a] ** 2
    C_full = constraint_matrix(problem, active)
    nt = N_TERMS * idx.n_channels
    ta = a[a < nt]
    delta_a, var_a, theta_a = constrained_solution(arrow, eta, C_full[:, a], -C_full @ x, np.arange(ta.size))
    step = np.zeros(idx.size)
    step[a] = delta_a
    sigma = psig.copy()
    sigma[a] = np.sqrt(np.maximum(var_a, 0.0))
    theta_cov = np.diag(psig[:nt] ** 2)
    theta_cov[np.ix_(ta, ta)] = theta_a
    observable = np.zeros(idx.size, dtype=bool)
    observable[a] = _data_determined(var_a, psig[a], C_full[:, a], observability_ratio(problem)[a])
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


def _with_prior(Lam: scipy.sparse.csr_array, prior_sigma: np.ndarray) -> scipy.sparse.csr_array:
    """Λ + diag(σ⁻²): the data's information plus the zero-mean priors."""
    return scipy.sparse.csr_array(Lam + scipy.sparse.diags_array(prior_sigma**-2.0))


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
    """ADS-B/WAM sensor and target stages with the radar channel biases fixed (paper 3.4–3.9, staged mode).

    One Gauss–Newton step of the free parameters f — every aircraft's own terms (its two transponder delays,
    its ADS-B time bias) and the WAM terms (cells, WAM time biases) — on the radar-corrected data, under the
    delay conventions C_d f = c0 (fleet-mean delay of each reply mode zero):
    δ_f = P_c (η_f − Λ_prior x_f) + E c0 with P_c = P − P C_dᵀ (C_d P C_dᵀ)⁻¹ C_d P, P = Λ_ff⁻¹
    (:class:`estimator.arrowhead.ConstrainedInverse`). The delays are the paper's target stage (3.4) taken
    again with the aircraft's ADS-B and WAM reports beside its radar plots: those fix the aircraft's position,
    which the radar plots alone share with the delay. The channel terms θ are not revisited, but their
    uncertainty is carried over (consider covariance): with S = −P_c Λ_fθ,
    Cov(f) = P_c + S P_θ Sᵀ, Cov(f, θ) = S P_θ (P_θ: ``theta_cov``'s block).
    With P_θ = R Rᵀ and M = Λ_fθ R (f × θ, sparse), diag Cov(f) = diag P_c + diag(P_c M Mᵀ P_c), through the
    arrowhead form of Λ_ff (:mod:`estimator.arrowhead`); nothing of size P × P is formed.
    Then the time reference of the contract: every time bias is shifted by μ = wᵀx, the mean latency of the
    ADS-B aircraft (w = 1/n on their columns), with Var(x_i − μ) = Var(x_i) − 2 Cov(x_i, μ) + Var(μ):
    Cov(f, μ) = Cov(f) w and Cov(θ, μ) = −R Mᵀ P_c w.
    ``crlb`` is the bound of the joint problem (all sensors at once), for comparison; ``joint_bound`` False
    leaves it out (None): only the report of the last pass reads it.
    """
    idx = problem.index
    psig = prior_sigmas(problem)
    active = active_parameters(idx.size, parts)
    act = np.flatnonzero(active)
    nt = N_TERMS * idx.n_channels
    Lam_d, eta_d = sparse_information(idx.size, parts, act)
    rad_p = np.flatnonzero(act < nt)  # positions in the active order; the channel terms come first
    aux_p = np.flatnonzero(act >= nt)
    rad_a, aux_a = act[rad_p], act[aux_p]
    aux_rows = Lam_d[aux_p]
    arrow = ArrowheadInformation.factor(_with_prior(aux_rows[:, aux_p], psig[aux_a]), *owners(idx, aux_a))
    C_full = constraint_matrix(problem, active)
    C = C_full[np.flatnonzero(np.abs(C_full[:, nt : idx.radar_size]).sum(axis=1) > 0)]  # the delay conventions
    C_a = C[:, aux_a]
    pc = ConstrainedInverse.of(arrow, C_a)
    delta = pc.solution(eta_d[aux_p] - x[aux_a] / psig[aux_a] ** 2, C_a, -C @ x)
    R = _radar_root(theta_cov, rad_a)
    M = scipy.sparse.csr_array(aux_rows[:, rad_p] @ R)
    var_aux = pc.diagonal() + pc.quadratic_diagonal(M)
    x_new = x.copy()
    x_new[aux_a] += delta
    var = radar_sigma**2
    var[aux_a] = var_aux
    adsb = adsb_columns(problem, active)
    shift_s = 0.0
    if adsb.size:
        w = np.zeros(aux_a.size)
        w[np.searchsorted(aux_a, adsb)] = 1.0 / adsb.size
        y = pc.apply(w)
        MTy = M.T @ y
        cov_aux_mu = y + pc.apply(M @ MTy)
        cov_rad_mu = -(R @ MTy)
        shift_s = float(x_new[adsb].mean())
        var_mu = float(w @ cov_aux_mu)
        tcols = time_columns(problem)
        tcols = tcols[active[tcols]]
        for i in tcols:
            if i >= nt:
                cov_i_mu = float(cov_aux_mu[np.searchsorted(aux_a, i)])
            else:
                cov_i_mu = float(cov_rad_mu[np.searchsorted(rad_a, i)])
            var[i] = var[i] - 2.0 * cov_i_mu + var_mu
        x_new[tcols] -= shift_s
    sigma = np.sqrt(np.maximum(var, 0.0))
    sigma[~active] = psig[~active]
    crlb = None
    if joint_bound:  # the joint bound, for comparison with what the staged estimator achieves
        joint = ArrowheadInformation.factor(_with_prior(Lam_d, psig[act]), *owners(idx, act))
        _, var_joint, _ = constrained_solution(
            joint, np.zeros(act.size), C_full[:, act], np.zeros(C_full.shape[0]), np.arange(0)
        )
        crlb = psig.copy()
        crlb[act] = np.sqrt(np.maximum(var_joint, 0.0))
    observable = np.zeros(idx.size, dtype=bool)
    ratio = observability_ratio(problem)
    delays = aux_a < idx.radar_size
    observable[aux_a[delays]] = _data_determined(
        var_aux[delays], psig[aux_a[delays]], C_a[:, delays], ratio[aux_a[delays]]
    )
    observable[aux_a[~delays]] = var_aux[~delays] < ratio[aux_a[~delays]] * psig[aux_a[~delays]] ** 2
    observable[:nt] = False  # filled from the radar stage by the caller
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


def _radar_root(theta_cov: np.ndarray, rad_a: np.ndarray) -> scipy.sparse.csr_array:
    """R (r,r) with R Rᵀ = P_θ, the radar estimate's covariance on the active channel terms ``rad_a``: the
    block of ``theta_cov`` (positive semi-definite: the time reference makes it singular, so R = V √λ from its
    eigen-decomposition)."""
    lam, V = np.linalg.eigh(theta_cov[np.ix_(rad_a, rad_a)])
    return scipy.sparse.csr_array(V * np.sqrt(np.maximum(lam, 0.0)))


__all__ = [
    "FusionResult",
    "fuse_radar",
    "fuse_adsb_wam_staged",
    "time_columns",
    "sparse_information",
    "constraint_matrix",
    "prior_sigmas",
    "MODE_NONE",
]
