"""Track bias estimation (paper 3.1 with 3.2 radar, 3.5 ADS-B, 3.8 WAM) in information form.

For each aircraft, every plot is corrected with the current bias estimates, re-projected on the
system plane (f_Radar, eq. 2; :mod:`estimator.measurement_models`), and enters the batch least squares
of its constant-velocity segment with the bias projection H_b of eq. (18) evaluated at the segment's
velocity (estimation note 7). ADS-B and WAM reports of the aircraft join the same segments with
H_b of eqs. (19) and (20) when their stages run (paper 3.5, 3.8).
What one pass returns per aircraft is its track bias information ``(Λ_j, η_j)`` about corrections
to the current estimates (Gauss–Newton step), already mapped to the joint parameters: each
secondary channel's range column measures ``ΔR_c + ΔR_j`` (range bias plus this aircraft's
transponder delay for that reply mode, paper 3.2), which is what makes the sensor-level fusion's
range terms correlated across channels (paper 3.3, estimation note 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from estimator.goodness_of_fit import curvature_chi2, serial_correlation_z
from estimator.information import accumulate_group_information, eliminate_segments, inverse_2x2
from estimator.measurement_models import plot_model, report_model
from estimator.problem import MODE_NONE, N_TERMS, Problem
from estimator.types import RadarTerm


RESIDUAL_COLUMNS = (
    "sum_dr2",
    "sum_da2",
    "plots",
    "leverage_r",
    "leverage_a",
    "leverage",
    "chi2",
    "sum_dr",
    "sum_da",
    "sum_along",
    "sum_across",
    "sum_along2",
    "sum_across2",
)
"""Per-channel residual statistics of a pass: Σ dR² (m²), Σ dθ² (deg²), plot count, Σ of the kinematic
fit's leverage on dR² (m²) and on dθ² (deg²) (what the fit removes from E[dR²], E[dθ²]), Σ of the
leverage in χ² units (degrees of freedom used), Σ rᵀ W r; Σ dR (m), Σ dθ (deg), and the plane residual's
along- and across-track components (m, along the segment's velocity and 90° to its left) and their squares.
Residuals are against the segment's fitted trajectory (the fused reference of all sensors of the aircraft)
at the pass's current estimate."""
RS = {name: i for i, name in enumerate(RESIDUAL_COLUMNS)}

TRACK_PASS_ROWS = 250_000
"""Rows (radar plots plus ADS-B/WAM reports) of one batch of :func:`track_pass`: its working memory then stays
near 0.2 GB (radar) to 0.3 GB (with ADS-B/WAM) however many aircraft a pass covers (measured on a day of 2,015
flights: 1.1 GB in one batch for a worker's quarter of the day). Smaller batches cost time in per-batch work."""


def chi2_dof(residual_sums: np.ndarray) -> np.ndarray:
    """(C,) degrees of freedom of the residual χ²: 2 per plot less the kinematic fit's leverage."""
    return 2 * residual_sums[:, RS["plots"]] - residual_sums[:, RS["leverage"]]


def chi2_inflation(residual_sums: np.ndarray) -> np.ndarray:
    """(C,) sqrt(max(1, χ²/dof)) per channel: widens sigmas where residuals exceed the noise model."""
    dof = chi2_dof(residual_sums)
    ratio = np.where(dof > 0, residual_sums[:, RS["chi2"]] / np.maximum(dof, 1.0), 1.0)
    return np.sqrt(np.maximum(ratio, 1.0))


@dataclass
class TrackBlock:
    """Information of one aircraft about corrections to the joint parameters at ``index``."""

    track: int
    index: np.ndarray  # (p,) indices into the joint parameter vector
    info: np.ndarray  # (p, p)
    vector: np.ndarray  # (p,)
    channels: np.ndarray  # (m,) channels of the aircraft, the order of the β blocks
    beta_info: np.ndarray | None = None
    """(6m, 6m) track bias information about β (paper 3.2 state, no prior); only when :func:`track_pass` is
    asked for it (``track_biases``): the stages read ``info``/``vector`` alone, and β's information is three
    quarters of a part's bytes (a day's ADS-B/WAM part: 23 MB with it, 6 MB without)."""
    beta_vector: np.ndarray | None = None
    """(6m,) the information vector of ``beta_info`` (with it)."""


@dataclass
class TrackPart:
    """What :func:`track_pass` returns for one chunk of aircraft (picklable plain data)."""

    blocks: list[TrackBlock]
    segments: np.ndarray  # (S_chunk,) segment ids of the chunk
    segment_velocity: np.ndarray  # (S_chunk, 2) fitted velocity on corrected data
    segment_position: np.ndarray  # (S_chunk, 2) fitted position at the segment's reference time
    residual_sums: np.ndarray  # (C, len(RESIDUAL_COLUMNS)) per-channel residual statistics
    plots: int
    adsb_wam_sums: np.ndarray | None = None  # (2, 3): ADS-B / WAM rows: Σ rᵀWr, degrees of freedom, reports
    segment_gof_z: np.ndarray | None = None  # (S_chunk,) serial-correlation score of the radar residuals
    segment_curvature: np.ndarray | None = None  # (S_chunk,) quadratic-term χ²₂ of the radar residuals


def _inverse_jacobians(J: np.ndarray) -> np.ndarray:
    """(n,2,2) inverses of the plane Jacobians J (n,2,2) = ∂(x,y)/∂(range, azimuth), in closed form."""
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    out = np.empty_like(J)
    out[:, 0, 0] = J[:, 1, 1] / det
    out[:, 1, 1] = J[:, 0, 0] / det
    out[:, 0, 1] = -J[:, 0, 1] / det
    out[:, 1, 0] = -J[:, 1, 0] / det
    return out


def track_pass(
    problem: Problem,
    x: np.ndarray,
    noise: np.ndarray,
    segment_velocity: np.ndarray,
    tracks: np.ndarray,
    kinematic_prior: tuple[float, float] | None = None,
    adsb_wam_noise: np.ndarray | None = None,
    segment_position: np.ndarray | None = None,
    rejected: np.ndarray | None = None,
    max_rows: int | None = None,
    track_biases: bool = False,
) -> TrackPart:
    """One Gauss–Newton pass of the track bias stage over the aircraft ``tracks``.

    ``x`` (P,) current joint estimate, ``noise`` (C,2) channel noise sigmas (range_m, azimuth_deg),
    ``segment_velocity`` (S,2) velocities for the time-bias columns of H_b; ``segment_position`` (S,2) the
    segments' current positions at their reference times, which place each segment's geodesic
    (:mod:`estimator.kinematics`: measurements enter less their geodesic offset; None: lines of the plane).

    ``kinematic_prior = (σ_pos, σ_vel)`` adds the paper's segment initialisation (eq. 5: position of the
    segment's first plot, the segment's rough velocity, C₀₀) as a prior on each segment's kinematics,
    which makes the result identical to the coupled Kalman filter's; the default (None) is the flat
    prior of the batch problem, where only the plots inform the kinematics.

    ``adsb_wam_noise`` (ADS-B noise scale, WAM sigma): when given, the aircraft's ADS-B and WAM reports join
    the same segments with their bias terms (ADS-B time bias, WAM cell X/Y and time bias), so the
    blocks carry the joint information of every sensor of the aircraft.

    ``rejected`` (S,) bool: segments left out (their plots and reports do not enter), e.g. those that failed
    the goodness-of-fit test (:mod:`estimator.goodness_of_fit`).

    ``max_rows``: the aircraft are taken in batches of at most about this many rows (radar plots plus the
    ADS-B/WAM reports that join them; an aircraft is never split, so one with more rows is a batch of its
    own) and the batches' parts merged (:func:`merge_parts`), which bounds the pass's working memory
    (about 0.8 kB a row) whatever the number of aircraft. Every aircraft's block and segment fit is computed
    from the same rows in the same order as in one batch, and the sums are added in the order of one batch,
    so the part is the one-batch part to the bit (for ``tracks`` in ascending order, as :func:`estimator.
    pipeline.track_chunks` gives them; in another order the per-channel sums may differ in the last bits);
    only the segments' goodness-of-fit scores, solved in other batches, may differ in the last bits.
    None: :data:`TRACK_PASS_ROWS`.

    ``track_biases``: each block also carries the aircraft's own track bias information about β before its
    mapping to the joint parameters (``TrackBlock.beta_info``, ``beta_vector``: the paper's 3.2 track state),
    which the stages do not read.
    """
    tracks = np.asarray(tracks, dtype=np.int64)
    with_reports = adsb_wam_noise is not None and problem.adsb_wam is not None and problem.adsb_wam.n > 0
    batches = _row_batches(problem, tracks, with_reports, TRACK_PASS_ROWS if max_rows is None else max_rows)
    if batches is None:
        return _track_pass_batch(
            problem,
            x,
            noise,
            segment_velocity,
            tracks,
            kinematic_prior,
            adsb_wam_noise,
            segment_position,
            rejected,
            track_biases=track_biases,
        )
    # the per-channel sums run on through the batches in the order of one batch (the same bits); the ADS-B/WAM
    # sums are made at the end from every report's terms, in the order of the reports
    residual_sums = np.zeros((problem.index.n_channels, len(RESIDUAL_COLUMNS)))
    report_terms: list[tuple[np.ndarray, ...]] = []
    parts = [
        _track_pass_batch(
            problem,
            x,
            noise,
            segment_velocity,
            batch,
            kinematic_prior,
            adsb_wam_noise,
            segment_position,
            rejected,
            report_rows=rows,
            residual_sums=residual_sums,
            report_terms=report_terms,
            track_biases=track_biases,
        )
        for batch, rows in batches
    ]
    adsb_wam_sums = np.zeros((2, 3))
    if report_terms:
        rows, kind, chi, dof = (np.concatenate(t) for t in zip(*report_terms))
        order = np.argsort(rows, kind="stable")
        kind = kind[order]
        adsb_wam_sums[:, 0] = np.bincount(kind, weights=chi[order], minlength=2)
        adsb_wam_sums[:, 1] = np.bincount(kind, weights=dof[order], minlength=2)
        adsb_wam_sums[:, 2] = np.bincount(kind, minlength=2)
    merged = merge_parts(parts)
    merged.residual_sums, merged.adsb_wam_sums = residual_sums, adsb_wam_sums
    return merged


def _row_batches(
    problem: Problem, tracks: np.ndarray, with_reports: bool, max_rows: int
) -> list[tuple[np.ndarray, np.ndarray | None]] | None:
    """The aircraft ``tracks``, sorted, in consecutive batches of at most ``max_rows`` rows each (an aircraft
    with more is a batch of its own), each with the rows of ``problem.adsb_wam`` of its aircraft (ascending;
    None without reports); None when the aircraft fit in one batch."""
    if tracks.size < 2:
        return None
    rows = np.diff(problem.track_start)[tracks]
    report_track = problem.adsb_wam.track if with_reports and problem.adsb_wam is not None else None
    if report_track is not None:
        rows = rows + np.bincount(report_track[report_track >= 0], minlength=problem.index.n_tracks)[tracks]
    if int(rows.sum()) <= max_rows:
        return None
    order = np.argsort(tracks, kind="stable")
    tracks, rows = tracks[order], rows[order]
    # greedy: a batch ends before the aircraft that would take it past max_rows
    starts, total = [0], 0
    for j, n in enumerate(rows.tolist()):
        if total and total + n > max_rows:
            starts.append(j)
            total = 0
        total += n
    edges = np.r_[starts, tracks.size]
    reports = None
    if report_track is not None:
        reports = np.flatnonzero(np.isin(report_track, tracks))
        reports = reports[np.argsort(report_track[reports], kind="stable")]  # by aircraft, ascending within
        cut = np.searchsorted(report_track[reports], tracks[edges[1:-1]])
        report_edges = np.r_[0, cut, reports.size]
    out = []
    for k in range(edges.size - 1):
        batch = tracks[edges[k] : edges[k + 1]]
        out.append((batch, None if reports is None else np.sort(reports[report_edges[k] : report_edges[k + 1]])))
    return out


def merge_parts(parts: list[TrackPart]) -> TrackPart:
    """One part of the aircraft of ``parts`` (disjoint sets of aircraft): blocks and segments side by side,
    sums added."""
    if len(parts) == 1:
        return parts[0]

    def joined(name: str) -> np.ndarray | None:
        values = [getattr(p, name) for p in parts if p.segments.size]
        if not values or any(v is None for v in values):
            return None
        return np.concatenate(values)

    adsb_wam = [p.adsb_wam_sums for p in parts if p.adsb_wam_sums is not None]
    return TrackPart(
        blocks=[b for p in parts for b in p.blocks],
        segments=np.concatenate([p.segments for p in parts]),
        segment_velocity=np.concatenate([p.segment_velocity for p in parts]),
        segment_position=np.concatenate([p.segment_position for p in parts]),
        residual_sums=np.sum([p.residual_sums for p in parts], axis=0),
        plots=sum(p.plots for p in parts),
        adsb_wam_sums=np.sum(adsb_wam, axis=0) if adsb_wam else None,
        segment_gof_z=joined("segment_gof_z"),
        segment_curvature=joined("segment_curvature"),
    )


def _track_pass_batch(
    problem: Problem,
    x: np.ndarray,
    noise: np.ndarray,
    segment_velocity: np.ndarray,
    tracks: np.ndarray,
    kinematic_prior: tuple[float, float] | None,
    adsb_wam_noise: np.ndarray | None,
    segment_position: np.ndarray | None,
    rejected: np.ndarray | None,
    report_rows: np.ndarray | None = None,
    residual_sums: np.ndarray | None = None,
    report_terms: list[tuple[np.ndarray, ...]] | None = None,
    track_biases: bool = False,
) -> TrackPart:
    """:func:`track_pass` of the aircraft ``tracks`` in one batch; ``report_rows``: the rows of
    ``problem.adsb_wam`` of these aircraft when already known (ascending). Given ``residual_sums`` (C, k), the
    batch's per-channel sums are added to it, plot after plot; given ``report_terms``, the batch's ADS-B/WAM
    reports' (row, kind, χ², degrees of freedom) are appended to it. The part's sums are then not the batch's."""
    into = residual_sums
    idx = problem.index
    C = idx.n_channels
    sel = (
        np.concatenate([np.arange(problem.track_start[j], problem.track_start[j + 1]) for j in tracks])
        if tracks.size
        else np.zeros(0, dtype=np.int64)
    )
    if rejected is not None and rejected.any():
        sel = sel[~rejected[problem.segment[sel]]]
    residual_sums = np.zeros((C, len(RESIDUAL_COLUMNS)))
    adsb_wam_sums = np.zeros((2, 3))

    def put(name: str, weights: np.ndarray | None = None) -> None:
        if into is None:
            residual_sums[:, RS[name]] = np.bincount(ch, weights=weights, minlength=C)
        else:  # in order, onto the sums of the batches before: what one bincount over all of them gives
            np.add.at(into[:, RS[name]], ch, 1.0 if weights is None else weights)

    if sel.size == 0:
        return TrackPart(
            [], np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2)), residual_sums, 0, adsb_wam_sums
        )
    z, R, H, t, J = plot_model(problem, x, noise, segment_velocity, sel, segment_position)
    seg = problem.segment[sel]
    ch = problem.channel[sel]
    W = inverse_2x2(R)
    prior_info = prior_vec = None
    seg_ids = np.unique(seg)
    if kinematic_prior is not None:
        priors = [_segment_prior(problem, sid, sel, seg, z, t, segment_velocity, kinematic_prior) for sid in seg_ids]
        prior_info = np.array([p[0] for p in priors])
        prior_vec = np.array([p[1] for p in priors])
    n_radar = sel.size
    Q = C
    key_all, z_all, W_all, H_all, t_all, seg_all = ch, z, W, H, t, seg
    with_reports = adsb_wam_noise is not None and problem.adsb_wam is not None and problem.adsb_wam.n
    if with_reports and report_rows is not None:
        report_rows = report_rows[np.isin(problem.adsb_wam.segment[report_rows], seg_ids)]
    elif with_reports:
        report_rows = np.flatnonzero(
            np.isin(problem.adsb_wam.track, tracks) & np.isin(problem.adsb_wam.segment, seg_ids)
        )
    else:
        report_rows = np.zeros(0, dtype=np.int64)
    if with_reports:
        Q = C + 1 + idx.n_cells
        if report_rows.size:
            za, Wa, Ha, ta, ka = report_model(
                problem, x, adsb_wam_noise, segment_velocity, report_rows, segment_position
            )
            key_all = np.concatenate([ch, ka])
            z_all, W_all, H_all = np.concatenate([z, za]), np.concatenate([W, Wa]), np.concatenate([H, Ha])
            t_all = np.concatenate([t, ta])
            seg_all = np.concatenate([seg, problem.adsb_wam.segment[report_rows]])
    dt = t_all - problem.segment_tref[seg_all]

    # one group per (segment, slot key); sorted keys keep a segment's groups contiguous
    key = seg_all * Q + key_all
    gkeys, group = np.unique(key, return_inverse=True)
    G, g = accumulate_group_information(group, dt, H_all, W_all, z_all, gkeys.shape[0])
    g_seg, g_key = gkeys // Q, gkeys % Q

    seg_first = np.searchsorted(g_seg, seg_ids)
    seg_last = np.searchsorted(g_seg, seg_ids, side="right")
    # owners = aircraft of the chunk; slot = rank of the key among the aircraft's keys
    g_track = problem.segment_track[g_seg]
    owners, g_owner = np.unique(g_track, return_inverse=True)
    pairs, pair_index = np.unique(g_owner * Q + g_key, return_inverse=True)
    pair_owner, pair_key = pairs // Q, pairs % Q
    first_pair = np.searchsorted(pair_owner, np.arange(owners.size))
    slot_of_pair = np.arange(pairs.size) - first_pair[pair_owner]
    group_slot = slot_of_pair[pair_index]
    n_slots = int(slot_of_pair.max()) + 1
    seg_owner = np.searchsorted(owners, problem.segment_track[seg_ids])
    Lam, eta, s_hat, P_ss = eliminate_segments(
        G, g, seg_first, seg_last, group_slot, seg_owner, owners.size, n_slots, prior_info, prior_vec
    )
    blocks = []
    for o, track in enumerate(owners):
        keys = pair_key[pair_owner == o]
        k = N_TERMS * keys.size
        blocks.append(_track_block(problem, int(track), keys, Lam[o, :k, :k], eta[o, :k], track_biases))

    # residuals at the current estimate (bias corrections zero)
    pos_all = np.searchsorted(seg_ids, seg_all)
    s_p = s_hat[pos_all]
    r_all = z_all - s_p[:, :2] - dt[:, None] * s_p[:, 2:]
    P = P_ss[pos_all]
    APA_all = P[:, :2, :2] + dt[:, None, None] * (P[:, :2, 2:] + P[:, 2:, :2]) + dt[:, None, None] ** 2 * P[:, 2:, 2:]
    chi_all = np.einsum("ni,nij,nj->n", r_all, W_all, r_all)
    lev_all = np.einsum("nij,nji->n", W_all, APA_all)
    r, APA, chi = r_all[:n_radar], APA_all[:n_radar], chi_all[:n_radar]
    gof_z = serial_correlation_z(pos_all[:n_radar], r, W_all[:n_radar], seg_ids.size)
    curvature = curvature_chi2(pos_all[:n_radar], dt[:n_radar], r, W_all[:n_radar], seg_ids.size)
    # radar residuals in range/azimuth; leverage of the kinematic fit: Cov(r) = R − A P Aᵀ
    Jinv = _inverse_jacobians(J)
    d_polar = (Jinv @ r[:, :, None])[:, :, 0]
    lev_polar = Jinv @ APA @ np.transpose(Jinv, (0, 2, 1))
    put("sum_dr2", d_polar[:, 0] ** 2)
    put("sum_da2", d_polar[:, 1] ** 2)
    put("plots")
    put("leverage_r", lev_polar[:, 0, 0])
    put("leverage_a", lev_polar[:, 1, 1])
    put("leverage", lev_all[:n_radar])
    put("chi2", chi)
    heading = s_p[:n_radar, 2:] / np.maximum(np.linalg.norm(s_p[:n_radar, 2:], axis=1), 1e-9)[:, None]
    along = np.einsum("nd,nd->n", r, heading)
    across = heading[:, 0] * r[:, 1] - heading[:, 1] * r[:, 0]
    for name, values in (
        ("sum_dr", d_polar[:, 0]),
        ("sum_da", d_polar[:, 1]),
        ("sum_along", along),
        ("sum_across", across),
        ("sum_along2", along**2),
        ("sum_across2", across**2),
    ):
        put(name, values)
    if report_rows.size and report_terms is not None:
        kind = problem.adsb_wam.kind[report_rows]
        report_terms.append((report_rows, kind, chi_all[n_radar:], 2.0 - lev_all[n_radar:]))
    elif report_rows.size:
        kind = problem.adsb_wam.kind[report_rows]
        adsb_wam_sums[:, 0] = np.bincount(kind, weights=chi_all[n_radar:], minlength=2)
        adsb_wam_sums[:, 1] = np.bincount(kind, weights=2.0 - lev_all[n_radar:], minlength=2)
        adsb_wam_sums[:, 2] = np.bincount(kind, minlength=2)
    return TrackPart(
        blocks=blocks,
        segments=seg_ids,
        segment_velocity=s_hat[:, 2:].copy(),
        segment_position=s_hat[:, :2].copy(),
        residual_sums=residual_sums,
        plots=int(sel.size),
        adsb_wam_sums=adsb_wam_sums,
        segment_gof_z=gof_z,
        segment_curvature=curvature,
    )


def _segment_prior(
    problem: Problem,
    sid: int,
    sel: np.ndarray,
    seg: np.ndarray,
    z: np.ndarray,
    t: np.ndarray,
    segment_velocity: np.ndarray,
    kinematic_prior: tuple[float, float],
):
    """Information of eq. (5)'s initialisation, moved from the first plot's time t₀ to the reference time.

    Prior s(t₀) ~ N(m, C₀₀), m = (z_first, v_seg); with F = F(t_ref − t₀) of eq. (6) it is
    s(t_ref) ~ N(F m, F C₀₀ Fᵀ). Returns (information (4,4), information vector (4,)).
    """
    first = int(np.flatnonzero(seg == sid)[0])
    sp, sv = kinematic_prior
    C00 = np.diag([sp**2, sp**2, sv**2, sv**2])
    T = problem.segment_tref[sid] - t[first]
    F = np.array([[1.0, 0, T, 0], [0, 1.0, 0, T], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    m = F @ np.r_[z[first], segment_velocity[sid]]
    info = np.linalg.inv(F @ C00 @ F.T)
    return info, info @ m


@nb.njit(cache=True)
def _mapped_information(Lb, eb, rows, cols, p):
    """Aᵀ Λ A (p,p) and Aᵀ η (p,) for the 0/1 mapping A (6m × p) with ones at (``rows[e]``, ``cols[e]``).

    Summed entry by entry in a fixed order rather than through BLAS: a product of this size (6m reaches a few
    hundred rows with WAM cells) is split over threads there, and its rounding then depends on the thread
    count, so a track chunk on a worker limited to one thread would not give the one-process numbers to the
    bit. Measured on 190 entries, p = 120: 74 µs against 217 µs for ``A.T @ Lb @ A``."""
    info = np.zeros((p, p))
    vec = np.zeros(p)
    for i in range(rows.size):
        vec[cols[i]] += eb[rows[i]]
        for j in range(rows.size):
            info[cols[i], cols[j]] += Lb[rows[i], rows[j]]
    return info, vec


def _track_block(
    problem: Problem, track: int, keys: np.ndarray, Lb: np.ndarray, eb: np.ndarray, track_biases: bool = False
) -> TrackBlock:
    """Map an aircraft's track bias information (6 columns per slot ``keys``) to the joint parameters.

    Slot keys: a radar channel c < C (β_c = θ_c + e₀·d_{j,mode(c)}: the range column of a secondary
    channel measures range bias plus the aircraft's delay for that reply mode, paper 3.2); C: the
    aircraft's ADS-B time bias (column 5); C+1+k: WAM cell k (columns 0, 1: ΔX, ΔY; column 5: the WAM
    sensor's time bias). With the 0/1 mapping matrix A (6m × p) the joint information is Aᵀ Λ A, Aᵀ η;
    Λ (6m, 6m) and η (6m,) themselves only with ``track_biases`` (copies, not views of the batch's arrays).
    """
    idx = problem.index
    C = idx.n_channels
    entries: list[tuple[int, int]] = []  # (local row, global parameter)
    for i, key in enumerate(int(k) for k in keys):
        base = N_TERMS * i
        if key < C:
            entries += [(base + q, N_TERMS * key + q) for q in range(N_TERMS)]
            mode = int(problem.channel_mode[key])
            if mode != MODE_NONE:
                entries.append((base + RadarTerm.RANGE_BIAS, int(idx.delay(track, mode))))
        elif key == C:
            entries.append((base + RadarTerm.TIME_BIAS, int(idx.adsb_time(track))))
        else:
            k = key - C - 1
            entries += [
                (base + 0, int(idx.cell(k, 0))),
                (base + 1, int(idx.cell(k, 1))),
                (base + RadarTerm.TIME_BIAS, int(idx.wam_time(problem.adsb_wam.cell_sensor[k]))),
            ]
    index = np.array(sorted({gidx for _, gidx in entries}), dtype=np.int64)
    rows = np.array([row for row, _ in entries], dtype=np.int64)
    cols = np.searchsorted(index, np.array([gidx for _, gidx in entries], dtype=np.int64))
    info, vector = _mapped_information(Lb, eb, rows, cols, index.size)
    return TrackBlock(
        track=track,
        index=index,
        info=0.5 * (info + info.T),
        vector=vector,
        channels=np.asarray(keys, dtype=np.int64),
        beta_info=Lb.copy() if track_biases else None,
        beta_vector=eb.copy() if track_biases else None,
    )
