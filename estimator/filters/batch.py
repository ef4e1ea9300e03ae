"""Batch weighted least squares in information form over all segments and biases (reference, note 1)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from estimator.filters.measurements import TrackMeasurements, _prepare, sensor_order
from estimator.filters.models import initial_covariance


# ----------------------------------------------------------------------------------------------
# Reference 2: batch weighted least squares, information form
# ----------------------------------------------------------------------------------------------


def batch_information_solution(
    measurements: TrackMeasurements | Sequence[tuple],
    segments: Any,
    sigma_pos: float,
    sigma_vel: float,
    priors: Mapping[Hashable, Any],
) -> tuple[np.ndarray, np.ndarray]:
    """Joint weighted least squares of all segments and biases (estimation note 1), fixed ``H_b`` only.

    Unknowns ``θ = [s_1, ..., s_G, b_1, ..., b_M]``: ``s_g`` (4,) the kinematics of segment ``g`` at the time
    ``t_g`` of its first measurement, ``b_n`` (m_n,) the sensor biases in order of first appearance.
    Measurement ``k`` of segment ``g``, sensor ``n``: ``z_k = H_pos F(t_k - t_g) s_g + H_b,k b_n + e_k``,
    ``e_k ~ N(0, R_k)`` (the ``b`` term absent without bias terms).  Priors (the filters' ones):
    ``s_g ~ N((z_{first of g}, segment_velocity[g]), C_00)`` (eq. 5), ``b_n ~ N(0, C_sensor,n)``.
    Information form ``Λ = Σ_priors C^{-1} + Σ_k J_k^T R_k^{-1} J_k``,
    ``η = Σ_priors C^{-1} μ + Σ_k J_k^T R_k^{-1} z_k``, ``θ̂ = Λ^{-1} η``, ``cov θ̂ = Λ^{-1}``
    (Cholesky).  For linear ``H`` this is the Kalman filters' result.

    Returns ``x`` (4 + Σ m_n,) = [last segment's kinematics propagated to the last measurement time,
    biases], and ``P`` its covariance, in the layout of :func:`full_state`.
    """
    tm, priors = _prepare(measurements, segments, sigma_pos, sigma_vel, priors)
    if tm.H_b_fn is not None:
        raise ValueError("batch_information_solution needs fixed H_b arrays (TrackMeasurements.H_b_fn must be None)")
    n = len(tm)
    starts = tm.segment_starts()
    G = starts.shape[0]
    run_of = np.cumsum(np.isin(np.arange(n), starts)) - 1  # (n,) index of each measurement's segment run
    keys = sensor_order(tm)
    offset = {}
    pos = 4 * G
    for kk in keys:
        offset[kk] = pos
        pos += priors[kk].shape[0]
    D = pos
    Lam = np.zeros((D, D))
    eta = np.zeros(D)

    c00_inv = np.linalg.inv(initial_covariance(sigma_pos, sigma_vel))
    for g, k0 in enumerate(starts):
        mu = np.concatenate([tm.z[k0], tm.segment_velocity[tm.segment[k0]]])
        Lam[4 * g : 4 * g + 4, 4 * g : 4 * g + 4] += c00_inv
        eta[4 * g : 4 * g + 4] += c00_inv @ mu
    for kk in keys:  # zero prior mean: no eta term
        o, m = offset[kk], priors[kk].shape[0]
        Lam[o : o + m, o : o + m] += scipy.linalg.cho_solve(scipy.linalg.cho_factor(priors[kk]), np.eye(m))

    for k in range(n):
        g = run_of[k]
        T = tm.t[k] - tm.t[starts[g]]
        J_kin = np.array([[1.0, 0.0, T, 0.0], [0.0, 1.0, 0.0, T]])
        W = np.linalg.inv(tm.R[k])
        idx = np.arange(4 * g, 4 * g + 4)
        J = J_kin
        kk = tm.key[k]
        if kk is not None:
            m = int(tm.sizes[k])
            idx = np.concatenate([idx, np.arange(offset[kk], offset[kk] + m)])
            J = np.hstack([J_kin, tm.H_b[k, :, :m]])
        Lam[np.ix_(idx, idx)] += J.T @ W @ J
        eta[idx] += J.T @ W @ tm.z[k]

    Lam = 0.5 * (Lam + Lam.T)
    cho = scipy.linalg.cho_factor(Lam)
    theta = scipy.linalg.cho_solve(cho, eta)
    cov = scipy.linalg.cho_solve(cho, np.eye(D))
    cov = 0.5 * (cov + cov.T)

    # Map to [last kinematics at the last time, biases].
    T_last = tm.t[n - 1] - tm.t[starts[G - 1]]
    A = np.zeros((D - 4 * (G - 1), D))
    A[:4, 4 * (G - 1) : 4 * G] = [[1.0, 0.0, T_last, 0.0], [0.0, 1.0, 0.0, T_last], [0, 0, 1, 0], [0, 0, 0, 1]]
    A[4:, 4 * G :] = np.eye(D - 4 * G)
    return A @ theta, A @ cov @ A.T
