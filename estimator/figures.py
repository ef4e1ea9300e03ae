"""Figure data of a finished estimation: what the HTML report draws beyond the JSON report.

The report (:mod:`estimator.reporting`) carries the numbers; the plots of residuals, tracks, coverage and
sites need per-plot arrays that the report does not hold. :func:`figure_data` reduces them to a plain,
JSON-serialisable dict whose size is bounded whatever the recording's size (a day of traffic or ten
minutes): fixed-bin histograms, at most :data:`SCATTER_LIMIT` individual residuals per channel, at most
:data:`TRACK_POINTS` track vertices, :data:`COVERAGE_SECTORS` coverage vertices per channel. Only the
drawing is reduced: the statistics beside each plot (counts, means, RMS) are computed on every plot.

Residual of a radar plot (before: x = 0, after: x = the final estimate x̂). With z_k(x) the plot corrected
with x and projected on the system plane less its segment's geodesic offset
(:func:`estimator.measurement_models.plot_model`), τ_k = t_k(x) − t_ref, and W_k = R_k⁻¹ its weight, each
segment's constant-velocity state s = (p, v) is the weighted least-squares fit

    ŝ = argmin Σ_k (z_k − p − τ_k v)ᵀ W_k (z_k − p − τ_k v)        (4×4 normal equations per segment)

and the residual r_k = z_k − p̂ − τ_k v̂ (plane, m) is mapped to range/azimuth with the inverse Jacobian of
the plot, (dR, dθ) = J_k⁻¹ r_k (as the track stage maps its residuals). Segments rejected by the
goodness-of-fit test are counted, not drawn.

Along/across-track against ADS-B (where the recording has ADS-B): the radar plot's plane position less
the aircraft's ADS-B position interpolated at the plot's time, on the segment's fused heading, before and
after correction, over the same plots: :mod:`estimator.adsb_reference` (the report's
``accuracy.adsb_reference`` comes from the same computation).
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from collections.abc import Mapping, Sequence
from typing import Any, Callable

import numpy as np

from estimator.adsb_reference import AdsbComparison, adsb_comparison
from estimator.information import inverse_2x2
from estimator.measurement_models import geodesic_offset, plot_model
from estimator.problem import MODE_NONE, Problem
from estimator.state import State

FIGURES_VERSION = 1
RESIDUAL_BINS = (48, 32)
"""(x bins, y bins) of every residual density (2-D histogram)."""
HIST_BINS = 40
"""Bins of every 1-D histogram."""
SCATTER_LIMIT = 3000
"""Channels with at most this many plots get their residuals one by one (scatter), others a density."""
TRACK_POINTS = 20_000
"""Most track vertices in all (positions averaged in time bins of a common width)."""
COVERAGE_SECTORS = 72
"""Azimuth sectors of a channel's coverage outline (5° each)."""
CHUNK_PLOTS = 300_000
"""Plots per chunk of the residual computation (bounds memory on a day of traffic; workers make the chunks in
parallel)."""
RESIDUAL_ARRAYS = ("dr0", "da0", "dr1", "da1", "xy")
"""The arrays of one chunk of the residual pass (:func:`chunk_residuals`)."""
RESIDUALS_SHARE = 0.9
"""Share of the residuals in the figures' time (:func:`figure_data`'s progress)."""
STATUS = ("used", "rejected", "outside_segment")
"""Track vertex status: in a segment used by the estimate, in a segment rejected by the goodness-of-fit
test, outside every constant-velocity segment."""


def _utc(t: float) -> str:
    return datetime.fromtimestamp(float(t), tz=timezone.utc).isoformat().replace("+00:00", "Z")


def _round(a: np.ndarray, digits: int) -> list:
    return [None if not math.isfinite(v) else v for v in np.round(np.asarray(a, dtype=np.float64), digits).tolist()]


def segment_fit_residuals(z: np.ndarray, W: np.ndarray, tau: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(n,2) residuals of plane measurements ``z`` (n,2) with weights ``W`` (n,2,2) at times ``tau`` (n,)
    from their segment's (``seg`` (n,) compact ids 0..S−1) weighted least-squares constant-velocity fit.

    Normal equations per segment: [[ΣW, ΣτW], [ΣτW, Στ²W]] (p, v) = [ΣWz, ΣτWz] (least-norm solution when
    a segment's are singular).
    """
    S = int(seg.max()) + 1 if seg.size else 0
    N = np.zeros((S, 4, 4))
    b = np.zeros((S, 4))
    Wz = np.einsum("nij,nj->ni", W, z)
    for i in range(2):
        for j in range(2):
            w = W[:, i, j]
            N[:, i, j] = np.bincount(seg, weights=w, minlength=S)
            N[:, i, 2 + j] = N[:, 2 + j, i] = np.bincount(seg, weights=tau * w, minlength=S)
            N[:, 2 + i, 2 + j] = np.bincount(seg, weights=tau * tau * w, minlength=S)
        b[:, i] = np.bincount(seg, weights=Wz[:, i], minlength=S)
        b[:, 2 + i] = np.bincount(seg, weights=tau * Wz[:, i], minlength=S)
    try:
        s = np.linalg.solve(N, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a degenerate segment (all plots at one time): least-norm solution
        s = np.einsum("sij,sj->si", np.linalg.pinv(N, hermitian=True), b)
    return z - s[seg, :2] - tau[:, None] * s[seg, 2:]


def plot_residuals(problem: Problem, x: np.ndarray, state: State, sel: np.ndarray, positions: bool = True):
    """Range/azimuth residuals (dR m, dθ deg, each (n,)) of plots ``sel`` (whole segments) at the estimate
    ``x`` against their segments' constant-velocity fit (module docstring), the plots' plane positions
    corrected with ``x`` (n,2; None when not ``positions``) and their corrected times (n,)."""
    z, R, _, t, J = plot_model(
        problem, x, state.noise, state.segment_velocity, sel, state.segment_position, bias_jacobian=False
    )
    seg = problem.segment[sel]
    _, local = np.unique(seg, return_inverse=True)
    tau = t - problem.segment_tref[seg]
    r = segment_fit_residuals(z, inverse_2x2(R), tau, local.reshape(-1))
    d = np.linalg.solve(J, r[:, :, None])[:, :, 0]
    xy = z + geodesic_offset(problem, state.segment_position, state.segment_velocity, seg, t) if positions else None
    return d[:, 0], d[:, 1], xy, t


def residual_chunks(problem: Problem) -> list[tuple[int, int]]:
    """Plot ranges ``(start, stop)`` of whole aircraft, about :data:`CHUNK_PLOTS` plots each, in order: the
    chunks of the residual pass (:func:`chunk_residuals`), which workers may make in parallel."""
    ts = problem.track_start
    out, a = [], 0
    T = ts.shape[0] - 1
    while a < T:
        b = int(np.searchsorted(ts, ts[a] + CHUNK_PLOTS, side="right")) - 1
        b = max(b, a + 1)
        b = min(b, T)
        out.append((int(ts[a]), int(ts[b])))
        a = b
    return out


def chunk_residuals(problem: Problem, state: State, span: tuple[int, int]) -> dict[str, np.ndarray]:
    """The residual pass over plots ``span = (start, stop)`` (one of :func:`residual_chunks`): ``dr0``, ``da0``
    (before: x = 0) and ``dr1``, ``da1`` (after: x = x̂), range m and azimuth deg, each (n,) float32, and ``xy``
    (n,2) float64 the plots' plane positions corrected with x̂ (:func:`plot_residuals`)."""
    sel = np.arange(span[0], span[1])
    out: dict[str, np.ndarray] = {}
    for key, x in (("0", np.zeros_like(state.x)), ("1", state.x)):
        dr, da, xy, _ = plot_residuals(problem, x, state, sel, positions=key == "1")
        out["dr" + key], out["da" + key] = dr.astype(np.float32), da.astype(np.float32)
        if xy is not None:
            out["xy"] = np.asarray(xy, dtype=np.float64)
    return out


def _stats(v: np.ndarray) -> dict:
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0, "mean": None, "std": None, "rms": None}
    return {"n": int(v.size), "mean": float(v.mean()), "std": float(v.std()), "rms": float(np.sqrt(np.mean(v * v)))}


def _hist2d(x: np.ndarray, y: np.ndarray, xr: tuple[float, float], yr: tuple[float, float]) -> dict:
    nx, ny = RESIDUAL_BINS
    inside = (x >= xr[0]) & (x <= xr[1]) & (y >= yr[0]) & (y <= yr[1])
    h, _, _ = np.histogram2d(x[inside], y[inside], bins=(nx, ny), range=(xr, yr))
    return {"counts": h.T.astype(np.int64).tolist(), "outside": int((~inside).sum())}  # counts[row y][col x]


def _hist1d(v: np.ndarray, lim: float) -> dict:
    inside = np.abs(v) <= lim
    h, _ = np.histogram(v[inside], bins=HIST_BINS, range=(-lim, lim))
    return {"counts": h.astype(np.int64).tolist(), "outside": int((~inside).sum())}


def _limit(*arrays: np.ndarray, floor: float) -> float:
    """Symmetric axis limit: the 99th percentile of |values| of every array, at least ``floor``."""
    q = [float(np.quantile(np.abs(a), 0.99)) for a in arrays if a.size]
    lim = max([floor] + q)
    return float(np.ceil(lim / 10 ** np.floor(np.log10(lim)) * 2) / 2 * 10 ** np.floor(np.log10(lim)))


def residual_figures(
    problem: Problem,
    state: State,
    progress: Callable[[int, int], None] | None = None,
    chunks: Sequence[Mapping[str, np.ndarray]] | None = None,
) -> tuple[list[dict], dict]:
    """Per radar channel: statistics, densities (or individual points) of range and azimuth residuals before
    and after correction against range, azimuth and time; also what the track vertices need from the same
    per-plot pass (``xy`` (n,2) the plots' corrected plane positions, ``used`` (n,) bool: not rejected).
    ``chunks``: :func:`chunk_residuals` of every span of :func:`residual_chunks`, in order, when made already
    (by workers); otherwise they are made here, ``progress(i, n)`` before chunk i (0-based) of the n."""
    rejected = (
        np.zeros(problem.segment_track.shape[0], dtype=bool)
        if state.segment_rejected is None
        else state.segment_rejected
    )
    n = problem.n_plots
    res = {k: np.full(n, np.nan, dtype=np.float32) for k in ("dr0", "da0", "dr1", "da1")}
    xy = np.zeros((n, 2))
    spans = residual_chunks(problem)
    if chunks is not None and len(chunks) != len(spans):
        raise ValueError(f"{len(chunks)} chunks of residuals given for the problem's {len(spans)}")
    for i, (a, b) in enumerate(spans):
        if chunks is None and progress is not None:
            progress(i, len(spans))
        part = chunk_residuals(problem, state, (a, b)) if chunks is None else chunks[i]
        if any(np.shape(part[k])[0] != b - a for k in RESIDUAL_ARRAYS):
            raise ValueError(f"chunk {i} of residuals is not of plots {a}..{b}")
        for k in ("dr0", "da0", "dr1", "da1"):
            res[k][a:b] = part[k]
        xy[a:b] = part["xy"]
    used = ~rejected[problem.segment]
    t_lo, t_hi = float(problem.time.min()), float(problem.time.max())
    out = []
    for c, (sensor, channel) in enumerate(problem.channels):
        m = (problem.channel == c) & used
        rng, az, tt = problem.range_m[m], problem.azimuth_deg[m], problem.time[m]
        dr0, da0, dr1, da1 = (res[k][m].astype(np.float64) for k in ("dr0", "da0", "dr1", "da1"))
        sig_r, sig_a = float(state.noise[c, 0]), float(state.noise[c, 1])
        lim_r = _limit(dr0, dr1, floor=4 * sig_r)
        lim_a = _limit(da0, da1, floor=4 * sig_a)
        r_max = float(np.ceil(max(rng.max(), 1.0) / 10_000.0) * 10_000.0) if rng.size else 10_000.0
        axes = {"range_m": [0.0, r_max], "azimuth_deg": [0.0, 360.0], "time_s": [t_lo, max(t_hi, t_lo + 1.0)]}
        xs = {"range_m": rng, "azimuth_deg": az, "time_s": tt}
        entry: dict[str, Any] = {
            "sensor": sensor,
            "channel": channel,
            "plots": int(m.sum()),
            "plots_rejected": int(((problem.channel == c) & ~used).sum()),
            "noise": {"range_m": sig_r, "azimuth_deg": sig_a},
            "limits": {"range_m": lim_r, "azimuth_deg": lim_a},
            "axes": axes,
            "stats": {
                "before": {"range_m": _stats(dr0), "azimuth_deg": _stats(da0)},
                "after": {"range_m": _stats(dr1), "azimuth_deg": _stats(da1)},
            },
            "density": {},
        }
        for phase, (dr, da) in (("before", (dr0, da0)), ("after", (dr1, da1))):
            for res_name, v, lim in (("range_m", dr, lim_r), ("azimuth_deg", da, lim_a)):
                for ax, xv in xs.items():
                    entry["density"][f"{phase}:{res_name}:{ax}"] = _hist2d(xv, v, tuple(axes[ax]), (-lim, lim))
        if m.sum() <= SCATTER_LIMIT:
            entry["points"] = {
                "range_m": _round(rng, 0),
                "azimuth_deg": _round(az, 4),
                "time_s": _round(tt, 1),
                "before:range_m": _round(dr0, 2),
                "before:azimuth_deg": _round(da0, 5),
                "after:range_m": _round(dr1, 2),
                "after:azimuth_deg": _round(da1, 5),
            }
        out.append(entry)
    extras = {"xy": xy, "used": used}
    return out, extras


def adsb_reference(problem: Problem, state: State, comparison: AdsbComparison | None = None) -> list[dict]:
    """Per radar channel with ADS-B-matched plots: along/across-track radar − ADS-B statistics and histograms
    before and after correction (:mod:`estimator.adsb_reference`, over the same plots in both phases);
    empty without ADS-B. ``comparison``: :func:`~estimator.adsb_reference.adsb_comparison` when already made."""
    if comparison is None:
        comparison = adsb_comparison(problem, state)
    out = []
    for c, (sensor, channel) in enumerate(problem.channels):
        m = comparison.used & (problem.channel == c)
        if not m.any():
            continue
        entry: dict[str, Any] = {"sensor": sensor, "channel": channel, "stats": {}, "hist": {}}
        vals = {}
        for phase, diff in (("before", comparison.before), ("after", comparison.after)):
            along, across = diff.along_track_m[m], diff.across_track_m[m]
            vals[phase] = (along, across)
            entry["stats"][phase] = {"along_m": _stats(along), "across_m": _stats(across)}
        lim = _limit(*(v for pair in vals.values() for v in pair), floor=50.0)
        entry["limit_m"] = lim
        for phase, (al, ac) in vals.items():
            entry["hist"][f"{phase}:along_m"] = _hist1d(al, lim)
            entry["hist"][f"{phase}:across_m"] = _hist1d(ac, lim)
        out.append(entry)
    return out


def _outside_plots(problem: Problem):
    """Labelled secondary plots of the recording outside every segment: (track index, time, plane xy)."""
    rec = problem.recording.radar
    in_problem = np.zeros(len(rec), dtype=bool)
    in_problem[problem.row] = True
    lab = np.flatnonzero(~in_problem & (rec.track != "") & np.isfinite(rec.flight_level))
    track = np.searchsorted(problem.tracks, rec.track[lab])
    ok = track < problem.tracks.size
    ok[ok] &= problem.tracks[track[ok]] == rec.track[lab][ok]
    lab, track = lab[ok], track[ok]
    from estimator.atmosphere import flight_level_heights
    from estimator.heights import CONVENTION

    xy = np.full((lab.size, 2), np.nan)
    radars = {r: i for i, r in enumerate(problem.radars)}
    sensor = rec.sensor[lab]
    h = flight_level_heights(
        problem.atmosphere.model if problem.atmosphere is not None else CONVENTION, rec.flight_level[lab]
    )
    for rid, r in radars.items():
        m = sensor == rid
        if m.any():
            try:
                xy[m] = problem.geometries[r].to_plane(rec.range_m[lab][m], rec.azimuth_deg[lab][m], h[m])
            except (ValueError, RuntimeError):
                pass
    fin = np.isfinite(xy).all(axis=1)
    return track[fin], rec.time[lab][fin], xy[fin]


def track_polylines(problem: Problem, xy: np.ndarray, used: np.ndarray) -> dict:
    """Aircraft tracks as time-binned mean positions (lat/lon) with their status (:data:`STATUS`), at most
    :data:`TRACK_POINTS` vertices in all: the bin width w = max(10 s, Σ_j duration_j / TRACK_POINTS)."""
    o_track, o_time, o_xy = _outside_plots(problem)
    track = np.concatenate([problem.track, o_track])
    time = np.concatenate([problem.time, o_time])
    pos = np.concatenate([xy, o_xy])
    status = np.concatenate([np.where(used, 0, 1), np.full(o_track.size, 2)])
    if not track.size:
        return {"bin_s": None, "status": list(STATUS), "tracks": []}
    T = problem.tracks.size
    t_min = np.full(T, np.inf)
    t_max = np.full(T, -np.inf)
    np.minimum.at(t_min, track, time)
    np.maximum.at(t_max, track, time)
    has = np.isfinite(t_min)
    total = float(np.sum(t_max[has] - t_min[has]))
    width = max(10.0, total / TRACK_POINTS)
    b = np.floor((time - t_min[track]) / width).astype(np.int64)
    nb = int(b.max()) + 1
    key = track * nb + b
    ukey, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv)
    mx = np.bincount(inv, weights=pos[:, 0]) / cnt
    my = np.bincount(inv, weights=pos[:, 1]) / cnt
    st = np.argmax(
        np.stack(
            [np.bincount(inv, weights=(status == s).astype(float), minlength=ukey.size) for s in range(len(STATUS))]
        ),
        axis=0,
    )
    lat, lon = problem.plane.to_geodetic(np.column_stack([mx, my]))
    k_track = ukey // nb
    tracks = []
    starts = np.flatnonzero(np.r_[True, k_track[1:] != k_track[:-1]])
    ends = np.r_[starts[1:], k_track.size]
    for a, e in zip(starts, ends):
        tracks.append(
            {
                "target": str(problem.tracks[k_track[a]]),
                "lat": _round(lat[a:e], 5),
                "lon": _round(lon[a:e], 5),
                "status": st[a:e].astype(int).tolist(),
            }
        )
    return {"bin_s": width, "status": list(STATUS), "tracks": tracks}


def coverage(problem: Problem) -> list[dict]:
    """Per radar channel: plot counts and the 99th-percentile slant range in :data:`COVERAGE_SECTORS`
    azimuth sectors, and the outline polygon (lat/lon of that range at the sector centre, at the sector's
    median height; the site where a sector has no plots)."""
    out = []
    width = 360.0 / COVERAGE_SECTORS
    for c, (sensor, channel) in enumerate(problem.channels):
        m = np.flatnonzero(problem.channel == c)
        step = max(1, m.size // 200_000)
        m = m[::step]
        sec = np.minimum((problem.azimuth_deg[m] // width).astype(np.int64), COVERAGE_SECTORS - 1)
        counts = np.bincount(sec, minlength=COVERAGE_SECTORS) * step
        r99 = np.zeros(COVERAGE_SECTORS)
        h = np.zeros(COVERAGE_SECTORS)
        by_sector = np.argsort(sec, kind="stable")  # each sector's plots in one slice, in their order
        rr, hh = problem.range_m[m][by_sector], problem.height_m[m][by_sector]
        bounds = np.searchsorted(sec[by_sector], np.arange(COVERAGE_SECTORS + 1))
        for s in np.flatnonzero(counts):
            r99[s] = np.quantile(rr[bounds[s] : bounds[s + 1]], 0.99)
            h[s] = np.median(hh[bounds[s] : bounds[s + 1]])
        geom = problem.geometries[int(problem.channel_radar[c])]
        centres = (np.arange(COVERAGE_SECTORS) + 0.5) * width
        site = problem.recording.setup.radar(sensor)
        lat = np.full(COVERAGE_SECTORS, site.lat_deg)
        lon = np.full(COVERAGE_SECTORS, site.lon_deg)
        ok = r99 > np.abs(h - site.alt_m) + 1.0
        if ok.any():
            try:
                lat[ok], lon[ok] = geom.polar_to_geodetic(r99[ok], centres[ok], h[ok])
            except (ValueError, RuntimeError):
                pass
        out.append(
            {
                "sensor": sensor,
                "channel": channel,
                "sector_deg": width,
                "counts": counts.astype(int).tolist(),
                "range_p99_m": _round(r99, 0),
                "lat": _round(lat, 5),
                "lon": _round(lon, 5),
            }
        )
    return out


def cell_outlines(problem: Problem) -> list[dict]:
    """WAM cells: sensor, cell (i, j) and the four corners (lat/lon) of the cell on the system plane; the
    cells' terms are the report's (``cells`` rows, matched by sensor and cell)."""
    rep = problem.adsb_wam
    if rep is None or not problem.index.n_cells:
        return []
    out = []
    wam = problem.recording.setup.wam
    for k in range(problem.index.n_cells):
        i, j = (int(v) for v in rep.cell_ij[k])
        s = float(rep.cell_size[k])
        corners = np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], dtype=np.float64) * s
        lat, lon = problem.plane.to_geodetic(corners)
        out.append(
            {
                "sensor": wam[int(rep.cell_sensor[k])].id,
                "cell": [i, j],
                "size_m": s,
                "lat": _round(lat, 5),
                "lon": _round(lon, 5),
            }
        )
    return out


def segment_statistics(problem: Problem, state: State) -> dict:
    """Segments: count, rejected by the goodness-of-fit test, histograms of duration (s) and plots."""
    S = problem.segment_track.shape[0]
    dur = problem.segment_end - problem.segment_start
    plots = np.bincount(problem.segment, minlength=S)
    rejected = 0 if state.segment_rejected is None else int(np.sum(state.segment_rejected))
    per_track = np.bincount(problem.segment_track, minlength=problem.index.n_tracks)

    def hist(v: np.ndarray) -> dict:
        hi = float(v.max()) if v.size else 1.0
        h, edges = np.histogram(v, bins=HIST_BINS // 2, range=(0.0, max(hi, 1.0)))
        return {"counts": h.astype(int).tolist(), "edges": _round(edges, 3)}

    return {
        "segments": int(S),
        "rejected": rejected,
        "duration_s": {**_stats(dur.astype(float)), "hist": hist(dur.astype(float))},
        "plots": {**_stats(plots.astype(float)), "hist": hist(plots.astype(float))},
        "per_aircraft": _stats(per_track.astype(float)),
    }


def sites(problem: Problem) -> dict:
    """Sensor sites and configuration: radars (position, channels, period, declared and initial noise per
    channel), ADS-B and WAM sensors; projection centre."""
    setup = problem.recording.setup
    noise = {}
    for c, (sensor, channel) in enumerate(problem.channels):
        noise[f"{sensor}/{channel}"] = {
            "declared": {
                "range_m": float(problem.declared_noise[c, 0]),
                "azimuth_deg": float(problem.declared_noise[c, 1]),
            },
            "initial": {"range_m": float(problem.prior_noise[c, 0]), "azimuth_deg": float(problem.prior_noise[c, 1])},
            "initial_triplets": int(problem.noise_triplets[c]),
        }
    return {
        "projection_center": {"lat_deg": setup.projection_center[0], "lon_deg": setup.projection_center[1]},
        "radars": [
            {
                "id": r.id,
                "lat_deg": r.lat_deg,
                "lon_deg": r.lon_deg,
                "alt_m": r.alt_m,
                "channels": list(r.channels),
                "rotation_period_s": r.rotation_period_s,
            }
            for r in setup.radars
        ],
        "adsb": [a.id for a in setup.adsb],
        "wam": [{"id": w.id, "cell_size_m": w.cell_size_m} for w in setup.wam],
        "noise": noise,
    }


def recording_span(problem: Problem) -> dict:
    """UTC span of every table of the recording and overall (ISO 8601), row counts: the report's own
    :func:`estimator.reporting.recording_block` without the sensors."""
    from estimator.reporting import recording_block

    block = recording_block(problem)
    return {k: block[k] for k in ("span_utc", "table_spans_utc", "tables")}


def figure_data(
    problem: Problem,
    state: State,
    report: Any = None,
    comparison: AdsbComparison | None = None,
    progress: Callable[[str, float], None] | None = None,
    residuals: Sequence[Mapping[str, np.ndarray]] | None = None,
    adsb: list[dict] | None = None,
) -> dict:
    """Bounded, JSON-serialisable figure data of the final ``state`` of ``problem`` (module docstring).

    ``report`` (the :class:`~estimator.results.EstimationReport` or its JSON) is not needed for any number
    here; when given, its channel list is checked against the problem's (a mismatched pair is an error).
    ``comparison``: the radar − ADS-B differences (:func:`estimator.adsb_reference.adsb_comparison`) when
    already made for the report. ``progress(step, fraction)``: what runs now and the fraction (0–1) of the
    figures done (the residuals, two projections of every plot, are nearly all of it).

    What workers make in parallel beforehand, the same numbers to the bit: ``residuals`` the
    :func:`chunk_residuals` of every span of :func:`residual_chunks` in order, ``adsb`` the
    :func:`adsb_reference` section (then ``comparison`` is not needed).
    """
    tell = progress or (lambda step, fraction: None)
    if report is not None:
        data = report.to_json() if hasattr(report, "to_json") else report
        radar = {
            (s["sensor"], s["channel"]) for s in data.get("sensors", []) if s.get("channel") in ("psr", "ssr", "modes")
        }
        if radar and radar != set(problem.channels):
            raise ValueError(f"report channels {sorted(radar)} are not the problem's {sorted(problem.channels)}")
    residual_entries, extra = residual_figures(
        problem,
        state,
        lambda i, n: tell(f"residuals: chunk {i + 1} of {n}", RESIDUALS_SHARE * i / max(n, 1)),
        residuals,
    )
    tell("ADS-B reference", RESIDUALS_SHARE)
    if adsb is None:
        adsb = adsb_reference(problem, state, comparison)
    tell("tracks", RESIDUALS_SHARE + 0.03)
    tracks = track_polylines(problem, extra["xy"], extra["used"])
    tell("coverage", RESIDUALS_SHARE + 0.06)
    outline = coverage(problem)
    return {
        "figures_version": FIGURES_VERSION,
        "recording": recording_span(problem),
        "sites": sites(problem),
        "residuals": residual_entries,
        "adsb_reference": adsb,
        "tracks": tracks,
        "coverage": outline,
        "cells": cell_outlines(problem),
        "segments": segment_statistics(problem, state),
        "delay_modes": {
            "ssr": int(np.sum(problem.channel_mode == 0)),
            "modes": int(np.sum(problem.channel_mode == 1)),
            "none": int(np.sum(problem.channel_mode == MODE_NONE)),
        },
    }
