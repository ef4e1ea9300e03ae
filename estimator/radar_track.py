"""Radar track bias estimation (paper section 3.2) in information form.

For each aircraft, every plot is corrected with the current bias estimates, re-projected on the
system plane (f_Radar, eq. 2), and enters the batch least squares of its constant-velocity segment
with the bias projection H_b of eq. (18) evaluated at the segment's velocity (estimation note 7).
What one pass returns per aircraft is its track bias information ``(Λ_j, η_j)`` about corrections
to the current estimates (Gauss–Newton step), already mapped to the joint parameters: each
secondary channel's range column measures ``ΔR_c + ΔR_j`` (range bias plus this aircraft's
transponder delay for that reply mode, paper 3.2), which is what makes the sensor-level fusion's
range terms correlated across channels (paper 3.3, estimation note 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import geodesy
from estimator.information import accumulate_group_information, eliminate_segments, inverse_2x2, KIN
from estimator.problem import MODE_NONE, N_TERMS, RadarProblem


RESIDUAL_COLUMNS = ("sum_dr2", "sum_da2", "plots", "leverage_r", "leverage_a", "leverage", "chi2")
"""Per-channel residual statistics of a pass: Σ dR² (m²), Σ dθ² (deg²), plot count, Σ of the kinematic
fit's leverage on dR² (m²) and on dθ² (deg²) (what the fit removes from E[dR²], E[dθ²]), Σ of the
leverage in χ² units (degrees of freedom used), Σ rᵀ W r."""
RS = {name: i for i, name in enumerate(RESIDUAL_COLUMNS)}


@dataclass
class TrackBlock:
    """Information of one aircraft about corrections to the joint parameters at ``index``."""

    track: int
    index: np.ndarray   # (p,) indices into the joint parameter vector
    info: np.ndarray    # (p, p)
    vector: np.ndarray  # (p,)
    channels: np.ndarray     # (m,) channels of the aircraft, the order of the β blocks
    beta_info: np.ndarray    # (6m, 6m) track bias information about β (paper 3.2 state, no prior)
    beta_vector: np.ndarray  # (6m,)


@dataclass
class TrackPart:
    """What :func:`track_pass` returns for one chunk of aircraft (picklable plain data)."""

    blocks: list[TrackBlock]
    segments: np.ndarray          # (S_chunk,) segment ids of the chunk
    segment_velocity: np.ndarray  # (S_chunk, 2) fitted velocity on corrected data
    residual_sums: np.ndarray     # (C, len(RESIDUAL_COLUMNS)) per-channel residual statistics
    plots: int


def corrected_measurements(problem: RadarProblem, x: np.ndarray, sel: np.ndarray):
    """Plots ``sel`` corrected with the current estimate ``x`` of the joint parameters.

    Inverts the error model of recording.md: range = (1+K)·R + ΔR + ΔR_j, azimuth = θ + Δθ +
    Δθ₁ sin θ + Δθ₂ cos θ, time = t + Δt. Returns (range_m, azimuth_deg, time), each (n,).
    """
    idx = problem.index
    c = problem.channel[sel]
    theta = x[: N_TERMS * idx.n_channels].reshape(idx.n_channels, N_TERMS)[c]
    mode = problem.channel_mode[c]
    delay = np.where(mode != MODE_NONE, x[idx.delay(problem.track[sel], np.maximum(mode, 0))], 0.0)
    rng = (problem.range_m[sel] - theta[:, 0] - delay) / (1.0 + theta[:, 1])
    az = problem.azimuth_deg[sel]
    a = az - theta[:, 2]
    for _ in range(2):  # fixed point for the eccentricity terms, which depend on the ideal azimuth
        ar = np.radians(a)
        a = az - theta[:, 2] - theta[:, 3] * np.sin(ar) - theta[:, 4] * np.cos(ar)
    t = problem.time[sel] - theta[:, 5]
    return rng, np.mod(a, 360.0), t


def project_plots(problem: RadarProblem, sel: np.ndarray, rng: np.ndarray, az: np.ndarray):
    """Plane positions (n,2) and Jacobians d(x,y)/d(range, azimuth) (n,2,2) of plots ``sel``."""
    xy = np.empty((rng.shape[0], 2))
    J = np.empty((rng.shape[0], 2, 2))
    radar = problem.channel_radar[problem.channel[sel]]
    h = problem.height_m[sel]
    for r, geom in enumerate(problem.geometries):
        m = radar == r
        if m.any():
            xy[m], J[m] = geom.project(rng[m], az[m], h[m])
    return xy, J


def plot_model(problem: RadarProblem, x: np.ndarray, noise: np.ndarray, segment_velocity: np.ndarray,
               sel: np.ndarray):
    """The linearised measurement model of plots ``sel`` at the estimate ``x``.

    Returns z (n,2) corrected plots on the plane (eq. 2), R (n,2,2) their covariance (G_R diag(σ²) G_Rᵀ),
    H (n,2,6) the bias projection of eq. (18) with the segment velocities, t (n,) corrected times, and
    J (n,2,2) = ∂(x,y)/∂(range, azimuth).
    """
    rng, az, t = corrected_measurements(problem, x, sel)
    z, J = project_plots(problem, sel, rng, az)
    ch = problem.channel[sel]
    H = geodesy.track_bias_jacobian(J, rng, az, segment_velocity[problem.segment[sel]])
    R = geodesy.measurement_covariance(J, noise[ch, 0], noise[ch, 1])
    return z, R, H, t, J


def track_pass(problem: RadarProblem, x: np.ndarray, noise: np.ndarray, segment_velocity: np.ndarray,
               tracks: np.ndarray, kinematic_prior: tuple[float, float] | None = None) -> TrackPart:
    """One Gauss–Newton pass of the track bias stage over the aircraft ``tracks``.

    ``x`` (P,) current joint estimate, ``noise`` (C,2) channel noise sigmas (range_m, azimuth_deg),
    ``segment_velocity`` (S,2) velocities for the time-bias columns of H_b.

    ``kinematic_prior = (σ_pos, σ_vel)`` adds the paper's segment initialisation (eq. 5: position of the
    segment's first plot, the segment's rough velocity, C₀₀) as a prior on each segment's kinematics,
    which makes the result identical to the coupled Kalman filter's; the default (None) is the flat
    prior of the batch problem, where only the plots inform the kinematics.
    """
    tracks = np.asarray(tracks, dtype=np.int64)
    C = problem.index.n_channels
    sel = np.concatenate([np.arange(problem.track_start[j], problem.track_start[j + 1]) for j in tracks]) \
        if tracks.size else np.zeros(0, dtype=np.int64)
    residual_sums = np.zeros((C, len(RESIDUAL_COLUMNS)))
    if sel.size == 0:
        return TrackPart([], np.zeros(0, dtype=np.int64), np.zeros((0, 2)), residual_sums, 0)
    z, R, H, t, J = plot_model(problem, x, noise, segment_velocity, sel)
    seg = problem.segment[sel]
    ch = problem.channel[sel]
    W = inverse_2x2(R)
    dt = t - problem.segment_tref[seg]

    # one group per (segment, channel); sorted keys keep a segment's groups contiguous
    key = seg * C + ch
    gkeys, group = np.unique(key, return_inverse=True)
    G, g = accumulate_group_information(group, dt, H, W, z, gkeys.shape[0])
    g_seg, g_ch = gkeys // C, gkeys % C

    seg_ids = np.unique(seg)
    seg_first = np.searchsorted(g_seg, seg_ids)
    seg_last = np.searchsorted(g_seg, seg_ids, side="right")
    # owners = aircraft of the chunk; slot = rank of the channel among the aircraft's channels
    g_track = problem.segment_track[g_seg]
    owners, g_owner = np.unique(g_track, return_inverse=True)
    pairs, pair_index = np.unique(g_owner * C + g_ch, return_inverse=True)
    pair_owner, pair_ch = pairs // C, pairs % C
    first_pair = np.searchsorted(pair_owner, np.arange(owners.size))
    slot_of_pair = np.arange(pairs.size) - first_pair[pair_owner]
    group_slot = slot_of_pair[pair_index]
    n_slots = int(slot_of_pair.max()) + 1
    seg_owner = np.searchsorted(owners, problem.segment_track[seg_ids])
    prior_info = prior_vec = None
    if kinematic_prior is not None:
        priors = [_segment_prior(problem, sid, sel, seg, z, t, segment_velocity, kinematic_prior) for sid in seg_ids]
        prior_info = np.array([p[0] for p in priors])
        prior_vec = np.array([p[1] for p in priors])
    Lam, eta, s_hat, P_ss = eliminate_segments(G, g, seg_first, seg_last, group_slot, seg_owner, owners.size,
                                               n_slots, prior_info, prior_vec)
    blocks = []
    for o, track in enumerate(owners):
        chans = pair_ch[pair_owner == o]
        k = N_TERMS * chans.size
        blocks.append(_track_block(problem, int(track), chans, Lam[o, :k, :k], eta[o, :k]))

    # residuals at the current estimate (bias corrections zero), converted to range/azimuth
    pos = np.searchsorted(seg_ids, seg)
    s_p = s_hat[pos]
    r = z - s_p[:, :2] - dt[:, None] * s_p[:, 2:]
    Jinv = np.linalg.inv(J)
    d_polar = (Jinv @ r[:, :, None])[:, :, 0]
    # leverage of the kinematic fit: Cov(r) = R − A P Aᵀ with A = [I, dt I], P = I_ss⁻¹ of the segment
    P = P_ss[pos]
    APA = (P[:, :2, :2] + dt[:, None, None] * (P[:, :2, 2:] + P[:, 2:, :2])
           + dt[:, None, None] ** 2 * P[:, 2:, 2:])
    lev_polar = Jinv @ APA @ np.transpose(Jinv, (0, 2, 1))
    chi = np.einsum("ni,nij,nj->n", r, W, r)
    residual_sums[:, RS["sum_dr2"]] = np.bincount(ch, weights=d_polar[:, 0] ** 2, minlength=C)
    residual_sums[:, RS["sum_da2"]] = np.bincount(ch, weights=d_polar[:, 1] ** 2, minlength=C)
    residual_sums[:, RS["plots"]] = np.bincount(ch, minlength=C)
    residual_sums[:, RS["leverage_r"]] = np.bincount(ch, weights=lev_polar[:, 0, 0], minlength=C)
    residual_sums[:, RS["leverage_a"]] = np.bincount(ch, weights=lev_polar[:, 1, 1], minlength=C)
    residual_sums[:, RS["leverage"]] = np.bincount(ch, weights=np.einsum("nij,nji->n", W, APA), minlength=C)
    residual_sums[:, RS["chi2"]] = np.bincount(ch, weights=chi, minlength=C)
    return TrackPart(blocks=blocks, segments=seg_ids, segment_velocity=s_hat[:, 2:].copy(),
                     residual_sums=residual_sums, plots=int(sel.size))


def _segment_prior(problem: RadarProblem, sid: int, sel: np.ndarray, seg: np.ndarray, z: np.ndarray,
                   t: np.ndarray, segment_velocity: np.ndarray, kinematic_prior: tuple[float, float]):
    """Information of eq. (5)'s initialisation, moved from the first plot's time t₀ to the reference time.

    Prior s(t₀) ~ N(m, C₀₀), m = (z_first, v_seg); with F = F(t_ref − t₀) of eq. (6) it is
    s(t_ref) ~ N(F m, F C₀₀ Fᵀ). Returns (information (4,4), information vector (4,)).
    """
    first = int(np.flatnonzero(seg == sid)[0])
    sp, sv = kinematic_prior
    C00 = np.diag([sp ** 2, sp ** 2, sv ** 2, sv ** 2])
    T = problem.segment_tref[sid] - t[first]
    F = np.array([[1.0, 0, T, 0], [0, 1.0, 0, T], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    m = F @ np.r_[z[first], segment_velocity[sid]]
    info = np.linalg.inv(F @ C00 @ F.T)
    return info, info @ m


def _track_block(problem: RadarProblem, track: int, chans: np.ndarray, Lb: np.ndarray, eb: np.ndarray) -> TrackBlock:
    """Map an aircraft's track bias information β_c (6 per channel ``chans``) to the joint parameters.

    β_c = θ_c + e₀·d_{j,mode(c)}: the range column of a secondary channel measures range bias plus
    the aircraft's delay for that reply mode (paper 3.2). With the mapping matrix A (6m × p),
    the joint information is Aᵀ Λ_β A and Aᵀ η_β.
    """
    m = len(chans)
    modes = sorted({int(problem.channel_mode[c]) for c in chans if problem.channel_mode[c] != MODE_NONE})
    p = N_TERMS * m + len(modes)
    A = np.zeros((N_TERMS * m, p))
    A[:, :N_TERMS * m] = np.eye(N_TERMS * m)
    for i, c in enumerate(chans):
        mode = int(problem.channel_mode[c])
        if mode != MODE_NONE:
            A[N_TERMS * i, N_TERMS * m + modes.index(mode)] = 1.0
    index = np.concatenate([problem.index.theta(c) for c in chans]
                           + [np.array([problem.index.delay(track, mode) for mode in modes], dtype=np.int64)])
    info = A.T @ Lb @ A
    return TrackBlock(track=track, index=index.astype(np.int64), info=0.5 * (info + info.T), vector=A.T @ eb,
                      channels=np.asarray(chans, dtype=np.int64), beta_info=Lb, beta_vector=eb)
