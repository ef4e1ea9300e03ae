"""Tests of estimator.filters: the paper's rearranged track bias filter (section 3.1, eqs. 5-17) against a
dense stacked Kalman filter and the batch information-form least squares, plus Monte Carlo consistency.

Agreement metric ("relative 1e-9"): for covariances ``|P1_ij - P2_ij| <= tol * sqrt(P2_ii P2_jj)`` (relative
to the natural scale of each entry, so that near-zero cross terms are judged against the sigmas), for
estimates ``|x1_i - x2_i| <= tol * max(|x2_i|, sqrt(P2_ii))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator import filters as flt
from estimator.filters import (
    H_POS,
    CoupledState,
    CoupledTrackFilter,
    DenseStackedFilter,
    TrackMeasurements,
    add_sensor,
    batch_information_solution,
    full_state,
    initial_state,
    predict,
    run_coupled_filter,
    run_dense_filter,
    sensor_order,
    start_segment,
    update,
)

TOL = 1e-9
SIGMA_POS = 500.0  # m
SIGMA_VEL = 30.0  # m/s
RADAR_PRIOR = np.diag([100.0, 1e-3, 2e-3, 2e-3, 2e-3, 2.0]) ** 2  # range m, gain, az/ecc rad, time s
ADSB_PRIOR = np.array([[1.0]])  # time bias s
SITES = {"R1/ssr": np.array([-40e3, 10e3]), "R2/psr": np.array([30e3, -50e3])}


# ----------------------------------------------------------------------------------------------
# Scenario
# ----------------------------------------------------------------------------------------------


def radar_columns(p: np.ndarray, site: np.ndarray) -> np.ndarray:
    """First five columns of eq. (18) on a flat plane: [∂/∂ΔR, ∂/∂K, ∂/∂Δθ, ∂/∂Δθ1, ∂/∂Δθ2], (2, 5), angles rad."""
    d = p - site
    rho = float(np.hypot(*d))
    u = d / rho
    theta = math.atan2(d[0], d[1])  # azimuth from north, clockwise
    dth = rho * np.array([math.cos(theta), -math.sin(theta)])
    return np.column_stack([u, rho * u, dth, dth * math.sin(theta), dth * math.cos(theta)])


def random_R(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, np.pi)
    Q = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return Q @ np.diag(rng.uniform(20.0, 80.0, 2) ** 2) @ Q.T


def scenario(seed: int = 1):
    """Three segments; R1 (6 terms) from the start, A1 (1) mid segment 0, R2 (6) mid segment 1, A2 (1) in
    segment 2; a measurement without bias terms mid segment 1 and another as the first of segment 2.

    Returns records (t, z, R, key, H_b array) and (t, z, R, key, H_b callable), segment (n,),
    segment_velocity (3, 2), the true biases and priors.
    """
    rng = np.random.default_rng(seed)
    priors = {"R1/ssr": RADAR_PRIOR, "A1": ADSB_PRIOR, "R2/psr": RADAR_PRIOR, "A2": ADSB_PRIOR}
    true_bias = {k: 0.5 * np.sqrt(np.diag(c)) * rng.standard_normal(c.shape[0]) for k, c in priors.items()}
    segs = [  # start position, velocity, schedule of sensors
        (np.array([5e3, 20e3]), np.array([180.0, -60.0]), ["R1/ssr"] * 8 + ["A1", "R1/ssr"] * 8),
        (
            np.array([15e3, 12e3]),
            np.array([-40.0, -210.0]),
            ["R1/ssr", "A1"] * 2 + [None] + ["A1", "R1/ssr"] * 2 + ["R1/ssr", "R2/psr", "A1"] * 7,
        ),
        (np.array([9e3, -5e3]), np.array([150.0, 120.0]), [None, "A2"] + ["R2/psr", "A2", "R1/ssr"] * 6),
    ]
    fixed, calls, segment, seg_vel = [], [], [], []
    t = 0.0
    for s, (p0, v, sched) in enumerate(segs):
        seg_vel.append(v + rng.normal(0.0, 8.0, 2))  # rough monosensor velocity
        t0 = t
        for key in sched:
            p = p0 + v * (t - t0)
            R = random_R(rng)
            z = p + rng.multivariate_normal(np.zeros(2), R)
            if key is None:
                Hf = Hc = None
            elif key.startswith("R"):
                cols = radar_columns(p, SITES[key])
                Hf = np.column_stack([cols, -v])
                Hc = lambda e0, cols=cols: np.column_stack([cols, -e0[2:4]])
            else:
                Hf = -v[:, None]
                Hc = lambda e0: -e0[2:4, None]
            if key is not None:
                z = z + Hf @ true_bias[key]
            fixed.append((t, z, R, key, Hf))
            calls.append((t, z, R, key, Hc))
            segment.append(s)
            t += rng.uniform(1.0, 4.0)
        t += 40.0  # manoeuvre between segments
    return fixed, calls, np.array(segment), np.array(seg_vel), true_bias, priors


def relative_differences(x1, P1, x2, P2) -> tuple[float, float]:
    sd = np.sqrt(np.diag(P2))
    dP = float(np.max(np.abs(P1 - P2) / np.outer(sd, sd)))
    dx = float(np.max(np.abs(x1 - x2) / np.maximum(np.abs(x2), sd)))
    return dx, dP


def assert_same(x1, P1, x2, P2, tol=TOL):
    dx, dP = relative_differences(x1, P1, x2, P2)
    assert dx <= tol and dP <= tol, f"estimate rel diff {dx:.2e}, covariance rel diff {dP:.2e} (tol {tol:.0e})"


# ----------------------------------------------------------------------------------------------
# Structure (eq. 5, Figures 2 and 3)
# ----------------------------------------------------------------------------------------------


def check_layout(state: CoupledState) -> None:
    N = state.n_blocks
    assert len(state.covariance) == N and len(state.keys) == N - 1
    for i in range(N):
        assert len(state.covariance[i]) == N - i
        for j in range(i, N):
            assert state.covariance[i][j - i].shape == (state.estimate[i].shape[0], state.estimate[j].shape[0])


def test_start_segment_and_add_sensor_follow_eq5_and_figure3():
    s = initial_state()
    s = start_segment(s, 10.0, [1.0, 2.0], [3.0, 4.0], SIGMA_POS, SIGMA_VEL)
    np.testing.assert_array_equal(s.estimate[0], [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(s.covariance[0][0], np.diag([SIGMA_POS**2] * 2 + [SIGMA_VEL**2] * 2))
    s = add_sensor(s, "R", RADAR_PRIOR)
    s = add_sensor(s, "A", ADSB_PRIOR)
    check_layout(s)
    assert s.keys == ("R", "A") and [e.shape[0] for e in s.estimate] == [4, 6, 1]
    np.testing.assert_array_equal(s.covariance[1][0], RADAR_PRIOR)
    np.testing.assert_array_equal(s.covariance[2][0], ADSB_PRIOR)
    for row in s.covariance:
        for c in row[1:]:
            assert not np.any(c)
    # Filter some data so that every block is non-zero, then start a new segment.
    rng = np.random.default_rng(3)
    for k in range(12):
        key = "R" if k % 3 else "A"
        m = 6 if key == "R" else 1
        s = update(s, 10.0 + k, rng.normal(0, 50, 2), random_R(rng), key, rng.normal(0, 1, (2, m)))
    check_layout(s)
    before = s
    s = start_segment(s, 100.0, [7.0, 8.0], [9.0, 10.0], 200.0, 20.0)
    np.testing.assert_array_equal(s.estimate[0], [7.0, 8.0, 9.0, 10.0])
    np.testing.assert_array_equal(s.covariance[0][0], np.diag([200.0**2] * 2 + [20.0**2] * 2))
    assert all(not np.any(c) for c in s.covariance[0][1:])
    for i in range(1, s.n_blocks):  # biases and their covariances kept
        np.testing.assert_array_equal(s.estimate[i], before.estimate[i])
        for j in range(len(s.covariance[i])):
            np.testing.assert_array_equal(s.covariance[i][j], before.covariance[i][j])
    assert s.t == 100.0 and s.n_segments == before.n_segments + 1


def test_prediction_eqs_6_to_9_equal_dense_transition():
    fixed, _, segment, seg_vel, _, priors = scenario(2)
    state = run_coupled_filter(fixed[:40], (segment[:40], seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    x, P, _ = full_state(state)
    T = 7.25
    Phi = np.eye(x.shape[0])
    Phi[0, 2] = Phi[1, 3] = T
    xp, Pp, _ = full_state(predict(state, state.t + T))
    np.testing.assert_allclose(xp, Phi @ x, rtol=1e-14, atol=0)
    assert_same(xp, Pp, Phi @ x, Phi @ P @ Phi.T, tol=1e-13)


def test_cross_covariances_eqs_13_14_are_blocks_of_H_P():
    """B[i] = (H P)[:, block i] and BT[i] = B[i]^T, for a sensor n with blocks both before and after it."""
    fixed, _, segment, seg_vel, _, priors = scenario(3)
    state = run_coupled_filter(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    x, P, keys = full_state(state)
    sizes = [e.shape[0] for e in state.estimate]
    off = np.concatenate([[0], np.cumsum(sizes)])
    rng = np.random.default_rng(0)
    for key in ("A1", "R2/psr", None):
        n = state.block(key) if key is not None else None
        Hb = rng.normal(size=(2, sizes[n])) if n is not None else None
        H = np.zeros((2, x.shape[0]))
        H[:, :4] = H_POS
        if n is not None:
            H[:, off[n] : off[n + 1]] = Hb
        B, BT = flt.cross_covariances(state.covariance, n, Hb)
        HP = H @ P
        for i in range(state.n_blocks):
            np.testing.assert_allclose(B[i], HP[:, off[i] : off[i + 1]], rtol=1e-13, atol=1e-13 * np.abs(HP).max())
            np.testing.assert_allclose(BT[i], B[i].T, rtol=1e-13, atol=1e-13 * np.abs(HP).max())
        S = flt.residual_covariance(state.covariance, n, Hb, np.eye(2))
        np.testing.assert_allclose(S, H @ P @ H.T + np.eye(2), rtol=1e-13)


def test_first_update_matches_closed_form_without_bias():
    """Start + one bias-free measurement at t0: position = information-weighted mean of z0 and z, velocity kept."""
    z0, v, z = np.array([100.0, -50.0]), np.array([20.0, 5.0]), np.array([130.0, -20.0])
    R = np.array([[900.0, 300.0], [300.0, 1600.0]])
    s = start_segment(initial_state(), 0.0, z0, v, SIGMA_POS, SIGMA_VEL)
    s = update(s, 0.0, z, R, None, None)
    C = SIGMA_POS**2 * np.eye(2)
    P_pos = np.linalg.inv(np.linalg.inv(C) + np.linalg.inv(R))
    x_pos = P_pos @ (np.linalg.solve(C, z0) + np.linalg.solve(R, z))
    np.testing.assert_allclose(s.estimate[0][:2], x_pos, rtol=1e-12)
    np.testing.assert_allclose(s.estimate[0][2:], v, rtol=1e-15)
    np.testing.assert_allclose(s.covariance[0][0][:2, :2], P_pos, rtol=1e-11)
    np.testing.assert_allclose(s.covariance[0][0][2:, 2:], SIGMA_VEL**2 * np.eye(2), rtol=1e-15)


# ----------------------------------------------------------------------------------------------
# Equivalence with the independent references
# ----------------------------------------------------------------------------------------------


def test_coupled_equals_dense_after_every_measurement():
    fixed, _, segment, seg_vel, _, priors = scenario(4)
    state = initial_state()
    dense = DenseStackedFilter()
    worst = 0.0
    for k, (t, z, R, key, Hb) in enumerate(fixed):
        if k == 0 or segment[k] != segment[k - 1]:
            state = start_segment(state, t, z, seg_vel[segment[k]], SIGMA_POS, SIGMA_VEL)
            dense.start_segment(t, z, seg_vel[segment[k]], SIGMA_POS, SIGMA_VEL)
        prior = priors.get(key)
        state = update(state, t, z, R, key, Hb, prior)
        dense.update(t, z, R, key, Hb, prior)
        check_layout(state)
        x, P, keys = full_state(state)
        assert keys == tuple(dense.keys)
        assert_same(x, P, dense.x, dense.P)
        worst = max(worst, *relative_differences(x, P, dense.x, dense.P))
    assert state.keys == ("R1/ssr", "A1", "R2/psr", "A2") and state.n_segments == 3
    assert worst < TOL


def test_whole_track_coupled_dense_and_batch_agree():
    fixed, _, segment, seg_vel, true_bias, priors = scenario(5)
    tm = TrackMeasurements.from_records(fixed, segment, seg_vel)
    state = run_coupled_filter(tm, None, SIGMA_POS, SIGMA_VEL, priors)
    x, P, keys = full_state(state)
    xd, Pd, keys_d = run_dense_filter(tm, None, SIGMA_POS, SIGMA_VEL, priors)
    xb, Pb = batch_information_solution(tm, None, SIGMA_POS, SIGMA_VEL, priors)
    assert keys == keys_d == sensor_order(tm) == ("R1/ssr", "A1", "R2/psr", "A2")
    assert x.shape == (18,) and P.shape == (18, 18) and xb.shape == (18,) and Pb.shape == (18, 18)
    assert_same(x, P, xd, Pd)
    assert_same(x, P, xb, Pb)
    assert_same(xd, Pd, xb, Pb)
    # The raw-record form gives the same as the container.
    state_r = run_coupled_filter(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    xr, Pr, _ = full_state(state_r)
    np.testing.assert_array_equal(xr, x)
    np.testing.assert_array_equal(Pr, P)
    # Sanity: the estimate is informative -- the ADS-B time biases are determined well below their prior,
    # and the truth lies within 5 sigma (one realisation of noise).
    truth = np.concatenate([true_bias[k] for k in keys])
    sd = np.sqrt(np.diag(P))[4:]
    assert np.all(np.abs(x[4:] - truth) < 5 * sd)
    assert sd[6] < 0.5 * math.sqrt(ADSB_PRIOR[0, 0])


def test_whole_track_equivalence_with_explicit_container():
    """A hand-built TrackMeasurements (padding columns filled with garbage) gives the same result."""
    fixed, _, segment, seg_vel, _, priors = scenario(6)
    n = len(fixed)
    H_b = np.full((n, 2, 6), 1e30)
    sizes = np.zeros(n, dtype=int)
    for k, rec in enumerate(fixed):
        if rec[4] is not None:
            sizes[k] = rec[4].shape[1]
            H_b[k, :, : sizes[k]] = rec[4]
    key = np.empty(n, dtype=object)
    key[:] = [r[3] for r in fixed]
    tm = TrackMeasurements(
        t=[r[0] for r in fixed],
        z=[r[1] for r in fixed],
        R=[r[2] for r in fixed],
        key=key,
        H_b=H_b,
        sizes=sizes,
        segment=segment,
        segment_velocity=seg_vel,
    )
    x, P, _ = full_state(run_coupled_filter(tm, None, SIGMA_POS, SIGMA_VEL, priors))
    xb, Pb = batch_information_solution(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    assert_same(x, P, xb, Pb)


def test_callable_H_b_coupled_equals_dense_and_sees_predicted_estimate():
    fixed, calls, segment, seg_vel, _, priors = scenario(7)
    seen: list[np.ndarray] = []

    def spy(fn):
        def wrapped(e0):
            seen.append(np.array(e0))
            return fn(e0)

        return wrapped

    state = initial_state()
    for k, (t, z, R, key, Hc) in enumerate(calls):
        if k == 0 or segment[k] != segment[k - 1]:
            state = start_segment(state, t, z, seg_vel[segment[k]], SIGMA_POS, SIGMA_VEL)
        if Hc is not None:
            expected = predict(state, t).estimate[0]
            seen.clear()
            state = update(state, t, z, R, key, spy(Hc), priors[key])
            assert len(seen) == 1
            np.testing.assert_array_equal(seen[0], expected)
        else:
            state = update(state, t, z, R, key, None)
    x, P, keys = full_state(state)

    tm = TrackMeasurements.from_records(calls, segment, seg_vel, bias_sizes={k: c.shape[0] for k, c in priors.items()})
    assert tm.H_b_fn is not None
    xc, Pc, _ = full_state(run_coupled_filter(tm, None, SIGMA_POS, SIGMA_VEL, priors))
    xd, Pd, keys_d = run_dense_filter(tm, None, SIGMA_POS, SIGMA_VEL, priors)
    assert keys == keys_d
    np.testing.assert_array_equal(xc, x)
    assert_same(x, P, xd, Pd)
    # The filter's own velocity in the time columns differs from the true one, so the result differs from the
    # fixed-H_b run: the callable is really used.
    xf, _, _ = run_dense_filter(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    assert relative_differences(xf, Pd, xd, Pd)[0] > 1e-6
    with pytest.raises(ValueError, match="fixed H_b"):
        batch_information_solution(tm, None, SIGMA_POS, SIGMA_VEL, priors)


def test_wrapper_class_matches_functions():
    fixed, _, segment, seg_vel, _, priors = scenario(8)
    f = CoupledTrackFilter()
    for k, (t, z, R, key, Hb) in enumerate(fixed):
        if k == 0 or segment[k] != segment[k - 1]:
            f.start_segment(t, z, seg_vel[segment[k]], SIGMA_POS, SIGMA_VEL)
        f.update(t, z, R, key, Hb, priors.get(key))
    x, P, _ = f.full_state()
    x2, P2, _ = full_state(run_coupled_filter(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors))
    np.testing.assert_array_equal(x, x2)
    np.testing.assert_array_equal(P, P2)


def test_states_are_not_mutated_and_read_only():
    fixed, _, segment, seg_vel, _, priors = scenario(9)
    s = run_coupled_filter(fixed[:20], (segment[:20], seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    x0, P0, _ = full_state(s)
    t, z, R, key, Hb = fixed[20]
    s2 = update(s, t, z, R, key, Hb, priors[key])
    x1, P1, _ = full_state(s)
    np.testing.assert_array_equal(x0, x1)
    np.testing.assert_array_equal(P0, P1)
    assert not np.array_equal(full_state(s2)[0], x0)
    with pytest.raises(ValueError):
        s.estimate[0][0] = 1.0
    with pytest.raises(ValueError):
        s.covariance[0][1][0, 0] = 1.0


# ----------------------------------------------------------------------------------------------
# Input validation
# ----------------------------------------------------------------------------------------------


def test_bad_inputs_are_rejected_with_named_errors():
    s = start_segment(initial_state(), 5.0, [0.0, 0.0], [1.0, 1.0], SIGMA_POS, SIGMA_VEL)
    R = np.eye(2) * 100.0
    H = np.ones((2, 1))
    with pytest.raises(ValueError, match="no segment started"):
        update(initial_state(), 0.0, [0, 0], R, None, None)
    with pytest.raises(ValueError, match="z must have shape"):
        update(s, 5.0, [0, 0, 0], R, None, None)
    with pytest.raises(ValueError, match="R must be positive definite"):
        update(s, 5.0, [0, 0], [[1.0, 2.0], [2.0, 1.0]], None, None)
    with pytest.raises(ValueError, match="R must be symmetric"):
        update(s, 5.0, [0, 0], [[1.0, 0.5], [0.0, 1.0]], None, None)
    with pytest.raises(ValueError, match="before the filter time"):
        update(s, 4.0, [0, 0], R, None, None)
    with pytest.raises(ValueError, match="no prior covariance"):
        update(s, 5.0, [0, 0], R, "A", H)
    with pytest.raises(ValueError, match="H_b None"):
        update(s, 5.0, [0, 0], R, None, H)
    with pytest.raises(ValueError, match="has no H_b"):
        update(s, 5.0, [0, 0], R, "A", None, ADSB_PRIOR)
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        update(s, 5.0, [0, 0], R, "A", np.ones((2, 2)), ADSB_PRIOR)
    with pytest.raises(ValueError, match="already in the state"):
        add_sensor(add_sensor(s, "A", ADSB_PRIOR), "A", ADSB_PRIOR)
    with pytest.raises(ValueError, match="sigma_pos must be > 0"):
        start_segment(s, 0.0, [0, 0], [0, 0], 0.0, 1.0)
    with pytest.raises(ValueError, match="must be finite"):
        start_segment(s, 0.0, [np.nan, 0], [0, 0], 1.0, 1.0)

    fixed, _, segment, seg_vel, _, priors = scenario(10)
    bad = list(fixed)
    t, z, R_, key, Hb = bad[7]
    bad[7] = (t, z, np.array([[1.0, 0.0], [0.0, -1.0]]), key, Hb)
    with pytest.raises(ValueError, match="R row 7 is not symmetric positive definite"):
        run_coupled_filter(bad, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    bad = list(fixed)
    bad[3], bad[4] = bad[4], bad[3]
    with pytest.raises(ValueError, match="t row 4"):
        run_dense_filter(bad, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    seg_bad = segment.copy()
    seg_bad[30] = 0
    with pytest.raises(ValueError, match=r"segment row 30 decreases \(1 -> 0\)"):
        run_coupled_filter(fixed, (seg_bad, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    with pytest.raises(ValueError, match="no prior covariance for sensor 'A2'"):
        run_coupled_filter(
            fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, {k: v for k, v in priors.items() if k != "A2"}
        )
    with pytest.raises(ValueError, match=r"shape \(1, 1\)"):
        batch_information_solution(fixed, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, {**priors, "A1": RADAR_PRIOR})
    tm = TrackMeasurements.from_records(fixed, segment, seg_vel)
    with pytest.raises(ValueError, match="segments must be None"):
        run_coupled_filter(tm, (segment, seg_vel), SIGMA_POS, SIGMA_VEL, priors)
    bad = list(fixed)
    t, z, R_, key, Hb = bad[2]
    bad[2] = (t, z, R_, key, np.full_like(Hb, np.inf))
    with pytest.raises(ValueError, match="record 2: H_b is not finite"):
        TrackMeasurements.from_records(bad, segment, seg_vel)
    n = len(fixed)
    H_nan = np.zeros((n, 2, 6))
    H_nan[2] = np.nan
    with pytest.raises(ValueError, match="TrackMeasurements.H_b row 2 is not finite"):
        TrackMeasurements(
            t=[r[0] for r in fixed],
            z=[r[1] for r in fixed],
            R=[r[2] for r in fixed],
            key=[r[3] for r in fixed],
            H_b=H_nan,
            sizes=[0 if r[4] is None else r[4].shape[1] for r in fixed],
            segment=segment,
            segment_velocity=seg_vel,
        )
    bad = list(fixed)
    t, z, R_, key, Hb = bad[2]
    bad[2] = (t, z, R_, key, Hb[:, :5])
    with pytest.raises(ValueError, match="sizes row 2 = 5 differs"):
        TrackMeasurements.from_records(bad, segment, seg_vel)


# ----------------------------------------------------------------------------------------------
# Monte Carlo: the covariance matches the real error
# ----------------------------------------------------------------------------------------------


def chi2_quantile_95(k: int) -> float:
    """Wilson-Hilferty approximation of the 0.95 quantile of chi-square(k) (error < 0.02 for k >= 5)."""
    z = 1.6448536269514722
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def toy_geometry(rng: np.random.Generator):
    """Linear-Gaussian toy: 2 segments, sensors 'R1' (3 terms), 'A' (1), 'R2' (3) with fixed H_b."""
    priors = {"R1": np.diag([30.0, 20.0, 10.0]) ** 2, "A": np.array([[0.8**2]]), "R2": np.diag([25.0, 15.0, 10.0]) ** 2}
    means = [np.array([0.0, 0.0, 150.0, 40.0]), np.array([6e3, 3e3, -80.0, 160.0])]
    plan = [["R1"] * 6 + ["A", "R1"] * 6 + [None], [None, "R2"] + ["R2", "A", "R1"] * 6]
    rows = []
    t = 0.0
    for s, sched in enumerate(plan):
        t0 = t
        for key in sched:
            p = means[s][:2] + means[s][2:] * (t - t0)
            R = random_R(rng) / 16.0  # sigmas 5-20 m
            if key is None:
                H = None
            elif key == "A":
                H = -means[s][2:4, None]
            else:
                ang = rng.uniform(0, 2 * np.pi)
                u = np.array([math.cos(ang), math.sin(ang)])
                H = np.column_stack([u, np.array([-u[1], u[0]]), (p - means[0][:2]) / 5e3])
            rows.append((s, t, R, key, H))
            t += rng.uniform(2.0, 5.0)
        t += 60.0
    return priors, means, rows


def simulate(rng, priors, rows, truth_kin):
    """Draw biases from their priors and noise; measurements of the toy (truth_kin[s] (4,) per segment)."""
    bias = {k: rng.multivariate_normal(np.zeros(c.shape[0]), c) for k, c in priors.items()}
    out = []
    starts = {}
    for s, t, R, key, H in rows:
        t0 = starts.setdefault(s, t)
        x = truth_kin[s]
        z = x[:2] + x[2:] * (t - t0) + rng.multivariate_normal(np.zeros(2), R)
        if key is not None:
            z = z + H @ bias[key]
        out.append((t, z, R, key, H))
    return out, bias


def consistency_statistics(errors: np.ndarray, P: np.ndarray):
    """errors (M, D), P (D, D): normalised errors, NEES per run and per-component 95% coverage."""
    sd = np.sqrt(np.diag(P))
    nerr = errors / sd
    nees = np.einsum("ij,ij->i", errors, np.linalg.solve(P, errors.T).T)
    coverage = np.mean(np.abs(nerr) <= 1.959963984540054, axis=0)
    return nerr, nees, coverage


def assert_consistent(errors: np.ndarray, P: np.ndarray, label: str) -> None:
    """Tolerances of about 4.5 standard errors for M runs (M >= 400)."""
    M, D = errors.shape
    nerr, nees, coverage = consistency_statistics(errors, P)
    se_mean, se_std = 1 / math.sqrt(M), 1 / math.sqrt(2 * M)
    assert np.all(np.abs(nerr.mean(axis=0)) < 4.5 * se_mean), f"{label}: normalised means {nerr.mean(axis=0)}"
    assert np.all(np.abs(nerr.std(axis=0) - 1) < 4.5 * se_std), f"{label}: normalised stds {nerr.std(axis=0)}"
    assert abs(nees.mean() - D) < 4.5 * math.sqrt(2 * D / M), f"{label}: NEES mean {nees.mean():.3f}, D {D}"
    se_cov = math.sqrt(0.95 * 0.05 / M)
    assert np.all(np.abs(coverage - 0.95) < 4.5 * se_cov), f"{label}: coverage {coverage}"
    assert abs(np.mean(nees <= chi2_quantile_95(D)) - 0.95) < 4.5 * se_cov, f"{label}: NEES coverage"


def test_monte_carlo_covariance_matches_error_exact_prior():
    """Kinematic prior mean drawn around the truth (a proper Bayesian prior): the posterior error is N(0, P)."""
    rng = np.random.default_rng(2024)
    priors, means, rows = toy_geometry(rng)
    sigma_pos, sigma_vel = 200.0, 15.0
    c00 = np.diag([sigma_pos**2] * 2 + [sigma_vel**2] * 2)
    M = 800
    errors, P_ref = [], None
    for _ in range(M):
        truth_kin = [mu + rng.multivariate_normal(np.zeros(4), c00) for mu in means]
        meas, bias = simulate(rng, priors, rows, truth_kin)
        s = initial_state()
        seg_prev = None
        for (seg, *_), (t, z, R, key, H) in zip(rows, meas):
            if seg != seg_prev:
                t_start, seg_prev = t, seg
                s = start_segment(s, t, means[seg][:2], means[seg][2:], sigma_pos, sigma_vel)
            s = update(s, t, z, R, key, H, priors.get(key))
        x, P, keys = full_state(s)
        last = truth_kin[-1]
        truth = np.concatenate([last[:2] + last[2:] * (s.t - t_start), last[2:]] + [bias[k] for k in keys])
        errors.append(x - truth)
        if P_ref is None:
            P_ref = P
        else:  # linear with fixed H: the covariance does not depend on the data
            np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-10 * np.max(np.abs(P_ref)))
    errors = np.array(errors)
    assert errors.shape == (M, 11)
    assert_consistent(errors, P_ref, "exact prior")


def test_monte_carlo_paper_initialisation_is_consistent():
    """The paper's initialisation (position from the first measurement, which is then filtered too) with
    sigma_pos far above the noise and bias offsets: run_coupled_filter's covariance still matches its error."""
    rng = np.random.default_rng(77)
    priors, means, rows = toy_geometry(rng)
    sigma_pos, sigma_vel = 5000.0, 15.0
    segment = np.array([r[0] for r in rows])
    M = 800
    errors, P_ref = [], None
    for _ in range(M):
        truth_kin = list(means)
        meas, bias = simulate(rng, priors, rows, truth_kin)
        seg_vel = np.array([mu[2:] + rng.normal(0.0, sigma_vel, 2) for mu in means])
        s = run_coupled_filter(meas, (segment, seg_vel), sigma_pos, sigma_vel, priors)
        x, P, keys = full_state(s)
        t_start = next(t for (seg, t, *_) in rows if seg == 1)
        last = truth_kin[-1]
        truth = np.concatenate([last[:2] + last[2:] * (s.t - t_start), last[2:]] + [bias[k] for k in keys])
        errors.append(x - truth)
        P_ref = P if P_ref is None else P_ref
    assert_consistent(np.array(errors), P_ref, "paper initialisation")
