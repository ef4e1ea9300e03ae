"""Preparation of the estimation problem: indexing, heights, projection, segmentation (paper 3.1).

The output :class:`Problem` holds every sensor's measurements that the stages use — radar plots
(paper 2.1) and the ADS-B and WAM reports (2.2, 2.3) inside the aircraft's constant-velocity segments —
and is a deterministic function of the recording and the options, so every worker that needs it can
rebuild it from the recording alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from estimator import geodesy
from estimator.atmosphere import AtmosphereSolution, height_model, pressure_altitude_heights
from estimator.encoding import distinct_cells, factorize, factorize_pairs
from estimator.heights import METRES_PER_FL
from estimator.nacp import nacp_sigma_m
from estimator.options import EstimationOptions
from estimator.segmentation import SegmentationOptions, segment_tracks
from estimator.types import RADAR_TERMS, Recording, SECONDARY_CHANNELS

N_TERMS = len(RADAR_TERMS)
MODE_NONE, MODE_SSR, MODE_MODES = -1, 0, 1
"""Reply mode of a channel: PSR has no transponder delay; ssr/modes replies carry their own delay."""
REPORT_ADSB, REPORT_WAM = 0, 1
"""``AdsbWamReports.kind`` of an ADS-B and of a WAM report."""

EXCLUSION_REASONS = ("unlabelled", "no_height", "outside_segment")


@dataclass(frozen=True)
class ParameterIndex:
    """Layout of the joint parameter vector.

    ``[θ_0 (6), …, θ_{C−1} (6) | d_0^ssr, d_0^modes, d_1^ssr, … | Δt_0^adsb, … | ΔX_0, ΔY_0, ΔX_1, … | Δt_0^wam, …]``:
    six bias terms per radar channel in the order of :data:`estimator.types.RADAR_TERMS`, two
    transponder delays per aircraft (reply modes ssr and modes), one ADS-B time bias per aircraft
    (when the recording has ADS-B), X/Y biases per WAM cell, one time bias per WAM sensor.
    The radar parameters come first: ``radar_size`` of them.
    """

    n_channels: int
    n_tracks: int
    n_adsb: int = 0  # aircraft slots of ADS-B time biases (0 or n_tracks)
    n_cells: int = 0
    n_wam: int = 0

    @property
    def radar_size(self) -> int:
        return N_TERMS * self.n_channels + 2 * self.n_tracks

    @property
    def size(self) -> int:
        return self.radar_size + self.n_adsb + 2 * self.n_cells + self.n_wam

    def theta(self, c: int) -> np.ndarray:
        return np.arange(N_TERMS * c, N_TERMS * (c + 1))

    def delay(self, track: np.ndarray | int, mode: np.ndarray | int) -> np.ndarray | int:
        return N_TERMS * self.n_channels + 2 * np.asarray(track) + np.asarray(mode)

    def adsb_time(self, track: np.ndarray | int) -> np.ndarray | int:
        return self.radar_size + np.asarray(track)

    def cell(self, k: np.ndarray | int, axis: np.ndarray | int) -> np.ndarray | int:
        return self.radar_size + self.n_adsb + 2 * np.asarray(k) + np.asarray(axis)

    def wam_time(self, w: np.ndarray | int) -> np.ndarray | int:
        return self.radar_size + self.n_adsb + 2 * self.n_cells + np.asarray(w)


@dataclass
class AdsbWamReports:
    """ADS-B and WAM reports inside the aircraft's constant-velocity segments. Shapes (m,), xy (m,2).

    ``kind`` :data:`REPORT_ADSB` / :data:`REPORT_WAM`; ``cell`` global WAM cell index (−1 for ADS-B); ``wam`` WAM sensor index
    (−1 for ADS-B); ``sigma`` prior per-axis noise sigma (NACp for ADS-B).
    """

    kind: np.ndarray
    row: np.ndarray
    track: np.ndarray
    segment: np.ndarray
    time: np.ndarray
    xy: np.ndarray
    sigma: np.ndarray
    cell: np.ndarray
    wam: np.ndarray
    # WAM cells: (K,) sensor, (K,2) cell (i, j), every report of the recording counted per cell
    cell_sensor: np.ndarray
    cell_ij: np.ndarray
    cell_reports: np.ndarray
    # counts of the tables
    adsb_reports: dict[str, int]
    wam_reports: dict[str, int]
    adsb_labels: np.ndarray  # labels of aircraft with ADS-B reports (any, in segments or not)
    cell_size: np.ndarray  # (K,) cell size of the cell's sensor

    @property
    def n(self) -> int:
        return int(self.row.shape[0])


@dataclass
class Problem:
    """Everything the stages need, radar plots sorted by (track, segment, time).

    Per-plot arrays have shape (n,) for the n plots used (inside a constant-velocity segment);
    per-segment arrays (S,); per-track arrays (T,); per-channel arrays (C,).
    """

    recording: Recording  # as associated (None in the passes of a service job: the worker stores it apart)
    options: EstimationOptions
    plane: geodesy.StereographicPlane
    radars: tuple[str, ...]  # radar ids, index r
    geometries: tuple[geodesy.RadarGeometry, ...]
    channels: tuple[tuple[str, str], ...]  # (sensor, channel) per virtual sensor c
    channel_radar: np.ndarray  # (C,) radar index of the channel
    channel_mode: np.ndarray  # (C,) MODE_NONE | MODE_SSR | MODE_MODES
    prior_noise: np.ndarray  # (C, 2) initial sigma (range_m, azimuth_deg): second differences
    declared_noise: np.ndarray  # (C, 2) the sensors.json (or default) noise
    noise_triplets: np.ndarray  # (C,) plot triplets behind the initial noise
    tracks: np.ndarray  # (T,) labels
    track_address: np.ndarray  # (T,) str
    track_mode3a: np.ndarray  # (T,) str
    index: ParameterIndex
    # plots used
    row: np.ndarray  # (n,) row in recording.radar
    track: np.ndarray  # (n,) track index
    channel: np.ndarray  # (n,) channel index
    segment: np.ndarray  # (n,) global segment index
    time: np.ndarray  # (n,) stamp as recorded
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    height_m: np.ndarray  # (n,) height above the ellipsoid through the height model
    pressure_altitude_m: np.ndarray  # (n,) FL · 30.48 m (primary plots: their aircraft's, interpolated)
    # segments
    segment_track: np.ndarray  # (S,)
    segment_tref: np.ndarray  # (S,) reference time of the kinematic state
    segment_velocity: np.ndarray  # (S, 2) rough velocity from segmentation
    segment_position: np.ndarray  # (S, 2) rough position at segment_tref (mean of its plots)
    segment_start: np.ndarray  # (S,) first radar stamp of the segment
    segment_end: np.ndarray  # (S,) last radar stamp of the segment
    track_start: np.ndarray  # (T+1,) plots of track j are [track_start[j], track_start[j+1])
    # accounting
    channel_plots: np.ndarray  # (C,) plots of the channel in the recording
    excluded: dict[str, np.ndarray] = field(default_factory=dict)  # reason -> (C,) counts
    adsb_wam: AdsbWamReports | None = None  # ADS-B and WAM reports (None without either)
    association: object | None = None  # AssociationReport when unlabelled rows were associated
    atmosphere: AtmosphereSolution | None = None  # the height model and what is known of the day
    reassociation_changes: int | None = None  # rows whose assignment the re-association on corrected data changed

    @property
    def n_plots(self) -> int:
        return int(self.row.shape[0])


def _channel_list(recording: Recording) -> tuple[tuple[str, str], ...]:
    return tuple((r.id, ch) for r in recording.setup.radars for ch in r.channels)


def _psr_heights(track: np.ndarray, time: np.ndarray, height: np.ndarray, is_secondary: np.ndarray) -> np.ndarray:
    """Pressure altitudes for primary plots from the same aircraft's secondary plots (linear in time; the
    height model maps them to heights afterwards, so primary and secondary plots share one model).

    Shapes (n,), plots sorted by (track, time). Plots of aircraft without any secondary height get nan.
    """
    out = height.copy()
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    ends = np.r_[starts[1:], track.shape[0]]
    for a, b in zip(starts, ends):
        sec = is_secondary[a:b] & np.isfinite(height[a:b])
        need = ~is_secondary[a:b]
        if not need.any():
            continue
        if sec.any():
            out[a:b][need] = np.interp(time[a:b][need], time[a:b][sec], height[a:b][sec])
        else:
            out[a:b][need] = np.nan
    return out


MIN_NOISE_TRIPLETS = 30
"""Fewest equally spaced plot triplets of a channel for its initial noise to come from the data."""


def second_difference_noise(
    track: np.ndarray,
    channel: np.ndarray,
    time: np.ndarray,
    xy: np.ndarray,
    J: np.ndarray,
    period: np.ndarray,
    fallback: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Initial per-channel noise from second differences of consecutive plots on the plane.

    For three consecutive plots of one aircraft and channel, equally spaced in time (consecutive scans,
    spacing within 10% of each other and below 1.5 rotation periods), the second difference
    d = z₊ − 2z + z₋ cancels constant-velocity motion exactly; J⁻¹d of the middle plot is then
    N(0, 6 diag(σ_R², σ_θ²)) up to the slow change of J. Turns contaminate a minority of triplets, so
    σ = 1.4826 · MAD(J⁻¹d) / √6 per coordinate (robust). Shapes: plots (n,) sorted by (track, time),
    ``period``/``fallback`` per channel (C,), (C,2). Channels with fewer than MIN_NOISE_TRIPLETS triplets
    keep ``fallback``. Returns (noise (C,2), triplets (C,)): :func:`noise_of_second_differences` of
    :func:`second_differences`.
    """
    return noise_of_second_differences(*second_differences(track, channel, time, xy, J, period), fallback)


def second_differences(
    track: np.ndarray, channel: np.ndarray, time: np.ndarray, xy: np.ndarray, J: np.ndarray, period: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The equally spaced triplets of :func:`second_difference_noise`: their channel (m,) and u = J⁻¹d (m, 2)
    of the middle plot, in (track, channel, time) order.

    A triplet lies within one aircraft, so the triplets of aircraft taken apart, joined in the aircraft's
    order, are those of all at once, to the bit (:func:`prepare` takes them chunk by chunk).
    """
    order = np.lexsort((time, channel, track))
    tr, ch, t, z, Jo = track[order], channel[order], time[order], xy[order], J[order]
    same = (tr[2:] == tr[:-2]) & (ch[2:] == ch[:-2]) & (tr[1:-1] == tr[:-2]) & (ch[1:-1] == ch[:-2])
    d1, d2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    c = ch[1:-1]
    ok = same & (d1 > 0) & (np.abs(d2 - d1) < 0.1 * d1) & (d1 < 1.5 * period[c])
    if not ok.any():
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    dd = (z[2:] - 2 * z[1:-1] + z[:-2])[ok]
    u = np.linalg.solve(Jo[1:-1][ok], dd[:, :, None])[:, :, 0]
    return np.asarray(c[ok], dtype=np.int64), u


def noise_of_second_differences(
    channel: np.ndarray, u: np.ndarray, fallback: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """σ = 1.4826 · MAD(u) / √6 per channel and coordinate of the triplets (``channel`` (m,), ``u`` (m, 2)) of
    :func:`second_differences`; channels of fewer than MIN_NOISE_TRIPLETS keep ``fallback`` (C, 2). The
    median does not depend on the triplets' order. Returns (noise (C, 2), triplets (C,))."""
    C = fallback.shape[0]
    out = fallback.copy()
    counts = np.zeros(C, dtype=np.int64)
    for k in range(C):
        m = channel == k
        counts[k] = int(m.sum())
        if counts[k] >= MIN_NOISE_TRIPLETS:
            v = u[m]
            out[k] = 1.4826 * np.median(np.abs(v - np.median(v, axis=0)), axis=0) / np.sqrt(6.0)
    return out, counts


class _Plots(NamedTuple):
    """The labelled radar plots with a height, sorted by (track, time): ``rows`` (n,) into the radar table,
    ``track`` (n,) index into ``tracks`` (T,) labels, ``time``, ``channel``, ``pressure_altitude`` (m; primary
    plots their aircraft's, :func:`_psr_heights`) and ``height`` (m above the ellipsoid, the height model's)."""

    tracks: np.ndarray
    rows: np.ndarray
    track: np.ndarray
    time: np.ndarray
    channel: np.ndarray
    pressure_altitude: np.ndarray
    height: np.ndarray


def _channel_tables(setup, channels: tuple[tuple[str, str], ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per channel (C,) its radar index, its reply mode (``MODE_*``) and (C, 2) its declared noise."""
    radar_lookup = {r.id: i for i, r in enumerate(setup.radars)}
    channel_radar = np.array([radar_lookup[s] for s, _ in channels], dtype=np.int64)
    channel_mode = np.array(
        [SECONDARY_CHANNELS.index(ch) if ch in SECONDARY_CHANNELS else MODE_NONE for _, ch in channels], dtype=np.int64
    )
    declared = np.array(
        [
            [setup.radar(s).channel_noise(ch).range_m, setup.radar(s).channel_noise(ch).azimuth_deg]
            for s, ch in channels
        ],
        dtype=np.float64,
    )
    return channel_radar, channel_mode, declared


def _plot_channels(plots, channels: tuple[tuple[str, str], ...]) -> np.ndarray:
    """Channel index (N,) of every radar plot, through the distinct (sensor, channel) pairs."""
    ch_lookup = {key: c for c, key in enumerate(channels)}
    pairs, inv = factorize_pairs(plots.sensor, plots.channel)
    map_u = np.empty(len(pairs), dtype=np.int64)
    for i, (s, ch) in enumerate(pairs):
        if (s, ch) not in ch_lookup:
            raise ValueError(f"radar plots name sensor {s!r} channel {ch!r}, which sensors.json does not declare")
        map_u[i] = ch_lookup[(s, ch)]
    return map_u[inv]


def _plots_with_height(
    plots,
    channel_all: np.ndarray,
    channel_mode: np.ndarray,
    atmosphere: AtmosphereSolution,
    excluded: dict[str, np.ndarray],
) -> _Plots:
    """The labelled plots that have a height (:class:`_Plots`); the others counted in ``excluded`` per
    channel (``unlabelled``, ``no_height``)."""
    C = channel_mode.shape[0]
    labelled = plots.track != ""
    excluded["unlabelled"] += np.bincount(channel_all[~labelled], minlength=C)
    rows = np.flatnonzero(labelled)
    if rows.size == 0:
        raise ValueError(
            f"none of the {len(plots)} radar plots carries a track label: the recording must be "
            "associated first (rows without `track` need measurement-to-aircraft association)"
        )
    tracks, track_all = factorize(plots.track[rows])
    time_all = plots.time[rows]
    order = np.lexsort((time_all, track_all))
    rows, track_all, time_all = rows[order], track_all[order], time_all[order]
    channel_r = channel_all[rows]
    is_secondary = channel_mode[channel_r] != MODE_NONE
    pressure_alt = plots.flight_level[rows] * METRES_PER_FL
    pressure_alt = np.where(is_secondary, pressure_alt, np.nan)
    pressure_alt = _psr_heights(track_all, time_all, pressure_alt, is_secondary)
    ok = np.isfinite(pressure_alt)
    excluded["no_height"] += np.bincount(channel_r[~ok], minlength=C)
    pressure_alt = pressure_alt[ok]
    height = pressure_altitude_heights(atmosphere.model, pressure_alt)
    return _Plots(tracks, rows[ok], track_all[ok], time_all[ok], channel_r[ok], pressure_alt, height)


def _projected(
    plots, used: _Plots, channel_radar: np.ndarray, geometries: tuple[geodesy.RadarGeometry, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Plane positions (n, 2) of the plots ``used`` and the Jacobians (n, 2, 2) of (range, azimuth) → plane
    (:meth:`geodesy.RadarGeometry.project`, each radar's plots through its own geometry)."""
    rng_m = plots.range_m[used.rows]
    az = plots.azimuth_deg[used.rows]
    xy = np.empty((used.rows.shape[0], 2))
    J_all = np.empty((used.rows.shape[0], 2, 2))
    radar_r = channel_radar[used.channel]
    for r, geom in enumerate(geometries):
        sel = radar_r == r
        if sel.any():
            xy[sel], J_all[sel] = geom.project(rng_m[sel], az[sel], used.height[sel])
    return xy, J_all


def _segmented(used: _Plots, xy: np.ndarray, J_all: np.ndarray, noise: np.ndarray, setup, options: EstimationOptions):
    """Constant-velocity segmentation (:func:`estimator.segmentation.segment_tracks`) of the plots ``used``
    at plane positions ``xy`` (n, 2), their covariance that of the per-channel ``noise`` (C, 2) through the
    Jacobians ``J_all`` (n, 2, 2)."""
    cov = geodesy.measurement_covariance(J_all, noise[used.channel, 0], noise[used.channel, 1])
    max_period = max((r.rotation_period_s for r in setup.radars), default=4.0)
    seg_opts = SegmentationOptions(
        significance=options.segment_significance,
        min_duration_s=options.min_segment_duration_s,
        min_plots=options.min_segment_plots,
        max_gap_s=max(3.0 * max_period, 20.0),
    )
    return segment_tracks(used.track, used.time, xy, cov, used.channel, seg_opts)


PLOTS_PER_CHUNK = 500_000
"""Most plots of one aircraft chunk of :func:`prepare`'s projection and segmentation (an aircraft is never
split): their temporaries (the Jacobians, the covariances, the segmentation's arrays) are a chunk's, not the
recording's. Chunks of 500,000 plots keep the segmentation's threads busy (``PLOTS_PER_THREAD`` each)."""


def aircraft_chunks(track: np.ndarray, plots_per_chunk: int = PLOTS_PER_CHUNK) -> list[tuple[int, int]]:
    """Plot ranges [a, b) of whole aircraft of ``track`` (n,) sorted, in order and covering [0, n): each of at
    most ``plots_per_chunk`` plots, unless one aircraft alone has more (it is then a chunk of its own); one
    empty range when there is no plot."""
    n = int(track.shape[0])
    if n == 0:
        return [(0, 0)]
    bounds = np.r_[np.flatnonzero(np.r_[True, track[1:] != track[:-1]]), n]
    spans: list[tuple[int, int]] = []
    a = 0
    while a < n:
        b = int(bounds[np.searchsorted(bounds, a + plots_per_chunk, side="right") - 1])
        if b <= a:  # one aircraft of more plots than a chunk holds
            b = int(bounds[np.searchsorted(bounds, a, side="right")])
        spans.append((a, b))
        a = b
    return spans


def _part(used: _Plots, a: int, b: int) -> _Plots:
    """The plots [a, b) of ``used`` (views; whole aircraft when the range is one of :func:`aircraft_chunks`)."""
    return _Plots(used.tracks, *(column[a:b] for column in used[1:]))


class _Segments(NamedTuple):
    """The plots of one aircraft chunk inside a constant-velocity segment, sorted by (track, segment, time):
    per plot (n_c,) ``rows`` into the radar table, ``track`` (global index), ``time``, ``channel``, ``height``,
    ``pressure_altitude`` and ``segment`` (numbered 0 … S_c − 1 in the chunk, in (track, time) order); per
    segment (S_c,) its ``segment_track``, ``segment_tref`` (mean stamp), ``segment_velocity`` (S_c, 2, the
    segmentation's), ``segment_position`` (S_c, 2, mean plane position), ``segment_start`` and ``segment_end``
    (first and last stamp)."""

    rows: np.ndarray
    track: np.ndarray
    time: np.ndarray
    channel: np.ndarray
    height: np.ndarray
    pressure_altitude: np.ndarray
    segment: np.ndarray
    segment_track: np.ndarray
    segment_tref: np.ndarray
    segment_velocity: np.ndarray
    segment_position: np.ndarray
    segment_start: np.ndarray
    segment_end: np.ndarray


def _segments(
    part: _Plots,
    xy: np.ndarray,
    J_all: np.ndarray,
    noise: np.ndarray,
    setup,
    options: EstimationOptions,
    excluded: dict[str, np.ndarray],
) -> _Segments:
    """The :class:`_Segments` of the plots ``part`` of whole aircraft at plane positions ``xy`` (n_c, 2) with
    Jacobians ``J_all`` (n_c, 2, 2) under the per-channel ``noise`` (C, 2); plots outside a segment are counted
    in ``excluded["outside_segment"]``. Segments are numbered in (track, time) order
    (:func:`estimator.segmentation.segment_tracks`), so the chunks' segments, offset and joined in the chunks'
    order, are those of all aircraft at once."""
    seg = _segmented(part, xy, J_all, noise, setup, options)
    segment_all = np.asarray(seg.segment, dtype=np.int64)
    inside = segment_all >= 0
    excluded["outside_segment"] += np.bincount(part.channel[~inside], minlength=noise.shape[0])
    seg_ids, segment_u = np.unique(segment_all[inside], return_inverse=True)  # compact numbering
    kept = np.flatnonzero(inside)
    del segment_all, inside
    order = np.lexsort((part.time[kept], segment_u, part.track[kept]))
    kept, segment_u = kept[order], segment_u[order]
    del order
    track_u, time_u, xy_u = part.track[kept], part.time[kept], xy[kept]
    S = seg_ids.shape[0]
    segment_track = np.zeros(S, dtype=np.int64)
    segment_track[segment_u] = track_u
    counts = np.maximum(np.bincount(segment_u, minlength=S), 1)
    segment_start = np.full(S, np.inf)
    segment_end = np.full(S, -np.inf)
    np.minimum.at(segment_start, segment_u, time_u)
    np.maximum.at(segment_end, segment_u, time_u)
    return _Segments(
        rows=part.rows[kept],
        track=track_u,
        time=time_u,
        channel=part.channel[kept],
        height=part.height[kept],
        pressure_altitude=part.pressure_altitude[kept],
        segment=segment_u,
        segment_track=segment_track,
        segment_tref=np.bincount(segment_u, weights=time_u, minlength=S) / counts,
        segment_velocity=np.asarray(seg.velocity, dtype=np.float64)[seg_ids],
        segment_position=np.column_stack([np.bincount(segment_u, weights=xy_u[:, k], minlength=S) for k in (0, 1)])
        / counts[:, None],
        segment_start=segment_start,
        segment_end=segment_end,
    )


def _joined(pieces: list[_Segments]) -> _Segments:
    """The chunks' :class:`_Segments` as one, segments numbered on across chunks; each column is joined then
    its chunks let go, so the join holds one column twice at most."""
    offsets = np.cumsum([0] + [p.segment_track.shape[0] for p in pieces[:-1]])
    columns = [list(column) for column in zip(*pieces)]
    pieces.clear()
    segment = _Segments._fields.index("segment")
    columns[segment] = [s + o for s, o in zip(columns[segment], offsets)]
    return _Segments(*_concatenated(columns))


def _concatenated(columns: list[list[np.ndarray]]) -> list[np.ndarray]:
    """Each column's parts joined in order (one part: itself), each column's parts let go once it is joined,
    so that the join holds one column twice at most (the caller holds no other reference to the parts)."""
    joined = []
    for column in columns:
        joined.append(np.concatenate(column) if len(column) != 1 else column[0])
        column.clear()
    return joined


def prepare(
    recording: Recording,
    options: EstimationOptions | None = None,
    atmosphere: AtmosphereSolution | None = None,
    *,
    plots_per_chunk: int = PLOTS_PER_CHUNK,
) -> Problem:
    """Index, project and segment the radar plots of ``recording``.

    Steps: map plots to virtual sensors (channels) and aircraft (``track`` labels; unlabelled plots are
    left out and counted), heights from flight level through the height model of the ``atmosphere``
    option (:mod:`estimator.atmosphere`; ``atmosphere`` given: that solution; primary plots take the pressure
    altitude of their aircraft's secondary plots, estimation note 5), projection on the system plane with the prior noise, and
    constant-velocity segmentation; plots outside a usable segment are left out and counted.

    The projection and the segmentation run per chunk of whole aircraft (:func:`aircraft_chunks`, at most
    ``plots_per_chunk`` plots): first each chunk's projection and second differences (the initial noise is a
    median over every chunk's, :func:`noise_of_second_differences`), then each chunk's segments under that
    noise, its Jacobians let go as it is done. Aircraft are independent in both, so the problem is the same to
    the bit for any chunk size; what a preparation holds beyond the recording and the problem is the
    projection of the plots (n, 2) and (n, 2, 2) and one chunk's temporaries. The ADS-B and WAM reports are
    mapped once the chunks are joined.
    """
    options = options or EstimationOptions()
    setup = recording.setup
    plots = recording.radar
    if plots is None or len(plots) == 0:
        raise ValueError("the recording has no radar plots")
    plane = geodesy.StereographicPlane(*setup.projection_center)
    radars = tuple(r.id for r in setup.radars)
    geometries = tuple(geodesy.RadarGeometry(r.lat_deg, r.lon_deg, r.alt_m, plane) for r in setup.radars)
    channels = _channel_list(recording)
    channel_radar, channel_mode, prior_noise = _channel_tables(setup, channels)
    C = len(channels)

    channel_all = _plot_channels(plots, channels)
    channel_plots = np.bincount(channel_all, minlength=C)
    excluded = {r: np.zeros(C, dtype=np.int64) for r in EXCLUSION_REASONS}
    if atmosphere is None:
        atmosphere = height_model(recording, options.atmosphere)
    used = _plots_with_height(plots, channel_all, channel_mode, atmosphere, excluded)
    del channel_all
    tracks = used.tracks
    T = tracks.shape[0]

    spans = aircraft_chunks(used.track, plots_per_chunk)
    periods = np.array([setup.radar(sensor).rotation_period_s for sensor, _ in channels])
    projected: list[tuple[np.ndarray, np.ndarray] | None] = []
    triplets = []
    for a, b in spans:
        part = _part(used, a, b)
        xy, J_all = _projected(plots, part, channel_radar, geometries)
        triplets.append(second_differences(part.track, part.channel, part.time, xy, J_all, periods))
        projected.append((xy, J_all))
    del part, xy, J_all  # the part's views would hold the plots' columns whole
    initial_noise, noise_triplets = noise_of_second_differences(
        np.concatenate([c for c, _ in triplets]), np.concatenate([u for _, u in triplets]), prior_noise
    )
    del triplets
    pieces = []
    for i, (a, b) in enumerate(spans):
        xy, J_all = projected[i]  # type: ignore[misc]
        projected[i] = None
        pieces.append(_segments(_part(used, a, b), xy, J_all, initial_noise, setup, options, excluded))
        del xy, J_all
    segs = _joined(pieces)
    track_start = np.searchsorted(segs.track, np.arange(T + 1))

    bounds = np.searchsorted(used.track, np.arange(T + 1))  # rows are sorted by track here
    address_r, mode3a_r = plots.address[used.rows], plots.mode3a[used.rows]
    track_address = np.array([_most_common(address_r[bounds[j] : bounds[j + 1]]) for j in range(T)], dtype=str)
    track_mode3a = np.array([_most_common(mode3a_r[bounds[j] : bounds[j + 1]]) for j in range(T)], dtype=str)
    del address_r, mode3a_r, used

    reports = _adsb_wam_reports(recording, plane, tracks, segs.segment_track, segs.segment, segs.time)
    index = ParameterIndex(C, T)
    if reports is not None:
        n_adsb = T if (reports.kind == REPORT_ADSB).any() else 0
        index = ParameterIndex(C, T, n_adsb=n_adsb, n_cells=int(reports.cell_sensor.shape[0]), n_wam=len(setup.wam))
    return Problem(
        recording=recording,
        options=options,
        plane=plane,
        radars=radars,
        geometries=geometries,
        channels=channels,
        channel_radar=channel_radar,
        channel_mode=channel_mode,
        prior_noise=initial_noise,
        declared_noise=prior_noise,
        noise_triplets=noise_triplets,
        tracks=tracks,
        track_address=track_address,
        track_mode3a=track_mode3a,
        index=index,
        row=segs.rows,
        track=segs.track,
        channel=segs.channel,
        segment=segs.segment,
        time=segs.time,
        range_m=plots.range_m[segs.rows],
        azimuth_deg=plots.azimuth_deg[segs.rows],
        height_m=segs.height,
        pressure_altitude_m=segs.pressure_altitude,
        segment_track=segs.segment_track,
        segment_tref=segs.segment_tref,
        segment_velocity=segs.segment_velocity,
        segment_position=segs.segment_position,
        segment_start=segs.segment_start,
        segment_end=segs.segment_end,
        track_start=track_start,
        channel_plots=channel_plots,
        excluded=excluded,
        adsb_wam=reports,
        atmosphere=atmosphere,
    )


def _most_common(values: np.ndarray) -> str:
    values = values[values != ""]
    if values.shape[0] == 0:
        return ""
    u, c = np.unique(values, return_counts=True)
    return str(u[np.argmax(c)])


DEFAULT_ADSB_SIGMA_M = 30.0
"""Per-axis sigma of an ADS-B report without a usable NACp (its noise scale is re-estimated)."""
DEFAULT_WAM_SIGMA_M = 30.0
"""Prior per-axis sigma of WAM reports (re-estimated from the residuals)."""


def wam_cells(xy: np.ndarray, cell_size_m: float) -> np.ndarray:
    """Cell (i, j) of plane positions (n,2): cell (i, j) covers [iL, (i+1)L) × [jL, (j+1)L). Shape (n,2) int."""
    return np.floor(np.asarray(xy) / cell_size_m).astype(np.int64)


def assign_to_segments(
    segment_track: np.ndarray, segment: np.ndarray, time: np.ndarray, track: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Segment of each report (track (m,), t (m,)) whose radar time span contains it, or −1.

    A segment's span is [first, last] stamp of its radar plots (``segment``, ``time`` (n,)).
    """
    S = segment_track.shape[0]
    start = np.full(S, np.inf)
    end = np.full(S, -np.inf)
    np.minimum.at(start, segment, time)
    np.maximum.at(end, segment, time)
    out = np.full(track.shape[0], -1, dtype=np.int64)
    rows = np.flatnonzero(track >= 0)
    if rows.size == 0 or S == 0:
        return out
    # merge windows and reports in (track, time) order, a window before a report at the same instant;
    # each report's candidate is the last window before it in that order
    keys_track = np.concatenate([segment_track, track[rows]])
    keys_time = np.concatenate([start, t[rows]])
    is_report = np.concatenate([np.zeros(S, dtype=np.int8), np.ones(rows.size, dtype=np.int8)])
    order = np.lexsort((is_report, keys_time, keys_track))
    last_window = np.where(order < S, np.arange(order.size), -1)
    last_window = np.maximum.accumulate(last_window)
    pos = np.flatnonzero(order >= S)
    cand = np.where(last_window[pos] >= 0, order[np.maximum(last_window[pos], 0)], -1)
    r = rows[order[pos] - S]
    good = (cand >= 0) & (segment_track[np.maximum(cand, 0)] == track[r]) & (t[r] <= end[np.maximum(cand, 0)])
    out[r[good]] = cand[good]
    return out


def _adsb_wam_reports(
    recording: Recording,
    plane: geodesy.StereographicPlane,
    tracks: np.ndarray,
    segment_track: np.ndarray,
    segment: np.ndarray,
    time: np.ndarray,
) -> AdsbWamReports | None:
    """ADS-B and WAM reports mapped to the radar aircraft (by ``track`` label) and segments."""
    adsb, wam = recording.adsb, recording.wam
    if (adsb is None or len(adsb) == 0) and (wam is None or len(wam) == 0):
        return None

    def track_index(labels: np.ndarray) -> np.ndarray:
        if tracks.shape[0] == 0:
            return np.full(labels.shape[0], -1)
        uniq, code = factorize(labels)  # each distinct label looked up once
        pos = np.minimum(np.searchsorted(tracks, uniq), tracks.shape[0] - 1)
        return np.where((tracks[pos] == uniq) & (uniq != ""), pos, -1)[code]

    def in_segments(kind: int, tr: np.ndarray, t: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
        # a table's reports inside a segment (assign_to_segments maps each report on its own, so a table at a
        # time gives what all at once would): (kind, row, track, segment, time, xy, sigma, cell, wam)
        seg = assign_to_segments(segment_track, segment, time, tr, t)
        keep = np.flatnonzero(seg >= 0)
        return (np.full(keep.size, kind, np.int64), keep, tr[keep], seg[keep], t[keep], *(c[keep] for c in columns))

    parts = []
    adsb_counts, wam_counts = {}, {}
    adsb_labels = np.zeros(0, dtype="<U1")
    if adsb is not None and len(adsb):
        sigma = nacp_sigma_m(adsb.nacp)
        sigma = np.where(np.isfinite(sigma), sigma, DEFAULT_ADSB_SIGMA_M)
        tr = track_index(adsb.track)
        xy = plane.to_plane(adsb.lat_deg, adsb.lon_deg)
        parts.append(in_segments(REPORT_ADSB, tr, adsb.time, xy, sigma, np.full(len(adsb), -1), np.full(len(adsb), -1)))
        del xy, sigma, tr
        adsb_counts = {s.id: int((adsb.sensor == s.id).sum()) for s in recording.setup.adsb}
        adsb_labels = factorize(adsb.track[adsb.track != ""])[0]
    cell_sensor = np.zeros(0, np.int64)
    cell_ij = np.zeros((0, 2), np.int64)
    cell_reports = np.zeros(0, np.int64)
    cell_size = np.zeros(0)
    if wam is not None and len(wam):
        xy = plane.to_plane(wam.lat_deg, wam.lon_deg)
        wam_idx = np.full(len(wam), -1, dtype=np.int64)
        cell = np.full(len(wam), -1, dtype=np.int64)
        offset = 0
        sensors, ijs, reps, sizes = [], [], [], []
        for w, sensor in enumerate(recording.setup.wam):
            rows = np.flatnonzero(wam.sensor == sensor.id)
            wam_counts[sensor.id] = int(rows.size)
            if rows.size == 0:
                continue
            ij = wam_cells(xy[rows], sensor.cell_size_m)
            distinct, inv = distinct_cells(ij)  # np.unique(ij, axis=0)'s cells and codes, without its row sort
            keys = np.array(distinct, dtype=np.int64).reshape(-1, 2)
            cnt = np.bincount(inv, minlength=keys.shape[0])
            wam_idx[rows] = w
            cell[rows] = offset + inv
            offset += keys.shape[0]
            sensors.append(np.full(keys.shape[0], w))
            ijs.append(keys)
            reps.append(cnt)
            sizes.append(np.full(keys.shape[0], sensor.cell_size_m))
        if sensors:
            cell_sensor, cell_ij = np.concatenate(sensors), np.concatenate(ijs)
            cell_reports, cell_size = np.concatenate(reps), np.concatenate(sizes)
        tr = track_index(wam.track)
        parts.append(in_segments(REPORT_WAM, tr, wam.time, xy, np.full(len(wam), DEFAULT_WAM_SIGMA_M), cell, wam_idx))
        del xy, cell, wam_idx, tr
    columns = [list(column) for column in zip(*parts)]  # per column its tables' parts
    del parts
    kind, row, tr, seg, t, xy, sigma, cell, wam_i = _concatenated(columns)
    return AdsbWamReports(
        kind=kind,
        row=row,
        track=tr,
        segment=seg,
        time=t,
        xy=xy,
        sigma=sigma,
        cell=cell,
        wam=wam_i,
        cell_sensor=cell_sensor,
        cell_ij=cell_ij,
        cell_reports=cell_reports,
        adsb_reports=adsb_counts,
        wam_reports=wam_counts,
        adsb_labels=adsb_labels,
        cell_size=cell_size,
    )
