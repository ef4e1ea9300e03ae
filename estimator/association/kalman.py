"""Kalman filtering on the plane: the motion models, predict/update, and the Rauch-Tung-Striebel smoother.

State per axis of order ``m`` (``m = 2``: position, velocity; ``m = 3``: plus acceleration), stacked
``[x-axis block, y-axis block]``, dimension ``d = 2 m``; positions at indices 0 and ``m``. A measurement
is a plane position ``z`` (2,) with covariance ``R = [[r00, r01], [r01, r11]]`` and ``H`` picking the two
positions. All kernels are numba loops (``cache=True``) writing into caller-provided scratch arrays.

* :func:`motion_model`: ``F``, ``Q`` of the white-acceleration (m = 2) or white-jerk (m = 3) model;
* :func:`predict`: ``x = F x``, ``P = F P F^T + Q``;
* :func:`update`: ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x += K nu``, ``P -= K H P``;
* :func:`smooth_strands`: forward filter and RTS backward pass over every strand (step 1 of
  :mod:`estimator.association`), giving the smoothed trajectory of :mod:`estimator.association.trajectory`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["motion_model", "predict", "update", "inv_spd", "smooth_strands"]


@njit(cache=True)
def motion_model(dt, m, q, F, Q):
    """Transition ``F`` and process noise ``Q`` of the white-noise model of order ``m`` over ``dt >= 0``.

    m = 2 (white acceleration, density q): ``F = [[1, dt], [0, 1]]``, ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``;
    m = 3 (white jerk): ``F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]``,
    ``Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]`` (per axis).
    """
    d = 2 * m
    for i in range(d):
        for j in range(d):
            F[i, j] = 0.0
            Q[i, j] = 0.0
    dt2 = dt * dt
    dt3 = dt2 * dt
    for ax in range(2):
        o = ax * m
        if m == 2:
            F[o, o] = 1.0
            F[o, o + 1] = dt
            F[o + 1, o + 1] = 1.0
            Q[o, o] = q * dt3 / 3.0
            Q[o, o + 1] = q * dt2 / 2.0
            Q[o + 1, o] = q * dt2 / 2.0
            Q[o + 1, o + 1] = q * dt
        else:
            F[o, o] = 1.0
            F[o, o + 1] = dt
            F[o, o + 2] = 0.5 * dt2
            F[o + 1, o + 1] = 1.0
            F[o + 1, o + 2] = dt
            F[o + 2, o + 2] = 1.0
            Q[o, o] = q * dt3 * dt2 / 20.0
            Q[o, o + 1] = q * dt2 * dt2 / 8.0
            Q[o, o + 2] = q * dt3 / 6.0
            Q[o + 1, o + 1] = q * dt3 / 3.0
            Q[o + 1, o + 2] = q * dt2 / 2.0
            Q[o + 2, o + 2] = q * dt
            Q[o + 1, o] = Q[o, o + 1]
            Q[o + 2, o] = Q[o, o + 2]
            Q[o + 2, o + 1] = Q[o + 1, o + 2]


@njit(cache=True)
def predict(X, P, F, Q, d, Xp, Pp, T):
    """``Xp = F X``, ``Pp = F P F^T + Q`` (``T`` scratch d x d)."""
    for i in range(d):
        s = 0.0
        for k in range(d):
            s += F[i, k] * X[k]
        Xp[i] = s
    for i in range(d):
        for j in range(d):
            s = 0.0
            for k in range(d):
                s += F[i, k] * P[k, j]
            T[i, j] = s
    for i in range(d):
        for j in range(d):
            s = Q[i, j]
            for k in range(d):
                s += T[i, k] * F[j, k]
            Pp[i, j] = s


@njit(cache=True)
def update(Xp, Pp, zx, zy, r00, r01, r11, m, d, X, P, K0, K1):
    """Kalman update with a plane position ``z`` of covariance ``R``; returns ``nu^T S^-1 nu``."""
    a = Pp[0, 0] + r00
    b = Pp[0, m] + r01
    c = Pp[m, m] + r11
    det = a * c - b * b
    i00 = c / det
    i01 = -b / det
    i11 = a / det
    nx = zx - Xp[0]
    ny = zy - Xp[m]
    d2 = nx * (i00 * nx + i01 * ny) + ny * (i01 * nx + i11 * ny)
    for i in range(d):
        p0 = Pp[i, 0]
        p1 = Pp[i, m]
        K0[i] = p0 * i00 + p1 * i01
        K1[i] = p0 * i01 + p1 * i11
        X[i] = Xp[i] + K0[i] * nx + K1[i] * ny
    for i in range(d):
        for j in range(d):
            P[i, j] = Pp[i, j] - K0[i] * Pp[0, j] - K1[i] * Pp[m, j]
    for i in range(d):
        for j in range(i + 1, d):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    return d2


@njit(cache=True)
def inv_spd(A, d, out, L, M):
    """Inverse of a symmetric positive definite d x d matrix by Cholesky (``L``, ``M`` scratch)."""
    for j in range(d):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 1e-300:
            s = 1e-12 * abs(A[j, j]) + 1e-300
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, d):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
        for i in range(j):
            L[i, j] = 0.0
    for i in range(d):  # M = L^-1 (lower)
        for j in range(d):
            M[i, j] = 0.0
        M[i, i] = 1.0 / L[i, i]
        for j in range(i):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * M[k, j]
            M[i, j] = s / L[i, i]
    for i in range(d):  # A^-1 = M^T M
        for j in range(i, d):
            s = 0.0
            for k in range(j, d):
                s += M[k, i] * M[k, j]
            out[i, j] = s
            out[j, i] = s


@njit(cache=True)
def smooth_strands(st, m, q, sv0, sa0):
    """Rauch-Tung-Striebel smoothing of every strand of ``st`` (:class:`~estimator.association.tracks.Strands`;
    rows ``sptr[s]:sptr[s+1]``, sorted by time).

    Forward Kalman filter on the white-noise model of order ``m`` (:func:`motion_model`, density ``q``)
    from the first measured position ``x, y`` with a diffuse start (position sigma 1e5 m, velocity
    ``sv0``, acceleration ``sa0``), updated with every row's ``x, y`` of noise ``cov``, then
    ``C_k = P_k|k F^T P_k+1|k^-1``, ``x_k|n = x_k|k + C_k (x_k+1|n - x_k+1|k)``,
    ``P_k|n = P_k|k + C_k (P_k+1|n - P_k+1|k) C_k^T``. Writes the smoothed position ``ox, oy``, velocity
    ``ovx, ovy`` and their covariances ``op``, ``ov`` ``[xx, xy, yy]`` (N, 3) of every row in place.
    """
    sptr, t, x, y, cov = st.sptr, st.t, st.x, st.y, st.cov
    ox, oy, ovx, ovy, op, ov = st.ox, st.oy, st.ovx, st.ovy, st.op, st.ov
    d = 2 * m
    S = sptr.shape[0] - 1
    maxn = 1
    for s in range(S):
        if sptr[s + 1] - sptr[s] > maxn:
            maxn = sptr[s + 1] - sptr[s]
    Xf = np.zeros((maxn, d))
    Pf = np.zeros((maxn, d, d))
    Xr = np.zeros((maxn, d))
    Pr = np.zeros((maxn, d, d))
    F = np.zeros((d, d))
    Q = np.zeros((d, d))
    T = np.zeros((d, d))
    Pinv = np.zeros((d, d))
    L = np.zeros((d, d))
    M = np.zeros((d, d))
    C = np.zeros((d, d))
    D = np.zeros((d, d))
    Xs = np.zeros(d)
    Ps = np.zeros((d, d))
    Xn = np.zeros(d)
    Pn = np.zeros((d, d))
    K0 = np.zeros(d)
    K1 = np.zeros(d)
    dx = np.zeros(d)
    for s in range(S):
        lo = sptr[s]
        n = sptr[s + 1] - lo
        if n <= 0:
            continue
        for i in range(d):
            Xr[0, i] = 0.0
            for j in range(d):
                Pr[0, i, j] = 0.0
        Xr[0, 0] = x[lo]
        Xr[0, m] = y[lo]
        Pr[0, 0, 0] = 1e10
        Pr[0, m, m] = 1e10
        Pr[0, 1, 1] = sv0 * sv0
        Pr[0, m + 1, m + 1] = sv0 * sv0
        if m == 3:
            Pr[0, 2, 2] = sa0 * sa0
            Pr[0, 5, 5] = sa0 * sa0
        for k in range(n):
            j = lo + k
            if k > 0:
                motion_model(t[j] - t[j - 1], m, q, F, Q)
                predict(Xf[k - 1], Pf[k - 1], F, Q, d, Xr[k], Pr[k], T)
            update(Xr[k], Pr[k], x[j], y[j], cov[j, 0], cov[j, 1], cov[j, 2], m, d, Xf[k], Pf[k], K0, K1)
        for i in range(d):
            Xs[i] = Xf[n - 1, i]
            for jj in range(d):
                Ps[i, jj] = Pf[n - 1, i, jj]
        for k in range(n - 1, -1, -1):
            if k < n - 1:
                motion_model(t[lo + k + 1] - t[lo + k], m, q, F, Q)
                inv_spd(Pr[k + 1], d, Pinv, L, M)
                for i in range(d):  # T = Pf_k F^T
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += Pf[k, i, kk] * F[jj, kk]
                        T[i, jj] = acc
                for i in range(d):  # C = T Pinv
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += T[i, kk] * Pinv[kk, jj]
                        C[i, jj] = acc
                for i in range(d):
                    dx[i] = Xs[i] - Xr[k + 1, i]
                for i in range(d):
                    acc = Xf[k, i]
                    for kk in range(d):
                        acc += C[i, kk] * dx[kk]
                    Xn[i] = acc
                for i in range(d):  # D = C (Ps - Pr)
                    for jj in range(d):
                        acc = 0.0
                        for kk in range(d):
                            acc += C[i, kk] * (Ps[kk, jj] - Pr[k + 1, kk, jj])
                        D[i, jj] = acc
                for i in range(d):
                    for jj in range(d):
                        acc = Pf[k, i, jj]
                        for kk in range(d):
                            acc += D[i, kk] * C[jj, kk]
                        Pn[i, jj] = acc
                for i in range(d):
                    Xs[i] = Xn[i]
                    for jj in range(d):
                        Ps[i, jj] = 0.5 * (Pn[i, jj] + Pn[jj, i])
            j = lo + k
            ox[j] = Xs[0]
            oy[j] = Xs[m]
            ovx[j] = Xs[1]
            ovy[j] = Xs[m + 1]
            op[j, 0] = Ps[0, 0]
            op[j, 1] = Ps[0, m]
            op[j, 2] = Ps[m, m]
            ov[j, 0] = Ps[1, 1]
            ov[j, 1] = Ps[1, m + 1]
            ov[j, 2] = Ps[m + 1, m + 1]
