"""Driver of the constant-velocity (CV) segmentation: options, result type, reason codes, and the per-aircraft
algorithm that combines the tests (S2), (S3) and (S4) (paper sections 3 and 3.1; the equations are in
:mod:`estimator.segmentation.lines`, :mod:`~estimator.segmentation.kinks` and
:mod:`~estimator.segmentation.onset`).

Input (n plots of many aircraft, any order): ``track_index`` (n,) aircraft label, ``t`` (n,) s, ``xy`` (n, 2) m
on the system plane, ``cov`` (n, 2, 2) m² measurement covariance, ``channel`` (n,) virtual sensor. Output
:class:`SegmentLabels`: per plot a segment index and a reason code, per segment (S,) its span, velocity and
statistic.

Algorithm (per aircraft, plots in time order)
---------------------------------------------
1. Gaps: a time between consecutive plots longer than ``max_gap_s`` splits the trajectory into gap-free
   intervals; an interval shorter than ``min_duration_s`` is left out (``GAP``, or ``TOO_SHORT`` if the whole
   track is that short).
2. Test (S2) of the whole interval at false-alarm probability ``significance``. If it passes, the interval is
   one segment (after step 5). On a straight noisy trajectory this is the only test that can split it, and a
   split also needs the merge test of step 4 to reject: the false split probability is at most the
   significance.
3. An interval that fails is split at the maximum of the kink GLR (S3) over the plots within
   ``min_duration_s / 2`` of each candidate time. Both parts are processed again (binary segmentation,
   ``_split_atoms``) until they pass (S2) or have fewer than ``_MIN_SPLIT_PLOTS`` (6) plots; parts shorter
   than ``min_duration_s`` (or without a channel of ``min_plots`` plots) are tested with the channels that
   have >= 3 plots and split on while they fail.
4. Merge: adjacent parts are joined, most consistent pair first, while the increment of (S2) on joining,
   ``T(a u b) - T(a) - T(b) ~ chi2(ddof)`` (same CV lines on both sides), and (S2) of the union pass
   (``_merge_cost``, cost ``increment / threshold(ddof)``, < 1 to merge). This undoes splits that fell inside
   a straight leg.
5. Ends: each end of a segment is tested for a manoeuvre onset (S4) at ``significance`` (Bonferroni over its
   candidate onsets); the cut plots are ``MANOEUVRE`` and the shortened part is tested again (steps 2-3).
   Steps 4-5 repeat (at most ``_MAX_ROUNDS`` rounds) until nothing changes.
6. Parts that pass are segments; the plots of channels with fewer than ``min_plots`` plots in a segment are
   not used (``TOO_FEW_PLOTS``); parts too short are ``TOO_SHORT`` if consistent with CV, else ``MANOEUVRE``
   (``_part_reason``). A segment's velocity is the information-weighted mean of its channels' CV velocities.

The parts of a gap-free interval are kept as a doubly linked list of atoms (``_Parts``: arrays ``lo, hi``
(index range), ``st`` (status ``_ST_*``), ``c2, df`` ((S2) over channels with >= 3 plots), ``cost, mst``
(merge cost with the successor and the union's status), ``nxt, prv``, ``tested`` (ends tested)). The
kernels take the sorted plots, the fixed settings and one aircraft's fit work arrays as the bundles
``Plots``, ``Settings`` and ``LineFits`` of :mod:`estimator.segmentation.lines`, built once here.

Cost: sorting is O(n log n); per gap-free interval the kink profile is computed once (O(n) with a window of
bounded size) and the binary segmentation re-evaluates only the candidates near the ends of each part, so
the work is O(n log n) (depth of the segmentation times n, plus O(n) for the fits of each level). Loops are
compiled with numba.

Numerics: times (~1e9 s since the epoch) and positions (~1e5 m) are referred to each track's first plot before
anything else; every fit refers times to the middle (or the tested end) of its interval and positions to its
first plot.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np
from scipy import stats

from estimator.segmentation.kinks import kink_profile, kink_split
from estimator.segmentation.lines import (
    Plots,
    Settings,
    chi2_threshold,
    fit_stats,
    mean_velocity,
    new_line_fits,
    passes_cv,
)
from estimator.segmentation.onset import end_tests

__all__ = [
    "SegmentationOptions",
    "SegmentLabels",
    "segment_track",
    "segment_tracks",
    "IN_SEGMENT",
    "MANOEUVRE",
    "TOO_SHORT",
    "TOO_FEW_PLOTS",
    "GAP",
    "REASON_NAMES",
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


def segment_tracks(
    track_index, t, xy, cov, channel, options: SegmentationOptions | None = None, *, threads: int | None = None
) -> SegmentLabels:
    """Constant-velocity segments of many aircraft at once; segment ids are unique across tracks.

    ``track_index`` (n,) int aircraft label; the other arrays as in :func:`segment_track`. Plots may come in
    any order. Cost O(n log n). Aircraft are independent, so above ``PLOTS_PER_THREAD`` plots the compiled
    core runs on groups of whole aircraft in ``threads`` threads at once (default numba's thread count,
    ``NUMBA_NUM_THREADS``; the core releases the GIL); the result is the same to the bit for any count.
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

    plots = Plots(t_rel, x_rel, y_rel, wxx, wxy, wyy, lch)
    settings = Settings(
        alpha=alpha,
        min_dur=float(options.min_duration_s),
        min_plots=int(options.min_plots),
        max_gap=float(options.max_gap_s),
        window=float(options.onset_window_s),
        table=table,
        z_alpha=z_alpha,
    )
    found, n_seg = _segment_groups(plots, settings, starts, ends, n_ch_track.astype(np.int64), threads)

    # segments in order of (track, time); ids unique across tracks
    s_track, s_t0, s_t1 = found.track[:n_seg], found.t0[:n_seg], found.t1[:n_seg]
    seg_order = np.lexsort((s_t0, s_track))
    new_id = np.empty(n_seg + 1, dtype=np.int64)
    new_id[seg_order] = np.arange(n_seg)
    new_id[n_seg] = -1
    seg_s = new_id[np.where(found.seg >= 0, found.seg, n_seg)]

    segment = np.empty(n, dtype=np.int64)
    reason = np.empty(n, dtype=np.int8)
    segment[order] = seg_s
    reason[order] = found.reason
    trk = s_track[seg_order]
    base = t_s[starts][trk]  # first time of the segment's track
    return SegmentLabels(
        segment=segment,
        reason=reason,
        t_start=base + s_t0[seg_order],
        t_end=base + s_t1[seg_order],
        velocity=found.vel[:n_seg][seg_order],
        velocity_cov=found.vcov[:n_seg][seg_order],
        chi2=found.chi2[:n_seg][seg_order],
        dof=found.dof[:n_seg][seg_order],
        n_plots=found.n_plots[:n_seg][seg_order],
        track=tr_s[starts][trk],
    )


PLOTS_PER_THREAD = 200_000
"""Fewest plots per thread of :func:`segment_tracks`' compiled core (below it one thread does the work)."""


def _segment_groups(plots: Plots, settings: Settings, starts, ends, n_ch, threads: int | None):
    """:func:`_segment_core` on groups of whole aircraft in threads, its outputs joined as one call's: the
    plots' segment ids offset by the segments of the groups before, the segments' track indices by their
    aircraft. Groups are contiguous runs of aircraft of about equal plot counts."""
    n = plots.t.shape[0]
    threads = nb.get_num_threads() if threads is None else int(threads)
    k = max(1, min(threads, n // PLOTS_PER_THREAD, starts.shape[0]))
    seg = np.empty(n, dtype=np.int64)
    reason = np.empty(n, dtype=np.int8)
    if k == 1:
        return _segment_core(plots, settings, starts, ends, n_ch, seg, reason)
    cuts = np.unique(np.searchsorted(ends, np.linspace(0, n, k + 1)[1:-1], side="left") + 1)
    edges = np.concatenate(([0], cuts[cuts < starts.shape[0]], [starts.shape[0]]))

    def run(g: int):
        a, b = int(edges[g]), int(edges[g + 1])
        lo, hi = int(starts[a]), int(ends[b - 1])
        part = Plots(*(f[lo:hi] for f in plots))
        found, m = _segment_core(part, settings, starts[a:b] - lo, ends[a:b] - lo, n_ch[a:b], seg[lo:hi], reason[lo:hi])
        return lo, found[2:], m  # the per-plot outputs are already in place

    with ThreadPoolExecutor(max_workers=len(edges) - 1) as pool:
        results = list(pool.map(run, range(len(edges) - 1)))
    per_segment, n_seg = [], 0
    for g, (lo, per_seg, m) in enumerate(results):
        hi = int(ends[edges[g + 1] - 1])
        np.add(seg[lo:hi], n_seg, out=seg[lo:hi], where=seg[lo:hi] >= 0)
        per_segment.append([f[:m] for f in per_seg])
        per_segment[-1][0] = per_segment[-1][0] + edges[g]  # track index
        n_seg += m
    joined = [np.concatenate(cols) for cols in zip(*per_segment)]
    return _Found(seg, reason, *joined), n_seg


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
    return SegmentLabels(
        segment=np.zeros(0, dtype=np.int64),
        reason=np.zeros(0, dtype=np.int8),
        t_start=f,
        t_end=f.copy(),
        velocity=np.zeros((0, 2)),
        velocity_cov=np.zeros((0, 2, 2)),
        chi2=f.copy(),
        dof=np.zeros(0, dtype=np.int64),
        n_plots=np.zeros(0, dtype=np.int64),
        track=np.zeros(0, dtype=np.int64),
    )


# ----------------------------------------------------------------------------------------------------------
# Compiled driver
# ----------------------------------------------------------------------------------------------------------


class _Parts(NamedTuple):
    """The parts of one gap-free interval, a doubly linked list of atoms (cap,) in time order: index range
    ``lo, hi``, status ``st`` (``_ST_*``), (S2) over the channels with >= 3 plots ``c2, df``, merge cost with
    the successor ``cost`` and the union's status ``mst`` (:func:`_set_cost`), links ``nxt, prv`` (-1: none)
    and ``tested`` (ends tested by (S4)). :func:`_split_atoms` fills only ``lo, hi, st``."""

    lo: np.ndarray
    hi: np.ndarray
    st: np.ndarray
    c2: np.ndarray
    df: np.ndarray
    cost: np.ndarray
    mst: np.ndarray
    nxt: np.ndarray
    prv: np.ndarray
    tested: np.ndarray


class _Found(NamedTuple):
    """What :func:`_segment_core` finds. Per plot (n,): ``seg`` segment id (-1 outside segments, ids in order
    of discovery) and ``reason`` code (int8). Per segment (rows sized ``n // min_plots + 1``, the first
    ``n_seg`` used): ``track`` index, first/last used time ``t0, t1``, velocity ``vel`` (2,) and its
    covariance ``vcov`` (2, 2), statistic (S2) ``chi2`` and ``dof``, and ``n_plots``."""

    seg: np.ndarray
    reason: np.ndarray
    track: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    vel: np.ndarray
    vcov: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    n_plots: np.ndarray


@nb.njit(cache=True)
def _new_parts(cap):
    """Empty :class:`_Parts` of ``cap`` atoms."""
    return _Parts(
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap),
        np.empty(cap, dtype=np.int64),
        np.empty(cap),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.bool_),
    )


@nb.njit(cache=True)
def _split_atoms(plots, settings, fits, lo0, hi0, g0, g1, gk, gk_ok, out, n_atoms):
    """Binary segmentation (steps 2-3) of [lo0, hi0) within the gap-free interval [g0, g1); appends the pieces,
    in time order, to ``out.lo/hi/st`` (:class:`_Parts`) from index ``n_atoms`` and returns the new count.
    ``gk`` (n,) caches the kink profile of [g0, g1), computed on first use (``gk_ok[0]``)."""
    t = plots.t
    min_dur = settings.min_dur
    C = fits.ok.shape[0]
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
        chi2, dof, nc, chi2k, dofk, tref = fit_stats(plots, settings, fits, lo, hi)
        if t[hi - 1] - t[lo] < min_dur or nc == 0:
            # too short or too few plots for a segment: split on while it fails, so that its CV parts can
            # still be merged with neighbouring pieces (step 2 of the merge below)
            if dofk == 0 or passes_cv(chi2k, dofk, settings):
                st = _ST_SHORT_CV if t[hi - 1] - t[lo] < min_dur else _ST_FEW
            elif hi - lo < _MIN_SPLIT_PLOTS:
                st = _ST_SHORT_MAN
            else:
                st = _ST_SPLIT
        elif passes_cv(chi2, dof, settings):
            st = _ST_PASS
        else:
            st = _ST_SPLIT
        if st != _ST_SPLIT:
            out.lo[n_atoms] = lo
            out.hi[n_atoms] = hi
            out.st[n_atoms] = st
            n_atoms += 1
            continue
        if not gk_ok[0]:
            kink_profile(plots, g0, g1, C, 0.5 * min_dur, gk)
            gk_ok[0] = True
        ks = kink_split(plots, lo, hi, g0, g1, C, 0.5 * min_dur, gk)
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
def _fit_part(plots, settings, fits, parts, i):
    """(S2) over the channels with >= 3 plots of atom ``i`` into ``parts.c2[i]``, ``parts.df[i]``."""
    res = fit_stats(plots, settings, fits, parts.lo[i], parts.hi[i])
    parts.c2[i] = res[3]
    parts.df[i] = res[4]


@nb.njit(cache=True)
def _merge_cost(plots, settings, fits, parts, i, j):
    """Cost of merging the adjacent atoms ``i`` = [lo, mid) and ``j`` = [mid, hi): ``d / thr(ddof)`` for the
    increment ``d = T(union) - T(a) - T(b)`` of (S2) over channels with >= 3 plots (chi2(ddof) if both pieces
    lie on the same CV lines); 1e300 when the increment or the union fails its test. Also returns the union's
    status."""
    lo = parts.lo[i]
    hi = parts.hi[j]
    chi2, dof, nc, chi2k, dofk, tref = fit_stats(plots, settings, fits, lo, hi)
    ddof = dofk - parts.df[i] - parts.df[j]
    if ddof <= 0:
        return 1e300, _ST_SHORT_MAN
    d = chi2k - parts.c2[i] - parts.c2[j]
    thr = chi2_threshold(ddof, settings)
    if d > thr:
        return 1e300, _ST_SHORT_MAN
    if nc > 0:
        if not passes_cv(chi2, dof, settings):
            return 1e300, _ST_SHORT_MAN
    elif not passes_cv(chi2k, dofk, settings):
        return 1e300, _ST_SHORT_MAN
    t = plots.t
    if t[hi - 1] - t[lo] < settings.min_dur:
        st = _ST_SHORT_CV
    elif nc == 0:
        st = _ST_FEW
    else:
        st = _ST_PASS
    return max(d, 0.0) / thr, st


@nb.njit(cache=True)
def _set_cost(plots, settings, fits, parts, i):
    """Merge cost of atom ``i`` with its successor (1e300 if not mergeable) into ``parts.cost[i]``, and the
    union's status into ``parts.mst[i]``."""
    parts.cost[i] = 1e300
    j = parts.nxt[i]
    if j < 0 or parts.st[i] == _ST_SHORT_MAN or parts.st[j] == _ST_SHORT_MAN:
        return
    parts.cost[i], parts.mst[i] = _merge_cost(plots, settings, fits, parts, i, j)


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
def _merge_parts(plots, settings, fits, parts, head):
    """Step 4: merge adjacent consistent atoms of the list from ``head``, most consistent pair (lowest cost
    below 1) first, until no pair is mergeable. This repairs splits that fell inside a straight leg."""
    a_cost = parts.cost
    a_nxt = parts.nxt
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
        parts.hi[bi] = parts.hi[j]
        parts.st[bi] = parts.mst[bi]
        parts.tested[bi] = False
        a_nxt[bi] = a_nxt[j]
        if a_nxt[j] >= 0:
            parts.prv[a_nxt[j]] = bi
        _fit_part(plots, settings, fits, parts, bi)
        for i in (parts.prv[bi], bi):
            if i >= 0:
                _set_cost(plots, settings, fits, parts, i)


@nb.njit(cache=True)
def _trim_ends(plots, settings, fits, g0, g1, gk, gk_ok, parts, buf, head, n_alloc):
    """Step 5 over the atoms of the gap-free interval [g0, g1) from ``head``: the onset tests (S4) at the ends
    of every untested segment; trimmed ends become manoeuvre atoms, the shortened segment is tested (and
    split) again (in ``buf``, :class:`_Parts` of the track's size), and the costs around the replacement are
    renewed. Returns the new ``head``, the atoms allocated ``n_alloc`` and whether anything changed."""
    a_lo, a_hi, a_st, a_nxt, a_prv, a_tested = parts.lo, parts.hi, parts.st, parts.nxt, parts.prv, parts.tested
    b_lo, b_hi, b_st = buf.lo, buf.hi, buf.st
    cap = a_lo.shape[0]
    changed = False
    i = head
    while i >= 0:
        nxt = a_nxt[i]
        if a_st[i] != _ST_PASS or a_tested[i] or settings.window <= 0.0:
            a_tested[i] = True
            i = nxt
            continue
        a_tested[i] = True
        lo = a_lo[i]
        hi = a_hi[i]
        new_lo, new_hi = end_tests(plots, settings, fits, lo, hi, g0, g1)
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
            Q = _split_atoms(plots, settings, fits, new_lo, new_hi, g0, g1, gk, gk_ok, buf, Q)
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
            _fit_part(plots, settings, fits, parts, k)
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
            _set_cost(plots, settings, fits, parts, k)
            k = a_nxt[k]
        i = nxt
    return head, n_alloc, changed


@nb.njit(cache=True)
def _label_parts(plots, settings, fits, parts, head, tr, found, n_seg):
    """Step 6 for the atoms from ``head`` of aircraft ``tr``: reason codes of every plot, and the atoms that
    pass (and last ``min_duration_s`` over their contributing channels) as segments ``n_seg, n_seg + 1, ...``
    into ``found`` (:class:`_Found`). Returns the new segment count."""
    t, lch = plots.t, plots.lch
    min_dur = settings.min_dur
    seg, reason = found.seg, found.reason
    contrib = fits.contrib
    i = head
    while i >= 0:
        lo = parts.lo[i]
        hi = parts.hi[i]
        st = parts.st[i]
        i = parts.nxt[i]
        if st != _ST_PASS:
            code = _part_reason(t, lo, hi, st, min_dur)
            for kk in range(lo, hi):
                reason[kk] = code
            continue
        chi2, dof, nc, chi2k, dofk, tref = fit_stats(plots, settings, fits, lo, hi)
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
        mean_velocity(fits, contrib, found.vel[sid], found.vcov[sid])
        found.track[sid] = tr
        found.t0[sid] = t_first
        found.t1[sid] = t_last
        found.chi2[sid] = chi2
        found.dof[sid] = dof
        found.n_plots[sid] = npl
    return n_seg


@nb.njit(cache=True)
def _segment_interval(plots, settings, fits, g0, g1, gk, gk_ok, parts, buf):
    """Steps 2-5 for the gap-free interval [g0, g1): binary segmentation into the atoms of ``parts``
    (:class:`_Parts`, a doubly linked list in time order), then rounds of merge (step 4) and end tests
    (step 5) until nothing changes (at most ``_MAX_ROUNDS``). Returns the list's head."""
    gk_ok[0] = False
    P = _split_atoms(plots, settings, fits, g0, g1, g0, g1, gk, gk_ok, parts, 0)
    n_alloc = P
    head = 0
    for i in range(P):
        parts.nxt[i] = i + 1 if i + 1 < P else -1
        parts.prv[i] = i - 1
        parts.tested[i] = False
        _fit_part(plots, settings, fits, parts, i)
    for i in range(P):
        _set_cost(plots, settings, fits, parts, i)
    for _round in range(_MAX_ROUNDS):
        _merge_parts(plots, settings, fits, parts, head)
        head, n_alloc, changed = _trim_ends(plots, settings, fits, g0, g1, gk, gk_ok, parts, buf, head, n_alloc)
        if not changed:
            break
    return head


@nb.njit(cache=True, nogil=True)
def _segment_core(plots, settings, starts, ends, n_ch, seg, reason):
    """Steps 1-6 for every aircraft ``[starts[tr], ends[tr])`` of the sorted ``plots`` (n,) (:class:`Plots`,
    ``lch`` renumbered 0..C-1 per aircraft) with ``n_ch[tr]`` channels, tested with ``settings``
    (:class:`Settings`). The plots' segment ids and reasons are written into ``seg`` (n,) int64 and ``reason``
    (n,) int8 (views of the caller's arrays, so that groups in threads fill one array). Returns
    :class:`_Found` (holding those two) and the number of segments ``n_seg``.
    """
    t = plots.t
    n = t.shape[0]
    max_seg = n // settings.min_plots + 1
    seg[:] = -1
    reason[:] = 0
    found = _Found(
        seg,
        reason,
        np.zeros(max_seg, dtype=np.int64),
        np.zeros(max_seg),
        np.zeros(max_seg),
        np.zeros((max_seg, 2)),
        np.zeros((max_seg, 2, 2)),
        np.zeros(max_seg),
        np.zeros(max_seg, dtype=np.int64),
        np.zeros(max_seg, dtype=np.int64),
    )
    reason = found.reason
    max_gap = settings.max_gap
    min_dur = settings.min_dur
    n_seg = 0
    rx = np.zeros(n)
    ry = np.zeros(n)
    gk = np.zeros(n)  # kink profile of the current gap-free interval
    gk_ok = np.zeros(1, dtype=np.bool_)
    for tr in range(starts.shape[0]):
        lo_t = starts[tr]
        hi_t = ends[tr]
        fits = new_line_fits(n_ch[tr], rx, ry)
        m_tr = hi_t - lo_t
        parts = _new_parts(3 * m_tr + 4)  # atoms ever created: a partition refined by trims and re-splits
        buf = _new_parts(m_tr)  # replacement atoms of one trimmed segment
        g0 = lo_t
        while g0 < hi_t:
            # 1. gap-free interval [g0, g1)
            g1 = g0 + 1
            while g1 < hi_t and t[g1] - t[g1 - 1] <= max_gap:
                g1 += 1
            if t[g1 - 1] - t[g0] < min_dur:
                code = GAP if (g0 > lo_t or g1 < hi_t) else TOO_SHORT
                for kk in range(g0, g1):
                    reason[kk] = code
            else:
                head = _segment_interval(plots, settings, fits, g0, g1, gk, gk_ok, parts, buf)
                n_seg = _label_parts(plots, settings, fits, parts, head, tr, found, n_seg)
            g0 = g1
    return found, n_seg
