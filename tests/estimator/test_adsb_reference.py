"""Accuracy in the report: radar plots against ADS-B (:mod:`estimator.adsb_reference`) and against the fused
reference (:func:`estimator.reporting.accuracy_block`), before and after correction.

- a closed-form case: a straight constant-velocity ADS-B track and radar plots offset by a known range and
  azimuth (or along/across-track) offset give those offsets to 1e-6, and the plots without a bracketing pair of
  reports are the documented ones;
- on the simulated ``small_full`` recording (radars, ADS-B, WAM; seed 3): per radar channel the mean
  differences before correction equal those the true biases predict (range bias, gain, transponder delays,
  azimuth terms and the radar/ADS-B time biases through the plot's Jacobian, plus the radar noise drawn),
  after correction those the estimation errors predict (truth − estimate), within four standard errors of the
  ADS-B noise; after is far smaller than before; the counts equal an independent count;
- a radar-only recording gives the documented empty block; the fused-reference block improves with correction.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimator import adsb_reference as A
from estimator.geodesy import RadarGeometry, StereographicPlane

T0 = 1_796_371_200.0
"""An epoch stamp: times are T0 + t as recorded. The tests take the true positions at the times as stored
((T0 + t) − T0, exact), since one ulp of an epoch stamp (2.4e-7 s) is 5e-5 m at 200 m/s."""


def _stored(t):
    return (T0 + np.asarray(t, dtype=np.float64)) - T0


def _track(p0, v, times):
    return np.asarray(p0)[None, :] + np.asarray(times)[:, None] * np.asarray(v)[None, :]


@pytest.fixture(scope="module")
def straight():
    """A radar and a straight CV ADS-B track (reports every 1 s for 100 s, reports 50–57 missing: an 8 s gap)."""
    plane = StereographicPlane(40.0, -3.5)
    geom = RadarGeometry(40.2, -3.2, 600.0, plane)
    p0, v = np.array([30_000.0, 50_000.0]), np.array([180.0, -90.0])
    s = np.setdiff1d(np.arange(0.0, 101.0), np.arange(50.0, 58.0))
    rng = np.random.default_rng(1)
    order = rng.permutation(s.size)  # reports in any order
    return {
        "geom": geom,
        "p0": p0,
        "v": v,
        "report_time": T0 + s[order],
        "report_xy": _track(p0, v, s)[order],
        "report_track": np.zeros(s.size, dtype=np.int64),
    }


def test_interpolation_is_exact_on_a_straight_track_and_never_extrapolates(straight):
    t = _stored([-0.5, 0.0, 10.0, 10.25, 49.5, 50.0, 53.0, 58.0, 99.9, 100.0, 100.5, 20.0])
    track = np.array([0] * 11 + [1])  # the last point: another aircraft, with no reports
    ok, ref = A.interpolate_reports(
        straight["report_track"], straight["report_time"], straight["report_xy"], track, T0 + t, max_gap_s=5.0
    )
    # before the first report, across the 8 s gap (49 → 58), at or after the last report, other aircraft: none
    expected_ok = [False, True, True, True, False, False, False, True, True, False, False, False]
    assert ok.tolist() == expected_ok
    np.testing.assert_allclose(ref[ok], _track(straight["p0"], straight["v"], t[ok]), atol=1e-6)
    assert np.isnan(ref[~ok]).all()
    ok8, _ = A.interpolate_reports(
        straight["report_track"], straight["report_time"], straight["report_xy"], track, T0 + t, max_gap_s=9.0
    )
    assert ok8[4] and ok8[5] and ok8[6]  # a longer allowed gap bridges 49 → 58


def test_known_range_and_azimuth_offsets_are_recovered(straight):
    """Plots at the true position offset by ΔR = 75 m and Δθ = 0.12° in polar: dR = ΔR and dθ = Δθ for every
    plot (to 1e-6), the means too; at 9 000 m over the radar's 600 m."""
    geom = straight["geom"]
    t = np.arange(0.3, 99.0, 4.1)
    t = _stored(t[(t < 49.0) | (t > 58.0)])
    h = np.full(t.size, 9_000.0)
    r_true, a_true = geom.plane_to_polar(_track(straight["p0"], straight["v"], t), h)
    d = A.radar_minus_adsb(
        geom,
        r_true + 75.0,
        a_true + 0.12,
        h,
        T0 + t,
        np.zeros(t.size, dtype=np.int64),
        np.tile(straight["v"], (t.size, 1)),
        straight["report_track"],
        straight["report_time"],
        straight["report_xy"],
    )
    assert d.ok.all()
    np.testing.assert_allclose(d.range_m, 75.0, atol=1e-6)
    np.testing.assert_allclose(d.azimuth_deg, 0.12, atol=1e-6)
    block = A.statistics_block(d, d.ok)
    assert block["plots"] == t.size
    assert block["range_m"]["mean"] == pytest.approx(75.0, abs=1e-6)
    assert block["range_m"]["rms"] == pytest.approx(75.0, abs=1e-6)
    assert block["azimuth_deg"]["mean"] == pytest.approx(0.12, abs=1e-6)


def test_known_along_and_across_offsets_are_recovered(straight):
    """Plots 40 m behind and 25 m left of the true position (on the plane): along = −40, across = +25 (1e-6);
    an azimuth at 359.99° against a reference at 0.01° is −0.02°, not 359.98°; a slow segment is left out."""
    geom = straight["geom"]
    t = _stored(np.arange(1.7, 45.0, 3.3))
    h = np.full(t.size, 11_000.0)
    u = straight["v"] / np.linalg.norm(straight["v"])
    left = np.array([-u[1], u[0]])
    plots = _track(straight["p0"], straight["v"], t) - 40.0 * u + 25.0 * left
    r, a = geom.plane_to_polar(plots, h)
    velocity = np.tile(straight["v"], (t.size, 1))
    velocity[3] = [5.0, 3.0]  # slower than ADSB_MIN_SPEED_MPS: no direction
    d = A.radar_minus_adsb(
        geom,
        r,
        a,
        h,
        T0 + t,
        np.zeros(t.size, dtype=np.int64),
        velocity,
        straight["report_track"],
        straight["report_time"],
        straight["report_xy"],
    )
    assert d.ok.tolist() == [k != 3 for k in range(t.size)]
    np.testing.assert_allclose(d.along_track_m[d.ok], -40.0, atol=1e-6)
    np.testing.assert_allclose(d.across_track_m[d.ok], 25.0, atol=1e-6)
    assert np.isnan(d.range_m[3])
    np.testing.assert_allclose(A.wrap_deg(np.array([359.99 - 0.01, 0.01 - 359.99])), [-0.02, 0.02], atol=1e-9)


# --------------------------------------------------------------------------------------------------
# The simulated recording
# --------------------------------------------------------------------------------------------------


def _estimate(preset: str, seed: int):
    import simulator
    from estimator import pipeline

    sim = simulator.simulate(preset, seed)
    problem = pipeline.prepare(sim.recording, {"associate": False})
    state = pipeline.initial_state(problem)
    while not state.done:
        parts = [pipeline.track_pass(problem, state, c) for c in pipeline.track_chunks(problem, 1)]
        state = pipeline.fuse(problem, state, parts)
    report = json.loads(json.dumps(pipeline.finish(problem, state).to_json()))
    return sim, problem, state, report


@pytest.fixture(scope="module")
def small_full():
    return _estimate("small_full", 3)


RADAR = ("psr", "ssr", "modes")


def _radar_rows(report):
    return [s for s in report["sensors"] if s["channel"] in RADAR]


def _independent_used(problem, state):
    """(n,) bool: the plots with a bracketing pair of their own aircraft's ADS-B reports within 5 s both as
    recorded and as corrected, in a segment kept and faster than 20 m/s; one aircraft at a time with
    np.searchsorted (not the module's merge)."""
    from estimator.problem import REPORT_ADSB
    from estimator.types import RadarTerm

    rep, idx = problem.adsb_wam, problem.index
    kept = ~state.segment_rejected[problem.segment] if state.segment_rejected is not None else True
    fast = np.linalg.norm(state.segment_velocity[problem.segment], axis=1) > 20.0
    theta = state.x[: 6 * idx.n_channels].reshape(idx.n_channels, 6)
    out = np.zeros(problem.n_plots, dtype=bool)
    for j in range(problem.tracks.size):
        plots = np.flatnonzero(problem.track == j)
        reports = np.flatnonzero((rep.kind == REPORT_ADSB) & (rep.track == j))
        if not reports.size or not plots.size:
            continue
        both = np.ones(plots.size, dtype=bool)
        for corrected in (False, True):
            s = rep.time[reports] - (state.x[idx.adsb_time(j)] if corrected else 0.0)
            s = np.sort(s)
            t = problem.time[plots] - (theta[problem.channel[plots], RadarTerm.TIME_BIAS] if corrected else 0.0)
            i = np.searchsorted(s, t, side="right")  # s[i-1] <= t < s[i]
            inside = (i > 0) & (i < s.size)
            i = np.clip(i, 1, max(s.size - 1, 1))
            gap = s[i] - s[i - 1]
            both &= inside & (gap > 0) & (gap <= 5.0)
        out[plots] = both
    return out & kept & fast


def test_adsb_counts_equal_an_independent_count(small_full):
    sim, problem, state, report = small_full
    used = _independent_used(problem, state)
    rows = _radar_rows(report)
    assert [(s["sensor"], s["channel"]) for s in rows] == list(problem.channels)
    for c, s in enumerate(rows):
        block = s["accuracy"]["adsb_reference"]
        n = int((used & (problem.channel == c)).sum())
        assert block["plots"] == n, (s["sensor"], s["channel"])
        if n:
            assert block["before_correction"]["plots"] == block["after_correction"]["plots"] == n
        else:
            assert block["before_correction"] is None and block["after_correction"] is None
    matched = [s for s in rows if s["accuracy"]["adsb_reference"]["plots"] > 100]
    assert len(matched) >= 3  # RA psr, RA ssr (Mode S aircraft), RB modes; RB ssr sees no ADS-B aircraft


def _radar_noise(sim, problem, rows):
    """(k,2) the radar noise drawn for plots ``rows``: recorded (range, azimuth) less the true values with the
    true biases of recording.md's error model (the simulator's ideal values and truth)."""
    ideal = sim.ideal.take(problem.row[rows])
    truth = {(t.sensor, t.channel): t for t in sim.truth.sensors}
    out = np.zeros((rows.size, 2))
    for c, key in enumerate(problem.channels):
        m = problem.channel[rows] == c
        t = truth[key]
        R, th = ideal.range_m[m], np.radians(ideal.azimuth_deg[m])
        row = problem.row[rows][m]
        out[m, 0] = sim.recording.radar.range_m[row] - (
            (1 + t.range_gain) * R + t.range_bias_m + ideal.transponder_delay_m[m]
        )
        az = ideal.azimuth_deg[m] + t.azimuth_bias_deg + t.eccentricity_sin_deg * np.sin(th)
        out[m, 1] = A.wrap_deg(sim.recording.radar.azimuth_deg[row] - az - t.eccentricity_cos_deg * np.cos(th))
    return out


def _predicted(sim, problem, rows, errors_of):
    """Per-plot radar − ADS-B the bias errors and the radar noise predict, (k,4): range m, azimuth deg, along,
    across m.

    With e the errors of the radar channel's terms and of the aircraft's delay and ADS-B time bias
    (``errors_of``: the truth before correction, truth − estimate after) and n the plot's radar noise, the
    plot's error is (dR, dθ)_plot = (ΔR + K R + δ, Δθ + Δθ₁ sin θ + Δθ₂ cos θ) + n at the true (R, θ), and the
    time biases move the radar plot by v (e_adsb − e_radar) against the ADS-B reference:
    d = J (dR, dθ)_plot + v (e_adsb − e_radar) on the plane, (dR, dθ) = J⁻¹ d, along/across on the true
    velocity; J = ∂(x, y)/∂(R, θ) at the true position. What is left is the ADS-B noise (and SLACK)."""
    ideal = sim.ideal.take(problem.row[rows])
    noise = _radar_noise(sim, problem, rows)
    out = np.zeros((rows.size, 4))
    labels = problem.tracks[problem.track[rows]]
    for c, (sensor, channel) in enumerate(problem.channels):
        m = problem.channel[rows] == c
        if not m.any():
            continue
        geom = problem.geometries[int(problem.channel_radar[c])]
        R, th, h = ideal.range_m[m], ideal.azimuth_deg[m], ideal.height_m[m]
        J = geom.jacobian(R, th, h)
        e = errors_of(sensor, channel, labels[m], ideal.transponder_delay_m[m])
        s, co = np.sin(np.radians(th)), np.cos(np.radians(th))
        bias = noise[m] + np.column_stack(
            [
                e["range_bias_m"] + e["range_gain"] * R + e["delay_m"],
                e["azimuth_bias_deg"] + e["eccentricity_sin_deg"] * s + e["eccentricity_cos_deg"] * co,
            ]
        )
        v = np.column_stack([ideal.vx_mps[m], ideal.vy_mps[m]])
        d = np.einsum("nij,nj->ni", J, bias) + v * (e["adsb_time_s"] - e["time_bias_s"])[:, None]
        polar = np.linalg.solve(J, d[:, :, None])[:, :, 0]
        u = v / np.linalg.norm(v, axis=1)[:, None]
        left = np.column_stack([-u[:, 1], u[:, 0]])  # u turned 90° anticlockwise: across is positive there
        out[m] = np.column_stack([polar, np.sum(d * u, axis=1), np.sum(d * left, axis=1)])
    return out


def _truth_errors(sim):
    channels = {(t.sensor, t.channel): t for t in sim.truth.sensors if t.channel in RADAR}
    latency = {t.target: t.adsb_time_bias_s for t in sim.truth.targets}

    def errors(sensor, channel, labels, delay):
        e = dict(channels[(sensor, channel)].terms)
        e["delay_m"] = delay
        e["adsb_time_s"] = np.array([latency[str(label)] for label in labels])
        return e

    return errors


def _estimation_errors(sim, report):
    """truth − estimate of every term that moves a plot or an ADS-B report."""
    truth = _truth_errors(sim)
    rows = {(s["sensor"], s["channel"]): s for s in report["sensors"]}
    targets = {t["target"]: t for t in report["targets"]}
    delay_name = {"ssr": "ssr_transponder_delay_m", "modes": "modes_transponder_delay_m"}

    def errors(sensor, channel, labels, delay):
        e = truth(sensor, channel, labels, delay)
        row = rows[(sensor, channel)]
        for k in ("range_bias_m", "range_gain", "azimuth_bias_deg", "eccentricity_sin_deg", "eccentricity_cos_deg"):
            e[k] = e[k] - row[k]["estimate"]
        e["time_bias_s"] = e["time_bias_s"] - row["time_bias_s"]["estimate"]
        if channel in delay_name:
            e["delay_m"] = delay - np.array([targets[str(label)][delay_name[channel]]["estimate"] for label in labels])
        e["adsb_time_s"] = e["adsb_time_s"] - np.array(
            [targets[str(label)]["adsb_time_bias_s"]["estimate"] for label in labels]
        )
        return e

    return errors


KEYS = ("range_m", "azimuth_deg", "along_track_m", "across_track_m")
SLACK = {"range_m": 0.5, "azimuth_deg": 2e-4, "along_track_m": 1.0, "across_track_m": 1.0}
"""Allowance (beyond four standard errors of the ADS-B noise's mean) for what the prediction leaves out: the
height quantisation of the plots (Mode C 100 ft, through the elevation), the second order of J over the
~100 m of bias and noise, the linear interpolation of a curving geodesic over ≤ 5 s. Measured on seed 3:
|observed − predicted| ≤ 0.9 standard errors (≈ 0.8 m, 0.002°) on every channel, key and phase."""


def test_adsb_means_match_the_truth_before_and_after_correction(small_full):
    """Before: the mean radar − ADS-B difference equals what the true biases and the drawn radar noise predict
    (within four standard errors of the ADS-B noise left, plus SLACK). After: what the estimation errors
    (truth − estimate) and the same noise predict, the same way; and far smaller than before:
    |mean after| < 0.2 |mean before| + 3 SE in range and along-track; RMS smaller."""
    from estimator.adsb_reference import adsb_comparison

    sim, problem, state, report = small_full
    comparison = adsb_comparison(problem, state)
    checked = 0
    for c, s in enumerate(_radar_rows(report)):
        block = s["accuracy"]["adsb_reference"]
        rows = np.flatnonzero(comparison.used & (problem.channel == c))
        if rows.size < 100:
            continue
        checked += 1
        phases = (
            ("before_correction", comparison.before, _truth_errors(sim)),
            ("after_correction", comparison.after, _estimation_errors(sim, report)),
        )
        se = {}
        for phase, diff, errors in phases:
            pred = _predicted(sim, problem, rows, errors)
            for k, key in enumerate(KEYS):
                observed = getattr(diff, key)[rows]
                assert block[phase][key]["mean"] == pytest.approx(observed.mean(), rel=1e-9, abs=1e-12)
                resid = observed - pred[:, k]
                se[(phase, key)] = resid.std() / np.sqrt(rows.size)
                tol = 4 * se[(phase, key)] + SLACK[key]
                assert abs(resid.mean()) < tol, (s["sensor"], s["channel"], phase, key, resid.mean(), tol)
        for key in ("range_m", "along_track_m"):
            before, after = block["before_correction"][key]["mean"], block["after_correction"][key]["mean"]
            assert abs(after) < 0.2 * abs(before) + 3 * se[("after_correction", key)], (s["channel"], key)
        assert block["after_correction"]["range_m"]["rms"] < block["before_correction"]["range_m"]["rms"]
        assert block["after_correction"]["along_track_m"]["rms"] < block["before_correction"]["along_track_m"]["rms"]
    assert checked >= 3


def test_fused_reference_accuracy_improves_with_correction(small_full):
    """On the biased recording every radar channel's fused-reference RMS (range, azimuth, along, across) is
    smaller after correction than before, over the plots used; the mean range and azimuth residuals after
    correction are near zero (the biases absorb them) and the before means are not."""
    _, problem, state, report = small_full
    for s in _radar_rows(report):
        acc = s["accuracy"]
        before, after = acc["before_correction"], acc["after_correction"]
        assert after["plots"] == s["plots_used"]
        for key in KEYS:
            assert after[key]["rms"] < before[key]["rms"], (s["sensor"], s["channel"], key)
        noise = s["noise"]
        assert abs(after["range_m"]["mean"]) < 0.05 * noise["range_m"]
        assert abs(after["azimuth_deg"]["mean"]) < 0.05 * noise["azimuth_deg"]
        assert abs(before["range_m"]["mean"]) > 5 * abs(after["range_m"]["mean"])
        assert abs(before["azimuth_deg"]["mean"]) > 5 * abs(after["azimuth_deg"]["mean"])


def test_without_adsb_the_block_is_empty():
    """A radar-only recording: every radar channel has adsb_reference {plots: 0, before/after: null}, next to
    the fused-reference blocks, which are there."""
    _, problem, _, report = _estimate("small", 3)
    assert problem.adsb_wam is None
    for s in _radar_rows(report):
        assert s["accuracy"]["adsb_reference"] == {"plots": 0, "before_correction": None, "after_correction": None}
        assert s["accuracy"]["after_correction"]["plots"] > 0


def test_figures_use_the_same_plots_and_numbers(small_full):
    """The HTML figure data's along/across against ADS-B are the report's, from the same plots."""
    from estimator.figures import adsb_reference

    _, problem, state, report = small_full
    rows = {(s["sensor"], s["channel"]): s["accuracy"]["adsb_reference"] for s in _radar_rows(report)}
    entries = adsb_reference(problem, state)
    assert {(e["sensor"], e["channel"]) for e in entries} == {k for k, v in rows.items() if v["plots"]}
    for e in entries:
        block = rows[(e["sensor"], e["channel"])]
        for phase, name in (("before", "before_correction"), ("after", "after_correction")):
            st = e["stats"][phase]
            assert st["along_m"]["n"] == block["plots"]
            assert st["along_m"]["mean"] == pytest.approx(block[name]["along_track_m"]["mean"], rel=1e-12)
            assert st["across_m"]["rms"] == pytest.approx(block[name]["across_track_m"]["rms"], rel=1e-12)
