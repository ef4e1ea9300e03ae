"""Constant-velocity (CV) segmentation of aircraft trajectories (paper sections 3 and 3.1).

The track bias filter (paper 3.1, eqs. 5-17) has no process noise: over one segment it is the weighted least
squares of a straight constant-speed line plus the stacked biases (estimation note 1). It may only be fed plots
taken while the aircraft flies at constant velocity; this module finds those intervals with statistical tests
on the residuals of CV fits, so that the threshold follows the measurement noise and is set by a false-alarm
probability (estimation note 10), not by a fixed heading-change limit.

Measurement model
-----------------
For one aircraft, plot ``k`` of channel (virtual sensor) ``c`` at time ``t_k`` is a position ``z_k`` (2,) on the
system stereographic plane with covariance ``R_k`` (2, 2), ``W_k = R_k^-1``. Before correction each channel
carries its own position bias, unknown but slowly varying; over one segment it is modelled as a straight line
in time, which absorbs a constant offset and a slow linear drift (a rotation or gain error seen along a straight
flight path is linear in position, hence in time). Hence one CV line per channel::

    z_k = p_c + v_c * tau_k + n_k,   tau_k = t_k - t_ref,   n_k ~ N(0, R_k)                      (S1)

and, for an interval ``I``, the weighted least-squares fit of (S1) per channel (normal matrix
``A_c = sum_k H_k^T W_k H_k``, ``H_k = [I_2, tau_k I_2]``, the ``H_pos``/``F`` structure of eqs. 6 and 10) gives
the residual statistic::

    T(I) = sum_c sum_{k in c} r_k^T W_k r_k  ~  chi2(dof),   dof = sum_c (2 n_c - 4)              (S2)

under the CV hypothesis. Channels with fewer than ``min_plots`` plots in ``I`` do not contribute (and are not
used: their plots are marked ``TOO_FEW_PLOTS``).

Algorithm (per aircraft, plots in time order)
---------------------------------------------
1. Gaps: a time between consecutive plots longer than ``max_gap_s`` splits the trajectory into gap-free
   intervals; an interval shorter than ``min_duration_s`` is left out (``GAP``, or ``TOO_SHORT`` if the whole
   track is that short).
2. Test (S2) of the whole interval at false-alarm probability ``significance``. If it passes, the interval is
   one segment (after step 5). On a straight noisy trajectory this is the only test that can split it, and a
   split also needs the merge test of step 4 to reject: the false split probability is at most the
   significance.
3. An interval that fails is split at the strongest local change of velocity: for each plot time ``s`` the
   generalised likelihood ratio (GLR) of a kink (continuous path, velocity change ``dv`` common to all
   channels) over the plots within ``min_duration_s / 2`` of ``s``, with per-channel lines (S1) fitted in
   that window::

       z_k = p_c + v_c tau_k + dv g_k,  g_k = (t_k - s)_+,   G(s) = m^T M^-1 m                      (S3)

   ``m = sum_k g_k W_k (z_k - H_k theta_c)`` and ``M = sum_k g_k^2 W_k - sum_c B_c^T A_c^-1 B_c``,
   ``B_c = sum_{k in c} g_k H_k^T W_k`` (``dv`` eliminated against the channel lines; ``G(s) ~ chi2(2)`` for a
   fixed ``s`` under CV). Both parts are processed again (binary segmentation) until they pass (S2) or have
   fewer than 6 plots; parts shorter than ``min_duration_s`` (or without a channel of ``min_plots`` plots)
   are tested with the channels that have >= 3 plots and split on while they fail.
4. Merge: adjacent parts are joined, most consistent pair first, while the increment of (S2) on joining,
   ``T(a u b) - T(a) - T(b) ~ chi2(ddof)`` (same CV lines on both sides), and (S2) of the union pass. This
   undoes splits that fell inside a straight leg.
5. Ends: a statistic over a whole long segment hides the first seconds of a manoeuvre at its end. Each end of
   a segment is tested for a manoeuvre onset over the segment plus the plots beyond that end (up to
   ``onset_window_s``, and up to the first plot 20 sigma off the segment's line), with an acceleration ``a``
   common to all channels starting at ``u0`` (``u`` = time counted away from the segment)::

       z_k = p_c + v_c tau_k + a (u_k - u0)_+^2 / 2                                               (S4)

   The GLR (as in (S3), regressor ``(u - u0)_+^2 / 2``) is chi2(2) for a fixed ``u0``; its maximum over the
   ``N`` candidate onsets (a 1 s grid from ``onset_window_s`` inside the segment to the last plot beyond) is
   compared with the Bonferroni bound ``-2 ln(significance / N)``. If significant, the segment is cut at the
   earliest onset whose GLR is within 1 of the maximum (a profile-likelihood bound: the first, nearly
   invisible seconds of a turn are left out rather than kept); the cut plots are ``MANOEUVRE`` and the
   shortened part is tested again (steps 2-3). Steps 4-5 repeat until nothing changes.
6. Parts that pass are segments; the plots of channels with fewer than ``min_plots`` plots in a segment are
   not used (``TOO_FEW_PLOTS``); parts too short are ``TOO_SHORT`` if consistent with CV, else ``MANOEUVRE``.

Cost: sorting is O(n log n); per gap-free interval the kink profile is computed once (O(n) with a window of
bounded size) and the binary segmentation re-evaluates only the candidates near the ends of each part, so
the work is O(n log n) (depth of the segmentation times n, plus O(n) for the fits of each level). Loops are
compiled with numba.

Numerics: times (~1e9 s since the epoch) and positions (~1e5 m) are referred to each track's first plot before
anything else, every fit refers times to the middle (or the tested end) of its interval and positions to its
first plot, and statistics are sums of squared residuals computed explicitly (no ``sum z^2 - b^T A^-1 b``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import stats

__all__ = [
    "SegmentationOptions", "SegmentLabels", "segment_track", "segment_tracks",
    "IN_SEGMENT", "MANOEUVRE", "TOO_SHORT", "TOO_FEW_PLOTS", "GAP", "REASON_NAMES",
]

IN_SEGMENT = 0
"""The plot is inside a usable CV segment (``segment >= 0``)."""
MANOEUVRE = 1
"""The plot lies where the CV tests rejected the motion (turn, acceleration, or a manoeuvre onset/end)."""
TOO_SHORT = 2
"""The plot is consistent with a CV line, but that stretch lasts less than ``min_duration_s``."""
TOO_FEW_PLOTS = 3
"""The plot lies within a segment (or a long enough stretch) but its channel has fewer than ``min_plots``
plots there."""
GAP = 4
"""The plot lies in a stretch bounded by a gap longer than ``max_gap_s`` that is too short for a segment."""
REASON_NAMES: tuple[str, ...] = ("in_segment", "manoeuvre", "too_short", "too_few_plots", "gap")
"""``REASON_NAMES[code]`` for the reason codes above."""

_CHI2_TABLE_MAX = 20000  # exact chi-square quantiles up to this dof, Wilson-Hilferty beyond
_MIN_SPLIT_PLOTS = 6  # a failing part with fewer plots is not split further (step 3)
_MAX_ROUNDS = 20  # merge / end-test rounds per gap-free interval (steps 4-5; each round removes plots or parts)
_BEYOND_NIS = 400.0  # (S4) looks beyond a segment end up to the first plot with r^T W r > 400 (20 sigma)
_ONSET_STEP = 1.0  # s, grid of candidate onset times of (S4)
_ONSET_PROFILE = 1.0  # GLR drop from the maximum that bounds the onset estimate of (S4) (about 68 %)

# status of a part (internal)
_ST_PASS = 0  # long enough, with contributing channels, passes (S2)
_ST_SHORT_CV = 1  # shorter than min_duration_s, consistent with CV
_ST_SHORT_MAN = 2  # rejected and not split further (fewer than _MIN_SPLIT_PLOTS plots), or cut by (S4)
_ST_FEW = 3  # long enough but no channel with min_plots plots; consistent with CV
_ST_SPLIT = 4  # fails: to be split


@dataclass(frozen=True)
class SegmentationOptions:
    """Options of :func:`segment_track` / :func:`segment_tracks`."""

    significance: float = 1e-3
    """False-alarm probability of each test: the chi-square test (S2) that rejects a CV interval, the
    increment test that refuses to merge two parts (step 4), and the Bonferroni-bounded onset test (S4) at
    each end of a segment."""
    min_duration_s: float = 60.0
    """Shortest usable segment (time of its last minus its first used plot)."""
    min_plots: int = 8
    """Fewest plots of one channel that make the channel contribute to (and be used in) a segment."""
    max_gap_s: float = 40.0
    """A time between consecutive plots of the aircraft (any channel) longer than this splits a segment
    (typically 3 rotation periods of the slowest radar)."""
    onset_window_s: float = 30.0
    """How far the onset test (S4) looks into a segment from each end, and beyond it."""

    def __post_init__(self) -> None:
        if not (0.0 < self.significance < 0.5):
            raise ValueError(f"significance must be within (0, 0.5), not {self.significance!r}")
        if not (self.min_duration_s > 0):
            raise ValueError(f"min_duration_s must be > 0, not {self.min_duration_s!r}")
        if int(self.min_plots) != self.min_plots or self.min_plots < 3:
            raise ValueError(f"min_plots must be an integer >= 3, not {self.min_plots!r}")
        if not (self.max_gap_s > 0):
            raise ValueError(f"max_gap_s must be > 0, not {self.max_gap_s!r}")
        if not (self.onset_window_s >= 0):
            raise ValueError(f"onset_window_s must be >= 0, not {self.onset_window_s!r}")


@dataclass(frozen=True)
class SegmentLabels:
    """Result of the segmentation. Per plot (n,), in the order of the input; per segment (S,), in order of
    track then time.

    ``segment``: segment index per plot, -1 outside any usable segment. ``reason``: reason code per plot
    (``IN_SEGMENT``, ``MANOEUVRE``, ``TOO_SHORT``, ``TOO_FEW_PLOTS``, ``GAP``; see ``REASON_NAMES``).
    ``t_start``/``t_end``: times of the first/last plot of each segment (input time units).
    ``velocity`` (S, 2) m/s and ``velocity_cov`` (S, 2, 2): information-weighted mean of the per-channel CV
    velocities of (S1) and its covariance (from the plot covariances; it ignores bias drift).
    ``chi2``/``dof``: statistic (S2) of each segment; ``n_plots``: plots per segment; ``track``: the
    ``track_index`` value of each segment (0 for :func:`segment_track`).
    """

    segment: np.ndarray
    reason: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    velocity: np.ndarray
    velocity_cov: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    n_plots: np.ndarray
    track: np.ndarray

    @property
    def n_segments(self) -> int:
        return int(self.t_start.shape[0])


# ----------------------------------------------------------------------------------------------------------
# Public functions
# ----------------------------------------------------------------------------------------------------------


def segment_track(t, xy, cov, channel, options: SegmentationOptions | None = None) -> SegmentLabels:
    """Constant-velocity segments of one aircraft.

    ``t`` (n,) s, ``xy`` (n, 2) m on the system plane (not bias-corrected), ``cov`` (n, 2, 2) m² measurement
    covariance on the plane, ``channel`` (n,) int virtual-sensor index. Plots may come in any order.
    """
    t = np.asarray(t)
    return segment_tracks(np.zeros(t.shape[0], dtype=np.int64), t, xy, cov, channel, options)


def segment_tracks(track_index, t, xy, cov, channel, options: SegmentationOptions | None = None) -> SegmentLabels:
    """Constant-velocity segments of many aircraft at once; segment ids are unique across tracks.

    ``track_index`` (n,) int aircraft label; the other arrays as in :func:`segment_track`. Plots may come in
    any order. Cost O(n log n).
    """
    options = options or SegmentationOptions()
    track_index, t, xy, cov, channel = _validate(track_index, t, xy, cov, channel)
    n = t.shape[0]
    if n == 0:
        return _empty_labels()

    order = np.lexsort((t, track_index))
    tr_s = track_index[order]
    brk = np.flatnonzero(tr_s[1:] != tr_s[:-1]) + 1
    starts = np.concatenate(([0], brk)).astype(np.int64)
    ends = np.concatenate((brk, [n])).astype(np.int64)
    lengths = ends - starts

    # refer times and positions to each track's first plot (catastrophic cancellation otherwise)
    t_s = t[order]
    t0 = np.repeat(t_s[starts], lengths)
    t_rel = t_s - t0
    xy_s = xy[order]
    x_rel = xy_s[:, 0] - np.repeat(xy_s[starts, 0], lengths)
    y_rel = xy_s[:, 1] - np.repeat(xy_s[starts, 1], lengths)

    c_s = cov[order]
    a, b, d = c_s[:, 0, 0], 0.5 * (c_s[:, 0, 1] + c_s[:, 1, 0]), c_s[:, 1, 1]
    det = a * d - b * b
    wxx, wxy, wyy = d / det, -b / det, a / det

    # channels renumbered 0..C_track-1 within each track
    ch_s = channel[order]
    _, ch_dense = np.unique(ch_s, return_inverse=True)
    n_ch_total = int(ch_dense.max()) + 1
    _, tr_dense = np.unique(tr_s, return_inverse=True)
    pair = tr_dense.astype(np.int64) * n_ch_total + ch_dense
    _, pair_id = np.unique(pair, return_inverse=True)
    pair_id = pair_id.astype(np.int64)
    first_pair = np.minimum.reduceat(pair_id, starts)
    lch = pair_id - np.repeat(first_pair, lengths)
    n_ch_track = np.maximum.reduceat(lch, starts) + 1

    max_dof = int(min(2 * lengths.max(), _CHI2_TABLE_MAX))
    alpha = float(options.significance)
    table = stats.chi2.isf(alpha, np.arange(1, max_dof + 1)).astype(np.float64)
    z_alpha = float(stats.norm.isf(alpha))

    seg_s, reason_s, s_track, s_t0, s_t1, s_vel, s_vcov, s_chi2, s_dof, s_n, n_seg = _segment_core(
        t_rel, x_rel, y_rel, wxx, wxy, wyy, lch, starts, ends, n_ch_track.astype(np.int64),
        alpha, float(options.min_duration_s), int(options.min_plots), float(options.max_gap_s),
        float(options.onset_window_s), table, z_alpha)

    # segments in order of (track, time); ids unique across tracks
    s_track, s_t0, s_t1 = s_track[:n_seg], s_t0[:n_seg], s_t1[:n_seg]
    seg_order = np.lexsort((s_t0, s_track))
    new_id = np.empty(n_seg + 1, dtype=np.int64)
    new_id[seg_order] = np.arange(n_seg)
    new_id[n_seg] = -1
    seg_s = new_id[np.where(seg_s >= 0, seg_s, n_seg)]

    segment = np.empty(n, dtype=np.int64)
    reason = np.empty(n, dtype=np.int8)
    segment[order] = seg_s
    reason[order] = reason_s
    trk = s_track[seg_order]
    base = t_s[starts][trk]  # first time of the segment's track
    return SegmentLabels(
        segment=segment, reason=reason,
        t_start=base + s_t0[seg_order], t_end=base + s_t1[seg_order],
        velocity=s_vel[:n_seg][seg_order], velocity_cov=s_vcov[:n_seg][seg_order],
        chi2=s_chi2[:n_seg][seg_order], dof=s_dof[:n_seg][seg_order], n_plots=s_n[:n_seg][seg_order],
        track=tr_s[starts][trk])


# ----------------------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------------------


def _validate(track_index, t, xy, cov, channel):
    t = np.asarray(t, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    track_index = np.asarray(track_index)
    channel = np.asarray(channel)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (n,), got {t.shape}")
    n = t.shape[0]
    if xy.shape != (n, 2):
        raise ValueError(f"xy must have shape ({n}, 2), got {xy.shape}")
    if cov.shape != (n, 2, 2):
        raise ValueError(f"cov must have shape ({n}, 2, 2), got {cov.shape}")
    for name, arr in (("track_index", track_index), ("channel", channel)):
        if arr.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
        if n and not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"{name} must be integer, got dtype {arr.dtype}")
    for name, arr in (("t", t), ("xy", xy), ("cov", cov)):
        bad = ~np.isfinite(arr.reshape(n, -1 if n else 1)).all(axis=1) if n else np.zeros(0, dtype=bool)
        if bad.any():
            raise ValueError(f"{name} row {int(np.flatnonzero(bad)[0])} is not finite")
    if n:
        a, b, c, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1]
        scale = np.maximum(np.abs(a) + np.abs(d), 1e-300)
        bad = np.abs(b - c) > 1e-9 * scale
        if bad.any():
            raise ValueError(f"cov row {int(np.flatnonzero(bad)[0])} is not symmetric")
        bad = ~((a > 0) & (d > 0) & (a * d - b * c > 1e-12 * scale * scale))
        if bad.any():
            raise ValueError(f"cov row {int(np.flatnonzero(bad)[0])} is not positive definite")
    return track_index.astype(np.int64), t, xy, cov, channel.astype(np.int64)


def _empty_labels() -> SegmentLabels:
    f = np.zeros(0)
    return SegmentLabels(segment=np.zeros(0, dtype=np.int64), reason=np.zeros(0, dtype=np.int8), t_start=f,
                         t_end=f.copy(), velocity=np.zeros((0, 2)), velocity_cov=np.zeros((0, 2, 2)),
                         chi2=f.copy(), dof=np.zeros(0, dtype=np.int64), n_plots=np.zeros(0, dtype=np.int64),
                         track=np.zeros(0, dtype=np.int64))


# ----------------------------------------------------------------------------------------------------------
# Compiled core
# ----------------------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _chi2_threshold(dof, table, z_alpha):
    """Upper ``significance`` quantile of chi2(dof): exact table, Wilson-Hilferty beyond it."""
    if dof <= table.shape[0]:
        return table[dof - 1]
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + z_alpha * np.sqrt(h)) ** 3


@nb.njit(cache=True)
def _onset_threshold(p):
    """Upper p quantile of chi2(2), the onset GLR for a fixed onset: -2 ln p."""
    return -2.0 * np.log(p)


@nb.njit(cache=True)
def _inv4(a, out):
    """Inverse of a symmetric positive definite 4x4 matrix by 2x2 blocks (Schur complement); False if it is
    (near) singular. ``a = [[P, Q], [Q^T, R]]``: ``S = R - Q^T P^-1 Q``, ``inv = [[P^-1 + X S^-1 X^T, -X S^-1],
    [-S^-1 X^T, S^-1]]`` with ``X = P^-1 Q``."""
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
    out[0, 0] = i00 - (y00 * x00 + y01 * x01)
    out[0, 1] = i01 - (y00 * x10 + y01 * x11)
    out[1, 1] = i11 - (y10 * x10 + y11 * x11)
    out[1, 0] = out[0, 1]
    out[0, 2] = y00
    out[0, 3] = y01
    out[1, 2] = y10
    out[1, 3] = y11
    out[2, 0] = y00
    out[3, 0] = y01
    out[2, 1] = y10
    out[3, 1] = y11
    out[2, 2] = j00
    out[2, 3] = j01
    out[3, 2] = j01
    out[3, 3] = j11
    return True


@nb.njit(cache=True)
def _fit_lines(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, use, tref, xref, yref, theta, ainv, ok, cnt, chi2c, rx, ry):
    """Per-channel weighted LS of (S1) over plots [lo, hi) of channels with ``use[c]``.

    Fills ``theta`` (C, 4) = (px, py, vx, vy) at ``tref`` (positions relative to ``xref, yref``), ``ainv``
    (C, 4, 4) = A_c^-1, ``ok`` (fit defined), ``cnt`` (plots), ``chi2c`` (sum r^T W r), and residuals
    ``rx, ry`` of every used plot.
    """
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
        tau = t[k] - tref
        zx = x[k] - xref
        zy = y[k] - yref
        a = wxx[k]
        b = wxy[k]
        d = wyy[k]
        # H^T W H with H = [I, tau I]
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
    tmp = np.zeros((4, 4))
    inv = np.zeros((4, 4))
    for c in range(C):
        if not use[c] or cnt[c] < 2:
            continue
        # A = [[S0, S1], [S1, S2]], S_j = sum tau^j W (symmetric 2x2)
        for i in range(4):
            for j in range(i):
                A[c, i, j] = A[c, j, i]
        A[c, 1, 2] = A[c, 0, 3]
        A[c, 2, 1] = A[c, 0, 3]
        for i in range(4):
            for j in range(4):
                tmp[i, j] = A[c, i, j]
        if _inv4(tmp, inv):
            ok[c] = True
            for i in range(4):
                s = 0.0
                for j in range(4):
                    ainv[c, i, j] = inv[i, j]
                    s += inv[i, j] * bv[c, j]
                theta[c, i] = s
    for k in range(lo, hi):
        c = lch[k]
        if not use[c] or not ok[c]:
            continue
        tau = t[k] - tref
        r0 = x[k] - xref - theta[c, 0] - tau * theta[c, 2]
        r1 = y[k] - yref - theta[c, 1] - tau * theta[c, 3]
        rx[k] = r0
        ry[k] = r1
        chi2c[c] += wxx[k] * r0 * r0 + 2.0 * wxy[k] * r0 * r1 + wyy[k] * r1 * r1


@nb.njit(cache=True)
def _glr2(mx, my, m00, m01, m11, d00, d11):
    """``m^T M^-1 m`` for the 2x2 Schur complement ``M``; -1 when ``M`` is numerically singular, i.e. its
    smallest eigenvalue is below 1e-9 of the trace of the unprojected ``D`` (regressor nearly a CV line)."""
    tr = m00 + m11
    det = m00 * m11 - m01 * m01
    disc = max(tr * tr - 4.0 * det, 0.0)
    lam_min = 0.5 * (tr - np.sqrt(disc))
    if not (lam_min > 1e-9 * (d00 + d11)) or det <= 0.0:
        return -1.0
    return (m11 * mx * mx - 2.0 * m01 * mx * my + m00 * my * my) / det


@nb.njit(cache=True)
def _kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB):
    """Kink GLR (S3) at ``s = t[k]`` over the window plots [w0, w1): per-channel lines fitted in the window
    (channels with < 3 plots there left out), times referred to ``s`` and positions to plot ``k``. Returns -1
    when the kink is not determined (e.g. no plots on one side)."""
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
        zx = x[kk] - x0
        zy = y[kk] - y0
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
        if tau > 0.0:  # kink regressor g = (t - s)_+ = tau
            B[c, 0, 0] += tau * a
            B[c, 0, 1] += tau * b
            B[c, 1, 0] += tau * b
            B[c, 1, 1] += tau * d
            B[c, 2, 0] += tau * tau * a
            B[c, 2, 1] += tau * tau * b
            B[c, 3, 0] += tau * tau * b
            B[c, 3, 1] += tau * tau * d
            d00 += tau * tau * a
            d01 += tau * tau * b
            d11 += tau * tau * d
            gz0 += tau * wzx
            gz1 += tau * wzy
    q00 = 0.0
    q01 = 0.0
    q11 = 0.0
    m0 = gz0
    m1 = gz1
    usable = True
    for c in range(C):
        if nc[c] < 3:
            continue
        for i in range(4):
            for j in range(i):
                A[c, i, j] = A[c, j, i]
        A[c, 1, 2] = A[c, 0, 3]
        A[c, 2, 1] = A[c, 0, 3]
        for i in range(4):
            for j in range(4):
                tmp[i, j] = A[c, i, j]
        if not _inv4(tmp, ainv):
            usable = False
            break
        for i in range(4):
            acc = 0.0
            for j in range(4):
                acc += ainv[i, j] * bv[c, j]
            theta[i] = acc
        for i in range(4):
            for j in range(2):
                acc = 0.0
                for l in range(4):
                    acc += ainv[i, l] * B[c, l, j]
                AB[i, j] = acc
        for i in range(4):
            q00 += B[c, i, 0] * AB[i, 0]
            q01 += B[c, i, 0] * AB[i, 1]
            q11 += B[c, i, 1] * AB[i, 1]
            m0 -= B[c, i, 0] * theta[i]
            m1 -= B[c, i, 1] * theta[i]
    if not usable:
        return -1.0
    return _glr2(m0, m1, d00 - q00, d01 - q01, d11 - q11, d00, d11)


@nb.njit(cache=True)
def _kink_profile(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, half_window, out):
    """``out[k]`` = kink GLR at ``t[k]`` over the plots of [lo, hi) within ``half_window`` of it, for every
    k in [lo, hi - 1) whose successor has a later time (-1 elsewhere)."""
    A = np.zeros((C, 4, 4))
    bv = np.zeros((C, 4))
    B = np.zeros((C, 4, 2))
    nc = np.zeros(C, dtype=np.int64)
    ainv = np.zeros((4, 4))
    tmp = np.zeros((4, 4))
    theta = np.zeros(4)
    AB = np.zeros((4, 2))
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
        out[k] = _kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB)


@nb.njit(cache=True)
def _kink_split(t, x, y, wxx, wxy, wyy, lch, lo, hi, g0, g1, C, half_window, gk):
    """Index k of the split [lo, k] | [k+1, hi) at the strongest local velocity change (step 3).

    ``gk`` is the kink profile of the gap-free interval [g0, g1) (``_kink_profile``): a candidate whose window
    holds no plot outside [lo, hi) keeps that value; the few near the ends of [lo, hi) are evaluated again
    with their windows clipped to [lo, hi). A local window finds the manoeuvre itself rather than a
    compromise between several of them. Returns -1 if no candidate is usable.
    """
    A = np.zeros((C, 4, 4))
    bv = np.zeros((C, 4))
    B = np.zeros((C, 4, 2))
    nc = np.zeros(C, dtype=np.int64)
    ainv = np.zeros((4, 4))
    tmp = np.zeros((4, 4))
    theta = np.zeros(4)
    AB = np.zeros((4, 2))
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
            g = _kink_glr(t, x, y, wxx, wxy, wyy, lch, k, w0, w1, C, A, bv, B, nc, ainv, tmp, theta, AB)
        if g > best:
            best = g
            best_k = k
    return best_k


@nb.njit(cache=True)
def _onset(t, x, y, wxx, wxy, wyy, lch, dlo, dhi, C, use, direction, t_edge, window,
           theta, ainv, ok, cnt, chi2c, rx, ry):
    """Onset test (S4) for the end of a segment at ``t_edge`` (direction +1: later end, -1: earlier end).

    Domain [dlo, dhi): the segment plus the plots beyond the tested end (see ``_beyond``). Candidate onsets
    ``u0`` lie on a grid of ``_ONSET_STEP`` seconds from ``window`` seconds inside the segment to the last plot
    beyond it. Returns (onset estimate, max GLR ~ chi2(2) for a fixed onset, number of usable candidates); the
    estimate is the earliest onset (deepest into the segment) whose GLR is within ``_ONSET_PROFILE`` of the
    maximum (a profile-likelihood bound, so that the first, nearly invisible seconds of a manoeuvre are left
    out rather than kept).
    """
    _fit_lines(t, x, y, wxx, wxy, wyy, lch, dlo, dhi, C, use, t_edge, x[dlo], y[dlo], theta, ainv, ok, cnt,
               chi2c, rx, ry)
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
            q = 0.5 * (u - u0) * (u - u0)
            tau = t[k] - t_edge
            a = wxx[k]
            b = wxy[k]
            d = wyy[k]
            mx += q * (a * rx[k] + b * ry[k])
            my += q * (b * rx[k] + d * ry[k])
            d00 += q * q * a
            d01 += q * q * b
            d11 += q * q * d
            # B_c = sum H^T W q = [q W; q tau W]
            Bq[c, 0, 0] += q * a
            Bq[c, 0, 1] += q * b
            Bq[c, 1, 0] += q * b
            Bq[c, 1, 1] += q * d
            Bq[c, 2, 0] += q * tau * a
            Bq[c, 2, 1] += q * tau * b
            Bq[c, 3, 0] += q * tau * b
            Bq[c, 3, 1] += q * tau * d
        if n_after == 0:
            continue
        q00 = 0.0
        q01 = 0.0
        q11 = 0.0
        for c in range(C):
            if not use[c] or not ok[c]:
                continue
            for i in range(4):
                for jj in range(2):
                    acc = 0.0
                    for l in range(4):
                        acc += ainv[c, i, l] * Bq[c, l, jj]
                    AB[i, jj] = acc
            for i in range(4):
                q00 += Bq[c, i, 0] * AB[i, 0]
                q01 += Bq[c, i, 0] * AB[i, 1]
                q11 += Bq[c, i, 1] * AB[i, 1]
        g = _glr2(mx, my, d00 - q00, d01 - q01, d11 - q11, d00, d11)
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
def _stats(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, min_plots, use_all, theta, ainv, ok, cnt, chi2c, rx, ry,
           contrib, kuse):
    """Fit (S1) on [lo, hi) (all channels, times referred to the middle) and the sums of (S2).

    Returns (chi2, dof, n_contrib) over channels with >= min_plots plots (``contrib``) and (chi2k, dofk) over
    channels with >= 3 plots (``kuse``), and the reference time.
    """
    tref = 0.5 * (t[lo] + t[hi - 1])
    _fit_lines(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, use_all, tref, x[lo], y[lo], theta, ainv, ok, cnt, chi2c,
               rx, ry)
    chi2 = 0.0
    dof = 0
    nc = 0
    chi2k = 0.0
    dofk = 0
    for c in range(C):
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
def _passes(chi2, dof, table, z_alpha):
    return dof > 0 and chi2 <= _chi2_threshold(dof, table, z_alpha)


@nb.njit(cache=True)
def _split_atoms(t, x, y, wxx, wxy, wyy, lch, lo0, hi0, C, min_plots, min_dur, table, z_alpha, use_all,
                 theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi, a_st, n_atoms, g0, g1, gk, gk_ok):
    """Binary segmentation (steps 2-3) of [lo0, hi0) within the gap-free interval [g0, g1); appends the pieces,
    in time order, to a_lo/a_hi/a_st. ``gk`` caches the kink profile of [g0, g1), computed on first use
    (``gk_ok[0]``)."""
    cap = 2 * (hi0 - lo0) + 4
    st_lo = np.empty(cap, dtype=np.int64)
    st_hi = np.empty(cap, dtype=np.int64)
    st_lo[0] = lo0
    st_hi[0] = hi0
    sp = 1
    while sp > 0:
        sp -= 1
        lo = st_lo[sp]
        hi = st_hi[sp]
        if hi <= lo:
            continue
        chi2, dof, nc, chi2k, dofk, tref = _stats(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, min_plots, use_all,
                                                  theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse)
        if t[hi - 1] - t[lo] < min_dur or nc == 0:
            # too short or too few plots for a segment: split on while it fails, so that its CV parts can
            # still be merged with neighbouring pieces (step 2 of the merge below)
            if dofk == 0 or _passes(chi2k, dofk, table, z_alpha):
                st = _ST_SHORT_CV if t[hi - 1] - t[lo] < min_dur else _ST_FEW
            elif hi - lo < _MIN_SPLIT_PLOTS:
                st = _ST_SHORT_MAN
            else:
                st = _ST_SPLIT
        elif _passes(chi2, dof, table, z_alpha):
            st = _ST_PASS
        else:
            st = _ST_SPLIT
        if st != _ST_SPLIT:
            a_lo[n_atoms] = lo
            a_hi[n_atoms] = hi
            a_st[n_atoms] = st
            n_atoms += 1
            continue
        if not gk_ok[0]:
            _kink_profile(t, x, y, wxx, wxy, wyy, lch, g0, g1, C, 0.5 * min_dur, gk)
            gk_ok[0] = True
        ks = _kink_split(t, x, y, wxx, wxy, wyy, lch, lo, hi, g0, g1, C, 0.5 * min_dur, gk)
        if ks < lo or ks >= hi - 1:
            ks = (lo + hi) // 2 - 1  # no usable kink: halve
            if ks < lo:
                ks = lo
        # right piece first: the left one is processed (and emitted) first
        st_lo[sp] = ks + 1
        st_hi[sp] = hi
        sp += 1
        st_lo[sp] = lo
        st_hi[sp] = ks + 1
        sp += 1
    return n_atoms


@nb.njit(cache=True)
def _merge_cost(t, x, y, wxx, wxy, wyy, lch, lo, mid, hi, C, min_plots, min_dur, table, z_alpha, use_all,
                theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, chi2k_a, dofk_a, chi2k_b, dofk_b):
    """Cost of merging the adjacent pieces [lo, mid) and [mid, hi): ``d / thr(ddof)`` for the increment
    ``d = T(union) - T(a) - T(b)`` of (S2) over channels with >= 3 plots (chi2(ddof) if both pieces lie on the
    same CV lines); 1e300 when the increment or the union fails its test. Also returns the union's status."""
    chi2, dof, nc, chi2k, dofk, tref = _stats(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, min_plots, use_all,
                                              theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse)
    ddof = dofk - dofk_a - dofk_b
    if ddof <= 0:
        return 1e300, _ST_SHORT_MAN
    d = chi2k - chi2k_a - chi2k_b
    thr = _chi2_threshold(ddof, table, z_alpha)
    if d > thr:
        return 1e300, _ST_SHORT_MAN
    if nc > 0:
        if not _passes(chi2, dof, table, z_alpha):
            return 1e300, _ST_SHORT_MAN
    elif not _passes(chi2k, dofk, table, z_alpha):
        return 1e300, _ST_SHORT_MAN
    if t[hi - 1] - t[lo] < min_dur:
        st = _ST_SHORT_CV
    elif nc == 0:
        st = _ST_FEW
    else:
        st = _ST_PASS
    return max(d, 0.0) / thr, st


@nb.njit(cache=True)
def _beyond(t, x, y, wxx, wxy, wyy, lch, k0, k_stop, step, t_limit, use, theta, tref, xref, yref):
    """Plots beyond a segment end for the onset test (S4): from ``k0`` in direction ``step`` while within
    ``t_limit`` and before ``k_stop``, up to and including the first plot (of a ``use`` channel) whose residual
    from the segment's own line of its channel exceeds ``_BEYOND_NIS`` (r^T W r). Farther plots carry no more
    information on the onset and would bend the quadratic model (S4) away from the true path. Returns the
    exclusive end index in direction ``step``."""
    k = k0
    while k != k_stop and step * (t[k] - t_limit) <= 0.0:
        c = lch[k]
        k += step
        if use[c]:
            tau = t[k - step] - tref
            r0 = x[k - step] - xref - theta[c, 0] - tau * theta[c, 2]
            r1 = y[k - step] - yref - theta[c, 1] - tau * theta[c, 3]
            kk = k - step
            if wxx[kk] * r0 * r0 + 2.0 * wxy[kk] * r0 * r1 + wyy[kk] * r1 * r1 > _BEYOND_NIS:
                break
    return k


@nb.njit(cache=True)
def _end_tests(t, x, y, wxx, wxy, wyy, lch, lo, hi, g0, g1, C, min_plots, alpha, window, use_all, theta, ainv,
               ok, cnt, chi2c, rx, ry, contrib, kuse):
    """Onset tests (S4) at the later then the earlier end of [lo, hi) (inside the gap-free interval [g0, g1));
    returns the kept range [new_lo, new_hi)."""
    new_lo = lo
    new_hi = hi
    tref = _stats(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, min_plots, use_all, theta, ainv, ok, cnt, chi2c, rx,
                  ry, contrib, kuse)[5]
    t_e = t[hi - 1]
    dhi = _beyond(t, x, y, wxx, wxy, wyy, lch, hi, g1, 1, t_e + window, contrib, theta, tref, x[lo], y[lo])
    t_on, g, n_cand = _onset(t, x, y, wxx, wxy, wyy, lch, lo, dhi, C, contrib, 1, t_e, window, theta, ainv, ok,
                             cnt, chi2c, rx, ry)
    if n_cand > 0 and g > _onset_threshold(alpha / n_cand) and t_on < t_e:
        while new_hi > lo and t[new_hi - 1] > t_on:
            new_hi -= 1
    if new_hi - lo < 2:
        return lo, new_hi
    t_s = t[lo]
    tref = _stats(t, x, y, wxx, wxy, wyy, lch, lo, new_hi, C, min_plots, use_all, theta, ainv, ok, cnt, chi2c,
                  rx, ry, contrib, kuse)[5]
    dlo = _beyond(t, x, y, wxx, wxy, wyy, lch, lo - 1, g0 - 1, -1, t_s - window, contrib, theta, tref, x[lo],
                  y[lo]) + 1
    t_on, g, n_cand = _onset(t, x, y, wxx, wxy, wyy, lch, dlo, new_hi, C, contrib, -1, t_s, window, theta, ainv,
                             ok, cnt, chi2c, rx, ry)
    if n_cand > 0 and g > _onset_threshold(alpha / n_cand) and t_on > t_s:
        while new_lo < new_hi and t[new_lo] < t_on:
            new_lo += 1
    return new_lo, new_hi


@nb.njit(cache=True)
def _part_reason(t, lo, hi, st, min_dur):
    """Reason code of a part that is not a segment. A part consistent with CV but shorter than
    ``min_duration_s`` is ``TOO_SHORT`` if it lasts at least half of it, else ``MANOEUVRE``: the binary
    segmentation cuts a turn into short pieces that each fit a line within the noise (an arc of a 1 deg/s turn
    at 120 m/s fails (S2) within about 30 s, sharper turns sooner), while a straight stretch between
    manoeuvres stays whole after the merge of step 4."""
    if st == _ST_SHORT_CV:
        return TOO_SHORT if t[hi - 1] - t[lo] >= 0.5 * min_dur else MANOEUVRE
    if st == _ST_FEW:
        return TOO_FEW_PLOTS
    return MANOEUVRE


@nb.njit(cache=True)
def _set_cost(t, x, y, wxx, wxy, wyy, lch, i, C, min_plots, min_dur, table, z_alpha, use_all, theta, ainv,
              ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi, a_st, a_c2, a_df, a_nxt, a_cost, a_mst):
    """Merge cost of atom ``i`` with its successor (1e300 if not mergeable)."""
    a_cost[i] = 1e300
    j = a_nxt[i]
    if j < 0 or a_st[i] == _ST_SHORT_MAN or a_st[j] == _ST_SHORT_MAN:
        return
    a_cost[i], a_mst[i] = _merge_cost(t, x, y, wxx, wxy, wyy, lch, a_lo[i], a_hi[i], a_hi[j], C, min_plots,
                                      min_dur, table, z_alpha, use_all, theta, ainv, ok, cnt, chi2c, rx, ry,
                                      contrib, kuse, a_c2[i], a_df[i], a_c2[j], a_df[j])


@nb.njit(cache=True)
def _segment_core(t, x, y, wxx, wxy, wyy, lch, starts, ends, n_ch, alpha, min_dur, min_plots, max_gap,
                  window, table, z_alpha):
    n = t.shape[0]
    seg = -np.ones(n, dtype=np.int64)
    reason = np.zeros(n, dtype=np.int8)
    max_seg = n // min_plots + 1
    s_track = np.zeros(max_seg, dtype=np.int64)
    s_t0 = np.zeros(max_seg)
    s_t1 = np.zeros(max_seg)
    s_vel = np.zeros((max_seg, 2))
    s_vcov = np.zeros((max_seg, 2, 2))
    s_chi2 = np.zeros(max_seg)
    s_dof = np.zeros(max_seg, dtype=np.int64)
    s_n = np.zeros(max_seg, dtype=np.int64)
    n_seg = 0
    rx = np.zeros(n)
    ry = np.zeros(n)
    gk = np.zeros(n)  # kink profile of the current gap-free interval
    gk_ok = np.zeros(1, dtype=np.bool_)
    for tr in range(starts.shape[0]):
        lo_t = starts[tr]
        hi_t = ends[tr]
        C = n_ch[tr]
        theta = np.zeros((C, 4))
        ainv = np.zeros((C, 4, 4))
        ok = np.zeros(C, dtype=np.bool_)
        cnt = np.zeros(C, dtype=np.int64)
        chi2c = np.zeros(C)
        use_all = np.ones(C, dtype=np.bool_)
        contrib = np.zeros(C, dtype=np.bool_)
        kuse = np.zeros(C, dtype=np.bool_)
        m_tr = hi_t - lo_t
        cap = 3 * m_tr + 4  # atoms ever created: a partition refined by trims and re-splits
        a_lo = np.empty(cap, dtype=np.int64)
        a_hi = np.empty(cap, dtype=np.int64)
        a_st = np.empty(cap, dtype=np.int64)
        a_c2 = np.empty(cap)
        a_df = np.empty(cap, dtype=np.int64)
        a_cost = np.empty(cap)
        a_mst = np.empty(cap, dtype=np.int64)
        a_nxt = np.empty(cap, dtype=np.int64)
        a_prv = np.empty(cap, dtype=np.int64)
        a_tested = np.empty(cap, dtype=np.bool_)
        b_lo = np.empty(m_tr, dtype=np.int64)
        b_hi = np.empty(m_tr, dtype=np.int64)
        b_st = np.empty(m_tr, dtype=np.int64)
        g0 = lo_t
        while g0 < hi_t:
            # gap-free interval [g0, g1)
            g1 = g0 + 1
            while g1 < hi_t and t[g1] - t[g1 - 1] <= max_gap:
                g1 += 1
            if t[g1 - 1] - t[g0] < min_dur:
                code = GAP if (g0 > lo_t or g1 < hi_t) else TOO_SHORT
                for kk in range(g0, g1):
                    reason[kk] = code
                g0 = g1
                continue
            # 1. binary segmentation into pieces (a doubly linked list of atoms, in time order)
            gk_ok[0] = False
            P = _split_atoms(t, x, y, wxx, wxy, wyy, lch, g0, g1, C, min_plots, min_dur, table, z_alpha, use_all,
                             theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi, a_st, 0, g0, g1, gk,
                             gk_ok)
            n_alloc = P
            head = 0
            for i in range(P):
                a_nxt[i] = i + 1 if i + 1 < P else -1
                a_prv[i] = i - 1
                a_tested[i] = False
                res = _stats(t, x, y, wxx, wxy, wyy, lch, a_lo[i], a_hi[i], C, min_plots, use_all, theta, ainv, ok,
                             cnt, chi2c, rx, ry, contrib, kuse)
                a_c2[i] = res[3]
                a_df[i] = res[4]
            for i in range(P):
                _set_cost(t, x, y, wxx, wxy, wyy, lch, i, C, min_plots, min_dur, table, z_alpha, use_all, theta,
                          ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi, a_st, a_c2, a_df, a_nxt, a_cost,
                          a_mst)
            for _round in range(_MAX_ROUNDS):
                # 2. merge adjacent consistent pieces, most consistent pair first (repairs splits that fell
                #    inside a straight leg)
                while True:
                    best = 1.0
                    bi = -1
                    i = head
                    while i >= 0:
                        if a_cost[i] < best:
                            best = a_cost[i]
                            bi = i
                        i = a_nxt[i]
                    if bi < 0:
                        break
                    j = a_nxt[bi]
                    a_hi[bi] = a_hi[j]
                    a_st[bi] = a_mst[bi]
                    a_tested[bi] = False
                    a_nxt[bi] = a_nxt[j]
                    if a_nxt[j] >= 0:
                        a_prv[a_nxt[j]] = bi
                    res = _stats(t, x, y, wxx, wxy, wyy, lch, a_lo[bi], a_hi[bi], C, min_plots, use_all, theta,
                                 ainv, ok, cnt, chi2c, rx, ry, contrib, kuse)
                    a_c2[bi] = res[3]
                    a_df[bi] = res[4]
                    for i in (a_prv[bi], bi):
                        if i >= 0:
                            _set_cost(t, x, y, wxx, wxy, wyy, lch, i, C, min_plots, min_dur, table, z_alpha,
                                      use_all, theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi,
                                      a_st, a_c2, a_df, a_nxt, a_cost, a_mst)
                # 3. onset tests (S4) at the ends of every untested segment; trimmed ends become manoeuvre
                #    pieces, the shortened segment is tested (and split) again
                changed = False
                i = head
                while i >= 0:
                    nxt = a_nxt[i]
                    if a_st[i] != _ST_PASS or a_tested[i] or window <= 0.0:
                        a_tested[i] = True
                        i = nxt
                        continue
                    a_tested[i] = True
                    lo = a_lo[i]
                    hi = a_hi[i]
                    new_lo, new_hi = _end_tests(t, x, y, wxx, wxy, wyy, lch, lo, hi, g0, g1, C, min_plots, alpha,
                                                window, use_all, theta, ainv, ok, cnt, chi2c, rx, ry, contrib,
                                                kuse)
                    if new_lo == lo and new_hi == hi:
                        i = nxt
                        continue
                    if n_alloc + (new_hi - new_lo) + 2 > cap:
                        i = nxt  # no room for more pieces (not reached in practice): keep the segment
                        continue
                    changed = True
                    # replacement atoms for [lo, hi): [lo, new_lo) manoeuvre, re-split middle, [new_hi, hi)
                    Q = 0
                    if new_lo > lo:
                        b_lo[Q] = lo
                        b_hi[Q] = new_lo
                        b_st[Q] = _ST_SHORT_MAN
                        Q += 1
                    if new_hi > new_lo:
                        Q = _split_atoms(t, x, y, wxx, wxy, wyy, lch, new_lo, new_hi, C, min_plots, min_dur, table,
                                         z_alpha, use_all, theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse,
                                         b_lo, b_hi, b_st, Q, g0, g1, gk, gk_ok)
                    if hi > new_hi and new_hi >= new_lo:
                        b_lo[Q] = max(new_hi, lo)
                        b_hi[Q] = hi
                        b_st[Q] = _ST_SHORT_MAN
                        Q += 1
                    prv = a_prv[i]
                    last = prv
                    for q in range(Q):
                        k = i if q == 0 else n_alloc
                        if q > 0:
                            n_alloc += 1
                        a_lo[k] = b_lo[q]
                        a_hi[k] = b_hi[q]
                        a_st[k] = b_st[q]
                        a_tested[k] = True  # the new ends are the tested ones
                        res = _stats(t, x, y, wxx, wxy, wyy, lch, b_lo[q], b_hi[q], C, min_plots, use_all, theta,
                                     ainv, ok, cnt, chi2c, rx, ry, contrib, kuse)
                        a_c2[k] = res[3]
                        a_df[k] = res[4]
                        a_prv[k] = last
                        if last >= 0:
                            a_nxt[last] = k
                        else:
                            head = k
                        last = k
                    a_nxt[last] = nxt
                    if nxt >= 0:
                        a_prv[nxt] = last
                    k = i
                    if prv >= 0:
                        k = prv
                    while k >= 0 and k != nxt:
                        _set_cost(t, x, y, wxx, wxy, wyy, lch, k, C, min_plots, min_dur, table, z_alpha, use_all,
                                  theta, ainv, ok, cnt, chi2c, rx, ry, contrib, kuse, a_lo, a_hi, a_st, a_c2,
                                  a_df, a_nxt, a_cost, a_mst)
                        k = a_nxt[k]
                    i = nxt
                if not changed:
                    break
            # 4. labels and accepted segments
            i = head
            while i >= 0:
                lo = a_lo[i]
                hi = a_hi[i]
                st = a_st[i]
                i = a_nxt[i]
                if st != _ST_PASS:
                    code = _part_reason(t, lo, hi, st, min_dur)
                    for kk in range(lo, hi):
                        reason[kk] = code
                    continue
                chi2, dof, nc, chi2k, dofk, tref = _stats(t, x, y, wxx, wxy, wyy, lch, lo, hi, C, min_plots,
                                                          use_all, theta, ainv, ok, cnt, chi2c, rx, ry, contrib,
                                                          kuse)
                t_first = 1e300
                t_last = -1e300
                for kk in range(lo, hi):
                    if contrib[lch[kk]]:
                        t_first = min(t_first, t[kk])
                        t_last = max(t_last, t[kk])
                if t_last - t_first < min_dur:
                    for kk in range(lo, hi):
                        reason[kk] = TOO_SHORT
                    continue
                sid = n_seg
                n_seg += 1
                npl = 0
                for kk in range(lo, hi):
                    if contrib[lch[kk]]:
                        seg[kk] = sid
                        reason[kk] = IN_SEGMENT
                        npl += 1
                    else:
                        reason[kk] = TOO_FEW_PLOTS
                _velocity(C, contrib, theta, ainv, s_vel[sid], s_vcov[sid])
                s_track[sid] = tr
                s_t0[sid] = t_first
                s_t1[sid] = t_last
                s_chi2[sid] = chi2
                s_dof[sid] = dof
                s_n[sid] = npl
            g0 = g1
    return seg, reason, s_track, s_t0, s_t1, s_vel, s_vcov, s_chi2, s_dof, s_n, n_seg


@nb.njit(cache=True)
def _velocity(C, use, theta, ainv, vel, vcov):
    """Information-weighted mean of the per-channel velocities (theta[:, 2:4], covariance ainv[:, 2:4, 2:4])."""
    i00 = 0.0
    i01 = 0.0
    i11 = 0.0
    j0 = 0.0
    j1 = 0.0
    for c in range(C):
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
