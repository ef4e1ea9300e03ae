"""Kink test (S3): where an interval that fails the CV test (S2) is split (step 3 of the segmentation).

For a candidate split time ``s`` (a plot time), the plots within ``h = min_duration_s / 2`` of ``s`` are fitted
with per-channel lines (S1) plus a velocity change ``dv`` (2,) common to all channels and continuous in
position (a kink)::

    z_k = p_c + v_c tau_k + dv g_k + n_k,   tau_k = t_k - s,   g_k = (t_k - s)_+                     (S3)

With the added-regressor elimination of :mod:`estimator.segmentation.lines` (``B_c = sum_{k in c} g_k H_k^T
W_k`` (4, 2), ``D = sum_k g_k^2 W_k`` (2, 2))::

    m = sum_k g_k W_k z_k - sum_c B_c^T theta_c,   M = D - sum_c B_c^T A_c^-1 B_c,   G(s) = m^T M^-1 m

``G(s) ~ chi2(2)`` for a fixed ``s`` under CV. Channels with fewer than 3 plots in the window are left out of
the window's fit. Times are referred to ``s`` and positions to the plot at ``s``.

The split is at the maximum of ``G`` over the part: a local window finds the manoeuvre itself rather than a
compromise between several manoeuvres. :func:`kink_profile` evaluates ``G`` once for every distinct plot time
of a gap-free interval, O(n) for windows of bounded size; :func:`kink_split` reuses that profile inside a part
and evaluates again only the candidates whose window reaches beyond the part (clipped to it).

Arrays: the plots (n,) as :class:`~estimator.segmentation.lines.Plots` (``t``, ``x``, ``y``, ``W_k``, channel
``lch`` 0..C-1 within the aircraft); ``gk`` (n,) the profile.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from estimator.segmentation.lines import (
    add_cv_plot,
    add_regressor,
    add_schur,
    cv_normal_matrix,
    glr2,
    inv4,
    line_solution,
)

__all__ = ["kink_glr", "kink_profile", "kink_split"]


@nb.njit(cache=True)
def _kink_scratch(C):
    """Work arrays of :func:`kink_glr` for ``C`` channels: A (C, 4, 4), bv (C, 4), B (C, 4, 2), nc (C,),
    ainv (C, 4, 4), tmp (4, 4), theta (C, 4), AB (4, 2)."""
    return (
        np.zeros((C, 4, 4)),
        np.zeros((C, 4)),
        np.zeros((C, 4, 2)),
        np.zeros(C, dtype=np.int64),
        np.zeros((C, 4, 4)),
        np.zeros((4, 4)),
        np.zeros((C, 4)),
        np.zeros((4, 2)),
    )


@nb.njit(cache=True)
def kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB):
    """Kink GLR ``G(s)`` of (S3) at ``s = t[k]`` over the window plots [w0, w1): per-channel lines fitted in
    the window (channels with < 3 plots there left out), times referred to ``s`` and positions to plot ``k``.
    ``t`` ... ``lch`` are the fields of :class:`~estimator.segmentation.lines.Plots`, ``A`` ... ``AB`` work
    arrays for C channels (see ``_kink_scratch``). Returns -1 when the kink is not determined (e.g. no plots
    on one side).

    The one kernel evaluated per candidate takes the arrays themselves, unpacked once per interval by
    :func:`kink_profile` / :func:`kink_split`: taking them out of a bundle here would cost a reference
    count per array and candidate (measured: the kink profile 1.75 times slower)."""
    s = t[k]
    for c in range(C):
        nc[c] = 0
        for i in range(4):
            bv[c, i] = 0.0
            B[c, i, 0] = 0.0
            B[c, i, 1] = 0.0
            for j in range(4):
                A[c, i, j] = 0.0
    for kk in range(w0, w1):
        nc[lch[kk]] += 1
    x0 = x[k]
    y0 = y[k]
    d00 = 0.0
    d01 = 0.0
    d11 = 0.0
    gz0 = 0.0
    gz1 = 0.0
    for kk in range(w0, w1):
        c = lch[kk]
        if nc[c] < 3:
            continue
        tau = t[kk] - s
        a = wxx[kk]
        b = wxy[kk]
        d = wyy[kk]
        wzx, wzy = add_cv_plot(A, bv, c, tau, x[kk] - x0, y[kk] - y0, a, b, d)
        if tau > 0.0:  # kink regressor g = (t - s)_+ = tau
            d00, d01, d11, gz0, gz1 = add_regressor(B, c, tau, tau, wzx, wzy, a, b, d, d00, d01, d11, gz0, gz1)
    q00 = 0.0
    q01 = 0.0
    q11 = 0.0
    m0 = gz0
    m1 = gz1
    for c in range(C):
        if nc[c] < 3:
            continue
        cv_normal_matrix(A, c, tmp)
        if not inv4(tmp, ainv, c):
            return -1.0
        line_solution(ainv, bv, c, theta)
        q00, q01, q11 = add_schur(ainv, B, c, AB, q00, q01, q11)
        for i in range(4):
            m0 -= B[c, i, 0] * theta[c, i]
            m1 -= B[c, i, 1] * theta[c, i]
    return glr2(m0, m1, d00 - q00, d01 - q01, d11 - q11, d00, d11)


@nb.njit(cache=True)
def kink_profile(plots, lo, hi, C, half_window, out):
    """``out[k]`` = kink GLR (S3) at ``t[k]`` over the plots of [lo, hi) within ``half_window`` of it, for
    every k in [lo, hi - 1) whose successor has a later time (-1 elsewhere); ``C`` channels."""
    t, x, y, wxx, wxy, wyy, lch = plots
    A, bv, B, nc, ainv, tmp, theta, AB = _kink_scratch(C)
    w0 = lo
    w1 = lo
    for k in range(lo, hi):
        out[k] = -1.0
        if k == hi - 1 or t[k + 1] == t[k]:
            continue  # one candidate per distinct time; a split must separate different times
        while t[w0] < t[k] - half_window:
            w0 += 1
        while w1 < hi and t[w1] <= t[k] + half_window:
            w1 += 1
        out[k] = kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB)


@nb.njit(cache=True)
def kink_split(plots, lo, hi, g0, g1, C, half_window, gk):
    """Index k of the split [lo, k] | [k+1, hi) at the strongest local velocity change (the maximum of (S3)).

    ``gk`` is the kink profile of the gap-free interval [g0, g1) (:func:`kink_profile`): a candidate whose
    window holds no plot outside [lo, hi) keeps that value; the few near the ends of [lo, hi) are evaluated
    again with their windows clipped to [lo, hi). Returns -1 if no candidate is usable.
    """
    t, x, y, wxx, wxy, wyy, lch = plots
    A, bv, B, nc, ainv, tmp, theta, AB = _kink_scratch(C)
    best = -1.0
    best_k = -1
    w0 = lo
    w1 = lo
    t_left = t[lo - 1] if lo > g0 else -1e300  # nearest plots outside [lo, hi)
    t_right = t[hi] if hi < g1 else 1e300
    for k in range(lo, hi - 1):
        if t[k + 1] == t[k]:
            continue
        s = t[k]
        if t_left < s - half_window and t_right > s + half_window:
            g = gk[k]
        else:
            while t[w0] < s - half_window:
                w0 += 1
            if w1 < w0:
                w1 = w0
            while w1 < hi and t[w1] <= s + half_window:
                w1 += 1
            g = kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB)
        if g > best:
            best = g
            best_k = k
    return best_k
