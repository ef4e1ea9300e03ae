"""Per-channel constant-velocity (CV) line fits, the chi-square statistic (S2) and the elimination of an added
regressor: the least-squares pieces that the kink test (S3) and the onset test (S4) are built from.

Line fits (S1)
--------------
For one aircraft, plot ``k`` of channel ``c`` at time ``t_k`` is a position ``z_k`` (2,) relative to a
reference point, with weight ``W_k = R_k^-1`` (2, 2) (stored per plot as ``wxx, wxy, wyy``). Each channel has
its own line, which absorbs the channel's constant position offset and a slow linear drift::

    z_k = p_c + v_c tau_k + n_k,   tau_k = t_k - t_ref,   H_k = [I_2, tau_k I_2] (2, 4)            (S1)

    A_c = sum_{k in c} H_k^T W_k H_k = [[S0, S1], [S1, S2]],   S_j = sum tau_k^j W_k (2, 2)
    b_c = sum_{k in c} H_k^T W_k z_k = (W z, tau W z) (4,)
    theta_c = A_c^-1 b_c = (px, py, vx, vy),   r_k = z_k - H_k theta_c

:func:`add_cv_plot` adds one plot to ``A_c`` (its upper triangle only) and ``b_c``; :func:`cv_normal_matrix`
completes the symmetric (4, 4) matrix; :func:`inv4` inverts it by 2x2 blocks and :func:`line_solution` gives
``theta_c``. The three are called one by one in :func:`fit_lines` and in the kink test: one function chaining
them cost a compiled call per channel and fit (measured: the segmentation 10-15 % slower). :func:`fit_lines`
does this for every channel of an interval and keeps ``theta`` (C, 4), ``A_c^-1`` (C, 4, 4) and the residuals
in :class:`LineFits`. Per-channel arrays are indexed by the channel inside the helpers (no array views in the
loops, which would cost a reference count each).

Kernel arguments
----------------
The compiled kernels of the package take three bundles (numba reads ``typing.NamedTuple`` of arrays and
scalars), built once by :func:`estimator.segmentation.core.segment_tracks`: :class:`Plots` (the sorted
plots, per plot (n,)), :class:`Settings` (the fixed settings of the tests) and :class:`LineFits` (the work
arrays of one aircraft's fits, per channel (C,)). The kernels unpack the arrays they loop over into locals
first; each array taken out of a bundle costs a reference count per call, so the one kernel called per plot
candidate, :func:`estimator.segmentation.kinks.kink_glr`, takes the arrays themselves.

Chi-square statistic (S2)
-------------------------
Under the CV hypothesis the weighted residual sum over the channels with at least ``min_plots`` plots is::

    T(I) = sum_c sum_{k in c} r_k^T W_k r_k  ~  chi2(dof),   dof = sum_c (2 n_c - 4)                 (S2)

(:func:`fit_stats`; :func:`chi2_threshold` is its upper ``significance`` quantile, exact up to a tabulated
dof and Wilson-Hilferty beyond).

Added regressor
---------------
The kink (S3) and onset (S4) tests add a 2-vector ``e`` common to all channels with a scalar regressor
``g_k`` (``(t_k - s)_+`` for a kink, ``(u_k - u0)_+^2 / 2`` for an onset)::

    z_k = H_k theta_c + g_k e + n_k

Eliminating the channel lines leaves the generalised likelihood ratio of ``e = 0``::

    B_c = sum_{k in c} g_k H_k^T W_k (4, 2),   D = sum_k g_k^2 W_k (2, 2),   m = sum_k g_k W_k r_k (2,)
    M = D - sum_c B_c^T A_c^-1 B_c,   GLR = m^T M^-1 m  ~  chi2(2) for a fixed regressor

(:func:`add_regressor` accumulates ``B_c``, ``D`` and ``m``, :func:`add_schur` the projection
``B_c^T A_c^-1 B_c``, :func:`glr2` the quadratic form). With ``r_k`` the residuals of the fitted lines,
``m`` needs no correction; with ``m`` formed from ``z_k``, ``B_c^T theta_c`` is subtracted.

Numerics: times are referred to ``t_ref`` inside the interval and positions to one of its plots, and the
statistics are sums of squared residuals computed explicitly (no ``sum z^2 - b^T A^-1 b``). All functions
are compiled with numba; the accumulators keep the order of the floating-point sums fixed.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = [
    "Plots",
    "Settings",
    "LineFits",
    "new_line_fits",
    "chi2_threshold",
    "passes_cv",
    "inv4",
    "add_cv_plot",
    "cv_normal_matrix",
    "line_solution",
    "line_residual",
    "nis",
    "fit_lines",
    "fit_stats",
    "mean_velocity",
    "add_regressor",
    "add_schur",
    "glr2",
]


# ----------------------------------------------------------------------------------------------------------
# Kernel arguments
# ----------------------------------------------------------------------------------------------------------


class Plots(NamedTuple):
    """The plots of all aircraft sorted by (aircraft, time), each (n,): time ``t`` (s) and position ``x, y``
    (m), both referred to the aircraft's first plot; the weight ``W_k = R_k^-1 = [[wxx, wxy], [wxy, wyy]]``
    (m^-2); ``lch`` (int64) the channel, renumbered 0..C-1 within the aircraft."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    wxx: np.ndarray
    wxy: np.ndarray
    wyy: np.ndarray
    lch: np.ndarray


class Settings(NamedTuple):
    """The fixed settings of the tests (:class:`~estimator.segmentation.core.SegmentationOptions`):
    false-alarm probability ``alpha``, ``min_dur`` = ``min_duration_s``, ``min_plots``, ``max_gap`` =
    ``max_gap_s``, ``window`` = ``onset_window_s``; ``table`` (D,) the upper ``alpha`` quantiles of chi2(dof)
    for dof 1..D and ``z_alpha`` that of the standard normal (:func:`chi2_threshold`)."""

    alpha: float
    min_dur: float
    min_plots: int
    max_gap: float
    window: float
    table: np.ndarray
    z_alpha: float


class LineFits(NamedTuple):
    """Work arrays of the per-channel fits (S1) of one aircraft with C channels, as :func:`fit_lines` and
    :func:`fit_stats` leave them: ``theta`` (C, 4) = (px, py, vx, vy), ``ainv`` (C, 4, 4) = A_c^-1, ``ok``
    (C,) fit defined, ``cnt`` (C,) plots, ``chi2c`` (C,) sum r^T W r, ``rx, ry`` (n,) residuals of the used
    plots; ``contrib`` (C,) channels with >= min_plots plots and ``kuse`` (C,) with >= 3 (set by
    :func:`fit_stats`); ``use_all`` (C,) all True."""

    theta: np.ndarray
    ainv: np.ndarray
    ok: np.ndarray
    cnt: np.ndarray
    chi2c: np.ndarray
    rx: np.ndarray
    ry: np.ndarray
    contrib: np.ndarray
    kuse: np.ndarray
    use_all: np.ndarray


@nb.njit(cache=True)
def new_line_fits(C, rx, ry):
    """:class:`LineFits` for ``C`` channels, sharing the residual arrays ``rx, ry`` (n,)."""
    return LineFits(
        np.zeros((C, 4)),
        np.zeros((C, 4, 4)),
        np.zeros(C, dtype=np.bool_),
        np.zeros(C, dtype=np.int64),
        np.zeros(C),
        rx,
        ry,
        np.zeros(C, dtype=np.bool_),
        np.zeros(C, dtype=np.bool_),
        np.ones(C, dtype=np.bool_),
    )


# ----------------------------------------------------------------------------------------------------------
# Thresholds of (S2)
# ----------------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def chi2_threshold(dof, settings):
    """Upper ``significance`` quantile of chi2(dof): ``table[dof - 1]`` (exact, (D,)) up to ``D = table.size``,
    Wilson-Hilferty beyond it, ``dof (1 - h + z_alpha sqrt(h))^3`` with ``h = 2 / (9 dof)`` (``table`` and
    ``z_alpha`` of :class:`Settings`)."""
    table = settings.table
    if dof <= table.shape[0]:
        return table[dof - 1]
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + settings.z_alpha * np.sqrt(h)) ** 3


@nb.njit(cache=True)
def passes_cv(chi2, dof, settings):
    """True when the statistic (S2) ``chi2`` with ``dof > 0`` degrees of freedom passes the test."""
    return dof > 0 and chi2 <= chi2_threshold(dof, settings)


# ----------------------------------------------------------------------------------------------------------
# Normal equations of (S1)
# ----------------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def inv4(a, out, c):
    """Inverse of a symmetric positive definite 4x4 matrix ``a`` (4, 4) into ``out[c]`` (``out`` (C, 4, 4)) by
    2x2 blocks (Schur complement); False, with ``out`` untouched, if it is (near) singular.
    ``a = [[P, Q], [Q^T, R]]``: ``S = R - Q^T P^-1 Q``, ``inv = [[P^-1 + X S^-1 X^T, -X S^-1], [-S^-1 X^T,
    S^-1]]`` with ``X = P^-1 Q``."""
    p00 = a[0, 0]
    p01 = a[0, 1]
    p11 = a[1, 1]
    scale = abs(a[0, 0]) + abs(a[1, 1]) + abs(a[2, 2]) + abs(a[3, 3])
    dp = p00 * p11 - p01 * p01
    if not (p00 > 0.0 and dp > 1e-13 * p00 * p11):
        return False
    i00 = p11 / dp
    i01 = -p01 / dp
    i11 = p00 / dp
    q00 = a[0, 2]
    q01 = a[0, 3]
    q10 = a[1, 2]
    q11 = a[1, 3]
    x00 = i00 * q00 + i01 * q10
    x01 = i00 * q01 + i01 * q11
    x10 = i01 * q00 + i11 * q10
    x11 = i01 * q01 + i11 * q11
    s00 = a[2, 2] - (q00 * x00 + q10 * x10)
    s01 = a[2, 3] - (q00 * x01 + q10 * x11)
    s11 = a[3, 3] - (q01 * x01 + q11 * x11)
    ds = s00 * s11 - s01 * s01
    if not (s00 > 1e-13 * scale and s11 > 1e-13 * scale and ds > 1e-13 * s00 * s11):
        return False
    j00 = s11 / ds
    j01 = -s01 / ds
    j11 = s00 / ds
    # -X S^-1
    y00 = -(x00 * j00 + x01 * j01)
    y01 = -(x00 * j01 + x01 * j11)
    y10 = -(x10 * j00 + x11 * j01)
    y11 = -(x10 * j01 + x11 * j11)
    out[c, 0, 0] = i00 - (y00 * x00 + y01 * x01)
    out[c, 0, 1] = i01 - (y00 * x10 + y01 * x11)
    out[c, 1, 1] = i11 - (y10 * x10 + y11 * x11)
    out[c, 1, 0] = out[c, 0, 1]
    out[c, 0, 2] = y00
    out[c, 0, 3] = y01
    out[c, 1, 2] = y10
    out[c, 1, 3] = y11
    out[c, 2, 0] = y00
    out[c, 3, 0] = y01
    out[c, 2, 1] = y10
    out[c, 3, 1] = y11
    out[c, 2, 2] = j00
    out[c, 2, 3] = j01
    out[c, 3, 2] = j01
    out[c, 3, 3] = j11
    return True


@nb.njit(cache=True)
def add_cv_plot(A, bv, c, tau, zx, zy, a, b, d):
    """Add one plot of channel ``c`` to the normal equations of (S1): ``A[c] += H^T W H`` (upper triangle;
    ``A[c, 1, 2]``, equal to ``A[c, 0, 3]``, is left out) and ``bv[c] += H^T W z``, with ``H = [I, tau I]``,
    ``W = [[a, b], [b, d]]``, ``z = (zx, zy)``. ``A`` (C, 4, 4), ``bv`` (C, 4). Returns ``W z`` (2 floats)."""
    A[c, 0, 0] += a
    A[c, 0, 1] += b
    A[c, 1, 1] += d
    A[c, 0, 2] += tau * a
    A[c, 0, 3] += tau * b
    A[c, 1, 3] += tau * d
    A[c, 2, 2] += tau * tau * a
    A[c, 2, 3] += tau * tau * b
    A[c, 3, 3] += tau * tau * d
    wzx = a * zx + b * zy
    wzy = b * zx + d * zy
    bv[c, 0] += wzx
    bv[c, 1] += wzy
    bv[c, 2] += tau * wzx
    bv[c, 3] += tau * wzy
    return wzx, wzy


@nb.njit(cache=True)
def cv_normal_matrix(A, c, out):
    """The symmetric (4, 4) ``A_c = [[S0, S1], [S1, S2]]`` of (S1) into ``out``, from the upper triangle
    accumulated by :func:`add_cv_plot` in ``A[c]`` (``S1`` is symmetric: ``A_c[1, 2] = A_c[0, 3]``)."""
    for i in range(4):
        for j in range(i, 4):
            out[i, j] = A[c, i, j]
            out[j, i] = A[c, i, j]
    out[1, 2] = A[c, 0, 3]
    out[2, 1] = A[c, 0, 3]


@nb.njit(cache=True)
def line_solution(ainv, bv, c, theta):
    """``theta[c] = A_c^-1 b_c`` of (S1): ``ainv`` (C, 4, 4), ``bv`` (C, 4), ``theta`` (C, 4)."""
    for i in range(4):
        acc = 0.0
        for j in range(4):
            acc += ainv[c, i, j] * bv[c, j]
        theta[c, i] = acc


@nb.njit(cache=True)
def line_residual(t, x, y, k, c, tref, xref, yref, theta):
    """Residual ``r_k = z_k - H_k theta_c`` (2 floats) of plot ``k`` from the line ``theta[c]`` of (S1)
    (``theta`` (C, 4) at ``tref``, positions relative to ``xref, yref``)."""
    tau = t[k] - tref
    r0 = x[k] - xref - theta[c, 0] - tau * theta[c, 2]
    r1 = y[k] - yref - theta[c, 1] - tau * theta[c, 3]
    return r0, r1


@nb.njit(cache=True)
def nis(wxx, wxy, wyy, k, r0, r1):
    """``r^T W_k r`` for the residual ``r = (r0, r1)`` of plot ``k``."""
    return wxx[k] * r0 * r0 + 2.0 * wxy[k] * r0 * r1 + wyy[k] * r1 * r1


# ----------------------------------------------------------------------------------------------------------
# Fits of an interval
# ----------------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def fit_lines(plots, fits, lo, hi, use, tref, xref, yref):
    """Per-channel weighted LS of (S1) over plots [lo, hi) (:class:`Plots`) of channels with ``use[c]``.

    Fills, in ``fits`` (:class:`LineFits`, C channels), ``theta`` (C, 4) = (px, py, vx, vy) at ``tref``
    (positions relative to ``xref, yref``), ``ainv`` (C, 4, 4) = A_c^-1, ``ok`` (C,) (fit defined: >= 2 plots
    and A_c invertible), ``cnt`` (C,) plots, ``chi2c`` (C,) sum r^T W r, and residuals ``rx, ry`` (n,) of
    every used plot.
    """
    t, x, y, wxx, wxy, wyy, lch = plots
    theta, ainv, ok, cnt, chi2c, rx, ry = fits.theta, fits.ainv, fits.ok, fits.cnt, fits.chi2c, fits.rx, fits.ry
    C = ok.shape[0]
    A = np.zeros((C, 4, 4))
    bv = np.zeros((C, 4))
    for c in range(C):
        cnt[c] = 0
        chi2c[c] = 0.0
        ok[c] = False
    for k in range(lo, hi):
        c = lch[k]
        if not use[c]:
            continue
        cnt[c] += 1
        add_cv_plot(A, bv, c, t[k] - tref, x[k] - xref, y[k] - yref, wxx[k], wxy[k], wyy[k])
    tmp = np.zeros((4, 4))
    for c in range(C):
        if not use[c] or cnt[c] < 2:
            continue
        cv_normal_matrix(A, c, tmp)
        if inv4(tmp, ainv, c):
            ok[c] = True
            line_solution(ainv, bv, c, theta)
    for k in range(lo, hi):
        c = lch[k]
        if not use[c] or not ok[c]:
            continue
        r0, r1 = line_residual(t, x, y, k, c, tref, xref, yref, theta)
        rx[k] = r0
        ry[k] = r1
        chi2c[c] += nis(wxx, wxy, wyy, k, r0, r1)


@nb.njit(cache=True)
def fit_stats(plots, settings, fits, lo, hi):
    """Fit (S1) on [lo, hi) (all channels, times referred to the middle, positions to plot ``lo``) and the
    sums of (S2).

    Returns (chi2, dof, n_contrib) over channels with >= ``settings.min_plots`` plots (``fits.contrib`` (C,))
    and (chi2k, dofk) over channels with >= 3 plots (``fits.kuse`` (C,)), and the reference time; the fit is
    left in ``fits`` as by :func:`fit_lines`.
    """
    t = plots.t
    tref = 0.5 * (t[lo] + t[hi - 1])
    fit_lines(plots, fits, lo, hi, fits.use_all, tref, plots.x[lo], plots.y[lo])
    ok, cnt, chi2c, contrib, kuse = fits.ok, fits.cnt, fits.chi2c, fits.contrib, fits.kuse
    min_plots = settings.min_plots
    chi2 = 0.0
    dof = 0
    nc = 0
    chi2k = 0.0
    dofk = 0
    for c in range(ok.shape[0]):
        contrib[c] = ok[c] and cnt[c] >= min_plots
        kuse[c] = ok[c] and cnt[c] >= 3
        if contrib[c]:
            nc += 1
            chi2 += chi2c[c]
            dof += 2 * cnt[c] - 4
        if kuse[c]:
            chi2k += chi2c[c]
            dofk += 2 * cnt[c] - 4
    return chi2, dof, nc, chi2k, dofk, tref


@nb.njit(cache=True)
def mean_velocity(fits, use, vel, vcov):
    """Information-weighted mean of the per-channel velocities of (S1) (``theta``, ``ainv`` of ``fits``) over
    channels with ``use[c]``: ``P_c = ainv[c, 2:4, 2:4]``, ``vcov = (sum_c P_c^-1)^-1`` (2, 2),
    ``vel = vcov sum_c P_c^-1 theta[c, 2:4]`` (2,)."""
    theta = fits.theta
    ainv = fits.ainv
    i00 = 0.0
    i01 = 0.0
    i11 = 0.0
    j0 = 0.0
    j1 = 0.0
    for c in range(use.shape[0]):
        if not use[c]:
            continue
        p00 = ainv[c, 2, 2]
        p01 = 0.5 * (ainv[c, 2, 3] + ainv[c, 3, 2])
        p11 = ainv[c, 3, 3]
        det = p00 * p11 - p01 * p01
        a00 = p11 / det
        a01 = -p01 / det
        a11 = p00 / det
        i00 += a00
        i01 += a01
        i11 += a11
        j0 += a00 * theta[c, 2] + a01 * theta[c, 3]
        j1 += a01 * theta[c, 2] + a11 * theta[c, 3]
    det = i00 * i11 - i01 * i01
    vcov[0, 0] = i11 / det
    vcov[0, 1] = -i01 / det
    vcov[1, 0] = -i01 / det
    vcov[1, 1] = i00 / det
    vel[0] = vcov[0, 0] * j0 + vcov[0, 1] * j1
    vel[1] = vcov[1, 0] * j0 + vcov[1, 1] * j1


# ----------------------------------------------------------------------------------------------------------
# Added regressor (kink and onset tests)
# ----------------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def add_regressor(B, c, g, tau, wrx, wry, a, b, d, d00, d01, d11, m0, m1):
    """Add one plot of channel ``c`` with regressor ``g`` to ``B_c += g H^T W = [g W; g tau W]`` (``B``
    (C, 4, 2)), ``D += g^2 W`` and ``m += g W r``; ``W = [[a, b], [b, d]]``, ``(wrx, wry) = W r``. Returns the
    updated ``(d00, d01, d11, m0, m1)``."""
    B[c, 0, 0] += g * a
    B[c, 0, 1] += g * b
    B[c, 1, 0] += g * b
    B[c, 1, 1] += g * d
    B[c, 2, 0] += g * tau * a
    B[c, 2, 1] += g * tau * b
    B[c, 3, 0] += g * tau * b
    B[c, 3, 1] += g * tau * d
    d00 += g * g * a
    d01 += g * g * b
    d11 += g * g * d
    m0 += g * wrx
    m1 += g * wry
    return d00, d01, d11, m0, m1


@nb.njit(cache=True, inline="always")  # in the onset grid's inner loop; LLVM does not inline it
def add_schur(ainv, B, c, AB, q00, q01, q11):
    """Add ``B_c^T A_c^-1 B_c`` (symmetric 2x2) of channel ``c`` to ``(q00, q01, q11)`` and return them;
    ``ainv`` (C, 4, 4) = A_c^-1, ``B`` (C, 4, 2) = B_c, ``AB`` (4, 2) scratch (left holding ``A_c^-1 B_c``)."""
    for i in range(4):
        for j in range(2):
            acc = 0.0
            for l in range(4):
                acc += ainv[c, i, l] * B[c, l, j]
            AB[i, j] = acc
    for i in range(4):
        q00 += B[c, i, 0] * AB[i, 0]
        q01 += B[c, i, 0] * AB[i, 1]
        q11 += B[c, i, 1] * AB[i, 1]
    return q00, q01, q11


@nb.njit(cache=True)
def glr2(mx, my, m00, m01, m11, d00, d11):
    """``m^T M^-1 m`` for the 2x2 Schur complement ``M``; -1 when ``M`` is numerically singular, i.e. its
    smallest eigenvalue is below 1e-9 of the trace of the unprojected ``D`` (regressor nearly a CV line)."""
    tr = m00 + m11
    det = m00 * m11 - m01 * m01
    disc = max(tr * tr - 4.0 * det, 0.0)
    lam_min = 0.5 * (tr - np.sqrt(disc))
    if not (lam_min > 1e-9 * (d00 + d11)) or det <= 0.0:
        return -1.0
    return (m11 * mx * mx - 2.0 * m01 * mx * my + m00 * my * my) / det
