"""Onset test (S4): trimming the ends of a segment where a manoeuvre starts (step 5 of the segmentation).

A chi-square statistic (S2) over a whole long segment hides the first seconds of a manoeuvre at its end. Each
end at ``t_edge`` is tested over the segment plus the plots beyond that end (:func:`_beyond`: up to
``onset_window_s`` and up to the first plot 20 sigma off the segment's line), with the per-channel lines (S1)
plus an acceleration ``a`` (2,) common to all channels starting at ``u0``, ``u = direction (t - t_edge)``
counted away from the segment (direction +1 at the later end, -1 at the earlier one)::

    z_k = p_c + v_c tau_k + a q_k + n_k,   tau_k = t_k - t_edge,   q_k = (u_k - u0)_+^2 / 2            (S4)

With the added-regressor elimination of :mod:`estimator.segmentation.lines` (regressor ``g_k = q_k``,
residuals ``r_k`` of the lines fitted without it)::

    B_c = sum_{k in c} q_k H_k^T W_k (4, 2),   D = sum_k q_k^2 W_k,   m = sum_k q_k W_k r_k
    G(u0) = m^T (D - sum_c B_c^T A_c^-1 B_c)^-1 m  ~  chi2(2) for a fixed u0

The candidates ``u0`` lie on a grid of ``_ONSET_STEP`` (1 s) from ``onset_window_s`` inside the segment to the
last plot beyond it; the maximum over the ``N`` usable ones is compared with the Bonferroni bound
``-2 ln(significance / N)`` (:func:`_onset_threshold`, the chi2(2) quantile). If significant, the segment is
cut at the earliest onset whose GLR is within ``_ONSET_PROFILE`` (1) of the maximum (a profile-likelihood
bound: the first, nearly invisible seconds of a turn are left out rather than kept).

Arrays: the plots (n,) as :class:`~estimator.segmentation.lines.Plots` (``t``, ``x``, ``y``, ``W_k``, channel
``lch`` 0..C-1), the settings as :class:`~estimator.segmentation.lines.Settings` and the fit work arrays
(``theta`` (C, 4), ``ainv`` (C, 4, 4), ``ok``, ``cnt``, ``chi2c``, ``contrib``, ``kuse`` (C,), ``rx, ry``
(n,)) as :class:`~estimator.segmentation.lines.LineFits`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from estimator.segmentation.lines import add_regressor, add_schur, fit_lines, fit_stats, glr2, line_residual, nis

__all__ = ["onset_search", "end_tests"]

_BEYOND_NIS = 400.0  # (S4) looks beyond a segment end up to the first plot with r^T W r > 400 (20 sigma)
_ONSET_STEP = 1.0  # s, grid of candidate onset times of (S4)
_ONSET_PROFILE = 1.0  # GLR drop from the maximum that bounds the onset estimate of (S4) (about 68 %)


@nb.njit(cache=True)
def _onset_threshold(p):
    """Upper p quantile of chi2(2), the onset GLR for a fixed onset: -2 ln p."""
    return -2.0 * np.log(p)


@nb.njit(cache=True)
def onset_search(plots, fits, dlo, dhi, use, direction, t_edge, window):
    """Onset test (S4) for the end of a segment at ``t_edge`` (direction +1: later end, -1: earlier end).

    Domain [dlo, dhi) of ``plots``: the segment plus the plots beyond the tested end (see ``_beyond``),
    channels with ``use[c]``; the lines (S1) are fitted into ``fits``
    (:class:`~estimator.segmentation.lines.LineFits`). Candidate onsets ``u0`` lie on a grid of
    ``_ONSET_STEP`` seconds from ``window`` seconds inside the segment to the last plot beyond it. Returns
    (onset estimate, max GLR ~ chi2(2) for a fixed onset, number of usable candidates); the estimate is the
    earliest onset (deepest into the segment) whose GLR is within ``_ONSET_PROFILE`` of the maximum (a
    profile-likelihood bound, so that the first, nearly invisible seconds of a manoeuvre are left out rather
    than kept).
    """
    t, x, y, wxx, wxy, wyy, lch = plots
    fit_lines(plots, fits, dlo, dhi, use, t_edge, x[dlo], y[dlo])
    ainv = fits.ainv
    ok = fits.ok
    rx = fits.rx
    ry = fits.ry
    C = ok.shape[0]
    # window plots: u = direction*(t - t_edge) >= -window
    if direction > 0:
        w0 = dhi
        while w0 > dlo and t[w0 - 1] - t_edge >= -window:
            w0 -= 1
        w1 = dhi
    else:
        w0 = dlo
        w1 = dlo
        while w1 < dhi and t_edge - t[w1] >= -window:
            w1 += 1
    Bq = np.zeros((C, 4, 2))
    AB = np.zeros((4, 2))
    u_lo = -window
    u_hi = direction * (t[dhi - 1] - t_edge) if direction > 0 else direction * (t[dlo] - t_edge)
    n_grid = max(int((u_hi - u_lo) / _ONSET_STEP) + 1, 1)
    g_c = np.empty(n_grid)
    u_c = np.empty(n_grid)
    best = -1.0
    n_cand = 0
    for j in range(n_grid):
        u0 = u_lo + j * _ONSET_STEP
        for c in range(C):
            for i in range(4):
                Bq[c, i, 0] = 0.0
                Bq[c, i, 1] = 0.0
        mx = 0.0
        my = 0.0
        d00 = 0.0
        d01 = 0.0
        d11 = 0.0
        n_after = 0
        for k in range(w0, w1):
            c = lch[k]
            if not use[c] or not ok[c]:
                continue
            u = direction * (t[k] - t_edge)
            if u <= u0:
                continue
            n_after += 1
            a = wxx[k]
            b = wxy[k]
            d = wyy[k]
            d00, d01, d11, mx, my = add_regressor(
                Bq,
                c,
                0.5 * (u - u0) * (u - u0),
                t[k] - t_edge,
                a * rx[k] + b * ry[k],
                b * rx[k] + d * ry[k],
                a,
                b,
                d,
                d00,
                d01,
                d11,
                mx,
                my,
            )
        if n_after == 0:
            continue
        q00 = 0.0
        q01 = 0.0
        q11 = 0.0
        for c in range(C):
            if not use[c] or not ok[c]:
                continue
            q00, q01, q11 = add_schur(ainv, Bq, c, AB, q00, q01, q11)
        g = glr2(mx, my, d00 - q00, d01 - q01, d11 - q11, d00, d11)
        if g < 0.0:
            continue
        g_c[n_cand] = g
        u_c[n_cand] = u0
        n_cand += 1
        if g > best:
            best = g
    u_first = 1e300
    for i in range(n_cand):
        if g_c[i] >= best - _ONSET_PROFILE and u_c[i] < u_first:
            u_first = u_c[i]
    return t_edge + direction * u_first, best, n_cand


@nb.njit(cache=True)
def _beyond(plots, k0, k_stop, step, t_limit, use, theta, tref, xref, yref):
    """Plots beyond a segment end for the onset test (S4): from ``k0`` in direction ``step`` while within
    ``t_limit`` and before ``k_stop``, up to and including the first plot (of a ``use`` channel) whose residual
    from the segment's own line ``theta`` (C, 4) of its channel (at ``tref``, positions relative to ``xref,
    yref``) exceeds ``_BEYOND_NIS`` (r^T W r). Farther plots carry no more
    information on the onset and would bend the quadratic model (S4) away from the true path. Returns the
    exclusive end index in direction ``step``."""
    t, x, y, wxx, wxy, wyy, lch = plots
    k = k0
    while k != k_stop and step * (t[k] - t_limit) <= 0.0:
        c = lch[k]
        k += step
        if use[c]:
            kk = k - step
            r0, r1 = line_residual(t, x, y, kk, c, tref, xref, yref, theta)
            if nis(wxx, wxy, wyy, kk, r0, r1) > _BEYOND_NIS:
                break
    return k


@nb.njit(cache=True)
def end_tests(plots, settings, fits, lo, hi, g0, g1):
    """Onset tests (S4) at the later then the earlier end of the segment [lo, hi) (inside the gap-free
    interval [g0, g1)), each at false-alarm probability ``settings.alpha`` (Bonferroni over its candidates)
    and looking ``settings.window`` seconds into and beyond the segment; returns the kept range
    [new_lo, new_hi)."""
    t, x, y = plots.t, plots.x, plots.y
    alpha = settings.alpha
    window = settings.window
    contrib = fits.contrib
    new_lo = lo
    new_hi = hi
    tref = fit_stats(plots, settings, fits, lo, hi)[5]
    t_e = t[hi - 1]
    dhi = _beyond(plots, hi, g1, 1, t_e + window, contrib, fits.theta, tref, x[lo], y[lo])
    t_on, g, n_cand = onset_search(plots, fits, lo, dhi, contrib, 1, t_e, window)
    if n_cand > 0 and g > _onset_threshold(alpha / n_cand) and t_on < t_e:
        while new_hi > lo and t[new_hi - 1] > t_on:
            new_hi -= 1
    if new_hi - lo < 2:
        return lo, new_hi
    t_s = t[lo]
    tref = fit_stats(plots, settings, fits, lo, new_hi)[5]
    dlo = _beyond(plots, lo - 1, g0 - 1, -1, t_s - window, contrib, fits.theta, tref, x[lo], y[lo]) + 1
    t_on, g, n_cand = onset_search(plots, fits, dlo, new_hi, contrib, -1, t_s, window)
    if n_cand > 0 and g > _onset_threshold(alpha / n_cand) and t_on > t_s:
        while new_lo < new_hi and t[new_lo] < t_on:
            new_lo += 1
    return new_lo, new_hi
