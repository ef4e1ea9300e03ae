"""Preparation of the radar bias estimation problem: indexing, heights, projection, segmentation.

The output :class:`RadarProblem` is a deterministic function of the recording and the options, so
every worker that needs it can rebuild it from the recording alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator import geodesy
from estimator.options import EstimationOptions
from estimator.segmentation import SegmentationOptions, segment_tracks
from estimator.types import RADAR_TERMS, Recording, SECONDARY_CHANNELS

N_TERMS = len(RADAR_TERMS)
MODE_NONE, MODE_SSR, MODE_MODES = -1, 0, 1
"""Reply mode of a channel: PSR has no transponder delay; ssr/modes replies carry their own delay."""

EXCLUSION_REASONS = ("unlabelled", "no_height", "outside_segment")


@dataclass(frozen=True)
class ParameterIndex:
    """Layout of the joint radar parameter vector.

    ``[θ_0 (6), θ_1 (6), …, θ_{C−1} (6), d_0^ssr, d_0^modes, d_1^ssr, …]``: six bias terms per
    channel in the order of :data:`estimator.types.RADAR_TERMS`, then two transponder delays per
    aircraft (reply modes ssr and modes).
    """

    n_channels: int
    n_tracks: int

    @property
    def size(self) -> int:
        return N_TERMS * self.n_channels + 2 * self.n_tracks

    def theta(self, c: int) -> np.ndarray:
        return np.arange(N_TERMS * c, N_TERMS * (c + 1))

    def delay(self, track: np.ndarray | int, mode: np.ndarray | int) -> np.ndarray | int:
        return N_TERMS * self.n_channels + 2 * np.asarray(track) + np.asarray(mode)


@dataclass
class RadarProblem:
    """Everything the radar stages need, plots sorted by (track, segment, time).

    Per-plot arrays have shape (n,) for the n plots used (inside a constant-velocity segment);
    per-segment arrays (S,); per-track arrays (T,); per-channel arrays (C,).
    """

    recording: Recording
    options: EstimationOptions
    plane: geodesy.StereographicPlane
    radars: tuple[str, ...]                     # radar ids, index r
    geometries: tuple[geodesy.RadarGeometry, ...]
    channels: tuple[tuple[str, str], ...]       # (sensor, channel) per virtual sensor c
    channel_radar: np.ndarray                   # (C,) radar index of the channel
    channel_mode: np.ndarray                    # (C,) MODE_NONE | MODE_SSR | MODE_MODES
    prior_noise: np.ndarray                     # (C, 2) prior sigma (range_m, azimuth_deg)
    tracks: np.ndarray                          # (T,) labels
    track_address: np.ndarray                   # (T,)
    track_mode3a: np.ndarray                    # (T,)
    index: ParameterIndex
    # plots used
    row: np.ndarray                             # (n,) row in recording.radar
    track: np.ndarray                           # (n,) track index
    channel: np.ndarray                         # (n,) channel index
    segment: np.ndarray                         # (n,) global segment index
    time: np.ndarray                            # (n,) stamp as recorded
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    height_m: np.ndarray
    # segments
    segment_track: np.ndarray                   # (S,)
    segment_tref: np.ndarray                    # (S,) reference time of the kinematic state
    segment_velocity: np.ndarray                # (S, 2) rough velocity from segmentation
    track_start: np.ndarray                     # (T+1,) plots of track j are [track_start[j], track_start[j+1])
    # accounting
    channel_plots: np.ndarray                   # (C,) plots of the channel in the recording
    excluded: dict[str, np.ndarray] = field(default_factory=dict)  # reason -> (C,) counts

    @property
    def n_plots(self) -> int:
        return int(self.row.shape[0])


def _channel_list(recording: Recording) -> tuple[tuple[str, str], ...]:
    return tuple((r.id, ch) for r in recording.setup.radars for ch in r.channels)


def _psr_heights(track: np.ndarray, time: np.ndarray, height: np.ndarray, is_secondary: np.ndarray) -> np.ndarray:
    """Heights for primary plots from the same aircraft's secondary plots (linear in time).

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


def prepare(recording: Recording, options: EstimationOptions | None = None) -> RadarProblem:
    """Index, project and segment the radar plots of ``recording``.

    Steps: map plots to virtual sensors (channels) and aircraft (``track`` labels; unlabelled plots are
    left out and counted), heights from flight level (primary plots take the height of their aircraft's
    secondary plots, estimation note 5), projection on the system plane with the prior noise, and
    constant-velocity segmentation; plots outside a usable segment are left out and counted.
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
    ch_lookup = {key: c for c, key in enumerate(channels)}
    radar_lookup = {rid: i for i, rid in enumerate(radars)}
    channel_radar = np.array([radar_lookup[s] for s, _ in channels], dtype=np.int64)
    channel_mode = np.array([SECONDARY_CHANNELS.index(ch) if ch in SECONDARY_CHANNELS else MODE_NONE
                             for _, ch in channels], dtype=np.int64)
    prior_noise = np.array([[setup.radar(s).channel_noise(ch).range_m, setup.radar(s).channel_noise(ch).azimuth_deg]
                            for s, ch in channels], dtype=np.float64)
    C = len(channels)

    # channel index of every row
    keys = np.char.add(np.char.add(plots.sensor.astype(str), "\x1f"), plots.channel.astype(str))
    uniq, inv = np.unique(keys, return_inverse=True)
    map_u = np.empty(len(uniq), dtype=np.int64)
    for i, k in enumerate(uniq):
        s, ch = str(k).split("\x1f")
        if (s, ch) not in ch_lookup:
            raise ValueError(f"radar plots name sensor {s!r} channel {ch!r}, which sensors.json does not declare")
        map_u[i] = ch_lookup[(s, ch)]
    channel_all = map_u[inv]
    channel_plots = np.bincount(channel_all, minlength=C)
    excluded = {r: np.zeros(C, dtype=np.int64) for r in EXCLUSION_REASONS}

    labelled = plots.track != ""
    excluded["unlabelled"] += np.bincount(channel_all[~labelled], minlength=C)
    rows = np.flatnonzero(labelled)
    if rows.size == 0:
        raise ValueError(f"none of the {len(plots)} radar plots carries a track label: the recording must be "
                         "associated first (rows without `track` need measurement-to-aircraft association)")
    tracks, track_all = np.unique(plots.track[rows], return_inverse=True)
    time_all = plots.time[rows]
    order = np.lexsort((time_all, track_all))
    rows, track_all, time_all = rows[order], track_all[order], time_all[order]
    channel_r = channel_all[rows]
    is_secondary = channel_mode[channel_r] != MODE_NONE
    height = geodesy.flight_level_to_height_m(plots.flight_level[rows])
    height = np.where(is_secondary, height, np.nan)
    height = _psr_heights(track_all, time_all, height, is_secondary)
    ok = np.isfinite(height)
    excluded["no_height"] += np.bincount(channel_r[~ok], minlength=C)
    rows, track_all, time_all, channel_r, height = rows[ok], track_all[ok], time_all[ok], channel_r[ok], height[ok]

    rng_m = plots.range_m[rows]
    az = plots.azimuth_deg[rows]
    xy = np.empty((rows.shape[0], 2))
    cov = np.empty((rows.shape[0], 2, 2))
    radar_r = channel_radar[channel_r]
    for r, geom in enumerate(geometries):
        sel = radar_r == r
        if not sel.any():
            continue
        xy[sel], J = geom.project(rng_m[sel], az[sel], height[sel])
        cr = channel_r[sel]
        cov[sel] = geodesy.measurement_covariance(J, prior_noise[cr, 0], prior_noise[cr, 1])

    max_period = max((r.rotation_period_s for r in setup.radars), default=4.0)
    seg_opts = SegmentationOptions(significance=options.segment_significance,
                                   min_duration_s=options.min_segment_duration_s,
                                   min_plots=options.min_segment_plots,
                                   max_gap_s=max(3.0 * max_period, 20.0))
    seg = segment_tracks(track_all, time_all, xy, cov, channel_r, seg_opts)
    segment_all = np.asarray(seg.segment, dtype=np.int64)
    used = segment_all >= 0
    excluded["outside_segment"] += np.bincount(channel_r[~used], minlength=C)

    # renumber segments compactly, sort plots by (track, segment, time)
    seg_ids, segment_u = np.unique(segment_all[used], return_inverse=True)
    rows_u, track_u, time_u, ch_u, h_u = rows[used], track_all[used], time_all[used], channel_r[used], height[used]
    order = np.lexsort((time_u, segment_u, track_u))
    rows_u, track_u, time_u, ch_u, h_u, segment_u = (a[order] for a in (rows_u, track_u, time_u, ch_u, h_u, segment_u))
    S = seg_ids.shape[0]
    seg_velocity = np.asarray(seg.velocity, dtype=np.float64)[seg_ids]
    segment_track = np.zeros(S, dtype=np.int64)
    segment_track[segment_u] = track_u
    counts = np.bincount(segment_u, minlength=S)
    segment_tref = np.bincount(segment_u, weights=time_u, minlength=S) / np.maximum(counts, 1)
    T = tracks.shape[0]
    track_start = np.searchsorted(track_u, np.arange(T + 1))

    bounds = np.searchsorted(track_all, np.arange(T + 1))  # rows are sorted by track here
    address_r, mode3a_r = plots.address[rows], plots.mode3a[rows]
    track_address = np.array([_most_common(address_r[bounds[j]:bounds[j + 1]]) for j in range(T)], dtype=object)
    track_mode3a = np.array([_most_common(mode3a_r[bounds[j]:bounds[j + 1]]) for j in range(T)], dtype=object)

    return RadarProblem(
        recording=recording, options=options, plane=plane, radars=radars, geometries=geometries,
        channels=channels, channel_radar=channel_radar, channel_mode=channel_mode, prior_noise=prior_noise,
        tracks=tracks, track_address=track_address, track_mode3a=track_mode3a,
        index=ParameterIndex(C, T), row=rows_u, track=track_u, channel=ch_u, segment=segment_u, time=time_u,
        range_m=plots.range_m[rows_u], azimuth_deg=plots.azimuth_deg[rows_u], height_m=h_u,
        segment_track=segment_track, segment_tref=segment_tref, segment_velocity=seg_velocity,
        track_start=track_start, channel_plots=channel_plots, excluded=excluded)


def _most_common(values: np.ndarray) -> str:
    values = values[values != ""]
    if values.shape[0] == 0:
        return ""
    u, c = np.unique(values, return_counts=True)
    return str(u[np.argmax(c)])
