"""Radar track, sensor and target stages against independent references.

- the information-form track pass equals the paper's coupled Kalman filter (and so the dense stacked
  filter) on the same plots, to 1e-9 relative;
- one Gauss–Newton step of the fused sensor/target stage equals a dense joint batch least squares of
  every segment's kinematics, every channel term and every transponder delay with the same priors and
  constraints;
- noise-free data are recovered; unobservable terms are flagged with their prior-sized sigma.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

import estimator
from estimator.filters import TrackMeasurements, run_coupled_filter, full_state
from estimator.pipeline import initial_state, prepare
from estimator.problem import MODE_NONE, N_TERMS
from estimator.sensor_fusion import PRIOR_SIGMA, constraint_matrix, fuse_radar, prior_sigmas
from estimator.track_stage import plot_model, track_pass
from estimator.types import RADAR_TERMS
from simulator import simulate


@pytest.fixture(scope="module")
def small():
    sim = simulate("small", seed=3)
    problem = prepare(sim.recording)
    return sim, problem


def _plot_model(problem, state, sel):
    """Per-plot z (n,2), R (n,2,2), H (n,2,6), corrected times — as the track pass computes them."""
    z, R, H, t, _ = plot_model(problem, state.x, state.noise, state.segment_velocity, sel, state.segment_position)
    return z, R, H, t


def test_weights_and_jacobians_come_from_the_prediction_not_from_the_plot(small):
    """With a track estimate, R and H of a plot are those of its predicted position: moving the plot's
    measured azimuth and range (its noise) by 0.2° and 150 m leaves them unchanged and moves z alone. Without one (the first
    pass) they follow the plot."""
    sim, problem = small
    state = initial_state(problem)
    sel = np.arange(min(problem.n_plots, 400))
    moved = dataclasses.replace(problem, azimuth_deg=problem.azimuth_deg + 0.2, range_m=problem.range_m + 150.0)
    args = (state.x, state.noise, state.segment_velocity, sel)
    z0, R0, H0, _, _ = plot_model(problem, *args, state.segment_position)
    z1, R1, H1, _, _ = plot_model(moved, *args, state.segment_position)
    # equal up to the second-order error of reaching the prediction from the plot (|d|²/R, 1e-6 relative)
    np.testing.assert_allclose(R1, R0, rtol=1e-5, atol=1e-5 * np.abs(R0).max())
    assert np.max(np.abs(H1 - H0) / np.abs(H0).max(axis=(0, 1))) < 1e-5  # per column of eq. 18
    assert np.min(np.linalg.norm(z1 - z0, axis=1)) > 100.0
    _, R2, H2, _, _ = plot_model(problem, *args, None)
    _, R3, H3, _, _ = plot_model(moved, *args, None)
    assert np.max(np.abs(R3 - R2)) > 1e-3 * np.max(np.abs(R2))
    assert np.max(np.abs(H3[:, :, :5] - H2[:, :, :5])) > 1e-3 * np.max(np.abs(H2[:, :, :5]))


def test_track_pass_equals_coupled_kalman_filter(small):
    _, problem = small
    state = initial_state(problem)
    # the aircraft with the most channels and segments
    best = max(
        range(problem.index.n_tracks),
        key=lambda j: (
            np.unique(problem.channel[problem.track == j]).size,
            np.unique(problem.segment[problem.track == j]).size,
        ),
    )
    sel = np.arange(problem.track_start[best], problem.track_start[best + 1])
    assert np.unique(problem.segment[sel]).size >= 2 and np.unique(problem.channel[sel]).size >= 2
    z, R, H, t = _plot_model(problem, state, sel)
    seg_local = np.unique(problem.segment[sel], return_inverse=True)[1]
    vel = state.segment_velocity[np.unique(problem.segment[sel])]
    tm = TrackMeasurements(
        t=t,
        z=z,
        R=R,
        key=problem.channel[sel].astype(object),
        H_b=H,
        sizes=np.full(sel.size, N_TERMS),
        segment=seg_local,
        segment_velocity=vel,
    )
    sigma_pos, sigma_vel = 500.0, 50.0
    priors = {int(c): np.diag(PRIOR_SIGMA**2) for c in np.unique(problem.channel[sel])}
    kf = run_coupled_filter(tm, None, sigma_pos, sigma_vel, priors)
    x_kf, P_kf, keys = full_state(kf)

    part = track_pass(
        problem,
        state.x,
        state.noise,
        state.segment_velocity,
        np.array([best]),
        kinematic_prior=(sigma_pos, sigma_vel),
        segment_position=state.segment_position,
        track_biases=True,
    )
    (blk,) = part.blocks
    prior_info = np.diag(np.tile(PRIOR_SIGMA**-2, blk.channels.size))
    P_info = np.linalg.inv(blk.beta_info + prior_info)
    b_info = P_info @ blk.beta_vector
    # reorder the filter's bias blocks (order of first appearance) to the block's channel order
    order = np.concatenate([4 + N_TERMS * keys.index(int(c)) + np.arange(N_TERMS) for c in blk.channels])
    b_kf, Pb_kf = x_kf[order], P_kf[np.ix_(order, order)]
    sig = np.sqrt(np.diag(Pb_kf))
    np.testing.assert_array_less(np.abs(b_info - b_kf) / sig, 1e-9)
    np.testing.assert_array_less(np.abs(P_info - Pb_kf) / np.outer(sig, sig), 1e-9)


def _dense_batch_step(problem, state):
    """Dense joint least squares over [all segment kinematics; joint radar parameters] from ``state``.

    Independent of the information-form code path: one big Jacobian, priors as pseudo-rows, the
    conventions by null-space projection (scipy.linalg.null_space).
    """
    idx = problem.index
    n = problem.n_plots
    sel = np.arange(n)
    z, R, H, t = _plot_model(problem, state, sel)
    S = problem.segment_track.shape[0]
    nk = 4 * S
    Pn = nk + idx.size
    Jrows = np.zeros((2 * n, Pn))
    seg = problem.segment
    dt = t - problem.segment_tref[seg]
    k = np.arange(n)
    for r in range(2):
        Jrows[2 * k + r, 4 * seg + r] = 1.0
        Jrows[2 * k + r, 4 * seg + 2 + r] = dt
    for r in range(2):
        for q in range(N_TERMS):
            Jrows[2 * k + r, nk + N_TERMS * problem.channel + q] = H[:, r, q]
    mode = problem.channel_mode[problem.channel]
    sec = mode != MODE_NONE
    for r in range(2):
        Jrows[2 * k[sec] + r, nk + idx.delay(problem.track[sec], mode[sec])] = H[sec, r, 0]
    L = np.linalg.cholesky(np.linalg.inv(R))  # whitening: W = L Lᵀ
    Lt = np.transpose(L, (0, 2, 1))
    Jw = (Lt @ Jrows.reshape(n, 2, Pn)).reshape(2 * n, Pn)
    zw = (Lt @ z[:, :, None]).reshape(2 * n)
    # parameters carried by data; prior pseudo-rows (correction space: prior on x + δ)
    used = np.abs(Jw).sum(axis=0) > 0
    psig = np.r_[np.full(nk, np.inf), prior_sigmas(problem)]
    xcur = np.r_[np.zeros(nk), state.x]
    prior_rows = np.isfinite(psig) & used
    A = np.vstack([Jw[:, used], np.diag(1.0 / psig[used])[prior_rows[used]]])
    b = np.r_[zw, (-xcur / np.where(np.isfinite(psig), psig, 1.0))[prior_rows]]
    Cfull = np.zeros((0, Pn))
    active = np.zeros(idx.size, dtype=bool)
    active[used[nk:]] = True
    Cc = constraint_matrix(problem, active)
    Cfull = np.hstack([np.zeros((Cc.shape[0], nk)), Cc])[:, used]
    N = scipy.linalg.null_space(Cfull)
    u, *_ = np.linalg.lstsq(A @ N, b, rcond=None)
    delta = N @ u
    cov = N @ np.linalg.inv((A @ N).T @ (A @ N)) @ N.T
    out = np.zeros(Pn)
    out[used] = delta
    sd = np.full(Pn, np.nan)
    sd[used] = np.sqrt(np.maximum(np.diag(cov), 0))
    return out[nk:], sd[nk:], used[nk:]


def test_fused_step_equals_dense_joint_batch(small):
    _, problem = small
    state = initial_state(problem)
    parts = [
        track_pass(
            problem, state.x, state.noise, state.segment_velocity, chunk, segment_position=state.segment_position
        )
        for chunk in estimator.track_chunks(problem, 3)
    ]
    fused = fuse_radar(problem, state.x, parts)
    step_ref, sd_ref, used = _dense_batch_step(problem, state)
    np.testing.assert_array_equal(fused.active, used)
    a = fused.active
    scale = fused.sigma[a]
    np.testing.assert_array_less(np.abs(fused.step[a] - step_ref[a]) / scale, 1e-6)
    np.testing.assert_allclose(fused.sigma[a], sd_ref[a], rtol=1e-6)


def test_chunking_does_not_change_the_result(small):
    sim, _ = small
    one = estimator.estimate(sim.recording, n_chunks=1)
    three = estimator.estimate(sim.recording, n_chunks=3)
    for a, b in zip(one.sensors, three.sensors):
        for name in RADAR_TERMS:
            assert a.terms[name].estimate == pytest.approx(
                b.terms[name].estimate, rel=1e-9, abs=1e-9 * a.terms[name].sigma
            )
            assert a.terms[name].sigma == pytest.approx(b.terms[name].sigma, rel=1e-9)


def test_noise_free_plots_recover_the_true_biases():
    sim = simulate("small", seed=5, noise=False)
    truth = sim.truth.to_dict()
    report = estimator.estimate(sim.recording, {"estimate_noise": False, "iterations": 4})
    tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    z = []
    for ch in report.sensors:
        for name in RADAR_TERMS:
            term = ch.terms[name]
            err = term.estimate - tv[(ch.sensor, ch.channel)][name]
            # what is left is systematic (flight-level quantisation, turn onsets inside a segment's
            # tolerance): small against the noise-driven sigma
            assert abs(err) < 0.35 * term.sigma, (ch.sensor, ch.channel, name, err, term.sigma)
            z.append(err / term.sigma)
    assert np.sqrt(np.mean(np.square(z))) < 0.15
    tt = {t["target"]: t for t in truth["targets"]}
    sigma_tr = estimator.EstimationOptions().transponder_delay_sigma_m
    for tg in report.targets:
        for name, term in tg.terms.items():
            if term.observable:
                true = tt[tg.target][name]
                # the delay prior N(0, σ_tr²) shrinks the estimate towards zero by about σ²/σ_tr²
                shrinkage = term.sigma**2 / sigma_tr**2 * abs(true)
                assert abs(term.estimate - true) < shrinkage + 0.2 * term.sigma, (tg.target, name)


def test_single_radar_channel_flags_rotation_and_time_as_unobservable():
    sim = simulate("small", seed=2)
    rec = sim.recording
    keep = (rec.radar.sensor == "RA") & (rec.radar.channel == "ssr")
    setup = rec.setup
    import dataclasses

    ra = dataclasses.replace(setup.radar("RA"), channels=("ssr",))
    rec1 = dataclasses.replace(rec, radar=rec.radar.take(keep), setup=dataclasses.replace(setup, radars=(ra,)))
    report = estimator.estimate(rec1)
    (ch,) = report.sensors
    truth = sim.truth.to_dict()
    true = next(s for s in truth["sensors"] if s["sensor"] == "RA" and s["channel"] == "ssr")
    # a rotation about the only radar maps straight tracks onto straight tracks: azimuth bias unobservable
    az = ch.terms["azimuth_bias_deg"]
    assert not az.observable
    assert az.sigma > 0.1  # degrees: nothing like the milli-degree sigmas of a multi-radar solution
    assert abs(az.estimate - true["azimuth_bias_deg"]) < 3 * az.sigma
    # a single channel's time bias is fixed by the convention (mean radar time bias zero), not by data
    assert not ch.terms["time_bias_s"].observable
    for name in RADAR_TERMS:
        term = ch.terms[name]
        if term.observable:  # whatever is reported as observable must be honest
            assert abs(term.estimate - true[name]) < 4 * term.sigma, name


def test_single_aircraft_leaves_the_absolute_terms_to_the_conventions():
    sim = simulate("small", seed=4)
    rec = sim.recording
    label = rec.radar.track[0]
    import dataclasses

    rec1 = dataclasses.replace(rec, radar=rec.radar.take(rec.radar.track == label))
    report = estimator.estimate(rec1)
    truth = sim.truth.to_dict()
    tv = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    flagged = 0
    for ch in report.sensors:
        if ch.targets == 0:
            continue
        for name in RADAR_TERMS:
            term = ch.terms[name]
            flagged += not term.observable
            assert abs(term.estimate - tv[(ch.sensor, ch.channel)][name]) < 4.5 * max(term.sigma, 1e-12) or (
                term.sigma == 0.0 and not term.observable
            ), (ch.sensor, ch.channel, name)
    assert flagged > 0
