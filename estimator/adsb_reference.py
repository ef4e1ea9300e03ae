"""Radar plots against ADS-B: each radar plot less its own aircraft's ADS-B position at the plot's time.

One implementation for the report (``accuracy.adsb_reference`` of every radar channel,
:mod:`estimator.reporting`) and the HTML report's along/across-track figures (:mod:`estimator.figures`).
Pure: the problem's arrays and the final state in, arrays and plain dicts out.

Reference position: interpolation, never extrapolation. Let aircraft j have the ADS-B reports
s_1 ≤ s_2 ≤ … (time stamps, s) at plane positions a_1, a_2, … (m, (2,) each): the rows of kind ADS-B of
:class:`~estimator.problem.AdsbWamReports`, i.e. those inside the aircraft's constant-velocity segments, from
every ADS-B sensor. A radar plot of j at time t has the reference

    i = max{ i : s_i ≤ t },   s_i ≤ t < s_{i+1},   0 < s_{i+1} − s_i ≤ G   (G = :data:`ADSB_MAX_GAP_S`)
    f = (t − s_i) / (s_{i+1} − s_i) ∈ [0, 1)
    a(t) = a_i + f (a_{i+1} − a_i)                                           (linear on the system plane)

and none when there is no such pair: before the aircraft's first report, at or after its last one, across
a gap longer than G, or an aircraft without ADS-B (reports of other aircraft are never used).

Differences of plot k (radar − ADS-B), with (R_k, θ_k, t_k) its range (m), azimuth (deg) and time and h_k its
height above the ellipsoid (the height model's, :attr:`Problem.height_m`), the reference seen from the
plot's radar at the plot's height:

    (R°_k, θ°_k) = plane_to_polar(a(t_k), h_k)                     (:meth:`RadarGeometry.plane_to_polar`)
    dR_k = R_k − R°_k                                              (m)
    dθ_k = ((θ_k − θ°_k + 180) mod 360) − 180                      (deg)
    d_k = z_k − a(t_k),   z_k = f_Radar(R_k, θ_k, h_k)             (plane, m; unbiased for the azimuth noise,
                                                                    :func:`estimator.geodesy.unbiased_conversion`)
    u_k = v_k / |v_k|                                              (v_k the fused velocity of the plot's segment)
    along_k = d_k · u_k,   across_k = u_x d_y − u_y d_x             (m; across positive to the left of the track)

The direction u is the segment's fused constant-velocity estimate (:attr:`State.segment_velocity`), the heading
of the fused-reference along/across residuals too, so both references split the error on the same axes.

Before and after correction (:func:`adsb_comparison`). Before: the plots as recorded (x = 0) against the ADS-B
reports at their recorded stamps. After: the plots corrected with the final estimate x̂
(:func:`estimator.measurement_models.corrected_measurements`: range, azimuth, and time t − Δt̂ of the channel)
against the ADS-B reports at s_i − Δt̂_j^adsb (the aircraft's estimated ADS-B time bias).

Plots used: those in segments that passed the goodness-of-fit test (the fused reference's plots), whose
segment moves faster than :data:`ADSB_MIN_SPEED_MPS` (a direction for along/across), and that have a reference
both before and after correction, so that both statistics are over the same N plots. Per radar channel
(:func:`channel_accuracy`): N, and for each difference e the mean Σe/N and the RMS sqrt(Σe²/N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from estimator.geodesy import RadarGeometry, unbiased_conversion
from estimator.measurement_models import corrected_measurements
from estimator.problem import REPORT_ADSB, Problem
from estimator.state import State

ADSB_MAX_GAP_S = 5.0
"""Longest gap G between two consecutive ADS-B reports of an aircraft that a plot's reference is interpolated
across (s)."""
ADSB_MIN_SPEED_MPS = 20.0
"""Plots of segments slower than this (m/s) have no track direction and are left out."""
CHUNK_PLOTS = 300_000
"""Plots per projection call (bounds memory on a day of traffic)."""
DIFFERENCES = ("range_m", "azimuth_deg", "along_track_m", "across_track_m")
"""The differences of a plot with its reference, in the order of the report's accuracy blocks."""


@njit(cache=True)
def _interpolate_sorted(s_time, s_x, s_y, begin, end, time, max_gap_s, ok, ref):  # pragma: no cover - compiled
    """Per point k: bisection in [begin_k, end_k) of the reports sorted by (aircraft, time) (``s_time``, nan last,
    never <= t, so "s <= t" holds on a prefix) for the first report after t, p; the pair (p − 1, p) brackets t
    when both are in the range, 0 < gap <= ``max_gap_s`` and t is finite; then ``ok[k]`` and ``ref[k]`` = the
    linear interpolation (the arithmetic of :func:`interpolate_reports`' docstring)."""
    for k in range(time.shape[0]):
        lo, hi, t = begin[k], end[k], time[k]
        first = lo
        while lo < hi:
            mid = (lo + hi) >> 1
            if s_time[mid] <= t:
                lo = mid + 1
            else:
                hi = mid
        if lo <= first or lo >= end[k] or not np.isfinite(t):
            continue
        gap = s_time[lo] - s_time[lo - 1]
        if not (gap > 0.0 and gap <= max_gap_s):
            continue
        f = (t - s_time[lo - 1]) / gap
        ok[k] = True
        ref[k, 0] = s_x[lo - 1] + f * (s_x[lo] - s_x[lo - 1])
        ref[k, 1] = s_y[lo - 1] + f * (s_y[lo] - s_y[lo - 1])


def _load_kernel() -> None:
    """Compile (or load from numba's cache) the kernel of :func:`interpolate_reports` with one tiny call, before
    a day's temporaries are allocated (measured on a day of traffic: loading it mid-way left 340 MB more
    resident after the comparison)."""
    interpolate_reports(np.array([0, 0]), np.array([0.0, 1.0]), np.zeros((2, 2)), np.array([0]), np.array([0.5]))


def report_order(report_track: np.ndarray, report_time: np.ndarray) -> np.ndarray:
    """(m,) the reports' indices in (aircraft, time) order, equal stamps of an aircraft in their given order (a
    stable sort; nan stamps last): what :func:`interpolate_reports` searches, made once when several calls share
    the same reports."""
    return np.lexsort((report_time, report_track))


def interpolate_reports(
    report_track: np.ndarray,
    report_time: np.ndarray,
    report_xy: np.ndarray,
    track: np.ndarray,
    time: np.ndarray,
    max_gap_s: float = ADSB_MAX_GAP_S,
    order: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The reference a(t) of the module docstring for points (``track``, ``time``) (n,) from reports
    (``report_track``, ``report_time``) (m,), ``report_xy`` (m,2), in any order.

    Returns ``ok`` (n,) bool (a bracketing pair exists: s_i ≤ t < s_{i+1} of the same aircraft,
    0 < s_{i+1} − s_i ≤ ``max_gap_s``, all finite) and ``ref`` (n,2) (nan where not ``ok``).

    The reports are taken in (aircraft, time) order (``order``: :func:`report_order` of these reports, made
    here when None); a point's s_i is the last report of its aircraft with s_i ≤ t, s_{i+1} the first after it
    (a report at the point's instant counts as before it), found by a binary search of all points at once
    within their aircraft's reports (no sort of the points).
    """
    m, n = int(report_track.shape[0]), int(track.shape[0])
    ok = np.zeros(n, dtype=bool)
    ref = np.full((n, 2), np.nan)
    if m == 0 or n == 0:
        return ok, ref
    if order is None:
        order = report_order(report_track, report_time)
    s_track, s_time = report_track[order], np.asarray(report_time, dtype=np.float64)[order]
    s_xy = np.asarray(report_xy, dtype=np.float64)[order]
    begin = np.searchsorted(s_track, track, side="left")
    end = np.searchsorted(s_track, track, side="right")
    time = np.asarray(time, dtype=np.float64)
    _interpolate_sorted(s_time, s_xy[:, 0].copy(), s_xy[:, 1].copy(), begin, end, time, float(max_gap_s), ok, ref)
    return ok, ref


def along_across(d: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane differences ``d`` (n,2) split on the direction u = v/|v| of ``velocity`` (n,2):
    along = d·u, across = u_x d_y − u_y d_x (positive to the left). Each (n,)."""
    u = velocity / np.maximum(np.hypot(velocity[:, 0], velocity[:, 1]), 1e-9)[:, None]
    return d[:, 0] * u[:, 0] + d[:, 1] * u[:, 1], u[:, 0] * d[:, 1] - u[:, 1] * d[:, 0]


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles (deg) wrapped to [−180, 180)."""
    return np.mod(a + 180.0, 360.0) - 180.0


@dataclass(frozen=True)
class PlotDifferences:
    """Radar − ADS-B per plot (module docstring); every array (n,), nan where ``ok`` is false."""

    ok: np.ndarray  # bool: the plot has a reference (and a track direction)
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    along_track_m: np.ndarray
    across_track_m: np.ndarray

    @classmethod
    def empty(cls, n: int) -> PlotDifferences:
        nan = np.full(n, np.nan)
        return cls(np.zeros(n, dtype=bool), nan, nan.copy(), nan.copy(), nan.copy())


def radar_minus_adsb(
    geometry: RadarGeometry,
    range_m: np.ndarray,
    azimuth_deg: np.ndarray,
    height_m: np.ndarray,
    time: np.ndarray,
    track: np.ndarray,
    velocity: np.ndarray,
    report_track: np.ndarray,
    report_time: np.ndarray,
    report_xy: np.ndarray,
    sigma_azimuth_deg: np.ndarray | float = 0.0,
    max_gap_s: float = ADSB_MAX_GAP_S,
    min_speed_mps: float = ADSB_MIN_SPEED_MPS,
    order: np.ndarray | None = None,
) -> PlotDifferences:
    """dR, dθ, along and across (module docstring) of the plots of one radar, ``geometry``.

    Plots (n,): ``range_m``, ``azimuth_deg``, ``height_m``, ``time``, aircraft ``track``, track direction
    ``velocity`` (n,2), the azimuth noise ``sigma_azimuth_deg`` (scalar or (n,)) of the unbiased conversion.
    Reports (m,): ``report_track``, ``report_time``, ``report_xy`` (m,2) on the plane of ``geometry``.
    Plots slower than ``min_speed_mps`` or without a reference (:func:`interpolate_reports`) get ``ok`` false.
    ``order``: :func:`report_order` of the reports when already made (one radar after the other).
    """
    n = int(range_m.shape[0])
    out = PlotDifferences.empty(n)
    ok, ref = interpolate_reports(report_track, report_time, report_xy, track, time, max_gap_s, order)
    ok &= np.hypot(velocity[:, 0], velocity[:, 1]) > min_speed_mps
    sigma = np.broadcast_to(np.asarray(sigma_azimuth_deg, dtype=np.float64), (n,))
    rows = np.flatnonzero(ok)
    for a in range(0, rows.size, CHUNK_PLOTS):
        r = rows[a : a + CHUNK_PLOTS]
        xy = unbiased_conversion(geometry.to_plane(range_m[r], azimuth_deg[r], height_m[r]), geometry.site_xy, sigma[r])
        ref_range, ref_azimuth = geometry.plane_to_polar(ref[r], height_m[r])
        out.range_m[r] = range_m[r] - ref_range
        out.azimuth_deg[r] = wrap_deg(azimuth_deg[r] - ref_azimuth)
        out.along_track_m[r], out.across_track_m[r] = along_across(xy - ref[r], velocity[r])
    out.ok[:] = ok
    return out


@dataclass(frozen=True)
class AdsbComparison:
    """Radar − ADS-B of every plot of the problem, before and after correction (module docstring).

    ``used`` (n,) bool: the plots that enter the statistics (a reference before *and* after, segment not
    rejected, segment speed above :data:`ADSB_MIN_SPEED_MPS`)."""

    used: np.ndarray
    before: PlotDifferences
    after: PlotDifferences

    @classmethod
    def none(cls, n: int) -> AdsbComparison:
        """The comparison of ``n`` plots none of which has a reference (a report made for its estimates alone:
        every channel's ADS-B accuracy block is then ``{plots: 0, None, None}``)."""
        return cls(np.zeros(n, dtype=bool), PlotDifferences.empty(n), PlotDifferences.empty(n))


def adsb_reports(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The problem's ADS-B reports as (aircraft (m,), time (m,), plane position (m,2)), the stamps corrected
    with the ADS-B time biases of ``x`` (s − Δt_j; x = 0: as recorded)."""
    rep, idx = problem.adsb_wam, problem.index
    if rep is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 2))
    a = np.flatnonzero((rep.kind == REPORT_ADSB) & (rep.track >= 0))
    t = rep.time[a].astype(np.float64)
    if idx.n_adsb and a.size:
        t = t - x[np.asarray(idx.adsb_time(rep.track[a]))]
    return rep.track[a], t, rep.xy[a]


def plot_differences(problem: Problem, state: State, x: np.ndarray, plots: np.ndarray) -> PlotDifferences:
    """Radar − ADS-B of the problem's plots ``plots`` (bool (n,)) at the estimate ``x`` (zeros: before
    correction): radar plots and ADS-B stamps corrected with ``x``, the heading of ``state``'s segments."""
    n = problem.n_plots
    out = PlotDifferences.empty(n)
    track_a, time_a, xy_a = adsb_reports(problem, x)
    sel = np.flatnonzero(plots)
    if not track_a.size or not sel.size:
        return out
    rng, az, t = corrected_measurements(problem, x, sel)
    radar = problem.channel_radar[problem.channel[sel]]
    velocity = state.segment_velocity[problem.segment[sel]]
    sigma = state.noise[problem.channel[sel], 1]
    height, track = problem.height_m[sel], problem.track[sel]
    order = report_order(track_a, time_a)  # the same reports for every radar
    by_radar = np.argsort(radar, kind="stable")  # each radar's plots in one slice, in their order
    bounds = np.searchsorted(radar[by_radar], np.arange(len(problem.geometries) + 1))
    for r, geom in enumerate(problem.geometries):
        m = by_radar[bounds[r] : bounds[r + 1]]
        if not m.size:
            continue
        d = radar_minus_adsb(
            geom,
            rng[m],
            az[m],
            height[m],
            t[m],
            track[m],
            velocity[m],
            track_a,
            time_a,
            xy_a,
            sigma[m],
            order=order,
        )
        rows = sel[m]
        out.ok[rows] = d.ok
        for name in DIFFERENCES:
            getattr(out, name)[rows] = getattr(d, name)
    return out


def adsb_comparison(problem: Problem, state: State) -> AdsbComparison:
    """Radar − ADS-B of the plots in segments not rejected by the goodness-of-fit test, before (x = 0) and
    after (x = the final estimate) correction; ``used`` = a reference in both (none without ADS-B)."""
    _load_kernel()
    plots = np.ones(problem.n_plots, dtype=bool)
    if state.segment_rejected is not None:
        plots &= ~state.segment_rejected[problem.segment]
    before = plot_differences(problem, state, np.zeros_like(state.x), plots)
    after = plot_differences(problem, state, state.x, plots)
    return AdsbComparison(used=before.ok & after.ok, before=before, after=after)


def statistics_block(diff: PlotDifferences, rows: np.ndarray) -> dict | None:
    """The accuracy block of the plots ``rows`` (bool (n,)): ``plots`` N and, per difference, ``mean`` Σe/N and
    ``rms`` sqrt(Σe²/N) (the layout of the fused-reference block); None when N = 0."""
    n = int(np.count_nonzero(rows))
    if n == 0:
        return None
    out: dict = {"plots": n}
    for name in DIFFERENCES:
        e = getattr(diff, name)[rows]
        out[name] = {"mean": float(e.mean()), "rms": float(np.sqrt(np.mean(e * e)))}
    return out


def channel_accuracy(problem: Problem, state: State, comparison: AdsbComparison | None = None) -> list[dict]:
    """Per radar channel c (in ``problem.channels`` order): ``{"plots": N_c, "before_correction": block,
    "after_correction": block}`` over the same N_c plots (:func:`statistics_block`), both blocks None when
    N_c = 0 (no ADS-B in the recording, or no plot of the channel with a reference). ``comparison``:
    :func:`adsb_comparison` when already made."""
    if comparison is None:
        comparison = adsb_comparison(problem, state)
    out = []
    for c in range(len(problem.channels)):
        rows = comparison.used & (problem.channel == c)
        out.append(
            {
                "plots": int(np.count_nonzero(rows)),
                "before_correction": statistics_block(comparison.before, rows),
                "after_correction": statistics_block(comparison.after, rows),
            }
        )
    return out
