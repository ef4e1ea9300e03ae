"""Goodness of fit of a segment's constant-velocity model beyond χ²: a curvature test and the serial
correlation of its residuals.

A model error — a leg that is not what the kinematic model assumes (an unmodelled acceleration, a gentle
turn, a path of another shape) — leaves residuals that vary smoothly along the segment: neighbours in time
agree in sign. χ²/dof barely moves when the misfit is small next to the noise of one plot, but the
correlation of consecutive residuals sees it, because it accumulates over the whole segment.

For the n residuals r_k (2,) of a segment in time order, whitened with their weights W_k = R_k⁻¹
(u_k = L_kᵀ r_k, W_k = L_k L_kᵀ, so u_k ~ N(0, I₂) under the model), the lag-1 autocorrelation and its
normal score are::

    ρ = Σ_{k<n} u_k·u_{k+1} / Σ_k |u_k|²,        z = ρ · sqrt(2 n)

(E[u_k·u_{k+1}] = 0 and Var = 2 for independent u, Σ|u|² ≈ 2n, so z ~ N(0, 1) for large n; the fit's own
leverage makes residuals slightly *negatively* correlated, which only lowers z: the test is conservative).
The errors a straight-leg model meets most — an unmodelled acceleration, a leg that bows — are quadratic in
time, and for those the most powerful test is on the quadratic term itself: with τ_k the time from the
segment's reference, M_j = Σ τ_k^j W_k (2×2), the residuals' moment g = Σ τ_k² W_k r_k (2,) and the
information of a quadratic term once position and velocity are eliminated (a Schur complement)::

    Q = M₄ − [M₂ M₃] [[M₀, M₁], [M₁, M₂]]⁻¹ [M₂; M₃],        T = gᵀ Q⁻¹ g  ~ χ²₂ under the model

(the residuals r are at the segment's own least-squares kinematics, so g has covariance Q). A segment fails
when T > χ²₂(1 − α/2) or z > z(1 − α/2) (one-sided: model errors give positive correlation), α =
``EstimationOptions.gof_significance``; its plots then leave the following passes (counted as
``model_misfit``), and the bands of what is left are what the report gives. The false-alarm rate on data
that fit the model is measured by ``python -m bench.montecarlo`` (printed as "segments rejected").
"""

from __future__ import annotations

import numpy as np


def whiten(r: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(n,2) u = Lᵀ r with W = L Lᵀ (Cholesky of each 2×2 weight, W (n,2,2), r (n,2)): uᵀu = rᵀ W r."""
    l00 = np.sqrt(W[:, 0, 0])
    l10 = W[:, 1, 0] / l00
    l11 = np.sqrt(np.maximum(W[:, 1, 1] - l10**2, 0.0))
    return np.column_stack([l00 * r[:, 0] + l10 * r[:, 1], l11 * r[:, 1]])


def serial_correlation_z(segment: np.ndarray, r: np.ndarray, W: np.ndarray, n_segments: int) -> np.ndarray:
    """(n_segments,) normal score z of the lag-1 autocorrelation of each segment's whitened residuals.

    ``segment`` (n,) local segment index of each residual, rows grouped by segment and in time order within
    it; ``r`` (n,2) residuals; ``W`` (n,2,2) their weights. Segments with fewer than three residuals get 0.
    """
    z = np.zeros(n_segments)
    if segment.size < 2:
        return z
    u = whiten(r, W)
    same = segment[1:] == segment[:-1]
    lag = np.einsum("nd,nd->n", u[1:], u[:-1]) * same
    num = np.bincount(segment[1:], weights=lag, minlength=n_segments)
    den = np.bincount(segment, weights=np.einsum("nd,nd->n", u, u), minlength=n_segments)
    n = np.bincount(segment, minlength=n_segments)
    ok = (n >= 3) & (den > 0)
    z[ok] = num[ok] / den[ok] * np.sqrt(2.0 * n[ok])
    return z


def curvature_chi2(segment: np.ndarray, tau: np.ndarray, r: np.ndarray, W: np.ndarray, n_segments: int) -> np.ndarray:
    """(n_segments,) T = gᵀ Q⁻¹ g of the quadratic-term test (module docstring), χ²₂ under the model.

    ``segment`` (n,) local segment index, ``tau`` (n,) time from the segment's reference (s), ``r`` (n,2)
    residuals at the segment's least-squares kinematics, ``W`` (n,2,2) weights. Segments whose moments are
    singular (fewer than three distinct times) get 0.
    """
    out = np.zeros(n_segments)
    if segment.size == 0:
        return out
    scale = np.maximum(np.abs(tau).max(), 1.0)
    t = tau / scale  # conditioning: τ in units of the longest half-span
    M = np.empty((5, n_segments, 2, 2))
    t_j = np.ones_like(t)
    for j in range(5):  # W is symmetric: three moments per power of τ
        for a, b in ((0, 0), (0, 1), (1, 1)):
            M[j, :, a, b] = np.bincount(segment, weights=t_j * W[:, a, b], minlength=n_segments)
        M[j, :, 1, 0] = M[j, :, 0, 1]
        t_j = t_j * t
    Wr = np.einsum("nab,nb->na", W, r)
    g = np.column_stack([np.bincount(segment, weights=t**2 * Wr[:, a], minlength=n_segments) for a in (0, 1)])
    A = np.block([[M[0], M[1]], [M[1], M[2]]])  # (S,4,4)
    B = np.concatenate([M[2], M[3]], axis=1)  # (S,4,2)
    n = np.bincount(segment, minlength=n_segments)
    ok = n >= 4
    ok[ok] = np.linalg.cond(A[ok]) < 1e12
    if not ok.any():
        return out
    Q = M[4][ok] - np.transpose(B[ok], (0, 2, 1)) @ np.linalg.solve(A[ok], B[ok])
    Q = 0.5 * (Q + np.transpose(Q, (0, 2, 1)))
    good = np.linalg.det(Q) > 0
    sel = np.flatnonzero(ok)[good]
    out[sel] = np.einsum("sa,sa->s", g[sel], np.linalg.solve(Q[good], g[sel][:, :, None])[:, :, 0])
    return out
